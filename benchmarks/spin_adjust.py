"""Benchmark of the spin bundle adjustment on the one solver (geometry.lsq) against scipy.

The exact tracks of tests/test_spin.py (the demo potato at 4 m, 160 px frames, 0.3 px
Gaussian noise; 6 frames, and 12 for the rate model of a longer sequence), the rate model,
linear loss, from the closed-form start. Measured in the same run on the same observations:

* ``monostereo.geometry.lsq.fit_points_and_globals`` on ``spin.adjust``'s residuals (Levenberg-
  Marquardt on the Schur complement over the points, central-difference Jacobians);
* the PEER: ``scipy.optimize.least_squares`` (trf, lsmr, ``jac_sparsity``, ``x_scale="jac"``,
  finite differences) on the same residuals: what ``adjust_spin`` ran before.

Prints seconds of both, the ratio, the final costs and the differences of the rate and the
axis in units of the rate's and the axis's sigma. Run: ``.venv/bin/python benchmarks/spin_adjust.py``.
Measured (2 shared cores, load 6.8): 6 frames (400 points, 2400 observations) 0.13 s against the
peer's 0.09 s (0.74x), 12 frames (4542 observations) 0.22 s against 0.22 s (1.01x); the same
cost to the printed digits, the rate within 1.2e-3 of its sigma, the axis within 3e-3.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_spin import AXIS, CAM, POSE0, exact_tracks  # noqa: E402

from monostereo.geometry.angles import angle_between  # noqa: E402
from monostereo.geometry.intersection import intersect  # noqa: E402
from monostereo.geometry.lsq import fit_points_and_globals, reduced_covariance  # noqa: E402
from monostereo.spin import initial_motion, pair_motions, potato_body  # noqa: E402
from monostereo.spin.adjust import _Model  # noqa: E402


def problem(n_frames: int):
    body = potato_body(centre=(0.0, 0.0, -4.0), n_lat=91, n_lon=180, albedo_shape=(91, 180))
    times = np.arange(n_frames) * 1.0
    xy, _ = exact_tracks(body, noise_px=0.3, times=times)
    L = float(AXIS.distance(POSE0.position))
    m = initial_motion(pair_motions(xy, CAM), n_frames, POSE0, times=times, L=L)
    X0 = intersect(xy, m.poses(POSE0), CAM, model="rigorous").xyz
    seen = np.all(np.isfinite(xy), axis=2) & np.all(np.isfinite(X0), axis=1)[None, :]
    pts = np.flatnonzero(seen.sum(axis=0) >= 2)
    fr, pt = np.nonzero(seen[:, pts])
    return _Model(m, POSE0, CAM, "rate"), X0[pts], fr, pt, xy[fr, pts[pt]]


def peer(mdl, X0, fr, pt, obs):
    ng, n = mdl.n_global, len(X0)
    rows = np.repeat(np.arange(2 * len(pt)), ng + 3)
    cols = np.concatenate([np.broadcast_to(np.arange(ng), (2 * len(pt), ng)),
                           ng + 3 * np.repeat(pt, 2)[:, None] + np.arange(3)], axis=1).ravel()
    pattern = scipy.sparse.csr_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(2 * len(pt), ng + 3 * n))

    def fun(x):
        return mdl.residuals(x[:ng], x[ng:].reshape(-1, 3), fr, pt, obs).ravel()

    res = least_squares(fun, np.concatenate([mdl.g0, X0.ravel()]), jac_sparsity=pattern, method="trf", x_scale="jac",
                        tr_solver="lsmr", max_nfev=400)
    return res.x[:ng], res.cost


def ours(mdl, X0, fr, pt, obs):
    fit = fit_points_and_globals(lambda g, X: mdl.residuals(g, X, fr, pt, obs), mdl.g0, X0, pt,
                                 global_steps=mdl.global_steps(), point_step=4e-6, max_iterations=400)
    return fit


def main() -> None:
    for n_frames in (6, 12):
        mdl, X0, fr, pt, obs = problem(n_frames)
        t0 = time.perf_counter()
        fit = ours(mdl, X0, fr, pt, obs)
        t_ours = time.perf_counter() - t0
        t0 = time.perf_counter()
        g_peer, cost_peer = peer(mdl, X0, fr, pt, obs)
        t_peer = time.perf_counter() - t0
        dof = fit.r.size - fit.g.size - 3 * len(X0)
        sd = np.sqrt(np.diag(reduced_covariance(fit.J_global, fit.J_point, pt, len(X0), float((fit.r**2).sum() / dof))))
        a, b = mdl.motion(fit.g), mdl.motion(g_peer)
        print(f"{n_frames} frames, {len(X0)} points, {len(pt)} observations")
        print(f"  ours geometry.lsq (LM, Schur):                  {t_ours:7.2f} s, cost {fit.cost:.6f}, "
              f"{fit.iterations} iterations")
        print(f"  peer scipy least_squares (trf, lsmr, sparsity): {t_peer:7.2f} s, cost {cost_peer:.6f}")
        print(f"  ratio peer / ours: {t_peer / t_ours:.2f}x; rate difference {(a.spin_rate - b.spin_rate) / sd[3]:+.2e} "
              f"sigma, axis difference {angle_between(a.axis.direction, b.axis.direction) / max(sd[0], sd[1]):.2e} "
              f"sigma ({math.degrees(max(sd[0], sd[1])):.3g} deg)")


if __name__ == "__main__":
    main()
