"""Planetary bodies as frozen parameter objects whose every constant cites its source.

Sources
-------
* Radii, pole and prime meridian: the IAU Working Group on Cartographic Coordinates and
  Rotational Elements 2015 report, Archinal et al. (2018), Celest. Mech. Dyn. Astr. 130:22,
  Tables 1 (Mars) and 2 (Moon), and Table 4/5 (radii). Only the constant and linear terms
  are kept (see :mod:`monostereo.planet.frames` for the simplification).
* GM: the planetary and lunar ephemerides DE440, Park et al. (2021), Astron. J. 161:105,
  Table 8 (km^3/s^2, converted to m^3/s^2 here). Mars is the Mars *system* GM (Phobos and
  Deimos add about 1.7e-8 of it).
* Earth ellipsoid: WGS 84, NIMA TR8350.2 (3rd ed., 2000): a = 6378137 m, 1/f = 298.257223563,
  omega = 7.292115e-5 rad/s. The Earth's mean radius is the IUGG R1 = (2a + b) / 3 (Moritz,
  "Geodetic Reference System 1980", J. Geodesy 74 (2000) 128).

Convention: all lengths in m, GM in m^3/s^2, rotation rates in rad/s (the rate of the IAU
prime-meridian angle W), pole right ascension/declination and W0 in degrees in the ICRF at
the epoch J2000.0 TDB (JD 2451545.0). Longitudes are positive east on every body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from monostereo.errors import InputError

__all__ = ["Body", "MOON", "MARS", "EARTH", "BODIES", "get_body", "SECONDS_PER_DAY"]

#: Seconds in a day of 86400 SI seconds (the "d" of the IAU rotation elements).
SECONDS_PER_DAY = 86400.0

_DEG_PER_DAY = math.pi / 180.0 / SECONDS_PER_DAY  # (deg/day) -> (rad/s)


@dataclass(frozen=True)
class Body:
    """A planetary body: reference radii, GM, rotation and its IAU geographic CRS.

    Parameters
    ----------
    name : str
        Name (``"Moon"``).
    equatorial_radius_m, polar_radius_m, mean_radius_m : float
        Reference ellipsoid semi-axes a, c and the mean radius (m).
    gm_m3_s2 : float
        Gravitational parameter GM (m^3/s^2).
    rotation_rate_rad_s : float
        Rate of the prime-meridian angle W (rad/s, positive = prograde/eastward rotation).
    pole_ra_deg, pole_dec_deg : float
        ICRF right ascension and declination of the north pole at J2000.0 (deg).
    w0_deg : float
        Prime-meridian angle W at J2000.0 TDB (deg).
    iau_geographic_crs : str
        The authority code of the body's geographic CRS for pyproj (``"IAU_2015:30100"``).
    source : str
        Citation of the constants.

    Convention: longitudes positive east; the ``"sphere"`` shape of this package uses
    :attr:`sphere_radius_m`, which equals the equatorial radius, exactly the sphere of the
    IAU 2015 "Sphere / Ocentric" CRSs in PROJ (e.g. Mars 3396190 m, Moon 1737400 m).

    >>> MOON.mean_radius_m
    1737400.0
    >>> round(MARS.flattening, 6)
    0.005886
    """

    name: str
    equatorial_radius_m: float
    polar_radius_m: float
    mean_radius_m: float
    gm_m3_s2: float
    rotation_rate_rad_s: float
    pole_ra_deg: float
    pole_dec_deg: float
    w0_deg: float
    iau_geographic_crs: str
    source: str

    def __post_init__(self):
        for key in ("equatorial_radius_m", "polar_radius_m", "mean_radius_m", "gm_m3_s2"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"Body {self.name!r}: {key} = {value!r} must be a finite positive number")
        if self.polar_radius_m > self.equatorial_radius_m:
            raise InputError(
                f"Body {self.name!r}: polar_radius_m = {self.polar_radius_m} > equatorial_radius_m = "
                f"{self.equatorial_radius_m}; only oblate (or spherical) reference ellipsoids are supported"
            )
        for key in ("rotation_rate_rad_s", "pole_ra_deg", "pole_dec_deg", "w0_deg"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise InputError(f"Body {self.name!r}: {key} = {value!r} must be a finite number")

    @property
    def flattening(self) -> float:
        """Flattening f = (a - c) / a (dimensionless)."""
        return (self.equatorial_radius_m - self.polar_radius_m) / self.equatorial_radius_m

    @property
    def eccentricity_squared(self) -> float:
        """First eccentricity squared e^2 = 1 - c^2 / a^2 of the reference ellipsoid."""
        return 1.0 - (self.polar_radius_m / self.equatorial_radius_m) ** 2

    @property
    def sphere_radius_m(self) -> float:
        """Radius (m) of the reference sphere (``shape="sphere"``): the equatorial radius."""
        return self.equatorial_radius_m

    @property
    def rotation_period_s(self) -> float:
        """Sidereal rotation period 2 pi / rate (s)."""
        return 2.0 * math.pi / abs(self.rotation_rate_rad_s)


#: The Moon. IAU 2015 (Archinal et al. 2018, Table 2; radius Table 5): a sphere of radius
#: 1737.4 km; pole alpha0 = 269.9949 deg, delta0 = 66.5392 deg, W = 38.3213 + 13.17635815 d
#: (the periodic terms E1..E13 and the T-rates are dropped: a few 0.01 deg). GM = 4902.800118
#: km^3/s^2 (DE440, Park et al. 2021, Table 8).
MOON = Body(
    name="Moon",
    equatorial_radius_m=1737.4e3,
    polar_radius_m=1737.4e3,
    mean_radius_m=1737.4e3,
    gm_m3_s2=4902.800118e9,
    rotation_rate_rad_s=13.17635815 * _DEG_PER_DAY,
    pole_ra_deg=269.9949,
    pole_dec_deg=66.5392,
    w0_deg=38.3213,
    iau_geographic_crs="IAU_2015:30100",
    source="IAU WGCCRE 2015 (Archinal et al. 2018, CMDA 130:22); GM from DE440 (Park et al. 2021)",
)

#: Mars. IAU 2015 (Archinal et al. 2018, Table 1, from Kuchynka et al. 2014; radii Table 4):
#: a = 3396.19 km, c = 3376.20 km (mean of the north and south polar radii), mean 3389.50 km;
#: pole alpha0 = 317.269202 deg, delta0 = 54.432516 deg, W = 176.049863 + 350.891982443297 d
#: (T-rates and periodic terms dropped). GM of the Mars system = 42828.375816 km^3/s^2
#: (DE440, Park et al. 2021, Table 8).
MARS = Body(
    name="Mars",
    equatorial_radius_m=3396.19e3,
    polar_radius_m=3376.20e3,
    mean_radius_m=3389.50e3,
    gm_m3_s2=42828.375816e9,
    rotation_rate_rad_s=350.891982443297 * _DEG_PER_DAY,
    pole_ra_deg=317.269202,
    pole_dec_deg=54.432516,
    w0_deg=176.049863,
    iau_geographic_crs="IAU_2015:49900",
    source="IAU WGCCRE 2015 (Archinal et al. 2018, CMDA 130:22); GM from DE440 (Park et al. 2021)",
)

_WGS84_A = 6378137.0
_WGS84_INV_F = 298.257223563
_WGS84_B = _WGS84_A * (1.0 - 1.0 / _WGS84_INV_F)

#: The Earth. Ellipsoid WGS 84 (NIMA TR8350.2): a = 6378137 m, 1/f = 298.257223563; mean
#: radius R1 = (2a + b)/3 = 6371008.77 m (IUGG); rotation rate 7.292115e-5 rad/s (WGS 84);
#: pole alpha0 = 0, delta0 = 90 deg and W0 = 190.147 deg (IAU 2015, Archinal et al. 2018;
#: precession -0.641 T, -0.557 T dropped). GM = 398600.435507 km^3/s^2 (DE440, Park et al.
#: 2021); the WGS 84 value 3.986004418e14 m^3/s^2 is :data:`WGS84_GM_M3_S2`.
EARTH = Body(
    name="Earth",
    equatorial_radius_m=_WGS84_A,
    polar_radius_m=_WGS84_B,
    mean_radius_m=(2.0 * _WGS84_A + _WGS84_B) / 3.0,
    gm_m3_s2=398600.435507e9,
    rotation_rate_rad_s=7.292115e-5,
    pole_ra_deg=0.0,
    pole_dec_deg=90.0,
    w0_deg=190.147,
    iau_geographic_crs="EPSG:4979",
    source="WGS 84 (NIMA TR8350.2) ellipsoid and rate; IAU WGCCRE 2015 W0; GM from DE440 (Park et al. 2021)",
)

#: WGS 84 geocentric gravitational constant (m^3/s^2), NIMA TR8350.2.
WGS84_GM_M3_S2 = 3.986004418e14

#: The built-in bodies by lower-case name.
BODIES: dict[str, Body] = {b.name.lower(): b for b in (MOON, MARS, EARTH)}


def get_body(name) -> Body:
    """The built-in body called ``name`` (case-insensitive), or ``name`` itself if a Body.

    >>> get_body("mars").name
    'Mars'
    """
    if isinstance(name, Body):
        return name
    key = str(name).strip().lower()
    if key not in BODIES:
        raise InputError(
            f"unknown body {name!r}: choose one of {', '.join(sorted(b.name for b in BODIES.values()))} "
            "or build a monostereo.planet.Body with your own constants"
        )
    return BODIES[key]
