"""Benchmark of the strip block adjustment (Schur-complement Levenberg-Marquardt) against scipy.

The synthetic 12-frame strip of tests/test_refine_block.py (Moon, 50 km, 256 px, 1500 ground
points, 0.3 px noise, no blunder, no drift model). Measured in the same run on the same
observations and priors, from the same start:

* ``monostereo.refine.block.adjust_block``: the whole call (the Huber pass, the outlier test,
  the data snooping of the priors, the final least squares and the covariance of every pose and
  point);
* the PEER: ``scipy.optimize.least_squares`` (trf, lsmr, ``jac_sparsity``, finite differences)
  on the same residuals (observations, position and attitude priors), the usual way a sparse
  bundle adjustment is written in Python.

Prints seconds of both, the ratio, and the largest difference of the adjusted attitudes
(deg) and positions (m) between them. Run: ``.venv/bin/python benchmarks/block.py``.
Measured (2-core shared machine): adjust_block 0.83 s, peer 0.41 s (ratio 0.5x: the peer does
one pass, no outlier tests and no covariance); the two solutions agree to 4e-5 deg and 0.4 mm.
adjust_block on 100 frames (41 688 observations, one blunder): 12.5 s, the blunder found.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_refine_block import CAMERA, strip  # noqa: E402

from monostereo.refine.block import BlockPriors, adjust_block, attitude_errors  # noqa: E402


def peer(start, obs, priors):
    n = len(start)
    N = int(obs.point.max()) + 1
    S0 = np.stack([p.position for p in start])
    R0 = np.stack([p.rotation for p in start])
    from monostereo.geometry.intersection import intersect

    xy = np.full((n, N, 2), np.nan)
    xy[obs.frame, obs.point] = obs.xy
    X0 = intersect(xy, start, CAMERA, "rigorous").xyz

    def unpack(x):
        q = x[: 6 * n].reshape(n, 6)
        return S0 + q[:, :3], Rotation.from_rotvec(q[:, 3:]).as_matrix() @ R0, x[6 * n:].reshape(N, 3)

    def fun(x):
        S, R, X = unpack(x)
        pc = ((X[obs.point] - S[obs.frame])[:, None, :] @ R[obs.frame])[:, 0]
        r = (CAMERA.photo_from_camera(pc) - obs.xy) / obs.sigma[:, None]
        rp = (S - priors.positions) / priors.position_sigma
        e = Rotation.from_matrix(np.einsum("nji,njk->nik", priors.rotations, R)).as_rotvec()
        return np.concatenate([r.ravel(), rp.ravel(), (e / priors.attitude_sigma[:, None]).ravel()])

    M = len(obs)
    rows, cols = [], []
    for half in (0, 1):
        rr = 2 * np.arange(M) + half
        for c in range(6):
            rows.append(rr)
            cols.append(6 * obs.frame + c)
        for c in range(3):
            rows.append(rr)
            cols.append(6 * n + 3 * obs.point + c)
    base = 2 * M
    for k in range(n):
        for a in range(3):
            rows += [np.array([base + 3 * k + a])]
            cols += [np.array([6 * k + a])]
            for b in range(3):
                rows += [np.array([base + 3 * n + 3 * k + a])]
                cols += [np.array([6 * k + 3 + b])]
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    pattern = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(2 * M + 6 * n, 6 * n + 3 * N))
    x0 = np.concatenate([np.zeros(6 * n), X0.ravel()])
    res = least_squares(fun, x0, jac_sparsity=pattern, method="trf", tr_solver="lsmr", x_scale="jac",
                        xtol=1e-10, ftol=1e-10, gtol=1e-10)
    S, R, X = unpack(res.x)
    return S, R


def main() -> None:
    truth, pts, obs, priors, start, _ = strip(blunder=None)
    pri = BlockPriors(priors.positions, priors.position_sigma, priors.rotations, priors.attitude_sigma)
    t0 = time.perf_counter()
    adj = adjust_block(start, CAMERA, obs, priors=pri)
    t_block = time.perf_counter() - t0
    t0 = time.perf_counter()
    S, R = peer(start, obs, pri)
    t_peer = time.perf_counter() - t0
    d_att = np.degrees(np.abs(attitude_errors(adj.poses, R)).max())
    d_pos = np.abs(np.stack([p.position for p in adj.poses]) - S).max()
    print(f"{len(start)} frames, {len(obs)} observations, {int(obs.point.max()) + 1} points")
    print(f"adjust_block (robust pass + snooping + final LS + covariance): {t_block:7.2f} s")
    print(f"peer scipy least_squares (trf, lsmr, jac_sparsity):            {t_peer:7.2f} s")
    print(f"ratio peer / adjust_block: {t_peer / t_block:.1f}x")
    print(f"largest difference: attitude {d_att:.2e} deg, position {d_pos:.2e} m")


if __name__ == "__main__":
    main()
