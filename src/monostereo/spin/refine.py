"""Long tracks for the spin: every reconstructed point re-measured in every frame that sees it.

SIFT tracks of a turning body are short (a feature is re-detected and matched in 2-4 frames
of 8 deg steps), so the bundle adjustment ties the frames through many weakly linked
segments: the rate's sigma then barely shrinks with more frames. With the spin and the
points of a first adjustment, :func:`refine_tracks` measures each point afresh in every
frame:

1. the point's **reference** is one of its SIFT observations (the middle one of its
   track): the surface point is *defined* by that pixel, so it carries no matching error;
2. in every other frame the point's pixel is predicted through the equivalent pose; the
   reference frame's pixels around it are cast on a model of the surface there (the sphere
   of the body's mean radius, fitted to all points, tangent to the plane whose normal the
   neighbouring points give by PCA) and projected into the frame, so the patch turns and
   foreshortens with the body. (With the tangent plane alone the rim of a convex patch,
   which sinks below the plane, moves less than its centre: the match lags behind the turn
   by ~0.01 px per 8 deg with a 9 px patch, growing as the patch's size squared - enough
   to bias the rate by ~0.05 %.);
3. a normalised cross-correlation over +-``search_px`` finds the peak, Lucas-Kanade
   (Gauss-Newton on the shift, with a free offset and a gain that varies linearly over the
   patch: the shading of the fixed lamp slides over the turning body) refines it;
4. a frame is kept when the predicted pixel is inside the body mask, the surface faces that
   frame's camera (emission angle below ``max_emission_deg``) and the correlation exceeds
   ``min_correlation``. Points closer than ``merge_px`` (in the reference frame) are one
   point seen by two SIFT tracks: the shorter is dropped.

All measurements of a point then refer to the same surface point, across the whole arc in
which it is seen; the bundle adjustment's robust rejection still removes the few that
correlated on the wrong texture.

Convention: pixels (col, row), row down, origin at the centre of the top-left pixel; points
in the body frame (= lab frame at frame 0), m; frame i seen by the equivalent pose of the
spin (:mod:`monostereo.spin.adjust`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, project
from monostereo.match.tracks import TrackPixels, photo_xy_of_tracks

__all__ = ["RefinedTracks", "refine_tracks", "refine_and_adjust"]


@dataclass(frozen=True)
class RefinedTracks(TrackPixels):
    """The re-measured tracks.

    Attributes
    ----------
    colrow : (n_frames, M, 2) ndarray
        Pixel (col, row) of each kept point in each frame; NaN where not measured.
    source : (M,) ndarray of int
        The input track of each row.
    reference : (M,) ndarray of int
        The frame whose SIFT observation defines the point.
    correlation : (n_frames, M) ndarray
        Correlation of the measurement (1 at the reference; NaN where not measured).

    Convention: pixel (col, row), row down, origin at the centre of the top-left pixel.
    """

    colrow: np.ndarray
    source: np.ndarray
    reference: np.ndarray
    correlation: np.ndarray


def _normals(X: np.ndarray, cams: np.ndarray, k: int = 10) -> np.ndarray:
    """Unit normals of the points (PCA of the k nearest), turned towards ``cams`` (N, 3)."""
    from scipy.spatial import cKDTree

    n = np.zeros_like(X)
    kk = min(k, len(X))
    _, idx = cKDTree(X).query(X, k=kk)
    idx = np.atleast_2d(idx)
    for q in range(len(X)):
        P = X[idx[q]] - X[idx[q]].mean(axis=0)
        if kk >= 3:
            w, v = np.linalg.eigh(P.T @ P)
            n[q] = v[:, 0]
    to_cam = cams - X
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
    bad = np.linalg.norm(n, axis=1) < 0.5
    n[bad] = to_cam[bad]
    n *= np.sign(np.sum(n * to_cam, axis=1))[:, None]
    # a normal more than 75 deg off the reference view is a poor PCA (edge of the cloud):
    # fall back to the viewing direction
    off = np.sum(n * to_cam, axis=1) < math.cos(math.radians(75.0))
    n[off] = to_cam[off]
    return n


def _remap(image: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``image`` at the pixels ``grid`` (rows, cols, 2) = (col, row), bilinear, float64."""
    g = grid.astype(np.float32)
    return cv2.remap(image, g[..., 0], g[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(float)


def _lucas_kanade(image, grid, J, T, iterations: int = 10) -> tuple[np.ndarray, float]:
    """The shift d (reference pixels) that best fits ``image(grid(x) + J d) = (g + g_x x + g_y y) T(x) + o``
    (Gauss-Newton on d, the gain and its slopes, the offset), and the correlation there.
    ``grid`` maps the template's pixels into ``image``, ``J`` is its Jacobian (2, 2)."""
    r = T.shape[0] // 2
    t = T.ravel().astype(float)
    g = np.arange(-r, r + 1, dtype=float) / r
    A = np.empty((t.size, 6))
    A[:, 2] = -t
    A[:, 3] = -t * np.tile(g, 2 * r + 1)  # a gain that varies linearly over the patch: the shading
    A[:, 4] = -t * np.repeat(g, 2 * r + 1)  # of the fixed lamp slides over the turning body
    A[:, 5] = -1.0
    d = np.zeros(2)
    gx = np.empty((2 * r + 1, 2 * r + 1))
    gy = np.empty_like(gx)
    for _ in range(iterations):
        W = _remap(image, grid + J @ d)
        gx[:, 1:-1] = 0.5 * (W[:, 2:] - W[:, :-2])
        gx[:, 0], gx[:, -1] = W[:, 1] - W[:, 0], W[:, -1] - W[:, -2]
        gy[1:-1] = 0.5 * (W[2:] - W[:-2])
        gy[0], gy[-1] = W[1] - W[0], W[-1] - W[-2]
        A[:, 0], A[:, 1] = gx.ravel(), gy.ravel()
        try:
            step = np.linalg.solve(A.T @ A, -(A.T @ W.ravel()))
        except np.linalg.LinAlgError:
            return d, math.nan
        if not np.all(np.isfinite(step)):
            return d, math.nan
        d = d + step[:2]
        if abs(d[0]) > r or abs(d[1]) > r:
            return d, math.nan
        if step[0] ** 2 + step[1] ** 2 < 1e-6:
            break
    W = _remap(image, grid + J @ d).ravel()
    sw, st = W.std(), t.std()
    cc = float(np.mean((W - W.mean()) * (t - t.mean())) / (sw * st)) if sw > 0 and st > 0 else math.nan
    return d, cc


def _sphere_radius(X: np.ndarray) -> float | None:
    """Radius (m) of the sphere fitted (algebraically) to the points; None if the fit fails or
    the points span less than the radius."""
    if len(X) < 10:
        return None
    A = np.column_stack([2 * X, np.ones(len(X))])
    sol, *_ = np.linalg.lstsq(A, np.sum(X**2, axis=1), rcond=None)
    r2 = sol[3] + sol[:3] @ sol[:3]
    if not r2 > 0:
        return None
    rho = float(math.sqrt(r2))
    # a small cap of points does not tell its curvature: then None (the tangent plane)
    extent = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
    return rho if extent > rho else None


def _pixel(camera: Camera, X: np.ndarray, pose: Pose) -> np.ndarray:
    return camera.pixel_from_photo(project(X, pose, camera))


def refine_tracks(
    images: Sequence,
    masks: Sequence | None,
    camera: Camera,
    poses: Sequence[Pose],
    xyz,
    colrow,
    *,
    half_window_px: int = 4,
    search_px: int = 3,
    min_correlation: float = 0.8,
    max_emission_deg: float = 65.0,
    merge_px: float = 1.5,
    curvature: bool = True,
) -> RefinedTracks:
    """Measure every point in every frame that sees it (module docstring).

    Parameters
    ----------
    images : sequence of (rows, cols) arrays
        The frames (grey).
    masks : sequence of bool arrays or None
        Where points may be measured (e.g. :func:`monostereo.spin.body_mask`), per frame.
    camera : Camera
        Needs ``pixel_pitch`` and ``image_size``.
    poses : sequence of Pose
        Equivalent poses of the frames in the body frame (``SpinMotion.poses``).
    xyz : (N, 3) array_like
        Points (body frame, m) of the tracks; NaN rows are skipped.
    colrow : (n_frames, N, 2) array_like
        The tracks' observations (pixels; NaN = not observed, or rejected): the reference
        of each point is taken from them.
    half_window_px : int
        Half the side of the correlation patch (pixels).
    search_px : int
        Half the side of the search around the predicted pixel (pixels).
    min_correlation : float
        Normalised cross-correlation a measurement needs.
    max_emission_deg : float
        Frames seeing the point's tangent plane more obliquely are skipped.
    merge_px : float
        Points nearer each other than this in their reference frame are merged (the
        shorter track is dropped).
    curvature : bool
        Model the surface around a point as the sphere of the body's mean radius (fitted
        to the points) tangent to its plane, rather than the plane alone.

    Returns
    -------
    RefinedTracks

    Convention: module docstring.
    """
    images = [np.asarray(im, dtype=np.float32) for im in images]
    n = len(images)
    poses = list(poses)
    X = np.asarray(xyz, dtype=float)
    obs = np.asarray(colrow, dtype=float)
    if len(poses) != n or obs.shape[0] != n or obs.ndim != 3 or X.shape != (obs.shape[1], 3):
        raise InputError(f"refine_tracks: {n} images, {len(poses)} poses, colrow {obs.shape}, xyz {X.shape}: "
                         "expected one pose per image, colrow (n_frames, N, 2) and xyz (N, 3)")
    if masks is not None and len(masks) != n:
        raise InputError(f"masks must be {n} arrays or None (one per image), got {len(masks)}")
    if not (isinstance(half_window_px, (int, np.integer)) and half_window_px >= 2):
        raise InputError(f"half_window_px = {half_window_px!r}: expected an integer >= 2 (pixels)")
    if not (isinstance(search_px, (int, np.integer)) and search_px >= 1):
        raise InputError(f"search_px = {search_px!r}: expected an integer >= 1 (pixels)")
    seen = np.all(np.isfinite(obs), axis=2)
    cand = np.flatnonzero(np.all(np.isfinite(X), axis=1) & seen.any(axis=0))
    N = obs.shape[1]
    h, w = images[0].shape
    r, s = int(half_window_px), int(search_px)
    # reference: the middle observed frame of each track
    ref = np.full(N, -1)
    for q in cand:
        f = np.flatnonzero(seen[:, q])
        ref[q] = f[len(f) // 2]
    cams = np.array([p.position for p in poses])
    Xc = X[cand]
    normals = np.zeros((N, 3))
    if len(cand):
        normals[cand] = _normals(Xc, cams[ref[cand]])
    pred = np.full((n, N, 2), np.nan)
    if len(cand):
        pred[:, cand] = np.stack([_pixel(camera, Xc, p) for p in poses])
    out = np.full((n, N, 2), np.nan)
    corr = np.full((n, N), np.nan)
    # merge points seen twice: in its reference frame, a point within merge_px of a longer track's
    # prediction is the same surface point
    order = cand[np.argsort(-seen[:, cand].sum(axis=0), kind="stable")]
    keep = np.zeros(N, bool)
    kept_by_frame: list[list[int]] = [[] for _ in range(n)]
    for q in order:
        j = ref[q]
        dup = False
        for o in kept_by_frame[j]:
            if np.hypot(*(pred[j, o] - obs[j, q])) < merge_px:
                dup = True
                break
        if not dup:
            keep[q] = True
            for i in range(n):
                if np.all(np.isfinite(pred[i, q])):
                    kept_by_frame[i].append(q)
    side = 2 * r + 1
    B = 2 * (r + s) + 1
    gv = np.arange(-(r + s), r + s + 1, dtype=float)
    box = np.stack(np.meshgrid(gv, gv, indexing="xy"), axis=-1)  # (B, B, 2): (col, row) offsets, row-major
    rho = _sphere_radius(Xc) if curvature and len(cand) else None
    for q in np.flatnonzero(keep):
        j = ref[q]
        pj = obs[j, q]
        out[j, q] = pj
        corr[j, q] = 1.0
        # the template: the reference frame around its observation
        Mt = np.array([[1.0, 0.0, pj[0] - r], [0.0, 1.0, pj[1] - r]])
        T = cv2.warpAffine(images[j], Mt, (side, side), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE)
        if float(T.std()) < 1e-3:
            continue
        # the surface around X: the sphere of the body's mean curvature (radius rho) tangent to
        # the plane through X with normal n (the plane without rho); the search box's pixels of
        # the reference frame are cast on it once, then projected into each frame (a convex
        # patch's rim sinks below its tangent plane: a plane alone makes the match lag)
        nq = normals[q]
        dirs = camera.ray_from_photo(camera.photo_from_pixel((pj + box).reshape(-1, 2))) @ poses[j].rotation.T
        o = cams[j]
        P = None
        if rho is not None:
            C = X[q] - rho * nq
            bq = dirs @ (o - C)
            disc = bq * bq - (float((o - C) @ (o - C)) - rho * rho)
            if np.all(disc > 0):
                P = o + (-bq - np.sqrt(disc))[:, None] * dirs
        if P is None:
            den = dirs @ nq
            if np.any(np.abs(den) < 1e-6):
                continue
            P = o + ((X[q] - o) @ nq / den)[:, None] * dirs
        for i in range(n):
            if i == j:
                continue
            c = pred[i, q]
            if not np.all(np.isfinite(c)) or not (r + s <= c[0] <= w - 1 - r - s and r + s <= c[1] <= h - 1 - r - s):
                continue
            if masks is not None and not masks[i][int(round(c[1])), int(round(c[0]))]:
                continue
            v = cams[i] - X[q]
            if nq @ v < math.cos(math.radians(max_emission_deg)) * np.linalg.norm(v):
                continue
            grid = _pixel(camera, P, poses[i]).reshape(B, B, 2)
            if not np.all(np.isfinite(grid)):
                continue
            # the search image: frame i on the reference frame's grid around pj
            S = _remap(images[i], grid).astype(np.float32)
            R = cv2.matchTemplate(S, T, cv2.TM_CCOEFF_NORMED)
            _, peak, _, (u0, v0) = cv2.minMaxLoc(R)
            if peak < min_correlation or not (0 < u0 < 2 * s and 0 < v0 < 2 * s):
                continue
            # sub-pixel: Lucas-Kanade (translation, gain and offset free) from the integer peak
            block = grid[v0:v0 + side, u0:u0 + side]
            cy, cx = v0 + r, u0 + r
            J = np.column_stack([(grid[cy, cx + 1] - grid[cy, cx - 1]) / 2, (grid[cy + 1, cx] - grid[cy - 1, cx]) / 2])
            d, cc = _lucas_kanade(images[i], block, J, T)
            if not (cc >= min_correlation) or np.any(np.abs(d) > 1.0):
                continue
            out[i, q] = grid[cy, cx] + J @ d
            corr[i, q] = cc
    rows = np.flatnonzero(keep & (np.sum(np.all(np.isfinite(out), axis=2), axis=0) >= 2))
    return RefinedTracks(out[:, rows], rows, ref[rows], corr[:, rows])


def refine_and_adjust(images: Sequence, masks: Sequence, camera: Camera, camera_pose: Pose, sol, colrow, *,
                      rounds: int, times=None, model: str | None = None, sigma_px: float = 0.3,
                      outlier_px: float = 2.0, min_observations: int = 3, half_window_px: int = 4,
                      min_correlation: float = 0.8, progress=None):
    """``rounds`` times: every point of ``sol`` re-measured in every frame that sees it
    (:func:`refine_tracks`), then the spin adjusted again from the previous one
    (:func:`monostereo.spin.reconstruct_spin` with ``start``).

    In the first round the tracks the adjustment did not use because they are seen in 2
    frames only are intersected with its spin and re-measured like the others. A round that
    keeps fewer than 10 points stops the rounds (the previous tracks are kept).

    Parameters
    ----------
    images, masks
        The frames and their body masks.
    camera, camera_pose
        As :func:`monostereo.spin.reconstruct_spin`.
    sol : SpinSolution
        A solution with an adjustment (its inliers and points start the re-measurement).
    colrow : (n_frames, N, 2) ndarray
        The pixels [col, row] of the tracks ``sol`` was computed from (NaN: absent).
    rounds : int
    times, model, sigma_px, outlier_px, min_observations
        As :func:`monostereo.spin.reconstruct_spin`.
    half_window_px, min_correlation
        As :func:`refine_tracks`.
    progress : callable(str), optional

    Returns
    -------
    sol : SpinSolution
        The last solution (its ``initial`` and ``pairs`` those of ``sol``).
    colrow : (n_frames, M, 2) ndarray
        Its tracks (pixels).
    source : (M,) ndarray of int
        The track of the input ``colrow`` each is re-measured from.
    summary : list of dict
        Per round: points, mean observations per point, RMS (px).

    Convention: :mod:`monostereo.spin.motion`.
    """
    from dataclasses import replace

    from monostereo.geometry.intersection import intersect
    from monostereo.spin.reconstruct import reconstruct_spin

    say = progress or (lambda _msg: None)
    colrow = np.asarray(colrow, dtype=float)
    track_source = np.arange(colrow.shape[1])
    out = []
    for k in range(int(rounds)):
        a = sol.adjustment
        poses = sol.motion.poses(camera_pose)
        src = np.where(a.inlier[..., None], colrow, np.nan)
        xyz = a.xyz.copy()
        if k == 0:
            # tracks the first adjustment did not use (2 frames): intersected with its spin
            ok = np.all(np.isfinite(colrow), axis=2)
            rest = ~np.all(np.isfinite(xyz), axis=1) & (ok.sum(axis=0) == 2)
            if np.any(rest):
                xyz[rest] = intersect(photo_xy_of_tracks(colrow[:, rest], camera), poses, camera, model="rigorous").xyz
                src[:, rest] = colrow[:, rest]
        rt = refine_tracks(images, masks, camera, poses, xyz, src, half_window_px=half_window_px,
                           min_correlation=min_correlation)
        if len(rt.source) < 10:
            say(f"re-measurement round {k + 1} kept only {len(rt.source)} points: keeping the previous tracks")
            break
        colrow, track_source = rt.colrow, track_source[rt.source]
        new = reconstruct_spin(photo_xy_of_tracks(colrow, camera), camera, camera_pose=camera_pose, times=times, adjust=True,
                               model=model, sigma_px=sigma_px, outlier_px=outlier_px,
                               min_observations=min_observations, start=sol.motion)
        sol = replace(new, initial=sol.initial, pairs=sol.pairs)
        n_obs = rt.n_observations
        out.append({"points": int(len(n_obs)), "observations_per_point_mean": float(n_obs.mean()),
                    "rms_px": sol.adjustment.rms_px})
        say(f"re-measured {len(n_obs)} points in {n_obs.mean():.2f} frames each (round {k + 1}), "
            f"RMS {sol.adjustment.rms_px:.3f} px")
    return sol, colrow, track_source, out
