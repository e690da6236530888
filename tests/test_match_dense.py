"""Rectification from known poses and dense matching (StereoSGBM), on exact synthetic pairs.

Reference: the exact correspondences of ``test_match_synthetic`` (real lunar texture on a
height field, rendered per pixel); tolerances in pixels.
"""

from __future__ import annotations

import numpy as np
import pytest

from monostereo.errors import DataError, DegenerateGeometryError, InputError
from monostereo.geometry.pose import Pose
from monostereo.match import dense_match, dense_points, depth_range_of_points, rectify_pair
from test_match_synthetic import (
    HEIGHT,
    HILLS_RANGE_M,
    distorted_camera,
    flat,
    hills,
    make_camera,
    make_poses,
    pixel_grid,
    render,
    surface_points,
    true_colrow2,
)

#: Depth range of the hills in front of the nadir camera 1 (m).
DEPTHS = (HEIGHT - HILLS_RANGE_M[1], HEIGHT - HILLS_RANGE_M[0])


def _pair(camera_fn=make_camera, height=hills, **pose_kw):
    cam = camera_fn()
    p1, p2 = make_poses(**pose_kw)
    return cam, p1, p2, render(cam, p1, height), render(cam, p2, height)


def _truth_in_both(cam, p1, p2, height, step=7):
    c1 = pixel_grid(cam)[::step]
    c2 = true_colrow2(c1, cam, p1, p2, height)
    ok = np.all((c2 >= 0) & (c2 <= np.array(cam.image_size) - 1), axis=1)
    return c1[ok], c2[ok]


