"""First-order (analytic) error budget of the one-camera method.

Sources of error (one sigma each, :class:`ErrorSources`): the image measurements, the
positions of S1, D and S2, the time tags of the two frames, the focal length and the
principal point. They reach the tilt alpha through the curve fitted to S1, D, S2 and the
intersected points through the linearised optimal (minimum reprojection error) estimator

    dP = (J^T J)^-1 J^T (e - J_theta d_theta),

where J = d(photo)/d(P) of both frames (:func:`~monostereo.geometry.jacobians.projection_jacobians`),
e the image noise and J_theta the photo-coordinate Jacobian of the parameters the
estimator assumes (station positions, tilt, focal length, principal point). The tilt
is coupled: an error of S1, D or S2 changes alpha (its gradient by central differences of
:func:`~monostereo.geometry.trajectory.tilt_from_three_points`) and so turns camera 2; this is
how D's error reaches the heights (paper §2.6). A timing error dt of a frame moves its
station along the velocity by v dt.

Systematic errors: :func:`paper_model_error` (the paper's simplified cosines against the
rigorous model, paper §2.1) and :func:`tilt_method_bias` (a curve method's tilt against the
true tilt).

Convention:
    * A tilt error d_alpha turns camera 2 about its own +Y axis:
      ``R2 -> R2 @ Ry(d_alpha)`` (``Rx(omega) Ry(phi) Rz(kappa)`` convention, active), which
      for the one-angle model ``R2 = R1 @ Ry(alpha)`` is exactly ``alpha -> alpha + d_alpha``.
      Frame 1's attitude is the reference (it defines the conventional frame) and carries
      no error here.
    * Covariances are in the object frame of the poses (m^2); ``frame`` rotations
      ``R_local_from_object`` turn them into a local frame (x, y, z = up) for sigma_Z.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.checks import check_poses, check_vector3
from monostereo.geometry.intersection import intersect
from monostereo.geometry.jacobians import projection_jacobians
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.trajectory import tilt_from_three_points

__all__ = [
    "SOURCES",
    "ErrorSources",
    "TiltBudget",
    "PointBudget",
    "ReconstructionBudget",
    "tilt_gradient",
    "tilt_sigma",
    "point_budget",
    "paper_model_error",
    "tilt_method_bias",
    "d_sigma_to_halve",
    "reconstruction_budget",
    "radial_frames",
    "sigmas_of",
]

#: Names of the error sources, in report order.
SOURCES = ("image", "s1", "d", "s2", "timing", "focal_length", "principal_point")

_UNITS = {
    "image": "m (photo, per axis and frame)",
    "s1": "m per axis",
    "d": "m per axis",
    "s2": "m per axis",
    "timing": "s per frame",
    "focal_length": "m",
    "principal_point": "m per axis",
}


@dataclass(frozen=True)
class ErrorSources:
    """One-sigma errors of every input of the method (SI units).

    Parameters
    ----------
    image : float
        Image measurement sigma (m in the image plane, per coordinate, per frame).
    s1, d, s2 : float
        Position sigma of S1, D and S2 (m, per axis, isotropic, independent).
    timing : float
        Sigma of each frame's time tag (s); moves the station along its velocity.
    focal_length : float
        Sigma of the focal length (m), common to both frames.
    principal_point : float
        Sigma of x0 and of y0 (m), common to both frames.

    >>> ErrorSources(image=2.1e-6, d=0.01).only("d")
    ErrorSources(image=0.0, s1=0.0, d=0.01, s2=0.0, timing=0.0, focal_length=0.0, principal_point=0.0)
    """

    image: float = 0.0
    s1: float = 0.0
    d: float = 0.0
    s2: float = 0.0
    timing: float = 0.0
    focal_length: float = 0.0
    principal_point: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value) and value >= 0):
                raise InputError(
                    f"error source {f.name} = {value!r}: give a finite sigma >= 0 in {_UNITS[f.name]}"
                )
            object.__setattr__(self, f.name, float(value))

    def only(self, name: str) -> "ErrorSources":
        """These sources with every sigma but ``name`` set to zero."""
        if name not in SOURCES:
            raise InputError(f"error source {name!r} is unknown: choose one of {', '.join(SOURCES)}")
        return ErrorSources(**{name: getattr(self, name)})

    def with_(self, **changes) -> "ErrorSources":
        """A copy with some sigmas changed."""
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TiltBudget:
    """The tilt and its first-order sigma.

    Attributes
    ----------
    alpha : float
        Tilt of the method at the nominal points (rad).
    sigma : float
        Its standard deviation (rad).
    gradient : (3, 3) ndarray
        d(alpha)/d(S1), d(alpha)/d(D), d(alpha)/d(S2) as rows (rad/m).
    contributions : dict
        Sigma of alpha (rad) from each source alone (``s1``, ``d``, ``s2``, ``timing``).
    """

    alpha: float
    sigma: float
    gradient: np.ndarray
    contributions: dict


@dataclass(frozen=True)
class PointBudget:
    """First-order covariance of intersected points, total and per source.

    Attributes
    ----------
    points : (N, 3) ndarray
        The points (m, object frame).
    covariance : (N, 3, 3) ndarray
        Total covariance (m^2, object frame).
    by_source : dict of str -> (N, 3, 3) ndarray
        Covariance (m^2, object frame) from each source of :data:`SOURCES` alone.
    frame : (N, 3, 3) ndarray
        ``R_local_from_object`` of each point (identity: object axes).
    tilt : TiltBudget or None
        The tilt's budget when the tilt is coupled.
    alpha_sensitivity : (N, 3) ndarray
        d(P)/d(alpha) (m/rad, object frame): how a tilt error moves each point.

    Convention: local covariance = ``frame @ covariance @ frame.T``; local axes x, y, z
    (z = up for the plan's and the radial frames).
    """

    points: np.ndarray
    covariance: np.ndarray
    by_source: dict
    frame: np.ndarray
    tilt: TiltBudget | None
    alpha_sensitivity: np.ndarray

    def local(self, covariance: np.ndarray | None = None) -> np.ndarray:
        """A covariance (N, 3, 3) turned into the local frames (m^2)."""
        c = self.covariance if covariance is None else covariance
        return self.frame @ c @ np.swapaxes(self.frame, -1, -2)

    @property
    def sigma_local(self) -> np.ndarray:
        """Total sigma (N, 3) along the local x, y, z (m)."""
        return sigmas_of(self.local())

    def sigma_local_by_source(self) -> dict:
        """``{source: (N, 3) sigma in the local frame (m)}``."""
        return {k: sigmas_of(self.local(c)) for k, c in self.by_source.items()}

    @property
    def sigma_xy(self) -> np.ndarray:
        """Horizontal sigma sqrt(sigma_x^2 + sigma_y^2) (N,) (m)."""
        s = self.sigma_local
        return np.hypot(s[:, 0], s[:, 1])


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1 or not np.all(np.isfinite(p)):
        raise InputError(f"points have shape {p.shape} or non-finite values: expected finite (N, 3) object points (m)")
    return p


def _two_poses(poses) -> tuple[Pose, Pose]:
    poses = check_poses(poses)
    if len(poses) != 2:
        raise InputError(f"the error budget takes exactly 2 poses (the stereo pair), got {len(poses)}")
    return poses[0], poses[1]


def sigmas_of(covariance) -> np.ndarray:
    """Standard deviations (..., 3) of covariances (..., 3, 3): the square roots of the diagonal,
    rounding below zero clipped to 0.

    >>> sigmas_of(np.diag([4.0, 1.0, -1e-30])).tolist()
    [2.0, 1.0, 0.0]
    """
    return np.sqrt(np.clip(np.diagonal(covariance, axis1=-2, axis2=-1), 0.0, None))


def _pair_inputs(points, poses, sources, tilt_coupled: bool, d) -> tuple[np.ndarray, Pose, Pose, np.ndarray | None]:
    """The checked inputs of a point budget (analytic or Monte Carlo): points (N, 3), the two
    poses, and D (3,) when the tilt is coupled (None otherwise)."""
    P = _points(points)
    pose1, pose2 = _two_poses(poses)
    if not isinstance(sources, ErrorSources):
        raise InputError(f"sources is a {type(sources).__name__}: give an ErrorSources")
    if not tilt_coupled:
        return P, pose1, pose2, None
    if d is None:
        raise InputError("tilt_coupled=True needs d, the auxiliary point D (m); or give tilt_coupled=False")
    return P, pose1, pose2, check_vector3("d", d)


def radial_frames(points) -> np.ndarray:
    """``R_local_from_object`` (N, 3, 3): x east, y north, z up of planet-centred points.

    Convention: the product frame of :class:`monostereo.planet.LocalTangentFrame` on a
    sphere (rows are the local axes in the planet-fixed frame, +Z the pole); at a pole
    east is taken along +Y.
    """
    p = _points(points)
    up = p / np.linalg.norm(p, axis=1, keepdims=True)
    east = np.cross([0.0, 0.0, 1.0], up)
    n = np.linalg.norm(east, axis=1, keepdims=True)
    east = np.where(n > 1e-12, east / np.where(n > 0, n, 1.0), [0.0, 1.0, 0.0])
    north = np.cross(up, east)
    return np.stack([east, north, up], axis=-2)


def _frames(frame, n: int, points) -> np.ndarray:
    if frame is None:
        return np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    if isinstance(frame, str):
        if frame != "radial":
            raise InputError(f"frame = {frame!r}: give None (object axes), 'radial' or R_local_from_object (3,3)/(N,3,3)")
        return radial_frames(points)
    f = np.asarray(frame, dtype=float)
    if f.shape == (3, 3):
        f = np.broadcast_to(f, (n, 3, 3)).copy()
    if f.shape != (n, 3, 3) or not np.all(np.isfinite(f)):
        raise InputError(f"frame has shape {f.shape}: expected R_local_from_object (3, 3) or ({n}, 3, 3)")
    return f


# --------------------------------------------------------------------------------------------
# the tilt
# --------------------------------------------------------------------------------------------
def tilt_gradient(s1, d, s2, *, method: str = "parabola", mu=None, step: float | None = None,
                  times=None) -> tuple[float, np.ndarray]:
    """The tilt alpha (rad) and its gradient with respect to S1, D, S2 (rad/m).

    Central differences of :func:`~monostereo.geometry.trajectory.tilt_from_three_points`
    with a ``step`` (m) per coordinate, by default 1e-6 of the chord c (1 cm for c = 10 km,
    1 um for a laboratory chord of 1 m): the truncation error (~ (step / c)^2) and the
    rounding error (~ eps |S| / (c step) relative) both stay below 1e-8 of the gradient.

    Returns
    -------
    alpha : float
        Tilt (rad) at the nominal points.
    gradient : (3, 3) ndarray
        Rows d(alpha)/d(S1), d(alpha)/d(D), d(alpha)/d(S2) (rad/m).

    Convention: alpha as in :mod:`monostereo.geometry.trajectory` (positive turns the
    camera's +X towards -Z about +Y); positions in any Cartesian frame (planet-centred for
    ``kepler``).

    >>> R, th = 1.0e6, 0.01
    >>> pts = [[R * np.sin(a), 0.0, R * np.cos(a)] for a in (-th / 2, 0.0, th / 2)]
    >>> alpha, g = tilt_gradient(*pts, method="circle")
    >>> round(alpha, 12), round(float(g[1, 2] * (2 * R * np.sin(th / 2)) / 8), 3)
    (0.01, 1.0)
    """
    pts = np.stack([check_vector3("s1", s1), check_vector3("d", d), check_vector3("s2", s2)])
    if step is None:
        step = 1e-6 * float(np.linalg.norm(pts[2] - pts[0]))
    if not (math.isfinite(step) and step > 0):
        raise InputError(
            f"step = {step!r}: give a positive finite-difference step in metres (e.g. 1e-6 of the chord), "
            "or check that S1 and S2 differ"
        )

    def alpha_of(p):  # with times, kepler is the Lambert conic of S1, S2: D does not enter (paper §2.7)
        return tilt_from_three_points(p[0], p[1], p[2], method=method, mu=mu, times=times).alpha

    alpha = alpha_of(pts)
    grad = np.empty((3, 3))
    for i in range(3):
        for k in range(3):
            plus, minus = pts.copy(), pts.copy()
            plus[i, k] += step
            minus[i, k] -= step
            grad[i, k] = (alpha_of(plus) - alpha_of(minus)) / (2 * step)
    return float(alpha), grad


def tilt_sigma(s1, d, s2, sources: ErrorSources, *, method: str = "parabola", mu=None, velocities=None,
               times=None) -> TiltBudget:
    """First-order sigma of the tilt from the position (and timing) errors of S1, D, S2.

    Parameters
    ----------
    s1, d, s2 : (3,) array_like
        Nominal trajectory points (m).
    sources : ErrorSources
        Uses ``s1``, ``d``, ``s2`` (m per axis) and ``timing`` (s).
    method : {"auto", "parabola", "circle", "kepler"}
        ``"auto"``: the most precise reading (:func:`monostereo.budget.readings.choose_tilt`).
    mu : float, optional
        GM (m^3/s^2), for ``kepler``.
    velocities : (2, 3) array_like, optional
        Velocities at S1 and S2 (m/s); required when ``sources.timing > 0``.
    times : (3,) array_like, optional
        Times of S1, D, S2 (s): ``kepler`` is then the Lambert conic (D only checks it).

    Returns
    -------
    TiltBudget

    Convention: alpha of :mod:`monostereo.geometry.trajectory`; per-axis isotropic sigmas.

    paper §2.6: d(alpha)/dD ~ 8 / c for D at the middle of a chord c, so 1 cm on a 10 km
    chord gives 8e-6 rad.
    """
    if not isinstance(sources, ErrorSources):
        raise InputError(f"sources is a {type(sources).__name__}: give an ErrorSources")
    method = resolve_method(method, s1, d, s2, sources, mu=mu, times=times)
    alpha, g = tilt_gradient(s1, d, s2, method=method, mu=mu, times=times)
    contrib = {
        "s1": sources.s1 * float(np.linalg.norm(g[0])),
        "d": sources.d * float(np.linalg.norm(g[1])),
        "s2": sources.s2 * float(np.linalg.norm(g[2])),
        "timing": 0.0,
    }
    if sources.timing > 0:
        v = _velocities(velocities)
        contrib["timing"] = sources.timing * math.hypot(float(g[0] @ v[0]), float(g[2] @ v[1]))
    sigma = math.sqrt(sum(c * c for c in contrib.values()))
    return TiltBudget(alpha=alpha, sigma=sigma, gradient=g, contributions=contrib)


def resolve_method(method: str, s1, d, s2, sources: ErrorSources, *, mu=None, times=None) -> str:
    """``method``, or for ``"auto"`` the reading :func:`monostereo.budget.readings.choose_tilt`
    picks with these sigmas (the budget's own figures)."""
    if method != "auto":
        return method
    from monostereo.budget.readings import choose_tilt

    return choose_tilt(s1, d, s2, sigma_s1=sources.s1, sigma_d=sources.d, sigma_s2=sources.s2, mu=mu,
                       times=times).method


def _velocities(velocities) -> np.ndarray:
    if velocities is None:
        raise InputError(
            "a timing sigma > 0 needs the velocities at S1 and S2: give velocities=(v1, v2) in m/s "
            "(or times, from which the trajectory's quadratic in t gives them), or timing=0"
        )
    v = np.asarray(velocities, dtype=float)
    if v.shape != (2, 3) or not np.all(np.isfinite(v)):
        raise InputError(f"velocities have shape {v.shape}: expected (2, 3) finite m/s (at S1 and at S2)")
    return v


# --------------------------------------------------------------------------------------------
# the points
# --------------------------------------------------------------------------------------------
def _alpha_jacobian(points: np.ndarray, pose: Pose, J_point: np.ndarray) -> np.ndarray:
    """d(photo)/d(delta) (N, 2) for R -> R @ Ry(delta), from the core's point Jacobian.

    p_cam = Ry(delta)^T R^T (P - S) gives dp_cam/d(delta) = (-p_z, 0, p_x); the core's
    J_point = d(photo)/dp_cam @ R^T, so d(photo)/dp_cam = J_point @ R.
    """
    p = pose.camera_from_object(points)
    dp = np.stack([-p[:, 2], np.zeros(len(p)), p[:, 0]], axis=-1)
    return np.einsum("nij,jk,nk->ni", J_point, pose.rotation, dp)


def point_budget(
    points,
    camera: Camera,
    poses,
    sources: ErrorSources,
    *,
    d=None,
    method: str = "parabola",
    mu=None,
    velocities=None,
    tilt_coupled: bool = True,
    frame=None,
    times=None,
) -> PointBudget:
    """First-order covariance of the points intersected from a stereo pair, per source.

    Parameters
    ----------
    points : (N, 3) array_like
        The (true or reconstructed) object points (m), in front of both cameras.
    camera : Camera
        The camera (undistorted or not: the core's Jacobians include the distortion).
    poses : (Pose, Pose)
        The two frames; their projection centres are S1 and S2.
    sources : ErrorSources
    d : (3,) array_like, optional
        The auxiliary point D (m); required when ``tilt_coupled``.
    method : {"auto", "parabola", "circle", "kepler"}
        Curve method for the tilt (``"auto"``: the most precise reading).
    times : (3,) array_like, optional
        Times of S1, D, S2 (s), for ``kepler`` (Lambert) and ``"auto"``.
    mu : float, optional
        GM (m^3/s^2) for ``kepler``.
    velocities : (2, 3) array_like, optional
        Velocities (m/s) at S1 and S2; required when ``sources.timing > 0``.
    tilt_coupled : bool
        True (the one-camera method): camera 2's attitude comes from the tilt of S1, D, S2,
        so their errors also turn camera 2. False: both attitudes are known (e.g. star
        trackers, the ``inertial`` law), D plays no part.
    frame : None, "radial" or array
        ``R_local_from_object`` (3, 3) or (N, 3, 3) for the local sigmas; None = object
        axes; "radial" = east/north/up of planet-centred points.

    Returns
    -------
    PointBudget

    Convention: see the module docstring (tilt error turns camera 2 about its own +Y;
    frame 1 is the attitude reference). Photo coordinates in m, x right, y up.
    """
    P, pose1, pose2, d = _pair_inputs(points, poses, sources, tilt_coupled, d)
    N = P.shape[0]
    J1, K1 = projection_jacobians(P, pose1, camera)
    J2, K2 = projection_jacobians(P, pose2, camera)
    J = np.concatenate([J1, J2], axis=1)  # (N, 4, 3)
    Ninv = np.linalg.inv(np.swapaxes(J, 1, 2) @ J)
    A = Ninv @ np.swapaxes(J, 1, 2)  # (N, 3, 4)
    zeros = np.zeros((N, 2, 3))
    col_s1 = np.concatenate([K1[:, :, :3], zeros], axis=1)  # (N, 4, 3)
    col_s2 = np.concatenate([zeros, K2[:, :, :3]], axis=1)
    col_d = np.zeros((N, 4, 3))
    j_alpha = np.concatenate([np.zeros((N, 2)), _alpha_jacobian(P, pose2, J2)], axis=1)  # (N, 4)
    tilt = None
    if tilt_coupled:
        tilt = tilt_sigma(pose1.position, d, pose2.position, sources, method=method, mu=mu,
                          velocities=velocities if sources.timing > 0 else None, times=times)
        g = tilt.gradient
        col_s1 = col_s1 + j_alpha[:, :, None] * g[0][None, None, :]
        col_d = j_alpha[:, :, None] * g[1][None, None, :]
        col_s2 = col_s2 + j_alpha[:, :, None] * g[2][None, None, :]
    by_source = {}

    def cov_of(cols, sigma):
        M = A @ cols
        return sigma**2 * (M @ np.swapaxes(M, 1, 2))

    by_source["image"] = sources.image**2 * Ninv
    by_source["s1"] = cov_of(col_s1, sources.s1)
    by_source["d"] = cov_of(col_d, sources.d)
    by_source["s2"] = cov_of(col_s2, sources.s2)
    if sources.timing > 0:
        v = _velocities(velocities)
        col_t = np.stack([col_s1 @ v[0], col_s2 @ v[1]], axis=-1)  # (N, 4, 2)
        by_source["timing"] = cov_of(col_t, sources.timing)
    else:
        by_source["timing"] = np.zeros((N, 3, 3))
    x0, y0 = camera.principal_point
    xy = np.concatenate([project(P, pose1, camera), project(P, pose2, camera)], axis=1)  # (N, 4)
    col_f = np.stack([(xy[:, 0] - x0) / camera.fx, (xy[:, 1] - y0) / camera.fy,
                      (xy[:, 2] - x0) / camera.fx, (xy[:, 3] - y0) / camera.fy], axis=-1)[:, :, None]
    by_source["focal_length"] = cov_of(col_f, sources.focal_length)
    col_pp = np.broadcast_to(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]), (N, 4, 2))
    by_source["principal_point"] = cov_of(col_pp, sources.principal_point)
    total = sum(by_source.values())
    sens = -(A @ j_alpha[:, :, None])[:, :, 0]
    return PointBudget(points=P, covariance=total, by_source=by_source, frame=_frames(frame, N, P), tilt=tilt,
                       alpha_sensitivity=sens)


