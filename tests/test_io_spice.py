"""SPICE kernels: the simulator's truth written as SPK 13 / CK 3 and read back through SPICE.

Reference: the NAIF toolkit itself (spiceypy's spkezr / pxform read the binary kernels
monostereo wrote with spkw13 / ckw03); the truth is a two-body lunar orbit
(monostereo.orbit.propagate_kepler) and a camera turning at a constant rate (which CK type 3's
linear quaternion interpolation reproduces exactly between samples).
"""

from __future__ import annotations

import numpy as np
import pytest

from monostereo.errors import ConfigError, DataError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.rotation import axis_angle_from_rotation, rotation_from_axis_angle, rx
from monostereo.io.spice import default_kernels, spice_states, utc_to_et, write_truth_kernels
from monostereo.orbit import propagate_kepler

MU_MOON = 4.9028e12
ET0 = -896956456.5737  # the Apollo 15 frame AS15-M-0297
W = 1.1e-3  # rad/s, the camera's turn rate (about one axis)
AXIS = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


def _truth(t):
    r0 = np.array([1856.5e3, 0.0, 0.0])
    v0 = np.array([0.0, 1625.0, 80.0])
    r, v = propagate_kepler(r0, v0, np.asarray(t) - ET0, MU_MOON)
    R = rotation_from_axis_angle(AXIS, W * (np.asarray(t) - ET0)) @ rx(np.pi)
    return r, v, R


@pytest.fixture(scope="module")
def kernels(tmp_path_factory):
    out = tmp_path_factory.mktemp("truth")
    t = ET0 + np.arange(-60.0, 61.0, 2.0)
    r, v, R = _truth(t)
    paths = write_truth_kernels(out, et=t, position_m=r, velocity_m_s=v, R_frame_from_camera=R,
                                av_rad_s=np.tile(AXIS * W, (len(t), 1)))
    return paths


def test_spk_ck_round_trip(kernels):
    """Read back through SPICE (abcorr NONE, J2000): positions within 1 mm and rotations within
    1e-9 rad of the truth, at the samples and between them."""
    t = ET0 + np.array([-60.0, -31.3, -0.7, 0.0, 12.25, 59.0])
    st = spice_states([*default_kernels(), kernels["meta"]], spacecraft="MONOSTEREO_SC", body="MOON", times_et=t,
                      instrument="MONOSTEREO_CAM", body_frame="J2000", abcorr="NONE")
    r, v, R = _truth(t)
    assert np.abs(st.position_m - r).max() < 1e-3
    assert np.abs(st.velocity_m_s - v).max() < 1e-6
    dR = np.einsum("nji,njk->nik", st.R_fixed_from_instrument, R)
    _, ang = axis_angle_from_rotation(dR)
    assert ang.max() < 1e-9


def test_body_fixed_and_aberration(kernels):
    """In IAU_MOON (pck00009) the state turns with the Moon; with LT+S (DE421 from the
    skyfield-data wheel, offline) the position moves by about the stellar aberration angle
    (observer speed relative to the solar system barycentre, ~30 km/s, over c: 1e-4 rad) times
    the range, plus the spacecraft's motion in the light time: 50-250 m here."""
    t = ET0 + np.array([0.0])
    fixed = spice_states([*default_kernels(), kernels["meta"]], spacecraft="MONOSTEREO_SC", body="MOON", times_et=t,
                         abcorr="NONE")
    corr = spice_states([*default_kernels(), kernels["meta"]], spacecraft="MONOSTEREO_SC", body="MOON", times_et=t,
                        abcorr="LT+S")
    assert fixed.body_frame == "IAU_MOON"
    r, _, _ = _truth(t)
    assert abs(np.linalg.norm(fixed.position_m) - np.linalg.norm(r)) < 1e-3
    assert angle_between(fixed.position_m[0], r[0]) > 1e-3  # the fixed frame is not J2000
    d = np.linalg.norm(corr.position_m - fixed.position_m)
    rng = np.linalg.norm(r[0])
    assert 0.25 * 30e3 / 299792458.0 * rng < d < 1.3 * (31e3 / 299792458.0 * rng + 1.7e3 * corr.light_time_s[0])
    assert 0 < corr.light_time_s[0] < 0.01


def test_utc_to_et_apollo():
    """1971-07-31T01:25:02.243 UTC (the cube's StartTime) is ET -896956456.57 s (its tables)."""
    assert abs(utc_to_et("1971-07-31T01:25:02.243") - ET0) < 0.01


def test_bad_spice_input(kernels, tmp_path):
    """Missing kernel, unknown spacecraft and instrument names, and a time outside the SPK's
    coverage: typed errors naming the key and the fix."""
    k = [*default_kernels(), kernels["meta"]]
    with pytest.raises(ConfigError, match="does not exist"):
        spice_states([tmp_path / "missing.bsp"], spacecraft="X", body="MOON", times_et=[ET0])
    with pytest.raises(ConfigError, match="spacecraft = 'NO_SUCH_SC'"):
        spice_states(k, spacecraft="NO_SUCH_SC", body="MOON", times_et=[ET0])
    with pytest.raises(ConfigError, match="instrument = 'NO_SUCH_CAM'"):
        spice_states(k, spacecraft="MONOSTEREO_SC", body="MOON", times_et=[ET0], instrument="NO_SUCH_CAM")
    with pytest.raises(DataError, match="outside the kernels' coverage"):
        spice_states(k, spacecraft="MONOSTEREO_SC", body="MOON", times_et=[ET0 + 3600.0], abcorr="NONE")
