"""One pixel-to-ray model for every sensor source: a focal-plane affine -> this project's Camera.

ISIS3 cubes (``NaifKeywords`` TRANSX/TRANSY), CSM image support data (``focal2pixel_*``) and
NAIF instrument kernels all describe a frame camera the same way: a *source camera frame*
(the frame of the pointing data), focal-plane coordinates ``(x_s, y_s)`` in it (m), an affine
from pixels to the focal plane, a principal point, a focal length f, a distortion model and a
look direction ``(x_s - x0, y_s - y0, sign * f)`` where ``sign`` is +1 or -1 (the side of the
focal plane the scene is on). :func:`camera_from_focal_plane` turns that into a
:class:`~monostereo.geometry.camera.Camera` and the rotation ``R_source_from_camera`` between
the source camera frame and this project's camera frame, so that

    R_object_from_camera = R_object_from_source @ R_source_from_camera.

Convention:
    * This project's camera (docs/conventions.md): photo x right, y up, looking along -Z; pixel
      ``(col, row)`` with the origin at the centre of the top-left pixel, row down.
    * ``R_source_from_camera = diag(Q, -sign)`` embedded in 3 x 3, Q a 2 x 2 orthogonal
      matrix with ``det Q = -sign`` (so the 3 x 3 is a proper rotation): photo_ours =
      Q.T @ focal_source. Q is chosen so that the pixel grid maps to (col -> +x, row -> -y)
      as closely as a rotation allows; whatever is left (a mirrored read-out, a skew) goes
      into ``Camera.pixel_affine``. A 180 deg turn of the grid (Apollo Metric: x = -(S - c)
      / 200 mm, y = (L - c) / 200 mm, look (x, y, -f)) is a rotation, not a mirror.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera, Distortion

__all__ = ["camera_from_focal_plane", "FOCAL_PLANE_FIT_GRID"]

#: Pixels per side of the grid the distortion is fitted on.
FOCAL_PLANE_FIT_GRID = 25


def camera_from_focal_plane(
    *,
    focal_length: float,
    focal_from_pixel,
    image_size: tuple[int, int],
    principal_point=(0.0, 0.0),
    look_sign: float = -1.0,
    undistort: Callable | None = None,
    distort: Callable | None = None,
    max_misfit_px: float = 0.05,
    what: str = "sensor",
) -> tuple[Camera, np.ndarray, float]:
    """A Camera and ``R_source_from_camera`` from a source's focal-plane description.

    Parameters
    ----------
    focal_length : float
        f (m).
    focal_from_pixel : (2, 3) array_like
        ``focal_source = M @ (col, row, 1)`` (m) for this project's 0-based pixel centres.
    image_size : (int, int)
        ``(width, height)`` px.
    principal_point : (float, float)
        ``(x0, y0)`` in the source's focal plane (m).
    look_sign : {+1, -1}
        The look vector of a focal-plane point is ``(x_s - x0, y_s - y0, look_sign * f)``.
    undistort, distort : callable, optional
        The source's distortion in its focal plane (m): ``undistort(xd, yd) -> (xu, yu)`` or
        ``distort(xu, yu) -> (xd, yd)`` (give the direction the source defines). The result is
        fitted with OpenCV's Brown model (:meth:`Distortion.fit`) over the frame.
    max_misfit_px : float
        Largest misfit (px) of that fit before the model is refused.
    what : str
        Names the source in error messages (file and key).

    Returns
    -------
    camera : Camera
    R_source_from_camera : (3, 3) array
    misfit_px : float
        The distortion fit's largest misfit over the frame (0 without distortion).

    Raises
    ------
    InputError
        A singular affine, a bad look sign, or a distortion the Brown model cannot follow to
        ``max_misfit_px`` (the message names ``what``).
    """
    f = float(focal_length)
    M = np.asarray(focal_from_pixel, float)
    if M.shape != (2, 3) or not np.all(np.isfinite(M)):
        raise InputError(f"{what}: focal-plane affine {M.tolist()!r} must be 2 x 3 finite (m per px)")
    A = M[:, :2]
    if abs(np.linalg.det(A)) < 1e-30:
        raise InputError(f"{what}: the focal-plane affine {A.tolist()!r} is singular: check the pixel-to-focal-plane keys")
    if look_sign not in (1, -1, 1.0, -1.0):
        raise InputError(f"{what}: look_sign = {look_sign!r}: give +1 or -1")
    s = float(look_sign)
    w, h = int(image_size[0]), int(image_size[1])
    pitch = np.linalg.norm(A, axis=0)  # m per px along col and row
    want = np.diag([pitch[0], -pitch[1]])  # ours: col -> +x, row -> -y
    # Q.T A ~ want with det Q = -s: the orthogonal polar factor of A want^-1 (with that determinant)
    U, _, Vt = np.linalg.svd(A @ np.linalg.inv(want))
    Q = U @ Vt
    if np.linalg.det(Q) * -s < 0:  # the nearest orthogonal matrix has the other handedness: a mirror is left
        U, _, Vt = np.linalg.svd(A @ np.linalg.inv(np.diag([-pitch[0], -pitch[1]])))
        Q = U @ Vt
        if np.linalg.det(Q) * -s < 0:
            U[:, -1] *= -1
            Q = U @ Vt
    R = np.eye(3)
    R[:2, :2] = Q
    R[2, 2] = -s  # ray (x̄_s, ȳ_s, s f) -> R.T -> (Q.T x̄_s, -f): photo_ours = Q.T photo_source
    B = Q.T @ A  # ours from pixel (2 x 2)
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    o = Q.T @ (A @ centre + M[:, 2])  # photo (ours, source origin) of the image centre
    pp = Q.T @ np.asarray(principal_point, float) - o
    tol = 1e-9 * pitch.max()
    plain = abs(B[0, 1]) < tol and abs(B[1, 0]) < tol and B[0, 0] > 0 and B[1, 1] < 0
    affine = None if plain else np.concatenate([B, (-B @ centre)[:, None]], axis=1)
    distortion, misfit_px = Distortion(), 0.0
    if undistort is not None or distort is not None:
        cols, rows = np.meshgrid(np.linspace(0, w - 1, FOCAL_PLANE_FIT_GRID), np.linspace(0, h - 1, FOCAL_PLANE_FIT_GRID))
        fp = M @ np.stack([cols.ravel(), rows.ravel(), np.ones(cols.size)])  # source focal plane (m)
        if undistort is not None:
            xd, yd = fp
            xu, yu = (np.asarray(a, float) for a in undistort(xd, yd))
        else:
            xu, yu = fp
            xd, yd = (np.asarray(a, float) for a in distort(xu, yu))
        x0 = np.asarray(principal_point, float)[:, None]
        ud = Q.T @ (np.stack([xd, yd]) - x0) / f  # normalised coordinates of our camera
        uu = Q.T @ (np.stack([xu, yu]) - x0) / f
        distortion, misfit = Distortion.fit(uu[0], uu[1], ud[0], ud[1])
        misfit_px = misfit * f / float(pitch.min())
        if not misfit_px <= max_misfit_px:
            raise InputError(
                f"{what}: the distortion model departs from OpenCV's Brown model (k1, k2, k3, p1, p2) by up to "
                f"{misfit_px:.3g} px over the frame (limit {max_misfit_px:g} px): this model is not supported; "
                "use the frame without distortion or convert it first"
            )
    camera = Camera(
        focal_length=f,
        principal_point=(float(pp[0]), float(pp[1])),
        pixel_pitch=None if affine is not None else (float(B[0, 0]), float(-B[1, 1])),
        image_size=(w, h),
        distortion=distortion,
        pixel_affine=None if affine is None else affine,
    )
    return camera, R, misfit_px
