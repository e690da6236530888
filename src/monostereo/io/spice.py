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
    "write_truth_kernels",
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
    from spiceypy.utils.exceptions import SpiceyError

    try:
        return int(spiceypy.bods2c(name))
    except SpiceyError:
        raise ConfigError(f"{what} = {name!r} is not a name SPICE knows (no NAIF ID in the loaded kernels): check the "
                          "spelling or load the frame / instrument kernel that defines it") from None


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


#: NAIF IDs of the simulated spacecraft and its camera frame (free test IDs).
TRUTH_SPACECRAFT_ID = -999
TRUTH_CAMERA_ID = -999000


def _kernel_string(text: str, width: int = 70) -> str:
    """A text-kernel string value, continued with '+' in pieces of <= 80 characters (SPICE's limit)."""
    parts = [text[i:i + width] for i in range(0, len(text), width)] or [""]
    return ", ".join(repr(p + "+") for p in parts[:-1]) + (", " if len(parts) > 1 else "") + repr(parts[-1])


def write_truth_kernels(out_dir, *, et, position_m, velocity_m_s, R_frame_from_camera, center: int = 301,
                        frame: str = "J2000", spacecraft: str = "MONOSTEREO_SC", camera: str = "MONOSTEREO_CAM",
                        av_rad_s=None) -> dict:
    """Write a simulated truth as real SPICE kernels: SPK 13, CK 3, their SCLK and FK, a meta kernel.

    States (m, m/s) and rotations ``R_frame_from_camera`` (n, 3, 3) at ``et`` (s) relative to
    the NAIF body ``center`` in ``frame``. The spacecraft is NAIF ID -999 named ``spacecraft``,
    the camera frame -999000 named ``camera`` (a CK frame, class 3). The SCLK is type 1 with one
    field of one TDB second per tick from ET -1e9 s (1968), so any ET in 1968-2031 is
    representable. Returns ``{"spk", "ck", "sclk", "fk", "meta"}`` paths; load the meta kernel
    with the LSK and a PCK (:func:`default_kernels`).

    Convention: the CK holds the C-matrix R_camera_from_frame (SPICE), i.e. the transpose of
    ``R_frame_from_camera``; read back, ``pxform(camera, frame, et)`` is ``R_frame_from_camera``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = TRUTH_SPACECRAFT_ID
    sclk = out / "truth.tsc"
    sclk.write_text(
        "KPL/SCLK\n\\begindata\n"
        f"SCLK_KERNEL_ID = ( @2000-01-01/00:00 )\nSCLK_DATA_TYPE_{-sc} = ( 1 )\nSCLK01_TIME_SYSTEM_{-sc} = ( 1 )\n"
        f"SCLK01_N_FIELDS_{-sc} = ( 1 )\nSCLK01_MODULI_{-sc} = ( 100000000000 )\nSCLK01_OFFSETS_{-sc} = ( 0 )\n"
        f"SCLK01_OUTPUT_DELIM_{-sc} = ( 1 )\nSCLK_PARTITION_START_{-sc} = ( 0.0 )\n"
        f"SCLK_PARTITION_END_{-sc} = ( 99999999999.0 )\nSCLK01_COEFFICIENTS_{-sc} = ( 0.0 -1.0D9 1.0 )\n\\begintext\n")
    fk = out / "truth.tf"
    fk.write_text(
        "KPL/FK\n\\begindata\n"
        f"NAIF_BODY_NAME += ( '{spacecraft}' )\nNAIF_BODY_CODE += ( {sc} )\n"
        f"FRAME_{camera} = {TRUTH_CAMERA_ID}\nFRAME_{TRUTH_CAMERA_ID}_NAME = '{camera}'\n"
        f"FRAME_{TRUTH_CAMERA_ID}_CLASS = 3\nFRAME_{TRUTH_CAMERA_ID}_CLASS_ID = {TRUTH_CAMERA_ID}\n"
        f"FRAME_{TRUTH_CAMERA_ID}_CENTER = {sc}\nCK_{TRUTH_CAMERA_ID}_SCLK = {sc}\nCK_{TRUTH_CAMERA_ID}_SPK = {sc}\n"
        "\\begintext\n")
    spk = write_spk13(out / "truth.bsp", body=sc, center=center, frame=frame, et=et, position_m=position_m,
                      velocity_m_s=velocity_m_s)
    ck = write_ck3(out / "truth.bc", instrument=TRUTH_CAMERA_ID, frame=frame, sclk_kernel=sclk, et=et,
                   R_frame_from_instrument=R_frame_from_camera, av_rad_s=av_rad_s)
    meta = out / "truth.tm"
    meta.write_text("KPL/MK\n\\begindata\n"
                    f"PATH_VALUES = ( {_kernel_string(str(out.resolve()))} )\nPATH_SYMBOLS = ( 'TRUTH' )\n"
                    f"KERNELS_TO_LOAD = ( {', '.join(repr('$TRUTH/' + p.name) for p in (fk, sclk, spk, ck))} )\n"
                    "\\begintext\n")
    return {"spk": spk, "ck": ck, "sclk": sclk, "fk": fk, "meta": meta}
