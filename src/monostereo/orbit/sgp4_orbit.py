"""Earth orbits from a two-line element set (TLE) by SGP4, in TEME and in the Earth-fixed frame.

SGP4 is the ``sgp4`` package (Rhodes), a wrapper of Vallado's C++ SGP4 (Vallado, Crawford,
Hujsak & Kelso 2006, "Revisiting Spacetrack Report #3", AIAA 2006-6753), with the WGS 72
constants SGP4 was fitted with.

Convention:
    * SGP4 gives TEME (true equator, mean equinox of date) states in km, km/s; this module
      returns m, m/s.
    * Earth-fixed here is the pseudo-Earth-fixed frame (PEF) of Vallado et al. (2006),
      Appendix C: ``r_fixed = Rz(-theta_GMST) r_teme`` as a frame rotation, i.e. the active
      rotation ``R_fixed_from_teme = Rz(theta_GMST).T``, and
      ``v_fixed = R_fixed_from_teme v_teme - omega_E x r_fixed``.
      theta_GMST is IAU-82 GMST (Vallado 2013, eq. 3-47, the ``sgp4.propagation.gstime``
      formula). Polar motion (<= ~15 m at the surface) is neglected, and UT1 is taken equal
      to UTC (|UT1 - UTC| < 0.9 s: up to ~0.4 km of along-longitude error at LEO) — state
      both when a product must be better than that.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field

import numpy as np

from monostereo.errors import DataError, InputError
from monostereo.geometry.rotation import rz

__all__ = [
    "OMEGA_EARTH_GMST_RAD_S",
    "gmst_rad",
    "R_fixed_from_teme",
    "Sgp4Orbit",
    "sgp4_ecef",
    "sgp4_teme",
    "seconds_since_j2000",
]

#: Earth rotation rate (rad/s) used with GMST in TEME -> PEF (Vallado et al. 2006, App. C,
#: ``teme2ecef``: 7.29211514670698e-5 rad/s, LOD = 0).
OMEGA_EARTH_GMST_RAD_S = 7.29211514670698e-05

_MINUTES_PER_DAY = 1440.0
_J2000_JD = 2451545.0


def gmst_rad(jd_ut1, fraction=0.0) -> np.ndarray:
    """Greenwich mean sidereal time (rad, in [0, 2 pi)) by the IAU-82 formula.

    ``GMST = 67310.54841 s + (876600 h + 8640184.812866 s) T + 0.093104 s T^2 - 6.2e-6 s T^3``,
    T = (JD_UT1 - 2451545.0) / 36525 (Vallado 2013, eq. 3-47; ``sgp4.propagation.gstime``).

    Parameters
    ----------
    jd_ut1, fraction : array_like
        Julian date (UT1) as whole part and fraction (their sum is the date; split for
        precision).

    Vallado (2013), Example 3-5: 1992 August 20, 12:14 UT1 gives GMST = 152.578787810 deg:

    >>> round(float(np.degrees(gmst_rad(2448854.5, (12 + 14 / 60) / 24))), 6)
    152.578788
    """
    jd = np.asarray(jd_ut1, dtype=float)
    fr = np.asarray(fraction, dtype=float)
    if not (np.all(np.isfinite(jd)) and np.all(np.isfinite(fr))):
        raise InputError(f"Julian date {jd_ut1!r} + {fraction!r} is not finite")
    tut1 = ((jd - _J2000_JD) + fr) / 36525.0
    sec = -6.2e-6 * tut1**3 + 0.093104 * tut1**2 + (876600.0 * 3600 + 8640184.812866) * tut1 + 67310.54841
    return np.mod(np.radians(sec / 240.0), 2 * np.pi)


def R_fixed_from_teme(jd_ut1, fraction=0.0) -> np.ndarray:
    """Rotation (..., 3, 3) TEME -> pseudo-Earth-fixed at the given UT1 Julian date(s).

    Convention: active, ``r_fixed = R @ r_teme``; ``R = Rz(GMST).T`` (a frame rotation of
    +GMST about the common Z axis); polar motion neglected.
    """
    return np.swapaxes(rz(gmst_rad(jd_ut1, fraction)), -1, -2)


#: Leap seconds inserted after 2000-01-01 (the last day of each month named), IERS Bulletin C.
_LEAP_SECONDS_SINCE_2000 = ((2005, 12), (2008, 12), (2012, 6), (2015, 6), (2016, 12))

#: J2000.0 (2000-01-01 12:00:00 TT) in UTC: TT - UTC was 64.184 s then.
_J2000_UTC = _dt.datetime(2000, 1, 1, 11, 58, 55, 816000, tzinfo=_dt.timezone.utc)


def seconds_since_j2000(utc: _dt.datetime) -> float:
    """Seconds since J2000.0 (TT, = TDB within 2 ms) of a timezone-aware UTC datetime.

    Counts the leap seconds since 2000 (:data:`_LEAP_SECONDS_SINCE_2000`, complete up to at
    least 2026; IERS Bulletin C); valid from 2000-01-01.

    >>> seconds_since_j2000(_dt.datetime(2000, 1, 1, 12, tzinfo=_dt.timezone.utc))
    64.184
    >>> seconds_since_j2000(_dt.datetime(2017, 1, 1, tzinfo=_dt.timezone.utc)) - (6209.5 * 86400 + 64.184)
    5.0
    """
    if not isinstance(utc, _dt.datetime) or utc.tzinfo is None:
        raise InputError(f"time {utc!r}: give a timezone-aware UTC datetime (e.g. 2026-12-14T20:00:00Z)")
    if utc < _J2000_UTC - _dt.timedelta(hours=12):
        raise InputError(f"time {utc.isoformat()} is before 2000: the leap-second table starts in 2000")
    leaps = sum(1 for y, m in _LEAP_SECONDS_SINCE_2000
                if utc >= _dt.datetime(y + (m == 12), m % 12 + 1, 1, tzinfo=_dt.timezone.utc))
    return round((utc - _J2000_UTC).total_seconds() + leaps, 6)


def _clean_line(line: str, number: str) -> str:
    if not isinstance(line, str):
        raise InputError(f"TLE line {number} = {line!r}: expected a string")
    s = line.rstrip("\r\n")
    if not s.startswith(number + " ") or len(s.rstrip()) < 69:
        raise InputError(
            f"TLE line {number} = {line!r}: expected 69 columns starting with '{number} ' "
            "(copy both lines of the element set exactly)"
        )
    return s


@dataclass(frozen=True)
class Sgp4Orbit:
    """An SGP4 orbit from a TLE (WGS 72 constants, as SGP4 requires).

    Parameters
    ----------
    line1, line2 : str
        The two lines of the element set (columns beyond 69 are ignored).

    Convention: times are minutes since the TLE epoch (float or array) or timezone-aware
    :class:`datetime.datetime` in UTC; see the module docstring for the frames.

    >>> tle = Sgp4Orbit(
    ...     "1 00005U 58002B   00179.78495062  .00000023  00000-0  28098-4 0  4753",
    ...     "2 00005  34.2682 348.7242 1859667 331.7664  19.3264 10.82419157413667")
    >>> r, v = tle.teme(0.0)
    >>> (r / 1000).round(5).tolist()
    [7022.46529, -1400.08297, 0.03995]
    """

    line1: str
    line2: str
    _sat: object = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        from sgp4.api import WGS72, Satrec

        l1 = _clean_line(self.line1, "1")
        l2 = _clean_line(self.line2, "2")
        try:
            sat = Satrec.twoline2rv(l1, l2, WGS72)
        except (ValueError, RuntimeError) as exc:
            raise InputError(f"TLE could not be parsed ({exc}): check both lines column by column") from exc
        if sat.error:
            from sgp4.api import SGP4_ERRORS

            raise DataError(f"SGP4 rejected the TLE of satellite {sat.satnum}: {SGP4_ERRORS.get(sat.error, sat.error)}")
        object.__setattr__(self, "_sat", sat)

    @property
    def satnum(self) -> int:
        """The NORAD catalogue number."""
        return int(self._sat.satnum)

    @property
    def epoch_jd(self) -> tuple[float, float]:
        """The TLE epoch as a UTC Julian date (whole, fraction)."""
        return float(self._sat.jdsatepoch), float(self._sat.jdsatepochF)

    @property
    def epoch_utc(self) -> _dt.datetime:
        """The TLE epoch as a timezone-aware UTC datetime (to the microsecond)."""
        jd0, fr0 = self.epoch_jd
        return _dt.datetime(2000, 1, 1, 12, tzinfo=_dt.timezone.utc) + _dt.timedelta(days=(jd0 - _J2000_JD) + fr0)

    def _julian(self, t) -> tuple[np.ndarray, np.ndarray]:
        jd0, fr0 = self.epoch_jd
        if isinstance(t, _dt.datetime) or (
            isinstance(t, (list, tuple, np.ndarray)) and len(t) and isinstance(np.asarray(t, dtype=object).ravel()[0], _dt.datetime)
        ):
            arr = np.asarray(t, dtype=object)
            minutes = np.empty(arr.shape, dtype=float)
            epoch = _dt.datetime(2000, 1, 1, 12, tzinfo=_dt.timezone.utc) + _dt.timedelta(days=(jd0 - _J2000_JD) + fr0)
            for idx, value in np.ndenumerate(arr):
                if not isinstance(value, _dt.datetime) or value.tzinfo is None:
                    raise InputError(
                        f"time {value!r}: give timezone-aware UTC datetimes (tzinfo=datetime.timezone.utc) "
                        "or minutes since the TLE epoch"
                    )
                minutes[idx] = (value - epoch).total_seconds() / 60.0
        else:
            minutes = np.asarray(t, dtype=float)
            if not np.all(np.isfinite(minutes)):
                raise InputError(f"time {t!r}: minutes since the TLE epoch must be finite")
        whole, frac = np.divmod(minutes / _MINUTES_PER_DAY, 1.0)
        return jd0 + whole, fr0 + frac

    def _propagate(self, t):
        jd, fr = self._julian(t)
        shape = jd.shape
        err, r, v = self._sat.sgp4_array(np.ascontiguousarray(jd.reshape(-1)), np.ascontiguousarray(fr.reshape(-1)))
        if np.any(err):
            from sgp4.api import SGP4_ERRORS

            k = int(np.flatnonzero(err)[0])
            minutes = ((jd.reshape(-1)[k] - self._sat.jdsatepoch) + (fr.reshape(-1)[k] - self._sat.jdsatepochF)) * _MINUTES_PER_DAY
            raise DataError(
                f"SGP4 failed for satellite {self.satnum} at {minutes:.3f} min from epoch: "
                f"{SGP4_ERRORS.get(int(err[k]), int(err[k]))}; use times closer to the TLE epoch"
            )
        return jd, fr, r.reshape(shape + (3,)) * 1e3, v.reshape(shape + (3,)) * 1e3

    def teme(self, t) -> tuple[np.ndarray, np.ndarray]:
        """TEME position (m) and velocity (m/s), shape ``t.shape + (3,)``.

        Convention: TEME of date, Earth-centred; no frame rotation applied.
        """
        _, _, r, v = self._propagate(t)
        return r, v

    def fixed(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Earth-fixed (PEF) position (m) and velocity (m/s), shape ``t.shape + (3,)``.

        Convention: ``r_f = R_fixed_from_teme r``, ``v_f = R_fixed_from_teme v - w x r_f``,
        w = (0, 0, 7.29211514670698e-5) rad/s; UT1 = UTC; polar motion neglected.
        """
        jd, fr, r, v = self._propagate(t)
        R = R_fixed_from_teme(jd, fr)
        rf = np.einsum("...ij,...j->...i", R, r)
        vf = np.einsum("...ij,...j->...i", R, v) - np.cross([0.0, 0.0, OMEGA_EARTH_GMST_RAD_S], rf)
        return rf, vf


def sgp4_teme(tle_line1: str, tle_line2: str, t) -> tuple[np.ndarray, np.ndarray]:
    """TEME position (m) and velocity (m/s) by SGP4 at ``t`` (minutes since epoch or UTC datetimes)."""
    return Sgp4Orbit(tle_line1, tle_line2).teme(t)


def sgp4_ecef(tle_line1: str, tle_line2: str, t) -> tuple[np.ndarray, np.ndarray]:
    """Earth-fixed position (m) and velocity (m/s) by SGP4 at ``t``.

    Parameters
    ----------
    tle_line1, tle_line2 : str
        The element set.
    t : float, array_like or datetime
        Minutes since the TLE epoch, or timezone-aware UTC datetime(s).

    Convention: Earth-fixed = PEF by IAU-82 GMST (see the module docstring).
    """
    return Sgp4Orbit(tle_line1, tle_line2).fixed(t)
