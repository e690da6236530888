"""The shared bundle-adjustment solver (monostereo.geometry.lsq) against scipy.optimize.least_squares.

Reference: ``scipy.optimize.least_squares`` (an independent implementation: a trust-region
solver on the full Jacobian, no Schur complement, its own Huber loss) on the same small
bundle problem: 3 frames 100 m apart, 1000 m above 20 points, f = 50 mm, 1 um photo sigma,
each frame's position (1 m) and attitude (1 mrad) known a priori. The shared solver
eliminates the points by the Schur complement and iterates Levenberg-Marquardt; both must
reach the same minimum, and the covariance of the poses from the reduced normal matrix must
be the pose block of scipy's ``(J^T J)^-1``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from monostereo.geometry.camera import Camera
from monostereo.geometry.lsq import (
    back_substitute,
    huber_rho,
    huber_weights,
    levenberg_marquardt,
    point_covariances,
    point_normals,
    schur_covariance,
    schur_reduce,
    solve_reduced,
)

CAM = Camera(0.05)
SIGMA = 1e-6  # m, photo
SIG_POS, SIG_ATT = 1.0, 1e-3  # m, rad
N_FRAMES, N_POINTS = 3, 20


def _problem(seed=0, blunders=0):
    rng = np.random.default_rng(seed)
    S_prior = np.array([[-100.0, 0, 1000], [0, 0, 1000], [100.0, 0, 1000]])
    R_prior = np.repeat(np.eye(3)[None], N_FRAMES, axis=0)  # looking down (-Z)
    # the truth: the priors off by a fraction of their sigmas
    dS = rng.normal(0, 0.5 * SIG_POS, (N_FRAMES, 3))
    w = rng.normal(0, 0.5 * SIG_ATT, (N_FRAMES, 3))
    X = np.stack([rng.uniform(-300, 300, N_POINTS), rng.uniform(-300, 300, N_POINTS),
                  rng.uniform(-50, 50, N_POINTS)], -1)
    f, p = np.meshgrid(np.arange(N_FRAMES), np.arange(N_POINTS), indexing="ij")
    f, p = f.ravel(), p.ravel()
    x_true = np.concatenate([np.concatenate([dS, w], axis=1).ravel(), X.ravel()])
    pr = dict(S=S_prior, R=R_prior, f=f, p=p)
    xy = _project(x_true, pr) + rng.normal(0, SIGMA, (f.size, 2))
    if blunders:
        xy[rng.choice(f.size, blunders, replace=False)] += 30 * SIGMA
    pr["xy"] = xy
    x0 = x_true.copy()
    x0[: 6 * N_FRAMES] = 0.0  # start at the priors
    x0[6 * N_FRAMES:] += rng.normal(0, 2.0, 3 * N_POINTS)  # and 2 m off in the points
    return pr, x0


def _project(x, pr):
    q = x[: 6 * N_FRAMES].reshape(N_FRAMES, 6)
    X = x[6 * N_FRAMES:].reshape(-1, 3)
    S = pr["S"] + q[:, :3]
    R = Rotation.from_rotvec(q[:, 3:]).as_matrix() @ pr["R"]
    f, p = pr["f"], pr["p"]
    pc = np.einsum("mi,mij->mj", X[p] - S[f], R[f])
    return CAM.photo_from_camera(pc)


def _obs_residuals(x, pr):
    return (_project(x, pr) - pr["xy"]) / SIGMA  # (M, 2)


def _prior_w():
    return np.tile(np.r_[np.full(3, 1 / SIG_POS), np.full(3, 1 / SIG_ATT)], N_FRAMES)


def _fun(x, pr):
    """All residuals, for scipy: observations, then the pose priors (x_pose / sigma)."""
    return np.concatenate([_obs_residuals(x, pr).ravel(), x[: 6 * N_FRAMES] * _prior_w()])


def _jacobians(x, pr):
    """Per-observation central-difference Jacobians: (M, 2, 6) by the frame's pose, (M, 2, 3) by the point."""
    f = pr["f"]
    Jp = np.empty((f.size, 2, 6))
    for j in range(6):
        h = 1e-4 if j < 3 else 1e-8
        e = np.zeros_like(x)
        e[j: 6 * N_FRAMES: 6] = h  # every frame at once: an observation sees only its own
        Jp[:, :, j] = (_obs_residuals(x + e, pr) - _obs_residuals(x - e, pr)) / (2 * h)
    Jx = np.empty((f.size, 2, 3))
    for c in range(3):
        e = np.zeros_like(x)
        e[6 * N_FRAMES + c::3] = 1e-4
        Jx[:, :, c] = (_obs_residuals(x + e, pr) - _obs_residuals(x - e, pr)) / 2e-4
    return Jp, Jx


