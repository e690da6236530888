"""The covariance of the reconstructed points of a pair, and the points the budget is evaluated at.

:func:`point_covariance`: per-point covariance (N, 3, 3) m^2 = the image part + the pose part
``S C S^T``, S = dP/d(pose unknowns) (N, 3, k), C the covariance of the pose unknowns the
refinement estimated (:func:`pose_unknowns`), with the tilt sensitivity s = dP/dalpha (N, 3)
m/rad. :func:`pair_budget`: the error budget of a reconstructed pair at a regular subsample of
its points (:func:`budget_sample`).

Convention: the pose unknowns are corrections in the conventional frame F (rows X, Y, Z in
object coordinates): ``frameK.dS_j`` moves S of frame K by ``F[j]`` (m), ``frameK.dtheta_j``
turns camera K about ``F[j]`` (rad, active, ``R -> Exp(F[j] t) R``), ``common.`` / ``mount.``
act on every camera (:mod:`monostereo.refine.adjust`). R_object_from_camera = Rx Ry Rz.
"""

from __future__ import annotations

import numba
import numpy as np

from monostereo.geometry.camera import Camera
from monostereo.geometry.intersection import intersect
from monostereo.geometry.point_covariance import pose_covariance, rigorous_covariance
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import ry

__all__ = ["TILT_UNKNOWN", "BUDGET_POINTS", "pose_unknowns", "pose_generators", "point_covariance",
           "dense_point_precision", "dense_shared_bias", "budget_sample", "pair_budget"]

#: The name of the tilt's pose unknown (camera 2 turned about the conventional Y).
TILT_UNKNOWN = "frame2.dtheta_y"

#: Largest number of points the error budget is evaluated at (a regular subsample).
BUDGET_POINTS = 1500


def pose_unknowns(pose_covariance: dict | None, mode: str | None, alpha_sigma: float) -> tuple[list, np.ndarray]:
    """The pose unknowns whose covariance is propagated into the points, and that covariance.

    Mode "eo": all the refinement estimated (``pose_covariance = {"names", "covariance"}``:
    frame 2's position and angles, the common pitch); mode "tilt", refinement off or an
    empty ``pose_covariance``: the tilt alone (``["frame2.dtheta_y"]``, alpha_sigma^2 rad^2).

    >>> pose_unknowns(None, "off", 2.0)
    (['frame2.dtheta_y'], array([[4.]]))
    """
    pc = pose_covariance or {}
    names = list(pc.get("names", []))
    if mode == "eo" and names:
        return names, np.asarray(pc["covariance"], float).reshape(len(names), len(names))
    return [TILT_UNKNOWN], np.array([[alpha_sigma**2]])


