"""Pipeline stage ``simulate``: run a scene file -> frames, manifest.json, truth DEM, check points.

The scene's geometry once built (:class:`~monostereo.simulate.scene.SceneGeometry`, overlap,
visibility, check points) lives in :mod:`monostereo.simulate.scene`; the manifest and the
check-point file in :mod:`monostereo.io.simulation` (both re-exported here). The two stages
(``render``, ``truth``) run on :class:`monostereo.pipeline.stages.StageRunner`.

The scene file becomes SI inputs once (:func:`monostereo.io.scene_inputs.scene_spec`); the
geometry is built by :func:`monostereo.simulate.build.build_scene_geometry` (the orbit
propagated two-body in the inertial frame and turned into the body-fixed frame, the attitude
law, the terrain). The stages render every frame with :func:`monostereo.simulate.render` and
write the output folder through a run folder switched in at the end
(:class:`monostereo.io.atomic.OutputFolder`: locked, foreign files refused, products.json).

Convention:
    * Object frame = body-fixed frame of the scene's body (m); poses store the projection
      centre and R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa).
    * Product frame = :class:`~monostereo.planet.LocalTangentFrame` at the scene's
      (lat, lon) on the body's sphere: x east, y north, z up.
    * Scene times are seconds after the scene epoch (``orbit.epoch_s`` s after J2000 TDB).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError
from monostereo.simulate.render import NoiseModel, render
from monostereo.io.scene import SceneConfig, default_scene_toml, load_scene, parse_scene, scene_to_toml
from monostereo.io.scene_inputs import scene_spec
from monostereo.pipeline.stages import Progress, StageRunner, chained_digests, file_digest, report
from monostereo.planet import local_tangent_crs
from monostereo.io.simulation import SCHEMA, Manifest, load_manifest, manifest_dict, write_check_points
from monostereo.simulate.build import build_scene_geometry
from monostereo.simulate.scene import SceneGeometry, check_points, footprint_overlap, visible_pixels

__all__ = [
    "SCHEMA",
    "SceneGeometry",
    "Manifest",
    "build_scene",
    "run_scene",
    "simulate_default",
    "load_manifest",
    "with_image_size",
    "visible_pixels",
    "footprint_overlap",
]


def build_scene(scene: SceneConfig, *, seed: int | None = None) -> SceneGeometry:
    """Validate a scene's geometry and build its terrain, camera and poses (no rendering):
    the scene's SI inputs (:func:`monostereo.io.scene_inputs.scene_spec`, files read) built by
    :func:`monostereo.simulate.build.build_scene_geometry`.

    Raises
    ------
    ConfigError
        Naming the key: a trajectory below the surface, a camera looking away from the
        terrain or beyond the limb, a frame that sees no terrain, a missing DEM.
    """
    return build_scene_geometry(scene_spec(scene, seed=seed))


#: The stages of a simulation on the one runner (:class:`monostereo.pipeline.stages.StageRunner`):
#: records in ``OUT/stages/NN_name``; ``--from 2`` reuses the frames when the scene is unchanged.
STAGES = ((1, "render"), (2, "truth"))


@dataclass
class RenderRecord:
    """Stage 1: the frames (n, H, W) as written, their terrain coverage, primary rays and ray-casting time (s)."""

    images: np.ndarray
    coverage: list
    rays: int
    seconds: float


@dataclass
class TruthRecord:
    """Stage 2: the footprint overlap, the check points (body-fixed m) and their pixels (n_frames, N, 2)."""

    overlap: float
    xyz: np.ndarray
    px: np.ndarray


_RECORDS = {"render": RenderRecord, "truth": TruthRecord}


def stage_digests(cfg: SceneConfig) -> dict[str, str]:
    """The inputs digest of the two stages (chained): the whole validated scene (seed included)
    and the DEM and albedo files by content; the truth stage reads nothing more."""
    t = cfg.terrain
    files = [file_digest(cfg.resolve(t.dem)) if t.dem != "default" else "default",
             file_digest(cfg.resolve(t.albedo)) if isinstance(t.albedo, str) and t.albedo != "moon" else None]
    return chained_digests(STAGES, {"render": [cfg.model_dump(mode="json"), files]})


def _render_stage(geom: SceneGeometry, cfg: SceneConfig, noise, out: Path, names: list, progress) -> RenderRecord:
    """Render every frame (seeded per frame), write it to ``out``; an item event per frame."""
    from monostereo.io.raster import write_image

    seeds = np.random.SeedSequence([geom.rng_seed, 303]).generate_state(len(geom.poses))
    images, coverage, rays, secs = [], [], 0, 0.0
    total = len(geom.poses)
    for k, pose in enumerate(geom.poses):
        r = render(geom.terrain, geom.camera, pose, samples=cfg.render.samples_per_pixel,
                   shadows=cfg.terrain.shadows, sun_dir=geom.sun_local, noise=noise,
                   bit_depth=cfg.render.bit_depth, seed=int(seeds[k]))
        write_image(out / names[k], r.image)
        images.append(r.image)
        coverage.append(float(r.hit.mean()))
        rays += r.rays
        secs += r.seconds
        report(progress, "simulate", "render", 1, len(STAGES), done=k + 1, items=total)
    return RenderRecord(np.stack(images), coverage, rays, secs)


def _truth_stage(geom: SceneGeometry, cfg: SceneConfig) -> TruthRecord:
    """The footprint overlap and the visible check points."""
    overlap = footprint_overlap(geom)
    xyz, px = check_points(geom, cfg.check_points.count)
    return TruthRecord(overlap, np.asarray(xyz, dtype=float), np.asarray(px, dtype=float))


def run_scene(
    scene,
    out_dir,
    *,
    seed: int | None = None,
    progress: Progress | None = None,
    scene_text: str | None = None,
    overwrite: bool = False,
    start: int = 1,
) -> Manifest:
    """Run a scene: render every frame and write the output folder (atomically).

    Parameters
    ----------
    scene : SceneConfig or path of a scene TOML
    out_dir : path
        The output folder (:class:`monostereo.io.atomic.OutputFolder`: locked; a previous
        simulation's products there are replaced together; a folder holding other files is
        refused unless ``overwrite``, which leaves those files alone).
    seed : int, optional
        Overrides the scene's ``seed`` (noise, inertial unit, check points).
    progress : callable, optional
        ``progress(ProgressEvent)`` (:mod:`monostereo.pipeline.stages`): the scene's geometry,
        the stages ``render`` (an item per rendered frame) and ``truth``, each with its wall time.
    scene_text : str, optional
        The TOML to write as ``OUT/scene.toml`` (default: the validated scene, with file
        paths made absolute so that the copy runs from anywhere).
    overwrite : bool
        Accept an output folder holding files simulate did not write (``--overwrite``).
    start : int
        ``--from``: 2 reuses the rendered frames of ``OUT/stages`` when the scene (and its
        files) are unchanged (else they are rendered again); 1 renders everything.

    Returns
    -------
    Manifest

    Convention: see the module docstring (body-fixed object frame, ENU product frame).
    """
    from monostereo.io.raster import write_geotiff, write_image
    from monostereo.io.atomic import atomic_write_text

    cfg = scene if isinstance(scene, SceneConfig) else load_scene(scene)
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    geom = build_scene(cfg, seed=seed)
    scene_seconds = time.perf_counter() - t0
    if seed is not None:
        cfg = cfg.model_copy(update={"seed": int(seed)})
    if scene_text is None:
        scene_text = scene_to_toml(_absolute_paths(cfg))
    from monostereo.io.atomic import OutputFolder

    nz = cfg.render.noise
    noise = NoiseModel(nz.signal_e, nz.full_well_e, nz.read_noise_e, nz.photon_noise) if nz.enabled else None
    ext = "png" if cfg.render.bit_depth == 8 else "tif"
    names = [f"frame_{k + 1:02d}.{ext}" for k in range(len(geom.poses))]
    with OutputFolder(out_dir, command="simulate", overwrite=overwrite, internal=("stages",)) as folder:
        # reported once the output folder is accepted: a refused folder is one line of error, nothing else
        report(progress, "simulate", "scene", seconds=scene_seconds)
        tmp = folder.run_dir
        with StageRunner(out_dir, command="simulate", stages=STAGES, classes=_RECORDS, digests=stage_digests(cfg),
                         start=start, progress=progress) as runner:
            if "render" in runner.reused:  # the frames of the reused stage, unchanged
                folder.carry(names)
                for name, img in zip(names, runner.records["render"].images):
                    if not (tmp / name).exists():
                        write_image(tmp / name, img)
            rend = runner.run("render", lambda: _render_stage(geom, cfg, noise, tmp, names, progress))
            truth = runner.run("truth", lambda: _truth_stage(geom, cfg))
        runner.announce()
        write_check_points(tmp / "check_points.csv", truth.xyz, truth.px)
        heights, transform = geom.terrain.north_up()
        write_geotiff(tmp / "truth_dem.tif", heights, transform, local_tangent_crs(geom.frame), nodata=None, dtype="float64",
                      units="metre", band_descriptions=["z_up (m) in the product frame"],
                      tags={"MONOSTEREO_SCHEMA": SCHEMA})
        atomic_write_text(tmp / "scene.toml", scene_text)
        data = manifest_dict(geom, names, rend, truth.overlap)
        atomic_write_text(tmp / "manifest.json", json.dumps(data, indent=2, allow_nan=False))
        folder.commit(seed=geom.rng_seed, stages_reused=runner.reused, stages_rerun=runner.rerun)
    return Manifest(out_dir / "manifest.json", data)


def _absolute_paths(cfg: SceneConfig) -> SceneConfig:
    t = cfg.terrain
    update = {}
    if t.dem != "default":
        update["dem"] = str(cfg.resolve(t.dem).resolve())
    if isinstance(t.albedo, str) and t.albedo != "moon":
        update["albedo"] = str(cfg.resolve(t.albedo).resolve())
    return cfg.model_copy(update={"terrain": t.model_copy(update=update)}) if update else cfg


def with_image_size(cfg: SceneConfig, width: int) -> SceneConfig:
    """The scene with frames ``width`` pixels wide, field of view kept (the pitch scales)."""
    c = cfg.camera
    if not (isinstance(width, int) and 8 <= width <= 16384):
        raise ConfigError(f"size = {width!r}: give a frame width between 8 and 16384 pixels")
    w, h = c.image_size_px
    factor = w / width
    cam = c.model_copy(update={"image_size_px": (width, max(8, round(h / factor))),
                               "pixel_pitch_um": c.pixel_pitch_um * factor})
    return cfg.model_copy(update={"camera": cam})


def simulate_default(out_dir, *, size: int = 512, seed: int | None = None, progress: Progress | None = None,
                     overwrite: bool = False, start: int = 1, **overrides) -> Manifest:
    """Write the default scene (the Moon, 50 km, two velocity-attitude frames) to ``out_dir``.

    Parameters
    ----------
    out_dir : path
    size : int
        Frame size in pixels (square); the field of view is kept (pixel pitch scales), so
        the geometry is the same at every size. 256-512 px renders in well under a second.
    seed : int, optional
    progress : callable, optional
        ``progress(ProgressEvent)``, as :func:`run_scene`.
    start : int
        ``--from``, as :func:`run_scene`.
    **overrides : dict
        Sections to update, e.g. ``render={"samples_per_pixel": 1}`` or
        ``frames={"count": 3, "base_to_height": 0.3}`` (merged into the default TOML).

    Returns
    -------
    Manifest
    """
    import tomllib

    text = default_scene_toml(size=size)
    data = tomllib.loads(text)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            merged = dict(data[key])
            merged.update(value)
            if key == "frames" and "times_s" in value:
                merged.pop("base_to_height", None)
            data[key] = merged
        else:
            data[key] = value
    cfg = parse_scene(data, source="(default scene)")
    if seed is not None:
        text = text.replace(f"seed = {cfg.seed}", f"seed = {int(seed)}", 1)
    return run_scene(cfg, out_dir, seed=seed, progress=progress, scene_text=None if overrides else text,
                     overwrite=overwrite, start=start)
