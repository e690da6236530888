"""``monostereo reconstruct``: from two frames of one camera and S1, D, S2 to a cloud and a DEM.

Eight numbered stages; each writes its record atomically to ``OUT/stages/NN_name/``
(:mod:`monostereo.pipeline.stages`), so ``reconstruct(job, out, start=N)`` resumes from
stage N with the records of the stages before it:

====  ==============  ===========================================================================
 N    name            what
====  ==============  ===========================================================================
 1    load            the job and the frames (sizes must agree with the camera)
 2    tilt            the tilt alpha by every curve method; the conventional frame; the poses
 3    tiepoints       SIFT tie points, filtered by the epipolar geometry of those poses
 4    refine          the tilt (or frame 2's orientation) refined from the tie points + prior
 5    dense           dense matching (SGBM + Lucas-Kanade), disparity range from the heights
 6    intersect       rigorous (or optimal) intersection, per-point covariance, flags; the
                      paper's model on the same matches for comparison
 7    products        LAS + PLY cloud, DEM + sigma + count GeoTIFFs (+ a lon/lat DEM of a
                      planet-centred job), ortho, hillshade, CSV
 8    report          HTML report with the error budget, and the truth comparison if given
====  ==============  ===========================================================================

The poses (paper §1): frame 1 at S1 with its camera axes equal to the conventional axes
(``R = Tilt.frame.T``: camera X along the motion, camera Z the vertical, looking down
along -Z), frame 2 at S2 turned by the tilt alpha about Y (``R = Tilt.frame.T @ Ry(alpha)``) for the
attitude law "follow"; for any other law (``[attitude]``: velocity, nadir, inertial, table)
the law at S1 and S2 (:func:`law_poses`), refined in mode "eo" (paper §2.4).

Convention: object frame = the trajectory's frame (body-fixed planet-centred, or the user's
conventional frame); products in the product frame (x east, y north, z up for a planet,
or the conventional X, Y, Z of S1). R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numba
import numpy as np

from monostereo.errors import ConfigError, DataError, DegenerateGeometryError, MonostereoError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose, depth, project
from monostereo.io.reconstruct_job import ReconstructJob, load_reconstruct_job
from monostereo.pipeline.stages import clear_stages_from, inputs_digest, load_stage, recorded_inputs, save_stage

__all__ = [
    "STAGES",
    "ProductFrame",
    "ReconstructionResult",
    "RunOptions",
    "reconstruct",
    "job_poses",
    "law_poses",
    "product_frame_of",
    "LoadStage",
    "TiltStage",
    "TieStage",
    "RefineStage",
    "DenseStage",
    "IntersectStage",
    "ProductsStage",
    "ReportStage",
]

#: (number, name) of every stage, in order.
STAGES = (
    (1, "load"),
    (2, "tilt"),
    (3, "tiepoints"),
    (4, "refine"),
    (5, "dense"),
    (6, "intersect"),
    (7, "products"),
    (8, "report"),
)

METHODS = ("parabola", "circle", "kepler")

#: Largest number of points the error budget is evaluated at (a regular subsample).
_BUDGET_POINTS = 1500

#: Largest number of matches the paper's model is compared on (a fixed random subset).
_PAPER_POINTS = 200_000


# ----------------------------------------------------------------------------------------
# stage records
# ----------------------------------------------------------------------------------------
@dataclass
class LoadStage:
    """Stage 1: what was loaded (the frames themselves are re-read on resume)."""

    digest: str
    frame_names: list
    image_paths: list
    image_shapes: list
    dtypes: list


@dataclass
class TiltStage:
    """Stage 2: the tilt by every curve method and the poses of the chosen one.

    ``frame`` rows = conventional X, Y, Z axes in the object frame; ``positions`` (2, 3) m,
    ``rotations`` (2, 3, 3) R_object_from_camera. ``sigmas`` include each reading's model error
    (``model_sigmas``); ``method`` is the chosen reading, ``reason`` says why.
    """

    method: str
    alpha: float
    alpha_sigma: float
    alphas: dict
    sigmas: dict
    errors: dict
    frame: np.ndarray
    vertical: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    reason: str = ""  # why this method (``method = "auto"``: the most precise reading)
    warnings: list = field(default_factory=list)  # readings that disagree, D off its arc
    model_sigmas: dict = field(default_factory=dict)  # the model-error part of each sigma (rad)


@dataclass
class TieStage:
    """Stage 3: tie points (pixels, original frames)."""

    colrow1: np.ndarray
    colrow2: np.ndarray
    epipolar_residual_px: np.ndarray
    depth_range_m: list


@dataclass
class RefineStage:
    """Stage 4: refined poses, alpha with its sigma, tie-point residuals (px).

    ``used``: indices of the tie points the adjustment kept (of at most
    ``options.refine_max_points``, a uniform random subset of all tie points).

    ``pose_covariance``: ``{"names": [...], "covariance": k x k}`` of the pose unknowns the
    refinement estimated (``Refinement.parameter_names`` / ``.covariance``: sigma0^2-scaled
    (J^T W J)^-1, m and rad). Refinement off: ``["frame2.dtheta_y"]`` with the trajectory
    tilt's sigma^2. Stage 6 propagates it into the point covariance.

    Convention: the unknowns are corrections in the conventional frame ``TiltStage.frame``
    (rows X, Y, Z): ``frame2.dS_j`` moves S2 by ``frame[j]`` (m), ``frame2.dtheta_j`` turns
    camera 2 about ``frame[j]`` (rad, active, ``R -> Exp(frame[j] t) R``), ``common.dtheta_y``
    turns every camera about ``frame[1]``; see ``monostereo.refine.adjust``.
    """

    refined: bool
    alpha: float
    alpha_sigma: float
    positions: np.ndarray
    rotations: np.ndarray
    summary: dict
    used: np.ndarray
    residuals_px: np.ndarray
    residuals_before_px: np.ndarray
    residual_colrow: np.ndarray
    pose_covariance: dict  # no default: a record without it is refused ("rerun with --from 4")


@dataclass
class DenseStage:
    """Stage 5: dense matches (pixels, original frames)."""

    colrow1: np.ndarray
    colrow2: np.ndarray
    fraction_valid: float
    depth_range_m: list
    depth_range_source: str
    n_rejected_lr: int
    confidence: np.ndarray | None = None  # (N,) in [0, 1] per match (match.dense); None in old records
    diagnostics: list | None = None  # the dense matcher's warnings (match.dense.DenseMatchWarning)
    tiles: dict | None = None  # the tile plan and how it ran (count, core, margin, run here / reused, executor)


@dataclass
class IntersectStage:
    """Stage 6: object points (m, object frame) with covariance, miss, angle, flags.

    ``covariance`` (N, 3, 3) m^2 = the image part (``options.dense_sigma_px``) plus the pose
    part ``S C S^T``, S = dP/d(pose unknowns) (N, 3, k), C = ``RefineStage.pose_covariance``:
    mode "eo" all the refinement estimated (frame 2's position and three angles, the common
    pitch); mode "tilt" or refinement off the tilt alone, ``alpha_sigma^2 s s^T``.
    ``alpha_sensitivity`` s = dP/dalpha (N, 3) m/rad. Model "rigorous": analytic, first order
    (``geometry.intersection.rigorous_covariance`` / ``pose_covariance``); "optimal": s by a
    forward difference of 1e-6 rad (tilt), central differences (eo).

    ``xyz_paper``: the matches ``paper_index`` (a fixed random subset of at most
    ``_PAPER_POINTS``, seed 0, sorted; all of them when there are fewer) with the paper's
    model (eqs. 9, 10, 13, 14) in the conventional frame of S1, turned back into the object
    frame; NaN if it does not apply. Only statistics of ``xyz_paper - xyz[paper_index]`` are
    reported (the RMS difference is a smooth systematic field: 200 000 points give it to
    ~0.1 %: 75.15 m from all 2.7 M points, 75.08 m from the subset, default 2048 px scene).
    """

    xyz: np.ndarray
    covariance: np.ndarray
    miss: np.ndarray
    angle: np.ndarray
    flags: np.ndarray
    xyz_paper: np.ndarray
    paper_index: np.ndarray
    tie_xyz: np.ndarray
    flag_counts: dict
    median_angle_deg: float
    alpha_sensitivity: np.ndarray
    alpha_sigma: float


@dataclass
class ProductsStage:
    """Stage 7: the DEM (arrays) and the paths of every product."""

    x_min: float
    y_max: float
    spacing: float
    z: np.ndarray
    sigma: np.ndarray
    count: np.ndarray
    paths: dict
    n_points: int
    predicted_sigma_z_m: float  # random, per cell (median): averaging + window correlation, no shared part
    predicted_systematic_sigma_z_m: float = float("nan")  # the pose/tilt part, RMS over the points
    predicted_bias_sigma_m: float = float("nan")  # sigma of the DEM's mean error from that part
    predicted_sigma_z_rms_m: float = float("nan")  # RMS over the cells of the random per-cell sigma


@dataclass
class ReportStage:
    """Stage 8: the evaluation (truth comparisons) and the budget summary."""

    evaluation: dict
    budget: dict
    report: str


# ----------------------------------------------------------------------------------------
# frames and poses
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ProductFrame:
    """The frame the products are written in: ``local = (object - origin) @ R_object_from_local``.

    Attributes
    ----------
    R_object_from_local : (3, 3) array
        Columns = the product axes (x, y, z up) in object coordinates.
    origin : (3,) array
        Its origin in object coordinates (m).
    crs : pyproj.CRS
        The CRS of the products' horizontal coordinates.
    sphere_radius : float or None
        Radius of the reference sphere (m) when the object frame is planet-centred.
    name : str
    """

    R_object_from_local: np.ndarray
    origin: np.ndarray
    crs: object
    sphere_radius: float | None
    name: str

    # a numba loop, not @ or np.dot: for (N, 3) x (3, 3) numpy's matmul takes a slow path (~10x),
    # BLAS's threads make np.dot 0.1-1 s for 2.7 M points on a busy 2-core machine, einsum and
    # the origin's subtraction take 0.1-0.3 s; the loop ~0.02 s
    def local_from_object(self, xyz) -> np.ndarray:
        return _rows_dot(np.asarray(xyz, float), self.R_object_from_local, before=self.origin)

    def object_from_local(self, xyz) -> np.ndarray:
        return _rows_dot(np.asarray(xyz, float), self.R_object_from_local.T, after=self.origin)


def _rows_dot(a: np.ndarray, M: np.ndarray, *, before=None, after=None) -> np.ndarray:
    """``(a - before) @ M + after`` for (N, k) rows and a small (k, m) matrix (see ProductFrame).

    Float32 rows with a float32 matrix stay float32 (as einsum); otherwise float64.
    """
    a = np.asarray(a)
    dt = np.float32 if (a.dtype == np.float32 and np.asarray(M).dtype == np.float32) else np.float64
    a = np.ascontiguousarray(a, dtype=dt)
    M = np.ascontiguousarray(M, dtype=dt)
    k, m = M.shape
    if a.ndim != 2 or a.shape[1] != k:
        raise DataError(f"rows of shape {a.shape} do not fit a ({k}, {m}) matrix: give (N, {k}) rows")
    b = np.zeros(k, dt) if before is None else np.asarray(before, dt)
    c = np.zeros(m, dt) if after is None else np.asarray(after, dt)
    return _rows_dot_kernel(a, M, b, c)


@numba.njit(cache=True)
def _rows_dot_kernel(a, M, before, after):  # pragma: no cover - compiled
    n, k = a.shape
    m = M.shape[1]
    out = np.empty((n, m), a.dtype)
    zero = M[0, 0] - M[0, 0]  # 0 in the rows' precision (float32 stays float32)
    for i in range(n):
        for j in range(m):
            s = zero
            for q in range(k):
                s += (a[i, q] - before[q]) * M[q, j]
            out[i, j] = s + after[j]
    return out


def product_frame_of(job: ReconstructJob, tilt_frame: np.ndarray | None = None) -> ProductFrame:
    """The product frame of a job: the planet's local tangent frame, or the conventional frame.

    Convention: body-fixed jobs -> ``LocalTangentFrame(planet, lat, lon, h)`` (x east, y
    north, z up, sphere); conventional jobs -> origin S1, axes the rows of ``tilt_frame``.
    """
    if job.trajectory.frame == "body_fixed":
        from monostereo.planet import LocalTangentFrame, get_body, local_tangent_crs

        p = job.planet
        try:
            body = get_body(p.name)
        except MonostereoError as exc:
            raise ConfigError(f"planet.name = {p.name!r}: {exc}") from None
        lt = LocalTangentFrame(body, math.radians(p.lat_deg), math.radians(p.lon_deg), p.h_m, "sphere")
        return ProductFrame(np.asarray(lt.R_fixed_from_local, float), np.asarray(lt.origin_fixed, float), local_tangent_crs(lt),
                            float(np.linalg.norm(lt.origin_fixed)), f"{body.name} local tangent frame")
    from monostereo.io.raster import conventional_frame_crs

    if tilt_frame is None:
        raise ConfigError("a conventional-frame job needs the tilt frame (stage 2) for its products")
    return ProductFrame(np.asarray(tilt_frame, float).T, np.asarray(job.trajectory.s1_m, float),
                        conventional_frame_crs("origin at S1"), None, "conventional frame of S1")


def _vertical(job: ReconstructJob) -> np.ndarray:
    tr = job.trajectory
    if tr.vertical is not None:
        v = np.asarray(tr.vertical, float)
    elif tr.frame == "body_fixed":
        v = np.asarray(tr.s1_m, float)  # radial at S1: the camera Z of the velocity attitude
    else:
        v = np.array([0.0, 0.0, 1.0])
    n = np.linalg.norm(v)
    if not n > 0:
        raise ConfigError(f"trajectory.vertical = {list(v)}: give a non-zero up vector at S1")
    return v / n


def _mu(job: ReconstructJob) -> float | None:
    if job.trajectory.frame != "body_fixed":
        return None
    from monostereo.planet import get_body

    return float(get_body(job.planet.name).gm_m3_s2)


def _planet_rotation(job: ReconstructJob) -> np.ndarray:
    """The planet's angular velocity (rad/s) in body-fixed coordinates."""
    from monostereo.planet import angular_velocity_fixed

    return angular_velocity_fixed(job.planet.name)


