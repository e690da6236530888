"""The spin from tracks in closed form: pair motions (essential matrices), then the initial motion.

A body turning about a fixed axis (point O, unit direction k) is filmed by ONE fixed,
calibrated camera (pose ``S0, R0`` in the lab). In the camera frame a body point moves
between frames i and j as ``p_j = R_ji p_i + t_ji`` with

    R_ji = R0^T R_k(a_j - a_i) R0,      t_ji = R0^T (I - R_k(a_j - a_i)) (O - S0),

so the essential matrix of two frames gives the turn ``a_j - a_i`` and the axis k (the
rotation is free of scale) and the direction of ``O - S0`` in the plane normal to k (from
the translation direction). Only the distance L of the camera from the axis stays unknown:
it is the scale of the whole solution (Gospodinov 2021, §1: "L is rarely known"). With L
given the shape is metric; without it everything is in units of L (L = 1).

The steps (the whole of them: :func:`monostereo.spin.reconstruct.reconstruct_spin`):

1. :func:`pair_motions` - for frame pairs, OpenCV's ``findEssentialMat`` (RANSAC, LMedS
   and MAGSAC on undistorted normalised coordinates; among the models with at least 95 % of
   the most cheirality inliers (``recoverPose``), the one of smallest truncated Sampson
   error is kept, then refined by least squares on the Sampson distances of its inliers -
   OpenCV returns the model of one minimal sample).
2. :func:`initial_motion` - the axis is the direction of the sum of the pairs' rotation
   vectors, the angles the least-squares solution of ``a_j - a_i = Delta_ij`` with
   ``a_0 = 0``, the rate the least-squares slope of ``a_i`` against ``t_i - t_0``, and the
   direction of ``O - S0`` the weighted mean of ``pinv(I - R_k(Delta)) R0 t_ji``.
3. :func:`monostereo.spin.adjust.adjust_spin` - the bundle adjustment of the spin and the points.
4. :func:`monostereo.spin.reconstruct.reconstruct_spin` - all of it, and the intersection.

Convention:
    * Lab frame: the camera pose and the axis (m). Body frame: the lab frame at frame 0
      (points are returned in it). The body turns right-handed about +k by
      ``a_i = spin_rate * (t_i - t_0)``; frame i is seen by the equivalent camera
      ``S_i = O + R_k(-a_i)(S0 - O)``, ``R_i = R_k(-a_i) R0`` (rotating_body).
    * OpenCV's camera frame (x right, y down, +Z forward) is ``diag(1, -1, -1)`` of ours.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.optimize

from monostereo.errors import DataError, DegenerateGeometryError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis, equivalent_pose
from monostereo.geometry.rotation import axis_angle_from_rotation, rotation_from_axis_angle

__all__ = ["PairMotion", "SpinMotion", "pair_motions", "initial_motion"]

_D = np.diag([1.0, -1.0, -1.0])  # OpenCV camera frame <-> ours
_E_METHODS = (cv2.RANSAC, cv2.LMEDS, cv2.USAC_MAGSAC)


# --------------------------------------------------------------------------- data classes
@dataclass(frozen=True)
class PairMotion:
    """Relative motion of the body between frames i < j from their essential matrix.

    Attributes
    ----------
    i, j : int
        Frame indices.
    R_cam : (3, 3) ndarray
        ``R_ji``: camera-frame rotation, ``p_j = R_ji p_i + t_ji`` (our camera frame).
    t_cam : (3,) ndarray
        Unit direction of ``t_ji`` (scale unknown).
    n_points : int
        Tracks seen in both frames.
    n_inliers : int
        RANSAC inliers of the essential matrix.

    Convention: our camera frame (x right, y up, looking along -Z).
    """

    i: int
    j: int
    R_cam: np.ndarray
    t_cam: np.ndarray
    n_points: int
    n_inliers: int


@dataclass(frozen=True)
class SpinMotion:
    """The spin: axis (lab frame), body angle of every frame, rate, scale.

    Attributes
    ----------
    axis : SpinAxis
        ``axis.point`` is O, the foot of the perpendicular from the camera centre (m);
        ``axis.direction`` k (unit).
    angles : (n,) ndarray
        Body angle of each frame since frame 0 (rad), ``angles[0] = 0``.
    spin_rate : float or None
        Rate (rad/s) when frame times are known, else None.
    times : (n,) ndarray or None
        Frame times (s).
    L : float
        Distance of the camera centre from the axis (m, or 1 in relative units).
    scale_known : bool
        Whether the solution is metric (L given, or the scale set from a known length on
        the body by :func:`monostereo.spin.scale.apply_known_length`) or in units of L (L = 1).

    Convention: module docstring.
    """

    axis: SpinAxis
    angles: np.ndarray
    spin_rate: float | None
    times: np.ndarray | None
    L: float
    scale_known: bool

    def poses(self, camera_pose: Pose) -> list[Pose]:
        """The equivalent poses of the frames in the body frame (= lab frame at frame 0)."""
        return [equivalent_pose(camera_pose, float(a), self.axis) for a in self.angles]

    def summary(self) -> dict:
        """Plain numbers for JSON (degrees at the edge)."""
        return {
            "axis_point_m": self.axis.point.tolist(),
            "axis_direction": self.axis.direction.tolist(),
            "angles_deg": np.degrees(self.angles).tolist(),
            "spin_rate_deg_s": None if self.spin_rate is None else math.degrees(self.spin_rate),
            "L_m": self.L,
            "scale_known": self.scale_known,
        }



# --------------------------------------------------------------------------- helpers
def _check_xy(xy) -> np.ndarray:
    a = np.asarray(xy, dtype=float)
    if a.ndim != 3 or a.shape[2] != 2 or a.shape[0] < 2:
        raise InputError(f"track photo coordinates have shape {a.shape}: expected (n_frames >= 2, N, 2) in metres")
    if np.any(np.isinf(a)):
        raise InputError("track photo coordinates contain inf: use NaN for 'not observed'")
    return a


def _check_camera_pose(camera, camera_pose):
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a monostereo Camera, got {type(camera).__name__}")
    if not isinstance(camera_pose, Pose):
        raise InputError(f"camera_pose must be a Pose (the fixed camera in the lab), got {type(camera_pose).__name__}")


def _check_times(times, n: int) -> np.ndarray | None:
    if times is None:
        return None
    t = np.asarray(times, dtype=float)
    if t.shape != (n,) or not np.all(np.isfinite(t)):
        raise InputError(f"times have shape {t.shape}: expected {n} finite frame times (s)")
    if np.any(np.diff(t) <= 0):
        raise InputError(f"times = {t.tolist()}: frame times must increase strictly (s)")
    return t


def _check_L(L) -> tuple[float, bool]:
    if L is None:
        return 1.0, False
    if not (np.isscalar(L) and np.isfinite(L) and L > 0):
        raise InputError(f"L = {L!r} m: the camera-to-axis distance must be a positive length (or None for relative units)")
    return float(L), True


def _normalised(camera: Camera, xy: np.ndarray) -> np.ndarray:
    """Undistorted normalised coordinates in OpenCV's frame (u, -v) of photo coords (N, 2)."""
    d = camera.ray_from_photo(xy)  # unit (u, v, -1) normalised
    return np.stack([d[:, 0] / -d[:, 2], -(d[:, 1] / -d[:, 2])], axis=-1)


