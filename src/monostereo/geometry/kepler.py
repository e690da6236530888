"""Two-body (Keplerian) motion: universal-variable propagation and orbital elements. SI units.

Convention: positions (m) and velocities (m/s) in any inertial frame centred on the
attracting body; GM ``mu`` in m^3/s^2; angles in rad. Elements are classical:
semi-major axis a (m; negative for a hyperbola, ``inf`` for a parabola), eccentricity e,
inclination i, right ascension of the ascending node raan, argument of periapsis argp, true
anomaly nu, measured in the reference plane (x, y) of the input frame.

References: Vallado, *Fundamentals of Astrodynamics and Applications*, 4th ed. (2013),
Algorithm 8 (KEPLER), Algorithms 9 (RV2COE) and 10 (COE2RV); Curtis, *Orbital Mechanics for
Engineering Students*, 3rd ed. (2014), Algorithm 3.4 and §3.7 (universal variables);
Conway (1986), "An improved algorithm due to Laguerre for the solution of Kepler's
equation", Celest. Mech. 39:199 (the iteration used here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monostereo.errors import ConvergenceError, DegenerateGeometryError, InputError
from monostereo.geometry.checks import check_gm, check_vectors3

__all__ = [
    "stumpff_c",
    "stumpff_s",
    "propagate_kepler",
    "state_from_elements",
    "elements_from_state",
    "KeplerElements",
    "orbital_period",
]

#: Universal-anomaly iteration stops when the time residual is below this fraction of
#: |dt| + r0/v0 (dimensionless); about 1 ns over a 90-minute orbit.
_KEPLER_RTOL = 1e-15
_KEPLER_MAX_ITER = 60
#: Below this |z| the Stumpff functions use their Taylor series (cancellation otherwise).
_STUMPFF_SERIES = 0.1
#: Orbits with |1 - e| below this are treated as parabolic by :func:`elements_from_state`.
PARABOLIC_TOLERANCE = 1e-10
#: Eccentricity / inclination below this is treated as circular / equatorial (rad or -).
CIRCULAR_TOLERANCE = 1e-11






def _stumpff(z, series, positive, negative) -> np.ndarray:
    """A Stumpff function of z by three branches: ``series(z)`` for |z| < _STUMPFF_SERIES,
    ``positive(sqrt z, z)`` above, ``negative(sqrt -z, z)`` below (cancellation otherwise)."""
    z = np.asarray(z, dtype=float)
    out = np.empty_like(z)
    small = np.abs(z) < _STUMPFF_SERIES
    pos = (z >= _STUMPFF_SERIES)
    neg = (z <= -_STUMPFF_SERIES)
    out[small] = series(z[small])
    out[pos] = positive(np.sqrt(z[pos]), z[pos])
    out[neg] = negative(np.sqrt(-z[neg]), z[neg])
    return out


def stumpff_c(z) -> np.ndarray:
    """Stumpff function C(z) = (1 - cos sqrt z) / z (analytic for every real z).

    >>> float(stumpff_c(0.0))
    0.5
    """
    return _stumpff(
        z,
        # Taylor series: sum (-z)^k / (2k+2)!
        lambda zs: 1 / 2 - zs / 24 + zs**2 / 720 - zs**3 / 40320 + zs**4 / 3628800 - zs**5 / 479001600 + zs**6 / 87178291200,
        lambda sp, zp: (1 - np.cos(sp)) / zp,
        lambda sn, zn: (np.cosh(sn) - 1) / -zn,
    )


def stumpff_s(z) -> np.ndarray:
    """Stumpff function S(z) = (sqrt z - sin sqrt z) / sqrt(z)^3 (analytic for every real z).

    >>> round(float(stumpff_s(0.0)), 15)
    0.166666666666667
    """
    return _stumpff(
        z,
        # Taylor series: sum (-z)^k / (2k+3)!
        lambda zs: 1 / 6 - zs / 120 + zs**2 / 5040 - zs**3 / 362880 + zs**4 / 39916800 - zs**5 / 6227020800 + zs**6 / 1307674368000,
        lambda sp, zp: (sp - np.sin(sp)) / sp**3,
        lambda sn, zn: (np.sinh(sn) - sn) / sn**3,
    )


def orbital_period(a, mu) -> np.ndarray:
    """Period 2 pi sqrt(a^3 / mu) (s) of an ellipse of semi-major axis a (m)."""
    a = np.asarray(a, dtype=float)
    if np.any(~(a > 0)):
        raise InputError(f"semi-major axis {a!r} m: a period exists only for an ellipse (a > 0)")
    return 2 * np.pi * np.sqrt(a**3 / check_gm(mu))


def propagate_kepler(r0, v0, dt, mu) -> tuple[np.ndarray, np.ndarray]:
    """Two-body state after ``dt`` from ``(r0, v0)`` by universal variables.

    Works for ellipses, parabolas and hyperbolas, forwards and backwards in time.

    Parameters
    ----------
    r0, v0 : (3,) array_like
        Initial position (m) and velocity (m/s), inertial, centred on the attracting body.
    dt : float or array_like
        Time(s) since the initial state (s); any shape.
    mu : float
        GM of the attracting body (m^3/s^2).

    Returns
    -------
    r, v : ndarray, shape ``dt.shape + (3,)``
        Position (m) and velocity (m/s).

    Convention: inertial frame; the universal anomaly chi (m^0.5) is solved by the
    Laguerre-Conway iteration of the universal Kepler equation
    ``sqrt(mu) dt = r0.v0/sqrt(mu) chi^2 C + (1 - alpha r0) chi^3 S + r0 chi``
    (Curtis 2014, eq. 3.49; alpha = 1/a), then the Lagrange f, g coefficients. Elliptic
    ``dt`` are first reduced modulo the period.

    Vallado (2013), Example 2-4:

    >>> r, v = propagate_kepler([1131340.0, -2282343.0, 6672423.0],
    ...                         [-5643.05, 4303.33, 2428.79], 40 * 60.0, 3.986004418e14)
    >>> (r / 1000).round(3).tolist()
    [-4219.753, 4363.029, -3958.767]
    """
    r0 = check_vectors3("r0", r0)
    v0 = check_vectors3("v0", v0)
    if r0.shape != (3,) or v0.shape != (3,):
        raise InputError(f"r0 {r0.shape} and v0 {v0.shape} must each be one 3-vector; dt may be an array")
    mu = check_gm(mu)
    dt_in = np.asarray(dt, dtype=float)
    if not np.all(np.isfinite(dt_in)):
        raise InputError(f"dt = {dt!r} contains NaN or inf: give finite times in seconds")
    r0n = float(np.linalg.norm(r0))
    if r0n <= 0:
        raise DegenerateGeometryError("r0 = (0, 0, 0): the initial position is at the attracting centre")
    v0sq = float(v0 @ v0)
    sqmu = np.sqrt(mu)
    alpha = 2.0 / r0n - v0sq / mu  # 1/a (1/m)
    sigma0 = float(r0 @ v0) / sqmu  # r0 vr0 / sqrt(mu) (m^0.5)

    dt = dt_in.reshape(-1).copy()
    if alpha * r0n > 1e-12:  # ellipse: reduce modulo the period
        period = 2 * np.pi / (sqmu * alpha**1.5)
        dt = dt - period * np.round(dt / period)

    # Initial guesses (Vallado 2013, Algorithm 8).
    if alpha * r0n > 1e-12:
        chi = sqmu * dt * alpha
    elif alpha * r0n < -1e-12:
        a = 1.0 / alpha
        sgn = np.where(dt >= 0, 1.0, -1.0)
        arg = -2.0 * mu * alpha * dt / (float(r0 @ v0) + sgn * np.sqrt(-mu * a) * (1.0 - r0n * alpha))
        # Vallado's guess is for long arcs (arg > e); short arcs start from chi = sqrt(mu) dt / r0.
        long_arc = arg > np.e
        chi = np.where(long_arc, sgn * np.sqrt(-a) * np.log(np.where(long_arc, arg, np.e)), sqmu * dt / r0n)
    else:
        chi = sqmu * dt / r0n

    scale = np.abs(sqmu * dt) + r0n * np.sqrt(r0n)  # m^1.5-ish: residual scale of F
    n = 5.0
    converged = np.zeros(dt.shape, dtype=bool)
    for _ in range(_KEPLER_MAX_ITER):
        z = alpha * chi * chi
        c, s = stumpff_c(z), stumpff_s(z)
        terms = (sigma0 * chi * chi * c, (1 - alpha * r0n) * chi**3 * s, r0n * chi)
        F = terms[0] + terms[1] + terms[2] - sqmu * dt
        dF = chi * chi * c + sigma0 * chi * (1 - z * s) + r0n * (1 - z * c)  # = r (m)
        d2F = sigma0 * (1 - z * c) + (1 - alpha * r0n) * chi * (1 - z * s)
        # F is a sum of terms much larger than sqrt(mu) dt on long hyperbolic arcs: its
        # rounding floor scales with the largest term, not with the time alone.
        floor = 16 * np.finfo(float).eps * (np.abs(terms[0]) + np.abs(terms[1]) + np.abs(terms[2]))
        converged = np.abs(F) <= _KEPLER_RTOL * scale + floor
        if np.all(converged):
            break
        disc = np.sqrt(np.abs((n - 1) ** 2 * dF * dF - n * (n - 1) * F * d2F))
        denom = dF + np.where(dF >= 0, 1.0, -1.0) * disc
        step = np.where(converged, 0.0, n * F / denom)
        chi = chi - step
        if np.all(np.abs(step) <= 1e-15 * np.maximum(np.abs(chi), 1.0)):
            z = alpha * chi * chi
            c, s = stumpff_c(z), stumpff_s(z)
            F = sigma0 * chi * chi * c + (1 - alpha * r0n) * chi**3 * s + r0n * chi - sqmu * dt
            converged = np.abs(F) <= 1e-12 * scale
            break
    if not np.all(converged):
        bad = float(dt_in.reshape(-1)[~converged][0])
        raise ConvergenceError(
            f"universal Kepler equation did not converge for dt = {bad!r} s "
            f"(alpha = {alpha!r} 1/m): check that r0, v0 are in m, m/s and mu in m^3/s^2"
        )
    z = alpha * chi * chi
    c, s = stumpff_c(z), stumpff_s(z)
    f = 1 - chi * chi / r0n * c
    g = dt - chi**3 / sqmu * s
    r = f[:, None] * r0 + g[:, None] * v0
    rn = np.linalg.norm(r, axis=-1)
    fdot = sqmu / (rn * r0n) * (alpha * chi**3 * s - chi)
    gdot = 1 - chi * chi / rn * c
    v = fdot[:, None] * r0 + gdot[:, None] * v0
    shape = dt_in.shape + (3,)
    return r.reshape(shape), v.reshape(shape)


@dataclass(frozen=True)
class KeplerElements:
    """Classical orbital elements (SI, rad).

    Attributes
    ----------
    a : float
        Semi-major axis (m); negative for a hyperbola, ``inf`` for a parabola.
    e, i, raan, argp, nu : float
        Eccentricity, inclination, RAAN, argument of periapsis, true anomaly (rad).
    p : float
        Semi-latus rectum h^2 / mu (m), defined for every conic.

    Convention: for a circular orbit argp = 0 and nu is the argument of latitude; for an
    equatorial orbit raan = 0 and argp is the longitude of periapsis; for a circular
    equatorial orbit raan = argp = 0 and nu is the true longitude (Vallado 2013, §2.6).
    Angles raan, argp, nu in [0, 2 pi); i in [0, pi].
    """

    a: float
    e: float
    i: float
    raan: float
    argp: float
    nu: float
    p: float


def state_from_elements(a, e, i, raan, argp, nu, mu, *, p=None) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and velocity (m/s) from classical elements (Vallado 2013, Algorithm 10).

    Parameters
    ----------
    a : float
        Semi-major axis (m); negative for a hyperbola. For a parabola (e = 1) give
        ``a=np.inf`` and the semi-latus rectum ``p``.
    e, i, raan, argp, nu : float
        Eccentricity, inclination, RAAN, argument of periapsis, true anomaly (rad).
    mu : float
        GM (m^3/s^2).
    p : float, optional
        Semi-latus rectum (m); required for a parabola, otherwise a (1 - e^2).

    Convention: perifocal -> inertial by ``Rz(raan) Rx(i) Rz(argp)`` (active); the
    reference plane is the inertial x-y plane. Returns ``(r, v)`` of shape (3,) each.

    >>> r, v = state_from_elements(7000e3, 0.0, 0.0, 0.0, 0.0, 0.0, 3.986004418e14)
    >>> r.tolist(), v.round(6).tolist()
    ([7000000.0, 0.0, 0.0], [0.0, 7546.05329, 0.0])
    """
    from monostereo.geometry.rotation import rx, rz

    mu = check_gm(mu)
    vals = dict(a=a, e=e, i=i, raan=raan, argp=argp, nu=nu)
    for k, val in vals.items():
        if np.ndim(val) != 0:
            raise InputError(f"{k} = {val!r}: give one number (elements are scalars)")
    a, e, i, raan, argp, nu = (float(vals[k]) for k in ("a", "e", "i", "raan", "argp", "nu"))
    if not all(np.isfinite(x) for x in (e, i, raan, argp, nu)):
        raise InputError(f"elements e={e}, i={i}, raan={raan}, argp={argp}, nu={nu} must be finite")
    if e < 0:
        raise InputError(f"eccentricity e = {e!r} < 0: give e >= 0")
    if p is None:
        if abs(e - 1.0) < PARABOLIC_TOLERANCE or not np.isfinite(a):
            raise InputError(
                f"a = {a!r}, e = {e!r}: a parabola has no finite a; give a=np.inf and the semi-latus rectum p (m)"
            )
        p = a * (1.0 - e * e)
        if e < 1 and a <= 0:
            raise InputError(f"a = {a!r} m with e = {e!r} < 1: an ellipse needs a > 0")
        if e > 1 and a >= 0:
            raise InputError(f"a = {a!r} m with e = {e!r} > 1: a hyperbola needs a < 0 (Vallado's sign)")
    p = float(p)
    if not (np.isfinite(p) and p > 0):
        raise InputError(f"semi-latus rectum p = {p!r} m must be positive")
    if e >= 1 and 1 + e * np.cos(nu) <= 1e-12:
        raise InputError(
            f"true anomaly nu = {nu!r} rad is beyond the asymptote of the e = {e} conic "
            f"(|nu| must be < {np.arccos(-1 / e)!r} rad)"
        )
    cn, sn = np.cos(nu), np.sin(nu)
    rad = p / (1 + e * cn)
    r_pqw = np.array([rad * cn, rad * sn, 0.0])
    v_pqw = np.sqrt(mu / p) * np.array([-sn, e + cn, 0.0])
    R = rz(raan) @ rx(i) @ rz(argp)
    return R @ r_pqw, R @ v_pqw


