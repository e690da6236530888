"""Tiled dense matching (match.tiles): the cores partition the image, and a tiled SGBM run
gives the disparities of the untiled run.

Reference: OpenCV's ``StereoSGBM`` on the whole pair (the independent implementation both
runs use) and the exact disparity of a synthetic pair; tolerances in pixels.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from monostereo.errors import InputError
from monostereo.match.tiles import crop_pair, plan_tiles, stitch, tile_size_for_memory


def _pair(shape=(384, 448), seed=0):
    """A textured left image and its right view under a smooth disparity of 12..28 px."""
    rng = np.random.default_rng(seed)
    tex = ndimage.gaussian_filter(rng.normal(size=(shape[0], shape[1] + 64)), 1.2)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    d = 20 + 8 * np.sin(cols / 90.0) * np.cos(rows / 70.0)
    left = ndimage.map_coordinates(tex, [rows, cols + 32], order=3)
    right = ndimage.map_coordinates(tex, [rows, cols + 32 + d], order=3)  # right(u) = left(u + d): left(x) = right(x - d)
    return _to8(left), _to8(right), d


def _to8(a):
    return np.clip((a - a.mean()) / a.std() * 40 + 128, 0, 255).astype(np.uint8)


def _sgbm(left, right, d_min=0, n=48):
    m = cv2.StereoSGBM_create(minDisparity=d_min, numDisparities=n, blockSize=5, P1=8 * 25, P2=32 * 25,
                              uniquenessRatio=5, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = m.compute(left, right).astype(np.float32) / 16.0
    disp[disp < d_min] = np.nan
    return disp


def test_tiled_sgbm_equals_the_untiled_run():
    l_, r_, _ = _pair()
    whole = _sgbm(l_, r_)
    tiles = plan_tiles(l_.shape, tile_px=128, margin_px=64, disparity_range=(0, 48))
    parts = [_sgbm(*crop_pair(l_, r_, t)) for t in tiles]
    tiled = stitch(l_.shape, tiles, parts)
    both = np.isfinite(whole) & np.isfinite(tiled)
    assert both.mean() > 0.85
    diff = np.abs(whole[both] - tiled[both])
    assert np.median(diff) == 0.0
    assert np.mean(diff > 1.0) < 0.005  # seams: < 0.5 % of the pixels move by more than 1 px


def test_synthetic_pair_has_the_disparity_it_was_made_with():
    """Guards the test pair itself: untiled SGBM recovers the synthetic disparity."""
    left, right, d = _pair()
    disp = _sgbm(left, right)
    ok = np.isfinite(disp)
    ok[:, :64] = False
    assert np.median(np.abs(disp[ok] - d[ok])) < 0.5


@settings(max_examples=60, deadline=None)
@given(h=st.integers(1, 300), w=st.integers(1, 300), tile=st.integers(1, 160), margin=st.integers(0, 40),
       d0=st.integers(-30, 30), span=st.integers(0, 60))
def test_cores_partition_the_image_and_windows_hold_the_search(h, w, tile, margin, d0, span):
    tiles = plan_tiles((h, w), tile_px=tile, margin_px=margin, disparity_range=(d0, d0 + span))
    count = np.zeros((h, w), int)
    for t in tiles:
        count[slice(*t.core_rows), slice(*t.core_cols)] += 1
        assert t.read_rows[0] == max(t.core_rows[0] - margin, 0) and t.read_rows[1] == min(t.core_rows[1] + margin, h)
        assert t.read_cols[0] == max(t.core_cols[0] - margin - max(d0 + span, 0), 0)
        assert t.read_cols[1] == min(t.core_cols[1] + margin + max(-d0, 0), w)
    assert np.all(count == 1)
    ids = stitch((h, w), tiles, [np.full(t.read_shape, t.index, np.float32) for t in tiles])
    for t in tiles:
        assert np.all(ids[slice(*t.core_rows), slice(*t.core_cols)] == t.index)


def test_tile_size_from_a_memory_budget():
    s = tile_size_for_memory(1 << 30, bytes_per_pixel=100.0, margin_px=64, disparity_span_px=128)
    window = (s + 128) * (s + 128 + 128)
    assert window * 100 <= (1 << 30) < (s + 1 + 128) * (s + 1 + 256) * 100
    with pytest.raises(InputError, match="memory_bytes"):
        tile_size_for_memory(0, bytes_per_pixel=1.0, margin_px=0, disparity_span_px=0)
    with pytest.raises(InputError, match="d_min must not exceed"):
        plan_tiles((10, 10), tile_px=4, margin_px=0, disparity_range=(5, 1))
    with pytest.raises(InputError, match="tile_px"):
        plan_tiles((10, 10), tile_px=0, margin_px=0, disparity_range=(0, 1))
