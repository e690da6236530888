"""A simulated strip's tie observations against the truth: the false tracks, and the attitudes without them.

Usage::

    .venv/bin/python scripts/strip_false_tracks.py SIM OUT [--ideal 8]

``SIM`` is a folder of ``monostereo simulate --default --strip 12 [--size N] [--seed N] --out SIM``
and ``OUT`` the output folder of ``monostereo reconstruct SIM/strip_job.toml --out OUT``. Every
observation the block adjustment kept (the stage 4 record) is cast onto the true terrain with its
frame's true pose (the simulator's own ray caster, the scene rebuilt from ``SIM/scene.toml``);
each track's first observation's ground point projected into the track's other frames gives each
observation's error (px). It prints:

* the errors' median and NMAD, and the tracks with an observation more than 5 px off: false
  tracks (the simulator's albedo repeats every 1024 samples of its terrain grid, 42.75 km at
  1024 px, so frames four apart see the same texture), the frames they keep and their adjusted
  points' heights;
* the block adjustment of the kept observations again (the flagged frames' attitude priors
  released as the pipeline released them): the largest attitude error over its sigma, the rms
  per camera axis, the chi-square of the 36 errors with their full covariance (36 degrees of
  freedom) and of the 12 about the camera's y (12); the same without the false tracks;
* the y errors' standardised components along the three weakest directions of their covariance
  and the end-to-end difference F12 - F01 in its sigma;
* ``--ideal N``: the true observations (the projections above) plus normal noise of the ties'
  a-posteriori sigma, adjusted N times: the largest error over sigma of each draw, how far a
  right covariance scatters on this strip;
* ``--bias N``: each dense pair's mean height error that the adjusted poses alone make (points
  of the true terrain projected with the true poses into both frames, intersected with the
  pipeline's adjusted poses: no matcher), against the pair's measured mean (``summary.json``
  ``evaluation.per_pair``); their mean over the pairs; and its sigma from N draws of the poses
  from the block's covariance (the re-run adjustment without the false tracks).

docs/strips.md ("The strip at 1024 px") quotes its output for seed 1 at 1024 px.
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

import numpy as np

from monostereo.geometry.intersection import intersect
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotation import attitude_errors
from monostereo.io.scene import parse_scene
from monostereo.io.strip_inputs import strip_inputs
from monostereo.io.strip_job import load_strip_job
from monostereo.pipeline.simulate import build_scene
from monostereo.pipeline.stages import load_stage
from monostereo.pipeline.strip import AdjustRecord, priors_of
from monostereo.refine.block import BlockObservations, adjust_block
from monostereo.refine.strip import block_priors, prior_poses
from monostereo.simulate.render import cast_rays


def _report(tag, adj, truth):
    n = len(truth)
    ec = attitude_errors(adj.poses, truth)
    z = ec / adj.attitude_sigma
    Rm = np.stack([p.rotation for p in adj.poses])
    eo = np.einsum("nij,nj->ni", Rm, ec).ravel()  # object axes, as the pose covariance
    idx = np.concatenate([6 * k + np.arange(3, 6) for k in range(n)])
    C = adj.pose_covariance[np.ix_(idx, idx)]
    J = np.zeros((n, 3 * n))
    for k in range(n):
        J[k, 3 * k:3 * k + 3] = Rm[k][:, 1]
    Cy = J @ C @ J.T
    lam, V = np.linalg.eigh(Cy)
    comp = (V.T @ ec[:, 1]) / np.sqrt(lam)
    d = np.zeros(n)
    d[0], d[-1] = -1.0, 1.0
    print(f"{tag}: largest {np.abs(z).max():.2f}, rms per axis x y z {np.round(np.sqrt((z ** 2).mean(0)), 2).tolist()}, "
          f"chi2 {float(eo @ np.linalg.solve(C, eo)):.1f} (36), about y {float(ec[:, 1] @ np.linalg.solve(Cy, ec[:, 1])):.1f} (12)")
    print(f"    y: {np.round(z[:, 1], 2).tolist()}\n    z: {np.round(z[:, 2], 2).tolist()}")
    print(f"    y along its 3 weakest directions {np.round(comp[::-1][:3], 2).tolist()} sigma; F12 - F01 "
          f"{float(d @ ec[:, 1] / np.sqrt(d @ Cy @ d)):+.2f} sigma")
    return z


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sim", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--ideal", type=int, default=0, help="draws of the true observations plus noise (e.g. 8)")
    ap.add_argument("--bias", type=int, default=0, help="draws of the poses for the DEM bias' sigma (e.g. 200)")
    a = ap.parse_args(argv)
    inputs = strip_inputs(load_strip_job(a.sim / "strip_job.toml"))
    cam, st, o = inputs.camera, inputs.block, inputs.options
    pri = priors_of(inputs)
    truth = inputs.truth.poses
    n = len(truth)
    frames = list(range(n))
    rec = load_stage(a.out, 4, "adjust", AdjustRecord)
    A = rec.observations[rec.observations[:, 7] > 0]
    track, fr, xy, sig = A[:, 0].astype(int), A[:, 1].astype(int), A[:, 2:4], A[:, 4]
    tracks, p = np.unique(track, return_inverse=True)
    bp = block_priors(pri, frames, drift_degree=st.drift_degree, drift_sigma=st.drift_sigma)
    bp.attitude_sigma[[f["frame"] for f in rec.flagged]] = np.inf  # released as the pipeline released them
    kw = dict(priors=bp, frame_threshold=1e9, observation_threshold=1e9)

    data = tomllib.loads((a.sim / "scene.toml").read_text(encoding="utf-8"))
    data["attitude"]["table"] = str(a.sim / "attitude_truth.csv")  # the simulator's own, copied
    terrain = build_scene(parse_scene(data, base_dir=a.sim)).terrain
    G = np.full((len(fr), 3), np.nan)
    for k in frames:
        m = fr == k
        d = cam.ray_from_photo(xy[m]) @ truth[k].rotation.T
        t, _ = cast_rays(terrain, terrain.R_fixed_from_local.T @ (truth[k].position - terrain.origin_fixed),
                         d @ terrain.R_fixed_from_local)
        G[m] = truth[k].position + t[:, None] * d
    first = np.full(len(tracks), len(fr))
    np.minimum.at(first, p, np.arange(len(fr)))
    ideal = np.empty_like(xy)
    for k in frames:
        m = fr == k
        ideal[m] = project(G[first[p[m]]], truth[k], cam)
    e = (xy - ideal) / cam.pitch_m
    off = np.linalg.norm(e, axis=1)
    other = np.arange(len(fr)) != first[p]
    med = np.median(e[other], axis=0)
    print(f"{len(fr)} kept observations of {len(tracks)} tracks; their error against the truth (px): median "
          f"{np.round(med, 4).tolist()}, NMAD {np.round(1.4826 * np.median(np.abs(e[other] - med), axis=0), 3).tolist()}")
    false = np.unique(p[~(off <= 5.0)])
    heights = inputs.product_frame.heights(rec.points)
    spans = sorted({int(fr[p == q].max() - fr[p == q].min()) for q in false})
    print(f"false tracks (an observation > 5 px off): {false.size} ({np.isin(p, false).sum()} observations), their kept "
          f"frames {spans} apart, their adjusted points {np.round(np.sort(heights[false]) / 1e3).tolist()[:12]} ... km "
          "above the sphere" if false.size else "false tracks (an observation > 5 px off): none")
    print(f"the other points' heights: 0.1 / 50 / 99.9 % {np.round(np.percentile(np.delete(heights, false), [0.1, 50, 99.9])).tolist()} m")
    _report("the kept observations", adjust_block(prior_poses(pri), cam, BlockObservations(fr, p, xy, sig), **kw), truth)
    keep = ~np.isin(p, false)
    pk = np.unique(p[keep], return_inverse=True)[1]
    clean = adjust_block(prior_poses(pri), cam, BlockObservations(fr[keep], pk, xy[keep], sig[keep]), **kw)
    _report("without the false tracks", clean, truth)
    if a.bias:
        summary = json.loads((a.out / "summary.json").read_text(encoding="utf-8"))
        names, per_pair = summary["frames"], summary["evaluation"]["per_pair"]
        rng = np.random.default_rng(0)
        gx, gy = rng.uniform(*terrain.x_range, 100000), rng.uniform(*terrain.y_range, 100000)
        X = terrain.fixed_from_local(terrain.surface_points(gx, gy))
        w = cam.image_size[0]

        def pair_bias(poses):
            out = []
            for pp in per_pair:
                i, j = names.index(pp["pair"][0]), names.index(pp["pair"][1])
                q = project(X, [truth[i], truth[j]], cam)
                cr = cam.pixel_from_photo(q)
                ins = np.all((cr > 8) & (cr < w - 9), axis=(0, 2))
                r = intersect(q[:, ins], [poses[i], poses[j]], cam, "rigorous")
                out.append(float(np.mean(inputs.product_frame.heights(r.xyz) - inputs.product_frame.heights(X[ins]))))
            return np.array(out)

        pred, meas = pair_bias(rec.poses), np.array([pp["mean_m"] for pp in per_pair])
        print(f"the pairs' mean height errors from the adjusted poses alone (m): {np.round(pred, 1).tolist()}")
        print(f"    measured: {np.round(meas, 1).tolist()}\n    the rest (the matcher's): "
              f"{np.round(meas - pred, 1).tolist()}; over the pairs: poses {pred.mean():+.2f}, measured {meas.mean():+.2f} m")
        Cf = clean.pose_covariance
        L = np.linalg.cholesky(0.5 * (Cf + Cf.T) + 1e-30 * np.eye(len(Cf)))
        from scipy.spatial.transform import Rotation

        draws = []
        for _ in range(a.bias):
            d = (L @ rng.standard_normal(len(Cf))).reshape(n, 6)
            poses = [Pose(t.position + d[k, :3], Rotation.from_rotvec(d[k, 3:]).as_matrix() @ t.rotation)
                     for k, t in enumerate(truth)]
            draws.append(pair_bias(poses).mean())
        print(f"    its sigma from {a.bias} draws of the poses from their covariance: {np.std(draws):.2f} m "
              f"(the measured mean over the pairs {meas.mean() / np.std(draws):+.2f} of it)")
    if a.ideal:
        s0 = float(np.mean(rec.sigma0)) * o.tie_sigma_px * cam.pitch_m
        largest = []
        for draw in range(a.ideal):
            rng = np.random.default_rng(draw)
            ob = BlockObservations(fr[keep], pk, ideal[keep] + rng.normal(0, s0, (int(keep.sum()), 2)), sig[keep])
            z = attitude_errors((r := adjust_block(prior_poses(pri), cam, ob, **kw)).poses, truth) / r.attitude_sigma
            largest.append(float(np.abs(z).max()))
        print(f"{a.ideal} draws of the true observations + {s0 / cam.pitch_m:.3f} px of noise: the largest error / sigma "
              f"{np.round(largest, 2).tolist()} (above 2 in {sum(x > 2 for x in largest)})")


if __name__ == "__main__":
    main()
