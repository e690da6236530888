"""``monostereo reconstruct`` on inputs it cannot use: a clear error naming the cause, never an
empty cloud without a reason, and nothing half-written.

Reference: issue 4, "Targets" (no tie points, too little parallax, a disparity range that
would blow up memory, unreadable or mismatched images). Too little parallax, unreadable and
mismatched frames are in ``tests/test_reconstruct.py``; this file covers the rest on the
default scene rendered at 256 px.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from monostereo import DataError
from monostereo.cli.main import app
from monostereo.io.raster import write_image
from monostereo.pipeline.demo import write_job_from_manifest
from monostereo.pipeline.reconstruct import reconstruct
from monostereo.pipeline.simulate import simulate_default

SIZE = 256
runner = CliRunner()


@pytest.fixture(scope="module")
def job_text(tmp_path_factory) -> tuple[Path, str]:
    """(folder, job text) of the default scene; the frames are sim/frame_01.png and _02."""
    root = tmp_path_factory.mktemp("fail")
    m = simulate_default(root / "sim", size=SIZE, seed=3)
    job = write_job_from_manifest(m, root / "job.toml")
    return root, Path(job).read_text()


def _with_frames(root: Path, text: str, im1: np.ndarray, im2: np.ndarray, tag: str) -> Path:
    write_image(root / f"{tag}1.png", im1)
    write_image(root / f"{tag}2.png", im2)
    text = text.replace('image = "sim/frame_01.png"', f'image = "{tag}1.png"')
    text = text.replace('image = "sim/frame_02.png"', f'image = "{tag}2.png"')
    path = root / f"{tag}.toml"
    path.write_text(text)
    return path


def _stage_dirs(out: Path) -> list[str]:
    stages = out / "stages"
    return sorted(p.name for p in stages.iterdir()) if stages.exists() else []


def test_featureless_frames_name_the_missing_texture(job_text):
    """Two flat grey frames: no SIFT feature -> DataError saying so; only the stages before the
    tie points are on disk, and no product."""
    root, text = job_text
    flat = np.full((SIZE, SIZE), 120, np.uint8)
    job = _with_frames(root, text, flat, flat, "flat")
    with pytest.raises(DataError, match=r"0 SIFT features .*too little texture"):
        reconstruct(job, root / "out_flat")
    assert "03_tiepoints" not in _stage_dirs(root / "out_flat")
    assert not list((root / "out_flat").glob("*.tif")) and not list((root / "out_flat").glob("*.las"))


def test_frames_of_different_scenes_name_the_ratio_test(job_text):
    """Two unrelated noise frames: features but no match -> DataError naming the ratio test and
    the fix (overlapping frames); the CLI exits 2 with that one line."""
    root, text = job_text
    rng = np.random.default_rng(0)
    im1, im2 = (rng.integers(0, 255, (SIZE, SIZE)).astype(np.uint8) for _ in range(2))
    job = _with_frames(root, text, im1, im2, "noise")
    with pytest.raises(DataError, match=r"pass the ratio test.*overlap"):
        reconstruct(job, root / "out_noise")
    r = runner.invoke(app, ["reconstruct", str(job), "--out", str(root / "out_noise_cli")])
    assert r.exit_code == 2 and "ratio test" in r.output


@pytest.mark.slow
def test_disparity_range_that_would_blow_up_names_the_range(job_text):
    """A height range of -45..+40 km on a 256 px pair: ~500 disparities, wider than the image
    -> DataError naming the disparity range and its depth range, before SGBM allocates."""
    root, text = job_text
    text = text.replace("height_range_m = [", "height_range_m = [-45000.0, 40000.0] # was [")
    job = root / "wide.toml"
    job.write_text(text)
    with pytest.raises(DataError, match=r"disparity search range \[-?\d+, -?\d+\) px \(\d+ disparities.*narrower than the image"):
        reconstruct(job, root / "out_wide")
    assert "05_dense" not in _stage_dirs(root / "out_wide")