def job_poses(tilt_frame, alpha: float, s1, s2) -> list[Pose]:
    """The paper's one-angle poses: ``Pose(S1, F.T)`` and ``Pose(S2, F.T @ Ry(alpha))``.

    Convention: ``tilt_frame`` F rows = conventional X, Y, Z in object coordinates; the
    camera of frame 1 has the conventional axes (looking down along -Z); a positive alpha
    turns +X towards -Z (docs/conventions.md).
    """
    from monostereo.geometry.rotation import ry

    F = np.asarray(tilt_frame, float)
    return [Pose(np.asarray(s1, float), F.T), Pose(np.asarray(s2, float), F.T @ ry(alpha))]


def law_poses(job: ReconstructJob, tilt, s1, s2) -> list[Pose]:
    """The initial poses of a job whose attitude law is not "follow": the law at S1 and S2.

    ``velocity`` / ``nadir`` need the velocities: ``trajectory.velocities_m_s`` (given, or
    from the ephemeris / TLE), else the curve's (``tilt.velocity_s1``/``_s2`` with times),
    else its unit tangents (the laws use only the direction). ``inertial`` / ``table`` use
    the frames' times on the scale ``trajectory.epoch_s + time_s`` (s after J2000 TDB).

    Convention: R_object_from_camera = R_law @ R_mount (``attitude.mount_opk_deg``, Rx Ry Rz),
    object frame = the trajectory's (body-fixed); :func:`monostereo.orbit.attitude`.

    Raises
    ------
    ConfigError
        Naming ``attitude.law`` and why the law cannot be evaluated.
    """
    from monostereo.geometry.rotation import rotation_from_opk
    from monostereo.io.reconstruct_job import frame_times
    from monostereo.orbit import AttitudeTable, attitude

    att, tr = job.attitude, job.trajectory
    s = np.stack([np.asarray(s1, float), np.asarray(s2, float)])
    if att.law == "source":  # the frames' own attitude (cube / ISD / SPICE, mount applied): io.sensor_job
        return [Pose(s[k], np.asarray(job.frames[k].R_object_from_camera, float)) for k in (0, 1)]
    mount = rotation_from_opk(*np.radians(att.mount_opk_deg))
    body = None if job.planet is None else job.planet.name
    try:
        if att.law in ("velocity", "nadir"):
            if tr.velocities_m_s is not None:
                v = np.asarray(tr.velocities_m_s, float)[[0, 2]]
            elif tilt.velocity_s1 is not None and tilt.velocity_s2 is not None:
                v = np.stack([tilt.velocity_s1, tilt.velocity_s2])
            else:
                v = np.stack([tilt.tangent_s1, tilt.tangent_s2])
            R = attitude(att.law, s, v, mount=mount)
        else:
            t = tr.epoch_s + np.asarray(frame_times(job), float)
            if att.law == "inertial":
                R = attitude("inertial", t=t, R_inertial=rotation_from_opk(*np.radians(att.inertial_opk_deg)),
                             body=body, mount=mount)
            else:
                path = job.resolve(att.table)
                table = AttitudeTable.from_csv(path, frame=att.table_frame, time_offset_s=tr.epoch_s)
                R = attitude("table", t=t, table=table, body=body, mount=mount)
    except MonostereoError as exc:
        raise ConfigError(f"attitude.law = {att.law!r}: {exc}") from None
    return [Pose(s[0], R[0]), Pose(s[1], R[1])]


def _poses_from(positions, rotations) -> list[Pose]:
    return [Pose(positions[k], rotations[k]) for k in range(len(positions))]


def _sigma_scalar(v) -> float:
    a = np.broadcast_to(np.asarray(v, float), (3,))
    return float(np.sqrt(np.mean(a**2)))


def _pitch(camera: Camera) -> float:
    if camera.pixel_pitch is None or camera.image_size is None:
        raise ConfigError("camera.pixel_pitch_um and camera.image_size_px are required to match images")
    return camera.pitch_m


# ----------------------------------------------------------------------------------------
# depth range from the height range
# ----------------------------------------------------------------------------------------
def _frame_rays(camera: Camera, pose: Pose, n: int = 17) -> np.ndarray:
    w, h = camera.image_size
    cols, rows = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    xy = camera.photo_from_pixel(np.stack([cols.ravel(), rows.ravel()], -1))
    return camera.ray_from_photo(xy) @ pose.rotation.T


def depth_range_from_heights(camera: Camera, pose1: Pose, pf: ProductFrame, heights) -> tuple[float, float]:
    """``(near, far)`` depth (m, in front of camera 1) of the terrain between two heights.

    The rays of a 17 x 17 grid of frame-1 pixels are cut with the surfaces of the lowest and
    highest height (spheres of radius R + h for a planet, planes z = h in the conventional
    frame); their depths, widened by 2 %, bound the terrain.

    Raises
    ------
    DegenerateGeometryError
        Some rays miss the lowest surface (the camera sees beyond the limb) or the surfaces
        are behind the camera.
    """
    d = _frame_rays(camera, pose1)
    s = pose1.position
    pts = []
    for h in heights:
        if pf.sphere_radius is not None:
            rc = pf.sphere_radius + float(h)
            c0 = pf.origin - pf.R_object_from_local[:, 2] * pf.sphere_radius  # planet centre
            o = s - c0
            b = d @ o
            disc = b * b - (o @ o - rc * rc)
            if np.any(disc < 0):
                raise DegenerateGeometryError(
                    f"frame 1 sees beyond the limb of the sphere at height {h:g} m: narrow options.height_range_m "
                    "or give options.depth_range_m"
                )
            t = -b - np.sqrt(disc)
        else:
            up = pf.R_object_from_local[:, 2]
            denom = d @ up
            t = (pf.origin @ up + float(h) - s @ up) / np.where(np.abs(denom) > 1e-12, denom, np.nan)
        if not np.all(np.isfinite(t)) or np.any(t <= 0):
            raise DegenerateGeometryError(
                f"the surface at height {h:g} m is not in front of camera 1 for every pixel: check "
                "options.height_range_m (product-frame z, m) or give options.depth_range_m"
            )
        pts.append(s + t[:, None] * d)
    from monostereo.match import depth_range_of_points

    return depth_range_of_points(np.concatenate(pts), pose1)


# ----------------------------------------------------------------------------------------
# the stages
# ----------------------------------------------------------------------------------------
def _read_images(job: ReconstructJob, camera: Camera) -> list[np.ndarray]:
    from monostereo.io.raster import read_image

    images = []
    for fr, path in zip(job.frames, job.image_paths):
        if not path.is_file():
            raise DataError(f"frames[{fr.name}].image = {fr.image!r}: file {str(path)!r} does not exist; check the path "
                            "(relative to the job file)")
        try:
            if path.suffix.lower() == ".cub":  # an ISIS3 cube's own pixels (special pixels -> the lowest value)
                from monostereo.io.isis import read_isis_pixels

                img = read_isis_pixels(path)
                img[~np.isfinite(img)] = np.nanmin(img) if np.isfinite(img).any() else 0.0
            else:
                img = read_image(path)
        except MonostereoError as exc:
            raise DataError(f"frame {fr.name!r}: cannot read {str(path)!r}: {exc}") from None
        if img.ndim != 2:
            raise DataError(f"frame {fr.name!r}: {str(path)!r} has shape {img.shape}; give single-band grey images")
        w, h = camera.image_size
        if img.shape != (h, w):
            raise DataError(
                f"frame {fr.name!r}: {str(path)!r} is {img.shape[1]} x {img.shape[0]} px but camera.image_size_px = "
                f"[{w}, {h}]: give frames of the camera's size (or fix image_size_px)"
            )
        images.append(img)
    return images


