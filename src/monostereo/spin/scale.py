"""The scale of a spin solution from a known length on the body.

One fixed camera sees the turning body only up to a similarity: every length of
:func:`~monostereo.spin.reconstruct.reconstruct_spin` is in units of L (the camera-to-axis
distance) unless L is given. A known distance between two body points fixes it as well:
the two ends are picked as pixels of one frame, each is the reconstructed point whose track
is nearest to its pixel in that frame, and the solution is scaled about the camera centre
S0 so that ``|A - B|`` equals the length. Scaling about S0 keeps the gauge of the solution
(O the foot of the perpendicular from S0, ``|O - S0| = L``) and maps every equivalent pose
``S_i = O + R_k(-a_i)(S0 - O)`` to the pose of the scaled axis; the angles, the rate and the
axis direction do not change.

The sigma of the scale comes from the covariances of the two points (independent, i.e.
without their correlation through the common spin): with ``d = |A - B|`` and
``u = (A - B) / d``, ``sigma_d^2 = u^T (C_A + C_B) u`` and the relative sigma of the scale
is ``sigma_d / d``.

Convention: body frame = lab frame at frame 0 (m, or units of L); pixels (col, row) with
row down and the origin at the centre of the top-left pixel; the scale is applied about the
camera centre S0 (lab frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from monostereo.errors import DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis
from monostereo.spin.motion import SpinMotion
from monostereo.spin.reconstruct import SpinSolution, paper_base_effect

__all__ = ["KnownLength", "locate_point", "scale_solution", "apply_known_length", "check_ends_near_tracks"]


@dataclass(frozen=True)
class KnownLength:
    """What :func:`apply_known_length` found and did.

    Attributes
    ----------
    length_m : float
        The given length (m).
    measured : float
        ``|A - B|`` of the solution before scaling (m when the scale was known, else units of L).
    sigma_measured : float or None
        Its 1-sigma (same unit), from the points' covariances; None without covariance.
    points : (2,) ndarray of int
        Indices of A and B into ``solution.intersection`` (and ``track_index``).
    tracks : (2,) ndarray of int
        The input tracks of A and B.
    pixel_distance_px : (2,) ndarray
        Distance of each given pixel from its track in the frame (px).
    applied : bool
        True when the length set the scale; False when the solution was already metric
        (L given) and the length is only a check.
    factor : float
        The factor the solution was scaled by about S0 (1 when not applied).
    scale_sigma_rel : float or None
        Relative 1-sigma of the scale from the two points (``sigma_measured / measured``).
    """

    length_m: float
    measured: float
    sigma_measured: float | None
    points: np.ndarray
    tracks: np.ndarray
    pixel_distance_px: np.ndarray
    applied: bool
    factor: float
    scale_sigma_rel: float | None

    def summary(self) -> dict:
        """Plain numbers for JSON: with ``applied`` the scale and its sigma, else the check."""
        d = {"length_m": self.length_m, "tracks": self.tracks.tolist(),
             "pixel_distance_px": self.pixel_distance_px.tolist(), "applied": self.applied,
             "scale_sigma_rel": self.scale_sigma_rel}
        if self.applied:
            d.update({"measured_units_of_L": self.measured, "factor": self.factor})
        else:
            diff = self.measured - self.length_m
            d.update({"measured_m": self.measured, "sigma_m": self.sigma_measured, "difference_m": diff,
                      "difference_percent": 100.0 * diff / self.length_m,
                      "difference_sigmas": None if not self.sigma_measured else diff / self.sigma_measured})
        return d


def _check_pixel(name: str, px, camera: Camera) -> np.ndarray:
    p = np.asarray(px, dtype=float)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise InputError(f"{name} = {px!r}: expected a finite pixel [col, row]")
    if camera.image_size is not None:
        w, h = camera.image_size
        if not (-0.5 <= p[0] <= w - 0.5 and -0.5 <= p[1] <= h - 0.5):
            raise InputError(
                f"{name} = {p.tolist()} px is outside the {w} x {h} px image: give [col, row] with "
                f"-0.5 <= col <= {w - 0.5} and -0.5 <= row <= {h - 0.5}"
            )
    return p


def locate_point(solution: SpinSolution, xy, camera: Camera, frame: int, pixel, *, tolerance_px: float = 3.0,
                 name: str = "pixel") -> tuple[int, float]:
    """The reconstructed point whose track is nearest to ``pixel`` in ``frame``.

    Parameters
    ----------
    solution : SpinSolution
    xy : (n_frames, N, 2) array_like
        The track photo coordinates given to :func:`reconstruct_spin` (m; NaN = not observed).
    camera : Camera
    frame : int
        Frame index (0-based).
    pixel : (2,) array_like
        (col, row) in px.
    tolerance_px : float
        The track must be observed within this distance (px) of the pixel in the frame.
    name : str
        The name of the pixel in error messages (e.g. ``"scale.a_px"``).

    Returns
    -------
    (int, float)
        The index into ``solution.intersection`` and the pixel distance (px).

    Raises
    ------
    InputError
        Bad frame, pixel or tolerance (the value named).
    DataError
        No unflagged point observed in the frame within ``tolerance_px`` (names the pixel
        and the distance to the nearest one).

    Convention: pixel (col, row), row down, origin at the centre of the top-left pixel.
    """
    xy = np.asarray(xy, dtype=float)
    if not (isinstance(frame, (int, np.integer)) and 0 <= frame < xy.shape[0]):
        raise InputError(f"frame = {frame!r}: expected a frame index 0..{xy.shape[0] - 1}")
    if not (np.isscalar(tolerance_px) and np.isfinite(tolerance_px) and tolerance_px > 0):
        raise InputError(f"tolerance_px = {tolerance_px!r}: expected a positive distance (px)")
    p = _check_pixel(name, pixel, camera)
    inter = solution.intersection
    obs = xy[frame, solution.track_index]
    cand = np.flatnonzero(inter.ok & np.all(np.isfinite(obs), axis=1))
    if len(cand) == 0:
        raise DataError(f"{name} = {p.tolist()}: no reconstructed point is observed in frame {frame}; pick another frame")
    colrow = camera.pixel_from_photo(obs[cand])
    dist = np.hypot(*(colrow - p).T)
    j = int(np.argmin(dist))
    if dist[j] > tolerance_px:
        raise DataError(
            f"{name} = {p.tolist()} in frame {frame}: the nearest reconstructed point (track "
            f"{int(solution.track_index[cand[j]])} at {np.round(colrow[j], 1).tolist()}) is {dist[j]:.1f} px away, "
            f"more than the tolerance {tolerance_px:g} px; pick a pixel on a tracked feature (03_points.ply, "
            "track) or raise the tolerance"
        )
    return int(cand[j]), float(dist[j])


def scale_solution(solution: SpinSolution, camera_pose: Pose, factor: float, *, scale_known: bool = True) -> SpinSolution:
    """The solution scaled by ``factor`` about the camera centre S0 (lengths, L, covariances).

    >>> from monostereo.geometry.intersection import Intersection
    >>> m = SpinMotion(SpinAxis([0, 0, -1.0], [0, 1, 0]), np.array([0.0, 0.1]), None, None, 1.0, False)
    >>> inter = Intersection(np.array([[0.0, 0, -1.2]]), None, np.zeros(1), np.ones(1), np.zeros(1, int),
    ...                      np.zeros(1), "optimal")
    >>> sol = SpinSolution(m, None, [], None, [], inter, np.array([0]))
    >>> s = scale_solution(sol, Pose(np.zeros(3), np.eye(3)), 4.0)
    >>> s.motion.L, s.motion.axis.point.tolist(), s.intersection.xyz.tolist(), s.motion.scale_known
    (4.0, [0.0, 0.0, -4.0], [[0.0, 0.0, -4.8]], True)

    Convention: module docstring (about S0, lab = body frame at frame 0).
    """
    if not (np.isscalar(factor) and np.isfinite(factor) and factor > 0):
        raise InputError(f"factor = {factor!r}: expected a positive scale factor")
    f = float(factor)
    S0 = camera_pose.position

    def motion(m: SpinMotion | None) -> SpinMotion | None:
        if m is None:
            return None
        ax = SpinAxis(S0 + f * (m.axis.point - S0), m.axis.direction)
        return SpinMotion(ax, m.angles, m.spin_rate, m.times, m.L * f, scale_known)

    mot = motion(solution.motion)
    inter = solution.intersection
    inter = replace(inter, xyz=S0 + f * (inter.xyz - S0),
                    covariance=None if inter.covariance is None else inter.covariance * f * f,
                    miss_distance=inter.miss_distance * f)
    adj = solution.adjustment
    if adj is not None:
        adj = replace(adj, motion=mot, xyz=S0 + f * (adj.xyz - S0))
    return replace(solution, motion=mot, initial=motion(solution.initial), adjustment=adj,
                   poses=mot.poses(camera_pose), intersection=inter, paper_base=paper_base_effect(mot))


def apply_known_length(solution: SpinSolution, xy, camera: Camera, camera_pose: Pose, *, length: float, frame: int,
                       a_px, b_px, tolerance_px: float = 3.0,
                       names: tuple[str, str] = ("a_px", "b_px")) -> tuple[SpinSolution, KnownLength]:
    """Scale a solution so that two body points picked in one frame are ``length`` apart.

    Parameters
    ----------
    solution : SpinSolution
        From :func:`reconstruct_spin`.
    xy : (n_frames, N, 2) array_like
        The track photo coordinates given to it (m).
    camera, camera_pose : Camera, Pose
        As given to it.
    length : float
        The true distance of the two body points (m), > 0.
    frame : int
        The frame the pixels are in (0-based).
    a_px, b_px : (2,) array_like
        The two ends, (col, row) px; each is located by :func:`locate_point`.
    tolerance_px : float
        As :func:`locate_point`.
    names : (str, str)
        The names of the pixels in error messages.

    Returns
    -------
    (SpinSolution, KnownLength)
        Without a known scale (``solution.motion.scale_known`` false) the solution scaled
        about S0 by ``length / |A - B|``, metric; with a known scale (L given) the solution
        unchanged and the length as a consistency check (``KnownLength.applied`` false).

    Raises
    ------
    InputError
        A non-positive length, a bad frame or pixel (the value named).
    DataError
        No point near a pixel, or both pixels on the same point.

    Convention: module docstring.
    """
    if not (np.isscalar(length) and np.isfinite(length) and length > 0):
        raise InputError(f"known length = {length!r} m: expected a positive length (m)")
    ia, da = locate_point(solution, xy, camera, frame, a_px, tolerance_px=tolerance_px, name=names[0])
    ib, db = locate_point(solution, xy, camera, frame, b_px, tolerance_px=tolerance_px, name=names[1])
    if ia == ib:
        raise DataError(
            f"{names[0]} = {list(a_px)} and {names[1]} = {list(b_px)} in frame {frame} are both nearest to track "
            f"{int(solution.track_index[ia])}: pick two distinct, well-separated points"
        )
    inter = solution.intersection
    v = inter.xyz[ia] - inter.xyz[ib]
    d = float(np.linalg.norm(v))
    if not (np.isfinite(d) and d > 0):
        raise DataError(f"the points of {names[0]} and {names[1]} coincide (|A - B| = {d}): pick two distinct points")
    sigma = None
    if inter.covariance is not None:
        u = v / d
        sigma = float(math.sqrt(max(u @ (inter.covariance[ia] + inter.covariance[ib]) @ u, 0.0)))
    rel = None if sigma is None else sigma / d
    pts = np.array([ia, ib])
    tracks = solution.track_index[pts].astype(int)
    dpx = np.array([da, db])
    if solution.motion.scale_known:
        return solution, KnownLength(float(length), d, sigma, pts, tracks, dpx, False, 1.0, rel)
    factor = float(length) / d
    return scale_solution(solution, camera_pose, factor), KnownLength(float(length), d, sigma, pts, tracks, dpx,
                                                                       True, factor, rel)


def check_ends_near_tracks(colrow_frame, ends: dict, tolerance_px: float, *, frame: int, label: str = "") -> None:
    """Before the estimation: a DataError when no track at all is observed within
    ``tolerance_px`` of an end of the known length in its frame (the reconstructed points are
    a subset of these tracks; :func:`apply_known_length` checks those).

    ``colrow_frame`` (N, 2) are the tracks' pixels [col, row] in that frame (NaN: absent),
    ``ends`` maps the name of each end (for the message, e.g. ``"scale.a_px"``) to its pixel.

    >>> check_ends_near_tracks(np.array([[10.0, 10.0]]), {"a": (11.0, 10.0)}, 3.0, frame=0)
    >>> try:
    ...     check_ends_near_tracks(np.array([[10.0, 10.0]]), {"a": (20.0, 10.0)}, 3.0, frame=0)
    ... except DataError as exc:
    ...     print(str(exc).split(" away")[0])
    a = [20.0, 10.0] in frame 0: the nearest track is 10.0 px
    """
    obs = np.asarray(colrow_frame, dtype=float)
    obs = obs[np.all(np.isfinite(obs), axis=1)]
    for key, end in ends.items():
        p = np.asarray(end, dtype=float)
        d = float(np.hypot(*(obs - p).T).min()) if len(obs) else math.inf
        if d > tolerance_px:
            name = f"{key} {label}".rstrip()
            raise DataError(
                f"{name} = {p.tolist()} in frame {frame}: the nearest track is {d:.1f} px away, "
                f"more than the tolerance {tolerance_px:g} px (scale.tolerance_px); pick a pixel on a tracked "
                "feature (01_tracks.npz colrow, 03_points.ply track) or raise the tolerance"
            )