# --------------------------------------------------------------------------------------------
# systematic errors
# --------------------------------------------------------------------------------------------
def paper_model_error(points, camera: Camera, poses) -> np.ndarray:
    """Error (N, 3) (m, object frame) of the paper's model on exact image coordinates.

    The points are projected exactly into both frames, then intersected in the conventional
    frame of S1 (origin S1, axes those of camera 1) with ``model="paper"`` (the simplified
    cosines of eqs. (13), (14), paper §2.1); the result minus the true point, turned back to
    the object frame. The rigorous model's error on the same data is zero to rounding.

    Raises
    ------
    InputError
        When camera 2 is not camera 1 turned about camera 1's Y axis only (the paper's
        one-angle model does not apply).

    Convention: conventional frame = camera 1's frame moved to S1 (x along the motion,
    z along the vertical, the camera looking along -z); R_object_from_camera of the poses.
    """
    P = _points(points)
    pose1, pose2 = _two_poses(poses)
    R1 = pose1.rotation
    conv = [Pose(np.zeros(3), np.eye(3)), Pose(R1.T @ (pose2.position - pose1.position), R1.T @ pose2.rotation)]
    P_conv = (P - pose1.position) @ R1
    xy = project(P_conv, conv, camera)
    res = intersect(xy, conv, camera, model="paper")
    return (res.xyz - P_conv) @ R1.T