def _stage_load(job, camera) -> tuple[LoadStage, list]:
    images = _read_images(job, camera)
    rec = LoadStage(job.digest, job.frame_names, [str(p) for p in job.image_paths],
                    [list(i.shape) for i in images], [str(i.dtype) for i in images])
    return rec, images


def _stage_tilt(job) -> TiltStage:
    """The tilt readings, the chosen one (``trajectory.method``, default "auto": the most precise
    by the budget's figures, :func:`monostereo.budget.readings.choose_tilt`) and its poses."""
    from monostereo.budget.readings import choose_tilt

    tr = job.trajectory
    s1, d, s2 = (np.asarray(v, float) for v in (tr.s1_m, tr.d_m, tr.s2_m))
    vertical = _vertical(job)
    mu = _mu(job)
    times = tr.times_s
    body = {}
    rotation = None
    if tr.frame == "body_fixed":
        from monostereo.planet import get_body

        b = get_body(job.planet.name)
        body = {"body_radius": float(b.mean_radius_m), "body_name": b.name}
        # body-fixed positions with times: the conic is fitted in inertial space (the planet turns)
        rotation = _planet_rotation(job)
    try:
        choice = choose_tilt(s1, d, s2, method=tr.method, sigma_s1=tr.s1_sigma_m, sigma_d=tr.d_sigma_m,
                             sigma_s2=tr.s2_sigma_m, times=times, mu=mu, vertical=vertical, frame_rotation=rotation,
                             **body)
    except MonostereoError as exc:
        raise type(exc)(f"trajectory (method {tr.method!r}): {exc}") from None
    p = choice.reading
    alphas = {m: r.alpha for m, r in choice.readings.items()}
    sigmas = {m: r.sigma for m, r in choice.readings.items()}
    if job.attitude.law == "follow":
        poses = job_poses(p.tilt.frame, p.alpha, s1, s2)
    else:  # paper §2.4: the law at S1 and S2; alpha stays the paper's quantity (reported, the refinement's prior)
        poses = law_poses(job, p.tilt, s1, s2)
    return TiltStage(choice.method, p.alpha, p.sigma, alphas, sigmas, dict(choice.errors), np.asarray(p.tilt.frame, float),
                     vertical, np.stack([q.position for q in poses]), np.stack([q.rotation for q in poses]),
                     choice.reason, list(choice.warnings), {m: r.sigma_model for m, r in choice.readings.items()})


def _depth_range_option(job, camera, pose1, pf) -> tuple[tuple[float, float] | None, str]:
    o = job.options
    if o.depth_range_m is not None:
        return (float(o.depth_range_m[0]), float(o.depth_range_m[1])), "options.depth_range_m"
    if o.height_range_m is not None:
        return depth_range_from_heights(camera, pose1, pf, o.height_range_m), "options.height_range_m"
    return None, ""


def _stage_tiepoints(job, camera, images, tilt: TiltStage, pf) -> TieStage:
    from monostereo.match import match_tie_points

    poses = _poses_from(tilt.positions, tilt.rotations)
    rng, key = _depth_range_option(job, camera, poses[0], pf)
    try:
        tp = match_tie_points(images[0], images[1], camera=camera, pose1=poses[0], pose2=poses[1],
                              depth_range_m=rng, max_features=job.options.max_features)
    except DataError as exc:  # name the cause and a fix in job keys (the matcher's words name its parameters)
        from monostereo.match.tiepoints import diagnose_pair

        why = diagnose_pair(images[0], images[1], camera=camera, pose1=poses[0], pose2=poses[1], depth_range_m=rng,
                            range_key=key or "options.height_range_m", names=tuple(job.frame_names),
                            max_features=job.options.max_features)
        raise DataError(f"stage 3 (tie points): {why or str(exc)}") from None
    return TieStage(np.asarray(tp.colrow1, float), np.asarray(tp.colrow2, float),
                    np.asarray(tp.epipolar_residual_px, float), [] if rng is None else list(rng))


def _residuals_px(camera, poses, xyz, xy_obs, which: int) -> np.ndarray:
    pred = project(xyz, poses[which], camera)
    pitch = np.asarray(camera.pixel_pitch, float)
    r = (xy_obs[which] - pred) / pitch
    return np.stack([r[:, 0], -r[:, 1]], -1)  # (d col, d row): photo y is up, rows go down


def _stage_refine(job, camera, tilt: TiltStage, tie: TieStage) -> RefineStage:
    from monostereo.geometry.intersection import intersect
    from monostereo.refine import refine_poses

    poses = _poses_from(tilt.positions, tilt.rotations)
    n_max = job.options.refine_max_points
    sel = np.arange(len(tie.colrow1))
    if len(sel) > n_max:
        # a uniform random subset (fixed seed): the adjustment's cost grows faster than linearly
        sel = np.sort(np.random.default_rng(0).choice(len(sel), n_max, replace=False))
    c1, c2 = tie.colrow1[sel], tie.colrow2[sel]
    xy = np.stack([camera.photo_from_pixel(c1), camera.photo_from_pixel(c2)])
    pitch = _pitch(camera)
    before = intersect(xy, poses, camera, model="optimal")
    ok = before.ok
    res_before = _residuals_px(camera, poses, before.xyz[ok], xy[:, ok], 1) if ok.any() else np.zeros((0, 2))
    if not job.options.refine:
        a_var = tilt.alpha_sigma**2 if math.isfinite(tilt.alpha_sigma) else 0.0
        return RefineStage(False, tilt.alpha, tilt.alpha_sigma, tilt.positions, tilt.rotations,
                           {"mode": "off"}, sel, res_before, res_before, c2[ok],
                           {"names": ["frame2.dtheta_y"], "covariance": [[a_var]]})
    alpha_sigma = tilt.alpha_sigma if tilt.alpha_sigma > 0 else math.inf
    mode, extra, notes = _refine_setup(job, tilt)
    alpha_sigma = extra.pop("alpha_sigma", alpha_sigma)
    ref = refine_poses(xy, poses, camera, frame=tilt.frame, sigma_image=job.options.tie_sigma_px * pitch,
                       alpha_sigma=alpha_sigma, mode=mode, **extra)
    inl = np.asarray(ref.inliers, bool)
    new = ref.poses
    res_after = _residuals_px(camera, new, ref.points, xy[:, inl], 1)
    ok_inl = ok & inl
    res_before = _residuals_px(camera, poses, before.xyz[ok_inl], xy[:, ok_inl], 1)
    summary = ref.summary()
    summary["notes"] = notes + summary.get("notes", [])
    return RefineStage(True, float(ref.alpha), float(ref.alpha_sigma),
                       np.stack([q.position for q in new]), np.stack([q.rotation for q in new]),
                       {**summary, "attitude_law": job.attitude.law, "tie_points_used": int(len(sel))}, sel[inl],
                       res_after, res_before, c2[inl],
                       {"names": list(ref.parameter_names), "covariance": np.asarray(ref.covariance, float).tolist()})


def _refine_setup(job, tilt: TiltStage) -> tuple[str, dict, list]:
    """The refinement mode, the extra keywords of ``refine_poses`` and notes for the summary.

    "follow": ``options.refine_mode`` as given; the law-implied attitude is the tangent frame of
    the trajectory, so the tilt's prior is the chosen reading's sigma (with its model error) and
    the common pitch half of it. Any other law (paper
    §2.4): mode "eo" (switched automatically when the job leaves ``refine_mode`` out; an explicit
    "tilt" is refused when the job is loaded) with the law-implied attitude of EACH frame as a
    prior of ``attitude.sigma_deg`` per axis, the mount's shared ``mount_sigma_deg``, and the
    positions of S1 and S2 within their sigmas (conventional axes; 0 holds them: the datum).
    """
    law = job.attitude.law
    mode = job.refine_mode
    if law == "follow":
        # the law-implied attitude is the trajectory's tangent frame: its sigma is the tilt reading's
        # (with its model error); a star tracker's sigma says nothing about a tangent computed from D
        return mode, {}, []
    notes = []
    if "refine_mode" not in job.options.model_fields_set:
        notes.append(f"attitude.law = {law!r}: the refinement adjusts frame 2's full exterior orientation "
                     "(mode 'eo'; one angle is enough only for the 'follow' law, paper §2.4)")
    F = np.asarray(tilt.frame, float)
    sig = np.asarray(job.attitude.sigma_rad, float)

    def conventional(v):  # per-axis object sigmas -> conventional axes
        a = np.broadcast_to(np.asarray(v, float), (3,))
        return np.sqrt(np.maximum((F**2) @ (a**2), 0.0))

    tr = job.trajectory
    return mode, {"frame_attitude_sigma": sig, "mount_sigma": np.asarray(job.attitude.mount_sigma_rad, float),
                  "position_sigma": conventional(tr.s2_sigma_m),
                  "frame1_position_sigma": conventional(tr.s1_sigma_m)}, notes


#: Context (px) on every side of a dense tile's core: SGBM's paths carry costs across the
#: image; at 96 px a tiled SGBM equals the untiled one on all but 2e-5 of the pixels (> 0.25 px;
#: tests/test_match_tiles.py, and the DEM comparison of docs/scale.md).
DENSE_TILE_MARGIN_PX = 96

#: Smallest tile core (px) the dense stage accepts before it refuses the memory budget.
DENSE_MIN_TILE_PX = 128


@dataclass
class RunOptions:
    """How a run executes (not what it computes: the products do not depend on these, except
    through the tile size that ``memory_gb`` sets).

    ``memory_gb``: the budget of the dense stage (frames, rectified pair, matches, one tile per
    worker); ``workers``: a dask LocalCluster of that many worker processes (None: in this
    process); ``scheduler``: an existing dask cluster; ``tasks``: ``tasks(stage, done, total,
    dashboard_link)`` as work items finish.
    """

    memory_gb: float = 4.0
    workers: int | None = None
    scheduler: str | None = None
    tasks: Callable | None = None


def _dense_range(job, camera, refine: RefineStage, tie: TieStage, pf):
    from monostereo.geometry.intersection import intersect
    from monostereo.match import depth_range_of_points

    poses = _poses_from(refine.positions, refine.rotations)
    rng, source = _depth_range_option(job, camera, poses[0], pf)
    if rng is None:
        xy = np.stack([camera.photo_from_pixel(tie.colrow1), camera.photo_from_pixel(tie.colrow2)])
        res = intersect(xy, poses, camera, model="optimal")
        pts = res.xyz[res.ok]
        if len(pts) < 8:
            raise DataError(
                f"only {len(pts)} tie points intersect cleanly, too few to bound the terrain's depth: give "
                "options.height_range_m (product-frame z of the terrain, m)"
            )
        near, far = depth_range_of_points(pts, poses[0])
        widen = 0.25 * (far - near)  # the tie points need not reach the highest and lowest terrain
        rng, source = (max(near - widen, 1e-3), far + widen), "tie points"
    return poses, rng, source


