"""The attitude prior of the refinement (issue 12 item 2): every frame's law-implied attitude is a
prior with the star tracker's sigma, and the refined sigmas are honest.

Synthetic scene (no images): the default lunar geometry of tests/test_refine.py (50 km up,
f = 14 mm, 1024 px of 10 um, B/H 0.25), nadir-like attitude. The TRUE attitude of each frame is
the law's plus Gaussian errors of ``SIGMA_ATT`` per axis (what a star tracker leaves); the tie
points are exact projections plus 0.3 px of Gaussian noise. The reference is the truth the test
draws: over 24 seeds the z-scores (refined - true) / sigma of the tilt and of every refined
angle must have a standard deviation in [0.8, 1.25] (chi-square: for 24 draws the sample std of
N(0, 1) lies in [0.75, 1.27] with ~95 % probability, so the bounds can fail on a dishonest sigma).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotation import ry
from monostereo.refine import refine_poses, relative_tilt
from monostereo.units import KILOMETRE, MICROMETRE

R_MOON = 1737.4 * KILOMETRE
H = 50 * KILOMETRE
B = 12.5 * KILOMETRE
PITCH = 10 * MICROMETRE
SIGMA_PX = 0.3
SIGMA_ATT = 2e-5  # rad per axis (4 arcsec)
CAMERA = Camera(0.014, pixel_pitch=PITCH, image_size=(1024, 1024))
CENTRE = np.array([0.0, 0.0, -R_MOON])
F = np.eye(3)  # conventional frame = object frame here


def _station(theta):
    return CENTRE + (R_MOON + H) * np.array([np.sin(theta), 0.0, np.cos(theta)])


def _scene(seed, n_points=300):
    rng = np.random.default_rng(seed)
    half = np.arcsin(B / 2 / (R_MOON + H))
    law = [Pose(_station(-half), ry(-half)), Pose(_station(half), ry(half))]
    err = rng.normal(0.0, SIGMA_ATT, (2, 3))
    truth = [Pose(p.position, Rotation.from_rotvec(e).as_matrix() @ p.rotation) for p, e in zip(law, err)]
    x = rng.uniform(-9e3, 9e3, 4 * n_points)
    y = rng.uniform(-17e3, 17e3, 4 * n_points)
    h = rng.uniform(-1500, 1500, 4 * n_points)
    n = np.stack([x, y, np.full_like(x, R_MOON)], -1)
    pts = CENTRE + (R_MOON + h)[:, None] * n / np.linalg.norm(n, axis=1, keepdims=True)
    xy = project(pts, truth, CAMERA)
    inside = np.all(np.abs(xy) < 512 * PITCH, axis=(0, 2))
    xy = xy[:, inside][:, :n_points] + rng.normal(0, SIGMA_PX * PITCH, (2, min(n_points, int(inside.sum())), 2))
    return law, truth, err, xy


def _refine(law, xy):
    return refine_poses(xy, law, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, alpha_sigma=1.0, mode="eo",
                        position_sigma=0.0, frame_attitude_sigma=SIGMA_ATT)


@pytest.mark.slow
def test_refined_tilt_and_angles_have_honest_sigmas_over_24_seeds():
    """z-scores of the refined tilt and of each of the six refined angles: std in [0.8, 1.25];
    and the posterior tilt is never worse than the prior (the law) by more than its sigma."""
    z = {"tilt": []}
    for seed in range(24):
        law, truth, err, xy = _scene(seed)
        ref = _refine(law, xy)
        true_tilt = relative_tilt(truth[0], truth[1], F)
        prior_tilt = relative_tilt(law[0], law[1], F)
        z["tilt"].append((ref.alpha - true_tilt) / ref.alpha_sigma)
        assert abs(ref.alpha - true_tilt) <= abs(prior_tilt - true_tilt) + ref.alpha_sigma_prior
        for k, name in enumerate(ref.parameter_names):
            f, a = int(name[5]) - 1, "xyz".index(name[-1])
            z.setdefault(name, []).append((ref.parameters[k] - err[f, a]) / np.sqrt(ref.covariance[k, k]))
    assert set(z) == {"tilt"} | {f"frame{f}.dtheta_{a}" for f in (1, 2) for a in "xyz"}
    for name, values in z.items():
        s = float(np.std(values))
        assert 0.8 <= s <= 1.25, (name, s)


def test_nadir_prior_keeps_the_tilt_near_the_law():
    """Without the prior of each frame (frame 2's angles free with a loose 1e-3 rad), the tilt's
    sigma is the images' alone (x-parallax hardly sees a pitch: ~1e-4 rad here); with the star
    tracker's 2e-5 rad per frame the refined tilt's sigma is at most the prior's sqrt(2) x 2e-5
    (times sigma0)."""
    law, truth, err, xy = _scene(3)
    loose = refine_poses(xy, law, CAMERA, frame=F, sigma_image=SIGMA_PX * PITCH, alpha_sigma=1e-3, mode="eo",
                         position_sigma=0.0, attitude_sigma=1e-3, pitch_sigma=1e-3)
    tight = _refine(law, xy)
    # (the covariance carries the a-posteriori factor sigma0^2, here ~1.04)
    assert tight.alpha_sigma <= np.sqrt(2) * SIGMA_ATT * max(tight.sigma0, 1.0) * 1.0001
    assert tight.alpha_sigma < 0.5 * loose.alpha_sigma
    assert tight.alpha_sigma_prior == pytest.approx(np.sqrt(2) * SIGMA_ATT, rel=1e-9)
    true_tilt = relative_tilt(truth[0], truth[1], F)
    assert abs(tight.alpha - true_tilt) < 3 * tight.alpha_sigma