def tilt_method_bias(s1, d, s2, true_tilt: float, *, method: str, mu=None) -> float:
    """Systematic tilt error (rad): the method's alpha at the exact points minus the true tilt.

    On a circular arc with D at the middle, ``parabola`` gives 2 atan(2 tan(theta / 4)),
    i.e. about -theta^3 / 16; ``circle`` and ``kepler`` are exact.
    """
    return float(tilt_from_three_points(s1, d, s2, method=method, mu=mu).alpha - true_tilt)


def d_sigma_to_halve(sigma_z: float, sigma_z_from_d: float, d_sigma: float) -> float | None:
    """The D sigma (m) that halves a height sigma, or None when no D sigma can.

    With sigma_Z^2 = rest^2 + (k s_D)^2, halving needs rest <= sigma_Z / 2; then
    ``s_D' = s_D sqrt(1 - 0.75 sigma_Z^2 / sigma_Z,D^2)``.

    >>> round(d_sigma_to_halve(10.0, 10.0, 0.01), 6)
    0.005
    >>> d_sigma_to_halve(10.0, 1.0, 0.01) is None
    True
    """
    if sigma_z_from_d <= 0 or d_sigma <= 0:
        return None
    k2 = 1.0 - 0.75 * sigma_z**2 / sigma_z_from_d**2
    if k2 <= 0:
        return None
    return float(d_sigma * math.sqrt(k2))


