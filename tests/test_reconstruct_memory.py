"""The memory budget of the whole run: a 4096 x 4096 pair with ``--memory-gb 1`` keeps the peak
resident memory of a fresh process under the budget plus a stated allowance, and a budget the
per-point records cannot fit is refused before any stage, with the figure.

The peak is the kernel's (``resource.getrusage(RUSAGE_SELF).ru_maxrss`` of the child process
at its end; measured, not estimated). Allowance: the child's own peak before the run (the
interpreter and its libraries: numpy, numba, OpenCV, GDAL, laspy; measured in the child just
before ``reconstruct``) plus 0.15 GB for what the budget's model does not count (the
allocator's free lists, GDAL's block cache, thread stacks). The scene: the default simulated
Moon pair (docs/simulation.md) at 4096 px, rendered with one sample per pixel (cheap), matched
every second pixel (``options.dense_step_px = 2``: at one match per pixel the records of ~11 M
matches alone exceed 1 GB, and the run is refused up front, which the second test checks).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from monostereo.errors import ConfigError
from monostereo.pipeline.demo import write_job_from_manifest
from monostereo.pipeline.reconstruct import reconstruct
from monostereo.pipeline.simulate import simulate_default

SIZE = 4096
BUDGET_GB = 1.0
ALLOWANCE_GB = 0.15

_CHILD = """
import json, resource, sys
from monostereo.pipeline.reconstruct import reconstruct
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
r = reconstruct(sys.argv[1], sys.argv[2], memory_gb=float(sys.argv[3]))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"before": before, "peak": peak, "points": r.summary["points"],
                  "tiles": r.summary["dense_tiles"], "rmse": r.summary["evaluation"]["dem"]["rmse"],
                  "sigma": r.summary["predicted_sigma_z_m"]}))
"""


def _job(root, step: int):
    m = simulate_default(root / "sim", size=SIZE, seed=3, render={"samples_per_pixel": 1})
    job = write_job_from_manifest(m, root / "job.toml")
    text = job.read_text(encoding="utf-8")
    job.write_text(text.replace("[options]\n", f"[options]\ndense_step_px = {step}\n", 1), encoding="utf-8")
    return job


@pytest.mark.slow
def test_a_4096_px_pair_runs_within_one_gb(tmp_path):
    job = _job(tmp_path, 2)
    out = subprocess.run([sys.executable, "-c", _CHILD, str(job), str(tmp_path / "out"), str(BUDGET_GB)],
                         capture_output=True, text=True, check=False, timeout=3000)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    limit = BUDGET_GB * 1e9 + r["before"] + ALLOWANCE_GB * 1e9
    assert r["peak"] <= limit, (f"peak RSS {r['peak'] / 1e9:.2f} GB > budget {BUDGET_GB} GB + interpreter "
                                f"{r['before'] / 1e9:.2f} GB + {ALLOWANCE_GB} GB")
    assert r["tiles"]["count"] > 1  # the budget cut the pair into tiles
    assert r["points"] > 2_000_000  # about a match every second pixel of the overlap
    # the DEM is the scene's: its error against the truth is of the order of its predicted sigma
    assert 0 < r["rmse"] < 3 * r["sigma"]
    for name in ("dem.tif", "dem_sigma.tif", "dem_count.tif", "cloud.las", "cloud.ply"):
        assert (tmp_path / "out" / name).is_file()


def test_records_that_cannot_fit_the_budget_are_refused_before_any_stage(tmp_path):
    """At one match per pixel a 1024 px pair keeps up to 1.05 M matches of 116 B (0.16 GB with
    the frames and a chunk): 0.12 GB holds its dense tiles (0.10 GB) but not its records, and is
    refused before any stage, naming the figure and the two fixes."""
    m = simulate_default(tmp_path / "sim", size=1024, seed=3, render={"samples_per_pixel": 1})
    job = write_job_from_manifest(m, tmp_path / "job.toml")
    with pytest.raises(ConfigError, match=r"--memory-gb 0.12: .* keeps up to 1.0 M matches.* need 0.16 GB .*"
                                          r"raise --memory-gb to 0.2 or more, or set options.dense_step_px = 2"):
        reconstruct(job, tmp_path / "out", memory_gb=0.12)
    assert not (tmp_path / "out" / "stages").exists()
