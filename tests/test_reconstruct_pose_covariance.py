"""The pose uncertainty of the refinement in the point covariance (refine -> intersect).

References: Förstner & Wrobel (2016), *Photogrammetric Computer Vision*, Springer, §4.2
(least-squares estimation: the covariance of the estimate is the inverse normal matrix
(J^T W J)^-1, scaled by the a-posteriori variance factor) and §2.7 / §4.2 (first-order
propagation of a covariance through a differentiable function, C_y = S C_x S^T).

Geometry of tests/test_refine.py: the Moon, a circular orbit 50 km up, f = 14 mm, 1024 x 1024
pixels of 10 um, two frames 12.5 km apart in velocity attitude; tie points by ``project``
(no rendering) with 0.3 px of Gaussian noise.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from monostereo.errors import DataError
from monostereo.geometry.intersection import intersect
from monostereo.geometry.point_covariance import rigorous_covariance
from monostereo.geometry.pose import Pose, project
from monostereo.budget.points import point_covariance
from monostereo.pipeline.reconstruct import (
    DenseStage,
    RefineStage,
    TieStage,
    _stage_intersect,
)
from monostereo.pipeline.stages import load_stage, save_stage
from monostereo.refine import refine_poses
from monostereo.units import METRE

from test_refine import CAMERA, PITCH, SIGMA_PX, _scene

#: priors of the eo refinement (rad, m): the tilt, the other two angles, the common pitch, S2
PRIORS = dict(alpha_sigma=1e-3, attitude_sigma=1e-3, pitch_sigma=5e-4, position_sigma=np.full(3, 5.0 * METRE))


def _truth(n_points=300):
    truth, pts, _, _ = _scene(n_points=n_points, seed=0)
    F = truth[0].rotation.T  # conventional frame = the axes of camera 1 (rows X, Y, Z)
    return truth, pts, F


def _moved(poses, F, q):
    """Poses with the corrections q (n_frames, 6) = (dS, dtheta), conventional frame (refine.adjust)."""
    return [Pose(p.position + F.T @ qq[:3], F.T @ Rotation.from_rotvec(qq[3:]).as_matrix() @ F @ p.rotation)
            for p, qq in zip(poses, q)]


def _q(names, p, n_frames=2):
    """Per-frame corrections (n_frames, 6) from the refinement's unknowns ``names`` = ``p``."""
    q = np.zeros((n_frames, 6))
    for name, v in zip(names, p):
        who, par = name.split(".")
        j = (0 if par.startswith("dS_") else 3) + "xyz".index(par[-1])
        for f in (range(n_frames) if who == "common" else [1]):
            q[f, j] += v
    return q


@pytest.mark.slow
def test_eo_covariance_matches_the_scatter_of_the_estimates_forstner_wrobel_2016():
    """Förstner & Wrobel 2016 §4.2: with the true pose drawn from the prior and 0.3 px image
    noise, the refined eo unknowns scatter as the returned sigma0-scaled (J^T W J)^-1: the
    z-scores of all 7 unknowns over 60 seeds have a std within [0.7, 1.4] and a mean within
    +-0.5 (measured: std 0.94-1.20, means within +-0.23)."""
    truth, pts, F = _truth()
    xy_true = project(pts, truth, CAMERA)
    z = []
    for seed in range(60):
        rng = np.random.default_rng(1000 + seed)
        xy = xy_true + rng.normal(0, SIGMA_PX * PITCH, xy_true.shape)
        dc = rng.normal(0, PRIORS["pitch_sigma"])
        dS = rng.normal(0, 5.0, 3)
        dth = rng.normal(0, 1e-3, 3)
        true = {"common.dtheta_y": dc, **{f"frame2.dS_{a}": dS[i] for i, a in enumerate("xyz")},
                **{f"frame2.dtheta_{a}": dth[i] for i, a in enumerate("xyz")}}
        q = np.array([[0, 0, 0, 0, dc, 0], [*dS, dth[0], dth[1] + dc, dth[2]]])
        start = _moved(truth, F, -q)  # exact inverse: one rotation vector per frame
        ref = refine_poses(xy, start, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, mode="eo", **PRIORS)
        assert len(ref.parameter_names) == 7
        tv = np.array([true[n] for n in ref.parameter_names])
        z.append((ref.parameters - tv) / np.sqrt(np.diag(ref.covariance)))
    z = np.array(z)
    assert np.all(z.std(axis=0) > 0.7) and np.all(z.std(axis=0) < 1.4), z.std(axis=0)
    assert np.all(np.abs(z.mean(axis=0)) < 0.5), z.mean(axis=0)