def _perp_basis(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(3)[int(np.argmin(np.abs(k)))]
    u = np.cross(k, a)
    u /= np.linalg.norm(u)
    return u, np.cross(k, u)


def _truncated_sampson(E: np.ndarray, p1: np.ndarray, p2: np.ndarray, thr: float) -> float:
    """Mean of the squared Sampson distances (normalised units) of all pairs, each capped at thr^2."""
    x1 = np.column_stack([p1, np.ones(len(p1))])
    x2 = np.column_stack([p2, np.ones(len(p2))])
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    num = np.einsum("ij,ij->i", x2, Ex1) ** 2
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    d2 = num / np.where(den > 0, den, np.inf)
    return float(np.minimum(d2, thr * thr).mean())


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _sampson_signed(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    E = _skew(t) @ R
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    den = np.sqrt(Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2)
    return np.einsum("ij,ij->i", x2, Ex1) / np.where(den > 0, den, np.inf)


def _refine_pair(R: np.ndarray, t: np.ndarray, p1: np.ndarray, p2: np.ndarray, thr: float):
    """Least-squares (R, t) of OpenCV's frames on the Sampson distances of the inliers.

    OpenCV returns the essential matrix of one minimal 5-point sample; with small turns and
    a narrow field of view that is far from the best fit to all the inliers.
    """
    x1 = np.column_stack([p1, np.ones(len(p1))])
    x2 = np.column_stack([p2, np.ones(len(p2))])
    inl = np.abs(_sampson_signed(R, t, x1, x2)) < thr
    if inl.sum() < 8:
        return R, t
    t = t / np.linalg.norm(t)
    u1, u2 = _perp_basis(t)

    def unpack(q):
        th = float(np.linalg.norm(q[:3]))
        Rq = rotation_from_axis_angle(q[:3], th) if th > 1e-12 else np.eye(3) + _skew(q[:3])
        tq = t + q[3] * u1 + q[4] * u2
        return Rq @ R, tq / np.linalg.norm(tq)

    def fun(q):
        Rq, tq = unpack(q)
        return _sampson_signed(Rq, tq, x1[inl], x2[inl]) / thr

    res = scipy.optimize.least_squares(fun, np.zeros(5), method="lm" if inl.sum() >= 5 else "trf", max_nfev=200)
    if not (res.success and np.all(np.isfinite(res.x))):
        return R, t
    return unpack(res.x)


# --------------------------------------------------------------------------- step 1
def pair_motions(
    xy,
    camera: Camera,
    *,
    pairs: Sequence[tuple[int, int]] | None = None,
    max_gap: int = 2,
    threshold_px: float = 1.0,
    min_points: int = 15,
    confidence: float = 0.9999,
    seed: int = 0,
) -> list[PairMotion]:
    """Relative camera-frame rotation and translation direction of frame pairs.

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Track photo coordinates (m, distortion present; NaN = not observed).
    camera : Camera
        Needs ``pixel_pitch`` (the RANSAC threshold is in pixels).
    pairs : sequence of (i, j), optional
        Pairs to use; default every ``i < j <= i + max_gap``.
    max_gap : int
        See ``pairs``.
    threshold_px : float
        RANSAC threshold (pixels).
    min_points : int
        Pairs with fewer common tracks are skipped.
    confidence : float
        RANSAC confidence.
    seed : int
        Seed of OpenCV's RNG (reproducible RANSAC).

    Returns
    -------
    list of PairMotion

    Raises
    ------
    DataError
        When no pair has ``min_points`` common tracks.

    Convention: module docstring (our camera frame; OpenCV's is ``diag(1, -1, -1)`` of it).
    """
    xy = _check_xy(xy)
    n = xy.shape[0]
    if camera.pixel_pitch is None:
        raise InputError("pair_motions needs Camera(..., pixel_pitch=...): its threshold is in pixels")
    if pairs is None:
        pairs = [(i, j) for i in range(n) for j in range(i + 1, min(i + max_gap, n - 1) + 1)]
    thr = float(threshold_px) * camera.pitch_m / math.sqrt(camera.fx * camera.fy)
    cv2.setRNGSeed(int(seed))
    out = []
    for i, j in pairs:
        if not (0 <= i < j < n):
            raise InputError(f"pair ({i}, {j}): expected 0 <= i < j < {n}")
        both = np.all(np.isfinite(xy[i]), axis=1) & np.all(np.isfinite(xy[j]), axis=1)
        m = int(both.sum())
        if m < min_points:
            continue
        p1 = _normalised(camera, xy[i][both])
        p2 = _normalised(camera, xy[j][both])
        cands = []
        for method in _E_METHODS:  # OpenCV's RANSAC alone sometimes settles on a wrong model
            cv2.setRNGSeed(int(seed))
            try:  # frames that do not turn (identical points) make OpenCV's solvers fail
                E, mask = cv2.findEssentialMat(p1, p2, np.eye(3), method=method, prob=confidence, threshold=thr)
                if E is None or E.shape[1:] != (3,) or E.shape[0] < 3:
                    continue
                for k in range(E.shape[0] // 3):  # the 5-point solver may return several solutions
                    Ek = E[3 * k:3 * k + 3]
                    n_in, R, t, _ = cv2.recoverPose(Ek, p1, p2, np.eye(3), mask=mask.copy())
                    cands.append((int(n_in), _truncated_sampson(Ek, p1, p2, thr), R, t))
            except cv2.error:
                continue
        if not cands:
            continue
        # with many inliers for every candidate (small turns, narrow field of view) the count
        # does not tell them apart: among those near the best count take the best fit
        top = max(c[0] for c in cands)
        n_in, _, R, t = min((c for c in cands if c[0] >= 0.95 * top), key=lambda c: c[1])
        if n_in < min_points:
            continue
        R, t = _refine_pair(R, t.ravel(), p1, p2, thr)
        t = _D @ t.ravel()
        out.append(PairMotion(i, j, _D @ R @ _D, t / np.linalg.norm(t), m, int(n_in)))
    if not out:
        raise DataError(
            f"no frame pair shares >= {min_points} tracks with a valid essential matrix: the frames "
            "turn too far apart, do not turn at all (the same view), or have too little texture; take "
            "frames of the turning body closer in angle, raise max_gap, or lower min_points"
        )
    return out


# --------------------------------------------------------------------------- step 2
def initial_motion(
    pairs: Sequence[PairMotion],
    n_frames: int,
    camera_pose: Pose,
    *,
    times=None,
    L: float | None = None,
    max_axis_deviation: float = math.radians(15.0),
) -> SpinMotion:
    """The closed-form spin from pair motions (see the module docstring, step 2).

    Parameters
    ----------
    pairs : sequence of PairMotion
    n_frames : int
    camera_pose : Pose
        The fixed camera in the lab (m; R_object_from_camera).
    times : (n_frames,) array_like, optional
        Frame times (s); gives the rate.
    L : float, optional
        Camera-to-axis distance (m); None -> relative units (L = 1).
    max_axis_deviation : float
        Pairs whose rotation axis is further (rad) from the consensus axis are dropped
        (twice: consensus, drop, consensus), unless the rest would not link every frame.

    Raises
    ------
    DataError
        When the pairs do not connect every frame to frame 0.
    DegenerateGeometryError
        When the turn is zero or the translations are along the axis (camera on the axis).

    Convention: module docstring. Returns the axis in the lab frame.
    """
    if not isinstance(camera_pose, Pose):
        raise InputError(f"camera_pose must be a Pose, got {type(camera_pose).__name__}")
    pairs = list(pairs)
    if not pairs:
        raise DataError("no pair motions: match the frames first (pair_motions)")
    t = _check_times(times, n_frames)
    Lv, known = _check_L(L)
    R0 = camera_pose.rotation
    rotvecs = []
    for p in pairs:
        u, ang = axis_angle_from_rotation(R0 @ p.R_cam @ R0.T)
        rotvecs.append(np.asarray(u) * float(ang))
    rotvecs = np.array(rotvecs)
    total = rotvecs.sum(axis=0)
    if np.linalg.norm(total) < 1e-9:
        raise DegenerateGeometryError(
            "the frames show no rotation of the body (sum of pair rotations ~ 0): the body does not turn "
            "between the frames, so there is no stereo base"
        )
    k = total / np.linalg.norm(total)

    def design(sel):
        A = np.zeros((int(sel.sum()), n_frames))
        for r, p in enumerate(q for q, s in zip(pairs, sel) if s):
            A[r, p.i], A[r, p.j] = -1.0, 1.0
        return A[:, 1:]

    # a pair whose essential matrix settled on a wrong model turns about a wrong axis: drop
    # the pairs more than max_axis_deviation from the consensus, if the rest still link all frames
    norms = np.linalg.norm(rotvecs, axis=1)
    for _ in range(2):
        cos = (rotvecs @ k) / np.where(norms > 0, norms, 1.0)
        sel = cos > math.cos(max_axis_deviation)
        if sel.sum() == 0 or np.linalg.matrix_rank(design(sel)) < n_frames - 1:
            sel = np.ones(len(pairs), bool)
            break
        k = rotvecs[sel].sum(axis=0)
        k /= np.linalg.norm(k)
    pairs = [p for p, s in zip(pairs, sel) if s]
    rotvecs = rotvecs[sel]
    deltas = rotvecs @ k
    # angles: a_j - a_i = delta_ij, a_0 = 0
    A = design(np.ones(len(pairs), bool))
    if np.linalg.matrix_rank(A) < n_frames - 1:
        linked = sorted({p.i for p in pairs} | {p.j for p in pairs})
        raise DataError(
            f"the matched pairs link only frames {linked} of 0..{n_frames - 1}: every frame needs a chain of "
            "matched pairs to frame 0; raise max_gap or drop the unmatched frames"
        )
    a = np.concatenate([[0.0], np.linalg.lstsq(A, deltas, rcond=None)[0]])
    rate = None
    if t is not None:
        dt = t - t[0]
        rate = float(dt @ a / (dt @ dt))
    # direction of O - S0 in the plane normal to k
    acc = np.zeros(3)
    for p, d in zip(pairs, deltas):
        M = np.eye(3) - rotation_from_axis_angle(k, d)
        w = np.linalg.pinv(M, rcond=1e-10) @ (R0 @ p.t_cam)
        w -= (w @ k) * k
        nw = np.linalg.norm(w)
        if nw > 0:
            acc += w / nw * abs(d) * p.n_inliers
    if np.linalg.norm(acc) < 1e-12:
        raise DegenerateGeometryError(
            "the translations between frames lie along the spin axis: the camera is on the axis (L = 0), "
            "so turning the body gives no base; move the camera off the axis"
        )
    w = acc / np.linalg.norm(acc)
    O = camera_pose.position + Lv * w
    return SpinMotion(SpinAxis(O, k), a, rate, t, Lv, known)
