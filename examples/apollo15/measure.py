"""Figures of an Apollo 15 reconstruction: ray misses before / after refinement, tilt, attitude.

    python examples/apollo15/measure.py JOB.toml OUT

prints (JSON) the median and 90th percentile of the tie points' ray miss distance with the
archived poses (stage 2, the cubes' SPICE) and with the refined ones (stage 4), the paper's
tilt alpha from the three trajectory points (every curve method), the angle of the attitude
change between the two frames in the tables and after refinement, and the refinement's
rotation of frame 2 relative to frame 1.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from monostereo.geometry.intersection import intersect
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import axis_angle_from_rotation
from monostereo.io.jobfile import camera_from_config
from monostereo.io.reconstruct_job import load_reconstruct_job
from monostereo.pipeline.reconstruct import RefineStage, TieStage, TiltStage
from monostereo.pipeline.stages import load_stage


def measure(job_path, out) -> dict:
    job = load_reconstruct_job(job_path)
    cam = camera_from_config(job.camera)
    tilt = load_stage(out, 2, "tilt", TiltStage)
    tie = load_stage(out, 3, "tiepoints", TieStage)
    ref = load_stage(out, 4, "refine", RefineStage)
    xy = np.stack([cam.photo_from_pixel(tie.colrow1), cam.photo_from_pixel(tie.colrow2)])
    res = {"tie_points": int(len(tie.colrow1))}
    for name, rec in (("archived", tilt), ("refined", ref)):
        poses = [Pose(rec.positions[k], rec.rotations[k]) for k in (0, 1)]
        m = intersect(xy, poses, cam, model="rigorous").miss_distance
        m = m[np.isfinite(m)]
        res[f"miss_{name}_median_m"] = float(np.median(m))
        res[f"miss_{name}_p90_m"] = float(np.percentile(m, 90))
        res[f"attitude_change_{name}_deg"] = float(np.degrees(axis_angle_from_rotation(rec.rotations[0].T @ rec.rotations[1])[1]))
    res["tilt_three_points_deg"] = {k: float(np.degrees(v)) for k, v in tilt.alphas.items()}
    d = tilt.rotations[1].T @ ref.rotations[1]
    res["refinement_rotation_of_frame2_deg"] = float(np.degrees(axis_angle_from_rotation(d)[1]))
    res["rms_before_after_px"] = [float(np.mean(ref.summary["rms_before_px"])), float(np.mean(ref.summary["rms_after_px"]))]
    return res


if __name__ == "__main__":
    print(json.dumps(measure(sys.argv[1], sys.argv[2]), indent=2))
    sys.exit(0)
