"""Real spacecraft data: ISIS3 cubes, CSM frame ISDs, one pixel-to-ray model (issue 13).

References (independent of monostereo's own code): the pixel definitions of the sources
themselves -- the Apollo Metric kernels (apollo15_metric_v2.0001.ti: x = -(S - 11450.5) / 200
mm, y = (L - 11450.5) / 200 mm, look (x, y, -f)), usgscsm's frame model (groundToImage /
computePixel, re-implemented here from its source), SPICE's q2m (spiceypy), and the footprint
polygon ISIS's footprintinit stored in the cube.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import spiceypy

from monostereo.errors import ConfigError, DataError, MonostereoError
from monostereo.geometry.angles import angle_between
from monostereo.geometry.camera import Camera, Distortion
from monostereo.geometry.focal_plane import camera_from_focal_plane
from monostereo.geometry.pose import Pose, project, ray
from monostereo.io.csm import read_csm_isd
from monostereo.io.isis import AlphaCube, read_isis_cube

DATA = Path(__file__).resolve().parents[1] / "data"
CUBES = sorted((DATA / "apollo15").glob("AS15-M-0*_crop.cub"))
ISDS = sorted((DATA / "csm-frame-isds").glob("*_isd.json"))


@pytest.fixture(scope="module")
def cubes():
    return {c.name[:11]: read_isis_cube(c) for c in CUBES}


def _pixel_of(camera: Camera, pose: Pose, X) -> np.ndarray:
    return camera.pixel_from_photo(project(X, pose, camera))


def _points_on_rays(camera, pose, colrow, depth=1.0e5):
    S, d = ray(camera.photo_from_pixel(colrow), pose, camera)
    return S + depth * d


def test_four_cubes_read_with_plausible_geometry(cubes):
    """The four cubes: 119 km above a 1737.4 km Moon (README: about 119 km), 1.625 km/s, the
    optical axis within 0.5 deg of nadir (a 'Nadir' observation), the Moon's spin (2.6617e-6
    rad/s, IAU) about the fixed +Z, and frames 25.2 s apart (README)."""
    assert len(cubes) == 4
    ets = [c.et for c in cubes.values()]
    assert np.allclose(np.diff(ets), 25.2, atol=0.1)
    for c in cubes.values():
        S = c.pose.position
        assert 118e3 < np.linalg.norm(S) - 1737.4e3 < 121e3
        assert 1.60e3 < np.linalg.norm(c.velocity_m_s) < 1.65e3
        assert angle_between(c.pose.optical_axis, -S) < np.radians(0.5)
        w = c.R_fixed_from_j2000 @ c.tables["BodyRotation"].columns(("AV1", "AV2", "AV3"), source="t")[0]
        assert angle_between(w, [0, 0, 1]) < 1e-3 and abs(np.linalg.norm(w) - 2.6617e-6) < 1e-9
        assert c.camera.image_size == (500, 500)


def test_isis_quaternion_is_spice_q2m(cubes):
    """R_J2000_from_isiscam is the transpose of SPICE's q2m of the table quaternion (spiceypy)."""
    for c in cubes.values():
        q = c.tables["InstrumentPointing"].columns(("J2000Q0", "J2000Q1", "J2000Q2", "J2000Q3"), source="t")[0]
        assert np.abs(spiceypy.q2m(q) - c.R_j2000_from_isiscam.T).max() < 1e-12


