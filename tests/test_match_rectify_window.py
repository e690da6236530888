"""Rectification window by window (match.rectify.rectified_window, match.tiles.rectify_tile,
TileSearch.of_frames): the windows of a pair rectified in pieces are the whole-pair
rectification's, bit for bit, and so are the grey stretch limits of the whole rectified images.

Reference: the whole-pair rectification as the dense stage made it before it worked per tile
(the maps of the whole canvas, ``RectifiedPair._warp_maps``, and ``cv2.remap`` of the whole
frame: ``_whole_pair`` below, written out here as the independent implementation), and
``np.percentile`` of all the usable pixels at once (``stretch_limits``). Equality is exact
(``np.array_equal``): a window moves the maps by whole source pixels, which changes no bit of
the resampling, and the order statistics are found exactly.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo.errors import InputError
from monostereo.match.rectify import rectified_geometry, rectified_window
from monostereo.match.tiepoints import stretch_limits, stretch_limits_of_pieces
from monostereo.match.tiles import TileSearch, crop_pair, plan_tiles, rectify_tile
from test_match_synthetic import HEIGHT, HILLS_RANGE_M, distorted_camera, hills, make_poses, render

DEPTHS = (HEIGHT - HILLS_RANGE_M[1], HEIGHT - HILLS_RANGE_M[0])


def _whole_pair(geom, image, mask, which):
    """The whole rectified image and mask of frame ``which``, as the code before the windows made
    them: every canvas pixel's map, then one remap of the whole (float32) frame."""
    h, w = image.shape
    img = np.asarray(image).astype(np.float32)
    ok = np.isfinite(img) & (True if mask is None else np.asarray(mask, bool))
    mx, my = geom._warp_maps(which)
    inside = (mx >= 1) & (mx <= w - 2) & (my >= 1) & (my <= h - 2)
    clean = np.where(ok, img, 0).astype(np.float32)
    ok = cv2.erode(ok.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)
    warped = cv2.remap(clean, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    usable = cv2.remap(ok.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    m = inside & (usable > 0.999)
    return np.where(m, warped, 0).astype(np.float32), m


@pytest.fixture(scope="module")
def scene():
    """A distorted camera, a rotated and tilted second frame over hills; 16-bit frames with
    NaN-free integer values, a mask with holes on frame 1 and non-finite pixels on frame 2."""
    cam = distorted_camera()
    p1, p2 = make_poses(kappa2=0.05, omega2=0.01)
    i1 = np.round(render(cam, p1, hills) * 4000).astype(np.uint16)
    i2 = render(cam, p2, hills).astype(np.float64) * 4000
    i2[100:104, 30:200] = np.nan
    i2[40, 40] = np.inf
    m1 = np.ones(i1.shape, bool)
    m1[60:90, 120:150] = False
    geom = rectified_geometry(camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    whole = [_whole_pair(geom, i1, m1, 1), _whole_pair(geom, i2, None, 2)]
    return geom, (i1, i2), (m1, None), whole


def test_windows_are_the_whole_rectification_bit_for_bit(scene):
    geom, images, masks, whole = scene
    H, W = geom.shape
    assert whole[0][1].mean() > 0.7 and whole[1][1].mean() > 0.7  # the footprints are most of the canvas
    windows = [(None, None), ((0, H), (0, W)), ((0, 1), (0, W)), ((H - 1, H), (W - 1, W)), ((17, 90), (3, 61)),
               ((120, H), (150, W)), ((5, 6), (200, 201))]
    rng = np.random.default_rng(5)
    for _ in range(12):
        r0, c0 = int(rng.integers(0, H - 1)), int(rng.integers(0, W - 1))
        windows.append(((r0, int(rng.integers(r0 + 1, H + 1))), (c0, int(rng.integers(c0 + 1, W + 1)))))
    for rows, cols in windows:
        rs = slice(*(rows or (0, H)))
        cs = slice(*(cols or (0, W)))
        for which in (1, 2):
            img, m = rectified_window(geom, images[which - 1], which=which, rows=rows, cols=cols, mask=masks[which - 1])
            assert img.dtype == np.float32 and m.dtype == bool
            assert np.array_equal(img, whole[which - 1][0][rs, cs]), (rows, cols, which)
            assert np.array_equal(m, whole[which - 1][1][rs, cs]), (rows, cols, which)


def test_tiles_rectified_alone_are_the_crops_of_the_whole_pair(scene):
    geom, images, masks, whole = scene
    lo, num = geom.min_disparity, geom.num_disparities
    tiles = plan_tiles(geom.shape, tile_px=70, margin_px=24, disparity_range=(lo, lo + num - 1))
    assert len(tiles) >= 9
    for t in tiles:
        a, b, ma, mb = rectify_tile(geom, images[0], images[1], t, mask1=masks[0], mask2=masks[1])
        ref_a, ref_b = crop_pair(whole[0][0], whole[1][0], t)
        ref_ma, ref_mb = crop_pair(whole[0][1], whole[1][1], t)
        assert np.array_equal(a, ref_a) and np.array_equal(b, ref_b)
        assert np.array_equal(ma, ref_ma) and np.array_equal(mb, ref_mb)


def test_the_stretch_of_the_strips_is_the_whole_images_stretch(scene):
    """TileSearch.of_frames (the stretch over strips of rows, made twice) gives the search of the
    whole rectified pair (TileSearch.of_pair): the same limits to the last bit, the same range."""
    import dataclasses

    geom, images, masks, whole = scene
    rp = dataclasses.replace(geom, image1=whole[0][0], image2=whole[1][0], mask1=whole[0][1], mask2=whole[1][1])
    ref = TileSearch.of_pair(rp, step_px=2)
    for strip in (1, 999, 10 ** 6):  # a row at a time, a few rows, all at once
        got = TileSearch.of_frames(geom, images[0], images[1], mask1=masks[0], mask2=masks[1], step_px=2, strip_px=strip)
        assert got.limits == ref.limits
        assert (got.shape, got.min_disparity, got.num_disparities, got.mid_disparity) == (
            ref.shape, ref.min_disparity, ref.num_disparities, ref.mid_disparity)
    lo, hi = ref.limits[0]
    assert hi > lo  # a real stretch, not a flat image's


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 3000), kind=st.sampled_from(["normal", "few", "uniform", "special"]),
       lo_p=st.floats(0, 50), hi_p=st.floats(50.001, 100), pieces=st.integers(1, 7), seed=st.integers(0, 2 ** 16))
def test_stretch_limits_of_pieces_is_np_percentile_exactly(n, kind, lo_p, hi_p, pieces, seed):
    """Against ``np.percentile`` (via ``stretch_limits``) of all the values at once: ties, a few
    distinct values, negative and signed zeros, NaN and inf masked out."""
    rng = np.random.default_rng(seed)
    a = {"normal": lambda: rng.normal(size=n) * 100, "few": lambda: rng.integers(-2, 3, n).astype(float),
         "uniform": lambda: rng.random(n) * 255,
         "special": lambda: np.concatenate([rng.normal(size=n), [np.nan, np.inf, -np.inf, -0.0, 0.0]])}[kind]()
    a = a.astype(np.float32)
    m = rng.random(a.shape) > 0.2
    ref = stretch_limits([a], [m], percentiles=(lo_p, hi_p))
    got = stretch_limits_of_pieces(lambda: ((a[k::pieces], m[k::pieces]) for k in range(pieces)),
                                   percentiles=(lo_p, hi_p))
    assert got == ref


def test_window_and_pieces_refuse_bad_input(scene):
    geom, images, _, _ = scene
    H, W = geom.shape
    with pytest.raises(InputError, match="rows"):
        rectified_window(geom, images[0], which=1, rows=(5, 5))
    with pytest.raises(InputError, match="cols"):
        rectified_window(geom, images[0], which=1, cols=(0, W + 1))
    with pytest.raises(InputError, match="which"):
        rectified_window(geom, images[0], which=3)
    with pytest.raises(InputError, match="image1 has shape"):
        rectified_window(geom, images[0][:-1], which=1)
    with pytest.raises(InputError, match="float32"):
        stretch_limits_of_pieces(lambda: [(np.zeros(3), None)])
    assert stretch_limits_of_pieces(lambda: [(np.zeros(3, np.float32), np.zeros(3, bool))]) == (0.0, 0.0)
