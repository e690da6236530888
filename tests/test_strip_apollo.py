"""The real Apollo 15 Metric strip AS15-M-0297 ... 0300 as a strip job (examples/apollo15/strip_0297_0300.toml
on frames reduced 4x to 253 px, so the test runs in about 35 s).

References (``data/apollo15``, the shared data's README, measured there with independent scripts): the
frames are 25.2 s apart; with the archived (SPICE) pointing the rays of the matches miss by a median of
330-410 m for 0297-0299 and 2.7 km for 0299-0300; the archived attitude of 0300 is off by about
1.25 deg, that of 0297-0299 by 0.15-0.19 deg.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from monostereo.cli.main import app

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_apollo15_strip_flags_0300_and_its_pairs_agree(tmp_path):
    """The block adjustment with the cubes' SPICE positions (10 m) and pointing (0.1 deg) as priors flags
    AS15-M-0300 alone and turns it by 1.2-1.35 deg (the README's ~1.25 deg); the tracks' rays, missing by
    a median of more than 500 m with the archived poses, miss by less than 0.15 of the 708 m ground pixel
    after it; the fused DEM's pairs agree over their common ground: the consecutive couples' mean
    difference below 0.1 of its NMAD, and every neighbouring couple's within 3 of its standard errors
    (as for the simulated strip, test_strip.py; at 253 px the span-2 couples' common band is thin:
    0.101 NMAD measured, 1.1 standard errors); the figures are written."""
    import cv2

    text = (ROOT / "examples" / "apollo15" / "strip_0297_0300.toml").read_text(encoding="utf-8")
    text = text.replace("../../data/", f"{ROOT.as_posix()}/data/")
    for n in ("0297", "0298", "0299", "0300"):
        img = cv2.imread(str(ROOT / "data" / "apollo15" / f"AS15-M-{n}_SML.png"), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(tmp_path / f"AS15-M-{n}_253.png"), cv2.resize(img, (253, 253), interpolation=cv2.INTER_AREA))
        text = text.replace(f"{ROOT.as_posix()}/data/apollo15/AS15-M-{n}_SML.png", f"AS15-M-{n}_253.png")
    job = tmp_path / "strip.toml"
    job.write_text(text, encoding="utf-8")
    res = CliRunner().invoke(app, ["reconstruct", str(job), "--out", str(tmp_path / "out"), "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert [f["name"] for f in s["flagged"]] == ["AS15-M-0300"]
    fl = s["flagged"][0]
    assert fl["action"] == "corrected" and 1.2 < fl["correction_deg"] < 1.35
    assert s["n_frames"] == 4 and len(s["dense_pairs"]) == 5  # consecutive and the span-2 pairs
    assert s["ray_miss_prior_median_m"] > 500.0
    assert s["ray_miss_adjusted_median_m"] < 0.15 * 708.0
    assert s["seam_max_abs_mean_over_nmad_by_span"]["1"] < 0.1
    assert s["seam_max_abs_mean_over_se"] < 3.0
    for name in ("dem.tif", "ortho.tif", "pair_differences.csv", "report/footprints.png", "report/residuals.png",
                 "report/fused_dem.png", "report/pair_difference.png"):
        assert (tmp_path / "out" / name).is_file(), name
