"""Scene simulation: terrain height fields on a body, an exact ray-casting renderer (scene files: :mod:`monostereo.io.scene`).

Convention: object frame = the body-fixed frame; the terrain lives in a
:class:`monostereo.planet.LocalTangentFrame` (x east, y north, z up); poses are
:class:`monostereo.Pose` (projection centre, R_object_from_camera).

Running a whole scene (frames + manifest + truth on disk) is the pipeline stage
:func:`monostereo.pipeline.simulate.run_scene` / :func:`~monostereo.pipeline.simulate.simulate_default`.
"""

from monostereo.simulate.render import NoiseModel, Rendering, camera_rays, cast_rays, digitise, render
from monostereo.simulate.terrain import (
    Terrain,
    jacksboro_dem,
    moon_albedo,
    fill_nodata,
    sun_direction,
    terrain_from_dem,
)

__all__ = [
    "Terrain",
    "terrain_from_dem",
    "fill_nodata",
    "jacksboro_dem",
    "moon_albedo",
    "sun_direction",
    "render",
    "Rendering",
    "NoiseModel",
    "cast_rays",
    "camera_rays",
    "digitise",
]
