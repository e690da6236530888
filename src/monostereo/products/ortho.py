"""Orthoimages: a frame resampled onto the DEM grid through a projection function.

For every DEM cell centre ``(x, y, z(x, y))`` the projection gives the pixel of the frame
that sees it; the frame is sampled there bilinearly. The projection is passed in as a
callable, so this module needs nothing of the camera model; the pipeline passes::

    lambda xyz: camera.pixel_from_photo(project(object_from_product(xyz), pose, camera))

Convention:
    * ``project`` maps points (N, 3) in the DEM's frame (product frame: x east, y north,
      z up, m) to pixel ``(col, row)`` (N, 2) of the frame, origin at the centre of the
      top-left pixel, row down; NaN (or inf) for points it cannot project (e.g. behind the
      camera). Compose any frame change into the callable.
    * The orthoimage is on the DEM's grid (row 0 north).

Occlusion is not tested: where the terrain hides itself from the camera, the hidden cell
shows the occluding surface (a "true ortho" needs a visibility test).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from monostereo.errors import InputError
from monostereo.products.dem import Dem, GridSpec, bilinear_sample

__all__ = ["orthoimage", "orthomosaic"]


def orthoimage(
    image: np.ndarray,
    grid: GridSpec | Dem,
    z: np.ndarray | None,
    project: Callable[[np.ndarray], np.ndarray],
    *,
    valid: np.ndarray | None = None,
    block_rows: int = 256,
) -> np.ndarray:
    """Resample a frame onto a DEM grid (bilinear), NaN where there is no data.

    Parameters
    ----------
    image : (H_img, W_img) array
        The frame (any numeric dtype; NaN marks nodata in float images).
    grid : GridSpec or Dem
        The output grid; a ``Dem`` also gives the heights when ``z`` is None.
    z : (H, W) array or None
        Heights (m, z up) on ``grid``; NaN cells give NaN.
    project : callable
        ``project(xyz (N, 3)) -> colrow (N, 2)``, see the module's Convention.
    valid : (H_img, W_img) bool array, optional
        The frame's data mask (e.g. :attr:`monostereo.io.raster.Raster.valid`).
    block_rows : int
        Grid rows projected per call of ``project`` (bounds the memory used).

    Returns
    -------
    (H, W) float32
        Image values; NaN where the DEM has no height, the projection fails, or the pixel
        falls outside the frame (or on invalid pixels).

    Convention: xyz in the DEM's frame (x east, y north, z up, m) -> pixel (col, row).

    >>> g = GridSpec(0.0, 2.0, 1.0, 2, 2)
    >>> img = np.arange(16.0).reshape(4, 4)
    >>> orthoimage(img, g, np.zeros((2, 2)), lambda p: p[:, :2] * [1, -1] + [0.5, 1.5]).tolist()
    [[1.0, 2.0], [5.0, 6.0]]
    """
    if isinstance(grid, Dem):
        if z is None:
            z = grid.z
        grid = grid.grid
    if not isinstance(grid, GridSpec):
        raise InputError(f"grid is a {type(grid).__name__}: give a GridSpec or a Dem")
    if z is None:
        raise InputError("no heights: give z (H, W) on the grid, or a Dem as grid")
    z = np.asarray(z, dtype=np.float64)
    if z.shape != grid.shape:
        raise InputError(f"z has shape {z.shape}, the grid {grid.shape}: give heights on the grid")
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"image has shape {img.shape}: give one band (H, W); read multiband files with band=")
    src = img.astype(np.float32, copy=True)
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != img.shape:
            raise InputError(f"valid mask has shape {valid.shape}, the image {img.shape}: give the image's mask")
        src[~valid] = np.nan
    if block_rows < 1:
        raise InputError(f"block_rows = {block_rows}: must be >= 1")
    out = np.full(grid.shape, np.nan, dtype=np.float32)
    xc = grid.x_centres
    yc = grid.y_centres
    for r0 in range(0, grid.height, block_rows):
        r1 = min(r0 + block_rows, grid.height)
        zb = z[r0:r1]
        ok = np.isfinite(zb)
        if not ok.any():
            continue
        rows, cols = np.nonzero(ok)
        xyz = np.column_stack([xc[cols], yc[r0 + rows], zb[rows, cols]])
        colrow = np.asarray(project(xyz), dtype=np.float64)
        if colrow.shape != (len(xyz), 2):
            raise InputError(
                f"project returned shape {colrow.shape} for {len(xyz)} points: it must return (N, 2) pixel (col, row)"
            )
        out[r0 + rows, cols] = bilinear_sample(src, colrow[:, 0], colrow[:, 1])
    return out




def orthomosaic(images, poses, camera, dem: Dem, product_frame) -> np.ndarray:
    """Every frame resampled onto the DEM (:func:`orthoimage`), one image: per cell the frame whose
    footprint centre (its projection centre in the product frame's x, y) is nearest wins
    (:func:`monostereo.products.fusion.mosaic`).

    Convention: ``poses`` R_object_from_camera in the body-fixed object frame; ``product_frame``
    maps it to the DEM's local frame (x east, y north, z up, m).
    """
    from monostereo.geometry.pose import project as project_point
    from monostereo.products.fusion import mosaic

    pf = product_frame
    X, Y = dem.grid.cell_centres()
    orthos, dist = [], []
    for k, p in enumerate(poses):
        def to_px(xyz, p=p):
            return camera.pixel_from_photo(project_point(pf.object_from_local(xyz), p, camera))

        orthos.append(orthoimage(images[k], dem, None, to_px))
        c = pf.local_from_object(p.position[None])[0]
        dist.append(np.hypot(X - c[0], Y - c[1]))
    return mosaic(np.stack(orthos), np.stack(dist))[0]
