"""Tracks: pairwise tie points chained across n frames (spinning-body sequences, strips).

SIFT features are detected once per frame; frames ``i`` and ``j`` (``0 < j - i <= max_gap``)
are matched with Lowe's ratio and the mutual check and filtered by their epipolar geometry
(known poses, or USAC_MAGSAC); the matched features are joined by union-find. A track that
would contain two different features of one frame is ambiguous and is dropped.

Convention: pixels (col, row), row down, origin at the centre of the top-left pixel; poses
R_object_from_camera with the camera looking along -Z, y up (see
:mod:`monostereo.match.epipolar`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from monostereo.geometry.checks import check_camera, check_pose
from monostereo.errors import DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.match.tiepoints import FILTERS, check_image_size, detect_features, match_features

__all__ = ["Tracks", "TrackPixels", "match_tracks", "observation_counts", "photo_xy_of_tracks", "pixel_colrow_of_tracks",
           "tracks_seen_at_least"]


class TrackPixels:
    """What every set of tracks offers: a ``colrow`` (n_frames, N, 2) array, NaN = unseen."""

    colrow: np.ndarray

    @property
    def n_observations(self) -> np.ndarray:
        """Frames in which each track is observed, shape (N,)."""
        return observation_counts(self.colrow)

    def photo_xy(self, camera: Camera) -> np.ndarray:
        """Photo coordinates (m) of the tracks, (n_frames, N, 2), NaN kept: ``intersect``'s ``xy``.

        Convention: photo x right, y up (m), principal point included, distortion kept.
        """
        return photo_xy_of_tracks(self.colrow, camera)


@dataclass(frozen=True)
class Tracks(TrackPixels):
    """Points followed across frames.

    Attributes
    ----------
    colrow : (n_frames, N, 2) ndarray
        Pixel (col, row) of track k in frame i (original, distorted image); NaN where the
        point is not observed in that frame.
    pairs : list of dict
        One entry per matched frame pair: ``i``, ``j``, ``n_candidates``, ``n_matches``,
        ``inlier_fraction``, ``method``, and ``error`` (the DataError text if the pair
        could not be matched, else None).
    n_features : tuple of int
        SIFT features detected in each frame.

    Convention: pixel (col, row), row down, origin at the centre of the top-left pixel.
    """

    colrow: np.ndarray
    pairs: list = field(default_factory=list)
    n_features: tuple = ()

    @property
    def n_frames(self) -> int:
        return self.colrow.shape[0]

    def __len__(self) -> int:
        return self.colrow.shape[1]



def observation_counts(colrow: np.ndarray) -> np.ndarray:
    """Frames in which each track of ``colrow`` (n_frames, N, 2; NaN = unseen) is observed, (N,)."""
    return np.sum(np.all(np.isfinite(colrow), axis=2), axis=0)


def photo_xy_of_tracks(colrow: np.ndarray, camera: Camera) -> np.ndarray:
    """Photo coordinates (m) of track pixels ``colrow`` (n_frames, N, 2), NaN kept.

    Convention: pixel (col, row) in, photo x right, y up (m) out, principal point included,
    distortion kept (``camera.photo_from_pixel``).
    """
    out = np.full(colrow.shape, np.nan)
    ok = np.all(np.isfinite(colrow), axis=2)
    out[ok] = camera.photo_from_pixel(colrow[ok])
    return out


def pixel_colrow_of_tracks(xy: np.ndarray, camera: Camera) -> np.ndarray:
    """Pixels ``(col, row)`` of track photo coordinates ``xy`` (n_frames, N, 2; m), NaN kept:
    the inverse of :func:`photo_xy_of_tracks` (``camera.pixel_from_photo``)."""
    out = np.full(xy.shape, np.nan)
    ok = np.all(np.isfinite(xy), axis=2)
    out[ok] = camera.pixel_from_photo(xy[ok])
    return out


def tracks_seen_at_least(xy: np.ndarray, n_frames: int, *, min_tracks: int = 0) -> np.ndarray:
    """``xy`` (n_frames, N, 2) with the tracks seen in fewer than ``n_frames`` frames set to NaN;
    ``xy`` itself when fewer than ``min_tracks`` tracks would be left.

    >>> xy = np.zeros((3, 2, 2)); xy[2, 1] = np.nan  # track 1 is seen in 2 of 3 frames
    >>> np.isnan(tracks_seen_at_least(xy, 3)[:, :, 0]).sum(axis=0).tolist()
    [0, 3]
    >>> tracks_seen_at_least(xy, 3, min_tracks=2) is xy
    True
    """
    long = observation_counts(xy) >= n_frames
    if long.sum() < min_tracks:
        return xy
    return np.where(long[None, :, None], xy, np.nan)


class _UnionFind:
    def __init__(self, n: int):
        self.parent = np.arange(n)

    def find(self, a: int) -> int:
        p = self.parent
        root = a
        while p[root] != root:
            root = p[root]
        while p[a] != root:
            p[a], a = root, p[a]
        return root

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def match_tracks(
    images: Sequence,
    *,
    camera: Camera,
    poses: Sequence[Pose] | None = None,
    masks: Sequence | None = None,
    max_gap: int = 1,
    min_length: int = 2,
    filter: str = "auto",
    ratio: float = 0.8,
    mutual: bool = True,
    max_epipolar_px: float = 2.0,
    max_features: int = 8000,
    contrast_threshold: float = 0.04,
    min_matches: int = 8,
    percentiles=(0.5, 99.5),
    progress: Callable[[int, int], None] | None = None,
    pairs: Sequence[tuple[int, int]] | None = None,
) -> Tracks:
    """Chain pairwise SIFT tie points of n frames into tracks.

    Parameters
    ----------
    images : sequence of (rows, cols) arrays
        The frames, in order (8/16-bit or float).
    camera : Camera
        The camera of every frame.
    poses : sequence of Pose, optional
        Known exterior orientations, one per frame; with them each pair is filtered by the
        fundamental matrix the poses imply, without them by USAC_MAGSAC.
    masks : sequence of bool arrays or None, optional
        True where features may be detected, one per frame.
    max_gap : int
        Match frame i with frames i+1 .. i+max_gap (1 = consecutive frames only).
    min_length : int
        Keep tracks observed in at least this many frames (>= 2).
    filter, ratio, mutual, max_epipolar_px, max_features, contrast_threshold, min_matches, percentiles
        As for :func:`~monostereo.match.tiepoints.match_tie_points`.
    progress : callable(done, total), optional
        Called after each matched pair (the CLI shows a bar with it).
    pairs : sequence of (i, j), optional
        The frame pairs to match (i < j), e.g. the overlapping pairs of a strip
        (:func:`monostereo.match.strip.overlapping_pairs`); replaces ``max_gap``.

    Returns
    -------
    Tracks

    Raises
    ------
    DataError
        When no track of ``min_length`` frames is found (the message lists the pairs).

    Convention: pixel (col, row), row down; poses R_object_from_camera, camera along -Z.
    """
    images = list(images)
    n = len(images)
    if n < 2:
        raise InputError(f"match_tracks got {n} image(s): give at least 2 frames")
    check_camera(camera)
    if poses is not None:
        poses = list(poses)
        if len(poses) != n:
            raise InputError(f"poses must be {n} Pose objects (one per image), got {len(poses)} items")
        poses = [check_pose(p, f"poses[{i}]") for i, p in enumerate(poses)]
    if masks is not None and len(masks) != n:
        raise InputError(f"masks must be {n} arrays or None (one per image), got {len(masks)}")
    if not (isinstance(max_gap, (int, np.integer)) and max_gap >= 1):
        raise InputError(f"max_gap = {max_gap!r}: expected an integer >= 1")
    if not (isinstance(min_length, (int, np.integer)) and 2 <= min_length <= n):
        raise InputError(f"min_length = {min_length!r}: expected an integer in 2..{n} (the number of frames)")
    if filter not in FILTERS:
        raise InputError(f"filter = {filter!r}: expected one of {', '.join(map(repr, FILTERS))}")

    camera.camera_matrix_px()  # InputError if pixel_pitch / image_size are missing
    for i, img in enumerate(images):
        check_image_size(camera, np.asarray(img), f"images[{i}]")
    feats = [
        detect_features(
            img, mask=None if masks is None else masks[i], max_features=max_features,
            contrast_threshold=contrast_threshold, percentiles=percentiles,
        )
        for i, img in enumerate(images)
    ]
    offsets = np.concatenate([[0], np.cumsum([len(f) for f in feats])])
    uf = _UnionFind(int(offsets[-1]))
    if pairs is None:
        pair_list = [(i, j) for i in range(n) for j in range(i + 1, min(i + max_gap, n - 1) + 1)]
    else:
        pair_list = [(int(i), int(j)) for i, j in pairs]
        if any(not 0 <= i < j < n for i, j in pair_list):
            raise InputError(f"pairs = {pair_list!r}: expected (i, j) with 0 <= i < j < {n}")
    pairs = []
    for k, (i, j) in enumerate(pair_list):
        entry = dict(i=i, j=j, n_candidates=0, n_matches=0, inlier_fraction=float("nan"), method=None, error=None)
        try:
            tp = match_features(
                feats[i], feats[j], camera=camera,
                pose1=None if poses is None else poses[i], pose2=None if poses is None else poses[j],
                filter=filter, ratio=ratio, mutual=mutual, max_epipolar_px=max_epipolar_px, min_matches=min_matches,
            )
        except DataError as exc:
            entry["error"] = str(exc)
        else:
            entry.update(n_candidates=tp.n_candidates, n_matches=len(tp), inlier_fraction=tp.inlier_fraction, method=tp.method)
            for a, b in zip(tp.indices1 + offsets[i], tp.indices2 + offsets[j]):
                uf.union(int(a), int(b))
        pairs.append(entry)
        if progress is not None:
            progress(k + 1, len(pair_list))

    total = int(offsets[-1])
    roots = np.array([uf.find(a) for a in range(total)], dtype=int)
    frame_of = np.repeat(np.arange(n), [len(f) for f in feats])
    order = np.lexsort((frame_of, roots))
    roots_s, frames_s = roots[order], frame_of[order]
    # a track is the set of features with one root; keep those with >= min_length frames, no duplicates
    starts = np.flatnonzero(np.r_[True, roots_s[1:] != roots_s[:-1]])
    ends = np.r_[starts[1:], total]
    cols = []
    for s, e in zip(starts, ends):
        if e - s < min_length:
            continue
        fr = frames_s[s:e]
        if np.any(fr[1:] == fr[:-1]):
            continue  # two features of one frame in one track: ambiguous
        cols.append(order[s:e])
    if not cols:
        summary = "; ".join(
            f"{p['i']}-{p['j']}: {p['n_matches']} matches" + (" (failed)" if p["error"] else "") for p in pairs
        )
        raise DataError(
            f"no track is observed in >= {min_length} frames (pairs: {summary}): the frames may not "
            "overlap or have too little texture; give more overlapping frames, lower "
            "contrast_threshold or min_length, or raise max_gap"
        )
    colrow = np.full((n, len(cols), 2), np.nan)
    all_xy = np.concatenate([f.colrow for f in feats]) if total else np.empty((0, 2))
    for t, idx in enumerate(cols):
        colrow[frame_of[idx], t] = all_xy[idx]
    return Tracks(colrow=colrow, pairs=pairs, n_features=tuple(len(f) for f in feats))