@pytest.fixture(scope="module")
def eo_refinement():
    truth, pts, F = _truth()
    rng = np.random.default_rng(7)
    xy = project(pts, truth, CAMERA) + rng.normal(0, SIGMA_PX * PITCH, (2, len(pts), 2))
    ref = refine_poses(xy, truth, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, mode="eo", **PRIORS)
    return ref, xy, F


@pytest.mark.slow
@pytest.mark.parametrize("model", ["rigorous", "optimal"])
def test_point_covariance_matches_monte_carlo_over_poses(eo_refinement, model):
    """Förstner & Wrobel 2016 §2.7 (C_y = S C S^T): 4000 pose sets drawn from the refinement's
    covariance C, the same image points intersected under each; the sample variance of X, Y,
    Z of 5 points is the predicted pose part within 10 % (sampling error ~2 %)."""
    ref, xy, F = eo_refinement
    poses, names, C = ref.poses, ref.parameter_names, ref.covariance
    pick = np.array([0, 50, 100, 150, 200])
    sub = xy[:, pick]
    res = intersect(sub, poses, CAMERA, model=model, sigma=1e-15)
    cov, sens = point_covariance(sub, poses, CAMERA, res, model, 1e-15, F, list(names), C, 0.0)
    rng = np.random.default_rng(3)
    draws = rng.multivariate_normal(np.zeros(len(names)), C, size=4000)
    xs = np.stack([intersect(sub, _moved(poses, F, _q(names, p)), CAMERA, model="rigorous").xyz for p in draws])
    sample = np.einsum("dni,dnj->nij", xs - xs.mean(0), xs - xs.mean(0)) / (len(draws) - 1)
    ratio = np.diagonal(sample, axis1=1, axis2=2) / np.diagonal(cov, axis1=1, axis2=2)
    assert np.all(np.abs(ratio - 1) < 0.10), ratio
    # the tilt column is dP/dalpha: +-1e-6 rad turns of camera 2 about the conventional Y
    q = np.zeros((2, 6))
    q[1, 4] = 1e-6
    s_fd = (intersect(sub, _moved(poses, F, q), CAMERA, model=model).xyz
            - intersect(sub, _moved(poses, F, -q), CAMERA, model=model).xyz) / 2e-6
    np.testing.assert_allclose(sens, s_fd, rtol=1e-3, atol=1e-3 * np.abs(s_fd).max())


def _intersect_inputs(F, mode_names=None):
    from monostereo.io.reconstruct_job import parse_reconstruct_job

    truth, pts, _ = _truth(n_points=200)
    colrow = [CAMERA.pixel_from_photo(project(pts, p, CAMERA)) for p in truth]
    job = parse_reconstruct_job({
        "camera": {"focal_length_mm": 14.0, "pixel_pitch_um": 10.0, "image_size_px": [1024, 1024]},
        "frames": [{"name": "a", "image": "a.png"}, {"name": "b", "image": "b.png"}],
        "trajectory": {"frame": "conventional", "s1_m": [0, 0, 50e3], "d_m": [6.25e3, 0, 50e3], "s2_m": [12.5e3, 0, 50e3]},
    })
    dense = DenseStage(colrow[0], colrow[1], 1.0, [4e4, 6e4], "test", 0)
    tie = TieStage(colrow[0][:10], colrow[1][:10], np.zeros(10), [])
    from monostereo.io.reconstruct_inputs import reconstruct_inputs

    return reconstruct_inputs(job), truth, dense, tie


