"""Attitude laws: ``R_object_from_camera`` of a camera on a spacecraft, in the body-fixed frame.

Convention (every law):
    * The object frame is the planet's body-fixed frame (:mod:`monostereo.planet.frames`);
      positions in m, velocities in m/s, both body-fixed (use
      :func:`monostereo.orbit.relative.fixed_from_inertial_state` first).
    * The result is ``R_object_from_camera`` (active, columns = camera X, Y, Z axes in the
      fixed frame), the rotation a :class:`~monostereo.geometry.pose.Pose` stores. The camera
      looks along its -Z (docs/conventions.md).
    * ``mount`` is the fixed rotation R_body_from_camera of the camera in the spacecraft
      body; it is applied on the right: ``R = R_law @ mount`` (the law gives
      R_object_from_body).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monostereo.errors import DegenerateGeometryError, InputError
from monostereo.geometry.pose import Pose
from monostereo.geometry.rotation import quaternion_from_rotation, rotation_from_quaternion, ry
from monostereo.planet.bodies import get_body
from monostereo.planet.frames import R_inertial_from_fixed

__all__ = [
    "LAWS",
    "attitude",
    "velocity_attitude",
    "nadir_attitude",
    "inertial_attitude",
    "AttitudeTable",
    "slerp",
    "law_key_error",
    "follow_poses",
    "law_poses",
]

#: The attitude laws :func:`attitude` understands.
LAWS = ("velocity", "nadir", "inertial", "table")



def law_key_error(law: str, *, inertial_opk_deg, table) -> str | None:
    """What is wrong with the keys of an ``[attitude]`` table (scene or job file), or None.

    ``inertial_opk_deg`` goes with (and is required by) law ``"inertial"``, ``table`` with
    law ``"table"``: the file validators turn the message into their ConfigError.

    >>> law_key_error("nadir", inertial_opk_deg=None, table=None) is None
    True
    >>> law_key_error("table", inertial_opk_deg=None, table=None)[:15]
    'attitude.table '
    """
    if (law == "inertial") != (inertial_opk_deg is not None):
        return "attitude.inertial_opk_deg goes with attitude.law = 'inertial' (and is required by it)"
    if (law == "table") != (table is not None):
        return "attitude.table (a CSV t_s,qw,qx,qy,qz) goes with attitude.law = 'table' (and is required by it)"
    return None


#: Below this sine of the angle between r and v, the "velocity"/"nadir" frames are undefined.
_PARALLEL_SINE = 1e-12


def _vectors(name, a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.shape[-1:] != (3,):
        raise InputError(f"{name} has shape {a.shape}: expected (..., 3)")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} contains NaN or inf: give finite positions (m) / velocities (m/s)")
    return a


def _unit(name, a) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(n <= 0):
        raise DegenerateGeometryError(f"{name} is zero: a direction is needed to build the attitude")
    return a / n


def _frame(x, z) -> np.ndarray:
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def _apply_mount(R, mount) -> np.ndarray:
    if mount is None:
        return R
    m = np.asarray(mount, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)) or np.abs(m.T @ m - np.eye(3)).max() > 1e-9 or np.linalg.det(m) < 0:
        raise InputError(
            "mount must be one 3x3 proper rotation R_body_from_camera (e.g. rotation_from_opk(...)); "
            f"got shape {m.shape}"
        )
    return R @ m


def velocity_attitude(r_fixed, v_fixed, *, mount=None) -> np.ndarray:
    """The paper's law: camera fixed to the trajectory tangent (Gospodinov 2021, §2).

    Camera X = v-hat; camera Z = the component of r-hat normal to v, normalised (up, so the
    camera, looking along its -Z, looks at the planet); Y = Z x X (the orbit normal r x v).
    Between two frames of a planar trajectory this frame turns only about Y, by the angle
    between the velocities (the paper's tilt alpha; positive when the path curves down).

    Parameters
    ----------
    r_fixed, v_fixed : (..., 3) array_like
        Position (m) and velocity (m/s) in the body-fixed frame.
    mount : (3, 3), optional
        R_body_from_camera, applied on the right.

    Convention: returns R_object_from_camera (..., 3, 3) with columns (X, Y, Z) = (v-hat,
    (r x v)-hat, r-hat normal to v); object frame = body-fixed.

    >>> R = velocity_attitude([0, 0, 7e6], [7.5e3, 0, 0])
    >>> R.round(12).tolist()
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    r = _vectors("r_fixed", r_fixed)
    v = _vectors("v_fixed", v_fixed)
    x = _unit("v_fixed", v)
    rh = _unit("r_fixed", r)
    z = rh - np.sum(rh * x, axis=-1, keepdims=True) * x
    zn = np.linalg.norm(z, axis=-1, keepdims=True)
    if np.any(zn < _PARALLEL_SINE):
        raise DegenerateGeometryError(
            "velocity is parallel to the radius vector (vertical motion): the 'velocity' attitude "
            "is undefined; use 'nadir' or give an attitude table"
        )
    return _apply_mount(_frame(x, z / zn), mount)


def nadir_attitude(r_fixed, v_fixed, *, mount=None) -> np.ndarray:
    """Nadir pointing: camera Z = r-hat (the camera looks straight down at the body centre).

    Camera X = v projected normal to r, normalised; Y = Z x X.

    Parameters
    ----------
    r_fixed, v_fixed : (..., 3) array_like
        Position (m) and velocity (m/s) in the body-fixed frame.
    mount : (3, 3), optional
        R_body_from_camera, applied on the right.

    Convention: returns R_object_from_camera (..., 3, 3), columns (X, Y, Z); the optical
    axis -Z points to the centre of the body (geocentric nadir, not the ellipsoid normal).

    >>> R = nadir_attitude([7e6, 0, 0], [0, 7.5e3, 100.0])
    >>> (-R[:, 2] + 0.0).tolist()
    [-1.0, 0.0, 0.0]
    """
    r = _vectors("r_fixed", r_fixed)
    v = _vectors("v_fixed", v_fixed)
    z = _unit("r_fixed", r)
    x = v - np.sum(v * z, axis=-1, keepdims=True) * z
    xn = np.linalg.norm(x, axis=-1, keepdims=True)
    vn = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(xn <= _PARALLEL_SINE * np.maximum(vn, 1e-300)):
        raise DegenerateGeometryError(
            "velocity is parallel to the radius vector (or zero): the 'nadir' attitude's X axis "
            "is undefined; give a velocity with a horizontal component"
        )
    return _apply_mount(_frame(x / xn, z), mount)


def inertial_attitude(R_inertial_from_camera, t, body, *, mount=None) -> np.ndarray:
    """A camera held fixed in inertial space, expressed in the body-fixed frame at time t.

    ``R_object_from_camera(t) = R_inertial_from_fixed(t, body).T @ R_inertial_from_camera``.

    Parameters
    ----------
    R_inertial_from_camera : (3, 3)
        The constant inertial attitude (of the spacecraft body if ``mount`` is given).
    t : float or array_like
        Time(s) (s since J2000.0 TDB, as :func:`~monostereo.planet.frames.R_inertial_from_fixed`).
    body : Body or str
    mount : (3, 3), optional
        R_body_from_camera, applied on the right.

    Convention: active rotations; inertial = ICRF axes; returns (..., 3, 3).
    """
    Ri = np.asarray(R_inertial_from_camera, dtype=float)
    if Ri.shape != (3, 3) or not np.all(np.isfinite(Ri)) or np.abs(Ri.T @ Ri - np.eye(3)).max() > 1e-9:
        raise InputError(
            f"R_inertial_from_camera must be a 3x3 rotation matrix (got shape {Ri.shape}); "
            "build it with monostereo.geometry.rotation"
        )
    Rf = R_inertial_from_fixed(t, get_body(body))
    return _apply_mount(np.swapaxes(Rf, -1, -2) @ Ri, mount)


def slerp(q0, q1, u) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (w, x, y, z) at fraction u in [0, 1].

    Convention: scalar first, Hamilton; takes the short way (flips q1 if q0.q1 < 0).
    Inputs broadcast: q0, q1 (..., 4), u (...).
    """
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float)
    u = np.asarray(u, float)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    st = np.sin(theta)
    small = st < 1e-9
    st_safe = np.where(small, 1.0, st)
    w0 = np.where(small, 1 - u, np.sin((1 - u) * theta) / st_safe)
    w1 = np.where(small, u, np.sin(u * theta) / st_safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


@dataclass(frozen=True)
class AttitudeTable:
    """Tabulated attitude: quaternions (w, x, y, z) of R_object_from_camera against time.

    Parameters
    ----------
    t_s : (n,) array_like
        Strictly increasing times (s), n >= 2.
    quaternions_wxyz : (n, 4) array_like
        Unit quaternions of R_object_from_camera (normalised on input).
    frame : {"fixed", "inertial"}
        The object frame of the table: body-fixed (default), or inertial (ICRF axes; then
        :meth:`rotation` needs the body and rotates into the fixed frame at each t).

    Convention: scalar-first Hamilton quaternions of an active rotation
    (:func:`monostereo.geometry.rotation.rotation_from_quaternion`); slerp between samples;
    no extrapolation.
    """

    t_s: np.ndarray
    quaternions_wxyz: np.ndarray
    frame: str = "fixed"

    def __post_init__(self):
        t = np.asarray(self.t_s, dtype=float)
        q = np.asarray(self.quaternions_wxyz, dtype=float)
        if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)):
            raise InputError(f"attitude table times have shape {t.shape}: expected n >= 2 finite times (s)")
        if np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0))
            raise InputError(
                f"attitude table times are not strictly increasing at t[{k}] = {float(t[k])!r}, t[{k + 1}] = {float(t[k + 1])!r}: sort them"
            )
        if q.shape != (t.size, 4):
            raise InputError(f"attitude table quaternions have shape {q.shape}: expected ({t.size}, 4) as (w, x, y, z)")
        n = np.linalg.norm(q, axis=-1, keepdims=True)
        if not np.all(np.isfinite(q)) or np.any(n < 1e-12):
            raise InputError("attitude table has a zero or non-finite quaternion: give unit (w, x, y, z)")
        if self.frame not in ("fixed", "inertial"):
            raise InputError(f"attitude table frame = {self.frame!r}: choose 'fixed' or 'inertial'")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "quaternions_wxyz", q / n)

    @classmethod
    def from_rotations(cls, t_s, rotations, frame: str = "fixed") -> "AttitudeTable":
        """A table from rotation matrices (n, 3, 3) R_object_from_camera."""
        return cls(t_s, quaternion_from_rotation(rotations), frame)

    def quaternion(self, t) -> np.ndarray:
        """Slerp-interpolated quaternions (..., 4) at times t (s) inside the table."""
        t = np.asarray(t, dtype=float)
        lo, hi = float(self.t_s[0]), float(self.t_s[-1])
        if not np.all(np.isfinite(t)) or np.any((t < lo) | (t > hi)):
            bad = t[~((t >= lo) & (t <= hi))].ravel()[0] if t.ndim else t
            raise InputError(
                f"t = {float(bad)!r} s is outside the attitude table [{lo!r}, {hi!r}] s: extend the table"
            )
        k = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, self.t_s.size - 2)
        u = (t - self.t_s[k]) / (self.t_s[k + 1] - self.t_s[k])
        return slerp(self.quaternions_wxyz[k], self.quaternions_wxyz[k + 1], u)

    def rotation(self, t, body=None) -> np.ndarray:
        """R_object_from_camera (..., 3, 3) in the body-fixed frame at times t (s)."""
        R = rotation_from_quaternion(self.quaternion(t))
        if self.frame == "inertial":
            if body is None:
                raise InputError("an inertial attitude table needs body= to rotate into the body-fixed frame")
            R = np.swapaxes(R_inertial_from_fixed(t, get_body(body)), -1, -2) @ R
        return R


def attitude(
    law: str,
    r_fixed=None,
    v_fixed=None,
    *,
    t=None,
    mount=None,
    table: AttitudeTable | None = None,
    R_inertial=None,
    body=None,
) -> np.ndarray:
    """R_object_from_camera (..., 3, 3) in the body-fixed frame by the attitude ``law``.

    Parameters
    ----------
    law : {"velocity", "nadir", "inertial", "table"}
        ``velocity``: :func:`velocity_attitude` (the paper's case); ``nadir``:
        :func:`nadir_attitude`; ``inertial``: :func:`inertial_attitude` (needs ``R_inertial``,
        ``t``, ``body``); ``table``: :class:`AttitudeTable` interpolated at ``t`` (``body``
        for an inertial table).
    r_fixed, v_fixed : (..., 3) array_like
        Body-fixed position (m) and velocity (m/s); needed by ``velocity`` and ``nadir``.
    t : float or array_like, optional
        Time(s) (s since J2000.0 TDB for ``inertial``; the table's time scale for ``table``).
    mount : (3, 3), optional
        R_body_from_camera, applied on the right (for ``table`` too).
    table : AttitudeTable, optional
    R_inertial : (3, 3), optional
        R_inertial_from_camera (or _from_body with a mount) for the ``inertial`` law.
    body : Body or str, optional

    Convention: active, R_object_from_camera, object = body-fixed; camera looks along -Z;
    ``R = R_law @ mount``.

    >>> R = attitude("nadir", [0, 0, 2e6], [1e3, 0, 0])
    >>> R[:, 2].tolist()
    [0.0, 0.0, 1.0]
    """
    if law == "velocity":
        if r_fixed is None or v_fixed is None:
            raise InputError("attitude law 'velocity' needs r_fixed and v_fixed")
        return velocity_attitude(r_fixed, v_fixed, mount=mount)
    if law == "nadir":
        if r_fixed is None or v_fixed is None:
            raise InputError("attitude law 'nadir' needs r_fixed and v_fixed")
        return nadir_attitude(r_fixed, v_fixed, mount=mount)
    if law == "inertial":
        if R_inertial is None or t is None or body is None:
            raise InputError("attitude law 'inertial' needs R_inertial (3x3 R_inertial_from_camera), t and body")
        return inertial_attitude(R_inertial, t, body, mount=mount)
    if law == "table":
        if not isinstance(table, AttitudeTable) or t is None:
            raise InputError("attitude law 'table' needs table=AttitudeTable(...) and t")
        return _apply_mount(table.rotation(t, body), mount)
    raise InputError(f"attitude law = {law!r}: choose one of {', '.join(LAWS)}")


def follow_poses(tilt_frame, alpha: float, s1, s2) -> list[Pose]:
    """The paper's one-angle poses (law "follow"): ``Pose(S1, F.T)`` and ``Pose(S2, F.T @ Ry(alpha))``.

    Convention: ``tilt_frame`` F rows = conventional X, Y, Z in object coordinates; the
    camera of frame 1 has the conventional axes (looking down along -Z); a positive alpha
    turns +X towards -Z (docs/conventions.md).

    >>> p1, p2 = follow_poses(np.eye(3), 0.0, [0.0, 0.0, 1.0], [1.0, 0.0, 1.0])
    >>> p2.rotation.tolist() == np.eye(3).tolist()
    True
    """
    F = np.asarray(tilt_frame, float)
    return [Pose(np.asarray(s1, float), F.T), Pose(np.asarray(s2, float), F.T @ ry(alpha))]


def law_poses(law: str, s1, s2, *, tilt=None, velocities=None, times=None, mount=None, R_inertial=None,
              table: AttitudeTable | None = None, body=None, rotations=None) -> list[Pose]:
    """The poses at S1 and S2 (m) by an attitude law other than "follow" (paper §2.4).

    ``velocity`` / ``nadir`` need the velocities: ``velocities`` (2, 3) m/s at S1 and S2 (an
    ephemeris, a TLE), else the curve's (``tilt.velocity_s1``/``_s2``,
    :class:`monostereo.geometry.trajectory.Tilt` with times), else its unit tangents (the
    laws use only the direction). ``inertial`` / ``table`` take the frames' ``times`` (s after
    J2000 TDB / the table's scale). ``source``: the frames' own ``rotations`` (2, 3, 3).

    Convention: R_object_from_camera = R_law @ mount (R_body_from_camera), object frame =
    body-fixed; :func:`attitude`.
    """
    s = np.stack([np.asarray(s1, float), np.asarray(s2, float)])
    if law == "source":  # the frames' own attitude (cube / ISD / SPICE, mount applied)
        return [Pose(s[k], np.asarray(rotations[k], float)) for k in (0, 1)]
    if law in ("velocity", "nadir"):
        if velocities is not None:
            v = np.asarray(velocities, float)
        elif tilt.velocity_s1 is not None and tilt.velocity_s2 is not None:
            v = np.stack([tilt.velocity_s1, tilt.velocity_s2])
        else:
            v = np.stack([tilt.tangent_s1, tilt.tangent_s2])
        R = attitude(law, s, v, mount=mount)
    elif law == "inertial":
        R = attitude("inertial", t=times, R_inertial=R_inertial, body=body, mount=mount)
    else:
        R = attitude(law, t=times, table=table, body=body, mount=mount)
    return [Pose(s[0], R[0]), Pose(s[1], R[1])]