def test_apollo_pixel_definition_of_the_kernels(cubes):
    """Project body-fixed points and compare with the pixel the Apollo Metric kernels define:
    focal plane x = -(S - 11450.5)/200 mm, y = (L - 11450.5)/200 mm, look (x, y, -f) in the frame
    of InstrumentPointing, less the principal point INS-915240_PP as ISIS's distortion map
    takes it (no distortion here: the camera's is switched off on both sides);
    S = AlphaStart + (s - 0.5) * scale for the crop, S = 0.5 + (s - 0.5) 22900/1012 for the SML frame."""
    c = cubes["AS15-M-0297"]
    rng = np.random.default_rng(1)
    f = 76.054
    for grid in (c, c.for_grid(AlphaCube.reduced(22900, 22900, 1012, 1012))):
        cam = grid.camera.without_distortion()
        w, h = cam.image_size
        colrow = rng.uniform([0, 0], [w - 1, h - 1], size=(20, 2))
        X = _points_on_rays(cam, grid.pose, colrow, depth=rng.uniform(1.1e5, 1.3e5))
        # the source's own definition
        p_isis = (X - grid.pose.position) @ (grid.R_fixed_from_j2000 @ grid.R_j2000_from_isiscam)  # isis camera frame
        xp, yp = grid.isis_camera.principal_point_mm  # ApolloMetricDistortionMap: x - xp, y - yp
        x_mm = -f * p_isis[:, 0] / p_isis[:, 2] + xp  # (x - xp, y - yp, -f) along p
        y_mm = -f * p_isis[:, 1] / p_isis[:, 2] + yp
        assert np.all(p_isis[:, 2] < 0)  # the Moon is at -Z: look (x, y, -f)
        S = 11450.5 - 200 * x_mm
        L = 11450.5 + 200 * y_mm
        a = grid.alpha
        ks, kl = a.scale
        s = 0.5 + (S - a.start_sample) / ks  # 1-based beta
        line = 0.5 + (L - a.start_line) / kl
        got = _pixel_of(cam, grid.pose, X)
        assert np.abs(got - np.stack([s - 1, line - 1], -1)).max() < 1e-6


def test_apollo_footprint_matches_isis_footprintinit(cubes):
    """The crop's corner rays meet the 1737.4 km sphere within 0.15 deg of the corners of the
    footprint polygon ISIS's footprintinit stored in the cube (computed on a DEM, so a few km
    apart at most); a mirrored or turned frame would miss by degrees."""
    c = cubes["AS15-M-0297"]
    raw = (DATA / "apollo15" / "AS15-M-0297_crop.cub").read_bytes()
    poly = c.label["Polygon"]
    wkt = raw[int(poly["StartByte"]) - 1: int(poly["StartByte"]) - 1 + int(poly["Bytes"])].decode()
    pts = np.array([[float(a), float(b)] for a, b in re.findall(r"(-?[\d.]+) (-?[\d.]+)", wkt)])
    corners_isis = pts[[0, 5, 10, 15]]  # the polygon walks the edges with 5 vertices a side
    S, d = ray(c.camera.photo_from_pixel([[0, 0], [499, 0], [499, 499], [0, 499]]), c.pose, c.camera)
    R = 1737.4e3
    b = d @ S
    P = S + (-b - np.sqrt(b * b - (S @ S - R * R)))[:, None] * d
    lonlat = np.degrees(np.stack([np.arctan2(P[:, 1], P[:, 0]), np.arcsin(P[:, 2] / R)], -1))
    assert np.abs(lonlat - corners_isis).max() < 0.15


def test_apollo_distortion_fit_follows_isis_model(cubes):
    """ISIS's ApolloMetricDistortionMap (undistorted = (1 + k1 r^2 + k2 r^4 + k3 r^6)(d - pp) +
    decentering) against the fitted Brown camera: the undistorted photo coordinates of a grid
    of whole-frame pixels agree within 0.05 px (the reported misfit)."""
    c = cubes["AS15-M-0297"].for_grid(AlphaCube.reduced(22900, 22900, 1012, 1012))
    assert 0 < c.misfit_px < 0.05
    cam, ic = c.camera, c.isis_camera
    cols, rows = np.meshgrid(np.linspace(0, 1011, 9), np.linspace(0, 1011, 9))
    cr = np.stack([cols.ravel(), rows.ravel()], -1)
    ours = cam.undistort_photo(cam.photo_from_pixel(cr))  # principal point kept
    fp = c.alpha.focal_from_colrow(ic) @ np.stack([cr[:, 0], cr[:, 1], np.ones(len(cr))]) * 1e3  # mm
    xu, yu = ic.undistort_mm(*fp)
    theirs = (c.R_isiscam_from_camera[:2, :2].T @ np.stack([xu, yu]) * 1e-3).T
    theirs -= (c.R_isiscam_from_camera[:2, :2].T @ (c.alpha.focal_from_colrow(ic) @ [505.5, 505.5, 1.0]))
    pitch = cam.pixel_pitch[0]
    assert np.abs(ours - theirs).max() / pitch < 0.06
    # and the distortion is real: ~0.4 px at the corners of the whole frame
    assert np.abs(cam.photo_from_pixel(cr) - ours).max() / pitch > 0.2


