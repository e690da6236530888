"""The calibrated precision of a DEM cell (issue 12 item 3) and the pipeline's use of the new
readings and priors (items 1, 2) on a rotating planet.

References: the variance of a mean of n independent values is sigma^2 / n (textbook); white
noise box-filtered over b x b pixels has the autocorrelation (1 - |du|/b)(1 - |dv|/b) exactly
(the overlap of two boxes), which the Monte Carlo below draws with numpy and scipy.ndimage,
independently of monostereo.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import uniform_filter

from monostereo.products.dem import GridSpec, cell_random_sigma, window_correlation


def test_window_correlation_matches_box_filtered_noise():
    """Variance of the mean of k x k neighbours of 5 x 5 box-filtered white noise, relative to one
    value, against window_correlation (Monte Carlo, 1 M samples: 2 % tolerance)."""
    rng = np.random.default_rng(0)
    noise = uniform_filter(rng.normal(size=(2000, 2000)), size=5, mode="wrap")
    var1 = noise.var()
    for k in (2, 3, 4):
        blocks = noise[: 2000 // k * k, : 2000 // k * k].reshape(2000 // k, k, 2000 // k, k).mean(axis=(1, 3))
        assert blocks.var() / var1 == pytest.approx(window_correlation(k, 1.0, 5.0), rel=0.02)


def test_cell_sigma_of_independent_points_is_the_standard_error():
    """Points farther apart than the window: sigma / sqrt(n) (n = 4 per cell)."""
    grid = GridSpec(0.0, 20.0, 10.0, 2, 2)
    xy = np.array([[2.0, 18.0], [4.0, 18.0], [2.0, 16.0], [4.0, 16.0]])
    out = cell_random_sigma(grid, xy, np.full(4, 3.0), (2, 2), step_px=5.0, window_px=5.0)
    assert out[0, 0] == pytest.approx(3.0 / 2.0, rel=1e-12)
    assert np.isnan(out[1, 1])
    tight = cell_random_sigma(grid, xy, np.full(4, 3.0), (2, 2), step_px=1.0, window_px=5.0)
    assert tight[0, 0] == pytest.approx(3.0 * 0.9, rel=1e-12)  # sqrt(0.81): neighbours share 80 % of a window


@pytest.mark.slow
def test_mars_nadir_pipeline_auto_kepler_attitude_prior_and_predicted_parts(tmp_path):
    """The issue's scene (Mars, 120 km, nadir law, B/H 0.1, D with 2 cm noise, times known) at
    128 px with the defaults a user gets: the tilt reading is kepler (auto, in the inertial
    frame with the planet's rotation); the refinement holds both frames' law-implied attitudes
    as priors (frame1/frame2 angles), so the refined tilt's sigma stays at the prior's
    sqrt(2) x sigma_deg instead of the images' ~1e-4 rad; the summary gives the random per-cell
    and the systematic part, the latter the RMS of every pose unknown's share (>= alpha_sigma x RMS
    of dz/dalpha, the tilt's)."""
    from monostereo.pipeline.demo import write_job_from_manifest
    from monostereo.pipeline.reconstruct import reconstruct
    from monostereo.pipeline.simulate import simulate_default

    m = simulate_default(tmp_path / "sim", size=128, planet={"name": "mars"}, orbit={"altitude_km": 120.0},
                         attitude={"law": "nadir"}, frames={"count": 2, "base_to_height": 0.1},
                         inertial_unit={"noise_sigma_m": 0.02}, render={"samples_per_pixel": 1})
    job = write_job_from_manifest(m, tmp_path / "job.toml")
    text = job.read_text()
    assert 'method = "auto"' in text and "sigma_deg" in text
    res = reconstruct(job, tmp_path / "recon")
    s = res.summary
    assert s["tilt_method"] == "kepler" and s["tilt_choice"].startswith("auto: kepler")
    names = s["refinement"]["parameters"]
    assert {"frame1.dtheta_y", "frame2.dtheta_y", "frame1.dtheta_x", "frame2.dtheta_z"} <= set(names)
    from monostereo.io.reconstruct_job import load_reconstruct_job

    sig = load_reconstruct_job(job).attitude.sigma_rad[1]
    assert s["alpha_sigma_rad"] <= math.sqrt(2) * sig * max(1.0, s["refinement"]["sigma0"]) * 1.001
    ev = s["evaluation"]
    err = ev["tilt_error_rad"]
    assert abs(err["refined"]) <= abs(err["kepler"]) + s["alpha_sigma_rad"]
    inter = res.records["intersect"]
    prod = res.records["products"]
    up_sens = np.asarray(inter.alpha_sensitivity, float) @ np.asarray(
        __import__("monostereo.io.reconstruct_inputs", fromlist=["product_frame_of"]).product_frame_of(
            load_reconstruct_job(job)).R_object_from_local[:, 2])
    ok = inter.flags == 0
    tilt_part = s["alpha_sigma_rad"] * float(np.sqrt(np.mean(up_sens[ok] ** 2)))
    # mode "eo": every pose unknown's part is shared (budget.shared), the tilt's among them
    want = float(np.sqrt(np.mean(np.asarray(inter.shared_variance_up, float)[ok])))
    assert s["predicted_systematic_sigma_z_m"] == pytest.approx(want, rel=1e-3)
    assert s["predicted_systematic_sigma_z_m"] >= 0.999 * tilt_part
    assert 0 < s["predicted_sigma_z_m"] and math.isfinite(s["predicted_bias_sigma_m"])
    assert prod.predicted_sigma_z_m == s["predicted_sigma_z_m"]