def _shared_solve(pr, x0, huber_k=None):
    """The shared solver: LM on the Schur-reduced system, rows of 1 (Huber per coordinate) or of 2."""
    f, p = pr["f"], pr["p"]
    pw2 = _prior_w() ** 2
    n6 = 6 * N_FRAMES

    def rows(x):
        r = _obs_residuals(x, pr)
        if huber_k is None:
            return r, f, p
        return r.reshape(-1, 1), np.repeat(f, 2), np.repeat(p, 2)

    def cost(x):
        r, _, _ = rows(x)
        z = np.abs(r).ravel()
        obs = np.sum(z**2) if huber_k is None else np.sum(huber_rho(z, huber_k))
        return obs + np.sum(pw2 * x[:n6] ** 2), r

    def normals(x, r):
        Jp, Jx = _jacobians(x, pr)
        _, fb, pb = rows(x)
        if huber_k is not None:
            Jp, Jx = Jp.reshape(-1, 1, 6), Jx.reshape(-1, 1, 3)
        w = None if huber_k is None else huber_weights(np.abs(r[:, 0]), huber_k)
        Ub, gb, V, g_pt, W = point_normals(Jp, Jx, r, fb, pb, N_FRAMES, N_POINTS, w)
        U = np.zeros((n6, n6))
        for k in range(N_FRAMES):
            U[6 * k:6 * k + 6, 6 * k:6 * k + 6] = Ub[k]
        U[np.diag_indices(n6)] += pw2
        g = gb.ravel() + pw2 * x[:n6]
        return U, g, V, g_pt, W, fb, pb

    def step(x, system, lam):
        U, g, V, g_pt, W, fb, pb = system
        Sm, rhs, Vinv, _ = schur_reduce(U, g, V, g_pt, W, fb, pb, N_FRAMES, lam)
        dp = solve_reduced(Sm, rhs)
        if dp is None:
            return None
        dX = back_substitute(dp, g_pt, W, Vinv, fb, pb, N_FRAMES)
        return x + np.concatenate([dp, dX.ravel()])

    x, c, r, it = levenberg_marquardt(x0.copy(), cost, normals, step, max_iterations=100, tolerance=1e-14)
    U, g, V, g_pt, W, fb, pb = normals(x, r)
    Sm, _, Vinv, Y = schur_reduce(U, g, V, g_pt, W, fb, pb, N_FRAMES)
    return x, Sm, Vinv, Y, fb, pb, it