# ----------------------------------------------------------------------------------------
# CSM ISDs
# ----------------------------------------------------------------------------------------
def _usgscsm_pixel(isd: dict, X: np.ndarray, f_mm: float) -> np.ndarray:
    """usgscsm's frame groundToImage without distortion, re-implemented from its source
    (UsgsAstroFrameSensorModel.cpp, Utilities.cpp computePixel), with spiceypy's q2m; returns
    this project's (col, row) = (sample - 0.5, line - 0.5)."""
    t = isd["center_ephemeris_time"]
    br, ip = isd["body_rotation"], isd["instrument_pointing"]
    R_fix_j = np.reshape(br.get("constant_rotation", np.eye(3).ravel()), (3, 3)) @ spiceypy.q2m(br["quaternions"][0])
    R_sen_j = np.reshape(ip.get("constant_rotation", np.eye(3).ravel()), (3, 3)) @ spiceypy.q2m(ip["quaternions"][0])
    assert abs(br["ephemeris_times"][0] - t) < 1e-3 and abs(ip["ephemeris_times"][0] - t) < 1e-3
    m = R_fix_j @ R_sen_j.T  # sensor -> body
    S = R_fix_j @ np.asarray(isd["instrument_position"]["positions"][0]) * 1e3
    d = (X - S) @ m  # m^T (X - S)
    x = f_mm * d[:, 0] / d[:, 2]
    y = f_mm * d[:, 1] / d[:, 2]
    fs, fl = isd["focal2pixel_samples"], isd["focal2pixel_lines"]
    dc = isd["detector_center"]
    det_s = dc["sample"] + fs[0] + fs[1] * x + fs[2] * y
    det_l = dc["line"] + fl[0] + fl[1] * x + fl[2] * y
    sample = (det_s - isd["starting_detector_sample"]) / isd["detector_sample_summing"]
    line = (det_l - isd["starting_detector_line"]) / isd["detector_line_summing"]
    return np.stack([sample - 0.5, line - 0.5], -1)


@pytest.mark.parametrize("path", ISDS, ids=[p.name for p in ISDS])
def test_every_isd_projects_as_usgscsm(path):
    """Each of the 24 ISDs (geometry without the lens): our camera + pose project points along
    random pixel rays to the pixel usgscsm's frame model gives, to 1e-6 px."""
    fr = read_csm_isd(path, distortion="ignore")
    isd = json.loads(path.read_text())
    f_mm = fr.camera.focal_length * 1e3  # the unit fix (AMICA) is the reader's; the rest is usgscsm's
    w, h = fr.camera.image_size
    rng = np.random.default_rng(2)
    colrow = rng.uniform([0, 0], [w - 1, h - 1], size=(12, 2))
    dist = np.linalg.norm(fr.pose.position)
    X = _points_on_rays(fr.camera, fr.pose, colrow, depth=0.5 * dist)
    got = _pixel_of(fr.camera, fr.pose, X)
    assert np.abs(got - colrow).max() < 1e-6
    assert np.abs(_usgscsm_pixel(isd, X, f_mm) - colrow).max() < 1e-6


def test_isd_count_and_what_is_refused():
    """All 24 ISDs read with distortion 'ignore'; with the distortion fitted, 21 read and 3 are
    refused by name (Lunar Orbiter's 'lunarorbiter' model; MESSENGER MDIS's transverse and
    OSIRIS-REx's strong radial polynomial, which the Brown model misses by > 2 px)."""
    assert len(ISDS) == 24
    refused = {}
    for p in ISDS:
        try:
            read_csm_isd(p)
        except ConfigError as exc:
            refused[p.name] = str(exc)
    assert set(refused) == {"lohighcamera_isd.json", "messmdis_isd.json", "osirisrex_isd.json"}
    assert "optical_distortion.lunarorbiter" in refused["lohighcamera_isd.json"]
    assert all(p.split("_")[0] in msg for p, msg in refused.items())