@pytest.mark.parametrize("camera_fn", [make_camera, distorted_camera])
def test_rectification_row_aligns_true_correspondences(camera_fn):
    """Fusiello et al. (2000) rectification from the known poses: true correspondences (with
    lens distortion, rotated and tilted second frame) share a row to < 0.1 px (measured
    < 1e-12 px), and rectified -> original is the inverse of original -> rectified."""
    cam, p1, p2, i1, i2 = _pair(camera_fn, kappa2=0.05, omega2=0.01)
    rp = rectify_pair(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    c1, c2 = _truth_in_both(cam, p1, p2, hills)
    r1, r2 = rp.rectified_from_original(c1, 1), rp.rectified_from_original(c2, 2)
    assert np.max(np.abs(r1[:, 1] - r2[:, 1])) < 0.1
    np.testing.assert_allclose(rp.original_from_rectified(r1, 1), c1, atol=1e-6)
    np.testing.assert_allclose(rp.original_from_rectified(r2, 2), c2, atol=1e-6)
    assert rp.mask1.mean() > 0.8 and rp.mask2.mean() > 0.8
    assert rp.image1.dtype == np.float32 and rp.shape == rp.image2.shape


def test_derived_disparity_range_contains_all_true_disparities():
    """The SGBM range from the depth range (near/far projected through the rectified pair)
    contains every true disparity of the scene, and is not a blind 0..N: it is a few
    multiples of 16 wide around the true values."""
    cam, p1, p2, i1, i2 = _pair(kappa2=0.03)
    rp = rectify_pair(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    c1, c2 = _truth_in_both(cam, p1, p2, hills, step=3)
    d = rp.rectified_from_original(c1, 1)[:, 0] - rp.rectified_from_original(c2, 2)[:, 0]
    assert rp.disparity_bounds[0] <= d.min() and d.max() <= rp.disparity_bounds[1]
    assert rp.min_disparity <= d.min() and d.max() < rp.min_disparity + rp.num_disparities
    assert rp.num_disparities % 16 == 0 and rp.num_disparities <= 48
    # a point at depth z (rectified) has disparity offset + s f B / z
    xyz = surface_points(c1[:1], cam, p1, hills)
    z = -rp.pose1.camera_from_object(xyz)[0, 2]
    assert abs(rp.disparity_from_depth(z) - d[0]) < 1e-6


@pytest.mark.parametrize(
    "name, camera_fn, height, pose_kw",
    [
        ("plane", make_camera, flat, {}),
        ("hills", make_camera, hills, {"kappa2": 0.03}),
        ("hills, distorted lens", distorted_camera, hills, {"kappa2": 0.03, "omega2": 0.005}),
    ],
)
def test_dense_matches_map_back_to_true_correspondences(name, camera_fn, height, pose_kw):
    """Dense SGBM matches mapped back to the ORIGINAL images: median error against the exact
    correspondence < 0.3 px (measured 0.020-0.023 px with the default Lucas-Kanade
    refinement), 95th percentile < 0.6 px, and > 90 % of the textured overlap is valid
    (measured 99 %)."""
    cam, p1, p2, i1, i2 = _pair(camera_fn, height, **pose_kw)
    dm = dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    err = np.linalg.norm(dm.colrow2 - true_colrow2(dm.colrow1, cam, p1, p2, height), axis=1)
    assert np.median(err) < 0.3, name
    assert np.percentile(err, 95) < 0.6, name
    # textured overlap by the truth: rectified pixels of image 1 whose true match is in image 2
    rp = dm.rectified
    rows, cols = np.nonzero(rp.mask1)
    rect = np.column_stack([cols, rows]).astype(float)
    c2 = true_colrow2(rp.original_from_rectified(rect, 1), cam, p1, p2, height)
    margin = 4
    inside = np.all((c2 >= margin) & (c2 <= np.array(cam.image_size) - 1 - margin), axis=1)
    inside &= (cols >= margin) & (cols < rp.shape[1] - margin)
    inside &= (rows >= margin) & (rows < rp.shape[0] - margin)
    assert dm.valid[rows[inside], cols[inside]].mean() > 0.9, name
    assert dm.fraction_valid > 0.9
    assert np.isnan(dm.disparity[~dm.valid]).all() and np.isfinite(dm.disparity[dm.valid]).all()


@pytest.mark.parametrize("subpixel", ["sgbm", "parabola"])
def test_other_subpixel_modes_are_also_subpixel(subpixel):
    """SGBM's own 1/16 px (pixel-locked: bias up to 0.15 px, measured median 0.11 px) and
    the ZNCC parabola (measured 0.04 px) both give median error < 0.3 px."""
    cam, p1, p2, i1, i2 = _pair()
    dm = dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS, subpixel=subpixel)
    err = np.linalg.norm(dm.colrow2 - true_colrow2(dm.colrow1, cam, p1, p2, hills), axis=1)
    assert np.median(err) < 0.3


def test_second_frame_behind_the_first_gives_negative_disparities():
    """Frame 2 at -X (the base against the cameras' x axes): the rectified x is S2 -> S1
    turned back (sign -1) so the images are not upside down; matches are still exact."""
    cam = make_camera()
    p1 = Pose.from_opk([0.0, 0.0, HEIGHT], 0.0, 0.0, 0.0)
    p2 = Pose.from_opk([-600.0, 0.0, HEIGHT], 0.0, -float(np.arctan2(600.0, HEIGHT)), 0.0)
    i1, i2 = render(cam, p1, hills), render(cam, p2, hills)
    dm = dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    assert dm.rectified.sign == -1
    assert dm.rectified.R_object_from_rect[0, 0] > 0.99  # rectified x still along +X
    err = np.linalg.norm(dm.colrow2 - true_colrow2(dm.colrow1, cam, p1, p2, hills), axis=1)
    assert np.median(err) < 0.3 and dm.fraction_valid > 0.9


def test_too_large_disparity_range_raises_data_error_naming_memory():
    """A depth range from 100 m to 100 km asks for thousands of disparities: DataError naming
    the range and the memory; a small max_memory_bytes also refuses a sane range."""
    cam, p1, p2, i1, i2 = _pair()
    with pytest.raises(DataError, match=r"disparity search range \[-?\d+, -?\d+\) px .* MiB"):
        dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=(100.0, 1e5))
    with pytest.raises(DataError, match="max_memory_bytes"):
        dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS, max_memory_bytes=10_000)


def test_textureless_pair_raises_data_error():
    """Flat grey frames have nothing to match: DataError."""
    cam, p1, p2, _, _ = _pair()
    blank = np.full((256, 256), 90.0, np.float32)
    with pytest.raises(DataError, match="no texture"):
        dense_match(blank, blank, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)


def test_forward_motion_and_bad_inputs_are_refused():
    """Epipole inside the frame (base along the view): DegenerateGeometryError; a reversed
    depth range: InputError naming it."""
    cam, p1, _, i1, _ = _pair()
    p_fwd = Pose.from_opk([0.0, 0.0, HEIGHT - 500.0], 0.0, 0.0, 0.0)
    with pytest.raises(DegenerateGeometryError, match="epipole"):
        rectify_pair(i1, i1, camera=cam, pose1=p1, pose2=p_fwd, depth_range_m=DEPTHS)
    with pytest.raises(InputError, match="depth_range_m"):
        rectify_pair(i1, i1, camera=cam, pose1=p1, pose2=make_poses()[1], depth_range_m=(5000.0, 4000.0))


