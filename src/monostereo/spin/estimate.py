"""The spin axis, angles and rate from tracks; the shape by intersection; the scale from L.

(The scale from a known length on the body instead: :mod:`monostereo.spin.scale`.)

A body turning about a fixed axis (point O, unit direction k) is filmed by ONE fixed,
calibrated camera (pose ``S0, R0`` in the lab). In the camera frame a body point moves
between frames i and j as ``p_j = R_ji p_i + t_ji`` with

    R_ji = R0^T R_k(a_j - a_i) R0,      t_ji = R0^T (I - R_k(a_j - a_i)) (O - S0),

so the essential matrix of two frames gives the turn ``a_j - a_i`` and the axis k (the
rotation is free of scale) and the direction of ``O - S0`` in the plane normal to k (from
the translation direction). Only the distance L of the camera from the axis stays unknown:
it is the scale of the whole solution (Gospodinov 2021, §1: "L is rarely known"). With L
given the shape is metric; without it everything is in units of L (L = 1).

Steps:

1. :func:`pair_motions` - for frame pairs, OpenCV's ``findEssentialMat`` (RANSAC, LMedS
   and MAGSAC on undistorted normalised coordinates; among the models with at least 95 % of
   the most cheirality inliers (``recoverPose``), the one of smallest truncated Sampson
   error is kept, then refined by least squares on the Sampson distances of its inliers -
   OpenCV returns the model of one minimal sample).
2. :func:`initial_motion` - the axis is the direction of the sum of the pairs' rotation
   vectors, the angles the least-squares solution of ``a_j - a_i = Delta_ij`` with
   ``a_0 = 0``, the rate the least-squares slope of ``a_i`` against ``t_i - t_0``, and the
   direction of ``O - S0`` the weighted mean of ``pinv(I - R_k(Delta)) R0 t_ji``.
3. :func:`adjust_spin` - a bundle adjustment (``scipy.optimize.least_squares``, sparse
   Jacobian, robust loss) of the axis direction (2), the azimuth of O about it (1), the
   rate (1) or the angles (n - 1) and the body points (3 N), minimising the reprojection
   error (pixels) through the equivalent poses
   :func:`~monostereo.geometry.rotating_body.equivalent_pose`. Gauge: ``a_0 = 0``, O is
   the foot of the perpendicular from S0 to the axis, ``|O - S0| = L``.
4. :func:`reconstruct_spin` - all of it; the points, their covariance and diagnostics come
   from :func:`monostereo.geometry.intersection.intersect` (``optimal``) with the adjusted
   poses.

Convention:
    * Lab frame: the camera pose and the axis (m). Body frame: the lab frame at frame 0
      (points are returned in it). The body turns right-handed about +k by
      ``a_i = spin_rate * (t_i - t_0)``; frame i is seen by the equivalent camera
      ``S_i = O + R_k(-a_i)(S0 - O)``, ``R_i = R_k(-a_i) R0`` (rotating_body).
    * OpenCV's camera frame (x right, y down, +Z forward) is ``diag(1, -1, -1)`` of ours.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

import scipy.optimize
import scipy.sparse

from monostereo.errors import ConvergenceError, DataError, DegenerateGeometryError, InputError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.intersection import Intersection, intersect
from monostereo.geometry.lsq import robust_sigma_2d, schur_covariance
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis, chord_base, equivalent_pose, paper_base
from monostereo.geometry.rotation import axis_angle_from_rotation, rotation_from_axis_angle

__all__ = [
    "PairMotion",
    "SpinMotion",
    "SpinAdjustment",
    "SpinSolution",
    "pair_motions",
    "initial_motion",
    "adjust_spin",
    "reconstruct_spin",
    "paper_base_effect",
    "fixed_axis_check",
    "PrecessionAdjustment",
    "adjust_precession",
    "body_mask",
]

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


@dataclass
class SpinAdjustment:
    """The result of :func:`adjust_spin`.

    Attributes
    ----------
    motion : SpinMotion
        The adjusted spin.
    xyz : (N, 3) ndarray
        Body points (body frame, m); NaN for tracks rejected as outliers.
    inlier : (n_frames, N) bool ndarray
        Observations kept.
    rms_px : float
        RMS reprojection error of the kept observations (pixels).
    rms_px_per_frame : (n_frames,) ndarray
        The same per frame.
    sigma_axis_rad : float or None
        1-sigma of the axis direction (rad, the larger of the two), from the Schur
        complement of the normal matrix scaled by the residual variance, or from the
        sandwich covariance robust to errors correlated within a point's measurements and
        between neighbouring points of a frame (``neighbour_px``) when that is larger.
    sigma_rate : float or None
        1-sigma of the rate (rad/s) in the rate model.
    sigma_angles : (n_frames,) ndarray or None
        1-sigma of the body angles (rad; 0 for frame 0). Small turns seen through a narrow
        field of view trade the angle against the depth of the relief (the bas-relief
        ambiguity of structure from motion), so these can be much larger than the image
        noise suggests; more frames and a wider total turn shrink them.
    n_iterations : int
        Function evaluations of the final solve.
    model : str
        ``"rate"`` or ``"angles"``.
    """

    motion: SpinMotion
    xyz: np.ndarray
    inlier: np.ndarray
    rms_px: float
    rms_px_per_frame: np.ndarray
    sigma_axis_rad: float | None
    sigma_rate: float | None
    n_iterations: int
    model: str
    sigma_angles: np.ndarray | None = None


@dataclass
class SpinSolution:
    """Everything :func:`reconstruct_spin` found.

    Attributes
    ----------
    motion : SpinMotion
        The spin (lab frame).
    initial : SpinMotion or None
        The closed-form start from the essential matrices (None when the spin was given).
    pairs : list of PairMotion
        The essential-matrix pairs used.
    adjustment : SpinAdjustment or None
        The bundle adjustment (None when switched off).
    poses : list of Pose
        Equivalent poses in the body frame.
    intersection : Intersection
        Points (body frame, m) with covariance (m^2), miss distance, angle, flags.
    track_index : (M,) ndarray of int
        Which input track each intersected point is.
    paper_base : list of dict
        Per consecutive pair: the turn, the chord and the paper's base and their ratio.
    """

    motion: SpinMotion
    initial: SpinMotion | None
    pairs: list
    adjustment: SpinAdjustment | None
    poses: list
    intersection: Intersection
    track_index: np.ndarray
    paper_base: list = field(default_factory=list)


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


# --------------------------------------------------------------------------- the mask
def body_mask(image, *, background_dn: float = 8.0, limb_margin_px: int = 6, saturated_dn: float | None = None,
              saturation_margin_px: int = 3) -> np.ndarray:
    """Where features may be taken: the body (pixels above ``background_dn``, holes filled),
    eroded by ``limb_margin_px`` so that no feature sits on the silhouette, and without the
    saturated pixels (``>= saturated_dn``, grown by ``saturation_margin_px``).

    The limb is not a fixed body point: as the body turns, other surface points form it, so
    features on it would be tracked wrongly. A saturated patch is the same kind of trap: its
    edge follows the shading, which slides over the body as it turns under a fixed lamp.

    >>> img = np.zeros((9, 9), np.uint8); img[2:7, 2:7] = 100
    >>> int(body_mask(img, limb_margin_px=1).sum())
    9
    >>> img[4, 4] = 255
    >>> int(body_mask(img, limb_margin_px=1, saturated_dn=255, saturation_margin_px=0).sum())
    8
    """
    from scipy.ndimage import binary_dilation, binary_erosion, binary_fill_holes

    a = np.asarray(image)
    if a.ndim != 2:
        raise InputError(f"image has shape {a.shape}: expected a single-band (rows, cols) frame")
    for name, v in (("limb_margin_px", limb_margin_px), ("saturation_margin_px", saturation_margin_px)):
        if not (isinstance(v, (int, np.integer)) and v >= 0):
            raise InputError(f"{name} = {v!r}: expected an integer >= 0 (pixels)")
    m = binary_fill_holes(a > background_dn)
    if limb_margin_px > 0:
        m = binary_erosion(m, iterations=int(limb_margin_px))
    if saturated_dn is not None:
        sat = a >= saturated_dn
        if saturation_margin_px > 0 and sat.any():
            sat = binary_dilation(sat, iterations=int(saturation_margin_px))
        m &= ~sat
    return m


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


# --------------------------------------------------------------------------- step 3
class _Model:
    """Parameter vector <-> spin, and the residuals (pixels)."""

    def __init__(self, motion: SpinMotion, camera_pose: Pose, camera: Camera, model: str):
        self.k0 = motion.axis.direction.copy()
        self.u1, self.u2 = _perp_basis(self.k0)
        self.S0 = camera_pose.position
        self.R0 = camera_pose.rotation
        self.camera = camera
        self.camera_pose = camera_pose
        self.L = motion.L
        self.ref = motion.axis.point - self.S0  # direction of O - S0 at the start
        self.ref /= np.linalg.norm(self.ref)
        self.model = model
        self.times = motion.times
        self.scale_known = motion.scale_known
        self.n = len(motion.angles)
        self.pitch = np.asarray(camera.pixel_pitch, dtype=float)
        if model == "rate":
            self.g0 = np.array([0.0, 0.0, 0.0, motion.spin_rate])
        else:
            self.g0 = np.concatenate([[0.0, 0.0, 0.0], motion.angles[1:]])
        self.n_global = len(self.g0)

    def motion(self, g: np.ndarray) -> SpinMotion:
        k = self.k0 + g[0] * self.u1 + g[1] * self.u2
        k /= np.linalg.norm(k)
        e1 = self.ref - (self.ref @ k) * k
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(k, e1)
        O = self.S0 + self.L * (math.cos(g[2]) * e1 + math.sin(g[2]) * e2)
        if self.model == "rate":
            angles = g[3] * (self.times - self.times[0])
            rate = float(g[3])
        else:
            angles = np.concatenate([[0.0], g[3:]])
            rate = None
            if self.times is not None:
                dt = self.times - self.times[0]
                rate = float(dt @ angles / (dt @ dt))
        return SpinMotion(SpinAxis(O, k), angles, rate, self.times, self.L, self.scale_known)

    def residuals(self, x, obs_frame, obs_point, obs_xy) -> np.ndarray:
        m = self.motion(x[: self.n_global])
        X = x[self.n_global:].reshape(-1, 3)
        out = np.empty((len(obs_frame), 2))
        for i in range(self.n):
            sel = obs_frame == i
            if not np.any(sel):
                continue
            Rm = m.axis.rotation(-float(m.angles[i]))
            R = Rm @ self.R0
            S = m.axis.point + Rm @ (self.S0 - m.axis.point)
            p = (X[obs_point[sel]] - S) @ R
            out[sel] = self.camera.photo_from_camera(p) - obs_xy[sel]
        return (out / self.pitch).ravel()


def _sparsity(n_global: int, n_points: int, obs_point: np.ndarray) -> scipy.sparse.csr_matrix:
    m = len(obs_point)
    rows = np.repeat(np.arange(2 * m), n_global + 3)
    pt_cols = n_global + 3 * np.repeat(obs_point, 2)[:, None] + np.arange(3)
    g_cols = np.broadcast_to(np.arange(n_global), (2 * m, n_global))
    cols = np.concatenate([g_cols, pt_cols], axis=1).ravel()
    return scipy.sparse.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(2 * m, n_global + 3 * n_points))


def _global_covariance(J, n_global: int, n_points: int, variance: float) -> np.ndarray | None:
    """Covariance of the global parameters: the shared Schur complement over the points (None if singular)."""
    try:
        return schur_covariance(J, n_global, variance, skip_singular_points=True)
    except ConvergenceError:
        return None


def _clustered_covariance(J, fun, n_global: int, n_points: int, obs_point: np.ndarray,
                          obs_frame: np.ndarray | None = None,
                          obs_px: np.ndarray | None = None, neighbour_px: float = 0.0) -> np.ndarray | None:
    """Covariance of the global parameters robust to correlated errors: the sandwich
    ``S^-1 M S^-1 P / (P - 1)`` with the points profiled out (``s_a`` the score of
    observation a's reduced Jacobian, S their normal matrix) and

        M = sum_a sum_b K_ab s_a s_b^T,    K_ab = 1 for two observations of one point (any
        frames) and for two points of one frame less than ``neighbour_px`` apart,

    i.e. clustered by point and, with ``neighbour_px`` > 0, the spatial correlation between
    neighbouring points of a frame (Conley 1999, with the truncated kernel: the Bartlett
    kernel's down-weighting left the rate's sigma 10-20 % short on sequences with
    correlated errors; M need not be positive definite, so only the diagonal is used, never
    below that of least squares). ``obs_frame`` and
    ``obs_px`` (pixels, any origin) are the frame and image position of each observation
    (one per residual pair), ``obs_point`` its point (column block)."""
    J = scipy.sparse.csc_matrix(J)
    Jg = J[:, :n_global].toarray()
    Jp = J[:, n_global:].tocsc()
    S = np.zeros((n_global, n_global))
    red_all = np.zeros_like(Jg)
    for q in range(n_points):
        blk = Jp[:, 3 * q:3 * q + 3]
        rows = np.unique(blk.indices)
        if len(rows) == 0:
            continue
        Jx = blk[rows].toarray()
        G = Jg[rows]
        try:
            red = G - Jx @ np.linalg.solve(Jx.T @ Jx, Jx.T @ G)
        except np.linalg.LinAlgError:
            continue
        red_all[rows] = red
        S += red.T @ red
    if n_points < 10:
        return None
    s_obs = (red_all * fun[:, None]).reshape(-1, 2, n_global).sum(axis=1)  # (n_obs, n_global)
    s_pt = np.zeros((n_points, n_global))
    np.add.at(s_pt, obs_point, s_obs)
    M = s_pt.T @ s_pt
    if neighbour_px > 0 and obs_frame is not None and obs_px is not None:
        from scipy.spatial import cKDTree

        for f in np.unique(obs_frame):
            idx = np.flatnonzero(obs_frame == f)
            pairs = cKDTree(obs_px[idx]).query_pairs(neighbour_px, output_type="ndarray")
            if len(pairs) == 0:
                continue
            a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
            keep = obs_point[a] != obs_point[b]
            C = s_obs[a[keep]].T @ s_obs[b[keep]]
            M += C + C.T
    try:
        Si = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return None
    return Si @ M @ Si * (n_points / (n_points - 1))


def adjust_spin(
    xy,
    camera: Camera,
    camera_pose: Pose,
    motion: SpinMotion,
    *,
    xyz0=None,
    model: str = "rate",
    loss: str = "soft_l1",
    f_scale_px: float = 1.0,
    outlier_px: float = 2.0,
    outlier_sigmas: float = 4.0,
    max_nfev: int = 400,
    neighbour_px: float = 20.0,
    progress: Callable[[str], None] | None = None,
) -> SpinAdjustment:
    """Bundle adjustment of the spin and the body points, minimising reprojection error (px).

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Track photo coordinates (m; NaN = not observed).
    camera : Camera
        Needs ``pixel_pitch`` (residuals are in pixels).
    camera_pose : Pose
        The fixed camera in the lab.
    motion : SpinMotion
        Start values (e.g. :func:`initial_motion`); its L and scale flag are kept.
    xyz0 : (N, 3) array_like, optional
        Start points (body frame, m); default: intersection with the start poses.
    model : {"rate", "angles"}
        ``rate``: ``a_i = spin_rate (t_i - t_0)`` (needs times; the shutter is regular);
        ``angles``: a free angle per frame (irregular shutter, or no times).
    loss : str
        ``scipy.optimize.least_squares`` loss (``"linear"``, ``"soft_l1"``, ``"huber"``, ...).
    f_scale_px : float
        Soft margin of the robust loss (pixels).
    outlier_px : float
        After a first solve, observations with a reprojection error above this (pixels)
        are dropped and the problem is solved again.
    outlier_sigmas : float
        ... and those above ``outlier_sigmas`` robust sigmas (sigma = median error / sqrt(ln 4),
        the median of a 2-D Gaussian error; errors divided by the square root of their
        point's redundancy ``(2m - 3) / 2m``), and whole points whose RMS error exceeds
        ``0.6 outlier_sigmas`` sigmas (a point measured consistently on the wrong texture);
        repeated (at most 4 times) until nothing more is dropped. The last solve has the
        linear loss, so the covariance is that of least squares on the kept observations,
        scaled by their residual variance.
    max_nfev : int
        Function evaluations per solve.
    neighbour_px : float
        The sigmas are the larger of least squares' and a sandwich robust to errors
        correlated within a point (all its frames) and between the points of a frame less
        than this far apart (pixels; 0: by point only). Re-measured tracks err together
        over about two patch widths (correlation 0.2 within 5 px, 0.1 at 5-10 px in the
        rendered demo); by point alone the rate's sigma came out ~10-20 % short over 30
        noise seeds (README, Figures).
    progress : callable(str), optional
        Told about each solve.

    Returns
    -------
    SpinAdjustment

    Raises
    ------
    DataError
        Fewer than 2 tracks observed in >= 2 frames.
    ConvergenceError
        When the solver fails.

    Convention: module docstring (gauge a_0 = 0, O the foot from S0, |O - S0| = L).
    """
    xy = _check_xy(xy)
    _check_camera_pose(camera, camera_pose)
    if camera.pixel_pitch is None:
        raise InputError("adjust_spin needs Camera(..., pixel_pitch=...): residuals are in pixels")
    if model not in ("rate", "angles"):
        raise InputError(f"model = {model!r}: expected 'rate' (regular shutter, needs times) or 'angles'")
    if not (np.isscalar(neighbour_px) and np.isfinite(neighbour_px) and neighbour_px >= 0):
        raise InputError(f"neighbour_px = {neighbour_px!r}: expected a distance >= 0 (pixels; 0 = clustered by point only)")
    if model == "rate" and (motion.times is None or motion.spin_rate is None):
        raise InputError("model = 'rate' needs frame times (give times, or use model='angles')")
    n, N, _ = xy.shape
    if len(motion.angles) != n:
        raise InputError(f"motion has {len(motion.angles)} angles for {n} frames")
    seen = np.all(np.isfinite(xy), axis=2)
    if xyz0 is None:
        xyz0 = intersect(xy, motion.poses(camera_pose), camera, model="rigorous").xyz
    xyz0 = np.asarray(xyz0, dtype=float)
    if xyz0.shape != (N, 3):
        raise InputError(f"xyz0 has shape {xyz0.shape}: expected ({N}, 3)")
    usable = (seen.sum(axis=0) >= 2) & np.all(np.isfinite(xyz0), axis=1)
    if usable.sum() < 2:
        raise DataError(f"only {int(usable.sum())} tracks are seen in >= 2 frames with a finite start point: need more tracks")
    mdl = _Model(motion, camera_pose, camera, model)
    inlier = seen & usable[None, :]

    def solve(inl, x_start, loss=loss):
        pts = np.flatnonzero(inl.any(axis=0))
        remap = -np.ones(N, dtype=int)
        remap[pts] = np.arange(len(pts))
        fr, pt = np.nonzero(inl)
        obs_xy = xy[fr, pt]
        obs_point = remap[pt]
        g = x_start[: mdl.n_global]
        X = x_start[mdl.n_global:].reshape(-1, 3)[pts]
        x0 = np.concatenate([g, X.ravel()])
        sp = _sparsity(mdl.n_global, len(pts), obs_point)
        try:
            res = scipy.optimize.least_squares(
                mdl.residuals, x0, jac_sparsity=sp, method="trf", loss=loss, f_scale=f_scale_px,
                x_scale="jac", max_nfev=max_nfev, args=(fr, obs_point, obs_xy), tr_solver="lsmr",
            )
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ConvergenceError(f"the spin bundle adjustment failed ({exc}): check the tracks and the start values") from exc
        if not np.all(np.isfinite(res.x)):
            raise ConvergenceError("the spin bundle adjustment diverged (non-finite parameters): give better start values")
        full = np.full((N, 3), np.nan)
        full[pts] = res.x[mdl.n_global:].reshape(-1, 3)
        return res, fr, pt, full, pts

    x_start = np.concatenate([mdl.g0, np.where(np.isfinite(xyz0), xyz0, 0.0).ravel()])
    res, fr, pt, X, pts = solve(inlier, x_start)
    if progress is not None:
        progress(f"first solve: {res.nfev} evaluations, cost {res.cost:.4g}")
    for rnd in range(4):
        r = res.fun.reshape(-1, 2)
        # errors normalised by the redundancy of their point ((2m - 3) / 2m for m observations):
        # a point seen twice fits its 4 coordinates with 3 unknowns and shows little error
        m_obs = np.bincount(pt, minlength=N)[pt]
        e = np.hypot(r[:, 0], r[:, 1]) / np.sqrt(np.clip((2 * m_obs - 3) / (2 * m_obs), 0.1, 1.0))
        ref = e[m_obs >= 3] if np.any(m_obs >= 3) else e
        sigma = robust_sigma_2d(ref)
        thr = min(outlier_px, outlier_sigmas * sigma) if sigma > 0 else outlier_px
        bad = e > thr
        # whole points whose RMS error is large: measured on the wrong texture in every frame
        per_point = np.bincount(pt, weights=e**2, minlength=N) / np.maximum(np.bincount(pt, minlength=N), 1)
        bad_point = np.sqrt(per_point) > min(outlier_px, 0.6 * outlier_sigmas * sigma * math.sqrt(2.0))
        bad |= bad_point[pt]
        if not np.any(bad):
            break
        inlier = inlier.copy()
        inlier[fr[bad], pt[bad]] = False
        inlier &= (inlier.sum(axis=0) >= 2)[None, :]
        x_start = np.concatenate([res.x[: mdl.n_global], np.where(np.isfinite(X), X, 0.0).ravel()])
        res, fr, pt, X, pts = solve(inlier, x_start)
        if progress is not None:
            progress(f"after dropping {int(bad.sum())} outliers (> {thr:.3g} px): {res.nfev} evaluations, "
                     f"cost {res.cost:.4g}")
    if loss != "linear":
        # least squares on the kept observations: the covariance below is its own
        x_start = np.concatenate([res.x[: mdl.n_global], np.where(np.isfinite(X), X, 0.0).ravel()])
        res, fr, pt, X, pts = solve(inlier, x_start, loss="linear")
    r = res.fun.reshape(-1, 2)
    e2 = (r**2).sum(axis=1)
    rms = float(math.sqrt(e2.mean()))
    per = np.array([math.sqrt(e2[fr == i].mean()) if np.any(fr == i) else math.nan for i in range(n)])
    dof = max(res.fun.size - res.x.size, 1)
    variance = float((res.fun**2).sum() / dof)
    cov = _global_covariance(res.jac, mdl.n_global, len(pts), variance)
    if cov is not None:
        # the errors of one point's measurements are correlated (one template, one piece of
        # surface): the covariance robust to that (clustered by point) when it is larger
        # ... and across neighbouring points of one frame (their patches overlap and see the
        # same shading): a spatial kernel over the points within neighbour_px of each other
        cl = _clustered_covariance(res.jac, res.fun, mdl.n_global, len(pts), np.searchsorted(pts, pt), fr,
                                   xy[fr, pt] / mdl.pitch,
                                   neighbour_px)
        if cl is not None:
            cov = np.where(np.eye(len(cov), dtype=bool), np.maximum(np.diag(cov), np.diag(cl)), cov)
    sig_axis = sig_rate = sig_angles = None
    if cov is not None:
        sig_axis = float(math.sqrt(max(cov[0, 0], cov[1, 1])))
        if model == "rate":
            sig_rate = float(math.sqrt(cov[3, 3]))
            sig_angles = sig_rate * np.abs(motion.times - motion.times[0])
        else:
            sig_angles = np.concatenate([[0.0], np.sqrt(np.diag(cov)[3:])])
    X[~inlier.any(axis=0)] = np.nan
    return SpinAdjustment(mdl.motion(res.x[: mdl.n_global]), X, inlier, rms, per, sig_axis, sig_rate, int(res.nfev),
                          model, sig_angles)


# --------------------------------------------------------------------------- fixed-axis check
def fixed_axis_check(xy, camera: Camera, camera_pose: Pose, adjustment: SpinAdjustment, *,
                     max_sigmas: float = 4.0, _halves: bool = False) -> dict | None:
    """Is the axis the same in the first and the second half of the sequence?

    The spin is adjusted again on frames ``0..m`` and ``m..n-1`` (``m = n // 2``, the
    observations the full adjustment kept, the rate model when it has times), starting from
    the full solution. A body whose axis precesses, or that nutates, shows two axes further
    apart than their sigmas allow: ``consistent`` is False when the angle between them, or
    the difference of the two rates, exceeds ``max_sigmas`` combined sigmas.

    Returns None with fewer than 6 frames (two halves of 3). Angles in degrees, rates deg/s.

    Convention: module docstring; the axes are lab directions.
    """
    xy = _check_xy(xy)
    n = xy.shape[0]
    if n < 6:
        return None
    m0 = adjustment.motion
    model = adjustment.model
    obs = np.where(adjustment.inlier[..., None], xy, np.nan)
    halves = []
    for frames in (np.arange(0, n // 2 + 1), np.arange(n // 2, n)):
        sub = obs[frames]
        keep = np.sum(np.all(np.isfinite(sub), axis=2), axis=0) >= 2
        t = None if m0.times is None else m0.times[frames]
        a = m0.angles[frames] - m0.angles[frames[0]]
        # the body frame of the half is the lab frame at its first frame: the same axis line
        start = SpinMotion(m0.axis, a, m0.spin_rate, t, m0.L, m0.scale_known)
        try:
            adj = adjust_spin(sub[:, keep], camera, camera_pose, start, model=model if t is not None else "angles",
                              max_nfev=100)
        except (DataError, ConvergenceError):
            return None
        halves.append(adj)
    (h1, h2) = halves
    k1, k2 = h1.motion.axis.direction, h2.motion.axis.direction
    if _halves:  # for adjust_precession's start: the two axes and the time between the halves' middles
        mid = [float(np.mean(m0.times[f])) if m0.times is not None else float(np.mean(f))
               for f in (np.arange(0, n // 2 + 1), np.arange(n // 2, n))]
        return k1, k2, mid[1] - mid[0]
    drift = angle_between(k1, k2)
    s_axis = None if h1.sigma_axis_rad is None or h2.sigma_axis_rad is None else math.hypot(h1.sigma_axis_rad,
                                                                                             h2.sigma_axis_rad)
    r1, r2 = h1.motion.spin_rate, h2.motion.spin_rate
    s_rate = None if h1.sigma_rate is None or h2.sigma_rate is None else math.hypot(h1.sigma_rate, h2.sigma_rate)
    axis_ok = s_axis is None or drift <= max_sigmas * s_axis
    rate_ok = s_rate is None or r1 is None or r2 is None or abs(r2 - r1) <= max_sigmas * s_rate
    return {
        "frames": [[0, n // 2], [n // 2, n - 1]],
        "axis_drift_deg": math.degrees(drift),
        "axis_drift_sigma_deg": None if s_axis is None else math.degrees(s_axis),
        "rate_halves_deg_s": [None if r is None else math.degrees(r) for r in (r1, r2)],
        "rate_difference_sigma_deg_s": None if s_rate is None else math.degrees(s_rate),
        "rms_px_halves": [h1.rms_px, h2.rms_px],
        "max_sigmas": max_sigmas,
        "consistent": bool(axis_ok and rate_ok),
    }


# --------------------------------------------------------------------------- steady precession
@dataclass
class PrecessionAdjustment:
    """The result of :func:`adjust_precession`: ``B(t) = R_p(Omega t) R_k0(omega t)`` about
    the fixed point ``spin_axis.point`` (the body frame is the lab frame at t = t_0).

    Attributes
    ----------
    spin_axis : SpinAxis
        k0 (lab direction at t_0) through the fixed point C of the motion (m).
    spin_rate, precession_rate : float
        omega and Omega (rad/s).
    precession_axis : (3,) ndarray
        p (unit, lab frame).
    sigma_spin_rate, sigma_precession_rate : float or None
        1-sigma (rad/s), as :attr:`SpinAdjustment.sigma_rate` (the larger of least squares'
        and the sandwich clustered by point and neighbours).
    sigma_spin_axis_rad, sigma_precession_axis_rad : float or None
        1-sigma of the directions (rad, the larger of the two tilts).
    xyz : (N, 3) ndarray
        Body points (body frame, m); NaN where not used.
    rms_px : float
        RMS reprojection error of the observations (pixels, as :attr:`SpinAdjustment.rms_px`).
    n_iterations : int
        Function evaluations.
    times : (n,) ndarray
        Frame times (s).

    Convention: lab frame; ``X_lab = C + B(t - t_0) (X_b - C)``
    (:func:`~monostereo.geometry.rotating_body.precessing_body_rotation`).
    """

    spin_axis: SpinAxis
    spin_rate: float
    precession_axis: np.ndarray
    precession_rate: float
    sigma_spin_rate: float | None
    sigma_precession_rate: float | None
    sigma_spin_axis_rad: float | None
    sigma_precession_axis_rad: float | None
    xyz: np.ndarray
    rms_px: float
    n_iterations: int
    times: np.ndarray

    def body_rotations(self) -> np.ndarray:
        """B of every frame (n, 3, 3), lab from body."""
        from monostereo.geometry.rotating_body import precessing_body_rotation

        return precessing_body_rotation(self.spin_axis.direction, self.spin_rate, self.precession_axis,
                                        self.precession_rate, self.times - self.times[0])

    def poses(self, camera_pose: Pose) -> list[Pose]:
        """The equivalent poses of the frames in the body frame."""
        from monostereo.geometry.rotating_body import equivalent_pose_from_body_rotation

        return [equivalent_pose_from_body_rotation(camera_pose, b, self.spin_axis.point) for b in self.body_rotations()]

    def summary(self) -> dict:
        """Plain numbers for JSON (degrees at the edge)."""
        deg = (lambda v: None if v is None else math.degrees(v))
        return {"spin_axis_point_m": self.spin_axis.point.tolist(), "spin_axis_direction": self.spin_axis.direction.tolist(),
                "spin_rate_deg_s": math.degrees(self.spin_rate), "spin_rate_sigma_deg_s": deg(self.sigma_spin_rate),
                "precession_axis": self.precession_axis.tolist(),
                "precession_axis_sigma_deg": deg(self.sigma_precession_axis_rad),
                "precession_rate_deg_s": math.degrees(self.precession_rate),
                "precession_rate_sigma_deg_s": deg(self.sigma_precession_rate), "rms_px": self.rms_px}


def adjust_precession(xy, camera: Camera, camera_pose: Pose, adjustment: SpinAdjustment, *,
                      precession_axis=None, precession_rate: float | None = None, neighbour_px: float = 20.0,
                      max_nfev: int = 200) -> PrecessionAdjustment:
    """Bundle adjustment of a steadily precessing spin from a fixed-axis adjustment.

    Parameters (8 global): the spin axis k0 (2 tilts), the azimuth of the axis line about
    the camera (1, gauge ``|O - S0| = L`` as :func:`adjust_spin`), the fixed point's offset
    along it (1, m), omega (1), the precession axis p (2 tilts) and Omega (1); and the body
    points. The observations are those ``adjustment`` kept (``inlier``), linear loss.

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Track photo coordinates (m), as given to :func:`adjust_spin`.
    camera, camera_pose
        As :func:`adjust_spin`.
    adjustment : SpinAdjustment
        A fixed-axis adjustment with times (its axis, rate and points are the start).
    precession_axis : (3,) array_like, optional
        Start of p (lab frame). Default: ``(cos b) k + (sin b) k1 x k2 / |k1 x k2|`` with
        b = 45 deg and k1, k2 the axes of the two halves (:func:`fixed_axis_check`): the
        spin axis cones about p, so it moves normal to the plane of p and k.
    precession_rate : float, optional
        Start of Omega (rad/s). Default: the halves' axis drift per unit time / sin(b).
    neighbour_px, max_nfev
        As :func:`adjust_spin`.

    Raises
    ------
    InputError
        Without times, or a start axis of zero length.
    ConvergenceError
        When the solver fails.

    Notes
    -----
    A short arc of the cone (Omega times the sequence's length, a few degrees) determines p
    and Omega only weakly: read their sigmas.

    Convention: module docstring; :class:`PrecessionAdjustment`.
    """
    xy = _check_xy(xy)
    _check_camera_pose(camera, camera_pose)
    m0 = adjustment.motion
    if m0.times is None or m0.spin_rate is None:
        raise InputError("adjust_precession needs frame times (an adjustment with times)")
    n, N, _ = xy.shape
    t = m0.times - m0.times[0]
    k_start = m0.axis.direction
    if precession_axis is None or precession_rate is None:
        chk = fixed_axis_check(xy, camera, camera_pose, adjustment, max_sigmas=math.inf, _halves=True)
        if chk is None:
            raise DataError("adjust_precession needs >= 6 frames (two halves of 3) to start without precession_axis and "
                            "precession_rate")
        k1, k2, dt = chk
        c = np.cross(k1, k2)
        b = math.radians(45.0)
        if precession_axis is None:
            perp = c / np.linalg.norm(c) if np.linalg.norm(c) > 1e-12 else _perp_basis(k_start)[0]
            precession_axis = math.cos(b) * k_start + math.sin(b) * perp
        if precession_rate is None:
            precession_rate = math.asin(min(1.0, float(np.linalg.norm(c)))) / dt / math.sin(b)
    p0 = np.asarray(precession_axis, dtype=float)
    if p0.shape != (3,) or not np.all(np.isfinite(p0)) or np.linalg.norm(p0) == 0:
        raise InputError(f"precession_axis = {p0.tolist()}: expected a finite non-zero 3-vector (lab frame)")
    p0 = p0 / np.linalg.norm(p0)
    q1, q2 = _perp_basis(p0)
    mdl = _Model(m0, camera_pose, camera, "rate")
    S0, R0 = mdl.S0, mdl.R0
    inl = adjustment.inlier & np.all(np.isfinite(adjustment.xyz), axis=1)[None, :]
    pts = np.flatnonzero(inl.any(axis=0))
    fr, pt = np.nonzero(inl[:, pts])
    obs_xy = xy[fr, pts[pt]]

    def unpack(g):
        mo = mdl.motion(np.array([g[0], g[1], g[2], g[4]]))
        k = mo.axis.direction
        C = mo.axis.point + g[3] * k
        p = p0 + g[5] * q1 + g[6] * q2
        return k, C, float(g[4]), p / np.linalg.norm(p), float(g[7])

    def fun(x):
        k, C, w, p, W = unpack(x[:8])
        X = x[8:].reshape(-1, 3)
        out = np.empty((len(fr), 2))
        for i in range(n):
            sel = fr == i
            if not np.any(sel):
                continue
            B = rotation_from_axis_angle(p, W * t[i]) @ rotation_from_axis_angle(k, w * t[i])
            S = C + B.T @ (S0 - C)
            out[sel] = camera.photo_from_camera((X[pt[sel]] - S) @ (B.T @ R0)) - obs_xy[sel]
        return (out / mdl.pitch).ravel()

    x0 = np.concatenate([[0.0, 0.0, 0.0, 0.0, m0.spin_rate, 0.0, 0.0, float(precession_rate)],
                         adjustment.xyz[pts].ravel()])
    sp = _sparsity(8, len(pts), pt)
    try:
        res = scipy.optimize.least_squares(fun, x0, jac_sparsity=sp, method="trf", x_scale="jac", max_nfev=max_nfev,
                                           tr_solver="lsmr")
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ConvergenceError(f"the precession bundle adjustment failed ({exc}): check the start values") from exc
    if not np.all(np.isfinite(res.x)):
        raise ConvergenceError("the precession bundle adjustment diverged: give precession_axis and precession_rate")
    k, C, w, p, W = unpack(res.x[:8])
    dof = max(res.fun.size - res.x.size, 1)
    cov = _global_covariance(res.jac, 8, len(pts), float((res.fun**2).sum() / dof))
    if cov is not None:
        cl = _clustered_covariance(res.jac, res.fun, 8, len(pts), pt, fr, obs_xy / mdl.pitch, neighbour_px)
        if cl is not None:
            cov = np.where(np.eye(8, dtype=bool), np.maximum(np.diag(cov), np.diag(cl)), cov)
    sd = None if cov is None else np.sqrt(np.abs(np.diag(cov)))
    X = np.full((N, 3), np.nan)
    X[pts] = res.x[8:].reshape(-1, 3)
    return PrecessionAdjustment(
        SpinAxis(C, k), w, p, W,
        None if sd is None else float(sd[4]), None if sd is None else float(sd[7]),
        None if sd is None else float(max(sd[0], sd[1])),
        None if sd is None else float(max(sd[5], sd[6]) / np.linalg.norm(p0 + res.x[5] * q1 + res.x[6] * q2)),
        X, float(math.sqrt(np.mean(res.fun**2) * 2)), int(res.nfev), m0.times.copy())


# --------------------------------------------------------------------------- the paper's base
def paper_base_effect(motion: SpinMotion) -> list[dict]:
    """For each consecutive frame pair: the turn, the chord ``2 L sin(a/2)`` and the paper's
    ``2 L tan(a/2)`` (Gospodinov 2021, eq. 1) and their ratio ``sec(a/2)``, which is the
    factor by which a pair reconstruction scaled with the paper's base is too large.

    >>> from monostereo.geometry.rotating_body import SpinAxis
    >>> m = SpinMotion(SpinAxis([0, 0, -4.0], [0, 1, 0]), np.radians([0.0, 20.0]), None, None, 4.0, True)
    >>> round(paper_base_effect(m)[0]["scale_error"], 6)
    0.015427
    """
    out = []
    for i in range(len(motion.angles) - 1):
        a = abs(float(motion.angles[i + 1] - motion.angles[i]))
        if a <= 0 or a >= math.pi:
            continue
        c = float(chord_base(motion.L, a))
        p = float(paper_base(motion.L, a))
        out.append({"i": i, "j": i + 1, "turn_deg": math.degrees(a), "chord_base_m": c, "paper_base_m": p,
                    "ratio": p / c, "scale_error": p / c - 1.0})
    return out


# --------------------------------------------------------------------------- step 4
def reconstruct_spin(
    xy,
    camera: Camera,
    *,
    camera_pose: Pose | None = None,
    times=None,
    L: float | None = None,
    axis: SpinAxis | None = None,
    spin_rate: float | None = None,
    angles=None,
    adjust: bool = True,
    model: str | None = None,
    max_gap: int = 2,
    threshold_px: float = 1.0,
    sigma_px: float = 0.3,
    outlier_px: float = 2.0,
    min_angle_rad: float = math.radians(1.0),
    min_observations: int = 2,
    start: SpinMotion | None = None,
    max_nfev: int = 400,
    progress: Callable[[str], None] | None = None,
) -> SpinSolution:
    """The spin and the body points from tracks of one fixed camera.

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Track photo coordinates (m, distortion present; NaN = not observed), e.g.
        ``match_tracks(...).photo_xy(camera)``.
    camera : Camera
        Calibrated camera (needs ``pixel_pitch``).
    camera_pose : Pose, optional
        The fixed camera in the lab (default: at the origin, axes of the lab).
    times : (n_frames,) array_like, optional
        Frame times (s): the rate, and the regular-shutter model.
    L : float, optional
        Distance (m) from the camera centre to the spin axis: the scale. None -> relative
        units (L = 1); with a known ``axis`` L is taken from it.
    axis : SpinAxis, optional
        A known axis (lab frame). With ``spin_rate`` (and times) or ``angles`` the spin is
        known and the points are intersected directly (the paper's case); the bundle
        adjustment still refines it when ``adjust`` is true.
    spin_rate : float, optional
        Known rate (rad/s); needs ``times``.
    angles : (n_frames,) array_like, optional
        Known body angles since frame 0 (rad).
    adjust : bool
        Run :func:`adjust_spin`.
    model : {"rate", "angles"}, optional
        Bundle-adjustment model; default ``rate`` with times, else ``angles``.
    max_gap, threshold_px
        As :func:`pair_motions`.
    sigma_px : float
        Image-measurement sigma (pixels) for the point covariance.
    outlier_px : float
        As :func:`adjust_spin`.
    min_angle_rad : float
        Points with a smaller intersection angle are flagged near-parallel.
    min_observations : int
        Tracks seen (after outlier rejection) in fewer frames are not intersected. With 2
        frames a mismatch along the epipolar line cannot be detected; 3 removes most of
        the gross errors of SIFT tracks (docs/spin.md).
    start : SpinMotion, optional
        Start the bundle adjustment from this spin (e.g. a previous solution, with tracks
        re-measured by :func:`monostereo.spin.refine.refine_tracks`) instead of the closed
        form; its L and scale flag are kept. Not with ``axis``.
    max_nfev : int
        As :func:`adjust_spin` (a first pass before a re-measurement needs fewer).
    progress : callable(str), optional

    Returns
    -------
    SpinSolution

    Raises
    ------
    DataError, DegenerateGeometryError, ConvergenceError, InputError
        See the steps; a DegenerateGeometryError also when fewer than 10 % of the points
        intersect at ``min_angle_rad`` or more (the body turns too little between frames).

    Convention: module docstring; points in the body frame (= lab frame at frame 0).
    """
    xy = _check_xy(xy)
    if not (isinstance(min_observations, (int, np.integer)) and 2 <= min_observations <= xy.shape[0]):
        raise InputError(f"min_observations = {min_observations!r}: expected an integer in 2..{xy.shape[0]} (the frames)")
    if camera_pose is None:
        camera_pose = Pose(np.zeros(3), np.eye(3))
    _check_camera_pose(camera, camera_pose)
    n = xy.shape[0]
    t = _check_times(times, n)
    _check_L(L)
    say = progress or (lambda _msg: None)
    pairs: list = []
    initial = None
    if start is not None:
        if not isinstance(start, SpinMotion) or len(start.angles) != n:
            raise InputError(f"start must be a SpinMotion with {n} angles (one per frame), got {type(start).__name__}")
        if axis is not None or spin_rate is not None or angles is not None:
            raise InputError("start is a whole spin: give it without axis, spin_rate or angles")
        motion = start
    elif axis is not None:
        if not isinstance(axis, SpinAxis):
            raise InputError(f"axis is a {type(axis).__name__}: give a SpinAxis (lab frame)")
        if angles is not None:
            a = np.asarray(angles, dtype=float)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise InputError(f"angles have shape {a.shape}: expected {n} finite angles (rad)")
            a = a - a[0]
            rate = None if t is None else float((t - t[0]) @ a / ((t - t[0]) @ (t - t[0])))
        elif spin_rate is not None:
            if t is None:
                raise InputError("a known spin_rate needs the frame times (times=...)")
            rate = float(spin_rate)
            a = rate * (t - t[0])
        else:
            raise InputError("a known axis needs spin_rate (with times) or angles; or give neither to estimate the spin")
        k = axis.direction
        rel = camera_pose.position - axis.point
        O = axis.point + (rel @ k) * k
        L_axis = float(np.linalg.norm(camera_pose.position - O))
        if L_axis <= 0:
            raise DegenerateGeometryError("the camera centre is on the given axis (L = 0): there is no base")
        motion = SpinMotion(SpinAxis(O, k), a, rate, t, L_axis, True)
    else:
        if spin_rate is not None or angles is not None:
            raise InputError("spin_rate/angles without an axis: give the axis too, or give neither to estimate the spin")
        pairs = pair_motions(xy, camera, max_gap=max_gap, threshold_px=threshold_px)
        say(f"{len(pairs)} essential matrices")
        initial = motion = initial_motion(pairs, n, camera_pose, times=t, L=L)
    adjustment = None
    if adjust:
        mdl = model or ("rate" if motion.spin_rate is not None and t is not None else "angles")
        adjustment = adjust_spin(xy, camera, camera_pose, motion, model=mdl, outlier_px=outlier_px, max_nfev=max_nfev,
                                 progress=progress)
        motion = adjustment.motion
        obs = np.where(adjustment.inlier[..., None], xy, np.nan)
    else:
        obs = xy
    poses = motion.poses(camera_pose)
    keep = np.flatnonzero(np.sum(np.all(np.isfinite(obs), axis=2), axis=0) >= min_observations)
    if len(keep) == 0:
        raise DataError(
            f"no track is observed in {min_observations} or more frames: nothing to intersect; lower "
            "min_observations or match more frames (max_gap)"
        )
    sigma = float(sigma_px) * camera.pitch_m if camera.pixel_pitch is not None else None
    inter = intersect(obs[:, keep], poses, camera, model="optimal", sigma=sigma, min_angle_rad=min_angle_rad)
    good = np.mean(inter.angle >= min_angle_rad)
    if good < 0.1:
        raise DegenerateGeometryError(
            f"only {100 * good:.0f} % of the points intersect at >= {math.degrees(min_angle_rad):.2g} deg: the body "
            "turns too little between the frames (or the camera is near the axis); use frames further apart in angle"
        )
    return SpinSolution(motion, initial, pairs, adjustment, poses, inter, keep, paper_base_effect(motion))