class _TileCrops:
    """The work items of the dense stage, cut on demand: ``(tile, left, right, mask_l, mask_r)``."""

    def __init__(self, rp, tiles):
        self.rp, self.tiles = rp, tiles

    def __len__(self) -> int:
        return len(self.tiles)

    def __getitem__(self, k):
        from monostereo.match.tiles import crop_pair

        t = self.tiles[k]
        a, b = crop_pair(self.rp.image1, self.rp.image2, t)
        ma, mb = crop_pair(self.rp.mask1, self.rp.mask2, t)
        return t, a, b, ma, mb


def _dense_tile_item(search, item):
    """One work item of the dense stage (top level: picklable for the dask workers)."""
    from monostereo.match.tiles import match_tile

    return match_tile(search, *item)


def _stage_dense(job, camera, images, refine: RefineStage, tie: TieStage, pf, *, out: Path | None = None,
                 digest: str = "", run: RunOptions | None = None) -> DenseStage:
    """Dense matching on tiles of the rectified pair (each tile a work item of the executor).

    The tile core follows from ``run.memory_gb`` (:func:`_dense_tile_plan`); a pair that fits
    is one tile (the untiled match). Each finished tile is written to ``OUT/stages/dense_tiles``
    (with the digest of its inputs), so a run killed in this stage reruns only the tiles that
    had not finished.
    """
    import functools
    import warnings

    from monostereo.match import rectify_pair, stretch_limits
    from monostereo.match.dense import DenseMatchWarning
    from monostereo.match.mgm import diagnose
    from monostereo.match.tiles import TileSearch, merge_tile_matches, plan_tiles
    from monostereo.pipeline.executor import InProcessExecutor, make_executor

    run = run or RunOptions()
    poses, rng, source = _dense_range(job, camera, refine, tie, pf)
    o = job.options
    rp = rectify_pair(images[0], images[1], camera=camera, pose1=poses[0], pose2=poses[1], depth_range_m=rng)
    h, w = rp.shape
    lo, num = rp.min_disparity, rp.num_disparities
    w_frame = int(rp.camera.image_size[0])
    if num >= min(w, w_frame):
        raise DataError(
            f"the disparity search range [{lo}, {lo + num}) px ({num} disparities, from the depth range "
            f"{rng[0]:.0f}-{rng[1]:.0f} m, {source}) must be narrower than the image ({min(w, w_frame)} px): "
            "narrow options.height_range_m to "
            "the terrain actually expected"
        )
    tile_px = _dense_tile_plan(job, images, rp, run)
    tiles = plan_tiles((h, w), tile_px=tile_px, margin_px=DENSE_TILE_MARGIN_PX,
                       disparity_range=(lo, lo + num - 1))
    lims = tuple(stretch_limits([img], [m & np.isfinite(img)]) for img, m in ((rp.image1, rp.mask1),
                                                                               (rp.image2, rp.mask2)))
    mid = int(round(0.5 * (rp.disparity_bounds[0] + rp.disparity_bounds[1])))
    search = TileSearch((h, w), int(lo), int(num), mid, lims, rp._kernel_parameters(1), rp._kernel_parameters(2),
                        tuple(int(v) for v in rp.camera.image_size), int(o.dense_step_px),
                        {"matcher": o.matcher, "block_size": int(o.dense_block_px)})
    # resume at tile granularity: the tiles finished by an earlier run of the same inputs
    from monostereo.match.tiles import TileMatches
    from monostereo.pipeline.stages import inputs_digest, load_stage, recorded_inputs, save_stage

    tile_digest = inputs_digest("dense tiles", digest, refine.positions, refine.rotations, list(rng), tile_px,
                                DENSE_TILE_MARGIN_PX, o.matcher, o.dense_block_px, o.dense_step_px)
    part_root = None if out is None else Path(out) / "stages" / "dense_tiles"
    done: dict[int, TileMatches] = {}
    if part_root is not None and (part_root / "stages").is_dir():
        for t in tiles:
            if recorded_inputs(part_root, t.index, "tile") == tile_digest:
                try:
                    done[t.index] = load_stage(part_root, t.index, "tile", TileMatches)
                except DataError:
                    pass  # unreadable: rerun it
    pending = [t for t in tiles if t.index not in done]
    total = len(tiles)

    work = [0.0]

    def finished(item) -> None:
        res = item.result
        work[0] += item.seconds
        done[res.index] = res
        if part_root is not None and total > 1:
            save_stage(part_root, res.index, "tile", res, inputs=tile_digest)
        if run.tasks:
            run.tasks("dense", len(done), total, getattr(ex, "dashboard_link", None))

    ex = InProcessExecutor()
    if pending and (run.workers is not None or run.scheduler is not None):
        ex = make_executor(workers=run.workers, scheduler=run.scheduler)
    t_wall = time.perf_counter()
    with ex:
        t_map = time.perf_counter()
        if run.tasks:
            run.tasks("dense", len(done), total, getattr(ex, "dashboard_link", None))
        ex.map(functools.partial(_dense_tile_item, search), _TileCrops(rp, pending), on_result=finished)
        executor = ex.description
        t_end = time.perf_counter()
    del rp
    merged = merge_tile_matches([done[t.index] for t in tiles])
    c1, c2, conf = merged["colrow1"], merged["colrow2"], merged["confidence"]
    if len(c1) == 0:
        raise DataError(
            f"dense matching found no valid match in the overlap (depth range {rng[0]:.0f}-{rng[1]:.0f} m from "
            f"{source}): check the frames overlap, the poses, and options.height_range_m"
        )
    diags = diagnose(merged["at_range_edge"], merged["fraction_valid"], lo, num)
    for msg in diags:
        warnings.warn(msg, DenseMatchWarning, stacklevel=2)
    info = {"count": total, "core_px": int(tile_px), "margin_px": DENSE_TILE_MARGIN_PX, "run": len(pending),
            "reused": total - len(pending), "executor": executor, "memory_gb": float(run.memory_gb),
            "items_s": work[0], "map_s": t_end - t_map, "startup_s": t_map - t_wall}
    return DenseStage(c1, c2, merged["fraction_valid"], [float(rng[0]), float(rng[1])], source,
                      merged["n_rejected_lr"], conf, list(diags), info)


def _dense_tile_plan(job, images, rp, run: RunOptions) -> int:
    """The tile core (px) of the dense stage from the memory budget ``run.memory_gb``.

    The budget holds what the stage keeps (the frames, the rectified pair: 10 B per canvas
    pixel, the matches: 36 B per match, counted as one per canvas pixel over the step squared)
    and one tile per core of this machine (or per worker, when more workers are asked;
    :func:`monostereo.match.tiles.dense_bytes_per_pixel` of its read window: the core plus
    ``DENSE_TILE_MARGIN_PX`` on every side and the disparity span).

    Raises
    ------
    ConfigError
        Not even a ``DENSE_MIN_TILE_PX`` core fits: the message gives the figure needed.
    """
    from monostereo.match.tiles import dense_bytes_per_pixel, tile_size_for_memory

    h, w = rp.shape
    o = job.options
    if not (isinstance(run.memory_gb, (int, float)) and math.isfinite(run.memory_gb) and run.memory_gb > 0):
        raise ConfigError(f"--memory-gb {run.memory_gb!r}: give a positive budget in GB, e.g. 4")
    budget = float(run.memory_gb) * 1e9
    resident = sum(int(i.nbytes) for i in images) + 10.0 * h * w + 36.0 * h * w / o.dense_step_px**2
    # tiles in flight at once: the cores of this machine (or more workers, if asked). The plan
    # does not depend on how the tiles run, so 1 process or N <= cores workers give the same
    # tiles and the same products bit for bit; a remote cluster's workers each hold one tile
    import os

    per_worker = max(int(run.workers or 1), os.cpu_count() or 1)
    bpp = dense_bytes_per_pixel(o.matcher, rp.num_disparities)
    m, span = DENSE_TILE_MARGIN_PX, rp.num_disparities
    need_tile = bpp * (DENSE_MIN_TILE_PX + 2 * m) * (DENSE_MIN_TILE_PX + 2 * m + span)
    item_budget = (budget - resident) / per_worker
    if item_budget < need_tile:
        need = (resident + per_worker * need_tile) / 1e9
        raise ConfigError(
            f"--memory-gb {run.memory_gb:g}: the dense stage needs at least {need:.2f} GB here (frames and the "
            f"{w} x {h} px rectified pair {resident / 1e9:.2f} GB, and {per_worker} tile(s) of a "
            f"{DENSE_MIN_TILE_PX} px core with {m} px margins and {span} disparities at {bpp:.0f} B/px, "
            f"{need_tile / 1e9:.2f} GB each): raise --memory-gb to {math.ceil(need * 10) / 10:g} or more"
        )
    tile = tile_size_for_memory(item_budget, bytes_per_pixel=bpp, margin_px=m, disparity_span_px=span)
    return int(min(tile, max(h, w)))


def _paper_points(xy, poses, camera) -> np.ndarray:
    """The paper's model (eqs. 9, 10, 13, 14) in the conventional frame of S1, back in object coordinates."""
    from monostereo.geometry.intersection import intersect

    p1, p2 = poses
    R1 = p1.rotation
    conv = [Pose(np.zeros(3), np.eye(3)), Pose(R1.T @ (p2.position - p1.position), R1.T @ p2.rotation)]
    res = intersect(xy, conv, camera, model="paper")
    return p1.position + _rows_dot(res.xyz, R1.T)  # see ProductFrame


