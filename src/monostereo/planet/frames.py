"""Body-fixed frames: geodetic <-> Cartesian, body-fixed <-> inertial, the local tangent frame.

Convention (binding for the project):
    * Body-fixed frame ("fixed", "ECEF" on the Earth): origin at the body's centre of mass,
      +Z along the north rotation pole, +X through the prime meridian (longitude 0), +Y
      completing a right-handed frame (longitude +90 deg east). Metres.
    * Latitude/longitude in radians, longitude positive east, height h in metres above the
      reference surface.
    * ``shape="sphere"``: the sphere of radius ``body.sphere_radius_m`` (the equatorial
      radius); latitude is planetocentric (= planetographic on a sphere), h is along the
      radius.
    * ``shape="ellipsoid"``: the oblate spheroid (a = equatorial, c = polar radius);
      latitude is planetoGRAPHIC (geodetic: the angle of the surface normal with the equator,
      as WGS 84 latitude on the Earth), h is along the normal. Convert to planetocentric
      latitude with :func:`planetocentric_latitude`.
    * Inertial frame: the ICRF (J2000 equator and equinox) axes, origin at the body centre.
    * ``LocalTangentFrame`` (the product frame): origin at (lat, lon, h) on the chosen
      reference surface, x east, y north, z up (the surface normal), metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.rotation import rx, rz
from monostereo.planet.bodies import Body, get_body
from monostereo.units import DEGREE

__all__ = [
    "SHAPES",
    "ecef_from_lla",
    "lla_from_ecef",
    "planetocentric_latitude",
    "planetographic_latitude",
    "R_inertial_from_fixed",
    "angular_velocity_fixed",
    "LocalTangentFrame",
    "R_fixed_from_enu",
]

#: The reference-surface shapes understood by every function of this module.
SHAPES = ("sphere", "ellipsoid")

#: Convergence of the iterated latitude of :func:`lla_from_ecef` (rad): 1e-14 rad is 0.1 nm
#: on the Earth's surface; the iteration normally converges in 2-3 steps.
_LAT_TOLERANCE = 1e-14
_LAT_MAX_ITERATIONS = 20


def _shape(shape: str) -> str:
    if shape not in SHAPES:
        raise InputError(f"shape = {shape!r}: choose 'sphere' or 'ellipsoid'")
    return shape


def _finite(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} = {value!r} contains NaN or inf: give finite numbers")
    return a


def _semi_axes(body: Body, shape: str) -> tuple[float, float]:
    if _shape(shape) == "sphere":
        return body.sphere_radius_m, body.sphere_radius_m
    return body.equatorial_radius_m, body.polar_radius_m


def ecef_from_lla(lat, lon, h, body, *, shape: str = "ellipsoid") -> np.ndarray:
    """Body-fixed Cartesian coordinates (..., 3) in m of latitude, longitude, height.

    Parameters
    ----------
    lat, lon : array_like
        Latitude and east longitude (rad); planetographic on the ellipsoid, planetocentric
        on the sphere. Broadcast together with ``h``.
    h : array_like
        Height above the reference surface (m), along its normal.
    body : Body or str
    shape : {"ellipsoid", "sphere"}

    Convention: fixed frame +Z north pole, +X prime meridian; see the module docstring.

    WGS 84 check (NIMA TR8350.2 ellipsoid; the pole lies at the semi-minor axis):

    >>> from monostereo.planet.bodies import EARTH
    >>> ecef_from_lla(np.pi / 2, 0.0, 0.0, EARTH).round(6).tolist()
    [0.0, 0.0, 6356752.314245]
    """
    body = get_body(body)
    lat, lon, h = np.broadcast_arrays(_finite("lat", lat), _finite("lon", lon), _finite("h", h))
    if np.any(np.abs(lat) > np.pi / 2 + 1e-12):
        raise InputError(
            f"latitude {float(lat[np.abs(lat) > np.pi / 2 + 1e-12].ravel()[0])!r} rad is outside [-pi/2, pi/2]: "
            "latitudes are in radians (multiply degrees by monostereo.units.DEGREE)"
        )
    a, c = _semi_axes(body, shape)
    e2 = 1.0 - (c / a) ** 2
    s, co = np.sin(lat), np.cos(lat)
    n = a / np.sqrt(1.0 - e2 * s * s)  # prime-vertical radius of curvature (m)
    x = (n + h) * co * np.cos(lon)
    y = (n + h) * co * np.sin(lon)
    z = (n * (1.0 - e2) + h) * s
    return np.stack([x, y, z], axis=-1)


def lla_from_ecef(xyz, body, *, shape: str = "ellipsoid") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude, east longitude (rad) and height (m) of body-fixed points (..., 3).

    On the ellipsoid the planetographic latitude is found by Bowring's (1976) iteration
    ("Transformation from spatial to geographical coordinates", Survey Review 23:323),
    repeated until the latitude changes by less than 1e-14 rad (below 0.1 nm; 2-3 steps),
    and the height by ``h = p cos(lat) + z sin(lat) - a sqrt(1 - e^2 sin^2 lat)``, which is
    accurate at every latitude. Points within ~1 km of the centre are outside the method's
    domain (they have several geodetic solutions); they are still returned, without a
    guarantee. On the sphere the latitude is planetocentric and ``h = |r| - R``.

    Convention: inverse of :func:`ecef_from_lla`; longitude in (-pi, pi], 0 on the polar
    axis.

    >>> from monostereo.planet.bodies import EARTH
    >>> lat, lon, h = lla_from_ecef([0.0, 6378137.0 + 100.0, 0.0], EARTH)
    >>> float(lat), round(float(lon), 12), round(float(h), 9)
    (0.0, 1.570796326795, 100.0)
    """
    body = get_body(body)
    xyz = _finite("xyz", xyz)
    if xyz.shape[-1:] != (3,):
        raise InputError(f"body-fixed points have shape {xyz.shape}: expected (..., 3) in metres")
    a, c = _semi_axes(body, shape)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    if a == c:
        lat = np.arctan2(z, p)
        h = np.sqrt(p * p + z * z) - a
        return lat, lon, h
    e2 = 1.0 - (c / a) ** 2
    ep2 = (a / c) ** 2 - 1.0
    beta = np.arctan2(a * z, c * p)  # parametric (reduced) latitude, first guess
    lat = np.arctan2(z, p)
    for _ in range(_LAT_MAX_ITERATIONS):
        sb, cb = np.sin(beta), np.cos(beta)
        new = np.arctan2(z + ep2 * c * sb**3, p - e2 * a * cb**3)
        done = np.all(np.abs(new - lat) < _LAT_TOLERANCE)
        lat = new
        beta = np.arctan2(c * np.sin(lat), a * np.cos(lat))
        if done:
            break
    # On the polar axis (and deep inside the body, outside the method's domain) keep the
    # latitude in [-pi/2, pi/2].
    lat = np.where(p == 0.0, np.where(z < 0, -np.pi / 2, np.pi / 2), np.clip(lat, -np.pi / 2, np.pi / 2))
    s = np.sin(lat)
    h = p * np.cos(lat) + z * s - a * np.sqrt(1.0 - e2 * s * s)
    return lat, lon, h


