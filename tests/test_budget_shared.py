"""The part of the heights all points share (issue 12 item 3): the pose part is systematic.

References (exact first-order kinematics, independent of monostereo's Jacobians):

* a common translation t of both projection centres moves every intersected point by t
  (the rays move with them): the height moves by u . t for every point;
* a common rotation of both cameras by theta about the base line (through S1 and S2) turns
  both rays about that line, so their intersection turns rigidly about it: a point at
  (X, Y, Z) relative to S1, base along X, moves in height (Z) by theta * Y to first order.

The sigma of the mean height over the points is then sigma * |mean(u . dP/dp)|.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from monostereo.budget.shared import shared_height_part
from monostereo.geometry.camera import Camera
from monostereo.geometry.intersection import intersect
from monostereo.geometry.pose import Pose, project


def _pair():
    cam = Camera(0.1)
    poses = [Pose.from_opk([0.0, 0.0, 0.0], 0, 0, 0), Pose.from_opk([2000.0, 0.0, 0.0], 0, 0, 0)]
    gx, gy = np.meshgrid(np.linspace(-3000.0, 5000.0, 9), np.linspace(-4000.0, 4000.0, 9))
    pts = np.stack([gx.ravel(), gy.ravel(), -20000.0 + 300.0 * np.sin(gx.ravel() / 700.0)], axis=1)
    xy = np.stack([project(pts, p, cam) for p in poses])
    return cam, poses, xy, intersect(xy, poses, cam).xyz


def test_common_rotation_about_the_base_turns_the_model_rigidly():
    cam, poses, xy, P = _pair()
    sigma = 2e-4  # rad
    w = np.zeros((1, 2, 3))
    w[0, :, 0] = 1.0  # both cameras about the object X axis = the base line
    sp = shared_height_part(xy, poses, cam, P, np.zeros((1, 2, 3)), w, [[sigma**2]], [0.0, 0.0, 1.0])
    want = sigma * np.abs(P[:, 1] - poses[0].position[1])  # theta * Y
    np.testing.assert_allclose(np.sqrt(sp.variance_up), want, rtol=1e-4, atol=1e-4)  # float32 output
    assert sp.bias_sigma == pytest.approx(sigma * abs(np.mean(P[:, 1])), abs=1e-3)
    assert sp.rms == pytest.approx(float(np.sqrt(np.mean(want**2))), rel=1e-4)


def test_common_translation_shifts_every_point_alike():
    cam, poses, xy, P = _pair()
    t = np.zeros((2, 2, 3))
    t[0, :, 2] = 1.0  # both centres up (m/m)
    t[1, :, 0] = 1.0  # both centres along X
    C = np.array([[0.5**2, 0.0], [0.0, 3.0**2]])
    up = np.array([0.0, 0.6, 0.8])
    sp = shared_height_part(xy, poses, cam, P, t, np.zeros((2, 2, 3)), C, up)
    want = math.sqrt((0.8 * 0.5) ** 2 + (0.0 * 3.0) ** 2)  # u . t per unknown, combined
    np.testing.assert_allclose(np.sqrt(sp.variance_up), want, rtol=1e-5)
    assert sp.bias_sigma == pytest.approx(want, rel=1e-6)  # a rigid shift: the mean moves by all of it


def test_bad_up_is_refused():
    from monostereo.errors import InputError

    cam, poses, xy, P = _pair()
    with pytest.raises(InputError, match="up = "):
        shared_height_part(xy, poses, cam, P, np.zeros((1, 2, 3)), np.ones((1, 2, 3)), [[1.0]], [0.0, 0.0, 0.0])


@pytest.mark.slow
def test_eo_random_part_does_not_grow_with_the_attitude_prior(tmp_path):
    """Mode "eo" (nadir law): the attitude prior's sigma (3e-5 deg vs 0.3 deg) changes the pose
    covariance by orders of magnitude; that part is shared by every point, so it goes to the
    predicted systematic sigma and the random per-cell sigma stays the image part (within 5 %)
    (before: the pose part beyond the tilt was counted as random per point, the cause of the
    three-fold pessimistic prediction of the Apollo 15 wide pair, docs/calibration.md)."""
    from monostereo.pipeline.demo import write_job_from_manifest
    from monostereo.pipeline.reconstruct import reconstruct
    from monostereo.pipeline.simulate import simulate_default

    m = simulate_default(tmp_path / "sim", size=128, planet={"name": "mars"}, orbit={"altitude_km": 120.0},
                         attitude={"law": "nadir"}, frames={"count": 2, "base_to_height": 0.2},
                         inertial_unit={"noise_sigma_m": 0.02}, render={"samples_per_pixel": 1})
    job = write_job_from_manifest(m, tmp_path / "job.toml")
    text = job.read_text()
    assert "sigma_deg = 3e-05" in text
    loose = tmp_path / "loose.toml"
    loose.write_text(text.replace("sigma_deg = 3e-05", "sigma_deg = 0.3"))
    a = reconstruct(job, tmp_path / "a").summary
    b = reconstruct(loose, tmp_path / "b").summary
    assert b["predicted_systematic_sigma_z_m"] > 20 * a["predicted_systematic_sigma_z_m"]
    assert b["predicted_systematic_sigma_z_m"] > 0.5 * b["predicted_sigma_z_m"]  # it would have mattered
    assert b["predicted_sigma_z_m"] == pytest.approx(a["predicted_sigma_z_m"], rel=0.05)


@pytest.mark.parametrize("model", ["rigorous", "optimal"])
def test_match_confidence_scales_the_image_part_with_more_pose_unknowns(model):
    """Mode "eo" (more pose unknowns than the tilt): a match of confidence c gets an image part
    1 / c^2 times the full-confidence one, and the pose part is untouched. Reference: the
    image part alone, ``rigorous_covariance`` without a rotation (the propagation of the image
    sigma through the intersection, first order), and the pose part as the difference of the
    full-confidence total and it."""
    from monostereo.budget.points import dense_point_precision
    from monostereo.geometry.point_covariance import rigorous_covariance

    cam, poses, xy, _ = _pair()
    sigma = 5e-6
    res = intersect(xy, poses, cam, model=model, **({} if model == "rigorous" else {"sigma": sigma}))
    names = ["frame2.dtheta_y", "frame2.dx"]
    C = np.diag([(2e-5) ** 2, 0.5**2])
    kw = dict(model=model, sigma=sigma, F=np.eye(3), names=names, C=C, a_sig=2e-5, up=np.array([0.0, 0.0, 1.0]))
    full, _, shared = dense_point_precision(xy, poses, cam, res, **kw)
    assert shared is not None
    conf = np.linspace(0.3, 1.0, len(res.xyz)).astype(np.float32)
    low, _, _ = dense_point_precision(xy, poses, cam, res, confidence=conf, **kw)
    image = rigorous_covariance(xy, poses, cam, res.xyz, sigma)[0]
    pose = full - image
    want = pose + image / conf[:, None, None] ** 2
    np.testing.assert_allclose(low[:, 2, 2], want[:, 2, 2], rtol=2e-3)  # float32 (m^2)
    assert np.all(low[:, 2, 2] >= full[:, 2, 2] * (1 - 1e-5))
