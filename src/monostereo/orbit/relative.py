"""The relative motion of a spacecraft in the rotating body-fixed frame.

Gospodinov (2021) reduces "planet rotation and spacecraft motion" to one relative motion of
the spacecraft; this is it: the inertial state seen from the rotating body-fixed frame.

Convention:
    * Inertial = ICRF axes centred on the body; fixed = the body-fixed frame of
      :mod:`monostereo.planet.frames`; ``R = R_inertial_from_fixed(t, body)``.
    * ``r_fixed = R.T r``, ``v_fixed = R.T (v - omega x r)``, omega = the body's angular
      velocity (rate about its pole); transport theorem, uniform rotation.
    * Times are s since J2000.0 TDB (the epoch of the IAU rotation elements).
"""

from __future__ import annotations

import numpy as np

from monostereo.errors import InputError
from monostereo.geometry.kepler import propagate_kepler
from monostereo.planet.bodies import get_body
from monostereo.planet.frames import R_inertial_from_fixed, angular_velocity_fixed

__all__ = ["fixed_from_inertial_state", "inertial_from_fixed_state", "fixed_trajectory_kepler"]


def _state(name, a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.shape[-1:] != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{name} has shape {a.shape} or non-finite values: expected finite (..., 3)")
    return a


def fixed_from_inertial_state(r, v, t, body) -> tuple[np.ndarray, np.ndarray]:
    """Body-fixed position (m) and velocity (m/s) of inertial states at time(s) t (s).

    Parameters
    ----------
    r, v : (..., 3) array_like
        Inertial (ICRF-axes, body-centred) position (m) and velocity (m/s).
    t : float or array_like
        Time(s) (s since J2000.0 TDB), broadcast against the leading axes of r.
    body : Body or str

    Convention: ``r_f = R.T r``, ``v_f = R.T v - omega_f x r_f`` with
    ``R = R_inertial_from_fixed(t, body)`` and omega_f = (0, 0, rate) rad/s in the fixed frame.

    >>> from monostereo.planet import MARS
    >>> rf, vf = fixed_from_inertial_state([0, 0, 4e6], [0, 0, 0], 0.0, MARS)
    >>> bool(np.allclose(np.linalg.norm(rf), 4e6))
    True
    """
    body = get_body(body)
    r = _state("r", r)
    v = _state("v", v)
    Rt = np.swapaxes(R_inertial_from_fixed(t, body), -1, -2)
    rf = np.einsum("...ij,...j->...i", Rt, r)
    vf = np.einsum("...ij,...j->...i", Rt, v) - np.cross(angular_velocity_fixed(body), rf)
    return rf, vf


def inertial_from_fixed_state(r_fixed, v_fixed, t, body) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`fixed_from_inertial_state`: body-fixed state -> inertial (m, m/s).

    Convention: ``r = R r_f``, ``v = R (v_f + omega_f x r_f)``.
    """
    body = get_body(body)
    rf = _state("r_fixed", r_fixed)
    vf = _state("v_fixed", v_fixed)
    R = R_inertial_from_fixed(t, body)
    r = np.einsum("...ij,...j->...i", R, rf)
    v = np.einsum("...ij,...j->...i", R, vf + np.cross(angular_velocity_fixed(body), rf))
    return r, v


def fixed_trajectory_kepler(r0, v0, t, body, *, t0: float = 0.0, epoch: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Two-body trajectory in the body-fixed frame: inertial (r0, v0) at t0, states at times t.

    Parameters
    ----------
    r0, v0 : (3,) array_like
        Inertial position (m) and velocity (m/s) at time ``t0``.
    t : array_like
        Times (s after ``epoch``) of the output.
    body : Body or str
        Gives GM and the rotation.
    t0 : float
        Time of (r0, v0) (s after ``epoch``).
    epoch : float
        The time origin of ``t`` and ``t0`` (s since J2000.0 TDB; default 0: ``t`` is since
        J2000). A scene's times after its epoch: the propagation uses ``t - t0`` as given, the
        body's rotation ``epoch + t``.

    Convention: propagate by :func:`~monostereo.geometry.kepler.propagate_kepler` with
    ``body.gm_m3_s2``, then :func:`fixed_from_inertial_state` at ``epoch + t``. Returns
    ``(r_f, v_f)`` of shape ``t.shape + (3,)``.
    """
    body = get_body(body)
    t = np.asarray(t, dtype=float)
    r, v = propagate_kepler(r0, v0, t - t0, body.gm_m3_s2)
    return fixed_from_inertial_state(r, v, epoch + t, body)