def test_isd_units_and_conventions():
    """AMICA's focal length 0.1208 is metres (120.8 mm: a 5.8 deg field, the AMICA IK); the
    mirrored read-outs (NEAR MSI, AMICA, New Horizons LORRI) get a pixel_affine; Apollo Metric
    (-200 px/mm samples, look -Z) is a plain rotated camera."""
    amica = read_csm_isd(DATA / "csm-frame-isds" / "hayabusaamica_isd.json")
    assert abs(amica.camera.focal_length - 0.1208) < 1e-12 and amica.notes
    for name in ("msi_isd.json", "hayabusaamica_isd.json", "nhlorri_isd.json"):
        assert read_csm_isd(DATA / "csm-frame-isds" / name).camera.pixel_affine is not None
    apollo = read_csm_isd(DATA / "csm-frame-isds" / "apollometric_isd.json")
    assert apollo.camera.pixel_affine is None and apollo.look_sign == -1


def test_isd_radial_distortion_matches_usgscsm():
    """Cassini ISS's radial model (usgscsm Distortion.cpp: undistorted = distorted (1 - (k0 + k1 r^2
    + k2 r^4)), r in mm): our fitted camera's undistortion agrees with it within the reported
    misfit; Galileo's lone k0 (a scale) is folded into the focal length exactly."""
    path = DATA / "csm-frame-isds" / "cassiniiss_isd.json"
    fr = read_csm_isd(path)
    k = json.loads(path.read_text())["optical_distortion"]["radial"]["coefficients"]
    cam = fr.camera
    cols, rows = np.meshgrid(np.linspace(0, 1023, 7), np.linspace(0, 1023, 7))
    cr = np.stack([cols.ravel(), rows.ravel()], -1)
    xy = cam.photo_from_pixel(cr)
    xy_src = xy + cam.pixel_pitch[0] * 0.5 * np.array([1, -1])  # detector centre 512 (CSM) = col 511.5 + 0.5
    r2 = np.sum((xy_src * 1e3) ** 2, -1, keepdims=True)
    theirs = xy_src * (1 - (k[0] + r2 * (k[1] + r2 * k[2]))) - cam.pixel_pitch[0] * 0.5 * np.array([1, -1])
    assert np.abs(cam.undistort_photo(xy) - theirs).max() / cam.pixel_pitch[0] < max(0.01, 1.5 * fr.misfit_px)
    assert np.abs(xy - theirs).max() / cam.pixel_pitch[0] > 0.1  # the distortion is not nothing
    gal = read_csm_isd(DATA / "csm-frame-isds" / "galileossi_isd.json")
    assert abs(gal.camera.focal_length - 1.50046655964 / (1 + 2.4976983626e-05)) < 1e-12 and gal.notes


# ----------------------------------------------------------------------------------------
# the focal-plane model and bad input
# ----------------------------------------------------------------------------------------
def test_mirrored_focal_plane_becomes_pixel_affine_and_projects():
    """A mirrored read-out (sample = +x/p, line = -y/p, look +Z) cannot be a rotation: the
    camera gets a pixel_affine, R_source_from_camera is proper, and projection agrees with the
    source's definition."""
    p = 10e-6
    M = np.array([[p, 0, -p * 49.5], [0, -p, p * 49.5]])  # focal = M (col, row, 1)
    cam, R, _ = camera_from_focal_plane(focal_length=0.05, focal_from_pixel=M, image_size=(100, 100), look_sign=1)
    assert cam.pixel_affine is not None and abs(np.linalg.det(R) - 1) < 1e-12
    X = np.array([[0.3, -0.2, 10.0], [-1.0, 0.5, 20.0]])  # source frame, in front (+z)
    x_src = 0.05 * X[:, :2] / X[:, 2:]
    colrow_src = np.linalg.solve(M[:, :2], (x_src - M[:, 2]).T).T
    got = cam.pixel_from_photo(project(X, Pose(np.zeros(3), R), cam))
    assert np.abs(got - colrow_src).max() < 1e-9
    with pytest.raises(MonostereoError, match="pixel_affine"):
        cam.camera_matrix_px()