def _stage_intersect(job, camera, refine: RefineStage, dense: DenseStage, tie: TieStage, tilt_frame) -> IntersectStage:
    from monostereo.geometry.intersection import intersect

    poses = _poses_from(refine.positions, refine.rotations)
    pitch = _pitch(camera)
    xy = np.stack([camera.photo_from_pixel(dense.colrow1), camera.photo_from_pixel(dense.colrow2)])
    o = job.options
    F = np.asarray(tilt_frame, float)
    a_sig = refine.alpha_sigma if math.isfinite(refine.alpha_sigma) else 0.0
    sigma = o.dense_sigma_px * pitch
    min_angle = math.radians(o.min_angle_deg)
    names, C = _pose_unknowns(refine, a_sig)
    if o.model == "rigorous":
        res = intersect(xy, poses, camera, model="rigorous", min_angle_rad=min_angle)
    else:
        res = intersect(xy, poses, camera, model=o.model, sigma=sigma, min_angle_rad=min_angle)
    covariance, sens = _point_covariance(xy, poses, camera, res, o.model, sigma, F, names, C, a_sig)
    conf = getattr(dense, "confidence", None)
    if conf is not None and len(conf) == len(covariance) and names == ["frame2.dtheta_y"]:
        # the image part (total - tilt part) grows as 1 / confidence^2 (confidence 1: dense_sigma_px)
        k = (1.0 / np.clip(conf, 0.25, 1.0) ** 2 - 1.0).astype(np.float32)
        covariance = covariance + k[:, None, None] * (covariance - (a_sig**2 * sens[:, :, None] * sens[:, None, :]))
    fin = np.isfinite(res.angle)
    med = float(np.degrees(np.median(res.angle[fin]))) if fin.any() else float("nan")
    if not (med >= o.min_angle_deg):
        raise DegenerateGeometryError(
            f"median intersection angle {med:.4g} deg is below options.min_angle_deg = {o.min_angle_deg:g} deg: "
            "too little parallax for heights; use frames further apart (a longer base S1-S2)"
        )
    n = xy.shape[1]
    paper_index = np.arange(n)
    if n > _PAPER_POINTS:  # only statistics are reported: a fixed random subset (IntersectStage)
        paper_index = np.sort(np.random.default_rng(0).choice(n, _PAPER_POINTS, replace=False))
    try:
        xyz_paper = _paper_points(xy[:, paper_index], poses, camera)
    except MonostereoError:
        xyz_paper = np.full((len(paper_index), 3), np.nan)
    txy = np.stack([camera.photo_from_pixel(tie.colrow1), camera.photo_from_pixel(tie.colrow2)])
    tie_xyz = intersect(txy, poses, camera, model=o.model).xyz
    # float32 for the (N, 3, 3) covariance and the sensitivity: 7 digits are plenty for sigmas
    return IntersectStage(res.xyz, covariance.astype(np.float32, copy=False), res.miss_distance, res.angle,
                          res.flags.astype(np.int32, copy=False), xyz_paper, paper_index, tie_xyz, res.flag_counts(),
                          med, sens.astype(np.float32, copy=False), a_sig)


def _pose_unknowns(refine: RefineStage, a_sig: float) -> tuple[list, np.ndarray]:
    """The pose unknowns whose covariance stage 6 propagates: mode "eo", all the refinement
    estimated (frame 2's position and angles, the common pitch); mode "tilt", refinement off
    or an empty ``pose_covariance``: the tilt alone (``["frame2.dtheta_y"]``, a_sig^2)."""
    pc = refine.pose_covariance or {}
    names = list(pc.get("names", []))
    if refine.summary.get("mode") == "eo" and names:
        return names, np.asarray(pc["covariance"], float).reshape(len(names), len(names))
    return ["frame2.dtheta_y"], np.array([[a_sig**2]])


