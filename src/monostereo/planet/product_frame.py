"""The frame the products (cloud, DEM, ortho) are written in, and its CRS.

Convention: ``local = (object - origin) @ R_object_from_local``; the columns of
``R_object_from_local`` are the product axes (x, y, z up) in object coordinates. A
planet-centred (body-fixed) object frame gives the body's
:class:`~monostereo.planet.frames.LocalTangentFrame` on the sphere (x east, y north, z up);
any other object frame gives the conventional frame of S1 (x along the motion, z the
vertical at S1), whose CRS the caller supplies (``io.raster.conventional_frame_crs``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monostereo.geometry.rows import rows_dot
from monostereo.planet.crs import local_tangent_crs
from monostereo.planet.frames import LocalTangentFrame

__all__ = ["ProductFrame", "local_tangent_product_frame", "conventional_product_frame", "height_range_note",
           "HEIGHT_RANGE_K", "MAX_OUTSIDE_SHARE"]


#: A point is outside ``options.height_range_m`` when beyond it by more than this many of its sigmas.
HEIGHT_RANGE_K = 3.0
#: Above this share of the points outside the bound, the bound is wrong, not the points: they
#: are kept, and the run says so (:func:`height_range_note`).
MAX_OUTSIDE_SHARE = 0.01


def height_range_note(n_outside: int, n_points: int, height_range, heights_seen) -> str | None:
    """The warning for a bound the terrain does not keep (``n_outside`` of ``n_points`` beyond
    ``height_range`` (lo, hi) m; ``heights_seen`` (min, max) m of them), None when it holds.

    >>> height_range_note(30, 100, (-6000.0, 6000.0), (6100.0, 7958.0))
    '30.0 % of the points lie outside options.height_range_m = [-6000, 6000] m (heights 6100 to 7958 m): the terrain reaches beyond the bound, so they were kept; widen options.height_range_m to [-6000, 8958] m'
    """
    if n_points <= 0 or n_outside <= MAX_OUTSIDE_SHARE * n_points:
        return None
    lo, hi = (float(v) for v in height_range)
    a, b = (float(v) for v in heights_seen)
    pad = 0.5 * (hi - lo) / 6.0  # a twelfth of the range's width each side
    new = (min(lo, a - pad), max(hi, b + pad))
    return (f"{100.0 * n_outside / n_points:.1f} % of the points lie outside options.height_range_m = [{lo:.0f}, {hi:.0f}] m "
            f"(heights {a:.0f} to {b:.0f} m): the terrain reaches beyond the bound, so they were kept; widen "
            f"options.height_range_m to [{new[0]:.0f}, {new[1]:.0f}] m")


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

    Convention: see the module docstring (active rotation, columns = local axes in object
    coordinates; :func:`monostereo.geometry.rows.rows_dot` does the products).

    >>> pf = conventional_product_frame(np.eye(3), [10.0, 0.0, 0.0], crs=None)
    >>> pf.local_from_object([[11.0, 2.0, 3.0]]).tolist()
    [[1.0, 2.0, 3.0]]
    """

    R_object_from_local: np.ndarray
    origin: np.ndarray
    crs: object
    sphere_radius: float | None
    name: str

    def local_from_object(self, xyz) -> np.ndarray:
        """(N, 3) object points (m) -> product-frame points (m)."""
        return rows_dot(np.asarray(xyz, float), self.R_object_from_local, before=self.origin)

    def object_from_local(self, xyz) -> np.ndarray:
        """(N, 3) product-frame points (m) -> object points (m)."""
        return rows_dot(np.asarray(xyz, float), self.R_object_from_local.T, after=self.origin)

    @property
    def sphere_centre(self) -> np.ndarray | None:
        """The centre (m, object frame) of the reference sphere; None without one."""
        if self.sphere_radius is None:
            return None
        return self.origin - self.R_object_from_local[:, 2] * self.sphere_radius

    def heights(self, xyz) -> np.ndarray:
        """(N,) heights (m) of object points above the reference surface the job's
        ``options.height_range_m`` bounds: the sphere of ``sphere_radius`` for a planet-centred
        frame, else the plane z = 0 of the product frame (its local z).

        >>> pf = conventional_product_frame(np.eye(3), [10.0, 0.0, 0.0], crs=None)
        >>> pf.heights([[11.0, 2.0, 3.0]]).tolist()
        [3.0]
        """
        xyz = np.asarray(xyz, float)
        if self.sphere_radius is None:
            return self.local_from_object(xyz)[:, 2]
        return np.linalg.norm(xyz - self.sphere_centre, axis=1) - self.sphere_radius

    def outside_heights(self, xyz, height_range, sigma_up, *, k: float = HEIGHT_RANGE_K) -> np.ndarray:
        """(N,) bool: points whose :meth:`heights` lie outside ``height_range`` (lo, hi) m by
        more than ``k`` times their own height sigma ``sigma_up`` (N,) m: no terrain is there,
        so the match that made the point was false (NaN heights are not outside)."""
        lo, hi = (float(v) for v in height_range)
        h = self.heights(xyz)
        margin = float(k) * np.asarray(sigma_up, float)
        with np.errstate(invalid="ignore"):
            return (h < lo - margin) | (h > hi + margin)


def local_tangent_product_frame(body, lat: float, lon: float, h: float = 0.0) -> ProductFrame:
    """The product frame of a planet-centred job: ``LocalTangentFrame(body, lat, lon, h, "sphere")``.

    ``lat``, ``lon`` in rad (planetocentric), ``h`` in m. Convention: x east, y north, z up,
    object frame = the body-fixed frame; CRS :func:`~monostereo.planet.crs.local_tangent_crs`.
    """
    lt = LocalTangentFrame(body, lat, lon, h, "sphere")
    return ProductFrame(np.asarray(lt.R_fixed_from_local, float), np.asarray(lt.origin_fixed, float),
                        local_tangent_crs(lt), float(np.linalg.norm(lt.origin_fixed)),
                        f"{lt.body.name} local tangent frame")


def conventional_product_frame(tilt_frame, s1, *, crs) -> ProductFrame:
    """The conventional frame of S1: origin S1 (m), axes the rows of ``tilt_frame`` (X, Y, Z).

    Convention: ``tilt_frame`` rows = the conventional X (along the motion), Y, Z (up) in
    object coordinates (``geometry.trajectory.Tilt.frame``), so ``R_object_from_local =
    tilt_frame.T``.
    """
    return ProductFrame(np.asarray(tilt_frame, float).T, np.asarray(s1, float), crs, None, "conventional frame of S1")


