"""The memory budget of the whole run: a 4096 x 4096 pair at one match per pixel with
``--memory-gb 1`` keeps the peak resident memory of a fresh process under the budget plus a
stated allowance, while its per-point records alone (dense and intersect, on disk) are larger
than the budget: they are made on disk as they are computed and read chunk by chunk
(``pipeline.stages.RecordArrays``), not held.

The peak is the kernel's (``resource.getrusage(RUSAGE_SELF).ru_maxrss`` of the child process
at its end; measured, not estimated; it counts the record files' pages mapped in the process
too). Allowance: the child's own peak before the run (the interpreter and its libraries: numpy,
numba, OpenCV, GDAL, laspy; measured in the child just before ``reconstruct``) plus 0.3 GB for
what the budget's model does not count: the allocator's free lists, GDAL's block cache, thread
stacks, and the work on whole DEM grids (4.2 M cells here: the ortho and lon/lat DEM writers,
which run beside the report's truth comparison). Measured: peaks of 1.24 and 1.41 GB with 0.25
GB before the run (docs/scale.md). The scene: the default simulated Moon pair (docs/simulation.md) at 4096 px, rendered
with one sample per pixel (cheap).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from monostereo.pipeline.demo import write_job_from_manifest
from monostereo.pipeline.simulate import simulate_default

SIZE = 4096
BUDGET_GB = 1.0
ALLOWANCE_GB = 0.3

_CHILD = """
import json, resource, sys
from monostereo.pipeline.reconstruct import reconstruct
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
r = reconstruct(sys.argv[1], sys.argv[2], memory_gb=float(sys.argv[3]))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"before": before, "peak": peak, "points": r.summary["points"], "matches": r.summary["dense_matches"],
                  "tiles": r.summary["dense_tiles"], "rmse": r.summary["evaluation"]["dem"]["rmse"],
                  "sigma": r.summary["predicted_sigma_z_m"]}))
"""


def _job(root, step: int):
    m = simulate_default(root / "sim", size=SIZE, seed=3, render={"samples_per_pixel": 1})
    job = write_job_from_manifest(m, root / "job.toml")
    if step != 1:
        text = job.read_text(encoding="utf-8")
        job.write_text(text.replace("[options]\n", f"[options]\ndense_step_px = {step}\n", 1), encoding="utf-8")
    return job


@pytest.mark.slow
def test_a_4096_px_pair_runs_within_one_gb_with_records_larger_than_that(tmp_path):
    job = _job(tmp_path, 1)
    out = subprocess.run([sys.executable, "-c", _CHILD, str(job), str(tmp_path / "out"), str(BUDGET_GB)],
                         capture_output=True, text=True, check=False, timeout=3000)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    limit = BUDGET_GB * 1e9 + r["before"] + ALLOWANCE_GB * 1e9
    assert r["peak"] <= limit, (f"peak RSS {r['peak'] / 1e9:.2f} GB > budget {BUDGET_GB} GB + interpreter "
                                f"{r['before'] / 1e9:.2f} GB + {ALLOWANCE_GB} GB")
    assert r["tiles"]["count"] > 1  # the budget cut the pair into tiles
    assert r["matches"] > 8_000_000  # about a match per pixel of the overlap
    stages = tmp_path / "out" / "stages"
    records = sum(p.stat().st_size for d in ("05_dense", "06_intersect") for p in (stages / d).iterdir())
    assert records > BUDGET_GB * 1e9  # the records alone exceed the budget: they were not held
    # the DEM is the scene's: its error against the truth is of the order of its predicted sigma
    assert 0 < r["rmse"] < 3 * r["sigma"]
    for name in ("dem.tif", "dem_sigma.tif", "dem_count.tif", "cloud.las", "cloud.ply"):
        assert (tmp_path / "out" / name).is_file()
