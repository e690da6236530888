"""Tilt and pose refinement: a sparse bundle adjustment with the trajectory as the prior.

The tilt alpha from three trajectory points S1, D, S2 is only as good as D (paper §2.6):
with chord c a position error dD of D perpendicular to the chord moves alpha by about
``8 dD / c`` (1 cm on a 10 km chord: 8e-6 rad). The images carry independent information on
the relative rotation of the two frames: a wrong tilt leaves a y-parallax ``x y dalpha / f``
in every tie point. :func:`refine_poses` combines both in one least-squares adjustment
(``scipy.optimize.least_squares``, method "trf", sparse Jacobian pattern ``jac_sparsity``):

unknowns
    the tilt correction ``dalpha`` of frame 2 (mode ``"tilt"``), or its full exterior
    orientation correction (position and three angles, mode ``"eo"``); a pitch common to
    all frames (the tangent at S1 comes from the same poor D); and the object coordinates
    of every tie point;
observations
    the photo coordinates of the tie points in every frame, weighted by the image sigma;
priors
    ``dalpha = 0`` with the sigma of the three-point tilt propagated from the sigmas of S1,
    D, S2 (:func:`tilt_prior`); the common pitch with ``pitch_sigma`` (default half the tilt
    sigma: the tangent at S1 moves by ~4 dD / c); the position of frame 2 with its sigma and
    its two other angles with an attitude sigma (mode ``"eo"``).

The datum is the trajectory: the positions S1 and S2 (held; in mode ``"eo"`` S2 within its
sigma) and the attitude of frame 1 up to the common pitch, which the images fix through the
direction of the base line S1-S2 in the camera. The covariance of the pose unknowns comes from the inverse normal matrix, reduced over the
points by the Schur complement, and is scaled by the a-posteriori variance factor.

Convention:
    Pose corrections are expressed in the conventional frame of the three-point tilt
    (``frame`` rows = conventional X, Y, Z axes in object coordinates; X along the motion,
    Y the tilt axis, Z the vertical at S1). Frame i with correction ``(dS, dtheta)`` is
    ``S = S0 + frame.T @ dS`` and ``R_object_from_camera = frame.T @ Exp(dtheta) @ frame @ R0``
    where ``Exp`` is the active rotation of the rotation vector ``dtheta`` (rad); the tilt
    correction is ``dtheta[1]`` of frame 2, a rotation about the conventional +Y (positive
    turns +X towards -Z, docs/conventions.md); the common pitch adds to ``dtheta[1]`` of every frame.
    Frames after the second are held (up to the common pitch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from monostereo.errors import ConvergenceError, DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, as_pose_list
from monostereo.geometry.rotation import opk_from_rotation

__all__ = ["TiltPrior", "Refinement", "tilt_prior", "relative_tilt", "refine_poses", "MODES"]

#: Refinement modes: "tilt" (one angle of frame 2) and "eo" (full exterior orientation of frame 2).
MODES = ("tilt", "eo")

_MIN_POINTS = 6


# ----------------------------------------------------------------------------------------
# the prior: the three-point tilt and its sigma
# ----------------------------------------------------------------------------------------
@dataclass
class TiltPrior:
    """The tilt from three trajectory points and its propagated sigma.

    Attributes
    ----------
    alpha : float
        Tilt (rad) from ``tilt_from_three_points``.
    sigma : float
        Its standard deviation (rad), propagated linearly from the position sigmas.
    jacobian : (9,) array
        ``d alpha / d (S1, D, S2)`` (rad/m), object-frame components.
    tilt : Tilt
        The full result of :func:`monostereo.geometry.trajectory.tilt_from_three_points`.
    """

    alpha: float
    sigma: float
    jacobian: np.ndarray
    tilt: object


def _sigma3(name: str, value) -> np.ndarray:
    s = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(s)) or np.any(s < 0):
        raise InputError(f"{name} = {value!r} m: expected a finite sigma >= 0 (scalar or 3 per-axis values)")
    return s


def tilt_prior(
    s1,
    d,
    s2,
    *,
    method: str = "parabola",
    sigma_s1=0.0,
    sigma_d=0.0,
    sigma_s2=0.0,
    times=None,
    mu: float | None = None,
    vertical=None,
    frame_rotation=None,
    step_m: float = 0.01,
) -> TiltPrior:
    """The three-point tilt alpha with its sigma propagated from the sigmas of S1, D, S2.

    Parameters
    ----------
    s1, d, s2 : (3,) array
        Stations and the auxiliary point D (m, any Cartesian frame; planet-centred for
        ``method="kepler"``).
    method : {"parabola", "circle", "kepler"}
        The curve through the three points (paper §2.3).
    sigma_s1, sigma_d, sigma_s2 : float or (3,) array
        Standard deviations of the positions (m), per axis of the input frame, independent.
    times, mu, vertical, frame_rotation
        Passed to ``tilt_from_three_points`` (s, m^3/s^2, unit vector, rad/s).
    step_m : float
        Central-difference step (m) of the numerical propagation.

    Returns
    -------
    TiltPrior

    Convention: alpha is the rotation about the conventional +Y from frame 1 to frame 2
    (positive turns +X towards -Z), as in ``tilt_from_three_points``.
    """
    from monostereo.geometry.trajectory import tilt_from_three_points, tilt_jacobian

    pts = [np.asarray(v, dtype=float) for v in (s1, d, s2)]
    sig = np.concatenate([_sigma3("sigma_s1", sigma_s1), _sigma3("sigma_d", sigma_d), _sigma3("sigma_s2", sigma_s2)])
    kw = dict(method=method, times=times, mu=mu, vertical=vertical)
    if frame_rotation is not None:
        kw["frame_rotation"] = frame_rotation
    tilt = tilt_from_three_points(*pts, **kw)
    jac = tilt_jacobian(*pts, step_m=step_m, active=sig != 0, **kw)
    sigma = float(np.sqrt(np.sum((jac * sig) ** 2)))
    return TiltPrior(alpha=float(tilt.alpha), sigma=sigma, jacobian=jac, tilt=tilt)


def relative_tilt(pose1: Pose, pose2: Pose, frame) -> float:
    """The tilt (rad) of frame 2 relative to frame 1 about the conventional Y axis.

    It is the phi angle of the relative rotation ``frame @ R2 @ R1.T @ frame.T`` expressed
    in the conventional frame; for the paper's case (R1 = frame.T, R2 = frame.T Ry(alpha))
    it is exactly alpha.

    Convention: ``frame`` rows are the conventional X, Y, Z axes in object coordinates;
    R = R_object_from_camera; positive alpha turns +X towards -Z.

    >>> import numpy as np
    >>> from monostereo.geometry.rotation import ry
    >>> p1 = Pose(np.zeros(3), np.eye(3)); p2 = Pose(np.array([1e4, 0, 0]), ry(0.01))
    >>> round(relative_tilt(p1, p2, np.eye(3)), 12)
    0.01
    """
    F = np.asarray(frame, dtype=float)
    rel = F @ pose2.rotation @ pose1.rotation.T @ F.T
    return float(opk_from_rotation(rel)[1])


# ----------------------------------------------------------------------------------------
# the adjustment
# ----------------------------------------------------------------------------------------
@dataclass
class Refinement:
    """Result of :func:`refine_poses`.

    Attributes
    ----------
    poses : list of Pose
        Refined poses (frame 1 changed only by the common pitch).
    mode : str
        ``"tilt"`` or ``"eo"``.
    alpha_prior, alpha : float
        Tilt of frame 2 relative to frame 1 about the conventional Y (rad), before and after.
    alpha_sigma : float
        A-posteriori standard deviation of the refined tilt (rad): from the inverse normal
        matrix, scaled by ``sigma0``.
    alpha_sigma_prior : float
        The prior sigma (rad) that went in.
    parameter_names : list of str
        Names of the pose unknowns (``"frame2.dtheta_y"``, ...).
    parameters : (k,) array
        Their estimates (m for positions, rad for angles), conventional axes.
    covariance : (k, k) array
        Their covariance (m^2, rad^2, m rad), order ``parameter_names``: the pose block of
        (J^T W J)^-1 at the solution (W = image sigmas and prior sigmas; the tie points
        eliminated by the Schur complement), times ``sigma0**2``. The factor is applied
        both ways (also when sigma0 < 1): the residuals measure the image sigma better
        than the nominal ``sigma_image`` does once there are hundreds of redundancies, and
        keeping it keeps ``alpha_sigma`` what it always was. Tested against the scatter
        of Monte Carlo refinements (tests/test_reconstruct_pose_covariance.py).

        Convention: corrections in the conventional frame ``frame`` (module docstring):
        ``frame2.dS_j`` moves S2 along ``frame[j]`` (m), ``frame2.dtheta_j`` turns camera 2
        about ``frame[j]`` (rad), ``common.dtheta_y`` turns every camera about ``frame[1]``;
        first order, about the refined poses.
    points : (N, 3) array
        Adjusted object coordinates of the inlier tie points (m).
    inliers : (N_in,) bool array
        Which input tie points were kept (observed twice, finite start, not outliers).
    sigma0 : float
        A-posteriori standard deviation of unit weight (1 when the image sigma is right).
    rms_before_px, rms_after_px : (n_frames,) arrays
        Reprojection RMS per frame (pixels if the camera has a pixel grid, else m / sigma).
    n_points, n_outliers : int
    nfev : int
        Function evaluations of the final solve.
    """

    poses: list
    mode: str
    alpha_prior: float
    alpha: float
    alpha_sigma: float
    alpha_sigma_prior: float
    parameter_names: list
    parameters: np.ndarray
    covariance: np.ndarray
    points: np.ndarray
    inliers: np.ndarray
    sigma0: float
    rms_before_px: np.ndarray
    rms_after_px: np.ndarray
    n_points: int
    n_outliers: int
    nfev: int
    notes: list = field(default_factory=list)

    def summary(self) -> dict:
        """A JSON-friendly dict of the scalar results (rad, pixels)."""
        return {
            "mode": self.mode,
            "alpha_prior_rad": self.alpha_prior,
            "alpha_rad": self.alpha,
            "alpha_sigma_rad": self.alpha_sigma,
            "alpha_sigma_prior_rad": self.alpha_sigma_prior,
            "parameters": dict(zip(self.parameter_names, self.parameters.tolist())),
            "sigma0": self.sigma0,
            "rms_before_px": self.rms_before_px.tolist(),
            "rms_after_px": self.rms_after_px.tolist(),
            "n_points": self.n_points,
            "n_outliers": self.n_outliers,
            "nfev": self.nfev,
            "notes": list(self.notes),
        }


_PARAM_NAMES = ("dS_x", "dS_y", "dS_z", "dtheta_x", "dtheta_y", "dtheta_z")


def _frame_sigmas(name: str, value, n_frames: int) -> np.ndarray:
    """(n_frames, 3) sigmas from a scalar, a (3,) or an (n_frames, 3) array (>= 0, finite or inf)."""
    a = np.asarray(value, dtype=float)
    try:
        out = np.broadcast_to(a, (n_frames, 3)).copy()
    except ValueError:
        raise InputError(f"{name} has shape {a.shape}: give a number, 3 per-axis values or one row per frame") from None
    if np.any(np.isnan(out)) or np.any(out < 0):
        raise InputError(f"{name} = {value!r}: sigmas must be >= 0 (0 holds, inf frees)")
    return out


def _apply(pose0: Pose, q: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    S = pose0.position + F.T @ q[:3]
    R = F.T @ Rotation.from_rotvec(q[3:]).as_matrix() @ F @ pose0.rotation
    return S, R


def refine_poses(
    xy,
    poses,
    camera: Camera,
    *,
    frame,
    sigma_image,
    alpha_sigma: float,
    mode: str = "tilt",
    position_sigma=1.0,
    attitude_sigma: float = 1e-3,
    pitch_sigma: float | None = None,
    frame_attitude_sigma=None,
    mount_sigma=None,
    frame1_position_sigma=None,
    points=None,
    outlier_threshold: float = 5.0,
    max_nfev: int | None = None,
) -> Refinement:
    """Refine the tilt (or the full orientation) of frame 2 from tie points and the trajectory.

    Parameters
    ----------
    xy : (n_frames, N, 2) array
        Photo coordinates of the tie points (m, measured, principal point included); NaN
        where a point is not observed. The second frame is adjusted; all frames share the
        common pitch.
    poses : sequence of Pose
        Starting poses (the trajectory's), one per frame.
    camera : Camera
    frame : (3, 3) array
        Rows = conventional X, Y, Z axes in object coordinates (``Tilt.frame``).
    sigma_image : float or (n_frames,) array
        Standard deviation of one photo coordinate (m), e.g. ``0.3 * pixel_pitch``.
    alpha_sigma : float
        Prior sigma of the tilt (rad), from :func:`tilt_prior`; ``inf`` = no prior.
    mode : {"tilt", "eo"}
        ``"tilt"``: one unknown, the tilt correction of frame 2. ``"eo"``: its position (3)
        and angles (3); the angles about the conventional X and Z get ``attitude_sigma``.
    position_sigma : float or (3,) array
        Prior sigma of the position of frame 2 (m), conventional axes (mode ``"eo"``);
        0 holds a coordinate, ``inf`` frees it without a prior.
    attitude_sigma : float
        Prior sigma of the angles about conventional X and Z (rad, mode ``"eo"``); 0 holds
        them, ``inf`` frees them.
    pitch_sigma : float, optional
        Prior sigma (rad) of a pitch common to all frames (a rotation about the conventional
        Y of every frame). The tangents at S1 and S2 come from the same three points, so a
        poor D tilts frame 1 too (by ~4 dD / c); the images see that through the base line
        S1-S2, whose direction in the camera is fixed by the known positions. Default
        ``alpha_sigma / 2``; 0 holds frame 1 fixed.
    frame_attitude_sigma : (3,) or (n_frames, 3) array, optional
        Mode ``"eo"``: the law-implied attitude of EACH frame is a prior with these sigmas
        (rad, about the conventional X, Y, Z; a star tracker's or the law's knowledge,
        independent between frames; 0 holds an angle). The unknowns are then every frame's
        three angles (``frame1.dtheta_x`` ...) instead of frame 2's relative ones and the
        common pitch (``pitch_sigma``, ``attitude_sigma`` and ``alpha_sigma`` are not used), and
        the refined tilt's sigma is that of ``frame2.dtheta_y - frame1.dtheta_y``.
    mount_sigma : float or (3,) array, optional
        With ``frame_attitude_sigma``: the sigma (rad) of a mount error shared by every frame
        (``mount.dtheta_*``, a rotation of all frames about the conventional axes; first order).
    frame1_position_sigma : float or (3,) array, optional
        With ``frame_attitude_sigma``: frame 1's position is free within this sigma (m,
        conventional axes; ``frame1.dS_*``). Default: held (the datum).
    points : (N, 3) array, optional
        Starting object coordinates (m). Default: the optimal intersection with the
        starting poses.
    outlier_threshold : float
        A tie point whose largest normalised residual (residual / sigma) after a robust
        first solve exceeds this is dropped before the final solve.
    max_nfev : int, optional
        Limit on function evaluations per solve.

    Returns
    -------
    Refinement

    Raises
    ------
    DataError
        Fewer than 6 usable tie points.
    ConvergenceError
        The solver failed.

    Convention: see the module docstring; R = R_object_from_camera = Rx(omega) Ry(phi)
    Rz(kappa); corrections in the conventional frame, frame 1 fixed.
    """
    if mode not in MODES:
        raise InputError(f"refine mode = {mode!r}: choose one of {', '.join(MODES)}")
    poses = as_pose_list(poses)
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 3 or xy.shape[-1] != 2 or xy.shape[0] != len(poses):
        raise InputError(
            f"tie points have shape {xy.shape}: expected (n_frames, N, 2) with n_frames = {len(poses)} poses"
        )
    if len(poses) < 2:
        raise InputError("refinement needs at least 2 frames")
    n_frames, n_all = xy.shape[:2]
    F = np.asarray(frame, dtype=float)
    if F.shape != (3, 3) or np.abs(F @ F.T - np.eye(3)).max() > 1e-6:
        raise InputError("frame must be a 3x3 orthonormal matrix (rows = conventional X, Y, Z axes)")
    sig_img = np.broadcast_to(np.asarray(sigma_image, dtype=float), (n_frames,)).copy()
    if not np.all(np.isfinite(sig_img)) or np.any(sig_img <= 0):
        raise InputError(f"sigma_image = {sigma_image!r} m: must be positive, e.g. 0.3 * pixel_pitch")
    if not (alpha_sigma > 0):
        raise InputError(f"alpha_sigma = {alpha_sigma!r} rad: must be > 0 (use inf for no prior)")

    # ---- which pose parameters are free, and their prior sigmas. Each unknown acts on
    # one or more (frame, parameter) pairs with a coefficient.
    if pitch_sigma is None:
        pitch_sigma = alpha_sigma / 2  # tangent at S1: ~4 dD / c, half the tilt's 8 dD / c
    if not (pitch_sigma >= 0):
        raise InputError(f"pitch_sigma = {pitch_sigma!r} rad: must be >= 0 (0 holds frame 1 fixed)")
    free_sigma: list[float] = []
    names: list[str] = []
    index: list[list[tuple[int, int, float]]] = []
    absolute = frame_attitude_sigma is not None
    if absolute and mode != "eo":
        raise InputError("frame_attitude_sigma (the law's attitude of each frame) needs mode = 'eo'")
    if absolute:
        pitch_sigma = 0.0  # frame 1's own angles take its place
    if pitch_sigma > 0:
        index.append([(f, 4, 1.0) for f in range(n_frames)])
        names.append("common.dtheta_y")
        free_sigma.append(pitch_sigma)
    if mode == "tilt":
        index.append([(1, 4, 1.0)])
        names.append("frame2.dtheta_y")
        free_sigma.append(alpha_sigma)
    else:
        psig = np.broadcast_to(np.asarray(position_sigma, dtype=float), (3,))
        if np.any(np.isnan(psig)) or np.any(psig < 0):
            raise InputError(f"position_sigma = {position_sigma!r} m: give sigmas >= 0 (0 holds, inf frees)")
        if not (attitude_sigma >= 0):
            raise InputError(f"attitude_sigma = {attitude_sigma!r} rad: give a sigma >= 0 (0 holds, inf frees)")
        if absolute:
            fa = _frame_sigmas("frame_attitude_sigma", frame_attitude_sigma, n_frames)
            ms = _frame_sigmas("mount_sigma", 0.0 if mount_sigma is None else mount_sigma, 1)[0]
            p1 = _frame_sigmas("frame1_position_sigma", 0.0 if frame1_position_sigma is None
                               else frame1_position_sigma, 1)[0]
            for f in range(n_frames):
                for a in range(3):
                    if fa[f, a] > 0:
                        index.append([(f, 3 + a, 1.0)])
                        names.append(f"frame{f + 1}.{_PARAM_NAMES[3 + a]}")
                        free_sigma.append(fa[f, a])
            for a in range(3):
                if ms[a] > 0:
                    index.append([(f, 3 + a, 1.0) for f in range(n_frames)])
                    names.append(f"mount.{_PARAM_NAMES[3 + a]}")
                    free_sigma.append(ms[a])
            for who, sigmas in ((0, p1), (1, psig)):
                for a in range(3):
                    if sigmas[a] != 0:
                        index.append([(who, a, 1.0)])
                        names.append(f"frame{who + 1}.{_PARAM_NAMES[a]}")
                        free_sigma.append(sigmas[a])
        for k, sg in zip(range(6), (*psig, attitude_sigma, alpha_sigma, attitude_sigma)):
            if absolute:
                break
            if sg == 0:
                continue  # held at its start value
            index.append([(1, k, 1.0)])
            names.append(f"frame2.{_PARAM_NAMES[k]}")
            free_sigma.append(sg)
    free_sigma = np.asarray(free_sigma, dtype=float)
    n_pose = len(index)

    def corrections(p_pose) -> np.ndarray:
        q = np.zeros((n_frames, 6))
        for k, targets in enumerate(index):
            for f, j, c in targets:
                q[f, j] += c * p_pose[k]
        return q

    prior_rows = np.flatnonzero(np.isfinite(free_sigma))

    # ---- tie points: observed at least twice, with a finite start
    observed = np.all(np.isfinite(xy), axis=-1)
    keep = observed.sum(axis=0) >= 2
    notes: list[str] = []
    if points is None:
        if keep.sum() >= _MIN_POINTS:
            from monostereo.geometry.intersection import FLAG_BEHIND, intersect

            inter = intersect(np.where(observed[..., None], xy, np.nan)[:, keep], poses, camera, "rigorous", sigma=sig_img)
            start = np.full((n_all, 3), np.nan)
            start[keep] = inter.xyz
            bad = np.zeros(n_all, bool)
            bad[np.flatnonzero(keep)[(inter.flags & FLAG_BEHIND) != 0]] = True
            keep &= ~bad
        else:
            start = np.full((n_all, 3), np.nan)
    else:
        start = np.asarray(points, dtype=float)
        if start.shape != (n_all, 3):
            raise InputError(f"points have shape {start.shape}: expected ({n_all}, 3)")
    keep &= np.all(np.isfinite(start), axis=-1)
    if keep.sum() < _MIN_POINTS:
        raise DataError(
            f"refinement needs at least {_MIN_POINTS} tie points seen in two frames; got {int(keep.sum())}: "
            "check the matcher settings (more features, wider search) or switch refinement off"
        )

    pix = camera.pixel_pitch[0] if camera.pixel_pitch is not None else None

    def build(sel: np.ndarray):
        """Residual function, sparsity pattern and row bookkeeping for the points ``sel``."""
        idx = np.flatnonzero(sel)
        n = idx.size
        obs = observed[:, idx]
        X0 = start[idx]
        meas = xy[:, idx]
        row_frame, row_point = np.nonzero(obs)
        n_obs = row_frame.size
        m = 2 * n_obs + prior_rows.size
        rows, cols = [], []
        for half in (0, 1):
            rr = 2 * np.arange(n_obs) + half
            for c in range(3):
                rows.append(rr)
                cols.append(n_pose + 3 * row_point + c)
            for k in range(n_pose):  # through the decoupling G every observation sees every pose unknown
                rows.append(rr)
                cols.append(np.full(n_obs, k))
        rows.append(2 * n_obs + np.arange(prior_rows.size))
        cols.append(prior_rows)
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        pattern = sp.csr_matrix((np.ones(rows.size, np.int8), (rows, cols)), shape=(m, n_pose + 3 * n))
        w = 1.0 / sig_img

        def raw(p_pose, X):
            q = corrections(p_pose)
            res = np.empty((n_frames, n, 2))
            for f in range(n_frames):
                S, R = _apply(poses[f], q[f], F)
                res[f] = (camera.photo_from_camera((X - S) @ R) - meas[f]) * w[f]
            return np.where(obs[..., None], res, 0.0)

        # Decoupling: X = X0 + G dp + dX, with G = d(optimal point)/d(pose unknowns) at the
        # start (a per-point Gauss-Newton step). This linear change of variables leaves the
        # estimate and the marginal covariance of dp unchanged but removes the strong
        # coupling of the tilt with every depth, so the trust-region solver converges fast.
        zero = np.zeros(n_pose)
        hx = 1e-6 * rng_m
        Jx = np.stack(
            [(raw(zero, X0 + hx * e) - raw(zero, X0 - hx * e)) / (2 * hx) for e in np.eye(3)], axis=-1
        )  # (n_frames, n, 2, 3)
        Jp = []
        for k, targets in enumerate(index):
            hp = 1e-7 if targets[0][1] >= 3 else 1e-6 * rng_m
            e = np.zeros(n_pose)
            e[k] = hp
            Jp.append((raw(e, X0) - raw(-e, X0)) / (2 * hp))
        Jp = np.stack(Jp, axis=-1)  # (n_frames, n, 2, k)
        Jx_ = np.moveaxis(Jx, 1, 0).reshape(n, 2 * n_frames, 3)
        Jp_ = np.moveaxis(Jp, 1, 0).reshape(n, 2 * n_frames, n_pose)
        N_ = np.einsum("nri,nrj->nij", Jx_, Jx_)
        # a relative ridge of 1e-12 keeps a (near-)degenerate point from stopping the solve
        N_ = N_ + 1e-12 * np.trace(N_, axis1=1, axis2=2)[:, None, None] * np.eye(3) + 1e-300 * np.eye(3)
        G = -np.linalg.solve(N_, np.einsum("nri,nrk->nik", Jx_, Jp_))  # (n, 3, k)

        def fun(p):
            X = X0 + G @ p[:n_pose] + p[n_pose:].reshape(n, 3)
            res = raw(p[:n_pose], X)
            out = res[row_frame, row_point].ravel()
            return np.concatenate([out, p[prior_rows] / free_sigma[prior_rows]])

        fun.G = G
        fun.points = lambda p: X0 + G @ p[:n_pose] + p[n_pose:].reshape(n, 3)
        return fun, pattern, row_frame, row_point, n_obs

    def solve(problem, x0: np.ndarray, loss: str):
        fun, pattern = problem[:2]
        from threadpoolctl import threadpool_limits

        # one BLAS thread: LSMR's vector norms (10^4 elements) took 30 ms each with OpenBLAS's
        # threads on a busy 2-core machine (296 of them: 9 s of a 14 s solve), microseconds without
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                result = least_squares(
                    fun, x0, jac_sparsity=pattern, method="trf", tr_solver="lsmr", loss=loss,
                    x_scale=np.concatenate([pose_scale, np.full(x0.size - n_pose, point_scale)]),
                    max_nfev=max_nfev, xtol=1e-9, ftol=1e-9, gtol=1e-9,
                )
        except (ValueError, np.linalg.LinAlgError) as exc:  # pragma: no cover - defensive
            raise ConvergenceError(f"refinement least squares failed: {exc}") from exc
        if result.status < 0 or not np.all(np.isfinite(result.x)):
            raise ConvergenceError(f"refinement did not converge: {result.message}")
        return result

    def rms(resid, row_frame, n_obs):
        res = resid[: 2 * n_obs].reshape(n_obs, 2)
        out = np.zeros(n_frames)
        for f in range(n_frames):
            rf = res[row_frame == f] * sig_img[f]
            v = float(np.sqrt(np.mean(rf**2))) if rf.size else np.nan
            out[f] = v / pix if pix else v / sig_img[f]
        return out

    # ---- variable scales: the prior sigmas for the pose, the depth sigma for the points
    pose_scale = np.where(np.isfinite(free_sigma), free_sigma, 1.0)
    for k, targets in enumerate(index):
        is_angle = targets[0][1] >= 3
        # the scale of an angle is its prior sigma down to 1e-12 rad: a floor above the sigma (it
        # was 1e-7) leaves the prior row 1e-7 / sigma times stiffer than the variable's scale, and
        # a tilt known to 1e-12 rad (Kepler from exact S1, S2, times) took 81 evaluations, not 18
        pose_scale[k] = np.clip(pose_scale[k], 1e-12, 1e-2) if is_angle else max(pose_scale[k], 1e-3)
    rng_m = float(np.median(np.linalg.norm(start[keep] - poses[0].position, axis=1)))
    base_m = max(float(np.linalg.norm(poses[1].position - poses[0].position)), 1e-9 * rng_m)
    point_scale = float(np.mean(sig_img) * rng_m / camera.fx * max(rng_m / base_m, 1.0))

    # ---- first solve, outlier removal (robust scale of the residuals), final solve
    sel = keep.copy()
    prob1 = build(sel)
    fun1, _, row_frame, row_point, n_obs = prob1
    resid_before = fun1(np.zeros(n_pose + 3 * int(sel.sum())))
    res1 = solve(prob1, np.zeros(n_pose + 3 * int(sel.sum())), "linear")
    comp = np.abs(res1.fun[: 2 * n_obs])
    robust = max(1.4826 * float(np.median(comp)) * np.sqrt(2.0), 1.0)  # ~ sigma0, >= 1
    worst = np.zeros(int(sel.sum()))
    np.maximum.at(worst, row_point, comp.reshape(n_obs, 2).max(axis=1))
    good = worst <= outlier_threshold * robust
    n_out = int((~good).sum())
    if good.sum() < _MIN_POINTS:
        raise DataError(
            f"after removing {n_out} outliers (> {outlier_threshold} sigma) only {int(good.sum())} tie points "
            "remain: check sigma_image and the matches"
        )
    if n_out == 0:
        result, fun2 = res1, fun1
        sel2 = sel
    else:
        idx_sel = np.flatnonzero(sel)
        sel2 = np.zeros(n_all, bool)
        sel2[idx_sel[good]] = True
        prob2 = build(sel2)
        fun2, _, row_frame, row_point, n_obs = prob2
        resid_before = fun2(np.zeros(n_pose + 3 * int(sel2.sum())))
        # start of the final solve: the first solution, points moved into the new variables
        X1 = fun1.points(res1.x)[good]
        x1 = np.concatenate([res1.x[:n_pose], (X1 - start[sel2] - fun2.G @ res1.x[:n_pose]).ravel()])
        result = solve(prob2, x1, "linear")

    # ---- covariance of the pose unknowns: Schur complement over the point blocks
    J = sp.csr_matrix(result.jac)
    m, ncol = J.shape
    dof = max(m - ncol, 1)
    sigma0 = float(np.sqrt(2 * result.cost / dof))
    Jp = J[:, :n_pose].toarray()
    Jx = J[:, n_pose:]
    A = Jp.T @ Jp
    B = (Jx.T @ Jp).T  # (k, 3n)
    C = (Jx.T @ Jx).tocsr()
    npts = (ncol - n_pose) // 3
    Cd = np.zeros((npts, 3, 3))
    Cc = C.tocoo()
    blk_r, blk_c = Cc.row // 3, Cc.col // 3
    same = blk_r == blk_c
    Cd[blk_r[same], Cc.row[same] % 3, Cc.col[same] % 3] = Cc.data[same]
    try:
        Cinv = np.linalg.inv(Cd)
    except np.linalg.LinAlgError as exc:
        raise ConvergenceError("refinement normal matrix is singular for a tie point: points too close to a camera?") from exc
    Bb = B.reshape(n_pose, npts, 3)
    S = A - np.einsum("kni,nij,lnj->kl", Bb, Cinv, Bb)
    try:
        cov = np.linalg.inv(S) * max(sigma0, 1e-300) ** 2
    except np.linalg.LinAlgError as exc:
        raise ConvergenceError("refinement normal matrix is singular: the pose unknowns are not determined") from exc
    cov = 0.5 * (cov + cov.T)  # exactly symmetric (the diagonal is unchanged)

    p = result.x[:n_pose]
    q = corrections(p)
    new_poses = []
    for f in range(n_frames):
        S_, R_ = _apply(poses[f], q[f], F)
        new_poses.append(Pose(S_, R_))
    alpha_prior = relative_tilt(poses[0], poses[1], F)
    alpha = relative_tilt(new_poses[0], new_poses[1], F)
    # the tilt = frame 2's angle about Y minus frame 1's: its combination of the unknowns
    g = np.array([sum(c * (1.0 if f == 1 else -1.0 if f == 0 else 0.0) for f, j, c in targets if j == 4)
                  for targets in index])
    g_prior = np.where(np.isfinite(free_sigma), free_sigma, 0.0) ** 2
    alpha_sigma_prior = float(np.sqrt(np.sum(g**2 * g_prior))) if absolute else float(alpha_sigma)
    X = fun2.points(result.x)
    if sigma0 > 3:
        notes.append(f"sigma0 = {sigma0:.2f}: the image sigma is too optimistic or the model misses something")
    pulled = [n_ for n_, v, sg in zip(names, p, free_sigma) if np.isfinite(sg) and sg > 0 and abs(v) > 3 * sg]
    if pulled:
        notes.append(f"the images pull {', '.join(pulled)} beyond 3 sigma of the prior: check the attitude/trajectory "
                     "sigmas or the matches")
    return Refinement(
        poses=new_poses,
        mode=mode,
        alpha_prior=alpha_prior,
        alpha=alpha,
        alpha_sigma=float(np.sqrt(max(float(g @ cov @ g), 0.0))),
        alpha_sigma_prior=alpha_sigma_prior,
        parameter_names=names,
        parameters=p.copy(),
        covariance=cov,
        points=X,
        inliers=sel2,
        sigma0=sigma0,
        rms_before_px=rms(resid_before, row_frame, n_obs),
        rms_after_px=rms(result.fun, row_frame, n_obs),
        n_points=int(sel2.sum()),
        n_outliers=n_out,
        nfev=int(result.nfev),
        notes=notes,
    )
