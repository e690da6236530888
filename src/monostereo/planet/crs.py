"""Coordinate reference systems of the bodies and of the local tangent (product) frame, via pyproj.

The IAU 2015 CRSs ship in PROJ's database (``proj.db``), so they resolve offline:
``IAU_2015:30100`` (Moon 2015 sphere, planetocentric), ``IAU_2015:49900`` (Mars 2015
sphere, planetocentric; radius 3396190 m), EPSG:4979 (WGS 84 3D) for the Earth.

Convention: east-positive longitudes; the sphere of these CRSs is the ``shape="sphere"``
reference of :mod:`monostereo.planet.frames` (radius = equatorial radius). When the body's
CRS does not describe the requested shape (Mars or Moon with ``shape="ellipsoid"``; the
Earth with ``shape="sphere"``), a geographic CRS is built from the body's own radii with
planetographic latitude and east longitude (PROJ's ``IAU_2015:49901`` for Mars counts
longitude WEST, so it is not used).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pyproj
from pyproj.crs import GeographicCRS, ProjectedCRS
from pyproj.crs.coordinate_operation import OrthographicConversion
from pyproj.crs.datum import CustomDatum, CustomEllipsoid

from monostereo.errors import DataError, InputError
from monostereo.planet.bodies import Body, get_body
from monostereo.planet.frames import lla_from_ecef

__all__ = ["body_crs", "geographic_crs", "local_tangent_crs", "GeographicReference", "geographic_reference",
           "geographic_from_fixed"]

#: Two radii are "the same" below this (m) when matching a CRS's ellipsoid to a shape.
_RADIUS_MATCH_M = 1e-3


def body_crs(body) -> pyproj.CRS:
    """The pyproj CRS of ``body.iau_geographic_crs`` (authority code), resolved offline.

    >>> body_crs("moon").ellipsoid.semi_major_metre
    1737400.0
    """
    body = get_body(body)
    try:
        with warnings.catch_warnings():
            # PROJ may warn that some IAU CRSs are "not recommended"; they are what we want.
            warnings.simplefilter("ignore")
            return pyproj.CRS.from_user_input(body.iau_geographic_crs)
    except pyproj.exceptions.CRSError as exc:
        raise DataError(
            f"the CRS {body.iau_geographic_crs!r} of {body.name} does not resolve in this PROJ "
            f"({pyproj.proj_version_str}): {exc}; install pyproj >= 3.6 (PROJ >= 8.2 has the IAU_2015 codes)"
        ) from exc


def geographic_crs(body, *, shape: str = "sphere") -> pyproj.CRS:
    """A geographic CRS on ``body``'s reference ``shape`` (east longitude, degrees).

    The body's authority CRS if its ellipsoid is this shape, otherwise a custom one built
    from the body's radii (planetographic latitude on the ellipsoid).

    Convention: latitude/longitude in degrees (as every geographic CRS), east positive.
    """
    body = get_body(body)
    if shape not in ("sphere", "ellipsoid"):
        raise InputError(f"shape = {shape!r}: choose 'sphere' or 'ellipsoid'")
    if shape == "sphere":
        a = c = body.sphere_radius_m
    else:
        a, c = body.equatorial_radius_m, body.polar_radius_m
    crs = body_crs(body)
    ell = crs.ellipsoid
    east = len(crs.axis_info) >= 2 and crs.axis_info[1].direction.lower() == "east"
    if (
        ell is not None
        and abs(ell.semi_major_metre - a) < _RADIUS_MATCH_M
        and abs(ell.semi_minor_metre - c) < _RADIUS_MATCH_M
        and east
    ):
        return crs
    label = "sphere" if shape == "sphere" else "ellipsoid"
    ellipsoid = CustomEllipsoid(
        name=f"{body.name} reference {label} (monostereo)",
        semi_major_axis=a,
        semi_minor_axis=c,
    )
    datum = CustomDatum(name=f"{body.name} (monostereo {label})", ellipsoid=ellipsoid)
    return GeographicCRS(name=f"{body.name} / geographic on {label} (monostereo)", datum=datum)


def local_tangent_crs(frame) -> pyproj.CRS:
    """The projected CRS of a :class:`~monostereo.planet.frames.LocalTangentFrame`.

    An orthographic projection centred at the frame's (lat, lon) on
    :func:`geographic_crs` of its body and shape (EPSG method 9840 — the ellipsoidal
    orthographic of PROJ >= 7.2 — which is the perpendicular projection onto the tangent
    plane): easting = x, northing = y of the frame for every point on the reference
    surface. A raster's third coordinate (the DEM value) is the frame's z (height above
    the tangent plane through the origin), not a height above the reference surface.

    Convention: x east, y north (m), false easting/northing 0 at the frame origin.
    """
    body: Body = frame.body
    geo = geographic_crs(body, shape=frame.shape)
    conv = OrthographicConversion(
        latitude_natural_origin=float(np.degrees(frame.lat)),
        longitude_natural_origin=float(np.degrees(frame.lon)),
        false_easting=0.0,
        false_northing=0.0,
    )
    return ProjectedCRS(
        conversion=conv,
        geodetic_crs=pyproj.CRS(geo.to_2d()) if len(geo.axis_info) == 3 else geo,
        name=(
            f"{body.name} local tangent frame at lat {np.degrees(frame.lat):.6f} deg, "
            f"lon {np.degrees(frame.lon):.6f} deg ({frame.shape}; monostereo)"
        ),
    )


@dataclass(frozen=True)
class GeographicReference:
    """The geographic CRS of a body's latitude/longitude products and the surface heights refer to.

    Attributes
    ----------
    crs : pyproj.CRS
        A 2D geographic CRS (degrees, east longitude): the body's authority CRS
        (``IAU_2015:30100`` Moon, ``IAU_2015:49900`` Mars, ``EPSG:4326`` for the Earth's
        ``EPSG:4979``) when its ellipsoid is one of the body's shapes, else one built from
        the body's sphere.
    shape : {"sphere", "ellipsoid"}
        The reference surface of that CRS, as :mod:`monostereo.planet.frames` names it.
    latitude : {"planetocentric", "planetographic"}
        What its latitude is: planetocentric on a sphere (the IAU "Ocentric" CRSs),
        planetographic (geodetic) on an ellipsoid (WGS 84 latitude on the Earth).

    Convention: heights in m above ``shape`` along its normal (the radius on a sphere).
    """

    crs: pyproj.CRS
    shape: str
    latitude: str

    @property
    def description(self) -> str:
        """One line for file metadata, e.g. ``"height above the Moon sphere R = 1737400 m"``."""
        e = self.crs.ellipsoid
        if self.shape == "sphere":
            return f"height above the reference sphere R = {e.semi_major_metre:.0f} m (m)"
        return (f"height above the reference ellipsoid a = {e.semi_major_metre:.3f} m, "
                f"b = {e.semi_minor_metre:.3f} m (m)")


def geographic_reference(body) -> GeographicReference:
    """The 2D geographic CRS of ``body``'s lon/lat products and the shape its heights refer to.

    The reference is the one of the body's authority CRS (``body.iau_geographic_crs``): a
    sphere (planetocentric latitude, the IAU 2015 "Sphere / Ocentric" codes of the Moon and
    Mars) or the ellipsoid (planetographic = geodetic latitude, WGS 84 on the Earth). A
    body whose CRS matches neither of its shapes gets a CRS built on its sphere.

    Convention: east longitude; latitude/longitude in degrees in the CRS.

    >>> r = geographic_reference("moon")
    >>> r.crs.to_authority(), r.shape, r.latitude
    (('IAU_2015', '30100'), 'sphere', 'planetocentric')
    >>> r = geographic_reference("earth")
    >>> r.crs.to_authority(), r.shape, r.latitude
    (('EPSG', '4326'), 'ellipsoid', 'planetographic')
    """
    body = get_body(body)
    ell = body_crs(body).ellipsoid
    shape = "sphere"
    if (
        ell is not None
        and abs(ell.semi_major_metre - body.equatorial_radius_m) < _RADIUS_MATCH_M
        and abs(ell.semi_minor_metre - body.polar_radius_m) < _RADIUS_MATCH_M
        and body.polar_radius_m < body.equatorial_radius_m
    ):
        shape = "ellipsoid"
    crs = geographic_crs(body, shape=shape)
    if len(crs.axis_info) == 3:
        crs = pyproj.CRS(crs.to_2d())
    return GeographicReference(crs, shape, "planetocentric" if shape == "sphere" else "planetographic")


def geographic_from_fixed(xyz, body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """East longitude (deg, in (-180, 180]), latitude (deg) and height (m) in :func:`geographic_reference`.

    Parameters
    ----------
    xyz : (..., 3) array
        Body-fixed Cartesian points (m).
    body : Body or str

    Convention: fixed frame +Z north pole, +X prime meridian; planetocentric latitude and
    ``h = |r| - R`` on a sphere reference, planetographic latitude and the height along the
    normal on an ellipsoid one (:func:`monostereo.planet.frames.lla_from_ecef`).

    >>> lon, lat, h = geographic_from_fixed([0.0, 1737400.0 + 5.0, 0.0], "moon")
    >>> float(lon), float(lat), round(float(h), 9)
    (90.0, 0.0, 5.0)
    """
    body = get_body(body)
    lat, lon, h = lla_from_ecef(xyz, body, shape=geographic_reference(body).shape)
    return np.degrees(lon), np.degrees(lat), h
