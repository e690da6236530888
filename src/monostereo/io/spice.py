"""SPICE kernels through spiceypy: states and pointing at frame times; writing SPK / CK.

A job's ``[trajectory] spice = { kernels = [...] | meta_kernel = "...", spacecraft, instrument,
body }`` is read by :func:`spice_states`: the spacecraft's position and velocity relative to
the body in the body's fixed frame, and the instrument frame's rotation into it, at each
frame time. The aberration correction is named (``abcorr``, default ``"LT+S"``: light time
and stellar aberration, what ISIS's spiceinit tables hold; ``"NONE"`` for geometric states).
With ``LT+S`` the pointing is taken at the light-time-corrected epoch of the body
(``et - lt``) for the body frame, as SPICE's ``spkezr`` does for the state.

The planetary ephemeris DE421 ships in the ``skyfield-data`` wheel (:func:`de421_path`); with
``data/naif-kernels/naif0012.tls`` and ``pck00009.tpc`` SPICE then runs offline.

Writing: :func:`write_spk13` (SPK type 13, Hermite with unequal steps: spiceypy ``spkw13``)
and :func:`write_ck3` (CK type 3, linear interpolation of the quaternions with angular
velocities: ``ckw03``), so that a simulator's truth can be read back through SPICE.

Convention: SPICE ET (TDB s after J2000); km / km s^-1 in SPICE, m / m s^-1 returned;
``pxform(inst_frame, body_frame)`` is R_fixed_from_instrument (the instrument frame's axes in
the body-fixed frame); SPICE quaternions are scalar first, ``q2m(q)`` = R_to_from_from.
"""

from __future__ import annotations

import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monostereo.errors import ConfigError, DataError

__all__ = [
    "SpiceStates",
    "spice_states",
    "furnished",
    "de421_path",
    "default_kernels",
    "utc_to_et",
    "write_spk13",
    "write_ck3",
    "ABERRATION_CORRECTIONS",
]

ABERRATION_CORRECTIONS = ("NONE", "LT", "LT+S", "CN", "CN+S")

#: SPICE's kernel pool is global: one user at a time.
_LOCK = threading.RLock()


def de421_path() -> Path:
    """The DE421 SPK inside the ``skyfield-data`` wheel (planets, the Moon; 1900-2050)."""
    import skyfield_data

    p = Path(skyfield_data.__file__).parent / "data" / "de421.bsp"
    if not p.is_file():
        raise DataError(f"DE421 is not at {str(p)!r}: reinstall the skyfield-data package")
    return p


def _repo_data() -> Path:
    return Path(__file__).resolve().parents[3] / "data" / "naif-kernels"


def default_kernels() -> list[Path]:
    """Leap seconds + body constants (the project's ``data/naif-kernels``) + DE421."""
    d = _repo_data()
    return [d / "naif0012.tls", d / "pck00009.tpc", de421_path()]


def _spice_error(exc) -> str:
    text = str(exc).strip().splitlines()
    short = [t.strip() for t in text if t.strip() and not t.strip().startswith("=")]
    return " ".join(short[:3])[:400]


@contextmanager
def furnished(kernels):
    """Load kernels (paths) into SPICE for the block, then unload them (thread-safe)."""
    import spiceypy
    from spiceypy.utils.exceptions import SpiceyError

    paths = [Path(k) for k in kernels]
    for k in paths:
        if not k.is_file():
            raise ConfigError(f"SPICE kernel {str(k)!r} does not exist: check the path in trajectory.spice.kernels "
                              "(relative to the job file)")
    with _LOCK:
        loaded = []
        try:
            for k in paths:
                try:
                    spiceypy.furnsh(str(k))
                except SpiceyError as exc:
                    raise ConfigError(f"SPICE cannot load kernel {str(k)!r}: {_spice_error(exc)}") from None
                loaded.append(k)
            yield
        finally:
            for k in reversed(loaded):
                spiceypy.unload(str(k))


def utc_to_et(utc: str, kernels=None) -> float:
    """SPICE ET (s) of a UTC time string (``str2et``), with the project's leap-second kernel."""
    import spiceypy
    from spiceypy.utils.exceptions import SpiceyError

    with furnished(kernels or [_repo_data() / "naif0012.tls"]):
        try:
            return float(spiceypy.str2et(utc))
        except SpiceyError as exc:
            raise DataError(f"time {utc!r}: SPICE str2et fails: {_spice_error(exc)}") from None


@dataclass(frozen=True)
class SpiceStates:
    """States and pointing read through SPICE at times ``et`` (SI, body-fixed).

    ``R_fixed_from_instrument`` (n, 3, 3) is the instrument frame in the body-fixed frame
    (None without an instrument); ``light_time_s`` (n,) of the spacecraft-body vector.
    """

    et: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    R_fixed_from_instrument: np.ndarray | None
    light_time_s: np.ndarray
    body_frame: str
    abcorr: str


def _code(name: str, what: str) -> int:
    import spiceypy

    code, found = spiceypy.bods2c(name)
    if not found:
        raise ConfigError(f"{what} = {name!r} is not a name SPICE knows (no NAIF ID in the loaded kernels): check the "
                          "spelling or load the frame / instrument kernel that defines it")
    return int(code)


