"""SIFT tie points and tracks on exact synthetic pairs of real lunar texture (moon.png).

Reference: the exact correspondences of ``test_match_synthetic`` (ray-surface intersection of
the rendered height field, then the core's ``project``); tolerances in pixels.
"""

from __future__ import annotations

import numpy as np
import pytest

from monostereo.errors import DataError, InputError
from monostereo.geometry.pose import Pose, project
from monostereo.match import Features, detect_features, match_features, match_tie_points, match_tracks
from test_match_synthetic import (
    HEIGHT,
    distorted_camera,
    flat,
    hills,
    make_camera,
    make_poses,
    render,
    surface_points,
    true_colrow2,
)


def _errors(tp, camera, p1, p2, height):
    return np.linalg.norm(tp.colrow2 - true_colrow2(tp.colrow1, camera, p1, p2, height), axis=1)


@pytest.mark.parametrize(
    "name, camera_fn, height",
    [("plane (homography)", make_camera, flat), ("hills", make_camera, hills), ("hills, distorted lens", distorted_camera, hills)],
)
def test_tie_points_on_moon_texture_are_subpixel_exact(name, camera_fn, height):
    """Median epipolar residual < 0.5 px and median error against the exact correspondence
    < 0.5 px (measured: 0.03-0.10 px and 0.07-0.19 px), with the filter from known poses."""
    cam = camera_fn()
    p1, p2 = make_poses(kappa2=0.02)
    tp = match_tie_points(render(cam, p1, height), render(cam, p2, height), camera=cam, pose1=p1, pose2=p2)
    assert tp.method == "poses" and len(tp) >= 30
    assert np.median(tp.epipolar_residual_px) < 0.5
    err = _errors(tp, cam, p1, p2, height)
    assert np.median(err) < 0.5, name
    assert np.all(tp.epipolar_residual_px <= 2.0)


def test_ransac_filter_without_poses_reports_inlier_fraction():
    """Without poses the USAC_MAGSAC fundamental matrix filters the matches; median error
    < 0.5 px and the inlier fraction is reported in (0, 1]."""
    cam = make_camera()
    p1, p2 = make_poses()
    tp = match_tie_points(render(cam, p1, hills), render(cam, p2, hills), camera=cam)
    assert tp.method == "ransac" and 0 < tp.inlier_fraction <= 1
    assert tp.fundamental.shape == (3, 3)
    assert np.median(_errors(tp, cam, p1, p2, hills)) < 0.5


