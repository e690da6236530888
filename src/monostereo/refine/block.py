"""Block adjustment of a strip: all frames' poses and all track points at once (sparse, Schur).

A strip of n frames, observed by tie tracks, is adjusted in one least-squares problem:

unknowns
    per frame a position correction ``dS`` (object axes, m) and an attitude correction ``w``
    (a rotation vector in object axes, rad: ``R = Exp(w) @ R``); optionally the coefficients
    of a smooth attitude model (a polynomial in time per camera angle, the drift); and the
    object coordinates of every track point;
observations
    the photo coordinates of the tracks in every frame, with their sigmas;
priors
    the trajectory positions with their sigmas (per frame, per object axis; ``inf`` frees a
    coordinate), the inertial unit's points between the frames (the paper's D, through the
    quadratic interpolation of the three nearest frames), the attitude law with its sigma (per frame), and for the drift model the
    coefficients with ``drift_sigma`` (a frame's attitude prior is then "law + drift(t)").

The normal equations are solved by Levenberg-Marquardt on the reduced (Schur complement)
system of the pose unknowns: each point is a 3x3 block eliminated exactly, the pose system
is dense (6 n + drift unknowns; a few hundred frames are a few thousand unknowns). The
projection and its Jacobian are the core's (:func:`monostereo.geometry.jacobians.
projection_jacobians`); the attitude Jacobian follows from it, ``d x / d w = J_point [X - S]_x``.

Robustness, in three passes: (1) a Huber-weighted solve (observations by their 2-D
normalised residual, each frame's attitude prior by its 3-D one), so one bad frame cannot
bend the others; (2) the outlier tests: an observation whose normalised residual exceeds
``observation_threshold`` times the robust sigma0 is dropped; a frame whose attitude
(position) prior disagrees with the images by more than ``frame_threshold`` sigmas is
*flagged* and its prior released (the images then fix its pose from its neighbours:
"corrected"); a frame with fewer than ``min_frame_points`` points left cannot be rescued
(:class:`~monostereo.errors.DataError` naming it, or dropped with ``on_unrescued="drop"``);
(3) a final unweighted solve, the tie observations re-weighted by their own a-posteriori
variance factor (Helmert's variance components, the priors' factor held at 1: their sigmas are
the user's) and solved again until it is 1; the inverse normal matrix of that solve is the
covariance of every pose and point (no global factor: sigma0^2 of all residuals would scale the
priors' sigmas with the images').

Convention:
    R = R_object_from_camera (active; docs/conventions.md). A frame's correction ``(dS, w)`` acts as
    ``S = S + dS`` and ``R = Exp(w) @ R`` with ``w`` in object axes. The attitude prior
    residual is ``e = Log(R_prior^T R)`` (a rotation vector in CAMERA axes, rad) minus the
    drift model ``sum_k c_k tau^k`` (``tau`` = time scaled to [-1, 1] over the strip); the
    reported attitude covariance is in camera axes too (``R^T C_w R``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from monostereo.errors import ConvergenceError, DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.jacobians import projection_jacobians
from monostereo.geometry.lsq import (
    back_substitute,
    huber_rho,
    huber_weights,
    levenberg_marquardt,
    point_covariances,
    point_normals,
    robust_sigma_2d,
    schur_reduce,
    solve_reduced,
)
from monostereo.geometry.pose import Pose, as_pose_list
from monostereo.geometry.rotation import attitude_errors  # noqa: F401  (its home; re-exported)

__all__ = ["BlockObservations", "BlockPriors", "BlockAdjustment", "adjust_block", "attitude_errors"]

_NP = 6  # pose unknowns per frame: dS (3), w (3)


@dataclass(frozen=True)
class BlockObservations:
    """Tie observations: one row per (point, frame).

    Attributes
    ----------
    frame : (M,) int
        Frame index (0 .. n_frames - 1).
    point : (M,) int
        Point (track) index (0 .. n_points - 1).
    xy : (M, 2) float
        Measured photo coordinates (m; x right, y up, principal point included).
    sigma : (M,) float
        Standard deviation of each photo coordinate (m).

    Convention: photo coordinates as :func:`monostereo.geometry.pose.project` gives them.
    """

    frame: np.ndarray
    point: np.ndarray
    xy: np.ndarray
    sigma: np.ndarray

    def __post_init__(self):
        f = np.asarray(self.frame)
        p = np.asarray(self.point)
        xy = np.asarray(self.xy, float)
        s = np.broadcast_to(np.asarray(self.sigma, float), f.shape).copy()
        if f.ndim != 1 or p.shape != f.shape or xy.shape != (f.size, 2):
            raise InputError(f"observations: frame {f.shape}, point {p.shape}, xy {xy.shape}: expected (M,), (M,), (M, 2)")
        if f.size and (not np.issubdtype(f.dtype, np.integer) or not np.issubdtype(p.dtype, np.integer)):
            raise InputError("observations: frame and point must be integer indices")
        if not np.all(np.isfinite(xy)):
            raise InputError("observations: xy has NaN or inf: drop unobserved rows first")
        if not (np.all(np.isfinite(s)) and np.all(s > 0)):
            raise InputError("observations: sigma must be finite and > 0 (m), e.g. 0.3 * pixel_pitch")
        object.__setattr__(self, "frame", f.astype(np.int64))
        object.__setattr__(self, "point", p.astype(np.int64))
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "sigma", s)

    @classmethod
    def from_tracks(cls, xy_tracks, sigma) -> "BlockObservations":
        """From an (n_frames, N, 2) track array (NaN = unseen) and a sigma (m, scalar or per frame)."""
        xy_tracks = np.asarray(xy_tracks, float)
        seen = np.all(np.isfinite(xy_tracks), axis=-1)
        f, p = np.nonzero(seen)
        sig = np.broadcast_to(np.asarray(sigma, float), (xy_tracks.shape[0],))[f]
        return cls(f, p, xy_tracks[f, p], sig)

    def __len__(self) -> int:
        return int(self.frame.size)


@dataclass(frozen=True)
class BlockPriors:
    """The a-priori knowledge of the poses.

    Attributes
    ----------
    positions : (n, 3)
        A-priori projection centres (m, object frame): the trajectory.
    position_sigma : (n, 3)
        Their sigmas per object axis (m); ``inf`` frees a coordinate.
    rotations : (n, 3, 3)
        A-priori R_object_from_camera (the attitude law, or the archived attitude).
    attitude_sigma : (n,)
        Sigma of each camera-axis angle of the prior (rad); ``inf`` frees it.
    times : (n,) or None
        Frame times (s), for the drift model.
    drift_degree : int
        Degree of the smooth attitude model (0: none; 1: a rate; 2: rate + acceleration ...). The
        model is ``sum_{k=1..degree} c_k tau^k``: zero at the middle of the strip, where the
        attitude law holds on average (a constant term would leave the strip's roll about
        its nearly straight line of positions to the drift's sigma).
    drift_sigma : float
        Prior sigma of each drift coefficient (rad).
    point_times, point_positions, point_sigma : (K,), (K, 3), (K, 3), optional
        Inertial-unit points between the frames (the paper's D): a position measured at a time
        (s, m, m per object axis). Each is a prior on the trajectory through the frames: the
        quadratic (Lagrange) interpolation of the three frames nearest in time must pass
        through it (on a 7 s frame spacing in a lunar orbit the interpolation is good to ~3 cm).

    Convention: R_object_from_camera, active; sigmas of the angles about the camera axes.
    """

    positions: np.ndarray
    position_sigma: np.ndarray
    rotations: np.ndarray
    attitude_sigma: np.ndarray
    times: np.ndarray | None = None
    drift_degree: int = 0
    drift_sigma: float = 0.0
    point_times: np.ndarray | None = None
    point_positions: np.ndarray | None = None
    point_sigma: np.ndarray | None = None

    @classmethod
    def of(cls, poses, *, position_sigma, attitude_sigma, times=None, drift_degree: int = 0,
           drift_sigma: float = 0.0) -> "BlockPriors":
        """Priors equal to ``poses``, with scalar or per-frame sigmas (m, rad)."""
        poses = as_pose_list(poses)
        n = len(poses)
        ps = np.broadcast_to(np.asarray(position_sigma, float), (n, 3)) if np.ndim(position_sigma) != 1 or \
            np.size(position_sigma) != n else np.repeat(np.asarray(position_sigma, float)[:, None], 3, axis=1)
        return cls(np.stack([p.position for p in poses]), np.array(ps, float), np.stack([p.rotation for p in poses]),
                   np.broadcast_to(np.asarray(attitude_sigma, float), (n,)).copy(),
                   None if times is None else np.asarray(times, float), int(drift_degree), float(drift_sigma))


@dataclass
class BlockAdjustment:
    """Result of :func:`adjust_block`.

    Attributes
    ----------
    poses : list of Pose
        Adjusted poses (dropped frames keep their a-priori pose).
    names : list of str
        Frame names.
    position_covariance : (n, 3, 3)
        Covariance of each adjusted projection centre (m^2, object axes); NaN for dropped frames.
    attitude_covariance : (n, 3, 3)
        Covariance of each adjusted attitude (rad^2, camera axes).
    pose_covariance : (6n, 6n)
        Full covariance of ``(dS, w)`` of all frames (object axes), frame-major.
    drift : (3, degree)
        The drift coefficients (rad) per camera angle.
    points : (N, 3)
        Adjusted object coordinates of the points (m); NaN for points that were dropped.
    point_covariance : (N, 3, 3)
        Their covariance (m^2).
    point_ok : (N,) bool
    observation_ok : (M,) bool
        Observations kept (not outliers, not in a dropped frame, their point kept).
    observation_outlier : (M,) bool
        Observations rejected by the per-observation test (a point left with one
        observation is not kept either, but is not an outlier).
    residuals : (M, 2)
        Photo residuals ``project - measured`` (m) at the solution, for every observation.
    normalised_residuals : (M,)
        2-D norm of the residual over its sigma, at the solution (and before for ``_before``).
    normalised_residuals_before : (M,)
    sigma0 : float
        A-posteriori standard deviation of unit weight of the tie observations (their rms
        residual over their stated sigma, on their redundancy): the factor their sigmas were
        re-weighted by (Helmert's variance components, the priors' factor held at 1).
    sigma0_priors : float
        The same of the priors (trajectory, inertial unit, attitude, drift) on their redundancy:
        a check of the stated prior sigmas (below 1: the priors are better than stated), not used.
    redundancy_observations, redundancy_priors : float
        The redundancy numbers of the two groups (they add up to the block's degrees of freedom).
    flagged : list of dict
        One per flagged frame: ``frame``, ``name``, ``kind`` ("attitude" / "position"),
        ``prior_residual_sigma`` (how many sigmas the prior was off), ``correction_deg`` /
        ``correction_m``, ``action`` ("corrected" / "dropped") and ``reason``.
    frame_stats : list of dict
        Per frame: observations kept / total, rms of the normalised residuals before / after,
        position and attitude sigmas.
    n_outliers : int
        Observations rejected by the per-observation test.
    iterations : int
    """

    poses: list
    names: list
    position_covariance: np.ndarray
    attitude_covariance: np.ndarray
    pose_covariance: np.ndarray
    drift: np.ndarray
    points: np.ndarray
    point_covariance: np.ndarray
    point_ok: np.ndarray
    observation_ok: np.ndarray
    residuals: np.ndarray
    normalised_residuals: np.ndarray
    normalised_residuals_before: np.ndarray
    sigma0: float
    flagged: list = field(default_factory=list)
    frame_stats: list = field(default_factory=list)
    n_outliers: int = 0
    iterations: int = 0
    observation_outlier: np.ndarray | None = None
    sigma0_priors: float = float("nan")
    redundancy_observations: float = float("nan")
    redundancy_priors: float = float("nan")

    @property
    def position_sigma(self) -> np.ndarray:
        """(n, 3) sigmas of the positions (m, object axes)."""
        return np.sqrt(np.maximum(np.diagonal(self.position_covariance, axis1=1, axis2=2), 0))

    @property
    def attitude_sigma(self) -> np.ndarray:
        """(n, 3) sigmas of the attitudes about the camera axes (rad)."""
        return np.sqrt(np.maximum(np.diagonal(self.attitude_covariance, axis1=1, axis2=2), 0))

    @property
    def point_sigma(self) -> np.ndarray:
        """(N, 3) sigmas of the points (m)."""
        return np.sqrt(np.maximum(np.diagonal(self.point_covariance, axis1=1, axis2=2), 0))


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _jr_inv(e: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian of SO(3) at rotation vectors e (n, 3): d Log(R Exp(d)) / d d."""
    th = np.linalg.norm(e, axis=-1)
    K = _skew(e)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0, 1.0 / ths**2 - (1 + np.cos(ths)) / (2 * ths * np.sin(ths)))
    return np.eye(3) + 0.5 * K + c[:, None, None] * (K @ K)


class _Problem:
    """The state and the linearisation of one block adjustment."""

    def __init__(self, camera, obs: BlockObservations, priors: BlockPriors, n_frames: int, n_points: int):
        self.camera = camera
        self.obs = obs
        self.pr = priors
        self.n = n_frames
        self.N = n_points
        deg = priors.drift_degree
        self.n_coef = 3 * deg if deg >= 1 else 0
        self.n_pose = _NP * n_frames + self.n_coef
        if self.n_coef:
            t = priors.times
            mid, half = 0.5 * (t.max() + t.min()), max(0.5 * (t.max() - t.min()), 1e-9)
            tau = (t - mid) / half
            self.basis = np.stack([tau**k for k in range(1, deg + 1)], axis=1)  # (n, deg)
        else:
            self.basis = np.zeros((n_frames, 0))
        self.att_sigma = priors.attitude_sigma.copy()
        self.pos_sigma = priors.position_sigma.copy()
        # inertial-unit points: rows A (3K, n_pose) on the positions, measured D, sigmas
        self.ip_A = np.zeros((0, self.n_pose))
        self.ip_y = np.zeros(0)
        if priors.point_times is not None and len(priors.point_times):
            t = np.asarray(priors.times, float)
            rows, ys = [], []
            for tk, dk, sk in zip(priors.point_times, priors.point_positions, priors.point_sigma):
                near = np.sort(np.argsort(np.abs(t - tk))[:3])
                L = np.array([np.prod([(tk - t[m]) / (t[j] - t[m]) for m in near if m != j]) for j in near])
                for a in range(3):
                    r = np.zeros(self.n_pose)
                    r[_NP * near + a] = L / sk[a]
                    rows.append(r)
                    ys.append(dk[a] / sk[a])
            self.ip_A = np.array(rows)
            self.ip_y = np.array(ys)

    # residuals -------------------------------------------------------------------------
    def drift_of(self, c: np.ndarray) -> np.ndarray:
        """(n, 3) drift rotation vectors (camera axes) of the coefficients c (3 * (deg+1),)."""
        if not self.n_coef:
            return np.zeros((self.n, 3))
        return self.basis @ c.reshape(3, -1).T

    def camera_points(self, S, R, X, obs_sel) -> np.ndarray:
        """The selected observations' points in their cameras' frames (M_sel, 3), m.

        Convention: ``p_cam = R_object_from_camera^T (X - S)``; in front of the camera z < 0.
        """
        o = self.obs
        f, p = o.frame[obs_sel], o.point[obs_sel]
        return ((X[p] - S[f])[:, None, :] @ R[f])[:, 0]

    def all_in_front(self, S, R, X, obs_sel) -> bool:
        """Whether every selected observation's point lies in front of its camera (z < 0)."""
        return bool(np.all(self.camera_points(S, R, X, obs_sel)[:, 2] < 0))

    def residuals(self, S, R, X, c, obs_sel):
        """Normalised observation residuals (M_sel, 2), position (n, 3), attitude (n, 3), coefficients."""
        o = self.obs
        pc = self.camera_points(S, R, X, obs_sel)
        proj = self.camera.photo_from_camera(pc)
        r_obs = (proj - o.xy[obs_sel]) / o.sigma[obs_sel, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            r_pos = np.where(np.isfinite(self.pos_sigma), (S - self.pr.positions) / self.pos_sigma, 0.0)
            e = Rotation.from_matrix(np.einsum("nji,njk->nik", self.pr.rotations, R)).as_rotvec()
            r_att = np.where(np.isfinite(self.att_sigma)[:, None], (e - self.drift_of(c)) / self.att_sigma[:, None], 0.0)
        r_coef = c / self.pr.drift_sigma if self.n_coef else np.zeros(0)
        if self.ip_y.size:  # inertial-unit points ride with the coefficient priors (linear rows)
            Sfull = np.zeros(self.n_pose)
            Sfull[: _NP * self.n] = np.concatenate([S, np.zeros((self.n, 3))], axis=1).ravel()
            r_coef = np.concatenate([r_coef, self.ip_A @ Sfull - self.ip_y])
        return r_obs, r_pos, r_att, r_coef, e

    # normal equations ------------------------------------------------------------------
    def normals(self, S, R, X, c, obs_sel, w_obs, w_att):
        """Reduced system pieces: U (n_pose^2), V (N, 3, 3), blocks W (M_sel, 6, 3), gradients."""
        o = self.obs
        n, N = self.n, self.N
        idx = np.flatnonzero(obs_sel)
        f, p = o.frame[idx], o.point[idx]
        Jx = np.empty((idx.size, 2, 3))
        for k in np.unique(f):
            m = f == k
            Jx[m] = projection_jacobians(X[p[m]], Pose(S[k], R[k]), self.camera)[0]
        Jx /= o.sigma[idx, None, None]
        r = X[p] - S[f]
        Jw = Jx @ _skew(r)
        Jpose = np.concatenate([-Jx, Jw], axis=2)  # (M, 2, 6)
        r_obs, r_pos, r_att, r_coef, e = self.residuals(S, R, X, c, obs_sel)
        Ub, gp, V, g_pt, W = point_normals(Jpose, Jx, r_obs, f, p, n, N, w_obs)
        U = np.zeros((self.n_pose, self.n_pose))
        g_pose = np.zeros(self.n_pose)
        for k in range(n):
            U[_NP * k:_NP * k + _NP, _NP * k:_NP * k + _NP] = Ub[k]
        g_pose[: _NP * n] = gp.ravel()
        self._add_priors(U, g_pose, R, e, r_pos, r_att, r_coef, w_att)
        return U, V, W, g_pose, g_pt, f, p

    def prior_normals(self, S, R, X, c) -> np.ndarray:
        """The priors' part of the pose normal matrix (n_pose, n_pose), unit weights."""
        none = np.zeros(len(self.obs), bool)
        _, r_pos, r_att, r_coef, e = self.residuals(S, R, X, c, none)
        U = np.zeros((self.n_pose, self.n_pose))
        self._add_priors(U, np.zeros(self.n_pose), R, e, r_pos, r_att, r_coef, np.ones(self.n))
        return U

    def _add_priors(self, U, g_pose, R, e, r_pos, r_att, r_coef, w_att) -> None:
        """In place: the priors' rows (dense over the pose unknowns) into ``U`` and ``g_pose``."""
        n = self.n
        fin_pos = np.isfinite(self.pos_sigma)
        for k in range(n):
            for a in range(3):
                if fin_pos[k, a]:
                    j = _NP * k + a
                    U[j, j] += 1.0 / self.pos_sigma[k, a] ** 2
                    g_pose[j] += r_pos[k, a] / self.pos_sigma[k, a]
        fin_att = np.isfinite(self.att_sigma)
        if np.any(fin_att):
            Jr = _jr_inv(e) @ np.transpose(R, (0, 2, 1))  # de/dw (n, 3, 3)
            coef = np.arange(_NP * n, self.n_pose)
            for k in np.flatnonzero(fin_att):
                s = self.att_sigma[k] / np.sqrt(w_att[k])
                cols = np.concatenate([np.arange(_NP * k + 3, _NP * k + 6), coef])  # the row's only columns
                A = np.zeros((3, cols.size))
                A[:, :3] = Jr[k]
                if self.n_coef:
                    d = self.basis.shape[1]
                    for ang in range(3):
                        A[ang, 3 + ang * d:3 + (ang + 1) * d] = -self.basis[k]
                A /= s
                U[np.ix_(cols, cols)] += A.T @ A
                g_pose[cols] += A.T @ (r_att[k] * self.att_sigma[k] / s)
        if self.n_coef:
            jj = np.arange(_NP * n, self.n_pose)
            U[jj, jj] += 1.0 / self.pr.drift_sigma**2
            g_pose[jj] += r_coef[: self.n_coef] / self.pr.drift_sigma
        if self.ip_y.size:
            U += self.ip_A.T @ self.ip_A
            g_pose += self.ip_A.T @ r_coef[self.n_coef:]

    def reduced(self, U, V, W, g_pose, g_pt, f, p, lam, used_points):
        """Schur complement S = U - W V^-1 W^T and the reduced right-hand side (:func:`schur_reduce`)."""
        return schur_reduce(U, g_pose, V, g_pt, W, f, p, self.n, lam, used_points)


def _variance_components(prob: _Problem, S, R, X, c, sel, used, live, *, n_unk: int) -> dict:
    """The a-posteriori variance factors of the tie observations and of the priors, each over its
    own redundancy (Förstner's estimate of Helmert's variance components at the solution):
    ``r_priors = n_prior_rows - tr(N^-1 N_priors)`` (the priors act on the pose unknowns only,
    so the trace is over the reduced system), ``r_observations = (rows - unknowns) - r_priors``.
    Returns ``s0_observations``, ``s0_priors``, ``r_observations``, ``r_priors``."""
    n = prob.n
    U, V, W, g_pose, g_pt, f, p = prob.normals(S, R, X, c, sel, np.ones(int(sel.sum())), np.ones(n))
    Sm = prob.reduced(U, V, W, g_pose, g_pt, f, p, 0.0, used)[0][np.ix_(live, live)]
    U_pr = prob.prior_normals(S, R, X, c)[np.ix_(live, live)]
    n_prior = int(np.isfinite(prob.pos_sigma).sum()) + 3 * int(np.isfinite(prob.att_sigma).sum()) + prob.n_coef \
        + prob.ip_y.size
    try:
        tr = float(np.trace(np.linalg.solve(Sm, U_pr)))
    except np.linalg.LinAlgError:
        tr = float(n_prior)
    dof = max(2 * int(sel.sum()) + n_prior - n_unk, 1)
    r_pr = min(max(n_prior - tr, 0.0), dof - 1e-9)
    r_obs = dof - r_pr
    r_o, r_p, r_a, r_c, _ = prob.residuals(S, R, X, c, sel)
    chi_o = float(np.sum(r_o**2))
    chi_p = float(np.sum(r_p**2) + np.sum(r_a**2) + np.sum(r_c**2))
    return dict(s0_observations=float(np.sqrt(chi_o / r_obs)) if chi_o > 0 else 1.0,
                s0_priors=float(np.sqrt(chi_p / r_pr)) if r_pr > 1e-6 else float("nan"),
                r_observations=r_obs, r_priors=r_pr)


def _start_points(poses, camera, obs: BlockObservations, n_points: int) -> np.ndarray:
    """Optimal-free start: the rigorous multi-ray intersection of every point with the start poses."""
    from monostereo.geometry.intersection import intersect

    n = len(poses)
    xy = np.full((n, n_points, 2), np.nan)
    xy[obs.frame, obs.point] = obs.xy
    res = intersect(xy, poses, camera, "rigorous")
    return res.xyz


def adjust_block(
    poses,
    camera: Camera,
    observations: BlockObservations,
    *,
    priors: BlockPriors,
    names=None,
    points=None,
    huber_k: float = 2.0,
    observation_threshold: float = 4.0,
    frame_threshold: float = 5.0,
    min_frame_points: int = 6,
    on_unrescued: str = "raise",
    max_iterations: int = 50,
    tolerance: float = 1e-9,
    variance_iterations: int = 4,
) -> BlockAdjustment:
    """Adjust all frames' poses and all points of a strip (see the module docstring).

    Parameters
    ----------
    poses : sequence of Pose
        Start poses (usually the priors), one per frame.
    camera : Camera
        The camera of every frame.
    observations : BlockObservations
    priors : BlockPriors
    names : list of str, optional
        Frame names for the messages (default ``frame_1`` ...).
    points : (N, 3) array, optional
        Start points (m); default: the rigorous intersection with the start poses.
    huber_k : float
        Huber threshold of the robust pass (normalised units).
    observation_threshold : float
        Per-observation test: drop when the normalised 2-D residual > this x robust sigma0.
    frame_threshold : float
        Per-frame test: flag a frame whose attitude (or position) prior is off by more than
        this many prior sigmas (3-D norm) after the robust pass; its prior is released.
    min_frame_points : int
        A flagged frame needs this many points to be corrected from its neighbours.
    on_unrescued : {"raise", "drop"}
        What to do with a flagged frame that cannot be corrected: raise a DataError naming
        it, or drop its observations and keep its a-priori pose (reported in ``flagged``).
    max_iterations, tolerance
        Levenberg-Marquardt limits (relative cost change).
    variance_iterations : int
        At most so many re-weightings of the tie observations by their a-posteriori variance
        factor (each a least-squares solve; 0: none, the observations keep their stated sigmas).

    Returns
    -------
    BlockAdjustment

    Raises
    ------
    InputError
        Bad shapes or sigmas.
    DataError
        Fewer than 2 frames with points, or a flagged frame that cannot be rescued.
    ConvergenceError
        The reduced normal matrix is singular (no datum: give position or attitude priors).

    Convention: see the module docstring (object-axis corrections, camera-axis attitude errors).
    """
    poses = as_pose_list(poses)
    n = len(poses)
    obs = observations
    if not isinstance(obs, BlockObservations):
        raise InputError(f"observations must be BlockObservations, got {type(obs).__name__}")
    if n < 2:
        raise InputError(f"a block adjustment needs at least 2 frames, got {n}")
    if len(obs) and (obs.frame.min() < 0 or obs.frame.max() >= n):
        raise InputError(f"observations refer to frame {int(obs.frame.max())}, but there are {n} poses")
    if on_unrescued not in ("raise", "drop"):
        raise InputError(f"on_unrescued = {on_unrescued!r}: choose 'raise' or 'drop'")
    names = [f"frame_{k + 1}" for k in range(n)] if names is None else list(names)
    if len(names) != n:
        raise InputError(f"{len(names)} names for {n} frames")
    pr = priors
    if pr.positions.shape != (n, 3) or pr.rotations.shape != (n, 3, 3) or pr.attitude_sigma.shape != (n,) \
            or np.shape(pr.position_sigma) != (n, 3):
        raise InputError(f"priors do not fit {n} frames: positions {pr.positions.shape}, rotations "
                         f"{pr.rotations.shape}, attitude_sigma {pr.attitude_sigma.shape}")
    if np.any(~(pr.attitude_sigma > 0)) or np.any(~(np.asarray(pr.position_sigma) > 0)):
        raise InputError("prior sigmas must be > 0 (inf frees a value)")
    if pr.drift_degree >= 1:
        if pr.times is None or np.shape(pr.times) != (n,) or not np.all(np.isfinite(pr.times)):
            raise InputError("the drift model needs the frames' times (priors.times, s)")
        if not (pr.drift_sigma > 0 and np.isfinite(pr.drift_sigma)):
            raise InputError(f"drift_sigma = {pr.drift_sigma!r} rad: give a finite sigma > 0 for the drift coefficients")
    if pr.point_times is not None and len(pr.point_times):
        K = len(pr.point_times)
        if pr.times is None or np.shape(pr.times) != (n,) or n < 3:
            raise InputError("inertial-unit points need the frames' times (priors.times, s) and at least 3 frames")
        if np.shape(pr.point_positions) != (K, 3) or np.shape(pr.point_sigma) != (K, 3) or \
                not np.all(np.asarray(pr.point_sigma) > 0):
            raise InputError(f"inertial-unit points: {K} times need ({K}, 3) positions and ({K}, 3) sigmas > 0 (m)")
        lo, hi = float(np.min(pr.times)), float(np.max(pr.times))
        out = [float(t) for t in pr.point_times if not lo <= t <= hi]
        if out:
            raise InputError(f"inertial-unit point at t = {out[0]!r} s is outside the frames' times [{lo!r}, {hi!r}] s: "
                             "give points between the first and the last frame")
    N = int(obs.point.max()) + 1 if len(obs) else 0
    prob = _Problem(camera, obs, pr, n, N)

    S = np.stack([p.position for p in poses]).astype(float)
    R = np.stack([p.rotation for p in poses]).astype(float)
    c = np.zeros(prob.n_coef)
    X = np.asarray(points, float).copy() if points is not None else _start_points(poses, camera, obs, N)
    if X.shape != (N, 3):
        raise InputError(f"points have shape {X.shape}: expected ({N}, 3)")
    obs_ok = np.isfinite(X[obs.point]).all(axis=1)
    # in front of the camera at the start
    obs_ok &= prob.camera_points(S, R, np.nan_to_num(X), np.ones(len(obs), bool))[:, 2] < 0
    dropped = np.zeros(n, bool)
    flagged: list[dict] = []

    def tidy(sel):
        """Keep points seen >= 2 times in the selection; observations of other points go."""
        cnt = np.bincount(obs.point[sel], minlength=N)
        return sel & (cnt[obs.point] >= 2), cnt >= 2

    def solve(sel, robust: bool, S, R, X, c, max_iter=max_iterations, tol=tolerance):
        sel, used = tidy(sel)
        if not sel.any():
            raise DataError("no point is observed in two frames: the frames share no tie points; check the matches")

        def weights(r_obs, r_att):
            if not robust:
                return np.ones(r_obs.shape[0]), np.ones(n)
            return huber_weights(np.linalg.norm(r_obs, axis=1), huber_k), huber_weights(np.linalg.norm(r_att, axis=1), huber_k)

        def cost(state):
            S, R, X, c = state
            if not prob.all_in_front(S, R, X, sel):  # a step that puts a point behind a camera is refused
                return np.inf, None
            r_obs, r_pos, r_att, r_coef, _ = prob.residuals(S, R, X, c, sel)
            if robust:
                ro = huber_rho(np.linalg.norm(r_obs, axis=1), huber_k).sum()
                ra = huber_rho(np.linalg.norm(r_att, axis=1), huber_k).sum()
            else:
                ro, ra = np.sum(r_obs**2), np.sum(r_att**2)
            return ro + ra + np.sum(r_pos**2) + np.sum(r_coef**2), (r_obs, r_att)

        def normals(state, aux):
            return prob.normals(*state, sel, *weights(*aux))

        def step(state, system, lam):
            S, R, X, c = state
            U, V, W, g_pose, g_pt, f, p = system
            Sm, rhs, Vinv, Y = prob.reduced(U, V, W, g_pose, g_pt, f, p, lam, used)
            dp = solve_reduced(Sm, rhs)
            if dp is None:
                return None
            dX = back_substitute(dp, g_pt, W, Vinv, f, p, n, used)
            dpf = dp[: _NP * n].reshape(n, _NP)
            return (S + dpf[:, :3], Rotation.from_rotvec(dpf[:, 3:]).as_matrix() @ R, X + dX, c + dp[_NP * n:])

        (S, R, X, c), _, _, it = levenberg_marquardt((S, R, X, c), cost, normals, step, max_iterations=max_iter,
                                                     tolerance=tol)
        return S, R, X, c, sel, used, it

    # ---- pass 1: robust
    sel = obs_ok & ~dropped[obs.frame]
    r_before = prob.residuals(S, R, np.nan_to_num(X), c, np.ones(len(obs), bool))[0]
    # the robust pass only has to find the outliers and the blunder frames: a looser stop
    S, R, X, c, sel, used, it1 = solve(sel, True, S, R, X, c, max_iter=min(max_iterations, 25), tol=1e-6)
    r_obs_all = prob.residuals(S, R, np.nan_to_num(X), c, np.ones(len(obs), bool))[0]
    z = np.linalg.norm(r_obs_all, axis=1)
    zs = z[sel]
    # the median of a 2-D normal's norm is sqrt(2 ln 2) sigma
    robust_s0 = max(robust_sigma_2d(zs), 1.0) if zs.size else 1.0
    outlier = sel & (z > observation_threshold * robust_s0)
    n_out = int(outlier.sum())
    sel = sel & ~outlier
    # ---- per-frame tests on the priors: iterated data snooping (Baarda's w-test, per frame in 3-D):
    # a least-squares solve, the prior whose standardised residual sqrt(v' Qvv^-1 v) is largest is
    # flagged and released when it exceeds frame_threshold, and again, until none does. The
    # standardised residual (not the raw one) finds the right frame also where the drift model
    # could absorb a blunder (a frame at the end of a strip).
    def prior_tests(S, R, X, c, sel, used):
        U, V, W, g_pose, g_pt, f, p = prob.normals(S, R, X, c, sel, np.ones(int(sel.sum())), np.ones(n))
        Sm, *_ = prob.reduced(U, V, W, g_pose, g_pt, f, p, 0.0, used)
        try:
            C = np.linalg.inv(Sm)
        except np.linalg.LinAlgError:
            return []
        _, r_pos, r_att, _, e = prob.residuals(S, R, X, c, sel)
        Jr = _jr_inv(e) @ np.transpose(R, (0, 2, 1))
        out = []
        for k in range(n):
            if dropped[k]:
                continue
            rows = []
            coef = np.arange(_NP * n, prob.n_pose)
            if np.isfinite(prob.att_sigma[k]):
                cols = np.concatenate([np.arange(_NP * k + 3, _NP * k + 6), coef])  # the row's only columns
                A = np.zeros((3, cols.size))
                A[:, :3] = Jr[k]
                if prob.n_coef:
                    d = prob.basis.shape[1]
                    for ang in range(3):
                        A[ang, 3 + ang * d:3 + (ang + 1) * d] = -prob.basis[k]
                rows.append(("attitude", A / prob.att_sigma[k], r_att[k], cols))
            fin = np.isfinite(prob.pos_sigma[k])
            if fin.any():
                cols = _NP * k + np.arange(3)
                A = np.diag(1.0 / np.where(fin, prob.pos_sigma[k], 1.0))
                rows.append(("position", A[fin], r_pos[k][fin], cols))
            for kind, A, v, cols in rows:
                Q = np.eye(len(v)) - A @ C[np.ix_(cols, cols)] @ A.T
                lam, vec = np.linalg.eigh(0.5 * (Q + Q.T))
                lam = np.maximum(lam, 1e-3)  # a prior the model absorbs entirely has no redundancy to test
                T = float(np.sum((vec.T @ v) ** 2 / lam))
                out.append((float(np.sqrt(T)), k, kind, float(np.linalg.norm(v))))
        return out

    it2 = 0
    for _round in range(max(1, n // 2) + 1):
        S, R, X, c, sel, used, it = solve(sel & ~dropped[obs.frame], False, S, R, X, c)
        it2 += it
        tests = prior_tests(S, R, X, c, sel, used)
        if not tests:
            break
        w, k, kind, zz = max(tests)
        if w <= frame_threshold or _round == max(1, n // 2):
            break
        _, _, _, _, e = prob.residuals(S, R, X, c, sel)
        entry = dict(frame=k, name=names[k], kind=kind, prior_residual_sigma=zz, test_statistic=w,
                     action="corrected", reason="")
        if kind == "attitude":
            entry["correction_deg"] = float(np.degrees(np.linalg.norm(e[k] - prob.drift_of(c)[k])))
            prob.att_sigma[k] = np.inf
        else:
            entry["correction_m"] = float(np.linalg.norm(S[k] - pr.positions[k]))
            prob.pos_sigma[k] = np.inf
        cnt_frame = np.bincount(obs.frame[tidy(sel)[0]], minlength=n)
        if cnt_frame[k] < min_frame_points:
            reason = (f"frame {names[k]!r}: its {kind} prior is off by {zz:.1f} sigma (test {w:.1f}) and only "
                      f"{int(cnt_frame[k])} tie points (< {min_frame_points}) tie it to its neighbours")
            if on_unrescued == "raise":
                raise DataError(reason + ": remove the frame from the job, or correct its a-priori "
                                f"{kind} (or give it a larger sigma) and run again")
            entry.update(action="dropped", reason=reason)
            dropped[k] = True
            S[k], R[k] = pr.positions[k], pr.rotations[k]
            prob.att_sigma[k] = prob.pos_sigma[k] = np.inf
            sel &= ~dropped[obs.frame]
        flagged.append(entry)
    # ---- the variance factor of the tie observations alone (Helmert's variance components, the
    # priors' factor held at 1): the tie sigma is a guess (options.tie_sigma_px), the trajectory's
    # and the attitude law's sigmas are the user's statement of them. One global factor (sigma0^2
    # of all residuals) would scale the priors' sigmas with the images' (by 0.7 on the simulated
    # strip, whose ties fit to 0.2 px of their stated 0.3 px); instead the observations are
    # re-weighted by their own factor and the block solved again, until it is 1 (to 0.5 %).
    live = np.concatenate([np.repeat(~dropped, _NP), np.ones(prob.n_coef, bool)])
    obs_factor = 1.0
    n_vce = max(int(variance_iterations), 0)
    for _vce in range(n_vce + 1):
        vc = _variance_components(prob, S, R, X, c, sel, used, live, n_unk=_NP * int((~dropped).sum())
                                  + prob.n_coef + 3 * int(used.sum()))
        if _vce == n_vce or abs(vc["s0_observations"] - 1.0) < 0.005:
            break
        obs_factor *= vc["s0_observations"]
        prob.obs = BlockObservations(obs.frame, obs.point, obs.xy, obs.sigma * obs_factor)
        S, R, X, c, sel, used, it = solve(sel, False, S, R, X, c)
        it2 += it
    # every flagged frame must now fit its images (residuals over the observations' own sigmas)
    r_obs_all = prob.residuals(S, R, np.nan_to_num(X), c, np.ones(len(obs), bool))[0] * obs_factor
    z_after = np.linalg.norm(r_obs_all, axis=1)
    sigma0 = float(obs_factor * vc["s0_observations"])
    sigma0_priors = float(vc["s0_priors"])
    for entry in flagged:
        k = entry["frame"]
        if entry["action"] != "corrected":
            continue
        zk = z_after[sel & (obs.frame == k)]
        rms = float(np.sqrt(np.mean(zk**2))) if zk.size else np.inf
        if not rms <= observation_threshold * max(sigma0, 1.0):
            reason = (f"frame {names[k]!r}: after releasing its {entry['kind']} prior its tie points still miss by "
                      f"{rms:.1f} sigma (rms)")
            if on_unrescued == "raise":
                raise DataError(reason + ": the frame's images do not fit the strip; remove it from the job")
            entry.update(action="dropped", reason=reason)
        elif entry["kind"] == "attitude":
            entry["correction_deg"] = float(np.degrees(np.linalg.norm(
                Rotation.from_matrix(pr.rotations[k].T @ R[k]).as_rotvec())))
        else:
            entry["correction_m"] = float(np.linalg.norm(S[k] - pr.positions[k]))

    # ---- covariance at the solution: the inverse normal matrix with the observations re-weighted
    # by their variance factor and the priors' own sigmas (no global factor)
    U, V, W, g_pose, g_pt, f, p = prob.normals(S, R, X, c, sel, np.ones(int(sel.sum())), np.ones(n))
    Sm, _, Vinv, Y = prob.reduced(U, V, W, g_pose, g_pt, f, p, 0.0, used)
    Sl = Sm[np.ix_(live, live)]
    try:
        Cl = np.linalg.inv(Sl)
    except np.linalg.LinAlgError as exc:
        raise ConvergenceError("the block's reduced normal matrix is singular: the poses have no datum; give "
                               "position sigmas (trajectory) or attitude sigmas (the law)") from exc
    if not np.all(np.isfinite(Cl)) or np.any(np.diag(Cl) <= 0):
        raise ConvergenceError("the block's pose covariance is not positive: the poses are not determined; "
                               "check the priors and that every frame has tie points")
    s02 = 1.0
    Cu = np.full((prob.n_pose, prob.n_pose), np.nan)  # without the variance factor
    Cu[np.ix_(live, live)] = Cl
    Cf = Cu[: _NP * n, : _NP * n] * s02
    pos_cov = np.stack([Cf[_NP * k:_NP * k + 3, _NP * k:_NP * k + 3] for k in range(n)])
    w_cov = np.stack([Cf[_NP * k + 3:_NP * k + 6, _NP * k + 3:_NP * k + 6] for k in range(n)])
    att_cov = np.einsum("nji,njk,nkl->nil", R, w_cov, R)
    # points: V^-1 + V^-1 W^T C W V^-1 (pairs of observations of one point)
    Cpp = np.nan_to_num(Cu[: _NP * n, : _NP * n]).reshape(n, _NP, n, _NP).transpose(0, 2, 1, 3)
    pcov = point_covariances(Cpp, Vinv, Y, f, p, s02)
    pcov[~used] = np.nan
    Xo = X.copy()
    Xo[~used] = np.nan

    # ---- per-frame statistics
    stats = []
    for k in range(n):
        m = obs.frame == k
        zb = np.linalg.norm(r_before[m], axis=1) if m.any() else np.zeros(0)
        za = z_after[m & sel]
        stats.append(dict(
            frame=k, name=names[k], observations=int(m.sum()), kept=int((m & sel).sum()),
            rms_before=float(np.sqrt(np.mean(zb**2))) if zb.size else float("nan"),
            rms_after=float(np.sqrt(np.mean(za**2))) if za.size else float("nan"),
            position_sigma_m=np.sqrt(np.diag(pos_cov[k])).tolist(),
            attitude_sigma_deg=np.degrees(np.sqrt(np.abs(np.diag(att_cov[k])))).tolist(),
            dropped=bool(dropped[k]),
        ))
    resid = r_obs_all * obs.sigma[:, None]
    return BlockAdjustment(
        poses=[Pose(S[k], R[k]) for k in range(n)], names=names, position_covariance=pos_cov,
        attitude_covariance=att_cov, pose_covariance=Cf, drift=c.reshape(3, -1) if prob.n_coef else np.zeros((3, 0)),
        points=Xo, point_covariance=pcov, point_ok=used, observation_ok=sel, residuals=resid,
        normalised_residuals=z_after, normalised_residuals_before=np.linalg.norm(r_before, axis=1), sigma0=sigma0,
        flagged=flagged, frame_stats=stats, n_outliers=n_out, iterations=it1 + it2, observation_outlier=outlier,
        sigma0_priors=sigma0_priors, redundancy_observations=float(vc["r_observations"]),
        redundancy_priors=float(vc["r_priors"]),
    )
