"""The reconstruction's records on disk, and the cloud as LAZ.

- ``[outputs] cloud_formats = ["las", "laz", "ply"]`` writes ``cloud.laz`` beside ``cloud.las``:
  read back by laspy (its ``lazrs`` backend, an independent LAZ decoder), the LAZ holds the LAS
  file's points exactly (the same scaled integer coordinates, the same extra-bytes fields),
  in fewer bytes; the default writes LAS and PLY only, and a bad list is refused when the job
  is loaded.
- The per-point records of the dense and intersect stages are made on disk as they are
  computed (``pipeline.stages.RecordArrays``): after a run the records the run holds are
  memory maps of the stage folders' ``.npy`` files, no scratch folder is left, and a resume
  from stage 6 on those records writes the same products byte for byte.

Reference: laspy's own reader (the LAS/LAZ specification's decoder) for the clouds; the
uninterrupted run of the same job for the resume. Scene: the default simulated pair
(docs/simulation.md) at 256 px, cut into tiles by a small budget.
"""

from __future__ import annotations

import gc
import hashlib
import json
import warnings
import zlib
from pathlib import Path

import laspy
import numpy as np
import pytest

from monostereo.errors import ConfigError
from monostereo.io.reconstruct_job import load_reconstruct_job
from monostereo.pipeline.demo import write_job_from_manifest
from monostereo.pipeline.reconstruct import reconstruct
from monostereo.pipeline.simulate import simulate_default

SIZE = 256
BUDGET_GB = 0.05  # 4 tiles of the 256 px pair (docs/scale.md)


def _with_outputs(job: Path, text: str, name: str) -> Path:
    body = job.read_text(encoding="utf-8")
    assert "[outputs]" not in body
    out = job.with_name(name)
    out.write_text(body + f"\n[outputs]\n{text}\n", encoding="utf-8")
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("disk_records")
    job = write_job_from_manifest(simulate_default(root / "sim", size=SIZE, seed=3), root / "job.toml")
    with warnings.catch_warnings():  # simulate.terrain.jacksboro_dem leaves matplotlib's sample .npz to the collector
        warnings.simplefilter("ignore", ResourceWarning)
        gc.collect()
    laz_job = _with_outputs(job, 'cloud_formats = ["las", "laz", "ply"]', "job_laz.toml")
    out = root / "out"
    return job, laz_job, out, reconstruct(laz_job, out, memory_gb=BUDGET_GB)


@pytest.mark.slow
def test_the_laz_cloud_holds_the_las_points(run):
    _, _, out, result = run
    assert {"las", "laz", "ply"} <= set(result.summary["products"])
    las, laz = laspy.read(out / "cloud.las"), laspy.read(out / "cloud.laz")
    assert laz.header.are_points_compressed and not las.header.are_points_compressed
    assert len(las.points) == len(laz.points) == result.summary["points"] > 10_000
    for dim in ("X", "Y", "Z"):  # the scaled integers (1 mm): exactly the same points
        assert np.array_equal(np.asarray(las[dim]), np.asarray(laz[dim]))
    np.testing.assert_array_equal(laz.header.scales, las.header.scales)
    np.testing.assert_array_equal(laz.header.offsets, las.header.offsets)
    extra = [d.name for d in las.point_format.extra_dimensions]
    assert set(extra) >= {"sigma_z", "miss_distance", "angle"}
    assert extra == [d.name for d in laz.point_format.extra_dimensions]
    for name in extra:
        assert np.array_equal(np.asarray(las[name]), np.asarray(laz[name]))
    assert (out / "cloud.laz").stat().st_size < 0.8 * (out / "cloud.las").stat().st_size


def test_the_default_clouds_are_las_and_ply_and_a_bad_list_is_refused():
    from monostereo.io.reconstruct_job import OutputsConfig

    assert OutputsConfig().cloud_formats == ["las", "ply"]
    assert OutputsConfig(cloud_formats=["laz"]).cloud_formats == ["laz"]
    for bad in ([], ["las", "las"], ["xyz"]):
        with pytest.raises(ValueError, match="cloud_formats"):
            OutputsConfig(cloud_formats=bad)


@pytest.mark.slow
def test_a_bad_cloud_format_in_a_job_file_is_a_config_error(run):
    job = _with_outputs(run[0], 'cloud_formats = ["e57"]', "job_bad.toml")
    with pytest.raises(ConfigError, match="cloud_formats"):
        load_reconstruct_job(job)


@pytest.mark.slow
def test_the_records_are_memory_maps_of_the_stage_files(run):
    _, _, out, result = run
    assert result.summary["dense_tiles"]["count"] > 1
    dense, inter = result.records["dense"], result.records["intersect"]
    for name, rec, fields in (("05_dense", dense, ("colrow1", "colrow2", "confidence")),
                              ("06_intersect", inter, ("xyz", "covariance", "miss", "angle", "flags",
                                                       "alpha_sensitivity"))):
        meta = json.loads((out / "stages" / name / "meta.json").read_text())
        for f in fields:
            a = getattr(rec, f)
            assert isinstance(a, np.memmap), (name, f)
            assert np.array_equal(np.load(out / "stages" / name / f"{f}.npy"), a)  # the file moved in
            # its CRC, read back from the file block by block, is the array's (zlib over its bytes)
            assert meta["_crc32"][f] == zlib.crc32(np.ascontiguousarray(a).tobytes())
    assert len(dense.colrow1) == len(inter.xyz) == result.summary["dense_matches"]
    assert not [p.name for p in (out / "stages").iterdir() if p.name.startswith(".")]  # no scratch left


@pytest.mark.slow
def test_a_resume_from_the_intersect_stage_on_the_disk_records_gives_the_same_products(run):
    _, laz_job, out, _ = run
    files = ("dem.tif", "dem_sigma.tif", "dem_count.tif", "cloud.las", "cloud.laz", "cloud.ply")
    before = {f: hashlib.sha256((out / f).read_bytes()).hexdigest() for f in files}
    again = reconstruct(laz_job, out, start=6, memory_gb=BUDGET_GB)
    assert again.summary["stages_reused"] == ["load", "tilt", "tiepoints", "refine", "dense"]
    assert {f: hashlib.sha256((out / f).read_bytes()).hexdigest() for f in files} == before
