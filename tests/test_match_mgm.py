"""More Global Matching (Facciolo, de Franchis & Meinhardt, BMVC 2015) on a census cost, and the
dense matcher's diagnostics, on a real stereo pair with ground truth.

Reference: Middlebury 2014's "motorcycle" pair and its ground-truth disparity (Scharstein et
al. 2014, GCPR), as shipped by scikit-image (``skimage/data/motorcycle_*``; 741 x 500 px,
disparities 7-60 px); the peer is OpenCV's StereoSGBM (MODE_SGBM_3WAY) with the same search
range and padding. Tolerances in pixels.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
import skimage.data
import skimage.io

from monostereo.evaluate import disparity_metrics, lr_check_precision_recall, region_masks
from monostereo.match.dense import DenseMatchWarning, match_rectified_pair
from monostereo.match.mgm import census_transform, cost_volume, match_rectified, mgm_aggregate

ROWS, COLS = slice(150, 350), slice(150, 500)  # a 350 x 200 px crop: the motorcycle's body and wheel


def _motorcycle():
    d = os.path.dirname(skimage.data.__file__)
    left, right = (cv2.cvtColor(skimage.io.imread(f"{d}/motorcycle_{s}.png"), cv2.COLOR_RGB2GRAY) for s in ("left", "right"))
    gt = np.load(f"{d}/motorcycle_disp.npz")["arr_0"]
    return left, right, gt


@pytest.fixture(scope="module")
def crop():
    left, right, gt = _motorcycle()
    # keep the full width to the right edge of the crop's search (the right image needs col - d >= 0)
    return left[ROWS, :COLS.stop], right[ROWS, :COLS.stop], gt[ROWS, :COLS.stop]


def _sgbm_peer(left, right, lo, num, b=5):
    pad = num + 1
    sg = cv2.StereoSGBM_create(minDisparity=lo, numDisparities=num, blockSize=b, P1=8 * b * b, P2=32 * b * b,
                               uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                               mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    a = cv2.copyMakeBorder(left, 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
    c = cv2.copyMakeBorder(right, 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
    raw = sg.compute(a, c)[:, pad : pad + left.shape[1]]
    return np.where(raw > (lo - 1) * 16, raw / 16.0, np.nan)


def test_census_is_invariant_to_gain_offset_and_gamma():
    """Zabih & Woodfill (1994): the census code depends only on the order of the grey values,
    so a gain, an offset and a gamma (strictly increasing) leave it unchanged bit for bit."""
    left, _, _ = _motorcycle()
    a = left[:64, :64].astype(np.float64)
    b = 3.0 + 0.4 * (a / 255.0) ** 0.6 * 255.0
    np.testing.assert_array_equal(census_transform(a), census_transform(b))


def test_cost_volume_is_the_hamming_distance():
    """The cost is the popcount of the XOR of the two codes (checked against Python's int.bit_count)."""
    rng = np.random.default_rng(1)
    img1, img2 = rng.random((6, 9)), rng.random((6, 9))
    c1, c2 = census_transform(img1, window=(3, 3)), census_transform(img2, window=(3, 3))
    C = cost_volume(c1, c2, min_disparity=0, num_disparities=3, bits=8)
    for r, c, i in [(0, 0, 0), (3, 5, 2), (5, 8, 1)]:
        assert C[r, c, i] == (int(c1[r, c]) ^ int(c2[r, c - i])).bit_count()
    assert C[2, 1, 2] == 4.0  # outside the right image: half the bits


def test_mgm_on_a_constant_cost_slope_keeps_the_winner():
    """With P1 = P2 = 0 aggregation adds the same (zero) message everywhere: S = 8 C, exactly
    (the 8 recursions each add C)."""
    rng = np.random.default_rng(2)
    C = rng.integers(0, 49, (7, 11, 5)).astype(np.uint8)
    np.testing.assert_array_equal(mgm_aggregate(C, P1=0.0, P2=0.0), 8.0 * C)


def _mgm_by_recursion(C, P1, P2, directions):
    """An independent, direct implementation of Facciolo et al. (2015), eq. 4: for each
    direction r, L_r(p) = C(p) + 1/n sum over the n predecessors p - r, p - r_perp inside the
    image of [min_d' (L_r(q, d') + V(d, d')) - min L_r(q)], r_perp = r turned by +90 degrees
    (image y down), by memoised recursion in float64."""
    import functools

    h, w, nd = C.shape
    S = np.zeros(C.shape)
    for rx, ry in directions:
        px, py = -ry, rx

        @functools.lru_cache(None)
        def L(y, x, rx=rx, ry=ry, px=px, py=py):
            out = C[y, x].astype(float)
            preds = [(y - dy, x - dx) for dx, dy in ((rx, ry), (px, py)) if 0 <= y - dy < h and 0 <= x - dx < w]
            for q in preds:
                Lq = L(*q)
                m = Lq.min()
                up = np.concatenate([Lq[1:], [np.inf]])
                dn = np.concatenate([[np.inf], Lq[:-1]])
                out = out + (np.minimum(np.minimum(Lq, np.minimum(up, dn) + P1), m + P2) - m) / len(preds)
            return out

        for y in range(h):
            for x in range(w):
                S[y, x] += L(y, x)
    return S


@pytest.mark.parametrize("n_paths", [8, 4])
def test_mgm_matches_a_direct_implementation_of_the_recursion(n_paths):
    """The vectorised sweeps (int16 fixed point, 1/4 cost unit) against the direct recursion
    above, on random census-like costs: the same S to within the fixed-point rounding (each
    halving rounds down by < 1/4 unit; measured max 0.53 on a sum of ~300), the same winners
    almost everywhere."""
    rng = np.random.default_rng(3)
    C = rng.integers(0, 30, (9, 12, 6)).astype(np.uint8)
    dirs = [(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1)][:n_paths]
    ref = _mgm_by_recursion(C, 3.0, 11.0, dirs)
    for threads in (1, 2):
        S = mgm_aggregate(C, P1=3, P2=11, n_paths=n_paths, threads=threads)
        assert np.abs(S - ref).max() <= 0.25 * n_paths
        assert (np.argmin(S, axis=2) == np.argmin(ref, axis=2)).mean() > 0.95


@pytest.mark.slow
def test_mgm_beats_opencv_sgbm_on_the_motorcycle():
    """Middlebury motorcycle (whole pair), visible pixels (not occluded by the truth's
    z-buffer), search [0, 64) px for both: MGM (its own V-fit + median sub-pixel) has a
    coverage >= SGBM's, bad-1 and bad-2 with holes counted as bad at least 10 % lower, and
    bad-0.5 on matched pixels no worse (measured: coverage 0.977 vs 0.973, bad-1 holes 0.069
    vs 0.079, bad-2 holes 0.051 vs 0.062, bad-0.5 matched 0.097 vs 0.111)."""
    left, right, gt = _motorcycle()
    res = match_rectified(left, right, min_disparity=0, num_disparities=64)
    sg = _sgbm_peer(left, right, 0, 64)
    vis = region_masks(gt)["visible"]
    m, s = disparity_metrics(res.disparity, gt, region=vis), disparity_metrics(sg, gt, region=vis)
    assert m["coverage"] >= s["coverage"]
    assert m["bad_1_holes"] <= 0.9 * s["bad_1_holes"]
    assert m["bad_2_holes"] <= 0.9 * s["bad_2_holes"]
    assert m["bad_0.5_matched"] <= s["bad_0.5_matched"]
    assert res.diagnostics == ()


def test_left_right_check_rejects_mostly_wrong_matches(crop):
    """The left-right check of MGM (from its one aggregated volume, tolerance 2 px): of the
    pixels it rejects most were wrong by > 1 px (precision > 0.5), and it keeps > 97 % of the
    correct matches (measured precision 0.8, kept 0.99)."""
    left, right, gt = crop
    before = match_rectified(left, right, min_disparity=0, num_disparities=64, lr_max_diff_px=10**6)
    after = match_rectified(left, right, min_disparity=0, num_disparities=64)
    pr = lr_check_precision_recall(before.disparity, after.disparity, gt)
    assert pr["precision"] > 0.5 and pr["kept_correct"] > 0.97


def test_confidence_ranks_the_errors(crop):
    """Matches with a low confidence are wrong (> 2 px) more often than those with a high one."""
    left, right, gt = crop
    for matcher in ("mgm", "sgbm"):
        res = match_rectified_pair(left, right, min_disparity=0, num_disparities=64, matcher=matcher)
        ok = np.isfinite(res.disparity) & np.isfinite(gt)
        bad = np.abs(res.disparity - gt) > 2
        c = res.confidence
        lo_, hi_ = ok & (c < np.median(c[ok])), ok & (c >= np.median(c[ok]))
        assert bad[lo_].mean() > bad[hi_].mean(), matcher
        assert np.all((c[ok] >= 0) & (c[ok] <= 1))


@pytest.mark.parametrize("matcher", ["mgm", "sgbm"])
def test_disparity_offset_left_out_warns(crop, matcher):
    """A search range that misses the disparities (the pair's offset of 32 px left out: the true
    7-60 px searched as [-32, 0) + 32 = [0, 32)) piles matches up at the range's edge: a
    DenseMatchWarning names the offset."""
    left, right, gt = crop
    with pytest.warns(DenseMatchWarning) as record:
        res = match_rectified_pair(left, right, min_disparity=-16, num_disparities=32, matcher=matcher)
    assert any("disparity offset" in str(w.message) for w in record)
    assert res.at_range_edge > 0.01


@pytest.mark.parametrize("matcher", ["mgm", "sgbm"])
def test_winners_at_the_range_edge_are_rejected(crop, matcher):
    """A search range that cuts the true disparities (7-60 px searched in [0, 32)): the pixels
    whose true disparity lies beyond it win at the range's last disparity (OpenCV's SGBM keeps
    them: the peer below); the matcher rejects every such winner, marks it in ``range_edge`` and
    counts it in ``at_range_edge``. Of the rejected winners with a ground truth, 83 % (MGM) and
    73 % (SGBM) truly lie beyond the range (measured; the rest sit within a px or two of it)."""
    left, right, gt = crop
    with pytest.warns(DenseMatchWarning):
        res = match_rectified_pair(left, right, min_disparity=0, num_disparities=32, matcher=matcher)
    edge = res.range_edge
    assert edge.shape == left.shape and not np.any(edge & np.isfinite(res.disparity))
    assert res.at_range_edge > 0.01
    known = edge & (gt > 0)  # 0 = no ground truth
    beyond = gt[known] > 31.0
    assert beyond.mean() > 0.65
    if matcher == "sgbm":
        peer = _sgbm_peer(left, right, 0, 32)
        assert np.nanmax(peer) > 30.9  # the peer keeps winners at the last disparity


@pytest.mark.parametrize("matcher", ["mgm", "sgbm"])
def test_reversed_base_warns(crop, matcher):
    """Left and right swapped (the base reversed): the true disparities become negative. SGBM:
    almost nothing passes the left-right check (measured 6 %); MGM's smoothness keeps 48 %
    consistent but piles 4.6 % at the range's edge (0.1 % when right). Either way a
    DenseMatchWarning names the reversed base."""
    left, right, gt = crop
    with pytest.warns(DenseMatchWarning) as record:
        res = match_rectified_pair(right, left, min_disparity=0, num_disparities=64, matcher=matcher)
    assert any("reversed base" in str(w.message) for w in record)
    assert res.fraction_valid < 0.25 or res.at_range_edge > 0.01


def test_fast_nan_median_equals_the_direct_one():
    """The median through OpenCV where the 5 x 5 window is complete (and the insertion sort
    elsewhere) gives the same values as the direct NaN-aware median everywhere, holes and
    the image border included."""
    from monostereo.match.mgm import _nan_median, _nan_median_filter

    rng = np.random.default_rng(4)
    d = (20 + 5 * rng.random((40, 57))).astype(np.float32)
    d[rng.random(d.shape) < 0.05] = np.nan
    d[10:18, 20:31] = np.nan  # a hole
    for size in (3, 5, 7):
        ref = np.empty_like(d)
        _nan_median(d, size // 2, ref)
        np.testing.assert_array_equal(_nan_median_filter(d, size), ref)
