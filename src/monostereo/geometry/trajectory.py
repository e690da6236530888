"""The tilt alpha between two stations from three trajectory points (the "ballistic method").

Gospodinov (2021) measures an auxiliary point D of the trajectory roughly midway between the
stations S1 and S2, fits a second-order curve through S1, D, S2, and takes the tilt alpha of
the camera at S2 as the difference of the tangent directions at S1 and S2. Three points do not
fix a conic (paper §2.3), so three readings are offered:

``parabola``
    The paper's reading: a parabola in the plane of S1, D, S2 with its axis perpendicular to
    the chord S1S2, or along the given ``vertical`` (projected into that plane).
``circle``
    The unique circle through the three points; exact for a circular orbit.
``kepler``
    The Keplerian conic with the planet's centre at its focus: without times, Gibbs' method
    (Herrick-Gibbs below ``HERRICK_GIBBS_MAX_DEG`` is kept for :func:`herrick_gibbs`); with
    times, the conic through S1 and S2 with their time of flight (Lambert's problem,
    :func:`lambert`), so that D only checks it (``Tilt.d_residual``, paper §2.7). The
    positions must be planet-centred and ``mu`` (GM, m^3/s^2) given.

With times, velocities are reported too: for ``parabola`` and ``circle`` from the quadratic
in t through the three points (one per coordinate; the tangents and alpha stay those of the
geometric curve); for ``kepler`` from Lambert's problem at S1 (with times; propagated to D and S2 along the
two-body conic by universal variables) or from Gibbs at D (without times), and the tangents
are the directions of those velocities.

Convention (docs/conventions.md):
    * The *conventional frame* has its origin at S1, X along the tangent at S1 (direction of
      motion), Z the vertical at S1 made perpendicular to X (the given ``vertical``, or, without
      one, the direction perpendicular to the tangent in the plane of the three points on the
      side away from the centre of curvature: "up" when the path curves down to the planet),
      and Y = Z x X completing a right-handed frame (for a planar orbit curving down, Y is
      along the orbit's angular momentum). ``Tilt.frame`` holds its axes as rows, in the input
      frame: ``xyz_conventional = frame @ (xyz_input - s1)``.
    * A positive alpha is a rotation about +Y that turns +X towards -Z (``rotation.ry``): the
      tangent at S2 is ``ry(alpha) @ (1, 0, 0)`` in the conventional frame, which is what a
      camera following a trajectory that curves down to the planet does. alpha is the signed
      angle from the tangent at S1 to the tangent at S2 about Y (of the projection of the
      tangent at S2 on the XZ plane when the given vertical is not in the plane of motion).
    * Lengths m, times s, angles rad, mu m^3/s^2; any Cartesian input frame (planet-centred
      for ``kepler``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monostereo.errors import ConvergenceError, DegenerateGeometryError, InputError
from monostereo.geometry.checks import check_gm, check_vector3
from monostereo.geometry.kepler import propagate_kepler
from monostereo.geometry.rotation import rotation_from_axis_angle

__all__ = [
    "tilt_jacobian",
    "METHODS",
    "Tilt",
    "tilt_from_three_points",
    "tilt_all_methods",
    "gibbs",
    "herrick_gibbs",
    "conic_velocity",
    "lambert",
    "circle_through_three_points",
    "parabola_turn_on_circle",
]

#: The curve readings of :func:`tilt_from_three_points`.
METHODS = ("parabola", "circle", "kepler")

#: With times, ``kepler`` uses Herrick-Gibbs when both separation angles (S1-D, D-S2, seen from
#: the planet's centre) are below this (deg); Vallado (2013, §7.3.2) recommends it below ~1 deg,
#: where Gibbs' cross products lose precision.
HERRICK_GIBBS_MAX_DEG = 1.0

#: Largest angle (deg) between the plane of S1, D, S2 and the planet's centre for ``kepler``.
COPLANAR_MAX_DEG = 1.0

_EPS = np.finfo(float).eps


# --------------------------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Tilt:
    """The tilt between two stations and the conventional frame at S1.

    Attributes
    ----------
    alpha : float
        Tilt (rad): the signed rotation about the conventional +Y from the tangent at S1 to
        the tangent at S2; positive turns +X towards -Z (a path curving down).
    method : str
        ``"parabola"``, ``"circle"`` or ``"kepler"``.
    tangent_s1, tangent_s2 : (3,) ndarray
        Unit tangents (direction of motion) at S1 and S2, in the input frame.
    frame : (3, 3) ndarray
        Rows = the conventional X, Y, Z axes (unit vectors) in the input frame.
    origin : (3,) ndarray
        The origin of the conventional frame, S1 (m, input frame).
    s2_conventional : (3,) ndarray
        S2 in the conventional frame (m).
    d_conventional : (3,) ndarray
        D in the conventional frame (m).
    velocity_s1, velocity_d, velocity_s2 : (3,) ndarray or None
        Velocities (m/s, input frame) at S1, D, S2 when they can be computed: with times
        (quadratic in t for ``parabola``/``circle``), or for ``kepler`` always (Gibbs).
    velocity_source : str or None
        How the velocities were obtained: ``"quadratic-in-time"``, ``"gibbs"``,
        ``"herrick-gibbs"`` (``kepler`` then propagates the conic to S1 and S2).
    chord : float
        |S2 - S1| (m).
    radius_of_curvature : float
        Radius of curvature of the fitted curve at S1 (m; inf for a straight path).
    d_residual : (3,) ndarray or None
        ``kepler`` with times only: the measured D minus the point of the conic at t_D (m,
        input frame). The conic is fixed by S1, S2 and the time between them (Lambert's
        problem), so D does not enter alpha: it only checks the conic (paper §2.7).

    Convention: ``xyz_conventional = frame @ (xyz_input - origin)``; right-handed X, Y, Z;
    positive alpha = rotation about +Y turning +X towards -Z (``rotation.ry(alpha)``).
    """

    alpha: float
    method: str
    tangent_s1: np.ndarray
    tangent_s2: np.ndarray
    frame: np.ndarray
    origin: np.ndarray
    s2_conventional: np.ndarray
    d_conventional: np.ndarray
    velocity_s1: np.ndarray | None = None
    velocity_d: np.ndarray | None = None
    velocity_s2: np.ndarray | None = None
    velocity_source: str | None = None
    chord: float = float("nan")
    radius_of_curvature: float = float("nan")
    d_residual: np.ndarray | None = None

    @property
    def alpha_deg(self) -> float:
        """The tilt in degrees (for display only)."""
        return math.degrees(self.alpha)

    def conventional_from_input(self, xyz) -> np.ndarray:
        """Points (..., 3) in the input frame (m) -> the conventional frame (m).

        Convention: ``frame @ (xyz - origin)``.
        """
        xyz = np.asarray(xyz, dtype=float)
        if xyz.shape[-1:] != (3,):
            raise InputError(f"points have shape {xyz.shape}: expected (..., 3) in metres")
        return (xyz - self.origin) @ self.frame.T

    def input_from_conventional(self, xyz) -> np.ndarray:
        """Points (..., 3) in the conventional frame (m) -> the input frame (m).

        Convention: ``frame.T @ xyz + origin``.
        """
        xyz = np.asarray(xyz, dtype=float)
        if xyz.shape[-1:] != (3,):
            raise InputError(f"points have shape {xyz.shape}: expected (..., 3) in metres")
        return xyz @ self.frame + self.origin


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _times(times) -> np.ndarray | None:
    if times is None:
        return None
    try:
        t = np.asarray(times, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"times = {times!r} is not numeric: give (t_s1, t_d, t_s2) in seconds") from None
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise InputError(f"times = {times!r}: expected 3 finite numbers (t_s1, t_d, t_s2) in seconds")
    if not (t[0] < t[1] < t[2]):
        raise InputError(
            f"times = {t.tolist()} s are not strictly increasing: give t_s1 < t_d < t_s2 "
            "(D is measured between the two stations)"
        )
    return t




def _signed_angle(a: np.ndarray, b: np.ndarray, axis: np.ndarray) -> float:
    """Signed angle (rad) from a to b about the unit axis."""
    return float(math.atan2(float(np.dot(axis, np.cross(a, b))), float(np.dot(a, b))))


# --------------------------------------------------------------------------------------------
# the three curves
# --------------------------------------------------------------------------------------------
def _quadratic_in_time(s1, d, s2, t):
    """Velocities at t1, tD, t2 of the quadratic in t through the three points (per coordinate)."""
    t1, td, t2 = t
    p = np.stack([s1, d, s2])

    def derivative_weights(tau):
        # d/dt of the Lagrange basis polynomials of nodes (t1, td, t2), at tau.
        return np.array(
            [
                ((tau - td) + (tau - t2)) / ((t1 - td) * (t1 - t2)),
                ((tau - t1) + (tau - t2)) / ((td - t1) * (td - t2)),
                ((tau - t1) + (tau - td)) / ((t2 - t1) * (t2 - td)),
            ]
        )

    return tuple(derivative_weights(tau) @ p for tau in (t1, td, t2))


def circle_through_three_points(a, b, c) -> tuple[np.ndarray, float]:
    """Centre (3,) and radius (m) of the circle through three 3D points.

    Raises :class:`DegenerateGeometryError` when the points are (nearly) collinear.

    >>> centre, r = circle_through_three_points([1, 0, 0], [0, 1, 0], [-1, 0, 0])
    >>> np.round(centre, 12) + 0.0, round(r, 12)
    (array([0., 0., 0.]), 1.0)
    """
    a, b, c = (check_vector3(n, v) for n, v in (("a", a), ("b", b), ("c", c)))
    u, w = a - c, b - c
    uxw = np.cross(u, w)
    den = 2.0 * float(np.dot(uxw, uxw))
    if den <= (1e-14 * np.dot(u, u) * np.dot(w, w)) or den == 0.0:
        raise DegenerateGeometryError(
            f"the points {a.tolist()}, {b.tolist()}, {c.tolist()} are collinear: no circle passes "
            "through them; the path is straight (tilt 0) - use method='parabola'"
        )
    centre = c + np.cross(np.dot(u, u) * w - np.dot(w, w) * u, uxw) / den
    return centre, float(np.linalg.norm(a - centre))


def parabola_turn_on_circle(theta):
    """The turn (rad) the chord-axis parabola gives on a circular arc of true turn theta (rad).

    With D at the middle of the arc, the parabola through S1, D, S2 with its axis perpendicular
    to the chord has end slopes +/- 4 s / c (sagitta s, chord c), so its tangents turn by
    ``2 atan(2 tan(theta / 4))`` instead of theta (an underestimate by ~theta^3 / 16).

    >>> float(parabola_turn_on_circle(0.0))
    0.0
    """
    theta = np.asarray(theta, dtype=float)
    return 2.0 * np.arctan(2.0 * np.tan(theta / 4.0))


def _parabola_tangents(s1, d, s2, vertical, plane_normal):
    """Tangents at S1 and S2 of the parabola through the points; its axis along e_w.

    e_w is the chord-perpendicular in the plane of the points, or the vertical projected into
    that plane. Returns (t1, t2, radius of curvature at S1).
    """
    chord = s2 - s1
    if vertical is None:
        e_u = _unit(chord)
        e_w = _unit(np.cross(plane_normal, e_u))
    else:
        w = vertical - np.dot(vertical, plane_normal) * plane_normal
        if np.linalg.norm(w) < 1e-6 * np.linalg.norm(vertical):
            raise DegenerateGeometryError(
                f"vertical = {vertical.tolist()} is perpendicular to the plane of S1, D, S2: the "
                "parabola's axis must lie in that plane; give the local vertical at S1"
            )
        e_w = _unit(w)
        e_u = _unit(np.cross(e_w, plane_normal))
    u = np.array([0.0, np.dot(d - s1, e_u), np.dot(chord, e_u)])
    w = np.array([0.0, np.dot(d - s1, e_w), np.dot(chord, e_w)])
    if not (min(u[0], u[2]) < u[1] < max(u[0], u[2])):
        raise DegenerateGeometryError(
            f"D is not between S1 and S2 across the parabola's axis (u_s1 = 0, u_d = {u[1]:.6g} m, "
            f"u_s2 = {u[2]:.6g} m): the parabola w(u) needs three distinct abscissae in order; "
            "check D, or the vertical"
        )
    # w = A u^2 + B u (C = 0 since S1 is the origin)
    A = (w[1] / u[1] - w[2] / u[2]) / (u[1] - u[2])
    B = w[1] / u[1] - A * u[1]
    direction = math.copysign(1.0, u[2])
    t1 = _unit(direction * (e_u + B * e_w))
    t2 = _unit(direction * (e_u + (2 * A * u[2] + B) * e_w))
    radius = (1 + B * B) ** 1.5 / abs(2 * A) if A != 0 else math.inf
    return t1, t2, radius


# --------------------------------------------------------------------------------------------
# Gibbs, Herrick-Gibbs and two-body propagation (pure numpy)
# --------------------------------------------------------------------------------------------
def gibbs(r1, r2, r3, mu: float) -> np.ndarray:
    """Velocity at r2 of the Keplerian conic through three planet-centred positions (Gibbs).

    Parameters
    ----------
    r1, r2, r3 : (3,) array_like
        Successive positions (any length unit L) relative to the attracting centre.
    mu : float
        Gravitational parameter GM (L^3/s^2, same length unit).

    Returns
    -------
    (3,) ndarray
        v2 (L/s).

    Raises :class:`DegenerateGeometryError` when no conic with the centre at a focus passes
    through the points in this order (collinear points, or ``n . d <= 0``), and when the
    positions are not coplanar with the centre (more than ``COPLANAR_MAX_DEG``).

    Convention: inertial or body-fixed Cartesian frame centred on the body; the motion goes
    r1 -> r2 -> r3 (Curtis 2014, Algorithm 5.1; Vallado 2013, Algorithm 54).

    >>> v = gibbs([-294.32, 4265.1, 5986.7], [-1365.5, 3637.6, 6346.8], [-2940.3, 2473.7, 6555.8], 398600.0)
    >>> np.round(v, 4).tolist()
    [-6.2174, -4.0122, 1.599]
    """
    r1, r2, r3 = (check_vector3(n, v) for n, v in (("r1", r1), ("r2", r2), ("r3", r3)))
    mu = check_gm(mu)
    _check_coplanar_with_centre(r1, r2, r3)
    n1, n2, n3 = (float(np.linalg.norm(r)) for r in (r1, r2, r3))
    n = n1 * np.cross(r2, r3) + n2 * np.cross(r3, r1) + n3 * np.cross(r1, r2)
    dd = np.cross(r1, r2) + np.cross(r2, r3) + np.cross(r3, r1)
    s = r1 * (n2 - n3) + r2 * (n3 - n1) + r3 * (n1 - n2)
    nd = float(np.dot(n, dd))
    if not nd > 0.0:
        raise DegenerateGeometryError(
            f"Gibbs: N . D = {nd:.6g} <= 0 for r1 = {r1.tolist()}, r2 = {r2.tolist()}, r3 = {r3.tolist()}: "
            "no Keplerian conic with the centre at its focus passes through these points in this "
            "order; check that the positions are planet-centred and in the order of motion"
        )
    return math.sqrt(mu / nd) * (np.cross(dd, r2) / n2 + s)


def herrick_gibbs(r1, r2, r3, t1: float, t2: float, t3: float, mu: float) -> np.ndarray:
    """Velocity at r2 by Herrick-Gibbs (Taylor series in time; for short arcs).

    Parameters
    ----------
    r1, r2, r3 : (3,) array_like
        Successive planet-centred positions (L).
    t1, t2, t3 : float
        Their times (s), strictly increasing.
    mu : float
        GM (L^3/s^2).

    Returns
    -------
    (3,) ndarray
        v2 (L/s). The truncation error grows like dt^4; use it for arcs below a few degrees.

    Convention: planet-centred Cartesian frame (Vallado 2013, Algorithm 55, eq. 7-26).
    """
    r1, r2, r3 = (check_vector3(n, v) for n, v in (("r1", r1), ("r2", r2), ("r3", r3)))
    t = _times([t1, t2, t3])
    mu = check_gm(mu)
    _check_coplanar_with_centre(r1, r2, r3)
    dt21, dt31, dt32 = t[1] - t[0], t[2] - t[0], t[2] - t[1]
    n1, n2, n3 = (float(np.linalg.norm(r)) for r in (r1, r2, r3))
    return (
        -dt32 * (1.0 / (dt21 * dt31) + mu / (12.0 * n1**3)) * r1
        + (dt32 - dt21) * (1.0 / (dt21 * dt32) + mu / (12.0 * n2**3)) * r2
        + dt21 * (1.0 / (dt32 * dt31) + mu / (12.0 * n3**3)) * r3
    )


def _check_coplanar_with_centre(r1, r2, r3):
    norms = [float(np.linalg.norm(r)) for r in (r1, r2, r3)]
    if min(norms) <= 0.0:
        raise DegenerateGeometryError(
            f"a position is at the planet's centre (|r| = {min(norms)}): give planet-centred positions"
        )
    # angle of the plane of the three points to the centre: distance of the centre from the plane
    normal = np.cross(r2 - r1, r3 - r1)
    nn = float(np.linalg.norm(normal))
    if nn == 0.0:
        raise DegenerateGeometryError(
            f"positions {r1.tolist()}, {r2.tolist()}, {r3.tolist()} are collinear: no conic passes "
            "through collinear points (the path is straight: use method='parabola')"
        )
    dist = abs(float(np.dot(normal / nn, r1)))
    angle = math.degrees(math.asin(min(1.0, dist / max(norms))))
    if angle > COPLANAR_MAX_DEG:
        raise DegenerateGeometryError(
            f"the plane of the three positions passes {dist:.6g} from the planet's centre ({angle:.3g} deg "
            f"> {COPLANAR_MAX_DEG} deg): method 'kepler' needs planet-centred positions of one orbit "
            "(convert them to a planet-centred frame, or use method='circle' or 'parabola')"
        )


def lambert(r1, r2, dt: float, mu: float, *, tolerance_m: float = 1e-7, max_iterations: int = 30) -> np.ndarray:
    """Velocity (m/s) at r1 of the two-body conic that reaches r2 after ``dt`` (Lambert's problem).

    Newton's method on ``propagate_kepler(r1, v, dt, mu)[0] - r2`` (a numerical 3 x 3 Jacobian),
    started from the chord velocity corrected by half the gravity at the middle; the short-way
    (prograde, < 180 deg) solution. Converges in 3-6 iterations on the arcs of a stereo pair.

    Convention: planet-centred inertial Cartesian frame; ``dt > 0`` (s), mu (m^3/s^2).

    >>> mu, R = 3.986004418e14, 7.0e6
    >>> n = math.sqrt(mu / R**3)
    >>> v = lambert([R, 0, 0], [R * math.cos(n * 60), R * math.sin(n * 60), 0], 60.0, mu)
    >>> bool(abs(v[1] - R * n) < 1e-6 and abs(v[0]) < 1e-6)
    True
    """
    r1, r2 = check_vector3("r1", r1), check_vector3("r2", r2)
    mu = check_gm(mu)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"dt = {dt!r} s: Lambert's problem needs a positive time of flight")
    mid = 0.5 * (r1 + r2)
    g = -mu * mid / float(np.linalg.norm(mid)) ** 3
    v = (r2 - r1) / dt - 0.5 * g * dt
    scale = max(1.0, float(np.linalg.norm(r2 - r1)))
    h = 1e-6 * max(1.0, float(np.linalg.norm(v)))
    miss = np.inf
    for _ in range(max_iterations):
        r, _ = propagate_kepler(r1, v, dt, mu)
        f = r - r2
        miss = float(np.linalg.norm(f))
        if miss <= tolerance_m:
            return v
        J = np.empty((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            J[:, k] = (propagate_kepler(r1, v + e, dt, mu)[0] - propagate_kepler(r1, v - e, dt, mu)[0]) / (2 * h)
        try:
            v = v - np.linalg.solve(J, f)
        except np.linalg.LinAlgError:
            break
    r, _ = propagate_kepler(r1, v, dt, mu)
    miss = float(np.linalg.norm(r - r2))
    if miss <= 1e-4 * scale:  # rounding of large positions: accept sub-0.1 mm per km
        return v
    raise ConvergenceError(
        f"Lambert's problem did not converge (miss {miss:.3g} m at r2 after {max_iterations} iterations, "
        f"dt = {dt} s): check that the positions are planet-centred (m) and the times (s)"
    )


def conic_velocity(r0, v0, r, mu: float) -> np.ndarray:
    """Velocity (m/s) at the point of the conic of state (r0, v0) in the direction of ``r``.

    ``v = (mu / h) h_hat x (r_hat + e)`` with the angular momentum h and the eccentricity
    vector e of (r0, v0); exact on the conic (the Lagrange f, g relation at a known change of
    true anomaly). ``r`` need only point along the wanted position.

    Convention: planet-centred Cartesian frame; motion in the sense of h = r0 x v0.
    """
    r0, v0, r = check_vector3("r0", r0), check_vector3("v0", v0, "m/s"), check_vector3("r", r)
    mu = check_gm(mu)
    h = np.cross(r0, v0)
    hn = float(np.linalg.norm(h))
    if hn == 0.0:
        raise DegenerateGeometryError("r0 and v0 are parallel: a radial trajectory has no conic tangent")
    e = np.cross(v0, h) / mu - r0 / np.linalg.norm(r0)
    # only the in-plane part of r's direction matters
    rh = r - np.dot(r, h / hn) * h / hn
    return mu / hn * np.cross(h / hn, _unit(rh) + e)


# --------------------------------------------------------------------------------------------
# the tilt
# --------------------------------------------------------------------------------------------
def _geometry_checks(s1, d, s2):
    """Coincident / collinear / D-outside checks. Returns (plane normal or None, chord, offset of D)."""
    scale = max(1.0, *(float(np.linalg.norm(p)) for p in (s1, d, s2)))
    tol = 1e-12 * scale
    for (na, a), (nb, b) in ((("S1", s1), ("D", d)), (("D", d), ("S2", s2)), (("S1", s1), ("S2", s2))):
        dist = float(np.linalg.norm(b - a))
        if dist <= tol:
            raise DegenerateGeometryError(
                f"{na} and {nb} coincide (distance {dist:.3g} m <= {tol:.3g} m): the tilt needs three "
                "distinct trajectory points; check the positions"
            )
    chord_vec = s2 - s1
    chord = float(np.linalg.norm(chord_vec))
    e_chord = chord_vec / chord
    frac = float(np.dot(d - s1, e_chord)) / chord
    if not 0.0 < frac < 1.0:
        raise DegenerateGeometryError(
            f"D is outside the arc S1-S2: its projection on the chord lies at {frac:.6g} of the chord "
            "(must be strictly between 0 and 1); D is measured between the two stations - check the "
            "order of the points"
        )
    normal = np.cross(d - s1, chord_vec)
    offset = float(np.linalg.norm(normal)) / chord  # distance of D from the chord line (m)
    if offset <= max(1e-12 * chord, 64 * _EPS * scale):
        return None, chord, offset
    return _unit(normal), chord, offset


def _frame(t1: np.ndarray, up_hint: np.ndarray) -> np.ndarray:
    z = up_hint - np.dot(up_hint, t1) * t1
    zn = float(np.linalg.norm(z))
    if zn < 1e-6 * float(np.linalg.norm(up_hint)):
        raise DegenerateGeometryError(
            f"vertical = {up_hint.tolist()} is parallel to the tangent at S1 {t1.tolist()}: the "
            "conventional Z cannot be made perpendicular to the motion; give the local vertical"
        )
    z /= zn
    y = np.cross(z, t1)
    return np.stack([t1, y / np.linalg.norm(y), z])


def _default_perpendicular(x: np.ndarray) -> np.ndarray:
    # the input axis least aligned with x: a deterministic choice for a straight path
    return np.eye(3)[int(np.argmin(np.abs(x)))]


def tilt_from_three_points(
    s1, d, s2, method: str = "parabola", times=None, mu=None, vertical=None, *, frame_rotation=None
) -> Tilt:
    """The tilt alpha (rad) between stations S1 and S2 from three points of the trajectory.

    Parameters
    ----------
    s1, d, s2 : (3,) array_like
        The first station, the auxiliary point D (between them) and the second station (m), in
        any Cartesian frame (planet-centred for ``method="kepler"``).
    method : {"parabola", "circle", "kepler"}
        The curve through the points (module docstring; paper §2.3).
    times : (3,) array_like, optional
        Times of S1, D, S2 (s), strictly increasing. Adds velocities; for ``kepler`` selects
        Herrick-Gibbs on short arcs and propagates the conic in time.
    mu : float, optional
        GM of the planet (m^3/s^2); required by ``kepler``.
    vertical : (3,) array_like, optional
        The vertical ("up") at S1 in the input frame. Fixes the conventional Z (made
        perpendicular to the tangent) and, for ``parabola``, the parabola's axis.
    frame_rotation : (3,) array_like, optional
        For ``kepler`` with ``times``: the angular velocity (rad/s, input-frame components)
        of the input frame with respect to inertial space, e.g. a planet's rotation for
        body-fixed positions (``planet.angular_velocity_fixed``). The conic is then fitted in
        the inertial frame that coincides with the input frame at the time of D, and the
        velocities and tangents are turned back into the rotating input frame
        (``v = R(t).T v_inertial - omega x r``). Without it a body-fixed arc is treated as
        inertial, which biases alpha by about 2 |omega| (t2 - t1).

    Returns
    -------
    Tilt

    Raises
    ------
    InputError
        Wrong shapes, NaN/inf, unknown method, times not increasing, mu missing for kepler.
    DegenerateGeometryError
        Coincident points; D not between S1 and S2 (its projection on the chord must lie
        strictly inside it); collinear points for ``circle``/``kepler`` (no circle and no conic
        passes through them; ``parabola`` returns alpha = 0); an arc turning by more than
        180 deg; positions not planet-centred for ``kepler``.

    Convention: conventional frame origin S1, X = tangent at S1, Z = vertical made
    perpendicular to X (default: away from the centre of curvature), Y = Z x X; positive alpha
    turns +X towards -Z about +Y (module docstring).

    Examples
    --------
    A circular arc of radius 1000 km turning by 0.01 rad, D in the middle:

    >>> R, th = 1.0e6, 0.01
    >>> pts = [[R * np.sin(a), 0.0, R * np.cos(a) - R] for a in (0.0, th / 2, th)]
    >>> round(tilt_from_three_points(*pts, method="circle").alpha, 12)
    0.01
    >>> bool(tilt_from_three_points(*pts).alpha < 0.01)   # the parabola underestimates
    True
    """
    s1, d, s2 = check_vector3("s1", s1), check_vector3("d", d), check_vector3("s2", s2)
    if method not in METHODS:
        raise InputError(f"method = {method!r} is unknown: choose one of {', '.join(METHODS)}")
    t = _times(times)
    vert = None if vertical is None else check_vector3("vertical", vertical, "any length")
    if vert is not None and np.linalg.norm(vert) == 0.0:
        raise InputError("vertical = [0, 0, 0] has no direction: give the local up vector at S1")
    if method == "kepler":
        if mu is None:
            raise InputError(
                "method 'kepler' needs mu (GM of the planet, m^3/s^2, e.g. Moon 4.9028e12) and "
                "planet-centred positions; give mu, or use method='circle' or 'parabola'"
            )
        mu = check_gm(mu)
    omega = None
    if frame_rotation is not None:
        omega = check_vector3("frame_rotation", frame_rotation, "rad/s")
        if method != "kepler" or t is None:
            raise InputError(
                "frame_rotation (rad/s) is used only by method='kepler' with times: give times=[t1, tD, t2] "
                "or leave frame_rotation out"
            )
    normal, chord, offset = _geometry_checks(s1, d, s2)

    velocities = (None, None, None)
    source = None
    if method in ("parabola", "circle") and t is not None:
        velocities = _quadratic_in_time(s1, d, s2, t)
        source = "quadratic-in-time"

    if normal is None:  # a straight path
        if method != "parabola":
            raise DegenerateGeometryError(
                f"S1, D, S2 are collinear (D is {offset:.3g} m off the chord S1-S2): no circle and no conic "
                "passes through collinear points; the path is straight - use method='parabola' "
                "(tilt 0)"
            )
        t1 = t2 = _unit(s2 - s1)
        radius = math.inf
        up = vert if vert is not None else _default_perpendicular(t1)
    elif method == "parabola":
        t1, t2, radius = _parabola_tangents(s1, d, s2, vert, normal)
        up = vert
    elif method == "circle":
        centre, radius = circle_through_three_points(s1, d, s2)
        arc = _signed_angle(s1 - centre, d - centre, normal) + _signed_angle(d - centre, s2 - centre, normal)
        # normal = (D - S1) x (S2 - S1) = (D - S1) x (S2 - D): the sense of motion about the centre
        motion = normal
        if arc > math.pi:
            raise DegenerateGeometryError(
                f"the circle through S1, D, S2 turns by {math.degrees(arc):.3f} deg > 180 deg from S1 "
                "to S2: D lies on the far side of the circle; stations this far apart are not a "
                "stereo pair - check D"
            )
        t1 = _unit(np.cross(motion, s1 - centre))
        t2 = _unit(np.cross(motion, s2 - centre))
        up = vert
    else:  # kepler
        # in the inertial frame that coincides with the (possibly rotating) input frame at t_D
        R1 = R2 = np.eye(3)
        if omega is not None and np.linalg.norm(omega) > 0:
            axis, rate = omega / np.linalg.norm(omega), float(np.linalg.norm(omega))
            R1 = rotation_from_axis_angle(axis, rate * (t[0] - t[1]))
            R2 = rotation_from_axis_angle(axis, rate * (t[2] - t[1]))
        p1, p2 = R1 @ s1, R2 @ s2
        d_pred = None
        if t is not None:
            # Lambert: S1, S2 and the time of flight fix the conic; D only checks it (paper §2.7)
            v_1 = lambert(p1, p2, t[2] - t[0], mu)
            d_pred, v_d = propagate_kepler(p1, v_1, t[1] - t[0], mu)
            _, v_2 = propagate_kepler(p1, v_1, t[2] - t[0], mu)
            source = "lambert"
            h = np.cross(p1, v_1)
            mid = d_pred
        else:
            v_d = gibbs(p1, d, p2, mu)
            source = "gibbs"
            h = np.cross(d, v_d)
            mid = d
        turn = _signed_angle(p1, mid, _unit(h)) + _signed_angle(mid, p2, _unit(h))
        if turn > math.pi or turn <= 0:
            raise DegenerateGeometryError(
                f"the conic through S1, D, S2 turns by {math.degrees(turn):.3f} deg about the planet's "
                "centre (must be in (0, 180) deg): check that the positions are planet-centred and "
                "in the order of motion"
            )
        if t is None:
            v_1 = conic_velocity(d, v_d, s1, mu)
            v_2 = conic_velocity(d, v_d, s2, mu)
        if omega is not None:  # back into the rotating input frame
            v_1 = R1.T @ v_1 - np.cross(omega, s1)
            v_2 = R2.T @ v_2 - np.cross(omega, s2)
            v_d = v_d - np.cross(omega, d)
        velocities = (v_1, v_d, v_2)
        t1, t2 = _unit(v_1), _unit(v_2)
        radius = _radius_of_curvature(s1, v_1, mu)
        up = vert

    if up is None:
        # away from the centre of curvature: opposite to the side of the chord off the tangent
        up = -((s2 - s1) - np.dot(s2 - s1, t1) * t1)
    frame = _frame(t1, up)
    t2c = frame @ t2
    alpha = math.atan2(-t2c[2], t2c[0])
    if normal is None:
        alpha = 0.0
    return Tilt(
        alpha=float(alpha),
        method=method,
        tangent_s1=t1,
        tangent_s2=t2,
        frame=frame,
        origin=s1.copy(),
        s2_conventional=frame @ (s2 - s1),
        d_conventional=frame @ (d - s1),
        velocity_s1=velocities[0],
        velocity_d=velocities[1],
        velocity_s2=velocities[2],
        velocity_source=source,
        chord=chord,
        radius_of_curvature=float(radius),
        d_residual=None if method != "kepler" or t is None else d - d_pred,
    )


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(math.atan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


def _radius_of_curvature(r: np.ndarray, v: np.ndarray, mu: float) -> float:
    """Radius of curvature (m) of a two-body path at (r, v): v^2 / |a_normal|."""
    acc = -mu * r / np.linalg.norm(r) ** 3
    vn = _unit(v)
    a_n = acc - np.dot(acc, vn) * vn
    return float(np.dot(v, v) / np.linalg.norm(a_n))


def tilt_all_methods(s1, d, s2, times=None, mu=None, vertical=None, *, frame_rotation=None) -> dict[str, Tilt | str]:
    """:func:`tilt_from_three_points` by every method: ``{method: Tilt or error message}``.

    ``kepler`` is tried only when ``mu`` is given, and is the only method that receives
    ``frame_rotation`` (rad/s). Input errors (bad shapes, NaN) are raised; a method whose
    geometry is degenerate maps to the message of its error.
    """
    out: dict[str, Tilt | str] = {}
    for method in METHODS:
        if method == "kepler" and mu is None:
            continue
        extra = {"frame_rotation": frame_rotation} if method == "kepler" and frame_rotation is not None else {}
        try:
            out[method] = tilt_from_three_points(s1, d, s2, method, times=times, mu=mu, vertical=vertical, **extra)
        except DegenerateGeometryError as exc:
            out[method] = str(exc)
    return out


def tilt_jacobian(s1, d, s2, *, step_m: float = 0.01, active=None, **options) -> np.ndarray:
    """d alpha / d (S1, D, S2): the (9,) central-difference gradient of the tilt (rad/m).

    Parameters
    ----------
    s1, d, s2 : (3,) array_like
        The three trajectory points (m), as for :func:`tilt_from_three_points`.
    step_m : float, keyword-only
        Central-difference step (m).
    active : (9,) array_like of bool, optional, keyword-only
        Which of the nine coordinates to differentiate (the others get 0: e.g. those with a
        zero sigma); default all.
    **options
        ``method``, ``times``, ``mu``, ``vertical``, ``frame_rotation`` of
        :func:`tilt_from_three_points`.

    Convention: coordinates ordered S1 x, y, z, D x, y, z, S2 x, y, z of the input frame;
    alpha as in :func:`tilt_from_three_points`.
    """
    pts = [np.asarray(v, dtype=float) for v in (s1, d, s2)]
    use = np.ones(9, bool) if active is None else np.asarray(active, bool)
    jac = np.zeros(9)
    for k in np.flatnonzero(use):
        alphas = []
        for sign in (1.0, -1.0):
            p = [v.copy() for v in pts]
            p[k // 3][k % 3] += sign * step_m
            alphas.append(tilt_from_three_points(*p, **options).alpha)
        jac[k] = (alphas[0] - alphas[1]) / (2 * step_m)
    return jac
