"""Monte Carlo of the error budget: the analytic sigmas checked by simulation.

Each trial perturbs every input the method uses, exactly as the analytic budget models it,
and repeats the whole computation without linearising:

1. image coordinates: the exact projections plus Gaussian noise (``sources.image``, m);
2. S1, D, S2: Gaussian position errors per axis; S1 and S2 also move along their
   velocities by their timing errors;
3. the tilt is recomputed from the perturbed S1, D, S2 by the curve method and camera 2's
   attitude rebuilt from it (``R2 -> R2 @ Ry(alpha_trial - alpha_true)``): this is how D's
   error reaches the heights;
4. the focal length and the principal point assumed by the estimator are perturbed;
5. the point is intersected with the optimal (minimum reprojection error) estimator:
   the rigorous linear solution (sum of ``I - d d^T`` over the rays) and Gauss-Newton.

Trials run in chunks (default 50 000), so that 10^6 trials fit in a few hundred MB; the
errors are accumulated as sums and cross-products. Runs are reproducible: the same seed and
chunk size give the same numbers.

The per-trial tilt and intersection are batched numpy versions of
:func:`~monostereo.geometry.trajectory.tilt_from_three_points` (without ``vertical`` and
``times``) and of ``intersect(model="optimal")``; a camera with lens distortion is projected
with it and the measured coordinates undistorted by the same model before the intersection
(as the pipeline does), so the Monte Carlo and the analytic budget model the same camera. The
tests check both against the core to rounding.

Convention: object frame of the poses; ``R_object_from_camera = Rx(omega) Ry(phi)
Rz(kappa)``; photo x right, y up (m); the camera looks along -Z; alpha positive turns +X
towards -Z about +Y (camera 2's own Y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from monostereo.budget.analytic import ErrorSources, _frames, _pair_inputs, _velocities, sigmas_of
from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import project
from monostereo.geometry.rotation import ry
from monostereo.geometry.trajectory import METHODS, tilt_from_three_points

__all__ = ["MonteCarloResult", "monte_carlo", "tilt_batch", "intersect_batch", "DEFAULT_CHUNK"]

#: Trials per chunk: ~40 MB of work arrays per chunk and point.
DEFAULT_CHUNK = 50_000


# --------------------------------------------------------------------------------------------
# batched tilt
# --------------------------------------------------------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def tilt_batch(s1, d, s2, *, method: str = "parabola") -> np.ndarray:
    """The tilt alpha (rad) of many triples (T, 3) at once, as ``tilt_from_three_points``.

    Parameters
    ----------
    s1, d, s2 : (T, 3) arrays
        Trajectory points (m); planet-centred for ``kepler``.
    method : {"parabola", "circle", "kepler"}
        ``parabola``: axis perpendicular to the chord (no ``vertical``); ``kepler``: Gibbs'
        method (no times), tangents of the conic at S1 and S2.

    Returns
    -------
    (T,) ndarray
        alpha (rad), positive when the path curves away from the side of D (down to the
        planet), as :func:`~monostereo.geometry.trajectory.tilt_from_three_points`.

    No degeneracy checks: give triples close to a valid nominal geometry (the Monte Carlo
    checks its nominal triple with the core first).

    Convention: alpha = signed turn from the tangent at S1 to the tangent at S2 about the
    conventional +Y (the orbit normal of a path curving down); any Cartesian frame.

    >>> th = 0.01
    >>> pts = [np.array([[1e6 * np.sin(a), 0.0, 1e6 * np.cos(a)]]) for a in (-th / 2, 0.0, th / 2)]
    >>> float(np.round(tilt_batch(*pts, method="circle")[0], 12))
    0.01
    """
    s1, d, s2 = (np.asarray(a, dtype=float) for a in (s1, d, s2))
    if method not in METHODS:
        raise InputError(f"method = {method!r} is unknown: choose one of {', '.join(METHODS)}")
    if method == "circle":
        a, b = s1 - d, s2 - d
        # the inscribed angle at D is pi - alpha/2
        return 2.0 * np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), -_dot(a, b))
    if method == "parabola":
        chord = s2 - s1
        c = np.linalg.norm(chord, axis=-1)
        e_u = chord / c[..., None]
        normal = _unit(np.cross(d - s1, chord))
        e_w = np.cross(normal, e_u)  # in the plane, perpendicular to the chord, away from D
        u1 = _dot(d - s1, e_u)
        w1 = _dot(d - s1, e_w)
        A = (w1 / u1) / (u1 - c)  # w = A u^2 + B u through S1 (0, 0), D (u1, w1), S2 (c, 0)
        B = w1 / u1 - A * u1
        return np.arctan(2 * A * c + B) - np.arctan(B)
    # kepler: Gibbs' velocity at D, then the conic tangents h_hat x (r_hat + e) at S1 and S2
    n1, n2, n3 = (np.linalg.norm(r, axis=-1)[..., None] for r in (s1, d, s2))
    N = n1 * np.cross(d, s2) + n2 * np.cross(s2, s1) + n3 * np.cross(s1, d)
    D = np.cross(s1, d) + np.cross(d, s2) + np.cross(s2, s1)
    S = s1 * (n2 - n3) + d * (n3 - n1) + s2 * (n1 - n2)
    v = (np.cross(D, d) / n2 + S) / np.sqrt(_dot(N, D))[..., None]  # velocity / sqrt(mu)
    h = np.cross(d, v)
    e = np.cross(v, h) - d / n2
    h_hat = _unit(h)
    t1 = np.cross(h_hat, s1 / n1 + e)
    t2 = np.cross(h_hat, s2 / n3 + e)
    return np.arctan2(_dot(np.cross(t1, t2), h_hat), _dot(t1, t2))


# --------------------------------------------------------------------------------------------
# batched optimal intersection
# --------------------------------------------------------------------------------------------
def intersect_batch(xy, S, R, focal_length, principal_point, *, iterations: int = 3) -> np.ndarray:
    """Optimal intersection of two-or-more-ray points, every trial with its own orientation.

    Parameters
    ----------
    xy : (T, F, M, 2) array
        Measured photo coordinates (m) of M points in F frames, T trials.
    S : (T, F, 3) array
        Projection centres (m).
    R : (T, F, 3, 3) array
        R_object_from_camera.
    focal_length : (T,) array
        Focal length (m) assumed in each trial.
    principal_point : (T, 2) array
        (x0, y0) (m) assumed in each trial.
    iterations : int
        Gauss-Newton iterations on the reprojection error after the linear start.

    Returns
    -------
    (T, M, 3) ndarray
        Points (m).

    The undistorted pinhole of :class:`~monostereo.geometry.camera.Camera` (image vector
    ``(x̄, ȳ, -f)``), like ``intersect(model="optimal")`` with equal weights.

    Convention: R_object_from_camera (active, Rx Ry Rz); photo x right, y up (m); the
    camera looks along -Z.
    """
    xy = np.asarray(xy, float)
    f = np.asarray(focal_length, float)[:, None, None]
    x0 = np.asarray(principal_point, float)[:, None, None, :]
    origin = S[:, :1, :]  # work relative to the first centre: keeps ~1e-10 relative precision
    Sr = S - origin
    uv = (xy - x0) / f[..., None]  # (T, F, M, 2)
    d_cam = np.concatenate([uv, -np.ones(uv.shape[:-1] + (1,))], axis=-1)
    d = _unit(np.einsum("tfij,tfmj->tfmi", R, d_cam))
    P = np.eye(3) - d[..., :, None] * d[..., None, :]  # (T, F, M, 3, 3)
    A = P.sum(axis=1)
    b = np.einsum("tfmij,tfj->tmi", P, Sr)
    X = np.linalg.solve(A, b[..., None])[..., 0]  # (T, M, 3)
    for _ in range(iterations):
        r = X[:, None, :, :] - Sr[:, :, None, :]  # (T, F, M, 3)
        p = np.einsum("tfji,tfmj->tfmi", R, r)  # R^T r
        depth = -p[..., 2]
        u = p[..., 0] / depth
        v = p[..., 1] / depth
        res = np.stack([uv[..., 0] - u, uv[..., 1] - v], axis=-1) * f[..., None]  # (T, F, M, 2)
        c0, c1, c2 = R[..., :, 0][:, :, None], R[..., :, 1][:, :, None], R[..., :, 2][:, :, None]
        Ju = (c0 + u[..., None] * c2) / depth[..., None]
        Jv = (c1 + v[..., None] * c2) / depth[..., None]
        J = np.stack([Ju, Jv], axis=-2) * f[..., None, None]  # (T, F, M, 2, 3)
        H = np.einsum("tfmki,tfmkj->tmij", J, J)
        g = np.einsum("tfmki,tfmk->tmi", J, res)
        X = X + np.linalg.solve(H, g[..., None])[..., 0]
    return X + origin


def _undistort_batch(camera: Camera, xy: np.ndarray, f: np.ndarray, pp: np.ndarray) -> np.ndarray:
    """Measured photo coordinates (T, F, M, 2) -> undistorted, each trial with its assumed f and (x0, y0).

    The camera's own model (:meth:`~monostereo.geometry.camera.Distortion.remove`), as the
    pipeline's intersection sees it; only the assumed intrinsics change per trial.
    """
    ft = f[:, None, None]
    x0, y0 = pp[:, None, None, 0], pp[:, None, None, 1]
    u, v = camera.distortion.remove((xy[..., 0] - x0) / ft, (xy[..., 1] - y0) / ft)
    return np.stack([x0 + ft * u, y0 + ft * v], axis=-1)


# --------------------------------------------------------------------------------------------
# the Monte Carlo
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MonteCarloResult:
    """Statistics of the simulated errors.

    Attributes
    ----------
    trials : int
    seed : int
    alpha_mean_error, sigma_alpha : float
        Mean and standard deviation of alpha_trial - alpha_true (rad).
    mean_error : (M, 3) ndarray
        Mean point error in the local frames (m): the bias (e.g. of the curve method).
    covariance : (M, 3, 3) ndarray
        Covariance of the point errors in the local frames (m^2).

    Convention: local frames as given to :func:`monte_carlo` (rows = local axes).
    """

    trials: int
    seed: int
    alpha_mean_error: float
    sigma_alpha: float
    mean_error: np.ndarray
    covariance: np.ndarray

    @property
    def sigma_local(self) -> np.ndarray:
        """Sigma (M, 3) along the local x, y, z (m) (rounding below zero clipped)."""
        return sigmas_of(self.covariance)


def monte_carlo(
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
    true_tilt: float | None = None,
    frame=None,
    trials: int = 10_000,
    seed: int = 0,
    chunk: int = DEFAULT_CHUNK,
    progress: Callable[[int, int], None] | None = None,
) -> MonteCarloResult:
    """Simulate the error budget of :func:`~monostereo.budget.analytic.point_budget`.

    Parameters
    ----------
    points, camera, poses, sources, d, method, mu, velocities, tilt_coupled, frame
        As for :func:`~monostereo.budget.analytic.point_budget` (the camera's distortion is
        modelled; square pixels; M points, a few).
    true_tilt : float, optional
        The true relative turn of camera 2 (rad). Default: the method's alpha at the nominal
        points (no method bias); give the true tilt to see the method's bias in
        ``mean_error``.
    trials : int
        Number of trials (>= 100).
    seed : int
        Seed of ``numpy.random.default_rng``.
    chunk : int
        Trials per chunk (memory ~ 800 bytes per trial and point).
    progress : callable, optional
        ``progress(done, total)`` after each chunk (the CLI passes a progress bar).

    Returns
    -------
    MonteCarloResult

    Convention: object frame of the poses, local frames for the statistics;
    R2 -> R2 @ Ry(alpha_trial - alpha_true).
    """
    P, pose1, pose2, dn = _pair_inputs(points, poses, sources, tilt_coupled, d)
    if abs(camera.fy - camera.fx) > 1e-12 * camera.fx:
        raise InputError(f"focal_length_y = {camera.fy!r} m differs from focal_length = {camera.fx!r} m: the Monte "
                         "Carlo models square-pixel (metric) cameras; use the analytic budget for an anamorphic one")
    if not (isinstance(trials, (int, np.integer)) and trials >= 100):
        raise InputError(f"trials = {trials!r}: give an integer >= 100")
    if not (isinstance(chunk, (int, np.integer)) and chunk >= 1):
        raise InputError(f"chunk = {chunk!r}: give an integer >= 1")
    M = P.shape[0]
    frames = _frames(frame, M, P)
    s1n, s2n = pose1.position, pose2.position
    if tilt_coupled:
        alpha_nominal = tilt_from_three_points(s1n, dn, s2n, method=method, mu=mu).alpha  # validates the geometry
        check = tilt_batch(s1n[None], dn[None], s2n[None], method=method)[0]
        if abs(check - alpha_nominal) > 1e-9 * max(1.0, abs(alpha_nominal)):
            raise InputError(
                f"the batched tilt ({check:.12g} rad) differs from the core's ({alpha_nominal:.12g} rad) at the "
                "nominal points: the Monte Carlo supports only planet-centred, non-degenerate triples"
            )
        alpha_true = alpha_nominal if true_tilt is None else float(true_tilt)
    else:
        alpha_true = 0.0
    v = None
    if sources.timing > 0:
        v = _velocities(velocities)
    xy_true = project(P, [pose1, pose2], camera)  # (2, M, 2)
    x0, y0 = camera.principal_point
    rng = np.random.default_rng(seed)
    sum_e = np.zeros((M, 3))
    sum_ee = np.zeros((M, 3, 3))
    sum_a = 0.0
    sum_aa = 0.0
    done = 0
    while done < trials:
        T = min(chunk, trials - done)
        xy = xy_true[None] + sources.image * rng.standard_normal((T, 2, M, 2))
        s1 = s1n + sources.s1 * rng.standard_normal((T, 3))
        s2 = s2n + sources.s2 * rng.standard_normal((T, 3))
        dd = None if dn is None else dn + sources.d * rng.standard_normal((T, 3))
        if v is not None:
            dt = sources.timing * rng.standard_normal((T, 2))
            s1 = s1 + dt[:, :1] * v[0]
            s2 = s2 + dt[:, 1:] * v[1]
        f = camera.fx + sources.focal_length * rng.standard_normal(T)
        pp = np.array([x0, y0]) + sources.principal_point * rng.standard_normal((T, 2))
        R = np.empty((T, 2, 3, 3))
        R[:, 0] = pose1.rotation
        if tilt_coupled:
            alpha = tilt_batch(s1, dd, s2, method=method)
            R[:, 1] = pose2.rotation @ ry(alpha - alpha_true)
            da = alpha - alpha_true
            sum_a += float(da.sum())
            sum_aa += float(da @ da)
        else:
            R[:, 1] = pose2.rotation
        S = np.stack([s1, s2], axis=1)
        if not camera.distortion.is_zero:  # the estimator removes the lens's distortion with its own intrinsics
            xy = _undistort_batch(camera, xy, f, pp)
        X = intersect_batch(xy, S, R, f, pp)
        e = np.einsum("mij,tmj->tmi", frames, X - P[None])  # local frame
        sum_e += e.sum(axis=0)
        sum_ee += np.einsum("tmi,tmj->mij", e, e)
        done += T
        if progress is not None:
            progress(done, trials)
    mean = sum_e / trials
    cov = (sum_ee - trials * mean[:, :, None] * mean[:, None, :]) / (trials - 1)
    a_mean = sum_a / trials
    a_var = max(0.0, (sum_aa - trials * a_mean**2) / (trials - 1))
    return MonteCarloResult(trials=int(trials), seed=int(seed), alpha_mean_error=a_mean, sigma_alpha=math.sqrt(a_var),
                            mean_error=mean, covariance=cov)