def planetocentric_latitude(lat_graphic, body, *, shape: str = "ellipsoid") -> np.ndarray:
    """Planetocentric latitude (rad) of a point ON the reference surface from its planetographic one.

    ``tan(lat_c) = (c/a)^2 tan(lat_g)``; identical on a sphere. (Above the surface the
    planetocentric latitude of the point depends on h: use :func:`lla_from_ecef` with
    ``shape="sphere"`` on its Cartesian coordinates.)

    Convention: latitudes in rad; c/a from ``body`` and ``shape``.
    """
    body = get_body(body)
    a, c = _semi_axes(body, shape)
    lat = _finite("lat_graphic", lat_graphic)
    return np.arctan2((c / a) ** 2 * np.sin(lat), np.cos(lat))


def planetographic_latitude(lat_centric, body, *, shape: str = "ellipsoid") -> np.ndarray:
    """Planetographic latitude (rad) of a surface point from its planetocentric latitude.

    Inverse of :func:`planetocentric_latitude`. Convention: latitudes in rad.
    """
    body = get_body(body)
    a, c = _semi_axes(body, shape)
    lat = _finite("lat_centric", lat_centric)
    return np.arctan2(np.sin(lat), (c / a) ** 2 * np.cos(lat))


def R_inertial_from_fixed(t, body) -> np.ndarray:
    """Rotation (..., 3, 3) from the body-fixed frame to the inertial (ICRF) frame at time t.

    ``R_inertial_from_fixed = Rz(90 deg + alpha0) Rx(90 deg - delta0) Rz(W(t))`` with
    ``W(t) = W0 + rate * t`` (active rotations), the IAU rotational elements of ``body``.

    Parameters
    ----------
    t : array_like
        Time (s) since J2000.0 TDB (JD 2451545.0 TDB).
    body : Body or str

    Convention: active rotation, ``v_inertial = R @ v_fixed``. Simplification (documented):
    the pole is held fixed at its J2000 direction and W is linear in time (the IAU T-rates
    and periodic terms are dropped) — the relative motion of the paper needs only the
    uniform rotation about the pole. This is the IAU model of Archinal et al. (2018), not a
    precise Earth orientation: on the Earth it ignores precession/nutation, UT1 and polar
    motion (use :func:`monostereo.orbit.sgp4_orbit.R_fixed_from_teme` for SGP4 states).

    >>> from monostereo.planet.bodies import MARS
    >>> R = R_inertial_from_fixed(0.0, MARS)
    >>> ra, dec = np.radians([317.269202, 54.432516])
    >>> np.allclose(R[:, 2], [np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)])
    True
    """
    body = get_body(body)
    t = _finite("t", t)
    w = body.w0_deg * DEGREE + body.rotation_rate_rad_s * t
    orient = rz((90.0 + body.pole_ra_deg) * DEGREE) @ rx((90.0 - body.pole_dec_deg) * DEGREE)
    return orient @ rz(w)


