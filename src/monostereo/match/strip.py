"""The strip's layout and tie tracks: which frames overlap, tracks across them, epipolar track check.

A strip of n frames (in time order) overlaps along the orbit: frame i sees the ground of its
neighbours i +- 1, often i +- 2 and more. :func:`strip_layout` finds the overlapping pairs
from the footprints the poses imply (the frames' pixel grids cast onto a reference sphere),
splits the strip at gaps into sub-strips and names a frame that overlaps nothing.
:func:`match_strip` matches every overlapping pair (not only consecutive frames) with SIFT,
filtered by USAC_MAGSAC (the a-priori poses may be a degree off for a blunder frame, so the
pairwise filter is data-driven), and links the matches into tracks across the strip
(:func:`monostereo.match.tracks.match_tracks`). :func:`epipolar_outlier_tracks` then removes
the tracks that contradict the epipolar geometry of the (adjusted) poses.

Convention: poses R_object_from_camera, camera looking along -Z; pixels (col, row), row down;
the reference sphere is given in the object frame of the poses (centre, radius in m).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from monostereo.errors import DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, as_pose_list, project
from monostereo.match.epipolar import fundamental_from_poses, sampson_distance, undistort_pixels
from monostereo.match.tracks import Tracks, _UnionFind, match_tracks

__all__ = ["StripLayout", "frame_components", "ground_points", "footprint_outline", "overlap_matrix", "strip_layout",
           "match_strip", "match_substrips", "epipolar_outlier_tracks"]


def ground_points(colrow, pose: Pose, camera: Camera, *, centre, radius: float) -> np.ndarray:
    """Where the rays of pixels (N, 2) meet the sphere (object frame, m); NaN rows where they miss.

    Convention: the nearer intersection in front of the camera.
    """
    d = camera.ray_from_photo(camera.photo_from_pixel(np.asarray(colrow, float))) @ pose.rotation.T
    s = pose.position - np.asarray(centre, float)
    b = d @ s
    c = s @ s - radius * radius
    disc = b * b - c
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    ok = (disc >= 0) & (t > 0)
    out = np.full((len(d), 3), np.nan)
    out[ok] = pose.position + t[ok, None] * d[ok]
    return out


def _pixel_grid(camera: Camera, n: int) -> np.ndarray:
    w, h = camera.image_size
    cols, rows = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    return np.stack([cols.ravel(), rows.ravel()], -1)


def footprint_outline(pose: Pose, camera: Camera, *, centre, radius: float, n: int = 16) -> np.ndarray:
    """The frame's border cast onto the sphere: (4 n, 3) object points, in order around the frame."""
    w, h = camera.image_size
    t = np.linspace(0, 1, n, endpoint=False)
    border = np.concatenate([
        np.stack([t * (w - 1), np.zeros(n)], -1), np.stack([np.full(n, w - 1.0), t * (h - 1)], -1),
        np.stack([(1 - t) * (w - 1), np.full(n, h - 1.0)], -1), np.stack([np.zeros(n), (1 - t) * (h - 1)], -1),
    ])
    return ground_points(border, pose, camera, centre=centre, radius=radius)


def overlap_matrix(poses, camera: Camera, *, centre, radius: float, n: int = 24) -> np.ndarray:
    """Share of frame i's ground (an n x n pixel grid cast on the sphere) that frame j sees, (F, F).

    Convention: entry [i, j] for the ground of frame i; the diagonal is 1 (0 for a frame that
    misses the sphere).
    """
    poses = as_pose_list(poses)
    w, h = camera.image_size
    grid = _pixel_grid(camera, n)
    F = len(poses)
    out = np.zeros((F, F))
    for i, p in enumerate(poses):
        g = ground_points(grid, p, camera, centre=centre, radius=radius)
        ok = np.all(np.isfinite(g), axis=1)
        if not ok.any():
            continue
        g = g[ok]
        for j, q in enumerate(poses):
            if j == i:
                out[i, j] = 1.0
                continue
            front = (g - q.position) @ q.rotation[:, 2] < 0
            cr = camera.pixel_from_photo(project(g, q, camera))
            inside = front & (cr[:, 0] >= -0.5) & (cr[:, 0] <= w - 0.5) & (cr[:, 1] >= -0.5) & (cr[:, 1] <= h - 0.5)
            out[i, j] = float(inside.sum()) / (n * n)
    return out