# --------------------------------------------------------------------------------------------
# the budget of a reconstruction (called by the reconstruction report)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReconstructionBudget:
    """Contributions per source to sigma_Z of a reconstruction (see :func:`reconstruction_budget`).

    Attributes
    ----------
    sources : ErrorSources
    method : str
    tilt : TiltBudget or None
    points : (N, 3) ndarray
        The points (object frame, m); ``points[0]`` is the reference point.
    sigma_z : (N,) ndarray
        Total sigma of the local z (height) (m).
    sigma_xyz : (N, 3) ndarray
        Total sigma along the local x, y, z (m).
    sigma_z_by_source : dict of str -> (N,) ndarray
        sigma_Z (m) from each source alone.
    dominant_source : str
        The source with the largest RMS sigma_Z over the points.
    d_sigma_to_halve_sigma_z_m : float or None
        The D sigma (m) that would halve the RMS sigma_Z; None when D is not the limit
        (the other sources alone exceed half of it) or D is not used.
    point_budget : PointBudget
        The full covariances.
    """

    sources: ErrorSources
    method: str
    tilt: TiltBudget | None
    points: np.ndarray
    sigma_z: np.ndarray
    sigma_xyz: np.ndarray
    sigma_z_by_source: dict
    dominant_source: str
    d_sigma_to_halve_sigma_z_m: float | None
    point_budget: PointBudget = field(repr=False)

    def report_table(self) -> dict:
        """``{source: {"sigma_z_m", "sigma_z_rms_m", "sigma_xy_m"}}`` for ``ReportInputs.budget``.

        sigma_z_m and sigma_xy_m at the reference point, sigma_z_rms_m over all points (m).
        """
        by = self.point_budget.sigma_local_by_source()
        return {
            k: {
                "sigma_z_m": float(self.sigma_z_by_source[k][0]),
                "sigma_z_rms_m": float(np.sqrt(np.mean(self.sigma_z_by_source[k] ** 2))),
                "sigma_xy_m": float(np.hypot(by[k][0, 0], by[k][0, 1])),
            }
            for k in SOURCES
        }

    def summary(self) -> dict:
        """JSON-ready summary: at the reference point and RMS over all points (SI keys)."""
        rms = {k: float(np.sqrt(np.mean(v**2))) for k, v in self.sigma_z_by_source.items()}
        return {
            "method": self.method,
            "sources": self.sources.as_dict(),
            "sigma_alpha_rad": None if self.tilt is None else self.tilt.sigma,
            "sigma_x_m": float(self.sigma_xyz[0, 0]),
            "sigma_y_m": float(self.sigma_xyz[0, 1]),
            "sigma_z_m": float(self.sigma_z[0]),
            "sigma_z_by_source_m": {k: float(v[0]) for k, v in self.sigma_z_by_source.items()},
            "sigma_z_rms_m": float(np.sqrt(np.mean(self.sigma_z**2))),
            "sigma_z_rms_by_source_m": rms,
            "dominant_source": self.dominant_source,
            "d_sigma_to_halve_sigma_z_m": self.d_sigma_to_halve_sigma_z_m,
            "n_points": int(self.points.shape[0]),
        }