def elements_from_state(r, v, mu) -> KeplerElements:
    """Classical elements of a state vector (Vallado 2013, Algorithm 9, RV2COE).

    Parameters
    ----------
    r, v : (3,) array_like
        Position (m) and velocity (m/s), inertial, centred on the attracting body.
    mu : float
        GM (m^3/s^2).

    Convention: see :class:`KeplerElements` for circular / equatorial special cases.
    Rectilinear motion (r parallel to v) has no orbital plane and raises
    :class:`~monostereo.errors.DegenerateGeometryError`.

    >>> el = elements_from_state([7000e3, 0, 0], [0, 7546.05329, 0], 3.986004418e14)
    >>> round(el.a / 1e3, 3), round(el.e, 6)
    (7000.0, 0.0)
    """
    r = check_vectors3("r", r)
    v = check_vectors3("v", v)
    if r.shape != (3,) or v.shape != (3,):
        raise InputError("elements_from_state takes one state: r and v of shape (3,)")
    mu = check_gm(mu)
    rn, vn = np.linalg.norm(r), np.linalg.norm(v)
    h = np.cross(r, v)
    hn = np.linalg.norm(h)
    if rn == 0 or hn <= 1e-12 * rn * max(vn, 1e-300):
        raise DegenerateGeometryError(
            f"r = {r.tolist()} m and v = {v.tolist()} m/s are parallel (or r = 0): rectilinear "
            "motion has no orbital plane or elements"
        )
    k = np.array([0.0, 0.0, 1.0])
    nvec = np.cross(k, h)
    nn = np.linalg.norm(nvec)
    evec = ((vn * vn - mu / rn) * r - np.dot(r, v) * v) / mu
    e = float(np.linalg.norm(evec))
    energy = vn * vn / 2 - mu / rn
    p = float(hn * hn / mu)
    a = float(-mu / (2 * energy)) if abs(e - 1.0) > PARABOLIC_TOLERANCE else np.inf
    i = float(np.arctan2(np.hypot(h[0], h[1]), h[2]))
    two_pi = 2 * np.pi
    equatorial = nn <= CIRCULAR_TOLERANCE * hn
    circular = e <= CIRCULAR_TOLERANCE
    if not equatorial:
        raan = float(np.arctan2(nvec[1], nvec[0])) % two_pi
    else:
        raan = 0.0
    hhat = h / hn

    def signed(u, w) -> float:  # angle from u to w about the orbit normal, [0, 2 pi)
        return float(np.arctan2(np.dot(np.cross(u, w), hhat), np.dot(u, w))) % two_pi

    if not equatorial:
        node_dir = nvec
    else:  # equatorial: count from +X (longitudes), in the sense of motion
        node_dir = np.array([1.0, 0.0, 0.0])
    if not circular:
        argp = signed(node_dir, evec)  # argument (equatorial: longitude) of periapsis
        nu = signed(evec, r)
    else:
        argp = 0.0
        nu = signed(node_dir, r)  # argument of latitude (equatorial: true longitude)
    return KeplerElements(a=a, e=e, i=i, raan=raan % two_pi, argp=argp % two_pi, nu=nu % two_pi, p=p)