def test_mode_tilt_reproduces_the_tilt_only_covariance():
    """Mode "tilt" (and an empty ``pose_covariance``): stage 6 gives exactly the
    historical covariance, image part + alpha_sigma^2 s s^T (rigorous_covariance with
    rotation_frame=1 about the conventional Y), even though the record carries the common
    pitch too; the new multi-parameter kernel with the tilt alone agrees to float32 rounding."""
    from monostereo.geometry.point_covariance import pose_covariance

    _, _, F = _truth()
    job, truth, dense, tie = _intersect_inputs(F)
    a_sig = 4e-4
    pos, rot = np.stack([p.position for p in truth]), np.stack([p.rotation for p in truth])
    pc = {"names": ["common.dtheta_y", "frame2.dtheta_y"], "covariance": [[1e-7, -2e-8], [-2e-8, a_sig**2]]}
    args = (np.arange(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    tilt_rec = RefineStage(True, 0.007, a_sig, pos, rot, {"mode": "tilt"}, *args, pc)
    old_rec = RefineStage(True, 0.007, a_sig, pos, rot, {"mode": "tilt"}, *args, {})
    got = _stage_intersect(job, CAMERA, tilt_rec, dense, tie, F)
    got_old = _stage_intersect(job, CAMERA, old_rec, dense, tie, F)
    xy = np.stack([CAMERA.photo_from_pixel(dense.colrow1), CAMERA.photo_from_pixel(dense.colrow2)])
    sigma = job.options.dense_sigma_px * PITCH
    ref_cov, ref_s = rigorous_covariance(xy, truth, CAMERA, got.xyz, sigma, rotation_frame=1,
                                         rotation_axis=F[1] / np.linalg.norm(F[1]), rotation_sigma=a_sig,
                                         dtype=np.float32)
    from monostereo.products.dem import covariance_full  # the record keeps upper triangles

    np.testing.assert_array_equal(covariance_full(got.covariance), ref_cov)
    np.testing.assert_array_equal(covariance_full(got_old.covariance), ref_cov)
    np.testing.assert_array_equal(got.alpha_sensitivity, ref_s)
    # the general kernel, k = 1, reproduces the historical tilt share
    img, _ = rigorous_covariance(xy, truth, CAMERA, got.xyz, sigma, dtype=np.float64)
    gw = np.zeros((1, 2, 3))
    gw[0, 1] = F[1]
    pose, s = pose_covariance(xy, truth, CAMERA, got.xyz, np.zeros((1, 2, 3)), gw, [[a_sig**2]], sensitivity_index=0)
    np.testing.assert_allclose(img + pose, ref_cov, rtol=1e-5)
    np.testing.assert_allclose(s, ref_s, rtol=1e-5, atol=1e-6 * np.abs(ref_s).max())
    both, _ = pose_covariance(xy, truth, CAMERA, got.xyz, np.zeros((1, 2, 3)), gw, [[a_sig**2]], sigma=sigma)
    np.testing.assert_allclose(both, ref_cov, rtol=1e-5)  # the fused image part is the same
    # mode eo with the same record adds the pitch's share: larger sigmas, not equal
    eo = _stage_intersect(job, CAMERA, RefineStage(True, 0.007, a_sig, pos, rot, {"mode": "eo"}, *args, pc),
                          dense, tie, F)
    assert np.all(np.trace(covariance_full(eo.covariance), axis1=1, axis2=2) > np.trace(ref_cov, axis1=1, axis2=2))


def test_old_refine_record_asks_to_rerun_from_stage_4(tmp_path):
    """A stage-4 record written before ``pose_covariance`` existed is refused with the
    "rerun with --from 4" message (pipeline.stages.load_stage), not a crash."""
    rec = RefineStage(False, 0.0, 1e-4, np.zeros((2, 3)), np.stack([np.eye(3)] * 2), {"mode": "off"},
                      np.arange(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)),
                      {"names": ["frame2.dtheta_y"], "covariance": [[1e-8]]})
    d = save_stage(tmp_path, 4, "refine", rec)
    assert load_stage(tmp_path, 4, "refine", RefineStage).pose_covariance["covariance"] == [[1e-8]]
    from monostereo.pipeline.stages import _meta_digest

    meta = json.loads((d / "meta.json").read_text())
    del meta["pose_covariance"]
    (d / "meta.json").write_text(json.dumps(meta))  # edited: refused by the meta's SHA-256
    with pytest.raises(DataError, match=r"SHA-256.*--from 4"):
        load_stage(tmp_path, 4, "refine", RefineStage)
    meta["_meta_sha256"] = _meta_digest(meta)  # as an older version wrote it (sealed, without the key)
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match=r"lacks \['pose_covariance'\].*rerun with --from 4"):
        load_stage(tmp_path, 4, "refine", RefineStage)
