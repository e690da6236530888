"""The spinning-body pipeline: simulate a body, match tracks, estimate the spin, intersect, score.

Stages run on the one stage runner (:class:`monostereo.pipeline.stages.StageRunner`, as
reconstruct and simulate): records in ``OUT/stages/NN_name`` with checksums and the digest of
their inputs; the tracks (stage 1) are reused when their inputs (camera, frames by content,
``[matching]`` but ``refine_*``) are unchanged, ``--from 1`` reruns them. Files in the output
directory:

    01_tracks.npz      SIFT tracks of the frames (pixels) and the digest of their inputs
    02_tracks.npz      the tracks re-measured in every frame that sees them (pixels; source =
                       their 01 track), when [matching] refine_rounds > 0
    02_spin.json       the spin: closed-form start, bundle adjustment, the paper's base
    03_points.ply      body points (body frame = lab at frame 0, m) with sigma, miss, angle
    04_accuracy.json   only when the job names a truth file (simulated scenes)
    summary.json       the headline numbers of all stages

A spin job (TOML; units in the key names)::

    truth = "truth.json"           # optional (simulated scenes): scored in 04_accuracy.json;
                                   # top-level keys go before the first [table]
    [camera]                       # as every monostereo job (io.jobfile.CameraConfig)
    focal_length_mm = 8.0
    pixel_pitch_um = 10.0
    image_size_px = [320, 320]

    [camera_pose]                  # the fixed camera in the lab (default: origin, lab axes)
    position_m = [0.0, 0.0, 0.0]
    opk_deg = [0.0, 0.0, 0.0]

    [[frames]]                     # in order; times give the rate
    image = "frames/frame_000.png"
    time_s = 0.0

    [scale]                        # optional: the camera-to-axis distance L (else L = 1) ...
    distance_to_axis_m = 4.0
    known_length_m = 0.25          # ... and/or a known distance between two body points
    frame = "frames/frame_000.png" # the frame (as in frames[].image, or its 0-based index)
    a_px = [120.0, 88.5]           # the two ends in that frame, [col, row] px; each is the
    b_px = [201.0, 140.0]          # reconstructed point whose track is nearest to it there,
    tolerance_px = 3.0             # within this distance (px)
                                   # L and a length: L scales, the length is a check

    [known]                        # optional: a known axis and rate (the paper's case)
    axis_point_m = [0.0, 0.0, -4.0]
    axis_direction = [0.0, 0.906, 0.423]
    spin_rate_deg_s = 8.0

    [matching]                     # optional
    contrast_threshold = 0.01
    max_gap = 2
    background_dn = 8              # pixels above it (holes filled) are the body
    limb_margin_px = 6             # features this close to the silhouette are dropped
    saturated_dn = 255             # and those within saturation_margin_px = 3 of a saturated pixel
    refine_rounds = 2              # re-measure every point in every frame that sees it and adjust
                                   # again (monostereo.spin.refine); 0 = the SIFT tracks only
    refine_half_window_px = 4      # the correlation patch is 2 x 4 + 1 = 9 px wide
    refine_min_correlation = 0.8

    [adjust]                       # optional
    enabled = true
    model = "auto"                 # "rate" (regular shutter), "angles", "auto"
    sigma_px = 0.3
    outlier_px = 2.0
    min_observations = 3           # points need >= 3 frames (2-ray mismatches are undetectable)
    precession = false             # also fit B(t) = R_p(Omega t) R_k0(omega t) (>= 6 frames with
                                   # times): 02_spin.json / summary.json "precession"; the points
                                   # stay those of the fixed-axis fit

Convention: lab frame of the camera pose and the axis; body frame = lab frame at frame 0;
``R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa)`` from ``opk_deg``; the body turns
right-handed about +axis_direction (see :mod:`monostereo.geometry.rotating_body`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from monostereo.strict import StrictModel

from monostereo.errors import ConfigError, DataError, InputError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera
from monostereo.geometry.intersection import intersect
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import SpinAxis, equivalent_pose, equivalent_poses
from monostereo.io.atomic import atomic_path, atomic_write_text
from monostereo.io.jobfile import CameraConfig, camera_from_config, load_toml, validation_message
from monostereo.io.jsonable import json_ready
from monostereo.pipeline.stages import Progress, StageRunner, chained_digests, file_digest, report

__all__ = [
    "SpinScene",
    "SpinJob",
    "load_spin_job",
    "simulate_spin",
    "run_spin",
    "spin_demo",
    "spin_accuracy",
]

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]


class PoseConfig(StrictModel):
    """The fixed camera in the lab: projection centre (m) and omega, phi, kappa (deg)."""

    position_m: Vec3 = (0.0, 0.0, 0.0)
    opk_deg: Vec3 = (0.0, 0.0, 0.0)

    def pose(self) -> Pose:
        """Convention: R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa), degrees -> rad."""
        return Pose.from_opk(list(self.position_m), *(math.radians(a) for a in self.opk_deg))


class SpinFrame(StrictModel):
    """One frame: image path (relative to the job file) and time (s)."""

    image: str = Field(min_length=1)
    time_s: FiniteFloat | None = None


class ScaleConfig(StrictModel):
    """The scale: distance (m) from the camera centre to the spin axis, and/or a known
    length (m) between two body points given as pixels [col, row] of one frame."""

    distance_to_axis_m: FiniteFloat | None = Field(default=None, gt=0)
    known_length_m: FiniteFloat | None = Field(default=None, gt=0)
    frame: str | int | None = None
    a_px: tuple[FiniteFloat, FiniteFloat] | None = None
    b_px: tuple[FiniteFloat, FiniteFloat] | None = None
    tolerance_px: FiniteFloat = Field(default=3.0, gt=0)

    @model_validator(mode="after")
    def _known_length_complete(self):
        ends = {"frame": self.frame, "a_px": self.a_px, "b_px": self.b_px}
        if self.known_length_m is not None:
            missing = [k for k, v in ends.items() if v is None]
            if missing:
                raise ValueError(f"known_length_m needs {', '.join('scale.' + k for k in missing)} "
                                 "(the frame and the two ends [col, row] px)")
        else:
            given = [k for k, v in ends.items() if v is not None]
            if given:
                raise ValueError(f"{', '.join('scale.' + k for k in given)} given without scale.known_length_m "
                                 "(the length between the two ends, m)")
        return self


class KnownSpin(StrictModel):
    """A known axis (lab frame) and rate: the points are intersected directly."""

    axis_point_m: Vec3
    axis_direction: Vec3
    spin_rate_deg_s: FiniteFloat


class MatchingConfig(StrictModel):
    """SIFT tracks (see :func:`monostereo.match.match_tracks`) and the body mask."""

    contrast_threshold: FiniteFloat = Field(default=0.01, gt=0)
    max_gap: int = Field(default=2, ge=1)
    max_features: int = Field(default=8000, ge=0)
    background_dn: FiniteFloat = 8.0
    limb_margin_px: int = Field(default=6, ge=0)
    saturated_dn: FiniteFloat | None = 255.0
    saturation_margin_px: int = Field(default=3, ge=0)
    refine_rounds: int = Field(default=2, ge=0, le=5)
    refine_half_window_px: int = Field(default=4, ge=2, le=15)
    refine_min_correlation: FiniteFloat = Field(default=0.8, gt=0, lt=1)


class AdjustConfig(StrictModel):
    """The bundle adjustment of the spin (see :func:`monostereo.spin.adjust_spin`)."""

    enabled: bool = True
    model: Literal["auto", "rate", "angles"] = "auto"
    sigma_px: FiniteFloat = Field(default=0.3, gt=0)
    outlier_px: FiniteFloat = Field(default=2.0, gt=0)
    min_observations: int = Field(default=3, ge=2)
    precession: bool = False  # also fit a steady precession (spin.precession.adjust_precession): 02_spin.json "precession"


class SpinJob(StrictModel):
    """A spin job (module docstring). Paths are relative to ``base_dir``."""

    camera: CameraConfig
    camera_pose: PoseConfig = PoseConfig()
    frames: list[SpinFrame] = Field(min_length=2)
    scale: ScaleConfig = ScaleConfig()
    known: KnownSpin | None = None
    matching: MatchingConfig = MatchingConfig()
    adjust: AdjustConfig = AdjustConfig()
    truth: str | None = None
    base_dir: str = "."

    def resolve(self, relative: str) -> Path:
        p = Path(relative)
        return p if p.is_absolute() else Path(self.base_dir) / p


def load_spin_job(path) -> SpinJob:
    """Read and validate a spin job (TOML); ConfigError naming every bad key."""
    data = load_toml(path)
    data.setdefault("base_dir", str(Path(path).resolve().parent))
    try:
        return SpinJob.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(validation_message(exc, str(path))) from None


# --------------------------------------------------------------------------- simulation
class SpinScene(StrictModel):
    """A simulated spinning body in front of one fixed camera (defaults: the demo).

    Lengths m, angles deg, times s. The body is :func:`monostereo.spin.potato_body`; the
    frames are rendered by :func:`monostereo.spin.render_body` with photon and read noise.
    The light is fixed in the lab (by default just behind the camera, see
    :func:`monostereo.spin.render_body`), so the shading slides over the turning body; the
    exposure (``exposure`` = 1.5 x the NoiseModel default) keeps the photon noise of the dark
    body low while saturating little of it (docs/spin.md gives the numbers).

    With ``precession_rate_deg_s`` the spin axis itself turns about ``precession_axis``
    (``B(t) = R_p(Omega t) R_k0(omega t)``, :func:`~monostereo.geometry.rotating_body.precessing_body_rotation`):
    the fixed-axis estimate must then flag its own inconsistency (``02_spin.json`` ``fixed_axis_check``).

    Convention: lab frame; camera at ``camera_pose``; the body turns right-handed about
    ``+axis_direction`` by ``spin_rate_deg_s * time``.
    """

    camera: CameraConfig = CameraConfig(focal_length_mm=8.0, pixel_pitch_um=10.0, image_size_px=(320, 320))
    camera_pose: PoseConfig = PoseConfig()
    body_centre_m: Vec3 = (0.0, 0.0, -4.0)
    mean_radius_m: FiniteFloat = Field(default=0.5, gt=0)
    axes: Vec3 = (1.0, 0.85, 0.72)
    roughness: FiniteFloat = Field(default=0.06, ge=0, lt=0.3)
    body_seed: int = Field(7, ge=0)
    axis_point_m: Vec3 = (0.03, 0.0, -4.0)
    axis_direction: Vec3 = (0.0, 0.9063077870366499, 0.42261826174069944)  # 25 deg towards the camera
    spin_rate_deg_s: FiniteFloat = 8.0
    precession_axis: Vec3 = (0.0, 1.0, 0.0)  # lab frame: the spin axis cones about it ...
    precession_rate_deg_s: FiniteFloat = 0.0  # ... at this rate (0: a fixed axis)
    frame_interval_s: FiniteFloat = Field(default=1.0, gt=0)
    n_frames: int = Field(default=8, ge=2, le=200)
    samples: int = 4
    shadows: bool = True
    sun_direction: Vec3 | None = None  # lab frame; None: render_body's default (behind the camera)
    noise: bool = True
    exposure: FiniteFloat = Field(default=1.5, gt=0)  # electrons per unit radiance / 15000 (NoiseModel)
    seed: int = Field(0, ge=0)

    def body(self):
        from monostereo.spin.body import potato_body

        return potato_body(mean_radius=self.mean_radius_m, axes=self.axes, roughness=self.roughness,
                           centre=self.body_centre_m, seed=self.body_seed)

    def axis(self) -> SpinAxis:
        return SpinAxis(self.axis_point_m, self.axis_direction)

    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) * self.frame_interval_s

    def body_rotations(self) -> np.ndarray | None:
        """Attitudes (n, 3, 3), lab from body about ``axis_point_m``, of a precessing spin
        (:func:`~monostereo.geometry.rotating_body.precessing_body_rotation`); None without precession."""
        if self.precession_rate_deg_s == 0:
            return None
        from monostereo.geometry.rotating_body import precessing_body_rotation

        return precessing_body_rotation(self.axis_direction, math.radians(self.spin_rate_deg_s), self.precession_axis,
                                        math.radians(self.precession_rate_deg_s), self.times())

    def poses(self, camera_pose: Pose) -> list[Pose]:
        """The true equivalent poses of the frames (body frame = lab frame at frame 0)."""
        from monostereo.geometry.rotating_body import equivalent_pose_from_body_rotation

        B = self.body_rotations()
        if B is None:
            rate = math.radians(self.spin_rate_deg_s)
            return [equivalent_pose(camera_pose, rate * (t - self.times()[0]), self.axis()) for t in self.times()]
        return [equivalent_pose_from_body_rotation(camera_pose, b, self.axis().point) for b in B]


def simulate_spin(scene: SpinScene, out_dir, *, progress: Progress | None = None) -> Path:
    """Render the frames of ``scene`` into ``out_dir`` and write ``truth.json`` and ``spin_job.toml``.

    Returns the path of the job file, which :func:`run_spin` takes.

    The job gets the true L (distance of the camera from the axis) as its scale and the
    truth file, nothing else of the truth: the spin is estimated from the images.
    ``progress(ProgressEvent)``: an item per rendered frame (stage ``simulate``, number 0).
    """
    import tomli_w

    from monostereo.io.raster import write_image
    from monostereo.simulate.render import NoiseModel
    from monostereo.spin.body import render_body

    if not isinstance(scene, SpinScene):
        raise InputError(f"scene is a {type(scene).__name__}: give a SpinScene")
    out = Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    body, axis, cam, pose = scene.body(), scene.axis(), camera_from_config(scene.camera), scene.camera_pose.pose()
    times = scene.times()
    rate = math.radians(scene.spin_rate_deg_s)
    B = scene.body_rotations()
    frames = []
    for i, t in enumerate(times):
        r = render_body(body, cam, pose, rate * t, axis, samples=scene.samples, shadows=scene.shadows,
                        sun_dir=scene.sun_direction,
                        noise=NoiseModel(signal_e=15000.0 * scene.exposure) if scene.noise else None,
                        seed=scene.seed + i, body_rotation=None if B is None else B[i])
        name = f"frames/frame_{i:03d}.png"
        write_image(out / name, r.image)
        frames.append({"image": name, "time_s": float(t)})
        report(progress, "spin", "simulate", 0, len(STAGES), done=i + 1, items=len(times))
    L = float(axis.distance(pose.position))
    truth = {"scene": json.loads(scene.model_dump_json()), "L_m": L,
             "axis_point_m": axis.point.tolist(), "axis_direction": axis.direction.tolist(),
             "spin_rate_deg_s": scene.spin_rate_deg_s, "precession_rate_deg_s": scene.precession_rate_deg_s,
             "precession_axis": list(scene.precession_axis)}
    atomic_write_text(out / "truth.json", json.dumps(truth, indent=2))
    job = {"camera": scene.camera.model_dump(exclude_none=True),
           "camera_pose": scene.camera_pose.model_dump(),
           "frames": frames, "scale": {"distance_to_axis_m": L}, "truth": "truth.json"}
    job["camera"]["distortion"] = {k: v for k, v in job["camera"]["distortion"].items() if v}
    if not job["camera"]["distortion"]:
        del job["camera"]["distortion"]
    text = "# spin job written by monostereo spin --demo (simulated frames)\n" + tomli_w.dumps(_lists(job))
    atomic_write_text(out / "spin_job.toml", text)
    return out / "spin_job.toml"


def _lists(v):
    if isinstance(v, dict):
        return {k: _lists(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_lists(x) for x in v]
    return v


# --------------------------------------------------------------------------- stages
#: The numbered stages of a spin run (0: the demo's simulation), for the progress events.
_SPIN_STAGES = {"simulate": 0, "tracks": 1, "spin": 2, "points": 3, "accuracy": 4}


def _sayer(progress: Progress | None):
    """``say(stage, text)``: a message event of the spin pipeline."""
    def say(stage: str, text: str) -> None:
        report(progress, "spin", stage, _SPIN_STAGES[stage], len(STAGES), message=text)

    return say


#: The stages of a spin run on the one runner (:class:`monostereo.pipeline.stages.StageRunner`),
#: records in ``OUT/stages/NN_name``; a run resumes from stage 2 (``--from 2``, the default:
#: the tracks are reused when their inputs are unchanged) or reruns all (``--from 1``).
STAGES = ((1, "tracks"), (2, "spin"), (3, "points"), (4, "accuracy"))


@dataclass
class TracksRecord:
    """Stage 1: SIFT tracks ``colrow`` (n_frames, N, 2) px (NaN: absent), features per frame."""

    colrow: np.ndarray
    n_features: np.ndarray


@dataclass
class SpinRecord:
    """Stage 2: the spin (``02_spin.json``), the tracks of the solution (re-measured, px) and the
    01 track of each."""

    spin: dict
    colrow: np.ndarray
    track_source: np.ndarray


@dataclass
class PointsRecord:
    """Stage 3: the body points without flags (body frame, m) and the share of tracks they are."""

    xyz: np.ndarray
    points: int
    tracks: int


@dataclass
class AccuracyRecord:
    """Stage 4: the score against the truth (``04_accuracy.json``; None without a truth file)."""

    accuracy: dict | None = None


_RECORDS = {"tracks": TracksRecord, "spin": SpinRecord, "points": PointsRecord, "accuracy": AccuracyRecord}


def stage_digests(job: SpinJob) -> dict[str, str]:
    """The inputs digest of every spin stage (chained): stage 1 reads the camera, the frames
    (by content) and ``[matching]`` but its ``refine_*`` keys; stage 2 the rest of the job;
    stage 4 the truth file (by content)."""
    d = job.model_dump(mode="json", exclude={"adjust", "known", "scale", "truth", "base_dir"})
    for k in [k for k in d["matching"] if k.startswith("refine_")]:
        del d["matching"][k]  # the re-measurement comes after stage 01
    tracks = [d, [file_digest(job.resolve(fr.image)) for fr in job.frames]]
    rest = job.model_dump(mode="json", exclude={"base_dir", "truth"})
    truth = None if job.truth is None else [job.truth, file_digest(job.resolve(job.truth))]
    return chained_digests(STAGES, {"tracks": tracks, "spin": rest, "accuracy": truth})


def _frames_and_masks(job: SpinJob, camera: Camera) -> tuple[list, list]:
    """The frames (checked against the camera) and their body masks (``[matching]``)."""
    from monostereo.io.raster import read_image
    from monostereo.spin.mask import body_mask

    images = []
    for fr in job.frames:
        p = job.resolve(fr.image)
        if not p.exists():
            raise ConfigError(f"frame image {str(p)!r} does not exist: check frames[].image (relative to the job file)")
        img = read_image(p)
        if img.ndim != 2:
            raise DataError(f"frame {str(p)!r} has shape {img.shape}: give single-band (grey) frames")
        if camera.image_size is not None and tuple(img.shape[::-1]) != tuple(camera.image_size):
            raise ConfigError(
                f"frame {str(p)!r} is {img.shape[1]} x {img.shape[0]} px but camera.image_size_px is "
                f"{list(camera.image_size)}: fix the camera or the frames"
            )
        images.append(img)
    mc = job.matching
    masks = [body_mask(im, background_dn=mc.background_dn, limb_margin_px=mc.limb_margin_px,
                       saturated_dn=mc.saturated_dn, saturation_margin_px=mc.saturation_margin_px) for im in images]
    return images, masks


def _tracks_stage(job: SpinJob, camera: Camera, say) -> TracksRecord:
    from monostereo.match.tracks import match_tracks

    images, masks = _frames_and_masks(job, camera)
    mc = job.matching
    opts = dict(camera=camera, masks=masks, max_gap=mc.max_gap, min_length=2,
                contrast_threshold=mc.contrast_threshold, max_features=mc.max_features)
    try:
        tr = match_tracks(images, **opts)
    except DataError as exc:
        # Neither MAGSAC nor RANSAC found a fundamental matrix for some pair (nearly degenerate
        # pairs); the spin estimation has its own RANSAC on essential matrices and a robust
        # bundle adjustment, so match without the epipolar filter.
        say("tracks", f"the epipolar filter found no model ({exc}); matching without it (ratio + mutual test only)")
        tr = match_tracks(images, filter="none", **opts)
    say("tracks", f"{len(tr)} tracks, features per frame {list(tr.n_features)}")
    return TracksRecord(np.asarray(tr.colrow, dtype=float), np.asarray(tr.n_features, dtype=np.int64))


def _write_tracks(path: Path, rec: TracksRecord, digest: str) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, colrow=rec.colrow, n_features=rec.n_features, inputs=np.array(digest))


#: The entries a spin run writes in its output folder (the demo adds DEMO_PRODUCTS).
SPIN_PRODUCTS = ("01_tracks.npz", "02_tracks.npz", "02_spin.json", "03_points.ply", "04_accuracy.json", "summary.json",
                 "05_report.png")
DEMO_PRODUCTS = ("frames", "truth.json", "spin_job.toml")


def _spin_folder(out_dir, overwrite: bool, *, demo: bool = False):
    from monostereo.io.atomic import OutputFolder

    # the folder may hold the job and its frames (the demo writes them there): other files
    # are allowed, those of the products' names are not (unless overwrite)
    return OutputFolder(out_dir, command="spin", overwrite=overwrite, allow_foreign=True, internal=("stages",),
                        products=SPIN_PRODUCTS + (DEMO_PRODUCTS if demo else ()), keep=() if demo else DEMO_PRODUCTS)


def run_spin(job: SpinJob | str | os.PathLike, out_dir, *, progress: Progress | None = None,
             finish: Callable[[Path], None] | None = None, overwrite: bool = False, start: int | None = None) -> dict:
    """Run every stage of a spin job; returns the summary (also written to ``summary.json``).

    Parameters
    ----------
    job : SpinJob or path of a TOML job
    out_dir : path
        Output directory (created; :class:`monostereo.io.atomic.OutputFolder`: locked, the
        products switched in together with ``products.json``; the stage records in
        ``OUT/stages``).
    progress : callable, optional
        ``progress(ProgressEvent)`` (:mod:`monostereo.pipeline.stages`): a message per stage
        result (stages 1 tracks, 2 spin, 3 points, 4 accuracy).
    finish : callable(Path), optional
        Called with the run folder before the switch, to add files (the report).
    overwrite : bool
        Replace files of the products' names that spin did not write.
    start : {None, 1, 2}
        ``--from``: 1 reruns every stage; 2 reuses the tracks of the last run when their
        inputs are unchanged (an error without a record); None (default): as 2, but a missing
        record makes stage 1 run.

    Convention: module docstring; points in the body frame (= lab frame at frame 0), m.
    """
    if not isinstance(job, SpinJob):
        job = load_spin_job(job)
    with _spin_folder(out_dir, overwrite) as folder:
        summary = _run_spin_in(job, folder, progress=progress, start=start)
        if finish is not None:
            finish(folder.run_dir)
        folder.commit()
    return summary


def _run_spin_in(job: SpinJob, folder, *, progress: Progress | None = None, start: int | None = None) -> dict:
    """The stages of :func:`run_spin` on the stage runner: records in ``folder.out/stages``,
    products written into ``folder.run_dir``."""
    if not isinstance(job, SpinJob):
        job = load_spin_job(job)
    say = _sayer(progress)
    out = Path(folder.run_dir)
    out.mkdir(parents=True, exist_ok=True)
    camera = camera_from_config(job.camera)
    if camera.pixel_pitch is None or camera.image_size is None:
        raise ConfigError("camera: a spin job needs pixel_pitch_um and image_size_px (the tracks are in pixels)")
    if start not in (None, 1, 2):
        raise ConfigError(f"--from {start!r}: a spin run resumes from stage 1 (tracks) or 2 (spin; the tracks reused "
                          "when their inputs are unchanged)")
    cpose = job.camera_pose.pose()
    kl_frame = _known_length_frame(job, camera)
    times = [f.time_s for f in job.frames]
    times = None if any(t is None for t in times) else np.array(times)
    digests = stage_digests(job)
    with StageRunner(folder.out, command="spin", stages=STAGES, classes=_RECORDS, digests=digests,
                     start=2 if start is None else start, missing="rerun" if start is None else "error",
                     progress=progress) as runner:
        summary = _spin_stages(job, camera, cpose, kl_frame, times, runner, folder, out, say)
    runner.announce()
    summary = {**summary, "stages": runner.summary()}
    atomic_write_text(out / "summary.json", json.dumps(json_ready(summary), indent=2))
    return json_ready(summary)


def _spin_stages(job: SpinJob, camera: Camera, cpose: Pose, kl_frame, times, runner, folder, out: Path, say) -> dict:
    from monostereo.io.cloud import write_ply

    if "tracks" in runner.reused:
        folder.carry(["01_tracks.npz"])  # the product of the reused stage, unchanged
        if not (out / "01_tracks.npz").exists():
            _write_tracks(out / "01_tracks.npz", runner.records["tracks"], runner.digests["tracks"])
    tracks = runner.run("tracks", lambda: _tracks_stage(job, camera, say))
    if "tracks" in runner.rerun:
        _write_tracks(out / "01_tracks.npz", tracks, runner.digests["tracks"])
    colrow = tracks.colrow
    if kl_frame is not None:
        _check_near_tracks(job, colrow, kl_frame)
    st: dict = {}
    runner.run("spin", lambda: _spin_stage(job, camera, cpose, kl_frame, times, colrow, say, out, st))
    sol, xy, track_source, axis_check, precession, scale = (st[k] for k in ("sol", "xy", "track_source", "axis_check",
                                                                           "precession", "scale"))
    spin, source = st["spin"], scale["source"]
    inter = sol.intersection
    good = inter.ok

    def points() -> PointsRecord:
        write_ply(out / "03_points.ply", inter.xyz[good],
                  sigma=inter.covariance[good] if inter.covariance is not None else None,
                  miss=inter.miss_distance[good], angle=inter.angle[good],
                  track=track_source[sol.track_index[good]].astype(np.int32))
        say("points", f"{int(good.sum())} of {len(good)} tracks intersected without flags")
        return PointsRecord(np.ascontiguousarray(inter.xyz[good]), int(good.sum()), int(len(good)))

    runner.run("points", points)
    sig = inter.sigma_xyz[good] if inter.covariance is not None else None
    a = sol.adjustment
    known = sol.motion.scale_known
    summary = {
        "frames": len(job.frames), "tracks": int(colrow.shape[1]), "points": int(good.sum()),
        "rate_rad_s": sol.motion.spin_rate, "rate_sigma_rad_s": None if a is None else a.sigma_rate,
        "spin_rate_deg_s": spin["motion"]["spin_rate_deg_s"], "axis_direction": spin["motion"]["axis_direction"],
        "axis_point_m": spin["motion"]["axis_point_m"] if known else None,
        "axis_point_units_of_L": None if known else spin["motion"]["axis_point_m"],
        "L_m": sol.motion.L, "scale_known": known, "scale_source": source,
        "scale_sigma_rel": scale["scale_sigma_rel"], "L_sigma_m": scale["L_sigma_m"],
        "known_length": scale["known_length"],
        "rms_px": None if sol.adjustment is None else sol.adjustment.rms_px,
        "median_sigma_m": None if sig is None else float(np.median(np.linalg.norm(sig, axis=1))),
        "paper_base_scale_error": sol.paper_base[0]["scale_error"] if sol.paper_base else None,
        "fixed_axis_consistent": None if axis_check is None else axis_check["consistent"],
        "fixed_axis_check": axis_check,
        "precession": precession,
    }

    def accuracy() -> AccuracyRecord:
        if job.truth is None:
            return AccuracyRecord(None)
        acc = json_ready(spin_accuracy(sol, camera, cpose, json.loads(job.resolve(job.truth).read_text()), xy=xy))
        atomic_write_text(out / "04_accuracy.json", json.dumps(acc, indent=2))
        say("accuracy", "written")
        return AccuracyRecord(acc)

    acc = runner.run("accuracy", accuracy).accuracy
    if acc is not None:
        summary["accuracy"] = {k: acc[k] for k in ("axis_direction_error_deg", "axis_offset_m", "spin_rate_error_deg_s",
                                                   "spin_rate_error_percent")}
        summary["accuracy"].update({"point_error_rms_m": acc["points"]["error_rms_m"],
                                    "point_error_median_m": acc["points"]["error_median_m"],
                                    "surface_offset_median_m": acc["points"]["surface_offset_median_m"]})
        summary["paper_base_check"] = acc["paper_base_pair"]
    return summary


def _spin_stage(job: SpinJob, camera: Camera, cpose: Pose, kl_frame, times, colrow, say, out: Path, st: dict) -> SpinRecord:
    """Stage 2: the spin from the tracks (closed form, adjustment, re-measurement rounds, the
    known length); writes ``02_spin.json`` (and ``02_tracks.npz``); its objects go to ``st``."""
    from monostereo.spin.reconstruct import reconstruct_spin

    ok = np.all(np.isfinite(colrow), axis=2)
    xy = np.full(colrow.shape, np.nan)
    xy[ok] = camera.photo_from_pixel(colrow[ok])
    kw = {}
    if job.known is not None:
        kw = dict(axis=SpinAxis(job.known.axis_point_m, job.known.axis_direction),
                  spin_rate=math.radians(job.known.spin_rate_deg_s))
        if times is None:
            raise ConfigError("known.spin_rate_deg_s needs frames[].time_s for every frame")
    model = None if job.adjust.model == "auto" else job.adjust.model
    refining = job.matching.refine_rounds > 0 and job.adjust.enabled
    first = xy
    if refining and len(job.frames) >= 3:
        # the first pass only starts the re-measurement: tracks of >= 3 frames, fewer evaluations
        # (the 2-frame tracks are intersected with its spin and re-measured like the others)
        first = np.where((ok.sum(axis=0) >= 3)[None, :, None], xy, np.nan)
        if np.sum(ok.sum(axis=0) >= 3) < 20:
            first = xy
    sol = reconstruct_spin(first, camera, camera_pose=cpose, times=times, L=job.scale.distance_to_axis_m,
                           adjust=job.adjust.enabled, model=model, max_gap=job.matching.max_gap,
                           sigma_px=job.adjust.sigma_px, outlier_px=job.adjust.outlier_px,
                           min_observations=min(job.adjust.min_observations, len(job.frames)),
                           max_nfev=100 if refining else 400, progress=lambda m: say("spin", m), **kw)
    sol, xy, track_source, refine_info = _refine_stage(job, camera, cpose, sol, colrow, times, say, out)
    axis_check = None
    if sol.adjustment is not None:
        from monostereo.spin.precession import fixed_axis_check

        axis_check = fixed_axis_check(xy, camera, cpose, sol.adjustment)
        if axis_check is not None:
            say("spin", f"fixed-axis check: the axes of the two halves differ by {axis_check['axis_drift_deg']:.3g} deg "
                f"(sigma {axis_check['axis_drift_sigma_deg'] or float('nan'):.2g} deg)"
                + ("" if axis_check["consistent"] else ": NOT a fixed axis (precession or nutation?) - the rate and "
                   "axis are those of a fixed-axis fit"))
    precession = None
    if job.adjust.precession and sol.adjustment is not None and times is not None and len(job.frames) >= 6:
        from monostereo.spin.precession import adjust_precession

        pa = adjust_precession(xy, camera, cpose, sol.adjustment)
        precession = pa.summary()
        say("spin", f"precession: omega {precession['spin_rate_deg_s']:.4g} deg/s, Omega "
            f"{precession['precession_rate_deg_s']:.3g} deg/s (sigma {precession['precession_rate_sigma_deg_s'] or math.nan:.2g}),"
            f" RMS {pa.rms_px:.3g} px (fixed axis {sol.adjustment.rms_px:.3g} px)")
    source = "L" if sol.motion.scale_known else None
    kl = None
    if kl_frame is not None:
        from monostereo.spin.scale import apply_known_length

        sc = job.scale
        sol, kl = apply_known_length(sol, xy, camera, cpose, length=sc.known_length_m, frame=kl_frame, a_px=sc.a_px,
                                     b_px=sc.b_px, tolerance_px=sc.tolerance_px,
                                     names=(f"scale.a_px (frame {sc.frame!r})", f"scale.b_px (frame {sc.frame!r})"))
        if kl.applied:
            source = "known_length"
            say("spin", f"scale from the known length: L = {sol.motion.L:.6g} m "
                f"(1-sigma {100 * (kl.scale_sigma_rel or 0.0):.3g} %)")
        else:
            c = kl.summary()
            say("spin", f"known length check: measured {c['measured_m']:.6g} m for {c['length_m']:.6g} m "
                f"({c['difference_percent']:+.3g} %)")
    # the sigma of the scale is known only when the length set it (a given L carries none)
    scale_sigma_rel = kl.scale_sigma_rel if (kl is not None and kl.applied) else None
    scale = {"scale_known": sol.motion.scale_known, "source": source, "L_m": sol.motion.L,
             "scale_sigma_rel": scale_sigma_rel,
             "L_sigma_m": None if scale_sigma_rel is None else scale_sigma_rel * sol.motion.L,
             "known_length": None if kl is None else kl.summary()}
    spin = {"motion": sol.motion.summary(),
            "initial": None if sol.initial is None else sol.initial.summary(),
            "pairs": [{"i": p.i, "j": p.j, "n_points": p.n_points, "n_inliers": p.n_inliers} for p in sol.pairs],
            "paper_base": sol.paper_base, "scale": scale, "refine": refine_info, "fixed_axis_check": axis_check,
            "precession": precession}
    if sol.adjustment is not None:
        a = sol.adjustment
        spin["adjustment"] = {"model": a.model, "rms_px": a.rms_px, "rms_px_per_frame": a.rms_px_per_frame,
                              "sigma_axis_deg": None if a.sigma_axis_rad is None else math.degrees(a.sigma_axis_rad),
                              "sigma_rate_deg_s": None if a.sigma_rate is None else math.degrees(a.sigma_rate),
                              "observations_kept": int(a.inlier.sum()), "evaluations": a.n_iterations}
    atomic_write_text(out / "02_spin.json", json.dumps(json_ready(spin), indent=2))
    st.update(sol=sol, xy=xy, track_source=track_source, axis_check=axis_check, precession=precession, scale=scale,
              spin=spin)
    # the tracks of the solution (re-measured or the 01 tracks), in pixels
    ok = np.all(np.isfinite(xy), axis=2)
    px = np.full(xy.shape, np.nan)
    px[ok] = camera.pixel_from_photo(xy[ok])
    return SpinRecord(json_ready(spin), px, np.asarray(track_source, dtype=np.int64))


def _refine_stage(job: SpinJob, camera: Camera, cpose: Pose, sol, colrow: np.ndarray, times, say, out: Path):
    """Re-measure every point in every frame that sees it (:func:`monostereo.spin.refine.refine_tracks`)
    and adjust again from the previous spin, ``[matching] refine_rounds`` times.

    Returns the solution, the photo coordinates of its tracks, the 01 track of each of them
    and a summary (None when there was no round: no adjustment, or ``refine_rounds = 0``).
    Writes the re-measured tracks to ``02_tracks.npz`` (``colrow``, and ``source``: the 01
    track of each), or removes a stale one when there was no round.
    """
    from dataclasses import replace

    from monostereo.spin.reconstruct import reconstruct_spin
    from monostereo.spin.refine import refine_tracks

    mc, ad = job.matching, job.adjust

    def photo(c):
        ok = np.all(np.isfinite(c), axis=2)
        out = np.full(c.shape, np.nan)
        out[ok] = camera.photo_from_pixel(c[ok])
        return out

    track_source = np.arange(colrow.shape[1])
    if mc.refine_rounds == 0 or sol.adjustment is None:
        (out / "02_tracks.npz").unlink(missing_ok=True)
        return sol, photo(colrow), track_source, None
    images, masks = _frames_and_masks(job, camera)
    model = None if ad.model == "auto" else ad.model
    rounds = []
    for k in range(mc.refine_rounds):
        a = sol.adjustment
        poses = sol.motion.poses(cpose)
        src = np.where(a.inlier[..., None], colrow, np.nan)
        xyz = a.xyz.copy()
        if k == 0:
            # tracks the first adjustment did not use (2 frames): intersected with its spin
            ok = np.all(np.isfinite(colrow), axis=2)
            rest = ~np.all(np.isfinite(xyz), axis=1) & (ok.sum(axis=0) == 2)
            if np.any(rest):
                xyz[rest] = intersect(photo(colrow[:, rest]), poses, camera, model="rigorous").xyz
                src[:, rest] = colrow[:, rest]
        rt = refine_tracks(images, masks, camera, poses, xyz, src, half_window_px=mc.refine_half_window_px,
                           min_correlation=mc.refine_min_correlation)
        if len(rt.source) < 10:
            say("spin", f"re-measurement round {k + 1} kept only {len(rt.source)} points: keeping the previous tracks")
            break
        colrow, track_source = rt.colrow, track_source[rt.source]
        new = reconstruct_spin(photo(colrow), camera, camera_pose=cpose, times=times, adjust=True, model=model,
                               sigma_px=ad.sigma_px, outlier_px=ad.outlier_px,
                               min_observations=min(ad.min_observations, len(job.frames)), start=sol.motion)
        sol = replace(new, initial=sol.initial, pairs=sol.pairs)
        n_obs = rt.n_observations
        rounds.append({"points": int(len(n_obs)), "observations_per_point_mean": float(n_obs.mean()),
                       "rms_px": sol.adjustment.rms_px})
        say("spin", f"re-measured {len(n_obs)} points in {n_obs.mean():.2f} frames each (round {k + 1}), "
            f"RMS {sol.adjustment.rms_px:.3f} px")
    path = out / "02_tracks.npz"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, colrow=colrow, source=track_source)
    return sol, photo(colrow), track_source, {"rounds": rounds}


def _known_length_frame(job: SpinJob, camera: Camera) -> int | None:
    """The frame index of ``[scale] frame`` (image as in frames[].image, or 0-based index);
    checks that a_px and b_px lie in the image. None without a known length."""
    sc = job.scale
    if sc.known_length_m is None:
        return None
    names = [f.image for f in job.frames]
    if isinstance(sc.frame, int):
        if not 0 <= sc.frame < len(names):
            raise ConfigError(f"scale.frame = {sc.frame}: expected a frame index 0..{len(names) - 1} or a frames[].image")
        i = sc.frame
    else:
        hits = [k for k, n in enumerate(names) if n == sc.frame or job.resolve(n).resolve() == job.resolve(sc.frame).resolve()]
        if not hits:
            shown = ", ".join(repr(n) for n in names[:3]) + (", ..." if len(names) > 3 else "")
            raise ConfigError(f"scale.frame = {sc.frame!r} is none of the frames ({shown}): give a frames[].image or its index")
        i = hits[0]
    w, h = camera.image_size
    for key in ("a_px", "b_px"):
        c, r = getattr(sc, key)
        if not (-0.5 <= c <= w - 0.5 and -0.5 <= r <= h - 0.5):
            raise ConfigError(f"scale.{key} = [{c:g}, {r:g}] px is outside the {w} x {h} px frame: give [col, row] "
                              f"with -0.5 <= col <= {w - 0.5:g}, -0.5 <= row <= {h - 0.5:g}")
    return i


def _check_near_tracks(job: SpinJob, colrow: np.ndarray, frame: int) -> None:
    """Before the estimation: a DataError when no track at all (of 01_tracks) is observed
    within ``scale.tolerance_px`` of a_px or b_px in the frame (the reconstructed points
    are a subset of these; :func:`monostereo.spin.apply_known_length` checks those)."""
    sc = job.scale
    obs = colrow[frame]
    obs = obs[np.all(np.isfinite(obs), axis=1)]
    for key in ("a_px", "b_px"):
        p = np.asarray(getattr(sc, key), dtype=float)
        d = float(np.hypot(*(obs - p).T).min()) if len(obs) else math.inf
        if d > sc.tolerance_px:
            raise DataError(
                f"scale.{key} (frame {sc.frame!r}) = {p.tolist()} in frame {frame}: the nearest track is {d:.1f} px away, "
                f"more than the tolerance {sc.tolerance_px:g} px (scale.tolerance_px); pick a pixel on a tracked "
                "feature (01_tracks.npz colrow, 03_points.ply track) or raise the tolerance"
            )


def spin_accuracy(sol, camera: Camera, camera_pose: Pose, truth: dict, *, xy: np.ndarray) -> dict:
    """Score a solution against the truth of a simulated scene.

    Point error: for each track, the distance (m) between its point and the surface point
    the true body shows at its pixel in the first frame that sees it (the ray of that pixel
    from the true equivalent pose, cast on the true body).
    Surface offset: the radial offset ``|p - c| - r(u)`` (m) of every point from the true
    surface. The paper's base: tracks of frames 0 and 1 are intersected with the exact pair
    of poses and with frame 1 moved so that the base is ``2 L tan(a/2)`` (eq. 1); both are
    scored against the truth. A solution in relative units (no L given) is first scaled by
    the true L about the camera centre (``scaled_by_true_L``).

    Convention: body frame (lab at frame 0), m; angles reported in degrees.
    """
    from monostereo.spin.body import cast_body_rays

    scene = SpinScene.model_validate(truth["scene"])
    body = scene.body()
    axis_t = SpinAxis(truth["axis_point_m"], truth["axis_direction"])
    rate_t = math.radians(truth["spin_rate_deg_s"])
    m = sol.motion
    S0 = camera_pose.position
    # a solution in units of L is scored after scaling it about the camera centre by the true L
    scale = 1.0 if m.scale_known else float(truth["L_m"]) / m.L
    axis_m = SpinAxis(S0 + scale * (m.axis.point - S0), m.axis.direction)
    k = m.axis.direction
    ang_err = math.degrees(min(angle_between(k, axis_t.direction), angle_between(-k, axis_t.direction)))
    offset = _line_distance(axis_m, axis_t, body.centre)
    res = {"axis_direction_error_deg": ang_err, "axis_offset_m": offset,
           "L_true_m": truth["L_m"], "L_used_m": m.L, "scaled_by_true_L": not m.scale_known}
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
    true_poses = scene.poses(camera_pose)
    e = np.full(len(X), np.nan)
    for i in np.unique(first):
        sel = first == i
        p_true = true_poses[i]
        d = camera.ray_from_photo(obs[i, sel]) @ p_true.rotation.T
        t = cast_body_rays(body, p_true.position, d)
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
    res["paper_base_pair"] = _paper_pair(camera, camera_pose, body, axis_t, rate_t, scene, xy)
    return res


def _line_distance(a: SpinAxis, b: SpinAxis, near) -> float:
    """Distance (m) at the point of ``a`` closest to ``near`` from the line ``b``."""
    p = a.point + ((np.asarray(near) - a.point) @ a.direction) * a.direction
    return float(b.distance(p))


def _paper_pair(camera, camera_pose, body, axis_t, rate_t, scene, xy) -> dict:
    """Frames 0 and 1 with the TRUE spin: the exact chord base vs the paper's 2 L tan(a/2)."""
    from monostereo.geometry.rotating_body import chord_base, paper_base
    from monostereo.spin.body import cast_body_rays

    times = scene.times()
    a = rate_t * (times[1] - times[0])
    p1, p2 = equivalent_poses(camera_pose, [0.0, a], axis_t)
    L = float(axis_t.distance(camera_pose.position))
    ratio = float(paper_base(L, abs(a)) / chord_base(L, abs(a)))
    p2_paper = Pose(p1.position + ratio * (p2.position - p1.position), p2.rotation)
    both = np.all(np.isfinite(xy[0]), axis=1) & np.all(np.isfinite(xy[1]), axis=1)
    pair = xy[:2, both]
    d = camera.ray_from_photo(pair[0]) @ camera_pose.rotation.T
    t = cast_body_rays(body, camera_pose.position, d)
    P = camera_pose.position + t[:, None] * d
    out = {"turn_deg": math.degrees(a), "base_ratio_sec_half_turn": ratio, "n": int(both.sum())}
    for name, poses in (("exact", [p1, p2]), ("paper", [p1, p2_paper])):
        inter = intersect(pair, poses, camera, model="optimal")
        ok = inter.ok & np.isfinite(t)
        e = np.linalg.norm(inter.xyz[ok] - P[ok], axis=1)
        out[f"{name}_error_median_m"] = float(np.median(e)) if len(e) else None
        out[f"{name}_error_rms_m"] = float(np.sqrt(np.mean(e**2))) if len(e) else None
    return out