def _swapped_descriptors():
    """Features of a pair where 30 % of the image-2 descriptors are swapped (wrong matches)."""
    cam = make_camera()
    p1, p2 = make_poses()
    f1 = detect_features(render(cam, p1, hills))
    f2 = detect_features(render(cam, p2, hills))
    rng = np.random.default_rng(0)
    k = len(f2)
    swap = rng.choice(k, size=2 * (int(0.3 * k) // 2), replace=False)
    desc = f2.descriptors.copy()
    a, b = swap[: len(swap) // 2], swap[len(swap) // 2 :]
    desc[a], desc[b] = f2.descriptors[b], f2.descriptors[a]
    return cam, p1, p2, f1, Features(f2.colrow, desc, f2.size, f2.shape), swap


@pytest.mark.parametrize("filter", ["poses", "ransac"])
def test_epipolar_filter_rejects_injected_outliers(filter):
    """Swapping 30 % of the image-2 descriptors injects wrong matches (median 35 px off their
    epipolar line). The filter from the known poses rejects every one more than 2 px off its
    true line, keeps >= 90 % of the correct ones, and nothing it keeps is more than 1.5 px
    from the truth. USAC_MAGSAC without poses rejects most (>= 60 %) but not all: on nearly
    planar terrain (relief 2 % of the range here) the fundamental matrix is close to
    degenerate (Hartley & Zisserman 2004, §11.9), so it can bend to fit some outliers."""
    cam, p1, p2, f1, bad, swap = _swapped_descriptors()
    raw = match_features(f1, bad, camera=cam, pose1=p1, pose2=p2, filter="none")
    err_raw = _errors(raw, cam, p1, p2, hills)
    injected = np.isin(raw.indices2, swap)
    assert injected.sum() >= 5  # outliers really are in the candidates
    assert np.median(err_raw[injected]) > 5.0
    with_poses = filter == "poses"
    tp = match_features(f1, bad, camera=cam, pose1=p1 if with_poses else None,
                        pose2=p2 if with_poses else None, filter=filter)
    kept = set(zip(tp.indices1.tolist(), tp.indices2.tolist()))
    off_line = injected & (raw.epipolar_residual_px > 2.0)
    rejected = [(i, j) not in kept for i, j in zip(raw.indices1[off_line], raw.indices2[off_line])]
    good = ~injected & (err_raw < 0.5)
    assert np.mean([(i, j) in kept for i, j in zip(raw.indices1[good], raw.indices2[good])]) >= 0.9
    assert tp.inlier_fraction < 0.9
    if with_poses:
        assert all(rejected)
        assert np.max(_errors(tp, cam, p1, p2, hills)) < 1.5
    else:
        assert np.mean(rejected) >= 0.6


def test_16_bit_and_float_images_give_the_same_tie_points():
    """The percentile stretch makes 8-bit, 16-bit and float versions of one pair equivalent:
    the same number of tie points within 25 % (8-bit rounding moves weak features), median
    error < 0.5 px."""
    cam = make_camera()
    p1, p2 = make_poses()
    i1, i2 = render(cam, p1, hills), render(cam, p2, hills)
    n = []
    for conv in (lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8),
                 lambda a: (np.clip(a, 0, 255) * 257).astype(np.uint16),
                 lambda a: (a / 255.0).astype(np.float64) * 1e-3 + 7.0):
        tp = match_tie_points(conv(i1), conv(i2), camera=cam, pose1=p1, pose2=p2)
        assert np.median(_errors(tp, cam, p1, p2, hills)) < 0.5
        n.append(len(tp))
    assert max(n) <= 1.25 * min(n)


def test_masks_restrict_the_features():
    """Features are detected only where the mask is True."""
    cam = make_camera()
    p1, _ = make_poses()
    mask = np.zeros((256, 256), bool)
    mask[:, :128] = True
    f = detect_features(render(cam, p1, hills), mask=mask)
    assert len(f) > 0 and np.all(f.colrow[:, 0] < 128.5)


def test_textureless_images_raise_data_error_with_counts():
    """A flat grey frame has no SIFT features: DataError naming the count and the fixes."""
    cam = make_camera()
    p1, p2 = make_poses()
    blank = np.full((256, 256), 120.0)
    with pytest.raises(DataError, match=r"image 1 has 0 SIFT features \(need >= 8\).*contrast_threshold"):
        match_tie_points(blank, render(cam, p2, hills), camera=cam, pose1=p1, pose2=p2)


def test_non_overlapping_frames_raise_data_error():
    """Frames of different ground (no overlap) leave too few matches: DataError with counts."""
    cam = make_camera()
    p1 = Pose.from_opk([-130.0, -130.0, HEIGHT], 0, 0, 0)
    p2 = Pose.from_opk([130.0, 130.0, HEIGHT], 0, 0, 0)
    with pytest.raises(DataError, match=r"only \d+ (of \d+ )?matches"):
        match_tie_points(render(cam, p1, hills), render(cam, p2, hills), camera=cam, pose1=p1, pose2=p2)


def test_bad_options_raise_input_error():
    cam = make_camera()
    img = np.zeros((256, 256))
    with pytest.raises(InputError, match="filter"):
        match_tie_points(img, img, camera=cam, filter="magic")
    with pytest.raises(InputError, match=r"image2 has shape \(100, 100\)"):
        match_tie_points(img, np.zeros((100, 100)), camera=cam)
    with pytest.raises(InputError, match="filter='poses' needs pose1 and pose2"):
        p1, p2 = make_poses()
        i1, i2 = render(cam, p1, hills), render(cam, p2, hills)
        match_tie_points(i1, i2, camera=cam, filter="poses")


def test_tracks_across_four_frames_follow_the_surface():
    """A strip of 4 frames (poses on an arc, looking at the scene centre, like a body turning
    under a fixed camera): every track observation agrees with the exact correspondence
    from its first frame to < 1.5 px, median < 0.3 px (measured 0.07 px median, 1.1 px
    max); tracks span up to all 4 frames."""
    cam = make_camera()
    poses = []
    for k in range(4):
        a = (k - 1.5) * 0.05  # rad
        poses.append(Pose.from_opk([HEIGHT * np.sin(a), 0.0, HEIGHT * np.cos(a)], 0.0, a, 0.0))
    images = [render(cam, p, hills) for p in poses]
    calls = []
    tr = match_tracks(images, camera=cam, poses=poses, max_gap=2, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (5, 5)
    assert tr.colrow.shape[0] == 4 and len(tr) >= 30
    assert tr.n_observations.max() == 4
    errs = []
    for t in range(len(tr)):
        obs = np.flatnonzero(np.all(np.isfinite(tr.colrow[:, t]), axis=1))
        first = obs[0]
        xyz = surface_points(tr.colrow[first, t][None], cam, poses[first], hills)
        for i in obs[1:]:
            true = cam.pixel_from_photo(project(xyz, poses[i], cam))
            errs.append(np.linalg.norm(true[0] - tr.colrow[i, t]))
    errs = np.array(errs)
    assert np.median(errs) < 0.3 and np.max(errs) < 1.5
    xy = tr.photo_xy(cam)
    assert np.array_equal(np.isnan(xy), np.isnan(tr.colrow))


def test_depth_gate_rejects_matches_sliding_along_the_epipolar_line():
    """Move 30 % of the matched image-2 features 25 px ALONG their epipolar line (a repeated
    crater): the epipolar test keeps them (Sampson distance unchanged, < 2 px), the depth
    gate (terrain depths from the poses) rejects every one and keeps the correct matches."""
    from monostereo.match import fundamental_from_poses

    cam = make_camera()
    p1, p2 = make_poses()
    f1 = detect_features(render(cam, p1, hills))
    f2 = detect_features(render(cam, p2, hills))
    raw = match_features(f1, f2, camera=cam, pose1=p1, pose2=p2, filter="poses")
    F = fundamental_from_poses(cam, p1, p2)
    rng = np.random.default_rng(1)
    moved = rng.choice(len(raw), size=len(raw) * 3 // 10, replace=False)
    colrow = f2.colrow.copy()
    for k in moved:
        line = F @ np.r_[raw.colrow1[k], 1.0]
        along = np.array([line[1], -line[0]]) / np.hypot(line[0], line[1])
        colrow[raw.indices2[k]] += 25.0 * along * np.sign(along[0])
    shifted = Features(colrow, f2.descriptors, f2.size, f2.shape)
    depths = (HEIGHT - 100.0, HEIGHT + 20.0)
    plain = match_features(f1, shifted, camera=cam, pose1=p1, pose2=p2)
    gated = match_features(f1, shifted, camera=cam, pose1=p1, pose2=p2, depth_range_m=depths)
    moved_pairs = {(raw.indices1[k], raw.indices2[k]) for k in moved}
    kept_plain = set(zip(plain.indices1.tolist(), plain.indices2.tolist()))
    kept_gated = set(zip(gated.indices1.tolist(), gated.indices2.tolist()))
    assert len(moved_pairs & kept_plain) >= 0.9 * len(moved_pairs)
    assert not moved_pairs & kept_gated
    assert len(kept_gated) >= 0.95 * (len(raw) - len(moved))
    with pytest.raises(InputError, match="depth_range_m needs pose1 and pose2"):
        match_features(f1, f2, camera=cam, filter="ransac", depth_range_m=depths)


def _reference_stretch(image, mask, percentiles):
    """The whole-array float64 stretch (the formula before the chunked, dtype-keeping version)."""
    a = np.asarray(image, dtype=float)
    ok = np.isfinite(a) if mask is None else (np.isfinite(a) & mask)
    v = a[ok]
    if v.size == 0:
        return np.zeros(a.shape, np.uint8), (0.0, 0.0)
    lo, hi = (float(x) for x in np.percentile(v, percentiles))
    out = np.zeros(a.shape, np.uint8)
    if not hi - lo > 1e-5 * max(abs(lo), abs(hi)):
        return out, (lo, hi)
    finite = np.isfinite(a)
    out[finite] = np.round(np.clip((a[finite] - lo) * (255.0 / (hi - lo)), 0, 255)).astype(np.uint8)
    return out, (lo, hi)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32, np.float64])
@pytest.mark.parametrize("masked", [False, True])
def test_normalize_in_chunks_equals_the_whole_array_stretch(dtype, masked, monkeypatch):
    """Chunked normalisation (a few rows at a time) and limits from the integer values themselves
    give the same bytes and limits as the float64 whole-array formula (reference: that formula,
    inline above), with NaN in float frames: bounded memory changes nothing."""
    import monostereo.match.tiepoints as tp

    monkeypatch.setattr(tp, "NORMALIZE_CHUNK_PX", 700)  # 7 rows of 97 columns per chunk
    rng = np.random.default_rng(11)
    a = rng.gamma(2.0, 900.0, size=(61, 97))
    a = np.clip(a, 0, 255).astype(dtype) if dtype == np.uint8 else a.astype(dtype)
    if np.issubdtype(dtype, np.floating):
        a[rng.random(a.shape) < 0.03] = np.nan
    mask = rng.random(a.shape) > 0.2 if masked else None
    ref, ref_lim = _reference_stretch(a, mask, (0.5, 99.5))
    assert tp.stretch_limits([a], None if mask is None else [mask]) == ref_lim
    np.testing.assert_array_equal(tp.normalize_to_uint8(a, mask=mask), ref)