def spice_states(kernels, *, spacecraft: str, body: str, times_et, instrument: str | None = None,
                 body_frame: str | None = None, abcorr: str = "LT+S", source: str = "trajectory.spice") -> SpiceStates:
    """Positions, velocities (and the instrument's pointing) at ``times_et`` through SPICE.

    Parameters
    ----------
    kernels : list of paths
        Every kernel to load (SPK, CK, SCLK, FK, IK, LSK, PCK); a meta kernel is a path too.
    spacecraft, body : str
        SPICE names (or NAIF IDs as text) of the observer and the target.
    times_et : array_like
        ET (s).
    instrument : str, optional
        The instrument's frame name (e.g. ``"A15_METRIC"``): its rotation into ``body_frame``.
    body_frame : str, optional
        Default ``IAU_<BODY>``.
    abcorr : str
        SPICE aberration correction of the state (one of :data:`ABERRATION_CORRECTIONS`).

    Raises
    ------
    ConfigError
        A missing kernel, an unknown name, an unknown aberration correction.
    DataError
        A time outside a kernel's coverage (SPICE's message named).
    """
    import spiceypy
    from spiceypy.utils.exceptions import SpiceyError

    if abcorr not in ABERRATION_CORRECTIONS:
        raise ConfigError(f"{source}.abcorr = {abcorr!r}: give one of {', '.join(ABERRATION_CORRECTIONS)}")
    t = np.atleast_1d(np.asarray(times_et, float))
    with furnished(kernels):
        _code(spacecraft, f"{source}.spacecraft")
        _code(body, f"{source}.body")
        frame = body_frame or f"IAU_{body.upper()}"
        if instrument is not None:
            try:
                spiceypy.namfrm(instrument) or _code(instrument, f"{source}.instrument")
            except SpiceyError:
                pass
            if not spiceypy.namfrm(instrument):
                raise ConfigError(f"{source}.instrument = {instrument!r} is not a frame SPICE knows: load its frame "
                                  "kernel (FK/IK) or check the name (e.g. 'A15_METRIC')")
        pos, vel, lts, rots = [], [], [], []
        for et in t:
            try:
                state, lt = spiceypy.spkezr(spacecraft, float(et), frame, abcorr, body)
            except SpiceyError as exc:
                raise DataError(f"{source}: no state of {spacecraft!r} relative to {body!r} at ET {float(et)!r} s "
                                f"({spiceypy.et2utc(float(et), 'ISOC', 3)} TDB-UTC): {_spice_error(exc)}; the time "
                                "is outside the kernels' coverage or a kernel is missing") from None
            pos.append(np.asarray(state[:3]) * 1e3)
            vel.append(np.asarray(state[3:]) * 1e3)
            lts.append(lt)
            if instrument is not None:
                try:
                    # the instrument at the observation time, the body frame at the light-time-corrected epoch
                    R = spiceypy.pxfrm2(instrument, frame, float(et), float(et - lt)) if abcorr != "NONE" else \
                        spiceypy.pxform(instrument, frame, float(et))
                except SpiceyError as exc:
                    raise DataError(f"{source}: no pointing of {instrument!r} at ET {float(et)!r} s: "
                                    f"{_spice_error(exc)}; the time is outside the CK's coverage or the CK/SCLK "
                                    "is missing") from None
                rots.append(np.asarray(R))
    return SpiceStates(t, np.array(pos), np.array(vel), np.array(rots) if rots else None, np.array(lts), frame, abcorr)


def write_spk13(path, *, body: int, center: int, frame: str, et, position_m, velocity_m_s, degree: int = 7,
                segment_id: str = "monostereo truth") -> Path:
    """Write an SPK of type 13 (Hermite, unequal steps) with states (m, m/s) at ``et`` (s).

    ``body`` / ``center`` are NAIF IDs; ``frame`` the states' frame (e.g. ``"J2000"`` or
    ``"IAU_MOON"``). Returns the path (written atomically).
    """
    import spiceypy

    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    if tmp.exists():
        tmp.unlink()
    t = np.asarray(et, float)
    states = np.concatenate([np.asarray(position_m, float), np.asarray(velocity_m_s, float)], axis=1) * 1e-3
    with _LOCK:
        h = spiceypy.spkopn(str(tmp), "monostereo", 0)
        try:
            spiceypy.spkw13(h, body, center, frame, float(t[0]), float(t[-1]), segment_id, degree, len(t),
                            states.tolist(), t.tolist())
        finally:
            spiceypy.spkcls(h)
    os.replace(tmp, p)
    return p


def write_ck3(path, *, instrument: int, frame: str, sclk_kernel, et, R_frame_from_instrument, av_rad_s=None,
              segment_id: str = "monostereo truth") -> Path:
    """Write a CK of type 3 (one interpolation interval) of the rotations at ``et`` (s).

    ``R_frame_from_instrument`` (n, 3, 3): the instrument's axes in ``frame``; SPICE stores
    its C-matrix ``R_instrument_from_frame`` (the transpose) as the quaternion. ``sclk_kernel``
    must be loaded for the ET -> encoded SCLK conversion (``sce2c`` of the instrument's
    spacecraft, ID ``instrument // 1000``). Returns the path (written atomically).
    """
    import spiceypy

    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    if tmp.exists():
        tmp.unlink()
    R = np.asarray(R_frame_from_instrument, float)
    sc = int(instrument) // 1000 if int(instrument) < -999 else int(instrument)
    t = np.asarray(et, float)
    with _LOCK, furnished([sclk_kernel]):
        sclk = [spiceypy.sce2c(sc, float(x)) for x in t]
        quats = [spiceypy.m2q(np.ascontiguousarray(r.T)) for r in R]
        avs = np.zeros((len(t), 3)) if av_rad_s is None else np.asarray(av_rad_s, float)
        h = spiceypy.ckopn(str(tmp), "monostereo", 0)
        try:
            spiceypy.ckw03(h, sclk[0], sclk[-1], int(instrument), frame, av_rad_s is not None, segment_id, len(t),
                           sclk, np.asarray(quats).tolist(), avs.tolist(), 1, [sclk[0]])
        finally:
            spiceypy.ckcls(h)
    os.replace(tmp, p)
    return p
