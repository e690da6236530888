"""Sparse least squares for bundle adjustments: robust loss, point-block Schur complement, LM.

The one home of the numerics the adjusters share (``refine.adjust`` for a pair,
``refine.block`` for a strip, ``spin.adjust`` and ``spin.precession`` for a spinning body,
through :func:`fit_points_and_globals`). Raw arrays only.

The problems have two kinds of unknowns: *pose* unknowns (a few, or a few per frame) and
*points* (three coordinates each, many). An observation ``a`` (a row pair, or any number of
rows ``d``) depends on one point ``obs_point[a]`` and on one block of ``b`` pose unknowns
``obs_block[a]`` (columns ``b * obs_block[a] ... b * obs_block[a] + b - 1``; a problem whose
every observation sees every pose unknown has one block of all of them). Further pose
unknowns after the blocks (drift coefficients, a prior's columns) are seen by priors only.

With per-observation Jacobians ``A_a`` (pose block) and ``B_a`` (point) and residuals
``r_a``, the normal equations are

    [ U   W ] [dp]     [g_pose]      U = sum A^T A (+ priors),  V_q = sum_{a in q} B^T B,
    [ W^T V ] [dX] = - [g_pt  ],     W_a = A_a^T B_a,  g = J^T r,

and the points are eliminated block by block (the Schur complement)

    S = U - sum_q (sum_{a in q} W_a) V_q^-1 (sum_{b in q} W_b)^T,
    S dp = -g_pose + sum_a W_a V_q^-1 g_pt,q,    dX_q = -V_q^-1 (g_pt,q + sum_{a in q} W_a^T dp).

The covariance of the pose unknowns is ``S^-1`` (times the variance factor), that of a point
``V^-1 + V^-1 W^T S^-1 W V^-1`` (:func:`point_covariances`); :func:`reduced_covariance` gives
``S^-1`` from per-observation Jacobians, :func:`clustered_covariance` the sandwich robust to
errors correlated within a point and between neighbouring points of a frame.

>>> import numpy as np
>>> float(huber_weights(np.array([3.0]), 2.0)[0])  # k / z beyond the threshold
0.6666666666666666
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg
import scipy.sparse

from monostereo.errors import ConvergenceError

__all__ = [
    "huber_weights",
    "huber_rho",
    "soft_l1_weights",
    "soft_l1_rho",
    "robust_sigma_2d",
    "sum_by",
    "observation_pairs",
    "point_normals",
    "schur_reduce",
    "solve_reduced",
    "back_substitute",
    "point_covariances",
    "levenberg_marquardt",
    "jacobian_blocks",
    "schur_covariance",
    "reduced_covariance",
    "clustered_covariance",
    "PointBundleFit",
    "fit_points_and_globals",
]

#: The median of the norm of a 2-D standard normal vector: sqrt(2 ln 2) = sqrt(ln 4).
MEDIAN_NORM_2D = float(np.sqrt(np.log(4.0)))


# --------------------------------------------------------------------------- robust loss
def huber_weights(z: np.ndarray, k: float) -> np.ndarray:
    """IRLS weights of Huber's loss for normalised residual norms ``z`` (1 inside ``k``, ``k / z`` beyond)."""
    return np.where(z <= k, 1.0, k / np.maximum(z, 1e-300))


def huber_rho(z: np.ndarray, k: float) -> np.ndarray:
    """Huber's loss of normalised residual norms ``z``: ``z^2`` inside ``k``, ``2 k z - k^2`` beyond."""
    return np.where(z <= k, z * z, 2 * k * z - k * k)


def soft_l1_weights(z: np.ndarray) -> np.ndarray:
    """IRLS weights of the soft-L1 loss for normalised residuals ``z``: ``1 / sqrt(1 + z^2)``.

    >>> round(float(soft_l1_weights(np.array([0.0, 3.0 ** 0.5]))[1]), 12)
    0.5
    """
    z = np.asarray(z, float)
    return 1.0 / np.sqrt(1.0 + z * z)


def soft_l1_rho(z: np.ndarray) -> np.ndarray:
    """The soft-L1 loss of normalised residuals ``z``: ``2 (sqrt(1 + z^2) - 1)`` (``z^2`` near 0, ``2 |z|`` far out).

    The loss ``scipy.optimize.least_squares(loss="soft_l1")`` applies to each residual
    divided by its ``f_scale``.
    """
    z = np.asarray(z, float)
    return 2.0 * (np.sqrt(1.0 + z * z) - 1.0)


