"""``monostereo reconstruct`` end to end on a simulated pair, its job file and its resumption.

References: paper §1 (the one-angle poses from S1, D, S2), §2.6 (the tilt error 8 dD / c
of a D error dD on a chord c, and its recovery from tie points), docs/simulation.md
(the default scene: Moon, 50 km, B/H 0.25), docs/products.md (GeoTIFF/LAS CRS).
The scene is rendered small (320 px) with a 1 m error of D along the local vertical, so
the trajectory-only tilt is off by ~6.4e-4 rad (H^2/B x that = 130 m of height) and only the
refinement makes the DEM right.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np

from monostereo.geometry.rotation import axis_angle_from_rotation
import pytest
from typer.testing import CliRunner

from monostereo import DataError, DegenerateGeometryError, Pose, project
from monostereo.cli.main import app
from monostereo.io.reconstruct_inputs import product_frame_of, reconstruct_inputs
from monostereo.io.reconstruct_job import load_reconstruct_job
from monostereo.orbit.attitude import follow_poses as job_poses
from monostereo.pipeline.demo import write_job_from_manifest
from monostereo.pipeline.reconstruct import (
    STAGES,
    DenseStage,
    IntersectStage,
    RefineStage,
    TieStage,
    _stage_intersect,
    reconstruct,
)
from monostereo.pipeline.simulate import simulate_default
from monostereo.refine import relative_tilt

runner = CliRunner()
SIZE = 320
D_BIAS_M = 1.0


@pytest.fixture(scope="module")
def recon(tmp_path_factory):
    """The default scene (D measured with 1 cm of noise), its job, its reconstruction.
    Returns (manifest, job path, result)."""
    root = tmp_path_factory.mktemp("recon")
    m = simulate_default(root / "sim", size=SIZE, seed=3)
    job = write_job_from_manifest(m, root / "job.toml")
    return m, job, reconstruct(job, root / "out")


@pytest.fixture(scope="module")
def recon_bad_d(tmp_path_factory):
    """D with a 1 m bias up (no noise); the job says d_sigma_m = 1 m (the user knows D is poor)."""
    root = tmp_path_factory.mktemp("recon_bad_d")
    m = simulate_default(root / "sim", size=SIZE, seed=3,
                         inertial_unit={"bias_m": [0.0, 0.0, D_BIAS_M], "bias_frame": "local", "noise_sigma_m": 0.0})
    # the paper's reading (a curve through D): with the times "auto" would take kepler, which D does not enter
    job = write_job_from_manifest(m, root / "job.toml", d_sigma_m=D_BIAS_M, method="circle")
    return m, job, reconstruct(job, root / "out")


@pytest.mark.slow
def test_trajectory_poses_agree_with_the_true_poses(recon_bad_d):
    """paper §1: frame 1 = conventional axes at S1, frame 2 = turned by alpha about Y. With
    the TRUE D (circle, exact for the circular orbit) they equal the simulator's velocity-
    attitude poses to rounding; with the measured D they differ by the tilt error only."""
    from monostereo.geometry.trajectory import tilt_from_three_points

    m, _, result = recon_bad_d
    tr = m.data["trajectory"]
    true = m.poses()
    s1, s2 = np.array(tr["S1_m"]), np.array(tr["S2_m"])
    t = tilt_from_three_points(s1, tr["D_m"], s2, method="circle", vertical=s1 / np.linalg.norm(s1))
    for p, q in zip(job_poses(t.frame, t.alpha, s1, s2), true):
        assert np.allclose(p.position, q.position)
        assert np.abs(p.rotation - q.rotation).max() < 1e-9
    rec = result.records["tilt"]
    err = rec.alpha - relative_tilt(true[0], true[1], rec.frame)
    assert abs(err) == pytest.approx(8 * D_BIAS_M / tr["base_m"], rel=0.05)  # paper §2.6
    for p, q in zip(job_poses(rec.frame, rec.alpha, s1, s2), true):
        dR = p.rotation.T @ q.rotation
        assert axis_angle_from_rotation(dR)[1] < abs(err) + 1e-6


@pytest.mark.slow
def test_refined_alpha_within_three_sigma_with_a_1m_error_of_d(recon_bad_d):
    """paper §2.6: tie points + the trajectory prior recover alpha when D is 1 m off, and the
    predicted precision, which includes the refined tilt's sigma, still bounds the DEM error."""
    _, _, result = recon_bad_d
    ev = result.summary["evaluation"]
    prior_error = ev["tilt_error_rad"]["circle"]
    assert abs(prior_error) > 5e-4
    refined_error = ev["tilt_error_rad"]["refined"]
    sigma = result.summary["alpha_sigma_rad"]
    assert abs(refined_error) < 3 * sigma
    assert sigma < 0.5 * result.summary["tilt_sigma_rad"]["circle"]  # the images add information
    assert abs(refined_error) < abs(prior_error)
    ev = result.summary["evaluation"]
    pred = _predicted_rms(result.summary)
    assert ev["dem"]["rmse"] < 1.5 * pred, (ev["dem"]["rmse"], pred)