@dataclass(frozen=True)
class StripLayout:
    """Which frames overlap.

    Attributes
    ----------
    names : list of str
    overlap : (F, F) array
        :func:`overlap_matrix`.
    pairs : list of (i, j)
        Overlapping pairs, i < j (overlap >= ``min_overlap`` both ways), in order.
    substrips : list of list of int
        Frames joined by overlaps; more than one means the strip has gaps.
    gaps : list of (i, i + 1)
        Consecutive frames with no pair across them.
    """

    names: list
    overlap: np.ndarray
    pairs: list
    substrips: list
    gaps: list = field(default_factory=list)

    def consecutive(self) -> list:
        """The pairs (i, i + 1)."""
        return [p for p in self.pairs if p[1] == p[0] + 1]


def strip_layout(poses, camera: Camera, *, names=None, centre, radius: float, min_overlap: float = 0.15,
                 max_span: int | None = None, n: int = 24) -> StripLayout:
    """The overlapping pairs of a strip, its sub-strips and gaps.

    Parameters
    ----------
    poses : sequence of Pose
        A-priori poses in time order.
    camera : Camera
    names : list of str, optional
    centre, radius
        The reference sphere (object frame, m): the planet's centre and its radius plus a
        mean terrain height.
    min_overlap : float
        A pair overlaps when each frame sees at least this share of the other's ground.
    max_span : int, optional
        Pairs at most this many frames apart (default: every overlapping pair).
    n : int
        Pixel grid for the overlap (n x n).

    Raises
    ------
    InputError
        Fewer than two frames.
    DataError
        A frame that overlaps no other (named, with the fix).
    """
    poses = as_pose_list(poses)
    F = len(poses)
    names = [f"frame_{k + 1}" for k in range(F)] if names is None else list(names)
    if F < 2:
        raise InputError(f"a strip needs at least 2 frames, got {F}: add the overlapping frames to the job")
    ov = overlap_matrix(poses, camera, centre=centre, radius=radius, n=n)
    both = np.minimum(ov, ov.T)
    pairs = [(i, j) for i in range(F) for j in range(i + 1, F)
             if both[i, j] >= min_overlap and (max_span is None or j - i <= max_span)]
    seen = np.zeros(F, bool)
    for i, j in pairs:
        seen[i] = seen[j] = True
    lonely = [names[k] for k in np.flatnonzero(~seen)]
    if lonely:
        k = int(np.flatnonzero(~seen)[0])
        best = float(np.max(np.delete(both[k], k)))
        raise DataError(
            f"frame {lonely[0]!r} overlaps no other frame (its best overlap is {100 * best:.0f} %, need "
            f"{100 * min_overlap:.0f} %)" + (f"; so do {lonely[1:]}" if len(lonely) > 1 else "")
            + ": remove it from the job, check its time and attitude, or add the frames that cover the ground between"
        )
    subs = frame_components(pairs, F)  # sub-strips: connected components over the pairs
    gaps = [(k, k + 1) for k in range(F - 1) if not any(i <= k < j for i, j in pairs)]
    return StripLayout(names, ov, pairs, subs, gaps)


def frame_components(edges, n_frames: int) -> list[list[int]]:
    """The connected components of frames ``0 .. n_frames - 1`` joined by ``edges`` (pairs of
    frame indices): each component's frames ascending, the components by their first frame.

    >>> frame_components([(0, 1), (3, 4), (1, 2)], 6)
    [[0, 1, 2], [3, 4], [5]]
    """
    uf = _UnionFind(n_frames)
    for i, j in edges:
        uf.union(int(i), int(j))
    groups: dict = {}
    for k in range(n_frames):
        groups.setdefault(uf.find(k), []).append(k)
    return sorted(groups.values(), key=lambda g: g[0])