def test_cube_without_spice_tables_is_refused(tmp_path):
    """A cube whose label lists no InstrumentPointing table (not spiceinit-ed) -> DataError naming
    the table and the fix (spiceinit attach=true)."""
    src = (DATA / "apollo15" / "AS15-M-0297_crop.cub").read_bytes()
    bad = src.replace(b"Name                = InstrumentPointing", b"Name                = InstrumentPointinX")
    assert bad != src
    p = tmp_path / "nospice.cub"
    p.write_bytes(bad)
    with pytest.raises(DataError, match="no InstrumentPointing table.*spiceinit"):
        read_isis_cube(p)


def test_table_with_missing_field_is_refused(tmp_path):
    """A table whose field list lacks J2000Z -> DataError naming the table and the field."""
    src = (DATA / "apollo15" / "AS15-M-0297_crop.cub").read_bytes()
    i = src.index(b"Name                 = InstrumentPosition")
    j = src.index(b"Name = J2000Z", i)
    bad = src[:j] + b"Name = J2000W" + src[j + 13:]
    p = tmp_path / "nofield.cub"
    p.write_bytes(bad)
    with pytest.raises(DataError, match="InstrumentPosition.*no field 'J2000Z'"):
        read_isis_cube(p)


def test_time_outside_table_is_refused():
    """An exposure 10 s away from the one-record tables -> DataError naming the table and ET."""
    with pytest.raises(DataError, match="outside the table"):
        read_isis_cube(CUBES[0], et=read_isis_cube(CUBES[0]).et + 10.0)


def test_line_scanner_isd_is_refused(tmp_path):
    """An ISD of a line scanner (name_model USGS_ASTRO_LINE_SCANNER_SENSOR_MODEL) -> ConfigError
    naming name_model and the file."""
    isd = json.loads(ISDS[0].read_text())
    isd["name_model"] = "USGS_ASTRO_LINE_SCANNER_SENSOR_MODEL"
    p = tmp_path / "ls_isd.json"
    p.write_text(json.dumps(isd))
    with pytest.raises(ConfigError, match="ls_isd.json.*name_model.*LINE_SCANNER"):
        read_csm_isd(p)


def test_distortion_fit_recovers_opencv_coefficients():
    """Distortion.fit on points distorted by known Brown coefficients recovers them
    (cv2.projectPoints' model, our Distortion.apply)."""
    d0 = Distortion(k1=-0.05, k2=0.01, k3=-0.002, p1=2e-4, p2=-1e-4)
    u, v = np.meshgrid(np.linspace(-0.5, 0.5, 15), np.linspace(-0.4, 0.4, 13))
    d, misfit = Distortion.fit(u, v, *d0.apply(u, v))
    assert misfit < 1e-12
    assert np.allclose(d.opencv_coefficients(), d0.opencv_coefficients(), atol=1e-9)


def test_null_detector_center_is_the_image_centre(tmp_path):
    """detector_center = null (some ALE drivers): the image's own centre (image_samples / 2,
    image_lines / 2 in CSM pixels, with summing and starting pixels) is the detector centre;
    projection agrees with usgscsm's formula given that centre."""
    isd = json.loads((DATA / "csm-frame-isds" / "mexsrc_isd.json").read_text())
    isd["detector_center"] = None
    p = tmp_path / "null_isd.json"
    p.write_text(json.dumps(isd))
    fr = read_csm_isd(p, distortion="ignore")
    assert any("detector_center is null" in n for n in fr.notes)
    w, h = fr.camera.image_size
    colrow = np.array([[10.0, 20.0], [w - 5.0, h / 2], [w / 3, h - 1.0]])
    X = _points_on_rays(fr.camera, fr.pose, colrow, depth=0.5 * np.linalg.norm(fr.pose.position))
    isd["detector_center"] = {"sample": w / 2, "line": h / 2}
    assert np.abs(_usgscsm_pixel(isd, X, fr.camera.focal_length * 1e3) - colrow).max() < 1e-6