def pose_generators(names, F: np.ndarray, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, n_frames, 3) object-frame translations (m/m) and rotation vectors (rad/rad) of each
    pose unknown (the module's convention: corrections along/about the rows of the
    conventional frame F)."""
    K = len(names)
    gt = np.zeros((K, n_frames, 3))
    gw = np.zeros((K, n_frames, 3))
    axes = F / np.linalg.norm(F, axis=1, keepdims=True)
    for k, name in enumerate(names):
        who, par = name.split(".", 1)
        frames = range(n_frames) if who in ("common", "mount") else [int(who.removeprefix("frame")) - 1]
        j = "xyz".index(par[-1])
        for f in frames:
            (gt if par.startswith("dS_") else gw)[k, f] = axes[j]
    return gt, gw


def point_covariance(xy, poses, camera: Camera, res, model: str, sigma: float, F, names, C, a_sig: float):
    """Per-point covariance (N, 3, 3) m^2, float32, = image part + pose part S C S^T, and the
    tilt sensitivity s = dP/dalpha (N, 3) m/rad.

    ``xy`` (2, N, 2) photo coordinates (m), ``res`` their :func:`~monostereo.geometry.intersection.intersect`
    by ``model``, ``sigma`` the image sigma (m), ``names`` / ``C`` the pose unknowns and their
    covariance (:func:`pose_unknowns`), ``a_sig`` the tilt's sigma (rad).
    S = dP/d(pose unknowns) (:func:`pose_generators`). The tilt alone (k = 1) is the
    historical path: ``rigorous_covariance(rotation_frame=1, rotation_axis=F[1])`` (rigorous)
    or a forward difference of 1e-6 rad (other models). More unknowns (mode "eo"): analytic
    ``pose_covariance`` (rigorous) or central differences of the intersection (other models).
    """
    axis = F[1] / np.linalg.norm(F[1])
    if names == [TILT_UNKNOWN]:
        # how a tilt error moves each point (m/rad: camera 2 turned about the conventional Y,
        # i.e. R2 -> F^T Ry(t) F R2, a rotation about the object-frame axis F[1]), and the tilt's
        # share of the covariance: alpha_sigma^2 s s^T
        if model == "rigorous":
            # analytic, in one pass over the points (float32: 7 digits are plenty for sigmas)
            return rigorous_covariance(xy, poses, camera, res.xyz, sigma, rotation_frame=1, rotation_axis=axis,
                                       rotation_sigma=a_sig, dtype=np.float32)
        step = 1e-6
        turned = [poses[0], Pose(poses[1].position, F.T @ ry(step) @ F @ poses[1].rotation)]
        sens = (intersect(xy, turned, camera, model=model).xyz - res.xyz) / step
        sens = np.where(np.isfinite(sens), sens, 0.0)
        return res.covariance + a_sig**2 * sens[:, :, None] * sens[:, None, :], sens
    gt, gw = pose_generators(names, F, len(poses))
    ia = names.index(TILT_UNKNOWN) if TILT_UNKNOWN in names else None
    if model == "rigorous":
        # image part and pose part in one analytic pass over the points
        return pose_covariance(xy, poses, camera, res.xyz, gt, gw, C, sigma=sigma, sensitivity_index=ia,
                               dtype=np.float32)
    from scipy.spatial.transform import Rotation

    Sm = np.zeros((xy.shape[1], 3, len(names)))
    for k in range(len(names)):
        h = 1e-6 if np.any(gw[k]) else 1e-3  # rad or m: truncation and rounding far below the sigmas
        xs = []
        for sgn in (1.0, -1.0):
            moved = [Pose(p.position + sgn * h * gt[k, f], Rotation.from_rotvec(sgn * h * gw[k, f]).as_matrix() @ p.rotation)
                     for f, p in enumerate(poses)]
            xs.append(intersect(xy, moved, camera, model=model).xyz)
        Sm[:, :, k] = np.where(np.isfinite(xs[0] - xs[1]), (xs[0] - xs[1]) / (2 * h), 0.0)
    sens = Sm[:, :, ia] if ia is not None else np.zeros((xy.shape[1], 3))
    return res.covariance + np.einsum("nik,kl,njl->nij", Sm, C, Sm), sens


@numba.njit(cache=True)
def _good_local_xy(xyz, flags, origin, R2):  # pragma: no cover - compiled
    """Indices of the points with flag 0 and finite xyz, and their (x, y) = (xyz - origin) R2."""
    n = xyz.shape[0]
    idx = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        if flags[i] == 0 and np.isfinite(xyz[i, 0]) and np.isfinite(xyz[i, 1]) and np.isfinite(xyz[i, 2]):
            idx[m] = i
            m += 1
    out = np.empty((m, 2))
    for k in range(m):
        i = idx[k]
        a, b, c = xyz[i, 0] - origin[0], xyz[i, 1] - origin[1], xyz[i, 2] - origin[2]
        for j in range(2):
            out[k, j] = a * R2[0, j] + b * R2[1, j] + c * R2[2, j]
    return idx[:m].copy(), out


@numba.njit(cache=True)
def _nearest(xy, cx, cy):  # pragma: no cover - compiled
    """Index of the row of xy nearest (cx, cy) (the first of equals)."""
    best, k = np.inf, 0
    for i in range(xy.shape[0]):
        d = (xy[i, 0] - cx) ** 2 + (xy[i, 1] - cy) ** 2
        if d < best:
            best, k = d, i
    return k


def budget_sample(xyz, flags, origin, R_object_from_local, *, n_points: int = BUDGET_POINTS) -> np.ndarray:
    """The points (object frame, m) the budget is evaluated at: first the good point (flag 0,
    finite) nearest the median product-frame x, y of the good points, then a regular
    subsample of at most ~``n_points`` of them.

    Convention: product-frame ``(x, y) = ((xyz - origin) @ R_object_from_local)[:, :2]``.
    """
    xyz = np.asarray(xyz)
    R2 = np.ascontiguousarray(np.asarray(R_object_from_local, float)[:, :2])
    ok, xy = _good_local_xy(xyz, flags, np.asarray(origin, float), R2)
    centre = np.median(xy, axis=0)
    ref = ok[_nearest(xy, centre[0], centre[1])]
    step = max(1, len(ok) // n_points)
    return np.concatenate([xyz[ref:ref + 1], xyz[ok[::step]]])


def _sigma_scalar(v) -> float:
    a = np.broadcast_to(np.asarray(v, float), (3,))
    return float(np.sqrt(np.mean(a**2)))


def pair_budget(camera: Camera, poses, s1, d, s2, *, sigma_s1, sigma_d, sigma_s2, image_sigma_px: float, method: str,
                xyz, flags, origin, R_object_from_local, mu=None, times=None, sample=None):
    """The error budget (:func:`~monostereo.budget.analytic.reconstruction_budget`) of a
    reconstructed pair at :func:`budget_sample` of its points ``xyz`` (m, object frame).

    The position sigmas (m, a number or per axis) enter as their RMS over the axes; sigma_Z
    is along the product frame's up (``R_object_from_local[:, 2]``). ``sample``: that sample
    when the caller has it (the pipeline's, chunk by chunk), else computed here.
    """
    from monostereo.budget.analytic import ErrorSources, reconstruction_budget

    if sample is None:
        sample = budget_sample(xyz, flags, origin, R_object_from_local)
    sources = ErrorSources(s1=_sigma_scalar(sigma_s1), d=_sigma_scalar(sigma_d), s2=_sigma_scalar(sigma_s2))
    return reconstruction_budget(camera, poses, s1, d, s2, sources=sources, image_sigma_px=image_sigma_px,
                                 method=method, points=sample, frame=np.asarray(R_object_from_local).T, mu=mu,
                                 times=times)


def dense_shared_bias(xy, poses, camera: Camera, xyz, *, names, F, C, up) -> float:
    """The sigma (m) of the mean height of the dense points from the pose part (mode "eo"),
    from the points of :func:`monostereo.budget.shared.bias_subset` only: ``xy`` (n_frames, n, 2)
    and ``xyz`` (n, 3) of those points. The same figure as the ``bias_sigma`` of
    :func:`dense_point_precision` over all the points (which averages over the same subset),
    for points whose precision was computed chunk by chunk. NaN without pose unknowns other
    than the tilt."""
    from monostereo.budget.shared import shared_height_part

    if list(names) == [TILT_UNKNOWN]:
        return float("nan")
    gt, gw = pose_generators(names, F, len(poses))
    xyz = np.asarray(xyz, float)
    return shared_height_part(xy, poses, camera, xyz, gt, gw, C, up, bias_points=max(len(xyz), 1)).bias_sigma


#: The lowest match confidence counted: its image sigma is at most 4 times the flat-ground one.
CONFIDENCE_FLOOR = 0.25


def dense_point_precision(xy, poses, camera: Camera, res, *, model: str, sigma: float, F, names, C,
                          a_sig: float, up, confidence=None):
    """Per-point covariance, tilt sensitivity and shared (pose) part of the dense points.

    :func:`point_covariance`, then: with more pose unknowns than the tilt (mode "eo") the pose
    part of every height (:func:`monostereo.budget.shared.shared_height_part`, along ``up``, the
    product frame's z in object coordinates); with a match ``confidence`` (0-1], in either
    mode, the image part grows as 1 / confidence^2 (confidence 1: the image sigma ``sigma``, m;
    floored at ``CONFIDENCE_FLOOR``): with the tilt alone the total minus the tilt's part, with
    more unknowns the image part on its own (``rigorous_covariance`` without a rotation, or the
    intersection's own covariance for the other models). Returns ``(covariance (N, 3, 3)
    float32 m^2, sensitivity (N, 3) m/rad, SharedPart or None)``.

    Convention: ``F`` rows = the conventional X, Y, Z axes in object coordinates (the tilt frame).
    """
    from monostereo.budget.shared import shared_height_part

    covariance, sens = point_covariance(xy, poses, camera, res, model, sigma, F, names, C, a_sig)
    shared = None
    if list(names) != [TILT_UNKNOWN]:  # every pose unknown's part is shared by all points (issue 12)
        gt, gw = pose_generators(names, F, len(poses))
        shared = shared_height_part(xy, poses, camera, res.xyz, gt, gw, C, up)
    if confidence is not None and len(confidence) == len(covariance):
        k = (1.0 / np.clip(confidence, CONFIDENCE_FLOOR, 1.0) ** 2 - 1.0).astype(np.float32)
        if shared is None:
            image = covariance - (a_sig**2 * sens[:, :, None] * sens[:, None, :])
        elif model == "rigorous":
            image = rigorous_covariance(xy, poses, camera, res.xyz, sigma, dtype=np.float32)[0]
        else:
            image = res.covariance
        covariance = covariance + k[:, None, None] * image
    return covariance, sens, shared
