"""The reconstruction report: HTML page, PNG figures (real matplotlib, Agg), omitted sections."""

from __future__ import annotations

import base64
import re

import matplotlib.image as mimage
import numpy as np
import pytest

from monostereo.errors import InputError
from monostereo.io.raster import write_image
from monostereo.products.dem import grid_points
from monostereo.report.reconstruction import Report, ReportInputs, dem_error_stats, write_report

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ALL_FIGURES = {
    "inputs_frames",
    "tilt_error",
    "residuals_histogram",
    "residuals_quiver",
    "dem_hillshade",
    "dem_sigma",
    "dem_error",
    "error_budget",
}


def _terrain(x, y):
    return 40 * np.sin(x / 600) + 25 * np.cos(y / 450)


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(5)
    n = 40_000
    xy = rng.uniform(0, 4000, (n, 2))
    sz = rng.uniform(0.3, 2.0, n)
    xyz = np.column_stack([xy, _terrain(*xy.T) + rng.normal(size=n) * sz])
    dem = grid_points(xyz, sigma_z=sz, spacing=50.0)
    X, Y = dem.grid.cell_centres()
    frames = [(128 + 60 * np.sin(np.indices((240, 320)).sum(0) / (9.0 + i))).astype(np.uint8) for i in range(3)]
    alpha = np.radians(1.0)
    return ReportInputs(
        title="Synthetic Moon pass",
        summary={"job": "test", "points": n, "model": "rigorous"},
        notes=["synthetic data"],
        frames=frames,
        frame_names=["S1", "D", "S2"],
        tilt_rad={"parabola": alpha + 4e-5, "circle": alpha - 3e-6, "kepler": alpha + 2e-7, "refined": alpha + 1e-8},
        tilt_truth_rad=alpha,
        tilt_sigma_rad={"refined": 5e-8},
        residuals_px=rng.normal(size=(300, 2)) * 0.2,
        residuals_before_px=rng.normal(size=(300, 2)) * 1.5,
        residual_colrow=rng.uniform([0, 0], [319, 239], (300, 2)),
        dem=dem,
        truth_dem=_terrain(X, Y),
        budget={"image noise": 0.6, "D position": 1.9, "focal length": 0.2},
    )


def _img_sources(html: str) -> dict[str, str]:
    """Figure name -> the src of its <img> in the page."""
    return {name: src for src, name in re.findall(r'<img src="([^"]+)" alt="[^"]*" id="fig-([a-z_]+)"', html)}


def test_full_report_embeds_every_figure(tmp_path, inputs):
    rep = write_report(tmp_path, inputs)
    assert isinstance(rep, Report) and rep.omitted == {}
    assert set(rep.figures) == ALL_FIGURES
    html = rep.html.read_text(encoding="utf-8")
    assert html.startswith("<!DOCTYPE html>") and "Not shown" not in html
    srcs = _img_sources(html)
    assert set(srcs) == ALL_FIGURES
    for name, path in rep.figures.items():
        png = path.read_bytes()
        assert png[:8] == PNG_SIGNATURE
        assert mimage.imread(path).ndim == 3  # decodes
        assert srcs[name] == "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    for text in ("RMSE", "NMAD", "p99", "Error budget", "root sum of squares", "S2", "refined"):
        assert text in html
    # the printed statistics are those of dem_error_stats
    assert rep.stats == dem_error_stats(inputs.dem, inputs.truth_dem)
    assert rep.stats["rmse"] < 1.0  # cell means of ~20 points of sigma 0.3-2 m
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figures", "report.html"]


def test_relative_figures(tmp_path, inputs):
    rep = write_report(tmp_path / "out", inputs, embed_figures=False, filename="index.html")
    html = rep.html.read_text(encoding="utf-8")
    srcs = _img_sources(html)
    assert srcs == {name: f"figures/{name}.png" for name in ALL_FIGURES}
    for src in srcs.values():
        assert (rep.html.parent / src).read_bytes()[:8] == PNG_SIGNATURE
    assert "base64" not in html


def test_empty_report_omits_every_section_with_a_note(tmp_path):
    rep = write_report(tmp_path)
    assert rep.figures == {} and set(rep.omitted) == {
        "summary", "inputs", "tilt", "residuals", "dem", "precision", "accuracy", "budget",
    }  # fmt: skip
    html = rep.html.read_text(encoding="utf-8")
    assert html.count('class="note"') == 8 and "ReportInputs.frames" in html


def test_partial_and_inconsistent_inputs_never_crash(tmp_path, inputs):
    """No truth (accuracy omitted), a truth of the wrong shape (a note with the reason), frames as files."""
    paths = [write_image(tmp_path / f"f{i}.png", f) for i, f in enumerate(inputs.frames)]
    rep = write_report(
        tmp_path / "a",
        frames=paths,
        dem=inputs.dem,
        truth_dem=np.zeros((3, 3)),
        budget={"a": {"sigma_z_m": 1.0, "sigma_xy_m": 0.5}, "b": {"sigma_z_m": 2.0}},
        tilt_rad={"circle": 0.01},
    )
    assert set(rep.figures) == {"inputs_frames", "dem_hillshade", "dem_sigma", "error_budget"}
    assert "resample the truth" in rep.omitted["accuracy"]
    assert "residuals" in rep.omitted and "tilt" not in rep.omitted
    html = rep.html.read_text(encoding="utf-8")
    assert "sigma_xy_m" in html and "inconsistent" in html


def test_bad_arguments(tmp_path, inputs):
    with pytest.raises(InputError, match="the report's fields are"):
        write_report(tmp_path, dme=inputs.dem)
    with pytest.raises(InputError, match="not both"):
        write_report(tmp_path, inputs, dem=inputs.dem)
    rep = write_report(tmp_path, budget={"a": 1.0, "b": {"x": 2.0}})
    assert "mixes numbers and mappings" in rep.omitted["budget"]
    rep = write_report(tmp_path, frames=np.zeros((2, 20, 30), np.uint8), residuals_px=np.zeros((3, 2)),
                       residual_colrow=np.ones((3, 2)))  # fmt: skip
    assert {"inputs_frames", "residuals_histogram", "residuals_quiver"} <= set(rep.figures)