def test_dense_points_recover_the_height_field():
    """dense_points intersects the matches with the core (rigorous model): the heights of
    the points agree with the true surface to a median of 1 m (0.3 px of disparity is
    about 1.8 m at this base-to-height ratio 0.15)."""
    cam, p1, p2, i1, i2 = _pair()
    inter, dm = dense_points(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS, step=5)
    assert len(dm) == inter.xyz.shape[0]
    ok = inter.flags == 0
    assert ok.mean() > 0.99
    xyz = inter.xyz[ok]
    dz = xyz[:, 2] - hills(xyz[:, 0], xyz[:, 1])
    assert np.median(np.abs(dz)) < 1.0


def test_depth_range_of_points_brackets_the_terrain_box():
    """The depth range of the corners of the terrain box contains the depth of every
    surface point seen by frame 1."""
    cam, p1, _, _, _ = _pair()
    lo, hi = HILLS_RANGE_M
    box = np.array([[x, y, z] for x in (-200, 200) for y in (-200, 200) for z in (lo, hi)], float)
    near, far = depth_range_of_points(box, p1)
    xyz = surface_points(pixel_grid(cam)[::11], cam, p1, hills)
    d = -p1.camera_from_object(xyz)[:, 2]
    assert near < d.min() and d.max() < far


def test_depth_range_from_tie_points_brackets_the_terrain_they_see():
    """Exact correspondences on the hills (the synthetic scene's analytic truth) as tie points:
    the range holds the depth of every surface point they see (with depth_range_of_points'
    2 % margin), widened by a quarter of its span on each side; fewer than 8 clean points is a DataError naming options.height_range_m."""
    from monostereo.match.rectify import depth_range_from_tie_points

    cam, p1, p2, _, _ = _pair()
    c1, c2 = _truth_in_both(cam, p1, p2, hills, step=97)
    near, far = depth_range_from_tie_points(c1, c2, cam, [p1, p2])
    d = -p1.camera_from_object(surface_points(c1, cam, p1, hills))[:, 2]
    n0, f0 = d.min() - 0.02 * (d.max() - d.min()), d.max() + 0.02 * (d.max() - d.min())  # depth_range_of_points' margin
    span = f0 - n0
    assert near == pytest.approx(n0 - 0.25 * span, abs=0.05) and far == pytest.approx(f0 + 0.25 * span, abs=0.05)
    with pytest.raises(DataError, match="options.height_range_m"):
        depth_range_from_tie_points(c1[:5], c2[:5], cam, [p1, p2])


