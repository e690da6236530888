"""Raw-array numba kernels of the camera model: the one implementation of projection and distortion.

:class:`monostereo.geometry.camera.Camera` calls these (its methods are the checked, shaped
front end); fast paths elsewhere (the rectifier's warp maps, the adjusters, the Monte Carlo
budget) call them directly inside their own numba loops, so nothing copies the math.

The parameter vector of a camera is ``par = (fx, fy, x0, y0, k1, k2, k3, p1, p2)``
(:meth:`Camera.kernel_parameters`; m, m, m, m, then OpenCV's dimensionless coefficients).

Convention (docs/conventions.md, as :mod:`monostereo.geometry.camera`):
    normalised coordinates of THIS camera ``u = x̄ / fx``, ``v = ȳ / fy`` (x right, y UP,
    looking along -Z: ``u = X / -Z``, ``v = Y / -Z`` in the camera frame); the Brown-Conrady
    model is OpenCV's on ``(u, -v)`` (OpenCV's y is down), so a ``cv2.calibrateCamera``
    result is used as it is.

>>> import numpy as np
>>> par = np.array([0.1, 0.1, 0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0])
>>> xy = np.empty((1, 2)); photo_from_camera_kernel(np.array([[0.1, 0.0, -1.0]]), par, xy)
>>> round(float(xy[0, 0]), 12)  # 0.1 * 0.1 * (1 - 0.1 * 0.01)
0.00999
"""

from __future__ import annotations

import numba

__all__ = [
    "distort_one",
    "distort_jacobian_one",
    "undistort_one",
    "photo_from_camera_one",
    "distort_kernel",
    "distort_jacobian_kernel",
    "undistort_kernel",
    "photo_from_camera_kernel",
]

#: Newton iterations and tolerance (normalised units) of :func:`undistort_one`.
UNDISTORT_ITERATIONS = 20
UNDISTORT_TOLERANCE = 1e-15


@numba.njit(cache=True, error_model="numpy", inline="always")
def distort_one(u, v, k1, k2, k3, p1, p2):  # pragma: no cover - compiled
    """Distorted normalised coordinates ``(u_d, v_d)`` of undistorted ``(u, v)`` (this camera's, y up)."""
    if k1 == 0.0 and k2 == 0.0 and k3 == 0.0 and p1 == 0.0 and p2 == 0.0:
        return u, v  # exactly (also at infinity)
    x = u
    y = -v  # OpenCV's y is down
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, -yd


@numba.njit(cache=True, error_model="numpy", inline="always")
def distort_jacobian_one(u, v, k1, k2, k3, p1, p2):  # pragma: no cover - compiled
    """:func:`distort_one` and its Jacobian: ``(u_d, v_d, du_d/du, du_d/dv, dv_d/du, dv_d/dv)`` (y up)."""
    x = u
    y = -v  # OpenCV's y is down
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)  # d radial / d r2
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    dxd_dx = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
    dxd_dy = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dx = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dy = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
    # back to y up: v = -y, v_d = -y_d
    return xd, -yd, dxd_dx, -dxd_dy, -dyd_dx, dyd_dy


@numba.njit(cache=True, error_model="numpy", inline="always")
def undistort_one(ud, vd, k1, k2, k3, p1, p2):  # pragma: no cover - compiled
    """Invert :func:`distort_one` by Newton's method with the analytic Jacobian (normalised, y up).

    Converges to ``UNDISTORT_TOLERANCE`` for any distortion whose mapping is monotonic over
    the frame; returns the last iterate otherwise.
    """
    if k1 == 0.0 and k2 == 0.0 and k3 == 0.0 and p1 == 0.0 and p2 == 0.0:
        return ud, vd
    u = ud
    v = vd
    for _ in range(UNDISTORT_ITERATIONS):
        fu, fv, a, b, c, d = distort_jacobian_one(u, v, k1, k2, k3, p1, p2)
        ru = fu - ud
        rv = fv - vd
        if abs(ru) < UNDISTORT_TOLERANCE and abs(rv) < UNDISTORT_TOLERANCE:
            break
        det = a * d - b * c
        u = u - (d * ru - b * rv) / det
        v = v - (-c * ru + a * rv) / det
    return u, v


@numba.njit(cache=True, error_model="numpy", inline="always")
def photo_from_camera_one(px, py, pz, par):  # pragma: no cover - compiled
    """Photo coordinates (m) of one camera-frame point (distortion applied; meaningless behind, pz >= 0)."""
    depth = -pz
    u = px / depth
    v = py / depth
    ud, vd = distort_one(u, v, par[4], par[5], par[6], par[7], par[8])
    return par[2] + par[0] * ud, par[3] + par[1] * vd


@numba.njit(cache=True, error_model="numpy")
def photo_from_camera_kernel(p_cam, par, out):  # pragma: no cover - compiled
    """``out[k] = photo_from_camera_one(p_cam[k])`` for (N, 3) points, (N, 2) out."""
    for k in range(p_cam.shape[0]):
        out[k, 0], out[k, 1] = photo_from_camera_one(p_cam[k, 0], p_cam[k, 1], p_cam[k, 2], par)


@numba.njit(cache=True, error_model="numpy")
def distort_kernel(u, v, k1, k2, k3, p1, p2, out_u, out_v):  # pragma: no cover - compiled
    """:func:`distort_one` over (N,) arrays."""
    for k in range(u.shape[0]):
        out_u[k], out_v[k] = distort_one(u[k], v[k], k1, k2, k3, p1, p2)


@numba.njit(cache=True, error_model="numpy")
def distort_jacobian_kernel(u, v, k1, k2, k3, p1, p2, out):  # pragma: no cover - compiled
    """The Jacobians ``d(u_d, v_d)/d(u, v)`` (N, 2, 2) of :func:`distort_one` at (N,) points (y up)."""
    for k in range(u.shape[0]):
        _, _, a, b, c, d = distort_jacobian_one(u[k], v[k], k1, k2, k3, p1, p2)
        out[k, 0, 0] = a
        out[k, 0, 1] = b
        out[k, 1, 0] = c
        out[k, 1, 1] = d


@numba.njit(cache=True, error_model="numpy")
def undistort_kernel(ud, vd, k1, k2, k3, p1, p2, out_u, out_v):  # pragma: no cover - compiled
    """:func:`undistort_one` over (N,) arrays."""
    for k in range(ud.shape[0]):
        out_u[k], out_v[k] = undistort_one(ud[k], vd[k], k1, k2, k3, p1, p2)
