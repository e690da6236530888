"""A frame camera: focal length(s), principal point, pixel grid, Brown-Conrady distortion.

Convention (docs/conventions.md):
    * Photo coordinates ``(x, y)`` in metres in the image plane, x right, y up, origin at
      the image centre (the fiducial centre); the principal point ``(x0, y0)`` is measured
      in the same frame. ``x̄ = x - x0``, ``ȳ = y - y0``.
    * Camera frame: x right, y up, the camera looks along -Z; the image vector of a point
      is ``(x̄, ȳ, -f)``.
    * Pixel ``(col, row)``: col right, row down, origin at the centre of the top-left pixel.
      :meth:`Camera.photo_from_pixel` and :meth:`Camera.pixel_from_photo` are the only
      conversions.
    * Distortion uses OpenCV's model and coefficients (k1, k2, k3, p1, p2) on normalised
      coordinates of OpenCV's camera frame (x right, y DOWN, looking along +Z), so that a
      calibration from ``cv2.calibrateCamera`` is used as it is. Normalised coordinates of
      this camera are ``u = x̄ / fx``, ``v = ȳ / fy``; OpenCV's are ``(u, -v)``.
    * The non-metric ("anamorphic", Gospodinov 2021 §1) camera has different focal lengths
      ``fx`` and ``fy`` along x and y.
    * A sensor whose pixel grid is not (col right = x, row down = -y) -- a mirrored read-out,
      or a slightly skewed scan -- gives ``pixel_affine``: the 2 x 3 matrix M (m per pixel)
      with ``photo = M @ (col, row, 1)`` (photo origin at the image centre as always). A
      rotation of the focal plane against the pixel grid is not an affine here: it is a
      rotation of the camera frame and belongs to R_object_from_camera
      (:func:`monostereo.geometry.focal_plane.camera_from_focal_plane`). OpenCV's K cannot
      express a mirrored or skewed grid: :meth:`Camera.camera_matrix_px` refuses it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera_kernels import distort_kernel, photo_from_camera_kernel, undistort_kernel

__all__ = ["Camera", "Distortion"]


def _finite(name: str, value, shape=None) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if shape is not None and a.shape != shape:
        raise InputError(f"{name} = {value!r} has shape {a.shape}: expected {shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} = {value!r} is not finite: give finite numbers")
    return a


@dataclass(frozen=True)
class Distortion:
    """Brown-Conrady lens distortion in OpenCV's convention (dimensionless coefficients).

    ``k1, k2, k3`` radial, ``p1, p2`` tangential, applied to normalised coordinates
    (x / z, y / z in OpenCV's camera frame), exactly as ``cv2.projectPoints``.
    """

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def __post_init__(self):
        _finite("distortion", [self.k1, self.k2, self.k3, self.p1, self.p2])

    @property
    def is_zero(self) -> bool:
        return not any((self.k1, self.k2, self.k3, self.p1, self.p2))

    @classmethod
    def fit(cls, u, v, u_d, v_d) -> tuple["Distortion", float]:
        """The coefficients whose :meth:`apply` maps ``(u, v)`` to ``(u_d, v_d)`` best (least squares).

        ``u, v`` undistorted and ``u_d, v_d`` distorted normalised coordinates of this camera
        (x right, y up, divided by the focal length), sampled over the frame. The model is
        linear in (k1, k2, k3, p1, p2), so this is one linear least-squares solve. Returns the
        coefficients and the largest misfit (normalised units; times f / pitch = pixels).
        Used to carry another sensor model's distortion (ISIS, CSM) into OpenCV's.

        >>> d0 = Distortion(k1=-0.01, p2=1e-4)
        >>> u, v = np.meshgrid(np.linspace(-0.4, 0.4, 9), np.linspace(-0.3, 0.3, 7))
        >>> d, misfit = Distortion.fit(u, v, *d0.apply(u, v))
        >>> round(d.k1, 9), round(d.p2, 9), misfit < 1e-12
        (-0.01, 0.0001, True)
        """
        x = np.ravel(np.asarray(u, float))
        y = -np.ravel(np.asarray(v, float))  # OpenCV's y is down
        xd = np.ravel(np.asarray(u_d, float))
        yd = -np.ravel(np.asarray(v_d, float))
        r2 = x * x + y * y
        # columns: k1, k2, k3, p1, p2 (apply's formula, minus the identity part)
        ax = np.stack([x * r2, x * r2**2, x * r2**3, 2 * x * y, r2 + 2 * x * x], -1)
        ay = np.stack([y * r2, y * r2**2, y * r2**3, r2 + 2 * y * y, 2 * x * y], -1)
        A = np.concatenate([ax, ay])
        b = np.concatenate([xd - x, yd - y])
        scale = np.maximum(np.abs(A).max(axis=0), 1e-300)
        c = np.linalg.lstsq(A / scale, b, rcond=None)[0] / scale
        d = cls(k1=float(c[0]), k2=float(c[1]), k3=float(c[2]), p1=float(c[3]), p2=float(c[4]))
        fu, fv = d.apply(u, v)
        misfit = float(np.max(np.hypot(np.ravel(fu) - xd, np.ravel(fv) + yd))) if x.size else 0.0
        return d, misfit

    def opencv_coefficients(self) -> np.ndarray:
        """The vector ``(k1, k2, p1, p2, k3)`` in the order OpenCV's ``distCoeffs`` wants."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    def apply(self, u, v):
        """Distort normalised coordinates of this camera (y up). Returns ``(u_d, v_d)``.

        The kernel :func:`monostereo.geometry.camera_kernels.distort_one` over the elements.
        """
        if self.is_zero:
            return np.asarray(u, float), np.asarray(v, float)
        return _elementwise(distort_kernel, u, v, self)

    def remove(self, u_d, v_d):
        """Invert :meth:`apply` (normalised coordinates, y up): Newton's method with the analytic Jacobian.

        The kernel :func:`monostereo.geometry.camera_kernels.undistort_one`; converges to 1e-15
        (dimensionless, about 1e-15 f in the image) for any distortion whose mapping is
        monotonic over the frame.
        """
        u_d, v_d = np.asarray(u_d, float), np.asarray(v_d, float)
        if self.is_zero:
            return u_d, v_d
        return _elementwise(undistort_kernel, u_d, v_d, self)

    def coefficients(self) -> tuple[float, float, float, float, float]:
        """``(k1, k2, k3, p1, p2)``: the order of the kernels' arguments."""
        return (float(self.k1), float(self.k2), float(self.k3), float(self.p1), float(self.p2))


def _elementwise(kernel, a, b, dist: Distortion):
    """Run a (u, v) -> (u', v') kernel over broadcast arrays of any shape."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    shape = a.shape
    fa, fb = np.ascontiguousarray(a).reshape(-1), np.ascontiguousarray(b).reshape(-1)
    oa, ob = np.empty(fa.size), np.empty(fb.size)
    kernel(fa, fb, *dist.coefficients(), oa, ob)
    oa, ob = oa.reshape(shape), ob.reshape(shape)
    return (oa, ob) if shape else (oa[()], ob[()])


@dataclass(frozen=True)
class Camera:
    """A frame camera. All lengths in metres.

    Parameters
    ----------
    focal_length : float
        Principal distance f (m) along x; also along y unless ``focal_length_y`` is given.
    principal_point : (float, float)
        ``(x0, y0)`` in photo coordinates (m), relative to the image centre.
    pixel_pitch : float or (float, float), optional
        Pixel size (m) along col and row; needed only for pixel conversions.
    image_size : (int, int), optional
        ``(width, height)`` in pixels; needed only for pixel conversions.
    focal_length_y : float, optional
        The second focal length of an anamorphic (non-metric) camera (m).
    distortion : Distortion, optional
        Brown-Conrady coefficients (OpenCV convention).
    pixel_affine : 2 x 3 array_like, optional
        ``photo = M @ (col, row, 1)`` (m): a mirrored or skewed pixel grid (see the module
        docstring). Without it ``photo = (pitch_x (col - cx), pitch_y (cy - row))``. With it
        ``pixel_pitch`` is the mean length of its columns unless given.

    Convention: photo x right, y up (m); camera looks along -Z; pixel row down.

    >>> cam = Camera(0.1, pixel_pitch=10e-6, image_size=(1001, 1001))
    >>> cam.photo_from_pixel([[500, 0]]).round(9).tolist()
    [[0.0, 0.005]]
    """

    focal_length: float
    principal_point: tuple[float, float] = (0.0, 0.0)
    pixel_pitch: float | tuple[float, float] | None = None
    image_size: tuple[int, int] | None = None
    focal_length_y: float | None = None
    distortion: Distortion = field(default_factory=Distortion)
    pixel_affine: tuple | None = None

    def __post_init__(self):
        for name in ("focal_length", "focal_length_y"):
            f = getattr(self, name)
            if f is None:
                continue
            if not (np.isscalar(f) and np.isfinite(f) and f > 0):
                raise InputError(
                    f"{name} = {f!r} m: must be a positive finite length in metres "
                    "(e.g. 0.1 for a 100 mm lens)"
                )
        pp = _finite("principal_point", self.principal_point, (2,))
        object.__setattr__(self, "principal_point", (float(pp[0]), float(pp[1])))
        if self.pixel_pitch is not None:
            pitch = np.broadcast_to(_finite("pixel_pitch", self.pixel_pitch), (2,))
            if np.any(pitch <= 0):
                raise InputError(f"pixel_pitch = {self.pixel_pitch!r} m: must be positive (e.g. 7e-6)")
            object.__setattr__(self, "pixel_pitch", (float(pitch[0]), float(pitch[1])))
        if self.image_size is not None:
            size = np.asarray(self.image_size)
            if size.shape != (2,) or np.any(size < 1) or np.any(size != np.round(size)):
                raise InputError(f"image_size = {self.image_size!r}: expected (width, height) in whole pixels >= 1")
            object.__setattr__(self, "image_size", (int(size[0]), int(size[1])))
        if not isinstance(self.distortion, Distortion):
            object.__setattr__(self, "distortion", Distortion(*self.distortion))
        if self.pixel_affine is not None:
            M = _finite("pixel_affine", self.pixel_affine, (2, 3))
            if abs(np.linalg.det(M[:, :2])) < 1e-30:
                raise InputError(f"pixel_affine = {M.tolist()!r} is singular: give 2 x 3 m/px with independent columns")
            object.__setattr__(self, "pixel_affine", tuple(tuple(float(x) for x in row) for row in M))
            if self.pixel_pitch is None:
                pitch = np.linalg.norm(M[:, :2], axis=0)
                object.__setattr__(self, "pixel_pitch", (float(pitch[0]), float(pitch[1])))

    # ----- focal lengths and the pixel grid -------------------------------------------
    @property
    def fx(self) -> float:
        """Focal length along x (m)."""
        return float(self.focal_length)

    @property
    def fy(self) -> float:
        """Focal length along y (m); equals ``fx`` for a metric camera."""
        return float(self.focal_length if self.focal_length_y is None else self.focal_length_y)

    @property
    def pitch_m(self) -> float:
        """The length of one pixel in the image plane (m): the mean of the two pitches.

        The one conversion of an isotropic quantity between pixels and metres (a measurement
        sigma, a window, a ground sample distance): ``sigma_m = sigma_px * camera.pitch_m``.

        >>> Camera(0.1, pixel_pitch=(7e-6, 9e-6)).pitch_m
        8e-06
        """
        if self.pixel_pitch is None:
            raise InputError("this needs the pixel pitch: give Camera(..., pixel_pitch=7e-6) (pixel_pitch_um in files)")
        return float(np.mean(self.pixel_pitch))

    def _grid(self):
        if self.pixel_pitch is None or self.image_size is None:
            raise InputError(
                "pixel conversion needs pixel_pitch and image_size: give Camera(..., "
                "pixel_pitch=7e-6, image_size=(width, height))"
            )
        return np.asarray(self.pixel_pitch), np.asarray(self.image_size, dtype=float)

    def photo_from_pixel(self, colrow) -> np.ndarray:
        """Photo coordinates (m, principal point included) of pixel positions (..., 2)."""
        pitch, size = self._grid()
        cr = _finite("pixel coordinates", colrow)
        if self.pixel_affine is not None:
            M = np.asarray(self.pixel_affine)
            return np.einsum("ij,...j->...i", M[:, :2], cr) + M[:, 2]
        x = (cr[..., 0] - (size[0] - 1) / 2) * pitch[0]
        y = ((size[1] - 1) / 2 - cr[..., 1]) * pitch[1]
        return np.stack([x, y], axis=-1)

    def pixel_from_photo(self, xy) -> np.ndarray:
        """Pixel ``(col, row)`` of photo coordinates (m) of shape (..., 2)."""
        pitch, size = self._grid()
        xy = np.asarray(xy, dtype=float)
        if self.pixel_affine is not None:
            M = np.asarray(self.pixel_affine)
            return np.einsum("ij,...j->...i", np.linalg.inv(M[:, :2]), xy - M[:, 2])
        col = xy[..., 0] / pitch[0] + (size[0] - 1) / 2
        row = (size[1] - 1) / 2 - xy[..., 1] / pitch[1]
        return np.stack([col, row], axis=-1)

    def camera_matrix_px(self) -> np.ndarray:
        """OpenCV's 3x3 intrinsic matrix K (pixels) of this camera, for cv2 interoperation.

        Convention: OpenCV's camera frame (x right, y down, looking along +Z); the pixel
        centre convention is the same as ours (origin at the centre of the top-left pixel).
        """
        pitch, size = self._grid()
        if self.pixel_affine is not None:
            raise InputError(
                "camera has a pixel_affine (a mirrored or skewed pixel grid) that OpenCV's K cannot express: "
                "flip the image so that col runs along +x and row along -y, or use a camera without pixel_affine"
            )
        x0, y0 = self.principal_point
        cx = x0 / pitch[0] + (size[0] - 1) / 2
        cy = (size[1] - 1) / 2 - y0 / pitch[1]
        return np.array([[self.fx / pitch[0], 0, cx], [0, self.fy / pitch[1], cy], [0, 0, 1.0]])

    # ----- photo coordinates <-> camera rays ------------------------------------------
    def photo_from_camera(self, p_cam) -> np.ndarray:
        """Photo coordinates (m) of points in the camera frame (..., 3); distortion applied.

        The kernel :func:`monostereo.geometry.camera_kernels.photo_from_camera_one` per point.

        Points must lie in front of the camera (z < 0); behind it the result is the
        mirror image and carries no meaning (check the depth first).
        """
        p = np.asarray(p_cam, dtype=float)
        flat = np.ascontiguousarray(p.reshape(-1, 3))
        out = np.empty((flat.shape[0], 2))
        photo_from_camera_kernel(flat, self.kernel_parameters(), out)
        return out.reshape(p.shape[:-1] + (2,))

    def kernel_parameters(self) -> np.ndarray:
        """``(fx, fy, x0, y0, k1, k2, k3, p1, p2)``: the camera of the raw-array kernels
        (:mod:`monostereo.geometry.camera_kernels`; m, then OpenCV's coefficients)."""
        x0, y0 = self.principal_point
        return np.array([self.fx, self.fy, x0, y0, *self.distortion.coefficients()], float)

    def ray_from_photo(self, xy) -> np.ndarray:
        """Unit ray directions (..., 3) in the camera frame of photo coordinates (m).

        The ray is the image vector ``(x̄/fx, ȳ/fy, -1)`` normalised, after removing
        distortion.
        """
        xy = _finite("photo coordinates", xy)
        if xy.shape[-1:] != (2,):
            raise InputError(f"photo coordinates have shape {xy.shape}: expected (..., 2) as (x, y) in metres")
        x0, y0 = self.principal_point
        u, v = self.distortion.remove((xy[..., 0] - x0) / self.fx, (xy[..., 1] - y0) / self.fy)
        d = np.stack([u, v, -np.ones_like(u)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def undistort_photo(self, xy) -> np.ndarray:
        """Photo coordinates (m) with the lens distortion removed (principal point kept)."""
        xy = _finite("photo coordinates", xy)
        x0, y0 = self.principal_point
        u, v = self.distortion.remove((xy[..., 0] - x0) / self.fx, (xy[..., 1] - y0) / self.fy)
        return np.stack([x0 + self.fx * u, y0 + self.fy * v], axis=-1)

    def without_distortion(self) -> "Camera":
        """The same camera with zero distortion."""
        return Camera(self.focal_length, self.principal_point, self.pixel_pitch, self.image_size, self.focal_length_y,
                      pixel_affine=self.pixel_affine)

    @property
    def frame_half_size(self) -> tuple[float, float]:
        """Half width and half height of the frame (m), from the pixel grid."""
        pitch, size = self._grid()
        return float(size[0] * pitch[0] / 2), float(size[1] * pitch[1] / 2)
