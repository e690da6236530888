"""Tests of the DEM fusion of a strip (monostereo.products.fusion) and of the strip layout
(monostereo.match.strip) on synthetic inputs.

References: hand computation (inverse-variance means, the weighted median, Birge's ratio
sqrt(chi2 / (n - 1)), R. T. Birge, Phys. Rev. 40, 207 (1932)); for the layout the footprint of
a nadir frame camera over a sphere (ground width 2 H tan(fov / 2) at small fields).
"""

from __future__ import annotations

import numpy as np
import pytest

from monostereo.errors import DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import ry
from monostereo.match.strip import overlap_matrix, strip_layout
from monostereo.products.fusion import clean_pair_dem, coregister_planes, fuse_dems, mosaic, nmad, pair_differences


def test_fusion_is_the_inverse_variance_mean_after_rejection():
    """Three pairs over one cell: 10 +- 1, 12 +- 2, 100 +- 1 -> the third is rejected; the mean is
    (10/1 + 12/4) / (1 + 1/4) = 10.4 m, its sigma 1/sqrt(1.25) times Birge's ratio
    sqrt(chi2 / (n - 1)), chi2 = 0.4^2 / 1 + 1.6^2 / 4 = 0.8 (< 1: no inflation)."""
    z = np.array([10.0, 12.0, 100.0]).reshape(3, 1, 1)
    s = np.array([1.0, 2.0, 1.0]).reshape(3, 1, 1)
    f = fuse_dems(z, s)
    assert f.z[0, 0] == pytest.approx(10.4, abs=1e-12)
    chi2 = (10 - 10.4) ** 2 / 1 + (12 - 10.4) ** 2 / 4
    assert f.sigma[0, 0] == pytest.approx(max(1.0, np.sqrt(chi2 / 1)) / np.sqrt(1.25), rel=1e-12)
    assert int(f.count[0, 0]) == 2 and int(f.rejected[0, 0]) == 1
    assert f.used[:, 0, 0].tolist() == [True, True, False]


def test_fusion_of_noisy_pairs_is_unbiased_and_its_sigma_honest():
    """5 pairs with sigmas 1..5 m of Gaussian noise over 200 x 200 cells: the fused error's scatter
    matches the predicted sigma (within 5 %), its mean is < 0.02 m."""
    rng = np.random.default_rng(0)
    sig = np.arange(1.0, 6.0)[:, None, None] * np.ones((5, 200, 200))
    z = rng.normal(0.0, sig)
    f = fuse_dems(z, sig, k=10.0)
    pred = 1.0 / np.sqrt(np.sum(1.0 / np.arange(1.0, 6.0) ** 2))
    assert abs(float(np.mean(f.z))) < 0.02
    assert np.std(f.z) == pytest.approx(pred, rel=0.05)
    assert np.median(f.sigma) == pytest.approx(pred, rel=0.1)  # Birge >= 1 inflates where pairs scatter


def test_pair_differences_and_plane_coregistration():
    """Two DEMs of one surface, the second tilted by a plane 3 + 0.01 x (m): the difference statistics
    see the plane; the co-registration removes it (the datum stays the precision-weighted mean)."""
    rng = np.random.default_rng(1)
    H, W = 60, 80
    truth = rng.normal(0, 50, (H, W))
    yy, xx = np.mgrid[0:H, 0:W]
    plane = 3.0 + 0.2 * (xx - W / 2) / W * 50
    z = np.stack([truth + rng.normal(0, 1, (H, W)), truth + plane + rng.normal(0, 1, (H, W))])
    s = np.ones_like(z)
    d = pair_differences(z, [(0, 1), (1, 2)])
    assert d[0]["mean_m"] == pytest.approx(3.0, abs=0.1) and d[0]["neighbours"]
    corr = coregister_planes(z, s, iterations=8)
    zc = z - corr
    dd = zc[1] - zc[0]
    assert abs(float(np.mean(dd))) < 0.1 and np.std(dd) < 1.6  # sqrt(2) x 1 m of noise left
    assert float(np.mean(corr[0] + corr[1])) == pytest.approx(0.0, abs=0.05)  # equal weights: symmetric


