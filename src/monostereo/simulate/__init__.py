"""Scene simulation: terrain height fields on a body, the one exact ray-casting renderer (scene files: :mod:`monostereo.io.scene`).

The renderer (:func:`render_surface`, kernels in :mod:`monostereo.simulate.raycast`) draws any
:class:`Surface`: a terrain here, the spinning body of :mod:`monostereo.spin.body`.

Convention: object frame = the body-fixed frame; the terrain lives in a
:class:`monostereo.planet.LocalTangentFrame` (x east, y north, z up); poses are
:class:`monostereo.Pose` (projection centre, R_object_from_camera).

Running a whole scene (frames + manifest + truth on disk) is the pipeline stage
:func:`monostereo.pipeline.simulate.run_scene` / :func:`~monostereo.pipeline.simulate.simulate_default`.
"""

from monostereo.simulate.raycast import RaySurface
from monostereo.simulate.render import (
    NoiseModel,
    Rendering,
    Surface,
    camera_rays,
    cast_rays,
    cast_surface_rays,
    digitise,
    render,
    render_surface,
)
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
    "render_surface",
    "cast_surface_rays",
    "Surface",
    "RaySurface",
    "Rendering",
    "NoiseModel",
    "cast_rays",
    "camera_rays",
    "digitise",
]