def test_large_disparity_offset_is_handled_by_the_principal_point_shift():
    """Two nadir frames 135 m apart (no convergence): the disparities are about 150 px, far
    from 0. The rectified principal point of frame 2 is shifted by a whole number of pixels
    (cx1 - cx2 = -151, the disparity of a point at infinity) so the SGBM search stays
    <= 32 wide around zero, and the matches are still exact to < 0.3 px (median) on the
    40 % overlap."""
    cam = make_camera()
    p1 = Pose.from_opk([0.0, 0.0, HEIGHT], 0.0, 0.0, 0.0)
    p2 = Pose.from_opk([135.0, 0.0, HEIGHT], 0.0, 0.0, 0.0)
    i1, i2 = render(cam, p1, hills), render(cam, p2, hills)
    dm = dense_match(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    rp = dm.rectified
    assert 140 < 0.5 * sum(rp.disparity_bounds) - rp.disparity_offset_px < 165  # f B / Z
    assert rp.num_disparities <= 32
    err = np.linalg.norm(dm.colrow2 - true_colrow2(dm.colrow1, cam, p1, p2, hills), axis=1)
    assert np.median(err) < 0.3 and len(dm) > 0.3 * 256 * 256


def _read_phases(rp) -> list[tuple[float, float]]:
    """Circular mean (px in [-0.5, 0.5)) and coherence of where each frame is read, cols and rows."""
    out = []
    for which in (1, 2):
        mx, my = rp._warp_maps(which)
        ok = mx > -1e5
        for m in (mx[ok], my[ok]):
            z = np.mean(np.exp(2j * np.pi * m.astype(float)))
            out.append((float(np.angle(z) / (2 * np.pi)), float(abs(z))))
    return out


def test_both_frames_are_read_at_whole_pixels_where_the_map_is_a_translation():
    """A pair whose rectification is nearly a translation (equal attitudes: an inertial pair)
    reads every pixel of a frame at nearly one sub-pixel phase, so the cubic kernel's phase
    bias (Schreier, Braasch & Sutton 2000) would not average out. With ``align_phase`` (the
    default) the columns of both frames and the rows of frame 1 are read at whole pixels
    (circular mean of the warp maps within 0.02 px of 0), so the rectified frame is nearly the
    original; without it at the frame edges' arbitrary phase. The bias this removes is measured
    by ``benchmarks/calibration.py`` (inertial 300 km scenes: Mars +160 -> +66 m, Earth +104 -> -2 m)."""
    cam = make_camera(size=(192, 160))
    p1 = Pose.from_opk([0.0, 0.0, HEIGHT], 0.0, 0.0, 0.0)
    p2 = Pose.from_opk([0.03 * HEIGHT + 0.37, 0.3, HEIGHT], 0.0, 0.0, 0.0)
    i1, i2 = render(cam, p1, flat), render(cam, p2, flat)
    rng = (HEIGHT - 20.0, HEIGHT + 20.0)
    aligned = rectify_pair(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=rng)
    (c1, k1), (r1, _), (c2, k2), _ = _read_phases(aligned)
    assert k1 > 0.7 and k2 > 0.7  # a near-translation: nearly one phase per frame
    for phase in (c1, r1, c2):
        assert abs(phase) < 0.02
    plain = rectify_pair(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=rng, align_phase=False)
    assert abs(_read_phases(plain)[0][0]) > 0.05  # this pair's frame edge is elsewhere
    # the grids moved by less than a pixel and the canvas grew by one: the frames' footprints are
    # kept (to the few border pixels whose interpolation window now falls across the frame edge)
    assert aligned.mask1.sum() >= 0.995 * plain.mask1.sum() and aligned.mask2.sum() >= 0.995 * plain.mask2.sum()
    c1t, c2t = _truth_in_both(cam, p1, p2, flat)
    a1, a2 = aligned.rectified_from_original(c1t, 1), aligned.rectified_from_original(c2t, 2)
    assert np.max(np.abs(a1[:, 1] - a2[:, 1])) < 0.1


def test_row_spline_sampling_matches_scipy_map_coordinates():
    """The sub-pixel refinement's row sampler (prefilter + cubic B-spline, numba) against
    ``scipy.ndimage.map_coordinates(order=3, mode="mirror")`` on the same rows: equal to 1e-3 DN
    (float32) at interior columns, and exact at whole columns (an interpolating spline)."""
    import scipy.ndimage

    from monostereo.match.dense import _row_spline, _sample_rows

    rng = np.random.default_rng(3)
    img = rng.uniform(0, 255, (7, 40)).astype(np.float32)
    cols = np.broadcast_to(np.linspace(2.0, 36.0, 40, dtype=np.float32), (7, 40)) + rng.uniform(-0.5, 0.5, (7, 40)).astype(np.float32)
    ours = _sample_rows(_row_spline(img), cols)
    ref_rows = np.array([scipy.ndimage.map_coordinates(img[r].astype(float), [cols[r].astype(float)], order=3, mode="mirror")
                         for r in range(7)])
    np.testing.assert_allclose(ours, ref_rows, atol=1e-3)
    whole = np.broadcast_to(np.arange(40, dtype=np.float32), (7, 40))
    np.testing.assert_allclose(_sample_rows(_row_spline(img), whole), img, atol=1e-3)


def _edge_pair(seed=3, d0=12.35):
    """A rectified pair with a known constant disparity ``d0`` (the right image is the left
    texture shifted by a quintic spline, ``scipy.ndimage.map_coordinates``), footprints that
    end across the rows (the left at column 200, its forward edge; the right from column 40,
    its backward edge), the right frame at 1.8 x the contrast and a dark strip that only the
    left frame sees, so that each frame's own 8-bit stretch has a different gain."""
    import scipy.ndimage as ndi

    h, w = 120, 260
    rng = np.random.default_rng(seed)
    tex = ndi.gaussian_filter(rng.normal(size=(h, w + 64)), 1.5) + 0.5 * ndi.gaussian_filter(rng.normal(size=(h, w + 64)), 5)
    rr, cc = np.meshgrid(np.arange(h, dtype=float), np.arange(w) + 32 + d0, indexing="ij")
    left = 100.0 + 20.0 * tex[:, 32:32 + w]
    right = 60.0 + 36.0 * ndi.map_coordinates(tex, [rr, cc], order=5, mode="nearest")
    left[:, :20] -= 30.0
    ml = np.zeros((h, w), bool)
    ml[:, :200] = True
    mr = np.zeros((h, w), bool)
    mr[:, 40:] = True
    return left, right, ml, mr, d0


@pytest.mark.parametrize("matcher", ["sgbm", "mgm"])
def test_subpixel_refinement_is_unbiased_at_footprint_edges_and_across_gains(matcher):
    """The matches within 8 px of a footprint edge (either frame's) are as unbiased as those
    inside: the refinement reads only the usable pixels of a clipped window and matches the
    two frames' contrast per window. Before (commit aa76070): -0.044 px at the left frame's
    forward edge, -0.092 px at the right frame's backward edge, -0.039 px inside (SGBM)."""
    from monostereo.match.dense import match_rectified_pair

    left, right, ml, mr, d0 = _edge_pair()
    res = match_rectified_pair(left, right, min_disparity=-4, num_disparities=32, mask_left=ml, mask_right=mr,
                               matcher=matcher, warn=False)
    err = res.disparity - d0
    h, w = err.shape
    c = np.broadcast_to(np.arange(w), (h, w))
    rows = (np.arange(h)[:, None] > 8) & (np.arange(h)[:, None] < h - 8)
    for name, sel in (("forward edge of the left frame", rows & (c >= 192) & (c < 200)),
                      ("backward edge of the right frame", rows & (c - d0 >= 40) & (c - d0 < 48)),
                      ("inside", rows & (c > 80) & (c < 160))):
        e = err[sel]
        assert np.isfinite(e).sum() > 0.8 * sel.sum() * (0.75 if "edge" in name else 1.0), name
        assert abs(np.nanmedian(e)) < 0.015, f"{name}: median error {np.nanmedian(e):+.3f} px"


def test_refinement_support_excludes_what_a_window_cannot_see():
    """A pixel is usable for the refinement only inside its footprint (with the gradient's
    3 x 3 stencil), with its right pixel 2 px inside the right footprint, and not next to a hole."""
    from monostereo.match.dense import refinement_support

    h, w = 20, 40
    d = np.full((h, w), 5.0, np.float32)
    d[10, 20] = np.nan  # a hole
    ml = np.ones((h, w), bool)
    ml[:, 30:] = False
    mr = np.ones((h, w), bool)
    mr[:, :10] = False  # right pixel col - 5 >= 10 -> usable from left col 15 (+2 px spare, +1 px stencil)
    v = refinement_support(d, ml, mr)
    assert v[10, 19] == 0 and v[10, 21] == 0 and v[9, 20] == 0  # the hole's 3 x 3 neighbourhood
    assert v[5, 27] == 1 and v[5, 28] == 0                      # left footprint: 2 px short of its edge
    assert v[5, 17] == 0 and v[5, 18] == 1                      # right footprint: col - d = 13 is the first


@pytest.mark.parametrize("method", ["lk", "parabola"])
def test_refinement_rejects_a_whole_pixel_winner_it_does_not_converge_to(method):
    """A block of the matcher's disparities 2 px off the true shift (a false winner) is
    rejected (NaN) by the sub-pixel refinement with ``reject`` (the reconstruction's dense
    stage), which converges away from it by more than MAX_REFINE_CHANGE_PX; the true winner's
    pixels around it are refined to the shift. Before this rule the false winner's whole-pixel
    value was kept (SGBM: 4.0 % of the matches of the
    Mars inertial 80 km calibration scene off by more than 1 px; docs/calibration.md)."""
    from monostereo.match.dense import _refine

    left, right, _, _, d0 = _edge_pair()
    d = np.full(left.shape, float(np.round(d0)), np.float32)
    d[50:70, 100:130] = np.round(d0) + 2.0  # the false winner: a plateau 2 px off (its windows are continuous)
    out = _refine(left.astype(np.float32), right.astype(np.float32), d, 9, method, reject=True)
    inner = out[56:64, 108:122]
    assert np.isnan(inner).mean() > 0.9, f"{np.isfinite(inner).sum()} of {inner.size} false matches kept"
    good = out[10:40, 60:180]
    assert np.isfinite(good).mean() > 0.99
    assert abs(np.nanmedian(good) - d0) < 0.02
    # without ``reject`` (the library's default: scenes with depth edges) the whole-pixel value stays
    kept = _refine(left.astype(np.float32), right.astype(np.float32), d, 9, method)[56:64, 108:122]
    assert np.isfinite(kept).all() and np.all(kept == np.round(d0) + 2.0)