def test_clean_pair_dem_removes_edge_ring_islands_and_spikes_not_terrain():
    """A pair's DEM of a smooth surface (a 200 m bump, 2 m noise) with what a matcher leaves: an
    edge ring biased by -150 m, a 6-cell island 5 km off, 10 spikes of 800 m. Cleaned, the
    mean error against the surface is within 0.5 m (it was tens of metres), every spike and the
    island are gone, and the interior (the terrain itself) keeps > 95 % of its cells."""
    rng = np.random.default_rng(3)
    H, W = 40, 60
    yy, xx = np.mgrid[0:H, 0:W]
    surface = 200.0 * np.exp(-((xx - 30.0) ** 2 + (yy - 20.0) ** 2) / 150.0)
    z = surface + rng.normal(0.0, 2.0, (H, W))
    z[:3, :] = np.nan
    ground = np.isfinite(z)
    ring = ground & ~np.pad(ground[1:-1, 1:-1] & ground[:-2, 1:-1] & ground[2:, 1:-1] & ground[1:-1, :-2]
                            & ground[1:-1, 2:], 1)
    z[ring] -= 150.0
    z[1, 50:56] = -5000.0  # an island in the removed rows: cut off from the pair's ground
    spikes = (rng.integers(8, 32, 10), rng.integers(8, 52, 10))
    z[spikes] += 800.0
    before = float(np.nanmean(z - surface))
    c = clean_pair_dem(z)
    e = c - surface
    assert abs(before) > 10.0 and abs(float(np.nanmean(e))) < 0.5
    assert np.all(np.isnan(c[spikes])) and np.all(np.isnan(c[1, 50:56])) and np.all(np.isnan(c[ring]))
    interior = ground & ~ring
    assert np.isfinite(c[interior]).mean() > 0.95
    with pytest.raises(InputError, match="one"):
        clean_pair_dem(np.zeros((2, 3, 4)))


def test_mosaic_takes_the_nearest_frame():
    o = np.stack([np.full((2, 2), 1.0), np.full((2, 2), 2.0)])
    o[0, 0, 0] = np.nan
    d = np.stack([np.array([[0.0, 5.0], [0.0, 5.0]]), np.full((2, 2), 1.0)])
    img, src = mosaic(o, d)
    assert img.tolist() == [[2.0, 2.0], [1.0, 2.0]] and src.tolist() == [[1, 1], [0, 1]]


def test_nmad_of_a_normal_sample():
    assert nmad(np.random.default_rng(2).normal(0, 3.0, 200000)) == pytest.approx(3.0, rel=0.01)


# ---------------------------------------------------------------------------------------
# the layout on synthetic poses
# ---------------------------------------------------------------------------------------
R_MOON = 1737.4e3
H = 50e3
CAM = Camera(0.014, pixel_pitch=40e-6, image_size=(256, 256))
CENTRE = np.array([0.0, 0.0, -R_MOON])


def _poses(xs):
    out = []
    for x in xs:
        th = x / (R_MOON + H)
        out.append(Pose(CENTRE + (R_MOON + H) * np.array([np.sin(th), 0, np.cos(th)]), ry(th)))
    return out


def test_overlap_of_nadir_frames_matches_the_footprint_width():
    """Nadir frames 11 km apart: the ground footprint is ~2 H tan(20 deg) = 36.4 km wide (a little more
    on the curved sphere), so frame i sees ~70 % of frame i+1, ~40 % of i+2, ~10 % of i+3."""
    ov = overlap_matrix(_poses(np.arange(5) * 11e3), CAM, centre=CENTRE, radius=R_MOON, n=40)
    w = 2 * H * np.tan(np.arctan(128 * 40e-6 / 0.014))
    for gap, expect in ((1, 1 - 11e3 / w), (2, 1 - 22e3 / w)):
        assert ov[0, gap] == pytest.approx(expect, abs=0.05)
    lay = strip_layout(_poses(np.arange(5) * 11e3), CAM, centre=CENTRE, radius=R_MOON, min_overlap=0.15)
    assert lay.pairs == [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]
    assert lay.substrips == [[0, 1, 2, 3, 4]] and lay.gaps == []


