"""The spin job and the simulated spinning body: TOML validated once into typed models (io layer).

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

A simulated body (:class:`SpinScene`, the defaults: the demo) is written with its
``truth.json`` by :func:`monostereo.pipeline.spin.simulate_spin`; :func:`load_spin_truth`
reads that back as the :class:`~monostereo.evaluate.spin.SpinTruth` the score needs.

Convention: lab frame of the camera pose and the axis; body frame = lab frame at frame 0;
``R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa)`` from ``opk_deg``; the body turns
right-handed about +axis_direction (see :mod:`monostereo.geometry.rotating_body`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from monostereo.errors import ConfigError, DataError
from monostereo.evaluate.spin import SpinTruth
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotating_body import (SpinAxis, equivalent_pose, equivalent_pose_from_body_rotation,
                                               precessing_body_rotation)
from monostereo.io.config_models import CameraConfig, FiniteFloat, Vec3
from monostereo.io.jobfile import load_toml, pose_from_config, validation_message
from monostereo.io.raster import read_image
from monostereo.spin.body import SpinningBody, potato_body
from monostereo.spin.mask import body_mask
from monostereo.strict import StrictModel

__all__ = [
    "PoseConfig",
    "SpinFrame",
    "ScaleConfig",
    "KnownSpin",
    "MatchingConfig",
    "AdjustConfig",
    "SpinJob",
    "load_spin_job",
    "SpinScene",
    "load_spin_truth",
    "known_length_frame",
    "read_frames_and_masks",
    "write_simulated_job",
]


class PoseConfig(StrictModel):
    """The fixed camera in the lab: projection centre (m) and omega, phi, kappa (deg)."""

    position_m: Vec3 = (0.0, 0.0, 0.0)
    opk_deg: Vec3 = (0.0, 0.0, 0.0)

    def pose(self) -> Pose:
        """Convention: R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa), degrees -> rad
        (:func:`monostereo.io.jobfile.pose_from_config`)."""
        return pose_from_config(self)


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
    precession: bool = False  # also fit a steady precession (monostereo.spin.adjust_precession): 02_spin.json "precession"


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

    def body(self) -> SpinningBody:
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
        return precessing_body_rotation(self.axis_direction, math.radians(self.spin_rate_deg_s), self.precession_axis,
                                        math.radians(self.precession_rate_deg_s), self.times())

    def poses(self, camera_pose: Pose) -> list[Pose]:
        """The true equivalent poses of the frames (body frame = lab frame at frame 0)."""
        B = self.body_rotations()
        if B is None:
            rate = math.radians(self.spin_rate_deg_s)
            return [equivalent_pose(camera_pose, rate * (t - self.times()[0]), self.axis()) for t in self.times()]
        return [equivalent_pose_from_body_rotation(camera_pose, b, self.axis().point) for b in B]


def known_length_frame(job: SpinJob, camera: Camera) -> int | None:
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


def read_frames_and_masks(job: SpinJob, camera: Camera) -> tuple[list, list]:
    """The frames (checked against the camera) and their body masks (``[matching]``)."""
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


def load_spin_truth(path, camera_pose: Pose) -> SpinTruth:
    """The truth of a simulated body from its ``truth.json`` (written by
    :func:`monostereo.pipeline.spin.simulate_spin`): the body, the true axis, rate, L and
    the true equivalent poses of the frames seen from ``camera_pose`` (the job's)."""
    truth = json.loads(Path(path).read_text())
    try:
        scene = SpinScene.model_validate(truth["scene"])
    except (KeyError, ValidationError) as exc:
        raise ConfigError(f"{path}: not a spin truth file written by monostereo spin --demo ({exc})") from None
    return SpinTruth(scene.body(), SpinAxis(truth["axis_point_m"], truth["axis_direction"]),
                     math.radians(truth["spin_rate_deg_s"]), float(truth["L_m"]), scene.poses(camera_pose),
                     scene.times())


def write_simulated_job(out: Path, scene: SpinScene, frames: list[dict]) -> Path:
    """``truth.json`` and ``spin_job.toml`` of a simulated scene whose frames (``{"image",
    "time_s"}`` relative to ``out``) are rendered; returns the job's path.

    The job gets the true L (distance of the camera from the axis) as its scale and the
    truth file, nothing else of the truth: the spin is estimated from the images.
    """
    import tomli_w

    from monostereo.io.atomic import atomic_write_text

    out = Path(out)
    axis, pose = scene.axis(), scene.camera_pose.pose()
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
