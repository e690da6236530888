"""Planetary bodies, body-fixed and inertial frames, the local tangent (product) frame, CRS.

Convention: see :mod:`monostereo.planet.frames` (fixed frame +Z north pole, +X prime
meridian; east longitudes in rad; the product frame x east, y north, z up, m).
"""

from monostereo.planet.bodies import BODIES, EARTH, MARS, MOON, WGS84_GM_M3_S2, Body, get_body
from monostereo.planet.crs import (
    GeographicReference,
    body_crs,
    geographic_crs,
    geographic_from_fixed,
    geographic_reference,
    local_tangent_crs,
)
from monostereo.planet.frames import (
    SHAPES,
    LocalTangentFrame,
    R_fixed_from_enu,
    R_inertial_from_fixed,
    angular_velocity_fixed,
    ecef_from_lla,
    lla_from_ecef,
    planetocentric_latitude,
    planetographic_latitude,
)

__all__ = [
    "Body",
    "MOON",
    "MARS",
    "EARTH",
    "BODIES",
    "WGS84_GM_M3_S2",
    "get_body",
    "SHAPES",
    "ecef_from_lla",
    "lla_from_ecef",
    "planetocentric_latitude",
    "planetographic_latitude",
    "R_inertial_from_fixed",
    "angular_velocity_fixed",
    "R_fixed_from_enu",
    "LocalTangentFrame",
    "body_crs",
    "geographic_crs",
    "local_tangent_crs",
    "GeographicReference",
    "geographic_reference",
    "geographic_from_fixed",
]