def _pose_generators(names, F: np.ndarray, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, n_frames, 3) object-frame translations (m/m) and rotation vectors (rad/rad) of each
    pose unknown (``RefineStage.pose_covariance`` convention: corrections along/about the rows
    of the conventional frame F)."""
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


def _point_covariance(xy, poses, camera, res, model: str, sigma: float, F, names, C, a_sig: float):
    """Per-point covariance (N, 3, 3) m^2, float32, = image part + pose part S C S^T, and the
    tilt sensitivity s = dP/dalpha (N, 3) m/rad.

    S = dP/d(pose unknowns) (:func:`_pose_generators`). The tilt alone (k = 1) is the
    historical path: ``rigorous_covariance(rotation_frame=1, rotation_axis=F[1])`` (rigorous)
    or a forward difference of 1e-6 rad (other models). More unknowns (mode "eo"): analytic
    ``pose_covariance`` (rigorous) or central differences of the intersection (other models).
    """
    from monostereo.geometry.intersection import intersect, pose_covariance, rigorous_covariance

    axis = F[1] / np.linalg.norm(F[1])
    if names == ["frame2.dtheta_y"]:
        # how a tilt error moves each point (m/rad: camera 2 turned about the conventional Y,
        # i.e. R2 -> F^T Ry(t) F R2, a rotation about the object-frame axis F[1]), and the tilt's
        # share of the covariance: alpha_sigma^2 s s^T
        if model == "rigorous":
            # analytic, in one pass over the points (float32: 7 digits are plenty for sigmas)
            return rigorous_covariance(xy, poses, camera, res.xyz, sigma, rotation_frame=1, rotation_axis=axis,
                                       rotation_sigma=a_sig, dtype=np.float32)
        from monostereo.geometry.rotation import ry

        step = 1e-6
        turned = [poses[0], Pose(poses[1].position, F.T @ ry(step) @ F @ poses[1].rotation)]
        sens = (intersect(xy, turned, camera, model=model).xyz - res.xyz) / step
        sens = np.where(np.isfinite(sens), sens, 0.0)
        return res.covariance + a_sig**2 * sens[:, :, None] * sens[:, None, :], sens
    gt, gw = _pose_generators(names, F, len(poses))
    ia = names.index("frame2.dtheta_y") if "frame2.dtheta_y" in names else None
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


def _ground_pixel(camera: Camera, pose1: Pose, pts_object) -> float:
    # the median depth of a regular subsample of at most ~100 000 points (rounded by nice_spacing)
    dep = depth(pts_object[:: max(1, len(pts_object) // 100_000)], pose1)
    return float(np.median(dep) * _pitch(camera) / camera.fx)


def _write_lonlat_dem(job, pts_object, sigma_z, spacing: float, out: Path) -> dict:
    """``dem_lonlat.tif`` + ``_sigma.tif`` of a planet-centred job: the points, spacing (as the
    meridian arc), statistics and hole filling of ``dem.tif``, on the body's IAU lon/lat grid,
    heights above its reference (sigma: the points' sigma along the product frame's up)."""
    from monostereo.planet import get_body
    from monostereo.io.products import write_lonlat_dem_products
    from monostereo.products.dem import cell_random_sigma, grid_lonlat, lonlat_points

    body = get_body(job.planet.name)
    llh, centre = lonlat_points(pts_object, body)  # wrapped about the scene's mean longitude
    ll = grid_lonlat(llh, body, lon_centre_deg=centre, sigma_h=np.maximum(sigma_z, 1e-6), spacing_m=spacing,
                     fill_holes=job.options.fill_holes_cells)
    corr = cell_random_sigma(ll.dem.grid, llh, sigma_z, ll.dem.z.shape, step_px=job.options.dense_step_px,
                             window_px=job.options.dense_block_px)  # as dem.tif's (random part, per cell)
    corr[~np.isfinite(ll.dem.z) | ll.dem.filled] = np.nan
    return write_lonlat_dem_products(out, replace(ll, dem=replace(ll.dem, sigma=corr)))


@numba.njit(cache=True)
def _product_sigmas(cov9, weights):  # pragma: no cover - compiled
    """``(sigma_xyz, sigma_z)`` from the (N, 9) float32 covariances: the variances along the
    product axes ``v = cov9 @ weights`` (float32, as ``_rows_dot``), then in float64
    ``sigma_xyz = sqrt(|v|)`` where ``v >= 0`` (NaN elsewhere) and ``sigma_z = sqrt(max(v_z, 0))``:
    one pass instead of four array operations (0.5 s -> 0.03 s for 2.7 M points)."""
    n = cov9.shape[0]
    sig = np.empty((n, 3))
    sz = np.empty(n)
    zero = np.float32(0.0)
    for i in range(n):
        for j in range(3):
            s = zero
            for q in range(9):
                s += cov9[i, q] * weights[q, j]
            v = np.float64(s + zero)
            sig[i, j] = np.sqrt(abs(v)) if v >= 0 else np.nan
            if j == 2:
                sz[i] = np.sqrt(v) if v > 0 else (0.0 if v <= 0 else np.nan)
    return sig, sz


def _stage_products(job, camera, images, refine: RefineStage, inter: IntersectStage, pf: ProductFrame,
                    out: Path, writers) -> tuple[ProductsStage, dict]:
    """The DEM arrays, and every product file submitted to the executor ``writers``.

    Returns the record (its ``paths`` are filled by :func:`_finish_products`) and the futures
    of the writers: the caller joins them (before it saves the record) so that the files are
    written while the next stage works. Each file is written atomically.
    """
    from monostereo.io.cloud import write_las, write_ply
    from monostereo.io.products import write_dem_products
    from monostereo.products.dem import GridSpec, cell_random_sigma, grid_points, nice_spacing, slope_match_factor

    poses = _poses_from(refine.positions, refine.rotations)
    ok = (inter.flags == 0) & np.all(np.isfinite(inter.xyz), axis=1)
    if ok.sum() < 3:
        raise DataError(f"only {int(ok.sum())} points passed the intersection checks (flags {inter.flag_counts}): "
                        "no products can be made; check the poses and the matches")
    every = bool(ok.all())  # the usual case: no copies of the (N, 3) and (N, 3, 3) arrays
    pts_object = inter.xyz if every else inter.xyz[ok]
    xyz = pf.local_from_object(pts_object)
    R = pf.R_object_from_local
    # the diagonal of R^T C R (the variances along the product axes; nothing uses the rest):
    # var_i = sum_jk R_ji R_ki C_jk, one (N, 9) x (9, 3) product (float32: see IntersectStage)
    weights = (R[:, None, :] * R[None, :, :]).reshape(9, 3)
    cov_ok = inter.covariance if every else inter.covariance[ok]
    sig_xyz, sigma_z = _product_sigmas(np.ascontiguousarray(cov_ok.reshape(-1, 9), np.float32),
                                       np.ascontiguousarray(weights, np.float32))
    outs = job.outputs
    o = job.options
    futures: dict = {}
    # the writers are independent: the clouds (the longest: LAS 0.6 s, PLY 0.5 s on the 2048 px
    # scene) start first, while this thread grids the DEM; laspy/numpy, GDAL and zlib release the GIL
    if outs.cloud:
        fields = dict(sigma=sig_xyz, miss=inter.miss if every else inter.miss[ok],
                      angle=inter.angle if every else inter.angle[ok], crs=pf.crs)
        futures["las"] = writers.submit(write_las, out / "cloud.las", xyz, **fields)
        futures["ply"] = writers.submit(write_ply, out / "cloud.ply", xyz, **fields)
    if o.dem_spacing_m is not None:
        spacing = float(o.dem_spacing_m)
    else:  # two ground pixels (x the dense step), rounded up to 1, 2, 2.5, 5 x 10^k m
        spacing = nice_spacing(2.0 * o.dense_step_px * _ground_pixel(camera, poses[0], pts_object))
    grid = GridSpec.from_points(xyz[:, :2], spacing)
    dem = grid_points(xyz, sigma_z=np.maximum(sigma_z, 1e-6), grid=grid, fill_holes=o.fill_holes_cells)
    # the shared part (issue 12): the tilt's share of each point's height variance, a_sig^2 (s . up)^2,
    # is common to all points (a bias with a known sigma); the rest is random per point
    up = R[:, 2]
    s_up = np.asarray(inter.alpha_sensitivity if every else inter.alpha_sensitivity[ok], float) @ up
    a_sig = float(inter.alpha_sigma) if math.isfinite(inter.alpha_sigma) else 0.0
    shared = (a_sig * s_up) ** 2
    sigma_random = np.sqrt(np.maximum(sigma_z**2 - shared, 0.0))
    # slopes: a window of b px on terrain whose parallax changes by gamma px per px (gamma = B/H x
    # slope) is matched with an extra error of ~ gamma b / 5 px (products.dem.slope_match_factor)
    base = float(np.linalg.norm(poses[1].position - poses[0].position))
    dep = depth(pts_object, poses[0])
    sigma_random = sigma_random * slope_match_factor(dem, xyz, base / np.maximum(dep, 1e-9),
                                                     sigma_px=o.dense_sigma_px, window_px=o.dense_block_px)
    corr = cell_random_sigma(grid, xyz, sigma_random, dem.z.shape, step_px=o.dense_step_px,
                             window_px=o.dense_block_px)
    corr[~np.isfinite(dem.z) | dem.filled] = np.nan
    dem = replace(dem, sigma=corr)
    systematic = float(np.sqrt(np.mean(shared))) if len(shared) else float("nan")
    bias_sigma = float(a_sig * abs(np.mean(s_up))) if len(s_up) else float("nan")
    jobs: dict[str, Callable[[], object]] = {}
    if outs.dem_lonlat and job.trajectory.frame == "body_fixed":  # the longest of these (0.6 s) first
        jobs["dem_lonlat"] = lambda: _write_lonlat_dem(job, pts_object, sigma_random, spacing, out)
    if outs.dem:
        jobs["dem"] = lambda: write_dem_products(out, dem, crs=pf.crs)
    if outs.ortho:
        from monostereo.io.products import write_orthoimage
        from monostereo.products.ortho import orthoimage

        def to_pixels(pts):
            obj = pf.object_from_local(pts)
            return camera.pixel_from_photo(project(obj, poses[0], camera))

        jobs["ortho"] = lambda: write_orthoimage(out / "ortho.tif", orthoimage(images[0], dem, None, to_pixels),
                                                 dem.grid, crs=pf.crs)
    if outs.hillshade:
        from monostereo.io.products import write_hillshade_png

        jobs["hillshade"] = lambda: write_hillshade_png(out / "hillshade.png", dem.z, dem.spacing)
    futures.update({k: writers.submit(fn) for k, fn in jobs.items()})
    valid_sigma = dem.sigma[np.isfinite(dem.sigma)]
    predicted = float(np.median(valid_sigma)) if valid_sigma.size else float("nan")
    rec = ProductsStage(dem.grid.x_min, dem.grid.y_max, dem.grid.spacing, dem.z, dem.sigma,
                        dem.count.astype(np.int32), {}, int(ok.sum()), predicted, systematic, bias_sigma,
                        float(np.sqrt(np.mean(valid_sigma**2))) if valid_sigma.size else float("nan"))
    return rec, futures


def _finish_products(rec: ProductsStage, futures: dict) -> None:
    """Wait for the writers of :func:`_stage_products` (re-raising the first error, in the
    summary's order) and put their paths first in ``rec.paths``."""
    written = {k: futures[k].result() for k in ("dem", "dem_lonlat", "las", "ply", "ortho", "hillshade")
               if k in futures}
    paths: dict[str, str] = {}
    for k, w in written.items():
        if isinstance(w, dict):
            paths.update({name: str(p) for name, p in w.items()})
        else:
            paths[k] = str(w)
    extra = dict(rec.paths)  # e.g. tiepoints_csv, written by the driver
    rec.paths.clear()
    rec.paths.update({**paths, **extra})


def _write_tie_observations(job, camera, tie: TieStage, out: Path) -> str:
    from monostereo.io.observations import write_observations

    xy = np.stack([camera.photo_from_pixel(tie.colrow1), camera.photo_from_pixel(tie.colrow2)])
    ids = [f"t{k + 1}" for k in range(xy.shape[1])]
    return str(write_observations(out / "tiepoints.csv", xy, ids, job.frame_names, camera=camera, units="px"))


def _dem_of(rec: ProductsStage):
    from monostereo.products.dem import Dem, GridSpec

    h, w = rec.z.shape
    grid = GridSpec(rec.x_min, rec.y_max, rec.spacing, w, h)
    return Dem(grid, rec.z, rec.sigma, rec.count, np.full(rec.z.shape, np.nan), np.zeros(rec.z.shape, bool),
               weighted=True, n_points=rec.n_points)


def _truth_poses(job) -> list[Pose] | None:
    t = job.truth
    if t is None or not t.poses:
        return None
    by = {p.name: p for p in t.poses}
    missing = [n for n in job.frame_names if n not in by]
    if missing:
        raise ConfigError(f"truth.poses lacks frame(s) {missing}: give one pose per [[frames]] name")
    return [Pose(by[n].position_m, np.asarray(by[n].R_object_from_camera, float)) for n in job.frame_names]


def seen_by_both(grid, truth_z, pf: ProductFrame, camera: Camera, poses) -> np.ndarray:
    """(H, W) bool: DEM cells whose (true) ground point projects inside both frames, in front.

    Occlusions are not tested (a cell hidden behind relief in one frame still counts).
    """
    xs, ys = grid.cell_centres()
    X, Y = np.meshgrid(xs, ys) if np.ndim(xs) == 1 else (xs, ys)
    pts = np.stack([X.ravel(), Y.ravel(), np.nan_to_num(np.asarray(truth_z, float)).ravel()], -1)
    obj = pf.object_from_local(pts)
    w, h = camera.image_size
    seen = np.isfinite(np.asarray(truth_z, float)).ravel()
    for p in poses:
        cr = camera.pixel_from_photo(project(obj, p, camera))
        seen &= (depth(obj, p) > 0) & (cr[:, 0] >= 0) & (cr[:, 0] <= w - 1) & (cr[:, 1] >= 0) & (cr[:, 1] <= h - 1)
    return seen.reshape(np.shape(truth_z))


def _evaluate(job, camera, tilt, refine, inter, prod, pf) -> tuple[dict, np.ndarray | None]:
    """Truth comparisons (only with [truth]): tilt errors, DEM statistics, fill, paper model."""
    from monostereo.refine import relative_tilt

    ev: dict = {}
    truth_poses = _truth_poses(job)
    true_tilt = None
    if job.truth is not None and job.truth.tilt_rad is not None:
        true_tilt = float(job.truth.tilt_rad)
    elif truth_poses is not None:
        true_tilt = relative_tilt(truth_poses[0], truth_poses[1], tilt.frame)
    if true_tilt is not None:
        ev["tilt_truth_rad"] = true_tilt
        err = {m: a - true_tilt for m, a in tilt.alphas.items()}
        err["refined"] = refine.alpha - true_tilt
        ev["tilt_error_rad"] = err
        ev["refined_alpha_error_sigmas"] = (refine.alpha - true_tilt) / refine.alpha_sigma if refine.alpha_sigma > 0 else None
    pi = inter.paper_index
    ok = (inter.flags[pi] == 0) & np.all(np.isfinite(inter.xyz[pi]), axis=1)
    diff = inter.xyz_paper[ok] - inter.xyz[pi[ok]]
    if np.isfinite(diff).all() and ok.any():
        # local(paper) - local(rigorous) = (paper - rigorous) R: one product, no origin
        d_local = _rows_dot(diff, pf.R_object_from_local)
        ev["paper_model_error_m"] = float(np.sqrt(np.mean(np.sum(d_local**2, axis=1))))
        ev["paper_model_height_error_rms_m"] = float(np.sqrt(np.mean(d_local[:, 2] ** 2)))
        ev["paper_model_height_error_mean_m"] = float(np.mean(d_local[:, 2]))
    truth_on_grid = None
    if job.truth is not None and job.truth.dem is not None:
        from monostereo.io.products import read_dem
        from monostereo.products.dem import dem_error_stats, resample_to_grid

        path = job.resolve(job.truth.dem)
        if not path.is_file():
            raise ConfigError(f"truth.dem = {job.truth.dem!r}: file {str(path)!r} does not exist; check the path")
        dem = _dem_of(prod)
        truth = read_dem(path, bounds=dem.grid.bounds, georeferenced=True)
        tgrid, tz = truth.grid, truth.z  # only the part under the DEM (+2 cells)
        truth_on_grid = resample_to_grid(tgrid, tz, dem.grid)
        stats = dem_error_stats(dem.z, truth_on_grid)
        seen = seen_by_both(dem.grid, truth_on_grid, pf, camera, truth_poses or _poses_from(refine.positions,
                                                                                             refine.rotations))
        filled_seen = np.isfinite(dem.z) & seen
        ev["dem"] = {k: float(v) for k, v in stats.items()}
        ev["dem_fill_fraction"] = float(filled_seen.sum() / max(int(seen.sum()), 1))
        ev["dem_cells_seen"] = int(seen.sum())
        # the same on the cells with an own point (not hole-filled) only
        e = dem.z - truth_on_grid
        own = np.isfinite(e) & (prod.count > 0)
        ev["dem_rmse_own_cells_m"] = float(np.sqrt(np.mean(e[own] ** 2))) if own.any() else float("nan")
        ev["dem_mean_error_m"] = float(stats["mean"])
    ev["predicted_sigma_z_m"] = prod.predicted_sigma_z_m
    ev["predicted_systematic_sigma_z_m"] = prod.predicted_systematic_sigma_z_m
    ev["predicted_bias_sigma_m"] = prod.predicted_bias_sigma_m
    ev["predicted_sigma_z_rms_m"] = prod.predicted_sigma_z_rms_m
    return ev, truth_on_grid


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


def _budget(job, camera, tilt: TiltStage, inter: IntersectStage, pf: ProductFrame):
    from monostereo.budget import ErrorSources, reconstruction_budget

    tr = job.trajectory
    poses = _poses_from(tilt.positions, tilt.rotations)
    # the point nearest the median product-frame x, y of the good points, and a regular subsample
    ok, xy = _good_local_xy(inter.xyz, inter.flags, pf.origin, np.ascontiguousarray(pf.R_object_from_local[:, :2]))
    centre = np.median(xy, axis=0)
    ref = ok[_nearest(xy, centre[0], centre[1])]
    step = max(1, len(ok) // _BUDGET_POINTS)
    sample = np.concatenate([inter.xyz[ref:ref + 1], inter.xyz[ok[::step]]])
    sources = ErrorSources(s1=_sigma_scalar(tr.s1_sigma_m), d=_sigma_scalar(tr.d_sigma_m), s2=_sigma_scalar(tr.s2_sigma_m))
    return reconstruction_budget(camera, poses, tr.s1_m, tr.d_m, tr.s2_m, sources=sources,
                                 image_sigma_px=job.options.dense_sigma_px, method=tilt.method, points=sample,
                                 frame=pf.R_object_from_local.T, mu=_mu(job), times=tr.times_s)


def _stage_report(job, camera, images, tilt, tie, refine, dense, inter, prod, pf, out: Path, timings: dict) -> ReportStage:
    from monostereo.report.reconstruction import ReportInputs, write_report

    ev, truth_on_grid = _evaluate(job, camera, tilt, refine, inter, prod, pf)
    notes = []
    try:
        budget = _budget(job, camera, tilt, inter, pf)
        bsum = budget.summary()
        table = budget.report_table()
        notes.append(
            f"Error budget of the trajectory-only tilt ({tilt.method}), image sigma {job.options.dense_sigma_px:g} px: "
            f"dominant source {budget.dominant_source}."
        )
    except MonostereoError as exc:
        bsum, table = {"error": str(exc)}, None
        notes.append(f"error budget omitted: {exc}")
    for m, e in tilt.errors.items():
        notes.append(f"tilt method {m} not available: {e}")
    notes.extend(getattr(dense, "diagnostics", None) or [])
    if dense.depth_range_source:
        notes.append(f"disparity search from {dense.depth_range_source}: depth {dense.depth_range_m[0]:.0f}-"
                     f"{dense.depth_range_m[1]:.0f} m")
    notes.append("The DEM sigma raster is the random part per cell: the mean of its matches, whose errors are "
                 "correlated through the shared matching window; the pose/tilt part is common to all cells and "
                 f"given apart (systematic sigma {prod.predicted_systematic_sigma_z_m:.3g} m).")
    notes.extend(f"warning: {w}" for w in tilt.warnings)
    tilt_rad = dict(tilt.alphas)
    tilt_sigma = dict(tilt.sigmas)
    if refine.refined:
        tilt_rad["refined"] = refine.alpha
        tilt_sigma["refined"] = refine.alpha_sigma
    summary = {
        "frames": ", ".join(job.frame_names),
        "tilt method": tilt.method,
        "tilt alpha (rad)": refine.alpha,
        "tilt sigma (rad)": refine.alpha_sigma,
        "tie points": len(tie.colrow1),
        "dense matches": len(dense.colrow1),
        "dense fraction valid": dense.fraction_valid,
        "points in the cloud": prod.n_points,
        "median intersection angle (deg)": inter.median_angle_deg,
        "DEM spacing (m)": prod.spacing,
        "predicted sigma_z, median (m)": prod.predicted_sigma_z_m,
        "predicted systematic sigma_z (m)": prod.predicted_systematic_sigma_z_m,
        "predicted sigma of the DEM's mean error (m)": prod.predicted_bias_sigma_m,
        "tilt choice": tilt.reason,
    }
    for k, v in timings.items():
        summary[f"time {k} (s)"] = round(v, 2)
    rep = None
    if job.outputs.report:
        inputs = ReportInputs(
            title="monostereo reconstruction", summary=summary, notes=notes, frames=images,
            frame_names=job.frame_names, tilt_rad=tilt_rad, tilt_truth_rad=ev.get("tilt_truth_rad"),
            tilt_sigma_rad=tilt_sigma, residuals_px=refine.residuals_px,
            residuals_before_px=refine.residuals_before_px, residual_colrow=refine.residual_colrow, residual_frame=1,
            dem=_dem_of(prod), truth_dem=truth_on_grid, budget=table,
        )
        rep = write_report(out, inputs)
    return ReportStage(ev, bsum, "" if rep is None else str(rep.html))


# ----------------------------------------------------------------------------------------
# what each stage reads (the resume reruns every stage whose inputs changed)
# ----------------------------------------------------------------------------------------
#: The job keys each stage reads ("section" or "section.key"); each stage's digest also
#: chains the digest of the stage before it (whose record it reads). An ``options`` key not
#: named here (a new one) counts as read by stages 3-8.
STAGE_INPUTS: dict[str, tuple[str, ...]] = {
    "load": ("camera", "frames"),
    "tilt": ("frames", "trajectory", "planet", "attitude"),
    "tiepoints": ("camera", "options.height_range_m", "options.depth_range_m", "options.max_features"),
    "refine": ("camera", "attitude", "options.refine", "options.refine_mode", "options.refine_max_points",
               "options.tie_sigma_px"),
    "dense": ("options.height_range_m", "options.depth_range_m", "options.dense_step_px", "options.dense_block_px"),
    "intersect": ("options.model", "options.min_angle_deg", "options.dense_sigma_px"),
    "products": ("outputs", "options.dem_spacing_m", "options.dense_step_px", "options.fill_holes_cells"),
    "report": ("truth", "options.dense_sigma_px"),
}


def _file_digest(path: Path) -> str:
    from monostereo.io.atomic import sha256_of

    try:
        return sha256_of(path)
    except OSError:
        return "missing"


def stage_digests(job: ReconstructJob) -> dict[str, str]:
    """The digest of the inputs of every stage (:data:`STAGE_INPUTS`, chained), by name.

    Files are digested by content: the frames (stage 1), the attitude table (stage 2), the
    truth DEM (stage 8); the ephemeris/TLE enter through the resolved trajectory values."""
    dump = job.model_dump(mode="json")
    named = {k.split(".", 1)[1] for keys in STAGE_INPUTS.values() for k in keys if k.startswith("options.")}
    unnamed = sorted(set(dump.get("options", {})) - named)
    extra = {"load": [_file_digest(p) for p in job.image_paths]}
    if job.attitude.table:
        extra["tilt"] = [_file_digest(job.resolve(job.attitude.table))]
    if job.truth is not None and job.truth.dem:
        extra["report"] = [_file_digest(job.resolve(job.truth.dem))]
    out, previous = {}, ""
    for k, name in STAGES:
        parts = {}
        for key in STAGE_INPUTS[name]:
            sec, _, sub = key.partition(".")
            v = dump.get(sec)
            parts[key] = v.get(sub) if sub and isinstance(v, dict) else v
        if k >= 3:
            parts.update({f"options.{u}": dump["options"][u] for u in unnamed})
        previous = out[name] = inputs_digest(name, parts, extra.get(name, []), previous)
    return out


#: Files the report stage writes (a resume from stage 8 carries the other products over).
_REPORT_FILES = ("report.html", "figures", "summary.json")


# ----------------------------------------------------------------------------------------
# the driver
# ----------------------------------------------------------------------------------------
@dataclass
class ReconstructionResult:
    """What :func:`reconstruct` did.

    Attributes
    ----------
    out_dir : Path
    summary : dict
        JSON-ready: tilt by method, refined alpha and sigma, counts, products, timings,
        predicted precision, and (with ``[truth]``) the evaluation.
    records : dict
        Stage name -> its record (dataclass of arrays).
    """

    out_dir: Path
    summary: dict
    records: dict = field(default_factory=dict, repr=False)


ProgressFn = Callable[[int, int, str, float | None], None]


def reconstruct(job, out_dir, *, start: int = 1, progress: ProgressFn | None = None,
                overwrite: bool = False, memory_gb: float = 4.0, workers: int | None = None,
                scheduler: str | None = None, tasks: Callable | None = None) -> ReconstructionResult:
    """Run the reconstruction stages ``start`` .. 8 (earlier stages are read from ``OUT/stages``).

    Parameters
    ----------
    job : ReconstructJob or path
        The job (:func:`monostereo.io.reconstruct_job.load_reconstruct_job`).
    out_dir : path
        Output folder (created): products, report, ``stages/``.
    start : int
        First stage to run (1-8); the records of stages ``< start`` must exist. A stage
        before ``start`` whose inputs changed since its record was written (the digests of
        :func:`stage_digests`) is rerun, with every stage after it; the summary names the
        stages reused and rerun.
    progress : callable, optional
        ``progress(stage, n_stages, name, seconds)``: ``seconds`` None when a stage starts,
        its duration when it ends.
    overwrite : bool
        Accept an output folder holding files reconstruct did not write
        (:class:`monostereo.io.atomic.OutputFolder`; they are left alone).
    memory_gb : float
        Memory budget (GB) of the dense stage: it sets the tile size (:class:`RunOptions`); a
        budget that cannot hold one tile is refused before any work, with the figure needed.
    workers : int, optional
        Run the dense tiles on a dask.distributed LocalCluster of this many worker processes
        (default: in this process). The results are the same bit for bit.
    scheduler : str, optional
        ``tcp://host:port`` of an existing dask cluster (workers that see the same files).
    tasks : callable, optional
        ``tasks(stage_name, done, total, dashboard_link)`` as the work items of a stage finish.

    Returns
    -------
    ReconstructionResult

    Raises
    ------
    ConfigError
        A bad job or ``start``.
    DataError
        Unreadable or mismatched frames, too few matches, missing stage records.
    DegenerateGeometryError
        Too little parallax (the intersection angle is named), bad trajectory points.
    """
    if not isinstance(job, ReconstructJob):
        job = load_reconstruct_job(job)
    n = len(STAGES)
    if not (isinstance(start, int) and 1 <= start <= n):
        raise ConfigError(f"--from {start!r}: give a stage number 1-{n} ({', '.join(f'{k} {s}' for k, s in STAGES)})")
    out = Path(out_dir)
    from monostereo.io.atomic import OutputFolder
    from monostereo.io.jobfile import camera_from_config

    camera = camera_from_config(job.camera)
    _pitch(camera)
    if job.truth is not None and job.truth.dem and not job.resolve(job.truth.dem).is_file():
        raise ConfigError(f"truth.dem = {job.truth.dem!r}: file {str(job.resolve(job.truth.dem))!r} does not exist; "
                          "check the path (relative to the job file) or remove the key")
    _check_station_order(job)
    run = RunOptions(memory_gb, workers, scheduler, tasks)
    _check_run_options(job, camera, run)
    with OutputFolder(out, command="reconstruct", overwrite=overwrite, internal=("stages",)) as folder:
        return _run_stages(job, camera, out, folder, start, progress, run)


def _check_run_options(job, camera, run: RunOptions) -> None:
    """Refuse, before any stage, a budget that cannot hold the frames and one smallest tile."""
    from monostereo.match.tiles import dense_bytes_per_pixel

    if isinstance(run.memory_gb, bool) or not isinstance(run.memory_gb, (int, float)) or not (
            math.isfinite(run.memory_gb) and run.memory_gb > 0):
        raise ConfigError(f"--memory-gb {run.memory_gb!r}: give a positive budget in GB, e.g. 4")
    if run.workers is not None and (isinstance(run.workers, bool) or not isinstance(run.workers, int) or run.workers < 1):
        raise ConfigError(f"--workers {run.workers!r}: give a positive number of worker processes, e.g. 2")
    if run.workers is not None and run.scheduler is not None:
        raise ConfigError(f"--workers {run.workers} with --scheduler {run.scheduler}: an existing cluster brings its "
                          "own workers; give one of them")
    if run.scheduler is not None and not str(run.scheduler).startswith(("tcp://", "tls://", "inproc://", "ws://")):
        raise ConfigError(f"--scheduler {run.scheduler!r}: give the scheduler's address, e.g. tcp://10.0.0.5:8786")
    w, h = camera.image_size
    o = job.options
    frames = 2.0 * w * h * 2  # at most 16-bit frames (a lower bound of the stage's own figure)
    resident = frames + 10.0 * w * h + 36.0 * w * h / o.dense_step_px**2
    m = DENSE_TILE_MARGIN_PX
    tile = dense_bytes_per_pixel(o.matcher, 16) * (DENSE_MIN_TILE_PX + 2 * m) * (DENSE_MIN_TILE_PX + 2 * m + 16)
    import os

    need = resident + max(run.workers or 1, os.cpu_count() or 1) * tile
    if need > run.memory_gb * 1e9:
        raise ConfigError(
            f"--memory-gb {run.memory_gb:g}: a {w} x {h} px pair needs at least {need / 1e9:.2f} GB in the dense stage "
            f"(frames, rectified pair and matches {resident / 1e9:.2f} GB, one smallest tile per worker): raise "
            f"--memory-gb to {math.ceil(need / 1e8) / 10:g} or more"
        )


def _check_station_order(job: ReconstructJob) -> None:
    """S1 and S2 exchanged in the trajectory give a consistent pair (with an attitude that
    follows the trajectory the two views are congruent) and a DEM turned by 180 deg, so the
    images cannot tell. The velocities of the trajectory (an ephemeris, the inertial unit), when
    given, can: the chord S1 -> S2 points along the motion; so can the true poses of [truth]."""
    tr = job.trajectory
    if tr.velocities_m_s is not None and tr.s1_m is not None and tr.s2_m is not None:
        chord = np.asarray(tr.s2_m, float) - np.asarray(tr.s1_m, float)
        v1, _, v2 = (np.asarray(v, float) for v in tr.velocities_m_s)
        if float(chord @ v1) < 0 and float(chord @ v2) < 0:
            raise ConfigError(
                "trajectory.s1_m and s2_m look exchanged: the chord S1 -> S2 points against the velocity at both "
                "stations (trajectory.velocities_m_s); give S1 as the position of the first frame, S2 of the second")
    t = job.truth
    if t is None or not t.poses or job.trajectory.s1_m is None or job.trajectory.s2_m is None:
        return
    by = {p.name: np.asarray(p.position_m, float) for p in t.poses}
    n1, n2 = job.frame_names
    if n1 not in by or n2 not in by:
        return
    s1, s2 = np.asarray(job.trajectory.s1_m, float), np.asarray(job.trajectory.s2_m, float)
    same = np.linalg.norm(s1 - by[n1]) + np.linalg.norm(s2 - by[n2])
    swapped = np.linalg.norm(s1 - by[n2]) + np.linalg.norm(s2 - by[n1])
    if swapped < 0.1 * same:
        raise ConfigError(
            f"trajectory.s1_m and s2_m are exchanged: [truth] puts frame {n1!r} at s2_m and frame {n2!r} at s1_m "
            f"({same:.4g} m off as given, {swapped:.4g} m exchanged); give S1 as the position of the first frame")


def _run_stages(job, camera, out: Path, folder, start: int, progress, run: RunOptions | None = None
                ) -> ReconstructionResult:
    """The stages of :func:`reconstruct` inside its locked output folder: records in
    ``OUT/stages``, products in the run folder, switched in at the end."""
    n = len(STAGES)
    run_opts = run or RunOptions()
    records: dict = {}
    classes = {"load": LoadStage, "tilt": TiltStage, "tiepoints": TieStage, "refine": RefineStage, "dense": DenseStage,
               "intersect": IntersectStage, "products": ProductsStage, "report": ReportStage}
    digests = stage_digests(job)
    asked = start
    for k, name in STAGES:  # a stage before --from is reused only when its inputs are the same
        if k >= start:
            break
        recorded = recorded_inputs(out, k, name)
        if recorded is not None and recorded != digests[name]:  # (a missing record is an error below)
            start = k
            break
    for k, name in STAGES:
        if k < start:
            records[name] = load_stage(out, k, name, classes[name])
    clear_stages_from(out, start)
    reused = [name for k, name in STAGES if k < start]
    rerun = [name for k, name in STAGES if k >= start]
    prod_dir = folder.run_dir
    if start > 7:  # the products stage is reused: its files come over unchanged
        prev = folder.previous or {"files": {}}
        folder.carry(f for f in prev["files"] if f.split("/", 1)[0] not in _REPORT_FILES)
    timings: dict[str, float] = {}
    images = None
    if start > 1:
        images = _read_images(job, camera)
    pf = None
    if "tilt" in records:
        pf = product_frame_of(job, records["tilt"].frame)

    from concurrent.futures import ThreadPoolExecutor

    # the records are written by one background thread, in stage order (a record is never on
    # disk without those of the stages before it), while the next stage computes (the intersect
    # record is 250 MB, 0.1-0.4 s); the records are not modified once saved; joined at the end
    recorder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="records")
    saved: list = []

    def save(k: int, name: str, rec) -> None:
        saved.append(recorder.submit(save_stage, out, k, name, rec, inputs=digests[name]))

    def run(k: int, name: str, fn, save_record: bool = True):
        if progress:
            progress(k, n, name, None)
        t0 = time.perf_counter()
        rec = fn()
        if save_record:
            save(k, name, rec)
        timings[name] = time.perf_counter() - t0
        records[name] = rec
        if progress:
            progress(k, n, name, timings[name])
        return rec

    # the product files are written by two threads while the report renders (it reads only the
    # records): the products record is saved once they are all complete (each file is atomic),
    # just before the report's, so that a crash before leaves no products record (--from 7 redoes it)
    writers = ThreadPoolExecutor(max_workers=2, thread_name_prefix="products")
    product_files: dict = {}  # writer -> future, of the products stage run here
    try:
        for k, name in STAGES:
            if k < start:
                continue
            r = records
            if name == "load":
                holder = {}

                def _load():
                    rec, imgs = _stage_load(job, camera)
                    holder["images"] = imgs
                    return rec

                run(k, name, _load)
                images = holder["images"]
            elif name == "tilt":
                run(k, name, lambda: _stage_tilt(job))
                pf = product_frame_of(job, r["tilt"].frame)
            elif name == "tiepoints":
                run(k, name, lambda: _stage_tiepoints(job, camera, images, r["tilt"], pf))
            elif name == "refine":
                run(k, name, lambda: _stage_refine(job, camera, r["tilt"], r["tiepoints"]))
            elif name == "dense":
                run(k, name, lambda: _stage_dense(job, camera, images, r["refine"], r["tiepoints"], pf, out=out,
                                                  digest=digests["dense"], run=run_opts))
            elif name == "intersect":
                run(k, name, lambda: _stage_intersect(job, camera, r["refine"], r["dense"], r["tiepoints"],
                                                      r["tilt"].frame))
            elif name == "products":
                def _products():
                    rec, files = _stage_products(job, camera, images, r["refine"], r["intersect"], pf, prod_dir, writers)
                    product_files.update(files)
                    if job.outputs.observations:
                        rec.paths["tiepoints_csv"] = _write_tie_observations(job, camera, r["tiepoints"], prod_dir)
                    return rec

                run(k, name, _products, save_record=False)  # saved when its files are complete (below)
            elif name == "report":
                run(k, name, lambda: _stage_report(job, camera, images, r["tilt"], r["tiepoints"], r["refine"],
                                                   r["dense"], r["intersect"], r["products"], pf, prod_dir, timings),
                    save_record=False)
                if start <= 7:  # join the product writers; the time waited counts for the products
                    t0 = time.perf_counter()
                    _finish_products(records["products"], product_files)
                    paths = records["products"].paths
                    paths.update({key: str(folder.final_path(v)) for key, v in paths.items()})
                    save(7, "products", records["products"])
                    timings["products"] += time.perf_counter() - t0
                rep = records["report"]
                if rep.report:
                    rep.report = str(folder.final_path(rep.report))
                save(k, name, rep)
    finally:
        writers.shutdown(wait=True)  # after an error: the running writers end (atomic files) first
        recorder.shutdown(wait=True)  # and the records of the stages that completed are written
    for f in saved:
        f.result()  # re-raises a failed write
    if start <= 5:  # the dense record is on disk: its tiles are no longer needed for a resume
        import shutil

        shutil.rmtree(out / "stages" / "dense_tiles", ignore_errors=True)
    summary = _summary(job, records, timings, out)
    summary["resumed_from_stage"] = start
    summary["requested_from_stage"] = asked
    summary["stages_reused"] = reused
    summary["stages_rerun"] = rerun
    summary["run_id"] = folder.run_id
    import json

    from monostereo.io.atomic import atomic_write_text
    from monostereo.pipeline.stages import json_ready

    atomic_write_text(prod_dir / "summary.json", json.dumps(json_ready(summary), indent=2, allow_nan=False))
    folder.commit(stages_reused=reused, stages_rerun=rerun)
    return ReconstructionResult(out, summary, records)


def _summary(job, r: dict, timings: dict, out: Path) -> dict:
    tilt, tie, ref, dense, inter, prod, rep = (r[k] for k in ("tilt", "tiepoints", "refine", "dense", "intersect",
                                                              "products", "report"))
    return {
        "out_dir": str(out),
        "frames": job.frame_names,
        "tilt_method": tilt.method,
        "tilt_rad": dict(tilt.alphas),
        "tilt_sigma_rad": dict(tilt.sigmas),
        "tilt_unavailable": dict(tilt.errors),
        "refined": ref.refined,
        "alpha_rad": ref.alpha,
        "alpha_sigma_rad": ref.alpha_sigma,
        "refinement": ref.summary,
        "tie_points": int(len(tie.colrow1)),
        "dense_matches": int(len(dense.colrow1)),
        "dense_fraction_valid": dense.fraction_valid,
        # the tile plan only: how the tiles ran (executor, reused, seconds) is in the dense record,
        # so that a resumed or distributed run writes the same summary.json as a plain one
        "dense_tiles": {k: v for k, v in (getattr(dense, "tiles", None) or {}).items()
                        if k in ("count", "core_px", "margin_px", "memory_gb")} or None,
        "depth_range_m": dense.depth_range_m,
        "depth_range_source": dense.depth_range_source,
        "points": prod.n_points,
        "flags": inter.flag_counts,
        "median_angle_deg": inter.median_angle_deg,
        "dem_shape": list(prod.z.shape),
        "dem_spacing_m": prod.spacing,
        "predicted_sigma_z_m": prod.predicted_sigma_z_m,
        "predicted_systematic_sigma_z_m": prod.predicted_systematic_sigma_z_m,
        "predicted_bias_sigma_m": prod.predicted_bias_sigma_m,
        "predicted_sigma_z_rms_m": prod.predicted_sigma_z_rms_m,
        "tilt_choice": tilt.reason,
        "tilt_model_sigma_rad": dict(tilt.model_sigmas),
        "warnings": list(tilt.warnings),
        "products": prod.paths,
        "report": rep.report,
        "budget": rep.budget,
        "evaluation": rep.evaluation,
        "timings_s": timings,
    }
