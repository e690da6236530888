"""The candidate causes of a simulated strip's adjusted attitude errors, each measured on its tracks.

Usage::

    .venv/bin/python scripts/strip_attitude_causes.py STRIP_JOB.toml OUT [--resample 12]

``OUT`` is the output folder of ``monostereo reconstruct STRIP_JOB.toml --out OUT`` of a job with
``[truth]`` poses (``monostereo simulate --default --strip 12 [--seed N]``). The block adjustment
is run again on its stage-3 tracks (the pipeline's own ``refine.strip`` calls, the flagged frames'
attitude priors released as the pipeline released them) and its attitudes compared with the
truth, as errors over their sigmas (camera axes; the largest, the standard deviation of the 3 n
values, their rms per axis):

* the pipeline's adjustment (the tie observations' own variance factor, repeated keypoints
  counted once);
* the covariance of one global factor instead (``variance_iterations = 0``, the covariance
  times sigma0²: the priors' share scaled with the ties');
* the repeated keypoints counted again (the tracks' observations as they are); both (the
  adjustment before);
* the truth against the tie points: the true poses held, the rise of the ties' sum of squares
  (in sigma0²) and each frame's residual shift, rotation and scale;
* the adjustment started from the true poses (the same minimum?);
* ``--resample N``: the ties' errors from the true-pose fit drawn again at random (each given to
  another tie, with a random sign), N times: how far the largest error over sigma of one run
  scatters when the covariance is right.

docs/strips.md ("The attitudes against the truth") quotes its output for seed 2 at 256 px.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from monostereo.geometry.pose import project
from monostereo.geometry.rotation import attitude_errors
from monostereo.io.strip_inputs import strip_inputs
from monostereo.io.strip_job import load_strip_job
from monostereo.match.tracks import photo_xy_of_tracks
from monostereo.pipeline.stages import load_stage
from monostereo.pipeline.strip import AdjustRecord, TracksRecord, priors_of
from monostereo.refine.block import BlockObservations, BlockPriors, adjust_block
from monostereo.refine.strip import block_priors, prior_poses, track_observations


def _z(adj, truth, scale=1.0):
    return attitude_errors(adj.poses, truth) / (adj.attitude_sigma * scale)


def _show(tag, z):
    print(f"{tag:44s} largest {np.abs(z).max():.2f}, std {z.std():.2f}, rms per axis x y z "
          f"{np.round(np.sqrt((z ** 2).mean(0)), 2).tolist()}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("job", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--resample", type=int, default=0, help="random redraws of the ties' errors (e.g. 12)")
    a = ap.parse_args(argv)
    inputs = strip_inputs(load_strip_job(a.job))
    cam, st, o = inputs.camera, inputs.block, inputs.options
    pri = priors_of(inputs)
    truth = inputs.truth.poses
    n = len(truth)
    frames = list(range(n))
    tracks = photo_xy_of_tracks(load_stage(a.out, 3, "tracks", TracksRecord).colrow, cam)
    flagged = [f["frame"] for f in load_stage(a.out, 4, "adjust", AdjustRecord).flagged]
    bp = block_priors(pri, frames, drift_degree=st.drift_degree, drift_sigma=st.drift_sigma)
    bp.attitude_sigma[flagged] = np.inf  # released as the pipeline released them
    kw = dict(priors=bp, frame_threshold=1e9, observation_threshold=st.observation_threshold)
    sigma = o.tie_sigma_px * cam.pitch_m
    obs, _ = track_observations(tracks, sigma, frames)
    adj = adjust_block(prior_poses(pri), cam, obs, **kw)
    _show("the pipeline's adjustment", _z(adj, truth))
    one = adjust_block(prior_poses(pri), cam, obs, variance_iterations=0, **kw)
    _show("one global factor sigma0^2", _z(one, truth, one.sigma0))
    seen = np.all(np.isfinite(tracks), axis=-1).sum(axis=0) >= 2
    rep = BlockObservations.from_tracks(tracks[:, seen], sigma)
    _show(f"repeated keypoints counted ({len(rep)} observations, {len(obs)} once)",
          _z(adjust_block(prior_poses(pri), cam, rep, **kw), truth))
    both = adjust_block(prior_poses(pri), cam, rep, variance_iterations=0, **kw)
    _show("both (the adjustment before)", _z(both, truth, both.sigma0))
    # the truth against the ties: the same observations, the true poses held
    k = adj.observation_ok
    ob = BlockObservations(obs.frame[k], np.unique(obs.point[k], return_inverse=True)[1], obs.xy[k], obs.sigma[k])
    free = adjust_block(truth, cam, ob, priors=bp, frame_threshold=1e9, observation_threshold=1e9, huber_k=1e9)
    held = adjust_block(truth, cam, ob, priors=BlockPriors.of(truth, position_sigma=1e-5, attitude_sigma=1e-10),
                        frame_threshold=1e9, observation_threshold=1e9, huber_k=1e9)
    rise = (np.sum(held.normalised_residuals ** 2) - np.sum(free.normalised_residuals ** 2)) / free.sigma0 ** 2
    print(f"the true poses held: the ties' sum of squares rises by {rise:.1f} sigma0^2 ({6 * n} pose unknowns)")
    res, xy = held.residuals / cam.pitch_m, ob.xy / cam.pitch_m  # px
    shift, rot, scale = [], [], []
    for f in frames:
        m = ob.frame == f
        r, p = res[m], xy[m]
        q = np.sum(p ** 2)
        shift.append(np.abs(r.mean(0)).max())
        rot.append(abs(np.sum(p[:, 0] * r[:, 1] - p[:, 1] * r[:, 0]) / q))
        scale.append(abs(np.sum(p[:, 0] * r[:, 0] + p[:, 1] * r[:, 1]) / q))
    print(f"  per frame, the largest residual shift {max(shift):.3f} px, rotation {1e3 * max(rot):.3f} mrad, "
          f"scale {max(scale):.2e}")
    start = adjust_block(truth, cam, obs, **kw)
    d = np.degrees(np.abs(attitude_errors(start.poses, adj.poses)).max())
    print(f"started from the true poses: the attitudes differ from the pipeline's by {d:.1e} deg at most")
    if a.resample:
        f, p = ob.frame, ob.point
        true_xy = np.empty_like(ob.xy)
        for j in frames:
            m = f == j
            true_xy[m] = project(held.points[p[m]], truth[j], cam)
        e = ob.xy - true_xy
        rng = np.random.default_rng(0)
        largest, stds = [], []
        for _ in range(a.resample):
            draw = e[rng.permutation(len(e))] * rng.choice([-1.0, 1.0], size=(len(e), 1))
            r = adjust_block(prior_poses(pri), cam, BlockObservations(f, p, true_xy + draw, ob.sigma), **kw)
            z = _z(r, truth)
            largest.append(np.abs(z).max())
            stds.append(z.std())
        print(f"{a.resample} redraws of the ties' errors: the largest error / sigma of a run "
              f"{min(largest):.2f} ... {max(largest):.2f} (above 2 in {sum(x > 2 for x in largest)}), the std of a run "
              f"{min(stds):.2f} ... {max(stds):.2f} ({np.sqrt(np.mean(np.square(stds))):.2f} over all)")


if __name__ == "__main__":
    main()