def test_layout_gap_and_lonely_frame():
    """A 60 km jump splits the strip into two sub-strips; a frame 200 km away overlaps nothing (named)."""
    xs = np.r_[0.0, 11e3, 22e3, 82e3, 93e3]
    lay = strip_layout(_poses(xs), CAM, names=list("ABCDE"), centre=CENTRE, radius=R_MOON)
    assert lay.substrips == [[0, 1, 2], [3, 4]] and lay.gaps == [(2, 3)]
    with pytest.raises(DataError, match="frame 'E' overlaps no other frame"):
        strip_layout(_poses(np.r_[0.0, 11e3, 22e3, 33e3, 233e3]), CAM, names=list("ABCDE"), centre=CENTRE,
                     radius=R_MOON)
    with pytest.raises(InputError, match="at least 2 frames"):
        strip_layout(_poses([0.0]), CAM, centre=CENTRE, radius=R_MOON)


def test_seam_noise_floor_of_white_and_correlated_differences():
    """The seam check's noise floor over bands of n cells: for independent N(0, 1) differences the
    band mean is N(0, 1 / sqrt(n)) and the NMAD 1, so the median of |mean| / NMAD is
    Phi^-1(3/4) / sqrt(n) = 0.6745 / sqrt(n) (the median of |N(0, 1)|, analytic); differences
    constant over runs of 10 cells across the strip (a matcher's errors correlated along its
    epipolar lines) leave n / 10 independent values per band: 0.6745 / sqrt(n / 10)."""
    from monostereo.products.fusion import seam_noise_floor

    rng = np.random.default_rng(3)
    H, W, n = 400, 600, 400

    def pair_dems(d):
        z = np.stack([np.zeros((H, W)), d])
        z[0, :, 500:] = np.nan  # pair (0, 1) ends where pair (1, 2) goes on: the strip runs along +x
        z[1, :, :100] = np.nan
        return z

    white = seam_noise_floor(pair_dems(rng.normal(0.0, 1.0, (H, W))), [(0, 1), (1, 2)], cells=n)
    assert white["bands"] > 700
    assert white["median"] == pytest.approx(0.6745 / np.sqrt(n), rel=0.2)
    runs = np.repeat(rng.normal(0.0, 1.0, (H // 10, W)), 10, axis=0)
    corr = seam_noise_floor(pair_dems(runs), [(0, 1), (1, 2)], cells=n)
    assert corr["median"] == pytest.approx(0.6745 / np.sqrt(n / 10), rel=0.2)
    assert corr["share_above_0_1"] > white["share_above_0_1"]


def test_seam_statistics_by_span_in_standard_errors_and_the_noise_floor_of_the_wider_couples():
    """Four frames along x, pairs (0,1), (1,2), (2,3) and (0,2), (1,3): pair (1,3) is pair (0,2) + 0.5 +
    N(0, 1) white noise over their 24 x 64 common cells (24 whole 8 x 8 blocks). The mean difference's
    standard error from the block means is that of a mean of 24 independent block means of 64 cells:
    (1 / 8) / sqrt(24) = 0.0255 (analytic), the NMAD 1, so the span-2 couple is ~20 standard errors
    off and its SE / NMAD 0.0255; the noise floor of span 2 is taken over bands of its 1536 cells."""
    from monostereo.products.fusion import seam_noise_floor_by_span, seam_statistics

    rng = np.random.default_rng(5)
    H, W = 64, 160
    pairs = [(0, 1), (1, 2), (2, 3), (0, 2), (1, 3)]
    ground = {(0, 1): (0, 80), (1, 2): (40, 120), (2, 3): (80, 160), (0, 2): (32, 96), (1, 3): (72, 136)}
    z = np.full((5, H, W), np.nan)
    base = rng.normal(0.0, 1.0, (H, W))
    for p, pr in enumerate(pairs):
        a, b = ground[pr]
        z[p, :, a:b] = (base + rng.normal(0.0, 0.1, (H, W)))[:, a:b]
    z[4, :, 72:96] = z[3, :, 72:96] + 0.5 + rng.normal(0.0, 1.0, (H, 24))
    diffs = pair_differences(z, pairs)
    span2 = [d for d in diffs if d["neighbours"] and d["pair_a"] == [0, 2]]
    assert len(span2) == 1 and span2[0]["cells"] == 24 * 64
    st = seam_statistics(diffs)
    assert st["seam_se_over_nmad_by_span"]["2"] == pytest.approx(0.125 / np.sqrt(24), rel=0.35)
    assert st["seam_max_abs_mean_over_se_by_span"]["2"] == pytest.approx(
        abs(span2[0]["mean_m"]) / span2[0]["mean_se_m"], rel=1e-12)
    assert st["seam_max_abs_mean_over_se_by_span"]["2"] > 10
    assert st["seam_max_abs_mean_over_nmad_by_span"]["2"] == pytest.approx(0.5, abs=0.1)
    floor = seam_noise_floor_by_span(z, pairs, diffs)
    assert list(floor) == ["2"] and floor["2"]["cells"] == 24 * 64 and floor["2"]["bands"] >= 1
    assert floor["2"]["max"] < 0.1  # the consecutive couples differ by N(0, 0.14) white noise only


def test_plane_coregistration_has_no_common_part_and_does_not_drift():
    """A chain of 8 pairs along x (each 60 cells long, shifted by 20), each with its own plane error
    (offset N(0, 10) m, tilt N(0, 10) m over the grid) and 1 m noise, of weights 1/sigma^2 (sigma 1
    or 2 m): the couples' mean differences (up to 25 m) fall below 1 m after 10 iterations and 0.4 m
    after 40, and in every cell the weighted mean correction is zero, so the fused DEM is the
    inverse-variance mean of the pairs' own heights (computed here by hand, no rejection: k = 10), the
    same after 10 and after 40 iterations (the corrections' common part, which the pair differences
    cannot see, does not drift)."""
    rng = np.random.default_rng(7)
    P, H, W = 8, 30, 200
    yy, xx = np.mgrid[0:H, 0:W]
    truth = rng.normal(0.0, 30.0, (H, W))
    z = np.full((P, H, W), np.nan)
    sig = np.full((P, H, W), np.nan)
    for p in range(P):
        a, b = 20 * p, 20 * p + 60
        plane = rng.normal(0.0, 10.0) + rng.normal(0.0, 10.0) * (xx - W / 2) / W + rng.normal(0.0, 5.0) * (yy - H / 2) / H
        z[p, :, a:b] = (truth + plane + rng.normal(0.0, 1.0, (H, W)))[:, a:b]
        sig[p, :, a:b] = 1.0 + p % 2
    c10 = coregister_planes(z, sig, iterations=10, k=10.0)
    c40 = coregister_planes(z, sig, iterations=40, k=10.0)
    pairs = [(p, p + 1) for p in range(P)]
    assert max(abs(d["mean_m"]) for d in pair_differences(z, pairs)) > 20.0
    assert max(abs(d["mean_m"]) for d in pair_differences(z - c10, pairs)) < 1.0
    assert max(abs(d["mean_m"]) for d in pair_differences(z - c40, pairs)) < 0.4
    w = np.where(np.isfinite(z), 1.0 / sig**2, 0.0)
    have = w.sum(axis=0) > 0
    assert np.abs((w * c10).sum(axis=0)[have]).max() < 1e-9
    by_hand = np.where(have, np.nansum(w * np.nan_to_num(z), axis=0) / np.where(have, w.sum(axis=0), 1.0), np.nan)
    f10, f40 = fuse_dems(z - c10, sig, k=10.0).z, fuse_dems(z - c40, sig, k=10.0).z
    assert np.nanmax(np.abs(f10 - by_hand)) < 1e-9 and np.nanmax(np.abs(f40 - f10)) < 1e-9