def spin_demo(out_dir, *, n_frames: int = 12, size_px: int = 320, samples: int = 4, seed: int = 0,
              exposure: float = 1.5, progress: Progress | None = None,
              finish: Callable[[Path], None] | None = None, overwrite: bool = False) -> dict:
    """Simulate the demo body (:class:`SpinScene` defaults), then run the job; returns the summary.

    ``size_px`` scales the image and the focal length together (same field of view);
    ``seed`` seeds the sensor noise; ``exposure`` multiplies the NoiseModel's electrons per
    unit radiance.
    """
    if not (isinstance(size_px, int) and 64 <= size_px <= 4096):
        raise InputError(f"size_px = {size_px!r}: expected an integer 64..4096")
    f_mm = 8.0 * size_px / 320
    try:
        scene = SpinScene(camera=CameraConfig(focal_length_mm=f_mm, pixel_pitch_um=10.0, image_size_px=(size_px, size_px)),
                          n_frames=n_frames, samples=samples, seed=seed, exposure=exposure)
    except ValidationError as exc:
        raise InputError(validation_message(exc, "demo scene")) from None
    with _spin_folder(out_dir, overwrite, demo=True) as folder:
        job = simulate_spin(scene, folder.run_dir, progress=progress)
        summary = _run_spin_in(load_spin_job(job), folder, progress=progress)
        if finish is not None:
            finish(folder.run_dir)
        folder.commit()
    return summary