def match_strip(images: Sequence, *, camera: Camera, layout: StripLayout, pairs=None, max_features: int = 4000,
                ratio: float = 0.8, max_epipolar_px: float = 1.5, contrast_threshold: float = 0.02,
                min_matches: int = 8, progress: Callable[[int, int], None] | None = None) -> Tracks:
    """SIFT tracks across the strip: every overlapping pair matched (USAC_MAGSAC), linked.

    Parameters
    ----------
    images : sequence of arrays
        The frames in time order.
    camera : Camera
    layout : StripLayout
    pairs : list of (i, j), optional
        Override ``layout.pairs`` (e.g. one sub-strip's).
    max_features, ratio, max_epipolar_px, contrast_threshold, min_matches
        As for :func:`monostereo.match.tiepoints.match_tie_points` (``max_epipolar_px`` is the
        MAGSAC threshold).

    Raises
    ------
    DataError
        A consecutive pair with no matches (named), or no track at all.

    Convention: pixel (col, row), row down.
    """
    pairs = layout.pairs if pairs is None else list(pairs)
    tr = match_tracks(images, camera=camera, pairs=pairs, filter="ransac", ratio=ratio, max_features=max_features,
                      contrast_threshold=contrast_threshold, max_epipolar_px=max_epipolar_px, min_matches=min_matches,
                      progress=progress)
    for p in tr.pairs:
        if p["error"] and p["j"] == p["i"] + 1:
            a, b = layout.names[p["i"]], layout.names[p["j"]]
            raise DataError(f"frames {a!r} and {b!r} overlap but share no tie points ({p['error']}): check that "
                            f"{b!r} is the frame taken after {a!r} and that its image is not blank")
    return tr


def match_substrips(images: Sequence, *, camera: Camera, layout: StripLayout, max_features: int = 4000) -> Tracks:
    """:func:`match_strip` of every sub-strip of ``layout`` on its own, the tracks side by side:
    ``colrow`` (F, N, 2) of all the strip's frames (NaN outside a track's sub-strip), ``pairs``
    with the strip's frame indices."""
    F = len(layout.names)
    cols, pairs_info = [], []
    for sub in layout.substrips:
        idx = {f: a for a, f in enumerate(sub)}
        pairs = [(idx[i], idx[j]) for i, j in layout.pairs if i in idx and j in idx]
        sublayout = StripLayout([layout.names[f] for f in sub], layout.overlap[np.ix_(sub, sub)], pairs,
                                [list(range(len(sub)))])
        tr = match_strip([images[f] for f in sub], camera=camera, layout=sublayout, max_features=max_features)
        full = np.full((F, tr.colrow.shape[1], 2), np.nan)
        full[sub] = tr.colrow
        cols.append(full)
        pairs_info += [dict(p, i=sub[p["i"]], j=sub[p["j"]]) for p in tr.pairs]
    return Tracks(np.concatenate(cols, axis=1), pairs_info)


def epipolar_outlier_tracks(colrow: np.ndarray, poses, camera: Camera, *, max_px: float = 2.0) -> np.ndarray:
    """Tracks that contradict the poses' epipolar geometry: True where some pair of a track's
    observations is more than ``max_px`` (Sampson distance, undistorted pixels) off.

    Parameters
    ----------
    colrow : (F, N, 2)
        Track pixels, NaN where unseen.
    poses : sequence of Pose
        Poses of the frames (after the block adjustment: a-priori poses may be a degree off).

    Convention: pixel (col, row); poses R_object_from_camera.
    """
    poses = as_pose_list(poses)
    colrow = np.asarray(colrow, float)
    F, N = colrow.shape[:2]
    if len(poses) != F:
        raise InputError(f"{len(poses)} poses for {F} frames of tracks")
    seen = np.all(np.isfinite(colrow), axis=2)
    und = np.full_like(colrow, np.nan)
    for k in range(F):
        if seen[k].any():
            und[k, seen[k]] = undistort_pixels(camera, colrow[k, seen[k]])
    bad = np.zeros(N, bool)
    for i in range(F):
        for j in range(i + 1, F):
            both = seen[i] & seen[j]
            if not both.any():
                continue
            Fm = fundamental_from_poses(camera, poses[i], poses[j])
            d = sampson_distance(Fm, und[i, both], und[j, both])
            bad[np.flatnonzero(both)[d > max_px]] = True
    return bad
