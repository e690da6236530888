"""The tilt readings of S1, D, S2, their precision by the budget's figures, the automatic choice and
the plausibility checks.

A *reading* is one curve method of :func:`monostereo.geometry.trajectory.tilt_from_three_points`
(``parabola``, ``circle``, ``kepler``) with two sigmas:

``sigma_random``
    propagated linearly (central differences of 1 cm) from the position sigmas of S1, D, S2:
    about ``8 dD / c`` for a curve through D (paper §2.6); for ``kepler`` with times the conic is
    fixed by S1, S2 and the time of flight (Lambert), so D does not enter (paper §2.7);
``sigma_model``
    the error of the curve itself: for ``parabola`` and ``circle`` the difference to the
    ``kepler`` reading *on the same points* (the conic's own D when the times are known, so the
    noise of D cancels and only the model is left), or, without GM, the parabola's difference to
    the circle (the circle is then exact only for a circular path and is not assessed); for
    ``kepler`` zero for a two-body orbit (with times D checks the conic: :func:`choose_tilt`
    warns, or refuses, when D is off it beyond its sigma; perturbations such as J2 are not
    included), or, in a rotating frame without times, the bound ``2 |omega| dt``.

:func:`choose_tilt` with ``method = "auto"`` takes the reading with the smallest total sigma
``hypot(sigma_random, sigma_model)`` (ties: kepler, circle, parabola), says why, and warns when
two readings differ by more than ``DISAGREE_SIGMAS`` times their combined sigma. It refuses
(:class:`~monostereo.errors.InputError`, one line naming the value and the fix): a vertical
within ``VERTICAL_MIN_DEG`` of the motion; positions whose radius is far from any orbit of
the named body (km typed as m, or m as km); an orbital speed that no orbit of that GM has; D
farther from the Lambert arc (times) or from the planet-centred arc (sagitta, no times) than
``REFUSE_SIGMAS`` of its sigma (and a warning beyond ``DISAGREE_SIGMAS``); a reading that turns
by more than ``MAX_TURN_DEG`` (D far off the path: a 152 deg parabola).

Convention: SI units (m, s, rad); positions in the trajectory's Cartesian frame (planet-centred
for ``kepler`` and the radius checks); alpha as in ``tilt_from_three_points`` (positive turns
the conventional +X towards -Z about +Y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from monostereo.errors import DegenerateGeometryError, InputError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.trajectory import METHODS, Tilt, tilt_from_three_points, tilt_jacobian

__all__ = [
    "AUTO",
    "METHOD_CHOICES",
    "TiltReading",
    "TiltChoice",
    "tilt_readings",
    "choose_tilt",
    "check_positions",
    "DISAGREE_SIGMAS",
    "REFUSE_SIGMAS",
    "VERTICAL_MIN_DEG",
    "MAX_TURN_DEG",
]

AUTO = "auto"
#: What a job, ``tilt`` and the budget accept as the tilt method.
METHOD_CHOICES = (AUTO, *METHODS)
#: Two readings (or D and its arc) farther apart than this many combined sigmas: a warning.
DISAGREE_SIGMAS = 3.0
#: D farther from its arc than this many sigmas (and more than ``REFUSE_MIN_M``): refused.
REFUSE_SIGMAS = 20.0
REFUSE_MIN_M = 1.0
#: A vertical closer than this (deg) to the direction of motion is refused.
VERTICAL_MIN_DEG = 5.0
#: A reading turning by more than this (deg) between the stations is refused (no stereo pair).
MAX_TURN_DEG = 30.0
#: Plausible orbit radii, in body radii: below ``RADIUS_MIN`` is inside the body (km typed as m),
#: above ``RADIUS_MAX`` is no orbit a framing camera maps from (m typed as km).
RADIUS_MIN, RADIUS_MAX = 0.9, 100.0
#: Plausible chord speed / circular speed (bound and escape orbits; km typed as m gives ~3e-5).
SPEED_MIN, SPEED_MAX = 0.1, 10.0
#: The numerical floor of every tilt sigma (rad): double-precision positions of ~1e7 m.
SIGMA_FLOOR_RAD = 1e-12

_PREFERENCE = {"kepler": 0, "circle": 1, "parabola": 2}


@dataclass(frozen=True)
class TiltReading:
    """One curve reading and its precision (rad).

    ``sigma`` = hypot(``sigma_random``, ``sigma_model``) (at least ``SIGMA_FLOOR_RAD``);
    ``model_basis`` says how the model error was obtained; ``jacobian`` = d alpha / d(S1, D, S2)
    (rad/m, 9 values).
    """

    method: str
    alpha: float
    sigma_random: float
    sigma_model: float
    model_basis: str
    tilt: Tilt
    jacobian: np.ndarray

    @property
    def sigma(self) -> float:
        return max(math.hypot(self.sigma_random, self.sigma_model), SIGMA_FLOOR_RAD)


@dataclass(frozen=True)
class TiltChoice:
    """The chosen reading, every reading, why, and the warnings of the checks."""

    method: str
    reading: TiltReading
    readings: dict
    errors: dict
    reason: str
    warnings: list = field(default_factory=list)

    @property
    def alpha(self) -> float:
        return self.reading.alpha

    @property
    def sigma(self) -> float:
        return self.reading.sigma

    def summary(self) -> dict:
        """JSON-ready: chosen method, reason, warnings, and per reading alpha and sigmas (rad)."""
        return {
            "method": self.method,
            "reason": self.reason,
            "warnings": list(self.warnings),
            "readings": {m: {"alpha_rad": r.alpha, "sigma_rad": r.sigma, "sigma_random_rad": r.sigma_random,
                             "sigma_model_rad": r.sigma_model, "model_basis": r.model_basis}
                         for m, r in self.readings.items()},
            "unavailable": dict(self.errors),
        }


def _sigma3(name: str, value) -> np.ndarray:
    s = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(s)) or np.any(s < 0):
        raise InputError(f"{name} = {value!r} m: expected a finite sigma >= 0 (scalar or 3 per-axis values)")
    return s


def check_positions(s1, d, s2, *, body_radius: float | None = None, body_name: str = "the body", mu=None,
                    times=None, vertical=None) -> None:
    """Refuse implausible inputs (:class:`InputError`, one line naming the value and the fix).

    * ``body_radius`` (m): every |position| must lie in [RADIUS_MIN, RADIUS_MAX] body radii
      (planet-centred positions; km typed as m falls 1000x short);
    * ``mu`` and ``times``: the chord speed |S2 - S1| / (t2 - t1) must lie within
      [SPEED_MIN, SPEED_MAX] of the circular speed sqrt(mu / |S1|);
    * ``vertical``: at least ``VERTICAL_MIN_DEG`` from the direction of motion S1 -> S2.

    >>> check_positions([1787.4, 0, 0], [1787.4, 6.25, 0], [1787.4, 12.5, 0], body_radius=1737.4e3,
    ...                 body_name="Moon")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    monostereo.errors.InputError: position S1 has radius 1787.4 m, 0.00103 Moon radii: ... typed in km? ...
    """
    pts = {"S1": np.asarray(s1, float), "D": np.asarray(d, float), "S2": np.asarray(s2, float)}
    if body_radius is not None:
        for name, p in pts.items():
            r = float(np.linalg.norm(p))
            k = r / body_radius
            if not RADIUS_MIN <= k <= RADIUS_MAX:
                hint = ("positions typed in km? give metres (x 1000)" if k < RADIUS_MIN
                        else "positions typed in mm or m as km? give metres")
                raise InputError(
                    f"position {name} has radius {r:.6g} m, {k:.3g} {body_name} radii: no orbit of {body_name} "
                    f"(plausible {RADIUS_MIN:g}-{RADIUS_MAX:g} radii, planet-centred): {hint}"
                )
    chord = pts["S2"] - pts["S1"]
    if mu is not None and times is not None:
        t = np.asarray(times, float)
        v_chord = float(np.linalg.norm(chord)) / float(t[2] - t[0])
        v_circ = math.sqrt(float(mu) / float(np.linalg.norm(pts["S1"])))
        k = v_chord / v_circ
        if not SPEED_MIN <= k <= SPEED_MAX:
            raise InputError(
                f"the speed S1->S2 is {v_chord:.4g} m/s but a circular orbit at |S1| = "
                f"{np.linalg.norm(pts['S1']):.6g} m has {v_circ:.4g} m/s ({k:.3g}x): positions in km or times "
                "in ms? give planet-centred positions in metres and times in seconds"
            )
    if vertical is not None:
        a = math.degrees(angle_between(np.asarray(vertical, float), chord))
        off = min(a, 180.0 - a)
        if off < VERTICAL_MIN_DEG:
            raise InputError(
                f"vertical = {np.asarray(vertical, float).tolist()} is {off:.3g} deg from the direction of motion "
                f"S1->S2 (must be > {VERTICAL_MIN_DEG:g} deg): give the local up at S1 (e.g. the radial direction), "
                "not the velocity"
            )


def _evaluate(s1, d, s2, method, kw) -> Tilt:
    return tilt_from_three_points(s1, d, s2, method, **kw)


def _jacobian(pts, method, kw, sig, step_m) -> np.ndarray:
    return tilt_jacobian(*pts, step_m=step_m, active=sig != 0, method=method, **kw)


def tilt_readings(s1, d, s2, *, sigma_s1=0.0, sigma_d=0.0, sigma_s2=0.0, times=None, mu=None, vertical=None,
                  frame_rotation=None, step_m: float = 0.01) -> tuple[dict, dict]:
    """Every available reading with its sigmas: ``({method: TiltReading}, {method: error message})``.

    ``kepler`` needs ``mu`` (planet-centred positions); it alone receives ``frame_rotation``
    (rad/s, with times: the conic is fitted in inertial space). Input errors are raised; a
    degenerate method maps to its message. See the module docstring for the two sigmas.
    """
    pts = [np.asarray(v, dtype=float) for v in (s1, d, s2)]
    sig = np.concatenate([_sigma3("sigma_s1", sigma_s1), _sigma3("sigma_d", sigma_d), _sigma3("sigma_s2", sigma_s2)])
    base = dict(times=times, vertical=vertical)
    kws = {}
    for m in METHODS:
        if m == "kepler":
            if mu is None:
                continue
            kw = dict(base, mu=mu)
            if frame_rotation is not None and times is not None:
                kw["frame_rotation"] = frame_rotation
        else:
            kw = dict(base)
        kws[m] = kw
    tilts, errors = {}, {}
    for m, kw in kws.items():
        try:
            tilts[m] = _evaluate(*pts, m, kw)
        except DegenerateGeometryError as exc:
            errors[m] = str(exc)
    if "kepler" not in errors and mu is None:
        errors["kepler"] = "needs GM (mu) and planet-centred positions"
    chord = float(np.linalg.norm(pts[2] - pts[0]))
    # the reference points of the model errors: the conic's own D (times) or the measured D
    d_ref = pts[1]
    k = tilts.get("kepler")
    if k is not None and k.d_residual is not None:
        d_ref = pts[1] - k.d_residual
    readings = {}
    for m, t in list(tilts.items()):
        kw = kws[m]
        try:
            jac = _jacobian(pts, m, kw, sig, step_m)
        except DegenerateGeometryError as exc:  # degenerate within the sigmas: not a usable reading
            errors[m] = f"degenerate within 1 cm of the given points: {exc}"
            del tilts[m]
            continue
        s_rand = float(np.sqrt(np.sum((jac * sig) ** 2)))
        if m == "kepler":
            if t.d_residual is not None:
                # exact for a two-body orbit; D checks it (choose_tilt warns or refuses beyond its sigma).
                # Not included: perturbations (J2 turns a LEO tangent by ~ a_J2 dt / v, 1e-4 rad in 30 s)
                s_model, basis = 0.0, "two-body conic (Lambert): D checks it; perturbations not included"
            elif frame_rotation is not None and np.linalg.norm(frame_rotation) > 0:
                dt = chord / math.sqrt(float(mu) / float(np.linalg.norm(pts[0])))
                s_model = 2.0 * float(np.linalg.norm(frame_rotation)) * dt
                basis = "Gibbs conic in a rotating frame without times: bound 2 |omega| dt"
            else:
                s_model, basis = 0.0, "two-body conic (Gibbs)"
        elif "kepler" in tilts:
            ref = tilts["kepler"]
            try:
                on_ref = _evaluate(pts[0], d_ref, pts[2], m, kw).alpha
            except DegenerateGeometryError:
                on_ref = t.alpha
            s_model = abs(on_ref - ref.alpha)
            basis = "difference to kepler on the conic's points" if ref.d_residual is not None else \
                "difference to kepler (Gibbs) on the same points"
        elif m == "parabola" and "circle" in tilts:
            s_model, basis = abs(t.alpha - tilts["circle"].alpha), "difference to circle on the same points"
        else:
            s_model, basis = 0.0, "not assessed (no GM: exact only for a circular path)"
        readings[m] = TiltReading(m, float(t.alpha), s_rand, float(s_model), basis, t, jac)
    return readings, errors


def choose_tilt(s1, d, s2, *, method: str = AUTO, sigma_s1=0.0, sigma_d=0.0, sigma_s2=0.0, times=None, mu=None,
                vertical=None, frame_rotation=None, body_radius: float | None = None,
                body_name: str = "the body") -> TiltChoice:
    """The tilt reading to use: the most precise (``method = "auto"``) or the one named, checked.

    Parameters
    ----------
    s1, d, s2 : (3,) array_like
        Stations and the auxiliary point (m).
    method : {"auto", "parabola", "circle", "kepler"}
    sigma_s1, sigma_d, sigma_s2 : float or (3,)
        Position sigmas (m).
    times, mu, vertical, frame_rotation
        As :func:`tilt_readings` (s, m^3/s^2, up vector, rad/s).
    body_radius : float, optional
        Mean radius of the named body (m): enables the radius check.
    body_name : str

    Returns
    -------
    TiltChoice

    Raises
    ------
    InputError
        An unknown method; the plausibility checks (module docstring).
    DegenerateGeometryError
        The named method (or every method) fails on these points.
    """
    if method not in METHOD_CHOICES:
        raise InputError(f"method = {method!r} is unknown: choose one of {', '.join(METHOD_CHOICES)}")
    if method == "kepler" and mu is None:
        tilt_from_three_points(s1, d, s2, "kepler", times=times)  # raises the needs-mu InputError
    check_positions(s1, d, s2, body_radius=body_radius, body_name=body_name, mu=mu, times=times, vertical=vertical)
    readings, errors = tilt_readings(s1, d, s2, sigma_s1=sigma_s1, sigma_d=sigma_d, sigma_s2=sigma_s2, times=times,
                                     mu=mu, vertical=vertical, frame_rotation=frame_rotation)
    warnings: list[str] = []
    sig_d = float(np.sqrt(np.sum(_sigma3("sigma_d", sigma_d) ** 2)))
    sig_s = float(np.sqrt(np.sum(_sigma3("sigma_s1", sigma_s1) ** 2 + _sigma3("sigma_s2", sigma_s2) ** 2)))
    sd = max(math.hypot(sig_d, 0.5 * sig_s), 1e-3)  # sigma of D against its arc (m), floor 1 mm
    p1, pd, p2 = (np.asarray(v, float) for v in (s1, d, s2))
    # D against its arc: the Lambert conic (times), else the sagitta of a planet-centred arc
    k = readings.get("kepler")
    off = None
    if k is not None and k.tilt.d_residual is not None:
        off, what = float(np.linalg.norm(k.tilt.d_residual)), "the Lambert arc of S1, S2 and their times"
    elif mu is not None:
        chord = float(np.linalg.norm(p2 - p1))
        e = (p2 - p1) / chord
        rel = pd - p1
        sag = float(np.linalg.norm(rel - np.dot(rel, e) * e))
        expected = chord**2 / (8.0 * 0.5 * (np.linalg.norm(p1) + np.linalg.norm(p2)))
        off = max(0.0, abs(sag - expected) - 0.2 * expected)  # 20 %: eccentricity and the planet's rotation
        what = "a planet-centred arc (sagitta c^2 / 8r)"
    if off is not None:
        z = off / sd
        if z > REFUSE_SIGMAS and off > REFUSE_MIN_M:
            raise InputError(
                f"D is {off:.4g} m from {what}, {z:.3g} x its sigma {sd:.3g} m (trajectory.d_sigma_m): check D "
                "(units, frame, time) or give its true sigma"
            )
        if z > DISAGREE_SIGMAS:
            warnings.append(f"D is {off:.4g} m from {what}, {z:.3g} x its sigma {sd:.3g} m: D or its sigma is off")
    for m, r in readings.items():
        if abs(math.degrees(r.alpha)) > MAX_TURN_DEG:
            raise InputError(
                f"the {m} reading turns by {math.degrees(r.alpha):.4g} deg between S1 and S2 (> {MAX_TURN_DEG:g} deg): "
                "D is far off the path or the stations are not a stereo pair; check D and the positions"
            )
    if method == AUTO:
        if not readings:
            raise DegenerateGeometryError("no tilt reading works on these S1, D, S2: " +
                                          "; ".join(f"{m}: {e}" for m, e in errors.items()))
        best = readings[min(readings, key=lambda m: (readings[m].sigma, _PREFERENCE[m]))]
        chosen = best.method
        # a near-tie (1 %) goes to the richer model
        for m in sorted(readings, key=_PREFERENCE.get):
            if readings[m].sigma <= 1.01 * best.sigma:
                chosen = m
                break
        others = ", ".join(f"{m} {r.sigma:.2g}" for m, r in readings.items() if m != chosen)
        c = readings[chosen]
        why = ("S1, S2 and the time between them fix the conic; D only checks it"
               if chosen == "kepler" and c.tilt.d_residual is not None else "the smallest total sigma")
        reason = (f"auto: {chosen} (sigma {c.sigma:.2g} rad = random {c.sigma_random:.2g} + model "
                  f"{c.sigma_model:.2g}; {why})" + (f"; others: {others} rad" if others else ""))
    else:
        if method not in readings:
            raise DegenerateGeometryError(
                f"tilt method {method!r} fails on these S1, D, S2: {errors.get(method)}; methods that work: "
                f"{', '.join(readings) or 'none'} (or method = 'auto')"
            )
        chosen = method
        c = readings[chosen]
        reason = f"{chosen} as requested (sigma {c.sigma:.2g} rad = random {c.sigma_random:.2g} + model {c.sigma_model:.2g})"
        better = [m for m, r in readings.items() if r.sigma < 0.5 * c.sigma]
        if better:
            b = min(better, key=lambda m: readings[m].sigma)
            warnings.append(f"tilt method {chosen!r} (sigma {c.sigma:.2g} rad) is less precise than {b!r} "
                            f"({readings[b].sigma:.2g} rad): use method = 'auto'")
    c = readings[chosen]
    for m, r in readings.items():
        if m == chosen:
            continue
        comb = math.hypot(r.sigma, c.sigma)
        diff = abs(r.alpha - c.alpha)
        if diff > DISAGREE_SIGMAS * comb:
            warnings.append(f"tilt readings {chosen} and {m} differ by {diff:.3g} rad = {diff / comb:.3g} x their "
                            f"combined sigma {comb:.2g} rad: check D, its sigma and the times")
    return TiltChoice(chosen, c, readings, errors, reason, warnings)

