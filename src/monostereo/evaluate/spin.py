"""A spin solution against the truth of a simulated spinning body: axis, rate, points, the paper's base.

The truth is a :class:`SpinTruth` (the body, the true axis and rate, the true equivalent
poses), which :func:`monostereo.io.spin_job.load_spin_truth` reads from a ``truth.json``; the
solution is what :func:`monostereo.spin.reconstruct_spin` returns (read by its attributes:
``motion``, ``intersection``, ``track_index``). The true surface points are cast by the one
ray caster (:func:`monostereo.simulate.render.cast_surface_rays`).

Convention: body frame (= lab frame at frame 0), m; angles reported in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.intersection import intersect
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis, chord_base, equivalent_poses, paper_base
from monostereo.simulate.render import cast_surface_rays

__all__ = ["SpinTruth", "spin_accuracy", "line_distance", "paper_base_pair"]


@dataclass(frozen=True)
class SpinTruth:
    """The truth of a simulated spinning body.

    Attributes
    ----------
    body
        The body (a :class:`monostereo.spin.SpinningBody`: ``centre``, ``surface_distance``,
        a ray surface for :func:`~monostereo.simulate.render.cast_surface_rays`).
    axis : SpinAxis
        The true axis (lab frame, m).
    spin_rate : float
        The true rate (rad/s).
    L : float
        The true distance of the camera centre from the axis (m).
    poses : list of Pose
        The true equivalent poses of the frames (body frame).
    times : (n,) ndarray
        The frame times (s).
    """

    body: object
    axis: SpinAxis
    spin_rate: float
    L: float
    poses: list
    times: np.ndarray


def _cast(body, origin, directions) -> np.ndarray:
    return cast_surface_rays(body, origin, directions)[0]


def spin_accuracy(sol, camera: Camera, camera_pose: Pose, truth: SpinTruth, *, xy: np.ndarray) -> dict:
    """Score a solution against the truth of a simulated scene.

    Point error: for each track, the distance (m) between its point and the surface point
    the true body shows at its pixel in the first frame that sees it (the ray of that pixel
    from the true equivalent pose, cast on the true body).
    Surface offset: the radial offset ``|p - c| - r(u)`` (m) of every point from the true
    surface. The paper's base: tracks of frames 0 and 1 are intersected with the exact pair
    of poses and with frame 1 moved so that the base is ``2 L tan(a/2)`` (eq. 1); both are
    scored against the truth (:func:`paper_base_pair`). A solution in relative units (no L
    given) is first scaled by the true L about the camera centre (``scaled_by_true_L``).

    Convention: body frame (lab at frame 0), m; angles reported in degrees.
    """
    body, axis_t, rate_t = truth.body, truth.axis, truth.spin_rate
    m = sol.motion
    S0 = camera_pose.position
    # a solution in units of L is scored after scaling it about the camera centre by the true L
    scale = 1.0 if m.scale_known else float(truth.L) / m.L
    axis_m = SpinAxis(S0 + scale * (m.axis.point - S0), m.axis.direction)
    k = m.axis.direction
    ang_err = math.degrees(min(angle_between(k, axis_t.direction), angle_between(-k, axis_t.direction)))
    offset = line_distance(axis_m, axis_t, body.centre)
    res = {"axis_direction_error_deg": ang_err, "axis_offset_m": offset,
           "L_true_m": truth.L, "L_used_m": m.L, "scaled_by_true_L": not m.scale_known}
    if m.spin_rate is not None:
        res["spin_rate_error_deg_s"] = math.degrees(m.spin_rate - rate_t)
        res["spin_rate_error_percent"] = 100 * (m.spin_rate - rate_t) / rate_t
    else:
        res["spin_rate_error_deg_s"] = res["spin_rate_error_percent"] = None
    if m.times is not None:
        res["angle_error_deg"] = np.degrees(m.angles - rate_t * (m.times - m.times[0]))
    inter = sol.intersection
    good = inter.ok
    X = S0 + scale * (inter.xyz[good] - S0)
    obs = xy[:, sol.track_index[good]]
    seen = np.all(np.isfinite(obs), axis=2)
    first = np.argmax(seen, axis=0)
    e = np.full(len(X), np.nan)
    for i in np.unique(first):
        sel = first == i
        p_true = truth.poses[i]
        d = camera.ray_from_photo(obs[i, sel]) @ p_true.rotation.T
        t = _cast(body, p_true.position, d)
        e[sel] = np.linalg.norm(X[sel] - (p_true.position + t[:, None] * d), axis=1)
    n_obs = seen.sum(axis=0)
    e = e[np.isfinite(e)]
    off = np.abs(body.surface_distance(X))
    res["points"] = {"n": int(len(X)), "n_scored": int(len(e)),
                     "error_rms_m": float(np.sqrt(np.mean(e**2))) if len(e) else None,
                     "error_median_m": float(np.median(e)) if len(e) else None,
                     "error_p90_m": float(np.percentile(e, 90)) if len(e) else None,
                     "surface_offset_median_m": float(np.median(off)) if len(off) else None,
                     "surface_offset_p90_m": float(np.percentile(off, 90)) if len(off) else None,
                     "observations_per_point_median": float(np.median(n_obs)) if len(n_obs) else None}
    res["paper_base_pair"] = paper_base_pair(camera, camera_pose, truth, xy)
    return res


def line_distance(a: SpinAxis, b: SpinAxis, near) -> float:
    """Distance (m) at the point of ``a`` closest to ``near`` from the line ``b``.

    >>> line_distance(SpinAxis([0, 0, 0], [0, 0, 1]), SpinAxis([1, 0, 0], [0, 0, 1]), [0, 0, 5])
    1.0
    """
    p = a.point + ((np.asarray(near) - a.point) @ a.direction) * a.direction
    return float(b.distance(p))


def paper_base_pair(camera: Camera, camera_pose: Pose, truth: SpinTruth, xy: np.ndarray) -> dict:
    """Frames 0 and 1 with the TRUE spin: the exact chord base vs the paper's 2 L tan(a/2).

    The tracks seen in both frames are intersected with the exact pair of equivalent poses
    and with frame 1 moved out along the base to ``2 L tan(a/2)`` (Gospodinov 2021, eq. 1);
    each against the true surface point of the frame-0 pixel (m).
    """
    axis_t, rate_t = truth.axis, truth.spin_rate
    a = rate_t * (truth.times[1] - truth.times[0])
    p1, p2 = equivalent_poses(camera_pose, [0.0, a], axis_t)
    L = float(axis_t.distance(camera_pose.position))
    ratio = float(paper_base(L, abs(a)) / chord_base(L, abs(a)))
    p2_paper = Pose(p1.position + ratio * (p2.position - p1.position), p2.rotation)
    both = np.all(np.isfinite(xy[0]), axis=1) & np.all(np.isfinite(xy[1]), axis=1)
    pair = xy[:2, both]
    d = camera.ray_from_photo(pair[0]) @ camera_pose.rotation.T
    t = _cast(truth.body, camera_pose.position, d)
    P = camera_pose.position + t[:, None] * d
    out = {"turn_deg": math.degrees(a), "base_ratio_sec_half_turn": ratio, "n": int(both.sum())}
    for name, poses in (("exact", [p1, p2]), ("paper", [p1, p2_paper])):
        inter = intersect(pair, poses, camera, model="optimal")
        ok = inter.ok & np.isfinite(t)
        e = np.linalg.norm(inter.xyz[ok] - P[ok], axis=1)
        out[f"{name}_error_median_m"] = float(np.median(e)) if len(e) else None
        out[f"{name}_error_rms_m"] = float(np.sqrt(np.mean(e**2))) if len(e) else None
    return out