def _predicted_rms(summary) -> float:
    """The peer of a DEM's RMSE (benchmarks/calibration.py): hypot(RMS over the cells of the
    random sigma, the systematic sigma), m."""
    return math.hypot(summary["predicted_sigma_z_rms_m"], summary["predicted_systematic_sigma_z_m"])


@pytest.mark.slow
def test_dem_accuracy_within_the_predicted_precision(recon):
    """Height RMSE against the truth DEM within 1.5 x its predicted peer (:func:`_predicted_rms`),
    and more than 90 % of the cells both frames see filled."""
    _, _, result = recon
    ev = result.summary["evaluation"]
    rmse, pred = ev["dem"]["rmse"], ev["predicted_sigma_z_m"]
    assert math.isfinite(pred) and pred > 0
    assert rmse < 1.5 * _predicted_rms(result.summary), (rmse, _predicted_rms(result.summary))
    assert ev["dem_fill_fraction"] > 0.90
    assert abs(ev["dem"]["mean"]) < 0.3 * pred  # no height bias left by the tilt
    assert result.summary["flags"]["behind"] == 0


@pytest.mark.slow
def test_products_readable_with_crs_and_geotransform(recon):
    """rasterio reads the DEM, sigma, count and ortho with the product frame's CRS and the DEM
    grid's geotransform; laspy reads the cloud with the same CRS."""
    import laspy
    import rasterio
    from pyproj import CRS

    m, job, result = recon
    out = result.out_dir
    pf = product_frame_of(load_reconstruct_job(job))
    crs = CRS.from_user_input(pf.crs)
    prod = result.records["products"]
    for name in ("dem.tif", "dem_sigma.tif", "dem_count.tif", "ortho.tif"):
        with rasterio.open(out / name) as ds:
            assert CRS.from_wkt(ds.crs.to_wkt()).equals(crs) or ds.tags().get("MONOSTEREO_CRS_WKT")
            assert CRS.from_wkt(ds.tags()["MONOSTEREO_CRS_WKT"]).equals(crs) if "MONOSTEREO_CRS_WKT" in ds.tags() else True
            t = ds.transform
            assert (t.a, t.c, t.e, t.f) == pytest.approx((prod.spacing, prod.x_min, -prod.spacing, prod.y_max))
            assert (ds.height, ds.width) == prod.z.shape
    with rasterio.open(out / "dem.tif") as ds:
        z = ds.read(1, masked=True)
        assert np.allclose(z.filled(np.nan), prod.z, equal_nan=True, atol=1e-3)
    las = laspy.read(out / "cloud.las")
    assert len(las.x) == prod.n_points
    assert las.header.parse_crs().equals(crs)
    assert {"sigma_z", "miss_distance", "angle"} <= set(las.point_format.extra_dimension_names)
    assert (out / "cloud.ply").stat().st_size > 0
    assert (out / "hillshade.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "budget" in html.lower() and "refined" in html
    summary = json.loads((out / "summary.json").read_text())
    assert summary["points"] == prod.n_points


@pytest.mark.slow
def test_tie_points_round_trip_through_monostereo_intersect(recon, tmp_path):
    """The exported tiepoints.csv + a job with the refined poses through `monostereo intersect`
    gives the pipeline's own tie-point intersection (same rigorous model)."""
    from monostereo.geometry.rotation import opk_from_rotation

    _, job, result = recon
    cfg = load_reconstruct_job(job)
    ref = result.records["refine"]
    lines = ["[camera]", f"focal_length_mm = {cfg.camera.focal_length_mm!r}",
             f"pixel_pitch_um = {cfg.camera.pixel_pitch_um!r}",
             f"image_size_px = [{cfg.camera.image_size_px[0]}, {cfg.camera.image_size_px[1]}]"]
    for name, S, R in zip(cfg.frame_names, ref.positions, ref.rotations):
        opk = np.degrees(opk_from_rotation(R))
        lines += ["", "[[frames]]", f'name = "{name}"', f"position_m = [{', '.join(repr(float(v)) for v in S)}]",
                  f"opk_deg = [{', '.join(repr(float(v)) for v in opk)}]"]
    (tmp_path / "job.toml").write_text("\n".join(lines) + "\n")
    r = runner.invoke(app, ["intersect", str(tmp_path / "job.toml"), "--observations",
                            str(result.out_dir / "tiepoints.csv"), "--out", str(tmp_path / "pts.csv"), "--json"])
    assert r.exit_code == 0, r.output
    with open(tmp_path / "pts.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    got = np.array([[float(row[k]) for k in ("X_m", "Y_m", "Z_m")] for row in rows])
    want = result.records["intersect"].tie_xyz
    assert got.shape == want.shape
    assert np.nanmax(np.abs(got - want)) < 0.05  # m; opk in degrees round-trips to ~1e-13 rad


@pytest.mark.slow
def test_from_resumes_and_reuses_earlier_stages(recon, tmp_path):
    """`--from 6` reads stages 1-5 and recomputes 6-8 with the same result, bit for bit (the
    intersection, DEM and cloud arrays equal those of the full run); --from on an empty folder
    is a one-line error naming the missing stage (exit 2); a corrupted record array is a
    DataError naming the stage (its CRC-32 is checked)."""
    from monostereo.io.cloud import read_las, read_ply
    from monostereo.pipeline.reconstruct import IntersectStage, ProductsStage
    from monostereo.pipeline.stages import load_stage

    _, job, result = recon
    out = tmp_path / "out"
    shutil.copytree(result.out_dir / "stages", out / "stages")
    before = (out / "stages" / "05_dense" / "colrow1.npy").stat().st_mtime_ns
    r = runner.invoke(app, ["reconstruct", str(job), "--out", str(out), "--from", "6", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert set(s["timings_s"]) == {"intersect", "products", "report"}
    assert (out / "stages" / "05_dense" / "colrow1.npy").stat().st_mtime_ns == before
    assert s["evaluation"] == json.loads((result.out_dir / "summary.json").read_text())["evaluation"]
    inter, prod = load_stage(out, 6, "intersect", IntersectStage), load_stage(out, 7, "products", ProductsStage)
    for a, b in ((inter.xyz, result.records["intersect"].xyz), (inter.covariance, result.records["intersect"].covariance),
                 (prod.z, result.records["products"].z), (prod.sigma, result.records["products"].sigma),
                 (prod.count, result.records["products"].count)):
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    for read, name in ((read_las, "cloud.las"), (read_ply, "cloud.ply")):
        got, want = read(out / name), read(result.out_dir / name)
        assert np.array_equal(got.xyz, want.xyz)
        assert got.fields.keys() == want.fields.keys()
        assert all(np.array_equal(got.fields[k], want.fields[k], equal_nan=True) for k in got.fields)
    assert (out / "dem.tif").is_file() and (out / "report.html").is_file()
    bad = out / "stages" / "06_intersect" / "xyz.npy"
    raw = bytearray(bad.read_bytes())
    raw[-1] ^= 0xFF
    bad.write_bytes(bytes(raw))
    with pytest.raises(DataError, match=r"stage 6 \(intersect\).*CRC-32"):
        load_stage(out, 6, "intersect", IntersectStage)
    assert sorted(p.name for p in (out / "stages").iterdir()) == [f"{k:02d}_{n}" for k, n in STAGES]
    r = runner.invoke(app, ["reconstruct", str(job), "--out", str(tmp_path / "empty"), "--from", "4"])
    assert r.exit_code == 2
    assert "stage 1 (load)" in r.output and "--from" in r.output


@pytest.mark.slow
def test_failed_product_writer_leaves_no_products_record(recon, tmp_path, monkeypatch):
    """A product writer failing while the report renders (the writers run alongside it): the
    error reaches the caller, neither the products nor the report record is saved (stages 1-6
    stay), no product at all appears (they are switched in together: docs/robustness.md), and
    --from 7 then completes (docs/developing.md: atomic outputs)."""
    import monostereo.io.cloud as cloud

    _, job, result = recon
    out = tmp_path / "out"
    shutil.copytree(result.out_dir / "stages", out / "stages")

    def boom(*args, **kwargs):
        raise DataError("disk full (test)")

    monkeypatch.setattr(cloud, "PlyStream", boom)  # the PLY writer (io.cloud.write_cloud_chunks)
    with pytest.raises(DataError, match="disk full"):
        reconstruct(job, out, start=7)
    assert sorted(p.name for p in (out / "stages").iterdir()) == [f"{k:02d}_{n}" for k, n in STAGES if k < 7]
    assert not (out / "cloud.ply").exists() and not (out / "cloud.las").exists()
    assert sorted(p.name for p in out.iterdir()) == ["stages"]  # no run folder, lock or temporary file left
    monkeypatch.undo()
    reconstruct(job, out, start=7)
    assert (out / "stages" / "07_products").is_dir() and (out / "cloud.ply").is_file()


def test_products_json_holds_each_files_sha256_and_no_scratch_is_left(recon):
    """The product files are hashed by their writer threads while the report renders
    (``OutputFolder.digest``): products.json holds each file's SHA-256 all the same (hashlib of
    the bytes on disk), and the products stage's per-point scratch (``stages/.07_products.arrays``)
    is gone with the run."""
    import hashlib

    _, _, result = recon
    out = result.out_dir
    files = json.loads((out / "products.json").read_text())["files"]
    assert {"cloud.las", "cloud.ply", "dem.tif", "report.html"} <= set(files)
    for rel, v in files.items():
        assert v["sha256"] == hashlib.sha256((out / rel).read_bytes()).hexdigest(), rel
    assert not any(p.name.endswith(".arrays") for p in (out / "stages").iterdir())


def _job_text(job: Path) -> str:
    return job.read_text(encoding="utf-8")


@pytest.mark.slow
def test_bad_job_keys_exit_2_naming_the_key(recon, tmp_path):
    """Unknown and missing keys -> exit code 2, one line naming the key (docs/developing.md)."""
    _, job, _ = recon
    text = _job_text(job)
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("refine = true", "refine = true\ndem_spacing = 50.0"))
    r = runner.invoke(app, ["reconstruct", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert "options.dem_spacing" in r.output and "unknown key" in r.output
    bad.write_text("\n".join(l for l in text.splitlines() if not l.startswith("d_m =")) + "\n")
    r = runner.invoke(app, ["reconstruct", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "missing key 'trajectory.d_m'" in r.output
    bad.write_text(text.replace('method = "auto"', 'method = "ellipse"'))
    r = runner.invoke(app, ["reconstruct", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "trajectory.method" in r.output


@pytest.mark.slow
def test_mismatched_frame_size_is_a_data_error(recon, tmp_path):
    """A frame whose size differs from camera.image_size_px -> DataError naming both sizes."""
    from monostereo.io.raster import write_image

    _, job, _ = recon
    write_image(tmp_path / "small.png", np.zeros((100, 120), np.uint8))
    text = _job_text(job).replace('image = "sim/frame_02.png"', f'image = "{tmp_path / "small.png"}"')
    (tmp_path / "job.toml").write_text(text)
    # the relative paths point into the fixture's folder
    (tmp_path / "sim").symlink_to(Path(job).parent / "sim")
    with pytest.raises(DataError, match=r"120 x 100 px but camera.image_size_px = \[320, 320\]"):
        reconstruct(tmp_path / "job.toml", tmp_path / "out")
    r = runner.invoke(app, ["reconstruct", str(tmp_path / "job.toml"), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "image_size_px" in r.output


@pytest.mark.slow
def test_unreadable_frame_is_a_data_error(recon, tmp_path):
    """A frame that is not an image -> DataError naming the frame and the file; nothing is
    written for stage 1."""
    _, job, _ = recon
    (tmp_path / "junk.png").write_text("not an image")
    text = _job_text(job).replace('image = "sim/frame_01.png"', f'image = "{tmp_path / "junk.png"}"')
    (tmp_path / "job.toml").write_text(text)
    (tmp_path / "sim").symlink_to(Path(job).parent / "sim")
    with pytest.raises(DataError, match="frame 'S1'.*junk.png"):
        reconstruct(tmp_path / "job.toml", tmp_path / "out")
    assert not (tmp_path / "out" / "stages" / "01_load").exists()


def test_too_little_parallax_names_the_intersection_angle():
    """Two stations 2 m apart at 50 km: the intersection angle (~2e-3 deg) is named."""
    from monostereo import Camera
    from monostereo.io.reconstruct_job import parse_reconstruct_job

    camera = Camera(0.014, pixel_pitch=40e-6, image_size=(256, 256))
    p1 = Pose([0.0, 0.0, 50e3], np.eye(3))
    p2 = Pose([2.0, 0.0, 50e3], np.eye(3))
    g = np.linspace(-5e3, 5e3, 7)
    pts = np.array([[x, y, 0.0] for x in g for y in g])
    colrow = [camera.pixel_from_photo(project(pts, p, camera)) for p in (p1, p2)]
    job = parse_reconstruct_job({
        "camera": {"focal_length_mm": 14.0, "pixel_pitch_um": 40.0, "image_size_px": [256, 256]},
        "frames": [{"name": "a", "image": "a.png"}, {"name": "b", "image": "b.png"}],
        "trajectory": {"frame": "conventional", "s1_m": [0, 0, 50e3], "d_m": [1, 0, 50e3], "s2_m": [2, 0, 50e3]},
    })
    refine = RefineStage(False, 0.0, 0.0, np.stack([p1.position, p2.position]), np.stack([p1.rotation, p2.rotation]),
                         {}, np.arange(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), {})
    dense = DenseStage(colrow[0], colrow[1], 1.0, [4e4, 6e4], "test", 0)
    tie = TieStage(colrow[0], colrow[1], np.zeros(len(pts)), [])
    with pytest.raises(DegenerateGeometryError, match=r"median intersection angle 0\.00\d+ deg"):
        _stage_intersect(reconstruct_inputs(job), camera, refine, dense, tie, np.eye(3))
    assert IntersectStage  # the record type the stage returns otherwise


def write_conventional_job(manifest, job: Path, path: Path, *, outputs: dict) -> tuple[np.ndarray, np.ndarray]:
    """Write ``job`` with S1, D, S2 turned into the conventional frame of S1 (origin S1, Z up
    there; no planet, no truth) to ``path``, its frames linked beside it. Returns
    (F = R_conventional_from_fixed, S1 in the fixed frame), so ``fixed = F.T @ conv + S1``."""
    import tomllib

    from monostereo.geometry.trajectory import tilt_from_three_points

    tr = manifest.data["trajectory"]
    s1 = np.array(tr["S1_m"])
    F = tilt_from_three_points(s1, tr["D_measured_m"], tr["S2_m"], method="circle",
                               vertical=s1 / np.linalg.norm(s1)).frame
    conv = lambda p: F @ (np.asarray(p, float) - s1)  # noqa: E731
    data = tomllib.loads(_job_text(Path(job)))
    data["trajectory"].update(frame="conventional", s1_m=conv(tr["S1_m"]).tolist(), d_m=conv(tr["D_measured_m"]).tolist(),
                              s2_m=conv(tr["S2_m"]).tolist())
    del data["planet"], data["truth"]
    data["options"]["height_range_m"] = [-54000.0, -46000.0]  # conventional Z of the terrain
    data["outputs"] = outputs
    lines = []
    for section in ("camera", "trajectory", "options", "outputs"):
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in data[section].items() if not isinstance(v, dict)]
    for fr in data["frames"]:
        lines += ["[[frames]]", *(f"{k} = {json.dumps(v)}" for k, v in fr.items())]
    path.write_text("\n".join(lines) + "\n")
    (path.parent / "sim").symlink_to(Path(job).parent / "sim")
    return F, s1


@pytest.mark.slow
def test_conventional_frame_job_gives_the_same_surface(recon, tmp_path):
    """The same frames with S1, D, S2 given in a conventional frame (origin S1, Z up at S1):
    the cloud, taken back to the body-fixed frame, is the body-fixed job's cloud (paper §1:
    the method needs only the relative geometry)."""
    from monostereo.io.cloud import read_las

    m, job, _ = recon
    # the conventional frame has no GM, so "auto" reads the circle there: compare with the circle
    circle_job = write_job_from_manifest(m, Path(job).parent / "job_circle.toml", method="circle")
    result = reconstruct(circle_job, tmp_path / "circle_out")
    F, s1 = write_conventional_job(m, circle_job, tmp_path / "conv.toml", outputs={"report": False})
    res = reconstruct(tmp_path / "conv.toml", tmp_path / "out")
    assert res.summary["tilt_rad"]["circle"] == pytest.approx(result.summary["tilt_rad"]["circle"], abs=1e-12)
    a = read_las(tmp_path / "out" / "cloud.las")
    assert a.crs is not None and "conventional" in a.crs.name
    assert np.median(a.xyz[:, 2]) == pytest.approx(-50000.0, abs=1500.0)
    b = result.records["intersect"].xyz
    c = res.records["intersect"].xyz
    assert c.shape == b.shape
    assert np.nanmax(np.abs(s1 + c @ F - b)) < 0.01  # m


def _intersect_ground_and_peaks(n_peaks: int):
    """The intersect stage on 41 x 41 points of the ground 50 km below two frames 10 km apart
    and ``n_peaks`` of them raised 4 km (3 km above the job's height range), matched exactly
    (projected with :func:`monostereo.project`). Returns (stage, number of ground points)."""
    from monostereo import Camera
    from monostereo.io.reconstruct_job import parse_reconstruct_job

    camera = Camera(0.05, pixel_pitch=10e-6, image_size=(256, 256))
    p1 = Pose([0.0, 0.0, 50e3], np.eye(3))
    p2 = Pose([10e3, 0.0, 50e3], np.eye(3))
    g = np.linspace(-3e3, 3e3, 41)
    ground = np.array([[5e3 + x, y, 0.0] for x in g for y in g])
    peaks = ground[:: len(ground) // n_peaks][:n_peaks] + [0.0, 0.0, 4000.0]
    pts = np.concatenate([ground, peaks])
    colrow = [camera.pixel_from_photo(project(pts, p, camera)) for p in (p1, p2)]
    job = parse_reconstruct_job({
        "camera": {"focal_length_mm": 50.0, "pixel_pitch_um": 10.0, "image_size_px": [256, 256]},
        "frames": [{"name": "a", "image": "a.png"}, {"name": "b", "image": "b.png"}],
        "trajectory": {"frame": "conventional", "s1_m": [0, 0, 50e3], "d_m": [5e3, 0, 50e3], "s2_m": [10e3, 0, 50e3]},
        "options": {"height_range_m": [-51000.0, -49000.0]},
    })
    refine = RefineStage(False, 0.0, 0.0, np.stack([p1.position, p2.position]), np.stack([p1.rotation, p2.rotation]),
                         {}, np.arange(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), {})
    dense = DenseStage(colrow[0], colrow[1], 1.0, [4e4, 6e4], "test", 0)
    tie = TieStage(colrow[0], colrow[1], np.zeros(len(pts)), [])
    return _stage_intersect(reconstruct_inputs(job), camera, refine, dense, tie, np.eye(3)), len(ground)


def test_points_outside_the_height_range_are_flagged():
    """A few points (0.6 %) the job's ``options.height_range_m`` excludes by more than 3 of
    their own sigma are flagged ``outside_height_range`` (false matches); the ground is not.
    Reference: the points' own heights (conventional frame: the product frame's origin is S1,
    so the ground 50 km below is at height -50 km)."""
    from monostereo.geometry.intersection import FLAG_OUTSIDE_HEIGHT_RANGE

    inter, n_ground = _intersect_ground_and_peaks(10)
    flagged = (inter.flags & FLAG_OUTSIDE_HEIGHT_RANGE) != 0
    assert flagged.tolist() == [False] * n_ground + [True] * 10
    assert inter.flag_counts["outside_height_range"] == 10 and inter.notes == []


def test_a_height_range_the_terrain_does_not_keep_is_reported_not_applied():
    """Many points outside the bound (50 of 1731, 2.9 %: more than ``MAX_OUTSIDE_SHARE``) mean the bound is
    wrong: nothing is flagged, and the note names the share, the heights and the wider range."""
    inter, _ = _intersect_ground_and_peaks(50)
    assert inter.flag_counts["outside_height_range"] == 0 and not np.any(inter.flags)
    (note,) = inter.notes
    assert "2.9 % of the points lie outside options.height_range_m = [-51000, -49000] m" in note
    assert "heights -46000 to -46000 m" in note and "widen options.height_range_m to [-51000, -45833] m" in note