def reconstruction_budget(
    camera: Camera,
    poses,
    s1,
    d,
    s2,
    *,
    sources: ErrorSources | None = None,
    image_sigma_px: float | None = None,
    method: str = "auto",
    points=None,
    frame="radial",
    mu=None,
    velocities=None,
    times=None,
    tilt_coupled: bool = True,
) -> ReconstructionBudget:
    """The error budget of a reconstruction: sigma_Z per source, dominant source, D to halve it.

    Parameters
    ----------
    camera : Camera
        Needs ``pixel_pitch`` when ``image_sigma_px`` is given.
    poses : (Pose, Pose)
        The stereo pair (object frame; projection centres at S1 and S2).
    s1, d, s2 : (3,) array_like
        The trajectory points used for the tilt (m, same frame). ``s1``/``s2`` are the
        projection centres; they must match the poses to 1e-4 of the base (1 m for 10 km).
    sources : ErrorSources, optional
        The one-sigma errors (SI). Default: all zero except the image sigma.
    image_sigma_px : float, optional
        Image sigma in pixels; overrides ``sources.image`` (converted with the pixel pitch).
    method : {"auto", "parabola", "circle", "kepler"}
        ``"auto"`` (default): the most precise reading with these sigmas and times
        (:func:`monostereo.budget.readings.choose_tilt`).
    points : (N, 3) array_like
        Reconstructed points (m, object frame), ``points[0]`` the reference (e.g. the
        point nearest the centre of the overlap), the rest a grid or all points.
    frame : "radial", None or array
        Local frame for sigma_Z: "radial" (east/north/up, planet-centred points; the
        default), None (object axes: z of the object frame) or ``R_local_from_object``
        (3, 3) or (N, 3, 3), e.g. ``LocalTangentFrame.R_fixed_from_local.T``.
    mu : float, optional
        GM (m^3/s^2), for ``kepler``.
    velocities : (2, 3) array_like, optional
        Velocities at S1 and S2 (m/s) for the timing sigma; or give ``times``.
    times : (3,) array_like, optional
        Times of S1, D, S2 (s): velocities from the trajectory's quadratic in time.
    tilt_coupled : bool
        See :func:`point_budget`.

    Returns
    -------
    ReconstructionBudget
        ``.summary()`` gives a JSON-ready dict.

    Convention: object frame of the poses; R_object_from_camera = Rx(omega) Ry(phi)
    Rz(kappa); the tilt error turns camera 2 about its own +Y (module docstring).
    """
    pose1, pose2 = _two_poses(poses)
    s1, d, s2 = check_vector3("s1", s1), check_vector3("d", d), check_vector3("s2", s2)
    tol = 1e-4 * float(np.linalg.norm(s2 - s1))
    for name, s, p in (("s1", s1, pose1), ("s2", s2, pose2)):
        gap = float(np.linalg.norm(s - p.position))
        if gap > tol:
            raise InputError(
                f"{name} = {s.tolist()} is {gap:.3g} m from the projection centre of its pose "
                f"{p.position.tolist()}: give the trajectory points of the two frames"
            )
    sources = ErrorSources() if sources is None else sources
    if not isinstance(sources, ErrorSources):
        raise InputError(f"sources is a {type(sources).__name__}: give an ErrorSources")
    if image_sigma_px is not None:
        if not (math.isfinite(image_sigma_px) and image_sigma_px >= 0):
            raise InputError(f"image_sigma_px = {image_sigma_px!r}: give a finite sigma >= 0 in pixels (e.g. 0.3)")
        if camera.pixel_pitch is None:
            raise InputError("image_sigma_px needs the camera's pixel_pitch: give Camera(..., pixel_pitch=7e-6) or sources.image in m")
        pitch = camera.pitch_m
        sources = sources.with_(image=image_sigma_px * pitch)
    if velocities is None and times is not None:
        tilt_t = tilt_from_three_points(s1, d, s2, method="parabola", times=times)
        velocities = np.stack([tilt_t.velocity_s1, tilt_t.velocity_s2])
    if points is None:
        raise InputError(
            "reconstruction_budget needs points=(N, 3) object points (m): the reconstructed points, the "
            "reference point first"
        )
    method = resolve_method(method, s1, d, s2, sources, mu=mu, times=times)
    pb = point_budget(points, camera, (pose1, pose2), sources, d=d, method=method, mu=mu,
                      velocities=velocities, tilt_coupled=tilt_coupled, frame=frame, times=times)
    sig = pb.sigma_local
    by = {k: v[:, 2] for k, v in pb.sigma_local_by_source().items()}
    rms = {k: float(np.sqrt(np.mean(v**2))) for k, v in by.items()}
    dominant = max(rms, key=rms.get)
    total_rms = float(np.sqrt(np.mean(sig[:, 2] ** 2)))
    half = d_sigma_to_halve(total_rms, rms["d"], sources.d) if tilt_coupled else None
    return ReconstructionBudget(sources=sources, method=method, tilt=pb.tilt, points=pb.points, sigma_z=sig[:, 2],
                                sigma_xyz=sig, sigma_z_by_source=by, dominant_source=dominant,
                                d_sigma_to_halve_sigma_z_m=half, point_budget=pb)
