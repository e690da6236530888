"""Point clouds through real laspy (LAS 1.4, point format 6) and plyfile; atomic writes.

Reference: ASPRS LAS Specification 1.4 R15 (2019): scaled 32-bit integer coordinates,
extra bytes (section 2.5), the OGC WKT coordinate system VLR (record 2112) with the WKT
bit of the global encoding set.
"""

from __future__ import annotations

import laspy
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from plyfile import PlyData
from pyproj import CRS

from monostereo.errors import DataError, InputError
from monostereo.io.cloud import LAS_SCALE_M, point_fields, read_las, read_ply, write_las, write_ply
from monostereo.io.raster import local_engineering_crs
from monostereo.units import MILLIMETRE

MOON = CRS.from_user_input("IAU_2015:30100")


def _cloud(n=500, seed=0, extent=20e3):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-extent, extent, (n, 3))
    xyz[:, 2] *= 0.05
    a = rng.normal(size=(n, 3, 3)) * 0.3
    cov = a @ np.swapaxes(a, 1, 2)  # symmetric positive semi-definite, m^2
    return xyz, cov, rng.uniform(0, 2, n), rng.uniform(0.01, 0.3, n)


def test_las_round_trip_fields_and_crs(tmp_path):
    xyz, cov, miss, angle = _cloud()
    flags = np.arange(len(xyz)) % 3
    p = write_las(tmp_path / "c.las", xyz, sigma=cov, miss=miss, angle=angle, crs=MOON, flags=flags.astype(np.int32))
    las = laspy.read(p)  # read with plain laspy
    assert str(las.header.version) == "1.4" and las.header.point_format.id == 6
    np.testing.assert_array_equal(las.header.scales, [LAS_SCALE_M] * 3)
    assert las.header.global_encoding.wkt
    assert las.header.parse_crs().equals(MOON)
    assert list(las.point_format.extra_dimension_names) == [
        "sigma_x", "sigma_y", "sigma_z", "miss_distance", "angle", "flags",
    ]  # fmt: skip
    c = read_las(p)
    assert len(c) == len(xyz) and c.crs.equals(MOON)
    assert np.abs(c.xyz - xyz).max() <= 0.5 * MILLIMETRE + 1e-9
    np.testing.assert_allclose(c.fields["sigma_z"], np.sqrt(cov[:, 2, 2]), rtol=1e-6)
    np.testing.assert_allclose(c.fields["sigma_x"], np.sqrt(cov[:, 0, 0]), rtol=1e-6)
    np.testing.assert_allclose(c.fields["miss_distance"], miss, rtol=1e-6)
    np.testing.assert_allclose(c.fields["angle"], angle, rtol=1e-6)
    np.testing.assert_array_equal(c.fields["flags"], flags)


def test_las_with_local_engineering_crs(tmp_path):
    crs = local_engineering_crs("Moon product frame at 0N 0E")
    xyz, _, _, _ = _cloud(50)
    c = read_las(write_las(tmp_path / "c.las", xyz, sigma=np.full((50, 3), 0.25), crs=crs))
    assert c.crs.name == crs.name and c.crs.type_name == "Engineering CRS"
    np.testing.assert_allclose(c.fields["sigma_y"], 0.25)


def test_las_coarser_scale_only_for_planet_sized_extent(tmp_path):
    """Planet-centred Mars coordinates (+-3400 km) do not fit 1 mm in int32: 1 cm is used."""
    xyz, _, _, _ = _cloud(100, extent=3.4e6)
    las = laspy.read(write_las(tmp_path / "mars.las", xyz))
    assert las.header.scales[0] == 0.01
    assert np.abs(las.x - xyz[:, 0]).max() <= 5 * MILLIMETRE + 1e-6
    assert las.header.scales[2] == LAS_SCALE_M  # z spans 340 km: still 1 mm


