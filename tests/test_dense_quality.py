"""Dense matching quality: full coverage to the frame border, a canvas that holds both frames,
radiometric robustness (each frame stretched on its own), mixed dtypes, and the evaluation
module's definitions.

Reference: the exact correspondences of ``test_match_synthetic`` (the real lunar texture of
scikit-image's moon.png on a height field, rendered per pixel); the Middlebury definitions of
coverage and bad-t (Scharstein & Szeliski 2002). Tolerances in pixels.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from monostereo.evaluate import disparity_metrics, lr_check_precision_recall, occlusion_mask
from monostereo.products.dem import dem_error_stats
from monostereo.match import dense_match, rectify_pair
from test_match_dense import DEPTHS, _pair
from test_match_synthetic import hills, true_colrow2


@pytest.fixture(scope="module")
def pair():
    return _pair(height=hills, kappa2=0.03)


def _errors(dm, cam, p1, p2):
    return np.linalg.norm(dm.colrow2 - true_colrow2(dm.colrow1, cam, p1, p2, hills), axis=1)


def test_canvas_holds_every_pixel_of_both_frames(pair):
    """Every pixel of either frame on a row both frames share lands inside the rectified canvas
    (before: frame 2 was cropped to frame 1's columns)."""
    cam, p1, p2, i1, i2 = pair
    rp = rectify_pair(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    w, h = cam.image_size
    c, r = np.meshgrid(np.arange(0, w, 3.0), np.arange(0, h, 3.0))
    grid = np.column_stack([c.ravel(), r.ravel()])
    H, W = rp.shape
    for which in (1, 2):
        rc = rp.rectified_from_original(grid, which)
        on_rows = (rc[:, 1] >= 0) & (rc[:, 1] <= H - 1)
        assert np.all((rc[on_rows, 0] >= -0.5) & (rc[on_rows, 0] <= W - 0.5)), which


def test_matches_reach_the_frame_border(pair):
    """No blanket erosion: of the rectified pixels 1.5-6 px from frame 1's footprint edge whose
    true match lies inside frame 2, > 85 % get a match (before: none within 4 px, the masks
    were eroded by half a block plus 2 px), with a median error < 0.3 px against the exact
    correspondence; only the outermost ring (<= 1.5 px, where the 3 x 3 pre-filter already
    reaches outside the footprint) is dropped."""
    cam, p1, p2, i1, i2 = pair
    dm = dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    rp = dm.rectified
    m = cv2.copyMakeBorder(rp.mask1.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = cv2.distanceTransform(m, cv2.DIST_L2, 3)[1:-1, 1:-1]
    band = rp.mask1 & (dist > 1.5) & (dist <= 6)
    rows, cols = np.nonzero(band)
    c2 = true_colrow2(rp.original_from_rectified(np.column_stack([cols, rows]).astype(float), 1), cam, p1, p2, hills)
    ok = np.all((c2 >= 2) & (c2 <= np.array(cam.image_size) - 3), axis=1)
    assert dm.valid[rows[ok], cols[ok]].mean() > 0.85
    sel = band[np.rint(dm.rect_colrow1[:, 1]).astype(int), np.rint(dm.rect_colrow1[:, 0]).astype(int)]
    assert sel.sum() > 1000
    assert np.median(_errors(dm, cam, p1, p2)[sel]) < 0.3


@pytest.mark.parametrize("matcher", ["sgbm", "mgm"])
def test_gain_offset_and_gamma_between_frames_do_not_change_the_result(pair, matcher):
    """Frame 2 at 55 % gain, gamma 0.8 and an offset: each frame is stretched on its own (and
    the census cost of MGM sees only the order of grey values), so the matches agree with
    those of the unchanged pair: median |delta d| < 0.05 px, the match count within 2 %,
    and the error against the truth no more than 10 % larger."""
    cam, p1, p2, i1, i2 = pair
    kw = dict(camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS, matcher=matcher)
    ref = dense_match(i1, i2, **kw)
    changed = 12.0 + 0.55 * 255.0 * (np.clip(i2, 0, None) / 255.0) ** 0.8
    dm = dense_match(i1, changed, **kw)
    both = ref.valid & dm.valid
    assert np.median(np.abs(ref.disparity[both] - dm.disparity[both])) < 0.05
    assert abs(len(dm) - len(ref)) < 0.02 * len(ref)
    e0, e1 = _errors(ref, cam, p1, p2), _errors(dm, cam, p1, p2)
    assert np.sqrt(np.mean(np.minimum(e1, 5) ** 2)) <= 1.1 * np.sqrt(np.mean(np.minimum(e0, 5) ** 2))


@pytest.mark.parametrize("kinds", [("uint8", "uint16"), ("uint16", "float32"), ("int32", "uint8"), ("float64", "uint8")])
def test_mixed_bit_depths_and_integer_float_pairs_work(pair, kinds):
    """An 8-bit frame with a 16-bit one, integers with floats: every combination matches as
    well as the float pair (median error within 10 % + 0.01 px, 95 % of the matches)."""
    cam, p1, p2, i1, i2 = pair
    ref = dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)

    def as_kind(img, kind):
        x = np.clip(img, 0, 255) / 255.0
        if kind == "uint8":
            return np.rint(255 * x).astype(np.uint8)
        if kind == "uint16":
            return np.rint(900 + 40000 * x).astype(np.uint16)
        if kind == "int32":
            return np.rint(-500 + 3000 * x).astype(np.int32)
        return (0.25 * x).astype(kind)

    dm = dense_match(as_kind(i1, kinds[0]), as_kind(i2, kinds[1]), camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    assert len(dm) > 0.95 * len(ref)
    assert np.median(_errors(dm, cam, p1, p2)) <= 1.1 * np.median(_errors(ref, cam, p1, p2)) + 0.01


@pytest.mark.parametrize("exposure", [0.4, 0.65, 0.8])
def test_underexposed_second_frame_keeps_the_accuracy(pair, exposure):
    """Issue 12: frame 1 exposed to fill 8 bits, frame 2 at 40-80 % of its exposure, both
    quantised to 8 bits: the error that underexposure adds to the matches (the RMS error,
    clipped at 5 px, in quadrature over the equal-exposure run's) stays below 0.04 px at 65 %
    and 80 % and 0.05 px at 40 %. Measured 0.035 / 0.037 / 0.045 px at 80 / 65 / 40 %, on an
    equal-exposure RMS of 0.049 px; before the refinement matched the frames' contrast per
    window (docs/calibration.md, "The frames' edges") 0.036 / 0.037 / 0.046 px on 0.074 px
    (ratios 1.11 / 1.12 / 1.19, the bound then 15 / 25 % of the RMS): this noise-free scene has no
    noise but the quantisation, which underexposure makes coarser (frame 2 keeps 102 of 256 grey
    levels at 40 %), so the match error must grow; the issue's 10 % target is the end-to-end DEM
    RMSE with sensor noise, 0.99 of the equal-exposure run at 40 % on the rendered demo scene
    (benchmarks/dense_quality.py --exposure). With one joint stretch, frame 2 at 40 % was 35x
    worse in DEM RMSE (issue 12)."""
    cam, p1, p2, i1, i2 = pair
    lo, hi = np.percentile(i1, [0.5, 99.5])  # frame 1 exposed to fill the 8 bits, frame 2 at `exposure`
    q = lambda img, k: np.rint(np.clip(k * 255 * (img - lo) / (hi - lo), 0, 255)).astype(np.uint8)  # noqa: E731
    kw = dict(camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    ref = dense_match(q(i1, 1.0), q(i2, 1.0), **kw)
    dm = dense_match(q(i1, 1.0), q(i2, exposure), **kw)
    rms = [np.sqrt(np.mean(np.minimum(_errors(x, cam, p1, p2), 5) ** 2)) for x in (ref, dm)]
    added = np.sqrt(max(rms[1] ** 2 - rms[0] ** 2, 0.0))
    assert added <= (0.04 if exposure >= 0.65 else 0.05), f"{added:.3f} px added to {rms[0]:.3f} px"
    assert len(dm) > 0.97 * len(ref)


def test_disparity_metrics_by_hand():
    """Coverage and bad-t by the Middlebury definitions, on a 2 x 3 map computed by hand:
    errors 0, 0.6, 1.5, 3 px on 4 matched of 5 evaluated pixels (one unknown truth)."""
    d = np.array([[1.0, 2.6, 4.5], [np.nan, 8.0, 0.0]])
    gt = np.array([[1.0, 2.0, 3.0], [5.0, 5.0, np.nan]])
    m = disparity_metrics(d, gt)
    assert m["n"] == 5 and m["coverage"] == pytest.approx(0.8)
    assert m["bad_0.5_matched"] == pytest.approx(0.75) and m["bad_0.5_holes"] == pytest.approx(0.8)
    assert m["bad_2_matched"] == pytest.approx(0.25) and m["bad_2_holes"] == pytest.approx(0.4)
    assert m["mae_px"] == pytest.approx((0 + 0.6 + 1.5 + 3) / 4)
    pr = lr_check_precision_recall(d, np.where(np.abs(d - gt) > 1, np.nan, d), gt)
    assert pr["precision"] == 1.0 and pr["recall"] == 1.0 and pr["kept_correct"] == 1.0


def test_occlusion_mask_of_a_fronto_parallel_step():
    """A near square (disparity 12) in front of a far plane (disparity 4): the right image sees
    the 8 px of background just left of the square's left edge behind the square (8 = 12 - 4),
    and the first 4 columns' matches leave the right image."""
    gt = np.full((5, 60), 4.0)
    gt[:, 30:40] = 12.0
    occ = occlusion_mask(gt)
    assert occ[0, :4].all() and not occ[0, 4:22].any()
    assert occ[0, 22:30].all() and not occ[0, 30:].any()


def test_dem_error_stats_nmad_of_a_normal_sample():
    """NMAD (1.4826 x MAD) of a normal sample is its sigma (Hoehle & Hoehle 2009): 2.0 m to 2 %
    on 20 000 cells; a gap counts against the fill, not the statistics (products.dem.dem_error_stats,
    the one home of the DEM error statistics)."""
    rng = np.random.default_rng(0)
    zt = rng.random(20000) * 100
    z = zt + 3.0 + rng.normal(0, 2.0, zt.size)
    z[:100] = np.nan
    r = dem_error_stats(z, zt)
    assert r["nmad"] == pytest.approx(2.0, rel=0.02) and r["median"] == pytest.approx(3.0, abs=0.05)
    assert r["rmse"] == pytest.approx(np.sqrt(3.0**2 + 2.0**2), rel=0.02)
    assert r["fill_fraction"] == pytest.approx(1 - 100 / 20000) and r["n"] == 20000 - 100
