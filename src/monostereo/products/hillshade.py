"""Hillshades of a DEM: an array, a pixel-exact PNG, or a figure with colour bar and scale.

Convention: the DEM is north-up (row 0 north, x east), heights z up (m), square cells of
``spacing`` metres. The sun's azimuth is in degrees clockwise from north (315 = north-west,
the cartographic default) and its altitude in degrees above the horizon.
"""

from __future__ import annotations


import numpy as np

from monostereo.errors import InputError

__all__ = ["hillshade", "hillshade_figure"]


def _check(z, spacing) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or min(z.shape) < 2:
        raise InputError(f"DEM has shape {z.shape}: a hillshade needs a 2D grid of at least 2 x 2 cells")
    if not (np.isscalar(spacing) and np.isfinite(spacing) and spacing > 0):
        raise InputError(f"spacing = {spacing!r}: give the cell size in metres (> 0)")
    return z


def hillshade(
    z,
    spacing: float,
    *,
    azimuth_deg: float = 315.0,
    altitude_deg: float = 45.0,
    vertical_exaggeration: float = 1.0,
) -> np.ndarray:
    """Lambertian shading of a DEM, 0 (dark) to 1 (lit); NaN where z is NaN.

    Parameters
    ----------
    z : (H, W) array
        Heights (m), NaN for nodata, row 0 north.
    spacing : float
        Cell size (m).
    azimuth_deg, altitude_deg : float
        Sun direction (degrees clockwise from north; degrees above the horizon).
    vertical_exaggeration : float
        Multiplies the heights.

    Returns
    -------
    (H, W) float64
        NaN where z is NaN or where a cell has no valid neighbour along x or along y.

    Convention: north-up grid (row 0 north), x east, azimuth clockwise from north. The
    shading is ``max(0, n . sun)``, n the unit surface normal: a flat cell gives sin(altitude).

    >>> flat = hillshade(np.zeros((3, 3)), 10.0)
    >>> bool(np.allclose(flat, np.sin(np.radians(45.0))))
    True
    """
    from monostereo.products.dem import _nan_gradient

    z = _check(z, spacing) * float(vertical_exaggeration)
    # dz/dx east, dz/dy north: central differences, one-sided beside nodata and at the edges
    gx, gy = _nan_gradient(z, float(spacing))
    gx = np.where(np.isfinite(z), gx, np.nan)
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    sun = np.array([np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)])
    # unit normal (-gx, -gy, 1) / |.| dotted with the direction to the sun, clipped at 0
    shade = (-gx * sun[0] - gy * sun[1] + sun[2]) / np.sqrt(gx * gx + gy * gy + 1.0)
    with np.errstate(invalid="ignore"):
        shade = np.where(np.isnan(shade), np.nan, np.clip(shade, 0.0, 1.0))
    return shade


def hillshade_figure(
    z,
    spacing: float,
    *,
    shade: np.ndarray | None = None,
    colour_bar: bool = True,
    scale_bar: bool = True,
    title: str | None = None,
    grid=None,
    ax=None,
):
    """A matplotlib Figure (Agg, no pyplot) of the shaded relief; used by the report too.

    Heights are coloured (``terrain`` colour map) and multiplied by the shading; nodata is
    white. With ``grid`` (a :class:`~monostereo.products.dem.GridSpec`) the axes show the
    grid's x (east) and y (north) in km; without, km from the upper-left corner.
    """
    from matplotlib import colormaps
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    z = _check(z, spacing)
    if shade is None:
        shade = hillshade(z, spacing)
    h, w = z.shape
    if ax is None:
        # a fixed layout (constrained layout measures every text: ~0.15 s a figure)
        fw, fh = 6.4, 6.4 * h / w * 0.9 + 0.6
        fig = Figure(figsize=(fw, fh), layout=None)
        fig.subplots_adjust(left=0.8 / fw, right=1 - (0.95 if colour_bar else 0.2) / fw,  # right: the bar's label
                            bottom=0.55 / fh, top=1 - (0.4 if title else 0.15) / fh)
        ax = fig.add_subplot()
    else:
        fig = ax.figure
    finite = np.isfinite(z)
    lo, hi = (np.nanpercentile(z, [1, 99]) if finite.any() else (0.0, 1.0))
    if hi <= lo:
        hi = lo + 1.0
    norm = Normalize(lo, hi)
    cmap = colormaps["terrain"]
    rgb = cmap(norm(np.where(finite, z, lo)))[..., :3]
    s = np.nan_to_num(shade, nan=1.0)[..., None]
    rgb = rgb * (0.35 + 0.65 * s)
    rgba = np.concatenate([rgb, np.where(np.isfinite(shade) & finite, 1.0, 0.0)[..., None]], axis=-1)
    if grid is not None:
        x0g, y0g, x1g, y1g = grid.bounds
        extent_km = (x0g / 1000, x1g / 1000, y0g / 1000, y1g / 1000)
        ax.set_xlabel("x east (km)")
        ax.set_ylabel("y north (km)")
    else:
        extent_km = (0, w * spacing / 1000, -h * spacing / 1000, 0)
        ax.set_xlabel("x east from the west edge (km)")
        ax.set_ylabel("y north from the north edge (km)")
    ax.imshow(rgba, extent=extent_km, interpolation="nearest")
    if title:
        ax.set_title(title)
    if colour_bar:
        from matplotlib.cm import ScalarMappable

        fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="height z up (m)", shrink=0.8)
    if scale_bar:
        width_m = w * spacing
        length = _nice_length(width_m / 5)
        wk, hk = extent_km[1] - extent_km[0], extent_km[3] - extent_km[2]
        x0, y0 = extent_km[0] + 0.05 * wk, extent_km[2] + 0.06 * hk
        ax.plot([x0, x0 + length / 1000], [y0, y0], color="k", lw=3, solid_capstyle="butt")
        label = f"{length / 1000:g} km" if length >= 1000 else f"{length:g} m"
        ax.text(x0 + length / 2000, y0 + 0.015 * hk, label, ha="center", va="bottom", fontsize=8)
    return fig


def _nice_length(value: float) -> float:
    k = np.floor(np.log10(value))
    for m in (5.0, 2.0, 1.0):
        if m * 10**k <= value:
            return float(m * 10**k)
    return float(10**k)
