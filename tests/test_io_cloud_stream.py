"""Chunked LAS/LAZ writing (io.cloud.LasStream): what laspy reads back is what was written.

Reference: laspy (an independent LAS/LAZ reader, lazrs backend for LAZ) and the one-shot
:func:`write_las` of the same points; tolerances in the LAS resolution (1 mm).
"""

from __future__ import annotations

import laspy
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo.errors import InputError
from monostereo.io.cloud import LAS_SCALE_M, LasStream, read_las, write_las
from monostereo.io.raster import local_engineering_crs

FIELDS = {"sigma_z": np.float32, "flags": np.int32}


def _chunks(rng, sizes):
    for n in sizes:
        xyz = rng.uniform([-5e3, -5e3, -2e3], [5e3, 5e3, 2e3], (n, 3))
        yield xyz, {"sigma_z": rng.uniform(0, 50, n).astype(np.float32), "flags": rng.integers(0, 8, n).astype(np.int32)}


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_chunks_read_back_as_one_cloud(tmp_path, suffix):
    rng = np.random.default_rng(3)
    chunks = list(_chunks(rng, [1000, 0, 2500, 7]))
    path = tmp_path / f"cloud{suffix}"
    with LasStream(path, fields=FIELDS, offsets=[0, 0, 0], crs=local_engineering_crs("test")) as cloud:
        for xyz, f in chunks:
            cloud.write(xyz, **f)
    las = laspy.read(path)
    xyz = np.concatenate([c[0] for c in chunks])
    got = np.column_stack([las.x, las.y, las.z])
    assert len(las.points) == len(xyz) == cloud.count
    assert np.max(np.abs(got - xyz)) <= LAS_SCALE_M / 2 + 1e-9
    assert np.array_equal(np.asarray(las.flags), np.concatenate([c[1]["flags"] for c in chunks]))
    assert las.header.parse_crs() is not None
    assert np.allclose(las.header.mins, xyz.min(axis=0), atol=LAS_SCALE_M)  # the header bounds are updated


def test_stream_equals_the_one_shot_writer(tmp_path):
    rng = np.random.default_rng(5)
    xyz, f = next(_chunks(rng, [4000]))
    write_las(tmp_path / "one.las", xyz, flags=f["flags"], sigma_z=f["sigma_z"])
    with LasStream(tmp_path / "two.las", fields={"flags": np.int32, "sigma_z": np.float32}, offsets=[0, 0, 0]) as c:
        c.write(xyz[:1500], flags=f["flags"][:1500], sigma_z=f["sigma_z"][:1500])
        c.write(xyz[1500:], flags=f["flags"][1500:], sigma_z=f["sigma_z"][1500:])
    a, b = read_las(tmp_path / "one.las"), read_las(tmp_path / "two.las")
    assert np.max(np.abs(a.xyz - b.xyz)) <= LAS_SCALE_M
    assert np.array_equal(a.fields["flags"], b.fields["flags"])


def test_a_failed_stream_leaves_no_file_and_no_temporary(tmp_path):
    path = tmp_path / "cloud.las"
    with pytest.raises(InputError, match="differ from the stream"):
        with LasStream(path, fields=FIELDS, offsets=[0, 0, 0]) as cloud:
            cloud.write(np.zeros((3, 3)), sigma_z=np.zeros(3))
    assert list(tmp_path.iterdir()) == []


def test_points_beyond_the_offsets_range_are_refused(tmp_path):
    with pytest.raises(InputError, match="choose offsets nearer"):
        with LasStream(tmp_path / "c.las", fields={}, offsets=[0, 0, 0]) as cloud:
            cloud.write([[3.0e6, 0.0, 0.0]])
    with pytest.raises(InputError, match=r"\.las or \.laz"):
        LasStream(tmp_path / "c.xyz", fields={}, offsets=[0, 0, 0])


@settings(max_examples=25, deadline=None)
@given(sizes=st.lists(st.integers(0, 300), min_size=1, max_size=5), seed=st.integers(0, 2**32 - 1))
def test_any_chunking_round_trips(tmp_path_factory, sizes, seed):
    rng = np.random.default_rng(seed)
    chunks = list(_chunks(rng, sizes))
    path = tmp_path_factory.mktemp("s") / "c.laz"
    with LasStream(path, fields=FIELDS, offsets=[10, -20, 0]) as cloud:
        for xyz, f in chunks:
            cloud.write(xyz, **f)
    las = laspy.read(path)
    xyz = np.concatenate([c[0] for c in chunks]) if sum(sizes) else np.zeros((0, 3))
    assert len(las.points) == len(xyz)
    if len(xyz):
        assert np.max(np.abs(np.column_stack([las.x, las.y, las.z]) - xyz)) <= LAS_SCALE_M / 2 + 1e-9