def test_shared_solver_reaches_scipy_least_squares_minimum_and_covariance():
    """Linear loss: same minimum as scipy's trust-region solver; S^-1 = pose block of (J^T J)^-1."""
    pr, x0 = _problem()
    ref = least_squares(_fun, x0, args=(pr,), method="trf", x_scale="jac",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    x, Sm, Vinv, Y, fb, pb, it = _shared_solve(pr, x0)
    assert it < 30
    n6 = 6 * N_FRAMES
    # covariances (unit variance factor): reduced system vs the full normal matrix of scipy's Jacobian
    J = ref.jac
    C_full = np.linalg.inv(J.T @ J)
    C = np.linalg.inv(Sm)
    sd, sd_ref = np.sqrt(np.diag(C)), np.sqrt(np.diag(C_full[:n6, :n6]))
    assert np.allclose(sd, sd_ref, rtol=1e-4)
    # the same minimum: within 1 % of a sigma (scipy stops on its step size, a little short:
    # the shared solver's cost is not above scipy's)
    assert np.all(np.abs(x[:n6] - ref.x[:n6]) < 0.01 * sd)
    assert np.all(np.abs(x[n6:] - ref.x[n6:]) < 0.01 * np.sqrt(np.diag(C_full[n6:, n6:])))
    assert 0.5 * np.sum(_fun(x, pr) ** 2) <= ref.cost * (1 + 1e-12)
    # the points' covariances from the pose blocks: V^-1 + Y^T C Y
    Cb = C.reshape(N_FRAMES, 6, N_FRAMES, 6).transpose(0, 2, 1, 3)
    pc = point_covariances(Cb, Vinv, Y, fb, pb)
    sd_pt = np.sqrt(np.diagonal(pc, axis1=1, axis2=2)).ravel()
    assert np.allclose(sd_pt, np.sqrt(np.diag(C_full[n6:, n6:])), rtol=1e-4)
    # and the same pose covariance from the sparse Jacobian (the spin adjuster's way)
    assert np.allclose(np.sqrt(np.diag(schur_covariance(J, n6))), sd_ref, rtol=1e-6)


@pytest.mark.slow
def test_shared_huber_matches_scipy_huber_loss():
    """Huber's loss per coordinate (k = 2): IRLS in the shared solver reaches scipy's ``loss="huber"`` minimum.

    scipy's rho with ``f_scale = k`` is ``k^2 rho(r^2 / k^2)`` = ``r^2`` within k, ``2 k |r| - k^2``
    beyond: exactly :func:`huber_rho` (and scipy applies it to the prior rows too, which stay
    inside k here; the test checks that).
    """
    k = 2.0
    pr, x0 = _problem(seed=3, blunders=6)
    ref = least_squares(_fun, x0, args=(pr,), method="trf", loss="huber", f_scale=k,
                        x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    x, Sm, *_ = _shared_solve(pr, x0, huber_k=k)
    n6 = 6 * N_FRAMES
    assert np.abs(x[:n6] * _prior_w()).max() < k  # the priors are inside Huber's threshold
    sd = np.sqrt(np.diag(np.linalg.inv(Sm)))
    assert np.all(np.abs(x[:n6] - ref.x[:n6]) < 0.01 * sd)  # the same minimum, within 1 % of a sigma
    # the objective: 2 x scipy's cost (to 1e-6: scipy stops on its step size)
    z = np.abs(_fun(x, pr))
    assert np.sum(huber_rho(z, k)) == pytest.approx(2 * ref.cost, rel=1e-6)
    assert np.sum(huber_rho(z, k)) <= 2 * ref.cost * (1 + 1e-12)
    # the blunders are down-weighted, not fitted: the plain least-squares solution differs
    ls, *_ = _shared_solve(pr, x0)
    assert np.abs(ls[:n6] - x[:n6]).max() > 10 * np.abs(x[:n6] - ref.x[:n6]).max()


# ----------------------------------------------------------------------------- one block of globals
def _spin_like(seed=3, n_frames=5, n_points=30, blunders=4):
    """A few globals every observation sees (a translation per frame and a turn, in units of
    the frame index; the sideways step fixed at 1 so there is no gauge) and points 10 units away,
    residuals in sigmas (0.01 normalised units); some gross errors."""
    rng = np.random.default_rng(seed)
    X = np.stack([rng.uniform(-3, 3, n_points), rng.uniform(-3, 3, n_points), rng.uniform(8, 12, n_points)], -1)
    f, p = np.meshgrid(np.arange(n_frames), np.arange(n_points), indexing="ij")
    keep = rng.uniform(size=f.shape) < 0.8
    keep[:2] = True
    f, p = f[keep], p[keep]
    g_true = np.array([0.3, -0.1, 0.05])
    sig = 0.01

    def raw(g, XX):
        c, s = np.cos(f * g[2]), np.sin(f * g[2])
        q = XX[p] + f[:, None] * np.array([1.0, g[0], g[1]])
        u = np.stack([c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]], -1) / q[:, 2:]
        return (u - meas) / sig

    meas = 0.0
    meas = raw(g_true, X) * sig + rng.normal(0, sig, (f.size, 2))
    meas[rng.choice(f.size, blunders, replace=False)] += 20 * sig
    X0 = X + rng.normal(0, 0.2, X.shape)
    return raw, X0, p, f, n_points


@pytest.mark.slow
@pytest.mark.parametrize("loss", ["linear", "soft_l1", "huber"])
def test_fit_points_and_globals_reaches_scipys_minimum(loss):
    """fit_points_and_globals (LM on the Schur complement, the loss per residual by IRLS)
    against scipy.optimize.least_squares (trust region on the full Jacobian, its own loss
    implementation) on the same problem: the same minimum to 1e-4 of the globals' sigma."""
    from monostereo.geometry.lsq import fit_points_and_globals, reduced_covariance

    raw, X0, p, f, n = _spin_like(n_points=20)
    fit = fit_points_and_globals(raw, np.zeros(3), X0, p, global_steps=np.full(3, 1e-6), point_step=1e-6, loss=loss)

    def fun(x):
        return raw(x[:3], x[3:].reshape(-1, 3)).ravel()

    ref = least_squares(fun, np.concatenate([np.zeros(3), X0.ravel()]), loss=loss, f_scale=1.0, method="trf",
                        xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=500)
    cov = reduced_covariance(fit.J_global, fit.J_point, p, n)
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(fit.g - ref.x[:3]) < 1e-4 * sd)
    assert fit.cost == pytest.approx(ref.cost, rel=1e-9)


