"""The files of a simulation: ``manifest.json`` (schema :data:`SCHEMA`) and ``check_points.csv``.

:func:`manifest_dict` assembles the manifest of a rendered scene, :func:`load_manifest`
reads one back (every key its readers use checked) as a :class:`Manifest`, which rebuilds
the truth objects (camera, poses, product frame, check points, frames);
:func:`write_check_points` writes the truth correspondences. docs/simulation.md has the schema.

Convention:
    * Object frame = body-fixed frame of the scene's body (m); ``R_object_from_camera =
      Rx(omega) Ry(phi) Rz(kappa)``, ``opk_deg`` its angles, ``quaternion_wxyz`` the same rotation.
    * Product frame = :class:`~monostereo.planet.LocalTangentFrame` (x east, y north, z up).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import quaternion_from_rotation
from monostereo.io.jobfile import CameraConfig, camera_from_config
from monostereo.units import DEGREE

__all__ = ["SCHEMA", "Manifest", "load_manifest", "manifest_dict", "write_check_points"]

#: The manifest schema identifier (docs/simulation.md).
SCHEMA = "monostereo.simulation/1"


@dataclass(frozen=True, eq=False)
class Manifest:
    """A simulation's manifest.json, read back, with helpers to rebuild the truth objects.

    Attributes
    ----------
    path : Path
        The manifest.json file.
    data : dict
        Its content (schema in docs/simulation.md).
    """

    path: Path
    data: dict = field(repr=False)

    @property
    def out_dir(self) -> Path:
        """The simulation folder."""
        return self.path.parent

    @property
    def frames(self) -> list[dict]:
        """The frame records."""
        return self.data["frames"]

    @property
    def image_paths(self) -> list[Path]:
        """Absolute paths of the frames, in order."""
        return [self.out_dir / f["image"] for f in self.frames]

    @property
    def truth_dem_path(self) -> Path:
        """Path of truth_dem.tif."""
        return self.out_dir / self.data["truth_dem"]

    @property
    def check_points_path(self) -> Path:
        """Path of check_points.csv."""
        return self.out_dir / self.data["check_points"]

    def camera(self) -> Camera:
        """The :class:`Camera` of the frames (SI units)."""
        return camera_from_config(CameraConfig.model_validate(self.data["camera"]))

    def poses(self) -> list[Pose]:
        """True body-fixed poses of the frames. Convention: R_object_from_camera."""
        return [Pose(f["position_m"], np.asarray(f["R_object_from_camera"], float)) for f in self.frames]

    def product_frame(self):
        """The :class:`~monostereo.planet.LocalTangentFrame` of the truth DEM."""
        from monostereo.planet import LocalTangentFrame, get_body

        p = self.data["product_frame"]
        return LocalTangentFrame(get_body(p["body"]), p["lat_deg"] * DEGREE, p["lon_deg"] * DEGREE,
                                 p["h_m"], p["shape"])

    def check_points(self) -> dict:
        """The truth correspondences of check_points.csv as arrays.

        Returns
        -------
        dict
            ``point_id`` (N,) int; ``xyz_fixed`` (N, 3) body-fixed (m); ``xyz_local`` (N, 3)
            product frame (m); ``colrow`` (n_frames, N, 2) true pixels, NaN where the point
            is outside the frame or occluded.
        """
        with open(self.check_points_path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        n = len(self.frames)
        num = lambda v: float(v) if v != "" else np.nan  # noqa: E731
        colrow = np.array([[[num(r[f"col_{k + 1}"]), num(r[f"row_{k + 1}"])] for r in rows] for k in range(n)])
        return {
            "point_id": np.array([int(r["point_id"]) for r in rows], dtype=int),
            "xyz_fixed": np.array([[float(r[k]) for k in ("X_m", "Y_m", "Z_m")] for r in rows]).reshape(-1, 3),
            "xyz_local": np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows]).reshape(-1, 3),
            "colrow": colrow.reshape(n, len(rows), 2),
        }

    def read_images(self) -> list[np.ndarray]:
        """The frames as arrays (uint8 or uint16, row 0 at the top)."""
        from monostereo.io.raster import read_image

        return [read_image(p) for p in self.image_paths]

    def summary(self) -> dict:
        """Frames, base, height, B/H, overlap and ray rate (what ``--json`` prints)."""
        tr = self.data["trajectory"]
        return {
            "out_dir": str(self.out_dir),
            "frames": [f["image"] for f in self.frames],
            "base_m": tr["base_m"],
            "height_m": tr["height_m"],
            "base_to_height": tr["base_to_height"],
            "tilt_deg": tr["tilt_deg"],
            "footprint_overlap": self.data["footprint_overlap"],
            "terrain_coverage": [f["terrain_coverage"] for f in self.frames],
            "rays_per_second": self.data["render"]["rays_per_second"],
            "render_seconds": self.data["render"]["seconds"],
        }


def load_manifest(path) -> Manifest:
    """Read a manifest.json (or the folder holding one)."""
    p = Path(path)
    if p.is_dir():
        p = p / "manifest.json"
    if not p.is_file():
        raise InputError(f"no simulation manifest at {str(p)!r}: give a folder written by `monostereo simulate`")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"manifest {str(p)!r} is not UTF-8 text: give the manifest.json simulate wrote") from None
    except ValueError as exc:
        raise ConfigError(f"manifest {str(p)!r} is not valid JSON ({exc}): truncated or edited? rerun "
                          "`monostereo simulate`") from None
    if not isinstance(data, dict):
        raise ConfigError(f"manifest {str(p)!r} is a JSON {type(data).__name__}, not an object: give the "
                          "manifest.json simulate wrote")
    if data.get("schema") != SCHEMA:
        raise DataError(f"{str(p)!r} has schema {data.get('schema')!r}, expected {SCHEMA!r}")
    _check_manifest(p, data)
    return Manifest(p, data)


def _finite_numbers(v, shape: tuple) -> bool:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return False
    flat = v if not isinstance(v, list) else sum((x if isinstance(x, list) else [x] for x in v), [])
    if any(isinstance(x, (bool, str)) for x in (flat if isinstance(flat, list) else [flat])):
        return False
    return a.shape == shape and bool(np.all(np.isfinite(a)))


def _check_manifest(p: Path, data: dict) -> None:
    """The keys and types the readers of a manifest use (a truncated or edited file is named)."""
    where = f"manifest {str(p)!r}"
    for key, kind in (("camera", dict), ("frames", list), ("trajectory", dict), ("product_frame", dict),
                      ("truth_dem", str), ("check_points", str), ("render", dict)):
        if key not in data:
            raise ConfigError(f"{where} lacks {key!r}: truncated or edited? rerun `monostereo simulate`")
        if not isinstance(data[key], kind):
            raise ConfigError(f"{where}: {key!r} is a {type(data[key]).__name__}, expected a JSON "
                              f"{'object' if kind is dict else 'array' if kind is list else 'string'}")
    frames = data["frames"]
    if len(frames) < 2:
        raise ConfigError(f"{where}: 'frames' has {len(frames)} entries, a stereo pair needs 2")
    for k, fr in enumerate(frames):
        if not isinstance(fr, dict):
            raise ConfigError(f"{where}: frames[{k}] is not a JSON object")
        if not isinstance(fr.get("image"), str) or not fr["image"]:
            raise ConfigError(f"{where}: frames[{k}].image is missing or not a file name")
        for key, shape in (("position_m", (3,)), ("R_object_from_camera", (3, 3)), ("time_s", ())):
            if key in fr and not _finite_numbers(fr[key], shape):
                raise ConfigError(f"{where}: frames[{k}].{key} = {fr[key]!r}: expected finite numbers of shape {shape}")
        if "position_m" not in fr:
            raise ConfigError(f"{where}: frames[{k}] lacks 'position_m'")


def _vec(a) -> list:
    return [float(v) for v in np.asarray(a, float).ravel()]


def manifest_dict(geom, images: list[str], rend, overlap: float) -> dict:
    """The manifest of a rendered scene: ``geom`` a :class:`monostereo.simulate.scene.SceneGeometry`,
    ``images`` the frame file names, ``rend`` the render record (``coverage``, ``rays``, ``seconds``),
    ``overlap`` the footprint overlap. Convention: module docstring."""
    from monostereo import __version__

    cfg = geom.scene
    n = len(geom.times)
    names = ["S1"] + (["Sm"] if n == 3 else [f"M{k}" for k in range(1, n - 1)]) + ["S2"]
    frames = []
    for k, pose in enumerate(geom.poses):
        frames.append({
            "index": k + 1,
            "name": names[k],
            "image": images[k],
            "time_s": float(geom.times[k]),
            "exposure_ms": cfg.camera.exposure_ms,
            "bit_depth": cfg.render.bit_depth,
            "position_m": _vec(pose.position),
            "velocity_m_s": _vec(geom.velocities[k]),
            "opk_deg": _vec(np.degrees(pose.opk)),
            "quaternion_wxyz": _vec(quaternion_from_rotation(pose.rotation)),
            "R_object_from_camera": pose.rotation.tolist(),
            "terrain_coverage": float(rend.coverage[k]),
        })
    body = geom.body
    c = cfg.camera
    nz = cfg.render.noise
    rays, secs = int(rend.rays), float(rend.seconds)
    t = geom.terrain
    return {
        "schema": SCHEMA,
        "software": f"monostereo {__version__}",
        "seed": geom.rng_seed,
        "scene_file": "scene.toml",
        "body": {"name": body.name, "equatorial_radius_m": body.equatorial_radius_m,
                 "polar_radius_m": body.polar_radius_m, "gm_m3_s2": body.gm_m3_s2,
                 "rotation_rate_rad_s": body.rotation_rate_rad_s},
        "object_frame": "body-fixed",
        "product_frame": {"body": body.name, "lat_deg": math.degrees(geom.frame.lat),
                          "lon_deg": math.degrees(geom.frame.lon), "h_m": geom.frame.h, "shape": geom.frame.shape,
                          "origin_fixed_m": _vec(geom.frame.origin_fixed),
                          "R_fixed_from_local": np.asarray(geom.frame.R_fixed_from_local).tolist()},
        "camera": {"focal_length_mm": c.focal_length_mm, "pixel_pitch_um": c.pixel_pitch_um,
                   "image_size_px": list(c.image_size_px), "principal_point_mm": list(c.principal_point_mm),
                   "focal_length_y_mm": c.focal_length_y_mm, "distortion": c.distortion.model_dump()},
        "frames": frames,
        "trajectory": {
            "S1_m": _vec(geom.positions[0]), "D_m": _vec(geom.d_true), "S2_m": _vec(geom.positions[-1]),
            "t_S1_s": float(geom.times[0]), "t_D_s": geom.t_d, "t_S2_s": float(geom.times[-1]),
            "D_velocity_m_s": _vec(geom.d_velocity),
            "D_measured_m": _vec(geom.d_measured),
            "inertial_unit": {"bias_m": list(cfg.inertial_unit.bias_m), "bias_frame": cfg.inertial_unit.bias_frame,
                              "noise_sigma_m": cfg.inertial_unit.noise_sigma_m},
            "epoch_s": cfg.orbit.epoch_s,
            "base_m": geom.base, "height_m": geom.height, "base_to_height": geom.base / geom.height,
            "tilt_deg": math.degrees(geom.tilt), "attitude_law": cfg.attitude.law,
            "mount_opk_deg": list(cfg.attitude.mount_opk_deg),
        },
        "terrain": {"dem": cfg.terrain.dem, "dem_spacing_m": geom.dem_spacing, "grid_spacing_m": t.spacing,
                    "relief_scale": cfg.terrain.relief_scale,
                    "shape_rows_cols": list(t.shape), "x_range_m": list(t.x_range), "y_range_m": list(t.y_range),
                    "z_range_m": [float(t.heights.min()), float(t.heights.max())],
                    "sun_elevation_deg": cfg.terrain.sun_elevation_deg, "sun_azimuth_deg": cfg.terrain.sun_azimuth_deg,
                    "sun_direction_local": _vec(geom.sun_local), "shadows": cfg.terrain.shadows},
        "render": {"samples_per_pixel": cfg.render.samples_per_pixel,
                   "noise": nz.model_dump() if nz.enabled else None,
                   "rays": rays, "seconds": secs, "rays_per_second": rays / secs if secs > 0 else None},
        "footprint_overlap": overlap,
        "truth_dem": "truth_dem.tif",
        "check_points": "check_points.csv",
    }


def write_check_points(path: Path, xyz, px) -> None:
    """Write ``check_points.csv``: point_id, body-fixed X/Y/Z_m, product-frame x/y/z_m, col_k/row_k per frame (empty: not visible)."""
    n_frames = px.shape[0]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["point_id", "X_m", "Y_m", "Z_m", "x_m", "y_m", "z_m"]
    for k in range(n_frames):
        header += [f"col_{k + 1}", f"row_{k + 1}"]
    w.writerow(header)
    for i in range(len(xyz)):
        row = [i + 1] + [repr(float(v)) for v in xyz[i]]
        for k in range(n_frames):
            c, r = px[k, i]
            row += ["", ""] if not np.isfinite(c) else [repr(float(c)), repr(float(r))]
        w.writerow(row)
    from monostereo.io.atomic import atomic_write_text

    atomic_write_text(path, buf.getvalue())