def angular_velocity_fixed(body) -> np.ndarray:
    """The body's angular velocity (3,) in rad/s, in body-fixed coordinates: ``rate * +Z``.

    Convention: fixed frame; constant under the uniform-rotation model of
    :func:`R_inertial_from_fixed`.
    """
    body = get_body(body)
    return np.array([0.0, 0.0, body.rotation_rate_rad_s])


def R_fixed_from_enu(lat, lon) -> np.ndarray:
    """Rotation (..., 3, 3) whose columns are east, north, up at (lat, lon) in the fixed frame.

    Up is the normal whose latitude is ``lat`` (planetographic on the ellipsoid,
    planetocentric on the sphere — the same formula).

    Convention: active, ``v_fixed = R @ v_enu``; x east, y north, z up.
    """
    lat, lon = np.broadcast_arrays(_finite("lat", lat), _finite("lon", lon))
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    zero = np.zeros_like(lat)
    east = np.stack([-so, co, zero], axis=-1)
    north = np.stack([-sl * co, -sl * so, cl], axis=-1)
    up = np.stack([cl * co, cl * so, sl], axis=-1)
    return np.stack([east, north, up], axis=-1)


@dataclass(frozen=True)
class LocalTangentFrame:
    """THE PRODUCT FRAME: a local east-north-up frame tangent to the body's reference surface.

    Parameters
    ----------
    body : Body or str
    lat, lon : float
        Latitude and east longitude of the origin (rad); planetographic on the ellipsoid,
        planetocentric on the sphere.
    h : float
        Height of the origin above the reference surface (m).
    shape : {"sphere", "ellipsoid"}
        The reference surface (default: sphere of radius ``body.sphere_radius_m``).

    Convention: origin at (lat, lon, h); x east, y north, z up (the surface normal at the
    origin), metres; ``xyz_local = R_fixed_from_local.T (xyz_fixed - origin_fixed)``.

    >>> from monostereo.planet.bodies import MOON
    >>> f = LocalTangentFrame(MOON, 0.0, 0.0)
    >>> f.origin_fixed.tolist()
    [1737400.0, 0.0, 0.0]
    >>> f.local_from_fixed([1737400.0 + 5.0, 10.0, 20.0]).round(9).tolist()
    [10.0, 20.0, 5.0]
    """

    body: Body
    lat: float
    lon: float
    h: float = 0.0
    shape: str = "sphere"
    _R: np.ndarray = field(init=False, repr=False, compare=False)
    _origin: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "body", get_body(self.body))
        _shape(self.shape)
        for key in ("lat", "lon", "h"):
            value = getattr(self, key)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise InputError(f"LocalTangentFrame {key} = {value!r}: expected one finite number") from None
            if not np.isfinite(value):
                raise InputError(f"LocalTangentFrame {key} = {value!r}: expected one finite number")
            object.__setattr__(self, key, value)
        if abs(self.lat) > np.pi / 2:
            raise InputError(
                f"LocalTangentFrame lat = {self.lat!r} rad is outside [-pi/2, pi/2]: give radians"
            )
        R = R_fixed_from_enu(self.lat, self.lon)
        R.setflags(write=False)
        origin = ecef_from_lla(self.lat, self.lon, self.h, self.body, shape=self.shape)
        origin.setflags(write=False)
        object.__setattr__(self, "_R", R)
        object.__setattr__(self, "_origin", origin)

    @property
    def R_fixed_from_local(self) -> np.ndarray:
        """(3, 3) rotation, columns = east, north, up in the body-fixed frame (read-only)."""
        return self._R

    @property
    def origin_fixed(self) -> np.ndarray:
        """(3,) the origin in the body-fixed frame (m, read-only)."""
        return self._origin

    def local_from_fixed(self, xyz) -> np.ndarray:
        """Body-fixed points (..., 3) in m -> local east-north-up coordinates (m)."""
        xyz = _finite("xyz", xyz)
        if xyz.shape[-1:] != (3,):
            raise InputError(f"points have shape {xyz.shape}: expected (..., 3) in metres")
        return (xyz - self._origin) @ self._R

    def fixed_from_local(self, xyz) -> np.ndarray:
        """Local east-north-up points (..., 3) in m -> body-fixed coordinates (m)."""
        xyz = _finite("xyz", xyz)
        if xyz.shape[-1:] != (3,):
            raise InputError(f"points have shape {xyz.shape}: expected (..., 3) in metres")
        return xyz @ self._R.T + self._origin

    def lla_from_local(self, xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local points (..., 3) -> (lat, lon, h) on this frame's reference surface (rad, m)."""
        return lla_from_ecef(self.fixed_from_local(xyz), self.body, shape=self.shape)

    def local_from_lla(self, lat, lon, h) -> np.ndarray:
        """(lat, lon, h) on this frame's reference surface (rad, m) -> local points (..., 3)."""
        return self.local_from_fixed(ecef_from_lla(lat, lon, h, self.body, shape=self.shape))