def test_reduced_and_clustered_covariance_match_the_dense_formulas():
    """reduced_covariance is the globals' block of (J^T J)^-1 on the full Jacobian (dense,
    numpy); clustered_covariance (neighbour_px = 0) the sandwich clustered by point computed
    point by point from the dense Jacobian (the profiled Jacobian G - Jx (Jx^T Jx)^-1 Jx^T G)."""
    from monostereo.geometry.lsq import clustered_covariance, fit_points_and_globals, reduced_covariance

    raw, X0, p, f, n = _spin_like(blunders=0)
    fit = fit_points_and_globals(raw, np.zeros(3), X0, p, global_steps=np.full(3, 1e-6), point_step=1e-6)
    M = p.size
    J = np.zeros((2 * M, 3 + 3 * n))
    J[:, :3] = fit.J_global.reshape(2 * M, 3)
    for a in range(M):
        J[2 * a:2 * a + 2, 3 + 3 * p[a]:6 + 3 * p[a]] = fit.J_point[a]
    dense = np.linalg.inv(J.T @ J)[:3, :3]
    assert np.allclose(reduced_covariance(fit.J_global, fit.J_point, p, n), dense, rtol=1e-8, atol=0)
    r = fit.r.ravel()
    rows = np.repeat(p, 2)
    S = np.zeros((3, 3))
    scores = np.zeros((n, 3))
    for q in range(n):
        sel = rows == q
        G, Jx = J[sel, :3], J[sel, 3 + 3 * q:6 + 3 * q]
        red = G - Jx @ np.linalg.solve(Jx.T @ Jx, Jx.T @ G)
        S += red.T @ red
        scores[q] = red.T @ r[sel]
    Si = np.linalg.inv(S)
    sandwich = Si @ (scores.T @ scores) @ Si * n / (n - 1)
    got = clustered_covariance(fit.J_global, fit.J_point, fit.r, p, n)
    assert np.allclose(got, sandwich, rtol=1e-8, atol=1e-12 * np.abs(sandwich).max())


def test_solve_reduced_scales_mixed_units_without_warning():
    """A reduced system whose unknowns mix units (diagonal from 1e-14 to 1e14, condition ~1e28 unscaled,
    ~10 scaled) is solved without LAPACK's ill-conditioning warning (pytest turns it into an error) and
    reproduces the step it was built from (reference: S dp = rhs by construction) to 1e-9 relative."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    core = A @ A.T + 6.0 * np.eye(6)  # well conditioned
    d = 10.0 ** np.array([-7.0, -3.0, 0.0, 2.0, 5.0, 7.0])
    S = core * np.outer(d, d)
    dp_true = rng.normal(size=6) / d
    dp = solve_reduced(S, S @ dp_true)
    assert dp is not None
    np.testing.assert_allclose(dp, dp_true, rtol=1e-9)