def test_ply_round_trip_exact_and_crs_comment(tmp_path):
    xyz, cov, miss, angle = _cloud()
    p = write_ply(tmp_path / "c.ply", xyz, sigma=cov, miss=miss, angle=angle, crs=MOON)
    ply = PlyData.read(str(p))  # read with plain plyfile
    v = ply["vertex"].data
    assert v.dtype["x"] == np.dtype("<f8") and v.dtype["sigma_z"] == np.dtype("<f4")
    assert any(c.startswith("crs_wkt ") for c in ply.comments)
    c = read_ply(p)
    np.testing.assert_array_equal(c.xyz, xyz)
    assert c.crs.equals(MOON)
    np.testing.assert_allclose(c.fields["sigma_y"], np.sqrt(cov[:, 1, 1]), rtol=1e-6)
    assert set(c.fields) == {"sigma_x", "sigma_y", "sigma_z", "miss_distance", "angle"}


def test_ply_ascii(tmp_path):
    xyz, _, miss, _ = _cloud(5)
    p = write_ply(tmp_path / "c.ply", xyz, miss=miss, binary=False)
    assert p.read_text().startswith("ply\nformat ascii 1.0\n")
    c = read_ply(p)
    np.testing.assert_allclose(c.xyz, xyz, rtol=1e-15)
    assert c.crs is None


@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 40), st.just(3)), elements=st.floats(-1e6, 1e6)))
def test_property_round_trips(tmp_path_factory, xyz):
    """PLY keeps float64 exactly; LAS within half its scale (0.5 mm)."""
    d = tmp_path_factory.mktemp("cloud")
    np.testing.assert_array_equal(read_ply(write_ply(d / "p.ply", xyz)).xyz, xyz)
    assert np.abs(read_las(write_las(d / "p.las", xyz)).xyz - xyz).max() <= 0.5 * MILLIMETRE + 1e-9


def test_bad_inputs_raise_input_error(tmp_path):
    xyz, _, _, _ = _cloud(10)
    bad = xyz.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="index 3"):
        write_las(tmp_path / "a.las", bad)
    with pytest.raises(InputError, match=r"expected \(N, 3\)"):
        write_ply(tmp_path / "a.ply", xyz[:, :2])
    with pytest.raises(InputError, match="sigma has shape"):
        write_las(tmp_path / "a.las", xyz, sigma=np.ones(10))
    with pytest.raises(InputError, match="not allowed"):
        write_ply(tmp_path / "a.ply", xyz, intensity=np.ones(10))
    with pytest.raises(InputError, match=r"miss_distance has shape"):
        point_fields(10, miss=np.ones(9))
    assert list(tmp_path.iterdir()) == []


def test_unreadable_clouds_raise_data_error(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        read_las(tmp_path / "none.las")
    (tmp_path / "bad.las").write_bytes(b"not a las file at all")
    with pytest.raises(DataError, match="bad.las"):
        read_las(tmp_path / "bad.las")
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(DataError, match="bad.ply"):
        read_ply(tmp_path / "bad.ply")


def test_failed_las_write_leaves_nothing(tmp_path, monkeypatch):
    """An exception in the middle of laspy's write (half the bytes out) leaves no file."""

    def half_then_fail(self, stream, *args, **kwargs):
        stream.write(b"LASF" + b"\0" * 100)
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(laspy.LasData, "write", half_then_fail)
    xyz, _, _, _ = _cloud(10)
    with pytest.raises(OSError, match="simulated"):
        write_las(tmp_path / "c.las", xyz)
    assert list(tmp_path.iterdir()) == []


def test_failed_ply_write_keeps_previous_file(tmp_path, monkeypatch):
    xyz, _, _, _ = _cloud(10)
    p = write_ply(tmp_path / "c.ply", xyz)
    before = p.read_bytes()

    def fail(self, stream):
        stream.write(b"ply\n")
        raise OSError("simulated")

    monkeypatch.setattr(PlyData, "write", fail)
    with pytest.raises(OSError):
        write_ply(p, xyz * 2)
    assert p.read_bytes() == before and [x.name for x in tmp_path.iterdir()] == ["c.ply"]