def robust_sigma_2d(norms: np.ndarray) -> float:
    """The sigma of one coordinate from the median of 2-D residual norms (``median / sqrt(ln 4)``).

    >>> rng = np.random.default_rng(1)
    >>> round(robust_sigma_2d(np.linalg.norm(rng.normal(0, 2.0, (20000, 2)), axis=1)), 1)
    2.0
    """
    norms = np.asarray(norms, float)
    return float(np.median(norms)) / MEDIAN_NORM_2D if norms.size else 0.0


# --------------------------------------------------------------------------- bookkeeping
def sum_by(idx: np.ndarray, vals: np.ndarray, size: int) -> np.ndarray:
    """``out[k] = sum of vals[m] where idx[m] == k`` for (M, ...) values (bincount per component)."""
    flat = vals.reshape(vals.shape[0], -1)
    out = np.empty((size, flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.bincount(idx, flat[:, c], minlength=size)
    return out.reshape((size,) + vals.shape[1:])


def observation_pairs(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs (a, b) of observation indices that share a point (a == b included).

    >>> a, b = observation_pairs(np.array([0, 1, 0]))
    >>> sorted(zip(a.tolist(), b.tolist()))
    [(0, 0), (0, 2), (1, 1), (2, 0), (2, 2)]
    """
    order = np.argsort(p, kind="stable")
    ps = p[order]
    starts = np.flatnonzero(np.r_[True, ps[1:] != ps[:-1]])
    counts = np.diff(np.r_[starts, ps.size])
    pos = np.arange(ps.size) - np.repeat(starts, counts)
    cnt = np.repeat(counts, counts)
    A, B = [], []
    for d in range(int(counts.max()) if counts.size else 0):
        i = np.flatnonzero(pos + d < cnt)
        A.append(order[i])
        B.append(order[i + d])
        if d:
            A.append(order[i + d])
            B.append(order[i])
    if not A:
        return np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(A), np.concatenate(B)


# --------------------------------------------------------------------------- normal equations
def point_normals(J_pose: np.ndarray, J_point: np.ndarray, r: np.ndarray, obs_block: np.ndarray,
                  obs_point: np.ndarray, n_blocks: int, n_points: int, weights: np.ndarray | None = None):
    """The observation part of the normal equations from per-observation Jacobians.

    Parameters
    ----------
    J_pose : (M, d, b)
        Jacobian of each observation's ``d`` residuals by its pose block's ``b`` unknowns.
    J_point : (M, d, 3)
        ... by its point's coordinates.
    r : (M, d)
        Residuals (normalised: divided by their sigmas).
    obs_block, obs_point : (M,) int
        The pose block and the point of each observation.
    n_blocks, n_points : int
    weights : (M,), optional
        IRLS weights of the observations (robust loss).

    Returns
    -------
    U_blocks : (n_blocks, b, b)
        ``sum A^T w A`` per pose block.
    g_blocks : (n_blocks, b)
        ``sum A^T w r`` per pose block.
    V : (n_points, 3, 3), g_pt : (n_points, 3)
        ``sum B^T w B`` and ``sum B^T w r`` per point.
    W : (M, b, 3)
        ``A^T w B`` per observation.
    """
    wo = 1.0 if weights is None else np.asarray(weights, float)[:, None, None]
    JpT = np.swapaxes(J_pose * wo, 1, 2)  # (M, b, d)
    U_blocks = sum_by(obs_block, JpT @ J_pose, n_blocks)
    g_blocks = sum_by(obs_block, (JpT @ r[:, :, None])[:, :, 0], n_blocks)
    JxT = np.swapaxes(J_point * wo, 1, 2)  # (M, 3, d)
    V = sum_by(obs_point, JxT @ J_point, n_points)
    g_pt = sum_by(obs_point, (JxT @ r[:, :, None])[:, :, 0], n_points)
    W = JpT @ J_point
    return U_blocks, g_blocks, V, g_pt, W


def schur_reduce(U: np.ndarray, g_pose: np.ndarray, V: np.ndarray, g_pt: np.ndarray, W: np.ndarray,
                 obs_block: np.ndarray, obs_point: np.ndarray, n_blocks: int, lam: float = 0.0,
                 used: np.ndarray | None = None):
    """The reduced system ``S dp = rhs`` of the pose unknowns, the points eliminated (Levenberg-Marquardt damped).

    Parameters
    ----------
    U : (P, P)
        Pose-pose normal matrix (observations and priors); the first ``n_blocks * b`` unknowns
        are the blocks the observations see (``b = W.shape[1]``), frame-major.
    g_pose : (P,)
        Pose gradient ``J^T r``.
    V, g_pt, W, obs_block, obs_point
        As :func:`point_normals` returns them.
    n_blocks : int
        The number of pose blocks (``n_blocks * b <= P``).
    lam : float
        Marquardt's damping: ``lam * diag`` added to U and to every V block.
    used : (N,) bool, optional
        Points that take part; the others are held (their V is replaced by the identity).

    Returns
    -------
    S : (P, P), rhs : (P,)
        The reduced matrix and right-hand side (``-g_pose + sum W V^-1 g_pt``).
    Vinv : (N, 3, 3)
        The inverses of the (damped) point blocks.
    Y : (M, b, 3)
        ``W V^-1`` per observation (for the back-substitution and the point covariances).

    A pose unknown that nothing constrains (a zero diagonal, e.g. a dropped frame) is held:
    1 is added to its diagonal.
    """
    b = W.shape[1]
    nb = int(n_blocks)
    Vd = V + lam * np.einsum("nii->ni", V)[:, :, None] * np.eye(3) + 1e-300 * np.eye(3)
    if used is not None:
        Vd[~used] = np.eye(3)
    Vinv = np.linalg.inv(Vd)
    Y = W @ Vinv[obs_point]  # (M, b, 3)
    Sm = U + lam * np.diag(np.diag(U))
    rhs = -np.asarray(g_pose, float).copy()
    corr = sum_by(obs_block, (Y @ g_pt[obs_point][:, :, None])[:, :, 0], nb)
    rhs[: b * nb] += corr.ravel()
    if nb == 1:  # one block: sum over the points of (sum W) V^-1 (sum W)^T, no pairs needed
        Wq = sum_by(obs_point, W, Vinv.shape[0])
        Sb = np.einsum("nij,njk,nlk->il", Wq, Vinv, Wq)
    else:
        a, c = observation_pairs(obs_point)
        Sb = sum_by(obs_block[a] * nb + obs_block[c], Y[a] @ np.swapaxes(W[c], 1, 2), nb * nb)
        Sb = Sb.reshape(nb, nb, b, b).transpose(0, 2, 1, 3).reshape(b * nb, b * nb)
    Sm[: b * nb, : b * nb] -= Sb
    idle = np.flatnonzero(np.diag(U) <= 0)  # unknowns nothing constrains (a dropped frame): held
    Sm[idle, idle] += 1.0
    return Sm, rhs, Vinv, Y


def solve_reduced(S: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """The step of the reduced system (symmetric solve); None when S is singular or the step not finite.

    The system is solved with Jacobi scaling, ``(D S D) y = D rhs``, ``dp = D y``, ``D = diag(S)^-1/2``:
    the unknowns mix radians and metres (and priors of very different weight), so ``S`` itself can be
    scaled badly enough (condition numbers of 1e25 in mode ``eo`` of a velocity-law job) for LAPACK to
    warn although the scaled system is well conditioned.
    """
    d = np.diag(S)
    scale = np.where(d > 0, 1.0 / np.sqrt(np.where(d > 0, d, 1.0)), 1.0)
    try:
        y = scipy.linalg.solve(S * np.outer(scale, scale), rhs * scale, assume_a="sym")
    except (np.linalg.LinAlgError, ValueError):
        return None
    dp = y * scale
    return dp if np.all(np.isfinite(dp)) else None


def back_substitute(dp: np.ndarray, g_pt: np.ndarray, W: np.ndarray, Vinv: np.ndarray, obs_block: np.ndarray,
                    obs_point: np.ndarray, n_blocks: int, used: np.ndarray | None = None) -> np.ndarray:
    """The point steps ``dX = -V^-1 (g_pt + sum W^T dp)`` (N, 3); held points (``~used``) do not move."""
    b = W.shape[1]
    dpb = dp[: b * n_blocks].reshape(n_blocks, b)
    h = g_pt + sum_by(obs_point, (np.swapaxes(W, 1, 2) @ dpb[obs_block][:, :, None])[:, :, 0], g_pt.shape[0])
    dX = -(Vinv @ h[:, :, None])[:, :, 0]
    if used is not None:
        dX[~used] = 0
    return dX


def point_covariances(C_blocks: np.ndarray, Vinv: np.ndarray, Y: np.ndarray, obs_block: np.ndarray,
                      obs_point: np.ndarray, variance: float = 1.0) -> np.ndarray:
    """Covariances of the points ``variance * (V^-1 + V^-1 W^T C W V^-1)`` (N, 3, 3).

    ``C_blocks`` is the covariance of the pose blocks (n_blocks, n_blocks, b, b) WITHOUT the
    variance factor (the inverse reduced matrix), ``Vinv`` and ``Y`` from :func:`schur_reduce`
    at ``lam = 0``.
    """
    a, c = observation_pairs(obs_point)
    N = Vinv.shape[0]
    return variance * (Vinv + sum_by(obs_point[a], np.swapaxes(Y[a], 1, 2) @ C_blocks[obs_block[a], obs_block[c]] @ Y[c], N))


# --------------------------------------------------------------------------- the damped iteration
def levenberg_marquardt(state, cost: Callable, normals: Callable, step: Callable, *, max_iterations: int = 50,
                        tolerance: float = 1e-9, lam: float = 1e-6, tries: int = 12):
    """Levenberg-Marquardt over any state, with the damping of Marquardt (``lam * diag``).

    Parameters
    ----------
    state
        The start (any object).
    cost : callable(state) -> (float, aux)
        The objective (sum of squared normalised residuals, or a robust loss) and whatever
        ``normals`` needs of the residuals.
    normals : callable(state, aux) -> system
        The linearisation at ``state`` (e.g. the pieces for :func:`schur_reduce`).
    step : callable(state, system, lam) -> new state or None
        The damped step (None: the damped system is singular; the damping grows).
    max_iterations, tolerance
        Stop after so many accepted steps, or when the relative decrease of the cost is
        below ``tolerance``.
    lam, tries
        Start damping; rejected steps per iteration before giving up (the damping grows
        tenfold on each, shrinks tenfold after an accepted step, not below 1e-12).

    Returns
    -------
    state, cost, aux, iterations
    """
    cur, aux = cost(state)
    it = 0
    for it in range(1, max_iterations + 1):
        system = normals(state, aux)
        accepted = False
        for _ in range(tries):
            new_state = step(state, system, lam)
            if new_state is None:
                lam *= 10
                continue
            new, aux2 = cost(new_state)
            if np.isfinite(new) and new <= cur:
                accepted = True
                break
            lam *= 10
        if not accepted:
            break
        rel = (cur - new) / max(cur, 1e-300)
        state, cur, aux = new_state, new, aux2
        lam = max(lam / 10, 1e-12)
        if rel < tolerance:
            break
    return state, cur, aux, it


# --------------------------------------------------------------------------- from a sparse Jacobian
def jacobian_blocks(J, n_global: int):
    """Split a sparse Jacobian with ``n_global`` dense leading columns and 3-column point blocks.

    Returns ``A = Jg^T Jg`` (n_global, n_global), ``V`` (N, 3, 3) the diagonal point blocks
    and ``W`` (N, n_global, 3) the pose-point blocks (``N = (columns - n_global) / 3``).
    """
    J = scipy.sparse.csr_matrix(J)
    ncol = J.shape[1]
    npts = (ncol - n_global) // 3
    Jg = J[:, :n_global].toarray()
    Jx = J[:, n_global:]
    A = Jg.T @ Jg
    W = np.asarray((Jx.T @ Jg)).reshape(npts, 3, n_global).transpose(0, 2, 1)
    C = (Jx.T @ Jx).tocoo()
    V = np.zeros((npts, 3, 3))
    br, bc = C.row // 3, C.col // 3
    same = br == bc
    V[br[same], C.row[same] % 3, C.col[same] % 3] = C.data[same]
    return A, V, W


def schur_covariance(J, n_global: int, variance: float = 1.0, *, skip_singular_points: bool = False) -> np.ndarray:
    """Covariance of the ``n_global`` leading unknowns of a sparse least-squares Jacobian, points eliminated.

    ``variance * (A - sum_q W_q V_q^-1 W_q^T)^-1`` over the 3-column point blocks of ``J``
    (a point's columns must not be shared with another point). A singular point block raises
    :class:`~monostereo.errors.ConvergenceError`, or is left out with ``skip_singular_points``;
    a singular reduced matrix raises it too.
    """
    A, V, W = jacobian_blocks(J, n_global)
    if skip_singular_points:
        ok = np.abs(np.linalg.det(V)) > 0
        Vinv = np.zeros_like(V)
        if ok.any():
            try:
                Vinv[ok] = np.linalg.inv(V[ok])
            except np.linalg.LinAlgError:  # pragma: no cover - det > 0 but numerically singular
                for q in np.flatnonzero(ok):
                    try:
                        Vinv[q] = np.linalg.inv(V[q])
                    except np.linalg.LinAlgError:
                        pass
    else:
        try:
            Vinv = np.linalg.inv(V)
        except np.linalg.LinAlgError as exc:
            raise ConvergenceError("the normal matrix is singular for a point: points too close to a camera, or "
                                   "seen along one ray?") from exc
    S = A - np.einsum("nki,nij,nlj->kl", W, Vinv, W)
    try:
        cov = np.linalg.inv(S) * variance
    except np.linalg.LinAlgError as exc:
        raise ConvergenceError("the reduced normal matrix is singular: the pose unknowns are not determined") from exc
    return cov


# --------------------------------------------------------------------------- from per-observation Jacobians
def reduced_covariance(J_pose: np.ndarray, J_point: np.ndarray, obs_point: np.ndarray, n_points: int,
                       variance: float = 1.0) -> np.ndarray | None:
    """Covariance of the pose unknowns of a one-block problem, the points eliminated: ``variance * S^-1``.

    The per-observation form of :func:`schur_covariance` with ``skip_singular_points``:
    ``J_pose`` (M, d, b) and ``J_point`` (M, d, 3) as :func:`point_normals` takes them (every
    observation sees the one block of ``b`` unknowns); a point whose normal block is singular
    is left out of the reduction. None when the reduced matrix is singular.
    """
    M = J_pose.shape[0]
    block = np.zeros(M, np.int64)
    r0 = np.zeros(J_pose.shape[:2])
    Ub, gb, V, g_pt, W = point_normals(J_pose, J_point, r0, block, obs_point, 1, n_points)
    ok = np.abs(np.linalg.det(V)) > 0
    W = np.where(ok[obs_point][:, None, None], W, 0.0)
    S, *_ = schur_reduce(Ub[0], gb[0], V, g_pt, W, block, obs_point, 1, used=ok)
    try:
        return np.linalg.inv(S) * variance
    except np.linalg.LinAlgError:
        return None


def clustered_covariance(J_pose: np.ndarray, J_point: np.ndarray, r: np.ndarray, obs_point: np.ndarray,
                         n_points: int, obs_frame: np.ndarray | None = None, obs_px: np.ndarray | None = None,
                         neighbour_px: float = 0.0) -> np.ndarray | None:
    """Covariance of the pose unknowns robust to correlated errors (a one-block problem).

    The sandwich ``S^-1 M S^-1 P / (P - 1)`` with the points profiled out (``s_a`` the score
    of observation a's reduced Jacobian ``A_a - B_a V_q^-1 sum_{b in q} B_b^T A_b``, S their
    normal matrix, P the points) and

        M = sum_a sum_b K_ab s_a s_b^T,    K_ab = 1 for two observations of one point (any
        frames) and for two points of one frame less than ``neighbour_px`` apart,

    i.e. clustered by point and, with ``neighbour_px`` > 0, the spatial correlation between
    neighbouring points of a frame (Conley 1999, J. Econometrics 92, 1, with the truncated
    kernel). M need not be positive definite: callers use the diagonal, never below that of
    least squares. ``J_pose`` (M, d, b), ``J_point`` (M, d, 3) and the residuals ``r``
    (M, d) as :func:`point_normals`; ``obs_frame`` and ``obs_px`` (M, 2; pixels, any
    origin) the frame and image position of each observation. None with fewer than 10
    points or a singular S.
    """
    if n_points < 10:
        return None
    b = J_pose.shape[2]
    JxT = np.swapaxes(J_point, 1, 2)  # (M, 3, d)
    V = sum_by(obs_point, JxT @ J_point, n_points)
    Wq = sum_by(obs_point, JxT @ J_pose, n_points)  # (N, 3, b): sum B^T A per point
    ok = np.abs(np.linalg.det(V)) > 0
    Vinv = np.zeros_like(V)
    Vinv[ok] = np.linalg.inv(V[ok])
    red = J_pose - J_point @ (Vinv @ Wq)[obs_point]  # (M, d, b)
    red = np.where(ok[obs_point][:, None, None], red, 0.0)
    S = np.einsum("mdi,mdj->ij", red, red)
    s_obs = np.einsum("mdi,md->mi", red, r)  # (M, b)
    s_pt = sum_by(obs_point, s_obs, n_points)
    Mm = s_pt.T @ s_pt
    if neighbour_px > 0 and obs_frame is not None and obs_px is not None:
        from scipy.spatial import cKDTree

        for f in np.unique(obs_frame):
            idx = np.flatnonzero(obs_frame == f)
            pairs = cKDTree(obs_px[idx]).query_pairs(neighbour_px, output_type="ndarray")
            if len(pairs) == 0:
                continue
            a, c = idx[pairs[:, 0]], idx[pairs[:, 1]]
            keep = obs_point[a] != obs_point[c]
            C = s_obs[a[keep]].T @ s_obs[c[keep]]
            Mm += C + C.T
    try:
        Si = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return None
    del b
    return Si @ Mm @ Si * (n_points / (n_points - 1))


# --------------------------------------------------------------------------- one block and points
@dataclass
class PointBundleFit:
    """The result of :func:`fit_points_and_globals`.

    Attributes
    ----------
    g : (b,) ndarray
        The global unknowns.
    X : (N, 3) ndarray
        The points.
    r : (M, d) ndarray
        The residuals (normalised) of the observations at the solution.
    cost : float
        Half the sum of the loss at the solution (``0.5 sum r^2`` for the linear loss, the
        cost ``scipy.optimize.least_squares`` reports).
    iterations : int
        Accepted Levenberg-Marquardt steps.
    J_global : (M, d, b) ndarray
        Jacobian of the residuals by the global unknowns at the solution (no loss weights).
    J_point : (M, d, 3) ndarray
        ... by each observation's point.
    """

    g: np.ndarray
    X: np.ndarray
    r: np.ndarray
    cost: float
    iterations: int
    J_global: np.ndarray
    J_point: np.ndarray


def _loss_rho(loss: str, z: np.ndarray) -> np.ndarray:
    if loss == "linear":
        return z * z
    if loss == "soft_l1":
        return soft_l1_rho(z)
    return huber_rho(np.abs(z), 1.0)


def _loss_scaling(loss: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per residual: the factors of the Jacobian row and of the residual that make the normal
    equations the Gauss-Newton ones of the robust cost (Triggs et al. 2000, as
    ``scipy.optimize.least_squares`` scales them): with ``s = z^2`` and the loss
    ``rho(s)``, the row is scaled by ``sqrt(rho' + 2 s rho'')``, the residual by
    ``rho' / sqrt(rho' + 2 s rho'')`` (gradient ``rho' J^T r``). Huber's loss, whose
    ``rho' + 2 s rho''`` vanishes beyond the threshold, is reweighted (both by ``sqrt(rho')``)."""
    if loss == "linear":
        one = np.ones_like(z)
        return one, one
    s = z * z
    if loss == "huber":  # rho'' = 0 beyond the threshold: the corrected row vanishes; reweighted instead
        w = np.sqrt(huber_weights(np.abs(z), 1.0))
        return w, w
    rho1 = 1.0 / np.sqrt(1.0 + s)  # soft_l1
    rho2 = -0.5 * rho1**3
    js = np.sqrt(np.maximum(rho1 + 2.0 * rho2 * s, np.finfo(float).eps))
    return js, rho1 / js


LOSSES = ("linear", "soft_l1", "huber")


def fit_points_and_globals(raw: Callable, g0: np.ndarray, X0: np.ndarray, obs_point: np.ndarray, *,
                           global_steps: np.ndarray, point_step: float, loss: str = "linear", f_scale: float = 1.0,
                           max_iterations: int = 100, tolerance: float = 1e-12) -> PointBundleFit:
    """Least squares of a few global unknowns seen by every observation and of the points.

    Levenberg-Marquardt (:func:`levenberg_marquardt`) on the Schur complement over the 3 x 3
    point blocks (:func:`schur_reduce`, :func:`back_substitute`), Jacobians by central
    differences, a robust loss applied to every residual as ``scipy.optimize.least_squares``
    does (the same cost, and its Gauss-Newton scaling of the rows: the same minimum).

    Parameters
    ----------
    raw : callable(g, X) -> (M, d) ndarray
        The residuals (normalised: divided by their sigmas, e.g. pixels) of the M
        observations; observation a depends on the globals and on the point ``obs_point[a]``
        only (the point Jacobian is taken by moving every point at once).
    g0 : (b,) array_like, X0 : (N, 3) array_like
        The start.
    obs_point : (M,) int
        The point of every observation.
    global_steps : (b,) array_like
        Central-difference steps of the globals; ``point_step`` that of the coordinates.
    loss : {"linear", "soft_l1", "huber"}
        The loss of each residual divided by ``f_scale`` (``soft_l1``: ``2 (sqrt(1 + z^2) - 1)``;
        ``huber``: ``z^2`` inside 1, ``2 |z| - 1`` beyond).
    max_iterations, tolerance
        As :func:`levenberg_marquardt`.

    Returns
    -------
    PointBundleFit

    >>> # a line through points seen with an offset: y_obs = X + g
    >>> rng = np.random.default_rng(0)
    >>> X_true = rng.normal(size=(5, 3)); obs_point = np.repeat(np.arange(5), 2)
    >>> shift = np.array([[0.0, 0, 0], [0.5, 0, 0]])[np.tile([0, 1], 5)]
    >>> meas = X_true[obs_point] + shift
    >>> raw = lambda g, X: X[obs_point] + np.outer(np.tile([0, 1], 5), g) - meas
    >>> fit = fit_points_and_globals(raw, np.zeros(3), np.zeros((5, 3)), obs_point,
    ...                              global_steps=np.full(3, 1e-6), point_step=1e-6)
    >>> (np.round(fit.g, 9) + 0.0).tolist(), bool(np.allclose(fit.X, X_true))
    ([0.5, 0.0, 0.0], True)
    """
    if loss not in LOSSES:
        raise ValueError(f"loss = {loss!r}: expected one of {LOSSES}")
    obs_point = np.asarray(obs_point, np.int64)
    n_points = int(np.asarray(X0).shape[0])
    block = np.zeros(obs_point.size, np.int64)
    hg = np.asarray(global_steps, float)
    eye_g, eye_x = np.eye(hg.size), np.eye(3)
    C = float(f_scale)

    def cost(state):
        r = raw(*state)
        return float(C * C * _loss_rho(loss, r / C).sum()), r

    def jacobians(state):
        g, X = state
        Jx = np.stack([(raw(g, X + point_step * e) - raw(g, X - point_step * e)) / (2 * point_step) for e in eye_x],
                      axis=-1)  # (M, d, 3)
        Jg = np.stack([(raw(g + h * e, X) - raw(g - h * e, X)) / (2 * h) for h, e in zip(hg, eye_g)],
                      axis=-1)  # (M, d, b)
        return Jg, Jx

    def normals(state, r):
        Jg, Jx = jacobians(state)
        js, rs = _loss_scaling(loss, r / C)  # per residual
        Ub, gb, V, g_pt, W = point_normals(Jg * js[:, :, None], Jx * js[:, :, None], r * rs, block, obs_point, 1,
                                           n_points)
        return Ub[0], gb[0], V, g_pt, W

    def step(state, system, lam):
        U, g, V, g_pt, W = system
        S, rhs, Vinv, _ = schur_reduce(U, g, V, g_pt, W, block, obs_point, 1, lam)
        dp = solve_reduced(S, rhs)
        if dp is None:
            return None
        dX = back_substitute(dp, g_pt, W, Vinv, block, obs_point, 1)
        return state[0] + dp, state[1] + dX

    state = (np.asarray(g0, float).copy(), np.asarray(X0, float).copy())
    state, cur, r, it = levenberg_marquardt(state, cost, normals, step, max_iterations=max_iterations,
                                            tolerance=tolerance)
    Jg, Jx = jacobians(state)
    return PointBundleFit(state[0], state[1], r, 0.5 * cur, it, Jg, Jx)
