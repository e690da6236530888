"""The bad-input catalogue (issue 11): every command, table-driven.

Each case runs one command line in-process (typer's CliRunner, through the real root
group, so usage errors go through the same one-line handler as ``monostereo`` itself) in a
shared folder of valid inputs, and asserts what docs/DEVELOPING.md ("Errors") promises:
exit code 2, exactly one line on stderr starting with ``error:`` that names the bad value
(a substring given per case), no traceback, and every file and folder the user had
unchanged (a SHA-256 snapshot of the whole folder before and after; nothing created).

The inputs come from a real 64 px simulation of the default scene (``simulate_default``)
and the job ``job-from-manifest`` writes for it; file mutations are made with tomllib /
tomli_w (TOML), json (manifests) and plain text edits (CSV, truncated PNG).
"""

from __future__ import annotations

import hashlib
import json
import os
import tomllib
from pathlib import Path

import pytest
import tomli_w
from typer.testing import CliRunner

from monostereo.cli.main import app

runner = CliRunner()

# ----------------------------------------------------------------------------------------
# the cases: (id, files to create {name: text or bytes or callable(world) -> text/bytes}, args, expect)
# ----------------------------------------------------------------------------------------
CASES: list[tuple[str, dict, list[str], str]] = []


def case(cid: str, args: list[str], expect: str, files: dict | None = None) -> None:
    CASES.append((cid, files or {}, args, expect))


# --- tilt --------------------------------------------------------------------------------
TILT = ["tilt", "--s1", "0,0,1000", "--d", "500,0,1001", "--s2", "1000,0,1000"]


def tilt_with(**over):
    args = list(TILT)
    for k, v in over.items():
        flag = "--" + k.replace("_", "-")
        if flag in args:
            args[args.index(flag) + 1] = v
        else:
            args += [flag, v]
    return args


for cid, val in (("short", "1,2"), ("letters", "a,b,c"), ("nan", "nan,0,0"), ("inf", "inf,0,0"), ("empty", ""),
                 ("four", "1,2,3,4"), ("word", "x")):
    case(f"tilt-s1-{cid}", tilt_with(s1=val), "--s1")
    case(f"tilt-s2-{cid}", tilt_with(s2=val), "--s2")
case("tilt-d-nan", tilt_with(d="0,nan,0"), "--d")
case("tilt-same-stations", tilt_with(s2="0,0,1000"), "S1")
case("tilt-method", tilt_with(method="spline"), "spline")
case("tilt-kepler-no-mu", tilt_with(method="kepler"), "mu")
case("tilt-mu-negative", tilt_with(method="kepler", mu="-1"), "mu")
case("tilt-mu-nan", tilt_with(method="kepler", mu="nan"), "mu")
case("tilt-mu-text", tilt_with(mu="abc"), "--mu")
case("tilt-times-two", tilt_with(times="0,1"), "--times")
case("tilt-times-decreasing", tilt_with(times="2,1,0"), "times")
case("tilt-times-nan", tilt_with(times="nan,1,2"), "--times")
case("tilt-vertical-zero", tilt_with(vertical="0,0,0"), "vertical")
case("tilt-rotation-alone", tilt_with(frame_rotation="0,0,1"), "--frame-rotation")
case("tilt-json-value", tilt_with() + ["--json", "true"], "true")
case("tilt-unknown-option", tilt_with() + ["--foo"], "--foo")
case("tilt-missing-s1", ["tilt", "--d", "1,0,0", "--s2", "2,0,0"], "--s1")
case("tilt-collinear-circle", tilt_with(d="500,0,1000", method="circle"), "collinear")

# --- spin-geometry -----------------------------------------------------------------------
GEO = ["spin-geometry", "--axis-point", "0,0,0", "--axis-dir", "0,0,1", "--camera", "0,-5,0", "--angle-deg", "10"]


def geo_with(flag, value):
    args = list(GEO)
    args[args.index(flag) + 1] = value
    return args


for cid, val in (("nan", "nan"), ("inf", "inf"), ("zero", "0"), ("full-turn", "400"), ("text", "abc")):
    case(f"geo-angle-{cid}", geo_with("--angle-deg", val), "--angle-deg")
case("geo-axis-zero", geo_with("--axis-dir", "0,0,0"), "axis")
case("geo-axis-point-short", geo_with("--axis-point", "1,2"), "--axis-point")
case("geo-camera-nan", geo_with("--camera", "nan,0,0"), "--camera")
case("geo-camera-on-axis", geo_with("--camera", "0,0,5"), "axis")
case("geo-opk-short", GEO + ["--camera-opk-deg", "1,2"], "--camera-opk-deg")
case("geo-missing-angle", GEO[:-2], "--angle-deg")

# --- simulate ----------------------------------------------------------------------------
SIM = ["simulate", "--default", "--size", "64", "--quiet", "--out"]
case("sim-seed-negative", SIM + ["new_sim", "--seed", "-1"], "--seed")
case("sim-seed-text", SIM + ["new_sim", "--seed", "abc"], "--seed")
for v in ("0", "5", "100000", "-3"):
    case(f"sim-size-{v}", ["simulate", "--default", "--size", v, "--out", "new_sim"], "size")
case("sim-neither", ["simulate", "--out", "new_sim"], "--default")
case("sim-both", ["simulate", "scene.toml", "--default", "--out", "new_sim"], "--default")
case("sim-scene-missing", ["simulate", "nosuch.toml", "--out", "new_sim"], "nosuch.toml")
case("sim-out-file", SIM + ["notes.txt"], "notes.txt")
case("sim-out-cwd", SIM + ["."], "'.'")
case("sim-out-foreign", SIM + ["sim"], "job.toml")
case("sim-out-under-file", SIM + ["notes.txt/sub"], "notes.txt")
case("sim-scene-syntax", ["simulate", "bad_syntax.toml", "--out", "new_sim"], "bad_syntax.toml",
     {"bad_syntax.toml": "[camera\nfocal_length_mm = 1\n"})
case("sim-scene-empty-utf16", ["simulate", "utf16.toml", "--out", "new_sim"], "UTF-8",
     {"utf16.toml": "seed = 1\n".encode("utf-16")})

SCENE_NUMBERS = [("", "seed"), ("planet", "lat_deg"), ("planet", "lon_deg"), ("terrain", "relief_scale"),
                 ("terrain", "sun_elevation_deg"), ("terrain", "sun_azimuth_deg"), ("orbit", "altitude_km"),
                 ("orbit", "heading_deg"), ("camera", "focal_length_mm"), ("camera", "pixel_pitch_um"),
                 ("camera", "exposure_ms"), ("frames", "count"), ("frames", "base_to_height"),
                 ("inertial_unit", "noise_sigma_m"), ("render", "samples_per_pixel"), ("render", "bit_depth"),
                 ("check_points", "count")]


def mutate_toml(source: str, section: str, key: str, value, *, drop: bool = False):
    """A callable(world) -> TOML text: ``source`` (a world key) with section.key set to value."""

    def make(w):
        data = tomllib.loads(w[source])
        table = data if not section else data.setdefault(section, {})
        if drop:
            table.pop(key, None)
        else:
            table[key] = value
        return tomli_w.dumps(data)

    return make


for sec, key in SCENE_NUMBERS:
    for vid, val in (("bool", True), ("nan", float("nan")), ("text", "ten")):
        name = f"scene_{sec or 'top'}_{key}_{vid}.toml"
        case(f"scene-{sec or 'top'}-{key}-{vid}", ["simulate", name, "--out", "new_sim"], key,
             {name: mutate_toml("scene", sec, key, val)})
case("scene-seed-negative", ["simulate", "scene_seed_neg.toml", "--out", "new_sim"], "seed",
     {"scene_seed_neg.toml": mutate_toml("scene", "", "seed", -1)})
case("scene-unknown-key", ["simulate", "scene_unknown.toml", "--out", "new_sim"], "focal_mm",
     {"scene_unknown.toml": mutate_toml("scene", "camera", "focal_mm", 14.0)})
case("scene-negative-altitude", ["simulate", "scene_alt.toml", "--out", "new_sim"], "altitude_km",
     {"scene_alt.toml": mutate_toml("scene", "orbit", "altitude_km", -50.0)})
case("scene-shadows-number", ["simulate", "scene_shadows.toml", "--out", "new_sim"], "shadows",
     {"scene_shadows.toml": mutate_toml("scene", "terrain", "shadows", 1)})

# --- accuracy ----------------------------------------------------------------------------
ACC = ["accuracy", "--trials", "0", "--json"]
for flag in ("--altitude-km", "--focal-mm", "--pixel-um", "--base-km", "--time-s", "--d-sigma-m", "--s-sigma-m",
             "--timing-sigma-s", "--focal-sigma-um", "--pp-sigma-um", "--image-sigma-px"):
    for vid, val in (("text", "abc"), ("nan", "nan"), ("negative", "-1")):
        case(f"acc{flag}-{vid}", ACC + [flag, val], flag)
for vid, val in (("text", "abc"), ("zero", "0"), ("negative", "-5"), ("fraction", "1.5")):
    case(f"acc-image-px-{vid}", ACC + ["--image-px", val], "--image-px")
for vid, val in (("few", "5"), ("negative", "-1"), ("text", "abc"), ("huge", "20000000")):
    case(f"acc-trials-{vid}", ["accuracy", "--trials", val], "--trials")
case("acc-seed-negative", ACC + ["--seed", "-1"], "--seed")
case("acc-seed-text", ACC + ["--seed", "x"], "--seed")
case("acc-planet", ACC + ["--planet", "pluto"], "pluto")
case("acc-attitude", ACC + ["--attitude", "sideways"], "sideways")
case("acc-method", ACC + ["--method", "spline"], "spline")
case("acc-base-and-time", ACC + ["--base-km", "10", "--time-s", "5"], "--time-s")
case("acc-plan-missing", ACC + ["--plan", "nosuch_plan.toml"], "nosuch_plan.toml")
case("acc-plots-file", ACC + ["--plots", "notes.txt"], "notes.txt")
case("acc-plots-foreign", ACC + ["--plots", "sim"], "'sim'")
for vid, text, expect in (
        ("bool", "[camera]\nfocal_length_mm = true\n", "focal_length_mm"),
        ("nan", "[orbit]\naltitude_km = nan\n", "altitude_km"),
        ("text", "[orbit]\naltitude_km = \"high\"\n", "altitude_km"),
        ("unknown", "[camera]\nfocal_mm = 100.0\n", "focal_mm"),
        ("trials-few", "[study]\ntrials = 50\n", "trials"),
        ("seed-negative", "[study]\nseed = -1\n", "seed"),
        ("syntax", "[orbit]\naltitude_km = = 3\n", "plan_syntax.toml"),
        ("image-bool", "[camera]\nfocal_length_mm = 100.0\npixel_pitch_um = 7.0\nimage_size_px = true\n", "image_size_px"),
        ("sigma-negative", "[trajectory]\nd_sigma_m = -0.01\n", "d_sigma_m"),
        ("inf", "[orbit]\nbase_km = inf\n", "base_km"),
        ("old-flat-key", "altitude_km = 100.0\n", "'altitude_km' is now 'orbit.altitude_km'")):
    name = "plan_syntax.toml" if vid == "syntax" else f"plan_{vid}.toml"
    case(f"acc-plan-{vid}", ACC + ["--plan", name], expect, {name: text})

# --- intersect ---------------------------------------------------------------------------
INTERSECT_JOB = """[camera]
focal_length_mm = 100.0
pixel_pitch_um = 10.0
image_size_px = [4000, 4000]

[[frames]]
name = "A"
position_m = [0.0, 0.0, 1000.0]
opk_deg = [0.0, 0.0, 0.0]

[[frames]]
name = "B"
position_m = [100.0, 0.0, 1000.0]
opk_deg = [0.0, 0.0, 0.0]
"""
OBS = "point_id,frame,x_mm,y_mm\np1,A,1.0,0.5\np1,B,-9.0,0.5\np2,A,-2.0,1.0\np2,B,-12.0,1.0\n"
INT = ["intersect", "ij.toml", "--observations", "obs.csv", "--out", "pts.csv"]


case("int-job-missing", ["intersect", "nosuch_job.toml", "--observations", "obs.csv", "--out", "pts.csv"],
     "nosuch_job.toml")
case("int-obs-missing", ["intersect", "ij.toml", "--observations", "nosuch.csv", "--out", "pts.csv"], "nosuch.csv")
case("int-model", INT + ["--model", "magic"], "magic")
for vid, val in (("zero", "0"), ("negative", "-1"), ("nan", "nan")):
    case(f"int-sigma-{vid}", INT + ["--sigma-px", val], "--sigma-px")
for vid, val in (("negative", "-1"), ("nan", "nan")):
    case(f"int-min-angle-{vid}", INT + ["--min-angle-deg", val], "--min-angle-deg")
case("int-out-dir", ["intersect", "ij.toml", "--observations", "obs.csv", "--out", "sim"], "sim")
case("int-out-foreign", ["intersect", "ij.toml", "--observations", "obs.csv", "--out", "notes.txt"], "notes.txt")
for vid, text, expect in (
        ("no-column", "point_id,frame,x_mm\np1,A,1\n", "y_mm"),
        ("text", "point_id,frame,x_mm,y_mm\np1,A,one,0.5\np1,B,-9,0.5\n", "one"),
        ("nan", "point_id,frame,x_mm,y_mm\np1,A,nan,0.5\np1,B,-9,0.5\n", "nan"),
        ("unknown-frame", "point_id,frame,x_mm,y_mm\np1,A,1,0.5\np1,C,-9,0.5\n", "C"),
        ("duplicate", "point_id,frame,x_mm,y_mm\np1,A,1,0.5\np1,A,1,0.5\np1,B,-9,0.5\n", "p1"),
        ("outside-frame", "point_id,frame,x_mm,y_mm\np1,A,500,0.5\np1,B,-9,0.5\n", "500"),
        ("pixels-outside", "point_id,frame,col,row\np1,A,9000,10\np1,B,100,10\n", "frame"),
        ("empty", "", "empty"),
        ("short-row", "point_id,frame,x_mm,y_mm\np1,A\n", "line 2"),
        ("empty-id", "point_id,frame,x_mm,y_mm\n,A,1,0.5\n", "point_id")):
    name = f"obs_{vid}.csv"
    case(f"int-obs-{vid}", ["intersect", "ij.toml", "--observations", name, "--out", "pts.csv"], expect, {name: text})
case("int-obs-latin1", ["intersect", "ij.toml", "--observations", "obs_latin1.csv", "--out", "pts.csv"], "UTF-8",
     {"obs_latin1.csv": "point_id,frame,x_mm,y_mm\np\xe9,A,1,0.5\np\xe9,B,-9,0.5\n".encode("latin-1")})


def intersect_job(mut):
    def make(w):
        data = tomllib.loads(INTERSECT_JOB)
        mut(data)
        return tomli_w.dumps(data)

    return make


def _set(path, value):
    def mut(d):
        t = d
        for p in path[:-1]:
            t = t[p]
        t[path[-1]] = value

    return mut


for vid, mut, expect in (
        ("focal-bool", _set(["camera", "focal_length_mm"], True), "focal_length_mm"),
        ("focal-negative", _set(["camera", "focal_length_mm"], -100.0), "focal_length_mm"),
        ("pitch-bool", _set(["camera", "pixel_pitch_um"], True), "pixel_pitch_um"),
        ("size-text", _set(["camera", "image_size_px"], "big"), "image_size_px"),
        ("position-nan", _set(["frames", 0, "position_m"], [float("nan"), 0.0, 1000.0]), "position_m"),
        ("position-short", _set(["frames", 0, "position_m"], [0.0, 0.0]), "position_m"),
        ("opk-bool", _set(["frames", 1, "opk_deg"], [True, 0.0, 0.0]), "opk_deg"),
        ("unknown-key", _set(["camera", "focal_mm"], 100.0), "focal_mm"),
        ("name-empty", _set(["frames", 1, "name"], ""), "name"),
        ("same-station", _set(["frames", 1, "position_m"], [0.0, 0.0, 1000.0]), "position_m")):
    name = f"ij_{vid}.toml"
    case(f"int-job-{vid}", ["intersect", name, "--observations", "obs.csv", "--out", "pts.csv"], expect,
         {name: intersect_job(mut)})
case("int-job-no-frames", ["intersect", "ij_noframes.toml", "--observations", "obs.csv", "--out", "pts.csv"],
     "frames", {"ij_noframes.toml": "[camera]\nfocal_length_mm = 100.0\n"})
case("int-job-syntax", ["intersect", "ij_syntax.toml", "--observations", "obs.csv", "--out", "pts.csv"],
     "ij_syntax.toml", {"ij_syntax.toml": "[camera\n"})

# --- job-from-manifest -------------------------------------------------------------------
JFM = ["job-from-manifest", "sim", "--out", "new_job.toml"]
case("jfm-missing", ["job-from-manifest", "nosuch_sim", "--out", "new_job.toml"], "nosuch_sim")
for vid, val in (("negative", "-1"), ("nan", "nan"), ("inf", "inf")):
    case(f"jfm-d-sigma-{vid}", JFM + ["--d-sigma-m", val], "--d-sigma-m")
case("jfm-method", JFM + ["--method", "spline"], "spline")
case("jfm-trajectory", JFM + ["--trajectory", "tle"], "tle")
case("jfm-out-dir", ["job-from-manifest", "sim", "--out", "sim"], "sim")
case("jfm-out-foreign", ["job-from-manifest", "sim", "--out", "notes.txt"], "notes.txt")
case("jfm-out-edited-job", ["job-from-manifest", "sim", "--out", "edited_job.toml"], "edited_job.toml",
     {"edited_job.toml": lambda w: w["job"].replace("refine = true", "refine = false")})


def manifest_variant(kind):
    def make(w):
        text = w["manifest"]
        if kind == "truncated":
            return text[: len(text) // 2]
        data = json.loads(text)
        if kind == "empty":
            return "{}"
        if kind == "list":
            return "[1, 2]"
        if kind == "no-trajectory":
            data.pop("trajectory")
        if kind == "frames-text":
            data["frames"] = "two"
        if kind == "camera-missing":
            data.pop("camera")
        if kind == "position-text":
            data["frames"][0]["position_m"] = "here"
        return json.dumps(data)

    return make


for kind in ("truncated", "empty", "list", "no-trajectory", "frames-text", "camera-missing", "position-text"):
    name = f"man_{kind}.json"
    case(f"jfm-manifest-{kind}", ["job-from-manifest", name, "--out", "new_job.toml"], name,
         {name: manifest_variant(kind)})

# --- reconstruct -------------------------------------------------------------------------
REC = ["reconstruct", "job.toml", "--quiet", "--out"]
case("rec-job-missing", ["reconstruct", "nosuch_job.toml", "--out", "new_rec"], "nosuch_job.toml")
for v in ("0", "9", "-1"):
    case(f"rec-from-{v}", REC + ["new_rec", "--from", v], "--from")
case("rec-from-text", REC + ["new_rec", "--from", "abc"], "--from")
case("rec-out-file", REC + ["notes.txt"], "notes.txt")
case("rec-out-foreign-sim", REC + ["sim"], "sim")
case("rec-out-under-file", REC + ["notes.txt/rec"], "notes.txt")
case("rec-from-missing-records", REC + ["new_rec", "--from", "4"], "stage 1 (load)")

JOB_MUTATIONS = [
    ("focal-bool", "camera", "focal_length_mm", True),
    ("focal-nan", "camera", "focal_length_mm", float("nan")),
    ("focal-text", "camera", "focal_length_mm", "long"),
    ("focal-negative", "camera", "focal_length_mm", -14.0),
    ("pitch-bool", "camera", "pixel_pitch_um", True),
    ("pitch-zero", "camera", "pixel_pitch_um", 0.0),
    ("size-bool", "camera", "image_size_px", True),
    ("size-short", "camera", "image_size_px", [64]),
    ("size-zero", "camera", "image_size_px", [0, 0]),
    ("camera-unknown", "camera", "focal_mm", 14.0),
    ("s1-short", "trajectory", "s1_m", [1.0, 2.0]),
    ("s1-bool", "trajectory", "s1_m", True),
    ("s1-nan", "trajectory", "s1_m", [float("nan"), 0.0, 0.0]),
    ("d-text", "trajectory", "d_m", "middle"),
    ("d-sigma-negative", "trajectory", "d_sigma_m", -1.0),
    ("d-sigma-bool", "trajectory", "d_sigma_m", True),
    ("method", "trajectory", "method", "spline"),
    ("times-decreasing", "trajectory", "times_s", [10.0, 5.0, 0.0]),
    ("trajectory-unknown", "trajectory", "s3_m", [0.0, 0.0, 0.0]),
    ("spacing-negative", "options", "dem_spacing_m", -1.0),
    ("spacing-zero", "options", "dem_spacing_m", 0.0),
    ("spacing-bool", "options", "dem_spacing_m", True),
    ("features-negative", "options", "max_features", -1),
    ("features-fraction", "options", "max_features", 1.5),
    ("features-bool", "options", "max_features", True),
    ("block-even", "options", "dense_block_px", 4),
    ("height-range-reversed", "options", "height_range_m", [5.0, 1.0]),
    ("height-range-nan", "options", "height_range_m", [float("nan"), 1.0]),
    ("refine-number", "options", "refine", 1),
    ("refine-mode", "options", "refine_mode", "all"),
    ("model", "options", "model", "magic"),
    ("epipolar-key", "options", "max_epipolar_px", 2.0),
    ("min-angle-negative", "options", "min_angle_deg", -1.0),
    ("fill-negative", "options", "fill_holes_cells", -1),
    ("outputs-number", "outputs", "dem", 1),
    ("attitude-law", "attitude", "law", "spin"),
    ("attitude-sigma-zero", "attitude", "sigma_deg", 0.0),
    ("planet-lat", "planet", "lat_deg", 100.0),
    ("truth-dem-missing", "truth", "dem", "nosuch_truth.tif"),
    ("truth-tilt-bool", "truth", "tilt_rad", True),
]
for vid, sec, key, val in JOB_MUTATIONS:
    name = f"job_{vid}.toml"
    expect = "nosuch_truth.tif" if vid == "truth-dem-missing" else key
    case(f"rec-job-{vid}", ["reconstruct", name, "--quiet", "--out", "new_rec"], expect,
         {name: mutate_toml("job", sec, key, val)})
case("rec-job-camera-missing", ["reconstruct", "job_nocam.toml", "--out", "new_rec"], "camera",
     {"job_nocam.toml": lambda w: tomli_w.dumps({k: v for k, v in tomllib.loads(w["job"]).items() if k != "camera"})})
case("rec-job-one-frame", ["reconstruct", "job_oneframe.toml", "--out", "new_rec"], "frames",
     {"job_oneframe.toml": lambda w: tomli_w.dumps({**tomllib.loads(w["job"]),
                                                    "frames": tomllib.loads(w["job"])["frames"][:1]})})
case("rec-job-unknown-section", ["reconstruct", "job_section.toml", "--out", "new_rec"], "matching",
     {"job_section.toml": lambda w: w["job"] + "\n[matching]\nratio = 0.8\n"})
case("rec-job-syntax", ["reconstruct", "job_syntax.toml", "--out", "new_rec"], "job_syntax.toml",
     {"job_syntax.toml": lambda w: w["job"] + "\n[[frames]\n"})


def image_job(image1: str):
    def make(w):
        data = tomllib.loads(w["job"])
        data["frames"][0]["image"] = image1
        return tomli_w.dumps(data)

    return make


case("rec-image-missing", ["reconstruct", "job_noimage.toml", "--quiet", "--out", "new_rec"], "nosuch.png",
     {"job_noimage.toml": image_job("nosuch.png")})
case("rec-image-truncated", ["reconstruct", "job_trunc.toml", "--quiet", "--out", "new_rec"], "truncated",
     {"job_trunc.toml": image_job("trunc.png"), "trunc.png": lambda w: w["frame1"][:-52]})
case("rec-image-corrupt", ["reconstruct", "job_flip.toml", "--quiet", "--out", "new_rec"], "CRC",
     {"job_flip.toml": image_job("flip.png"),
      "flip.png": lambda w: w["frame1"][:100] + bytes([w["frame1"][100] ^ 1]) + w["frame1"][101:]})
case("rec-image-not-image", ["reconstruct", "job_text_image.toml", "--quiet", "--out", "new_rec"], "text.png",
     {"job_text_image.toml": image_job("text.png"), "text.png": "not a png\n"})
case("rec-image-wrong-size", ["reconstruct", "job_size.toml", "--quiet", "--out", "new_rec"], "image_size_px",
     {"job_size.toml": mutate_toml("job", "camera", "image_size_px", [128, 128])})


def eph_variant(kind):
    def make(w):
        lines = w["ephemeris"].splitlines()
        if kind == "header":
            lines[0] = "t,x,y,z"
        elif kind == "text":
            lines[2] = ",".join(["a"] * len(lines[2].split(",")))
        elif kind == "nan":
            lines[2] = ",".join(["nan"] * len(lines[2].split(",")))
        elif kind == "decreasing":
            lines[1], lines[2] = lines[2], lines[1]
        elif kind == "short-row":
            lines[2] = lines[2].split(",")[0]
        elif kind == "one-row":
            lines = lines[:2]
        return "\n".join(lines) + "\n"

    return make


for kind, expect in (("header", "header"), ("text", "non-number"), ("nan", "NaN"), ("decreasing", "increasing"),
                     ("short-row", "values"), ("one-row", "2 rows")):
    csv_name = f"eph_{kind}.csv"
    job_name = f"job_eph_{kind}.toml"
    case(f"rec-ephemeris-{kind}", ["reconstruct", job_name, "--quiet", "--out", "new_rec"], expect,
         {csv_name: eph_variant(kind), job_name: (lambda n: lambda w: w["eph_job"].replace("eph_ephemeris.csv", n))(
             csv_name)})

# --- spin --------------------------------------------------------------------------------
SPIN_JOB = """[camera]
focal_length_mm = 8.0
pixel_pitch_um = 10.0
image_size_px = [64, 64]

[[frames]]
image = "sim/frame_01.png"
time_s = 0.0

[[frames]]
image = "sim/frame_02.png"
time_s = 1.0
"""
case("spin-neither", ["spin", "--out", "new_spin"], "--demo")
case("spin-both", ["spin", "spin_job.toml", "--demo", "--out", "new_spin"], "--demo")
case("spin-seed-negative", ["spin", "--demo", "--out", "new_spin", "--seed", "-1"], "--seed")
case("spin-frames-text", ["spin", "--demo", "--out", "new_spin", "--frames", "abc"], "--frames")
case("spin-size-small", ["spin", "--demo", "--out", "new_spin", "--size", "10"], "size")
case("spin-samples", ["spin", "--demo", "--out", "new_spin", "--samples", "3"], "samples")
case("spin-exposure-nan", ["spin", "--demo", "--out", "new_spin", "--exposure", "nan"], "exposure")
case("spin-exposure-negative", ["spin", "--demo", "--out", "new_spin", "--exposure", "-1"], "exposure")
case("spin-frames-one", ["spin", "--demo", "--out", "new_spin", "--frames", "1"], "frames")
case("spin-job-missing", ["spin", "nosuch_spin.toml", "--out", "new_spin"], "nosuch_spin.toml")
case("spin-out-file", ["spin", "spin_job.toml", "--out", "notes.txt"], "notes.txt")


def spin_job(mut):
    def make(w):
        data = tomllib.loads(SPIN_JOB)
        mut(data)
        return tomli_w.dumps(data)

    return make


for vid, mut, expect in (
        ("focal-bool", _set(["camera", "focal_length_mm"], True), "focal_length_mm"),
        ("scale-negative", _set(["scale"], {"distance_to_axis_m": -1.0}), "distance_to_axis_m"),
        ("scale-bool", _set(["scale"], {"distance_to_axis_m": True}), "distance_to_axis_m"),
        ("scale-nan", _set(["scale"], {"distance_to_axis_m": float("nan")}), "distance_to_axis_m"),
        ("unknown-key", _set(["camera", "focal_mm"], 8.0), "focal_mm"),
        ("adjust-sigma", _set(["adjust"], {"sigma_px": -1.0}), "sigma_px"),
        ("frames-empty", _set(["frames"], []), "frames"),
        ("time-text", _set(["frames", 1, "time_s"], "later"), "time_s"),
        ("matching-gap", _set(["matching"], {"max_gap": 0}), "max_gap")):
    name = f"spin_{vid}.toml"
    case(f"spin-job-{vid}", ["spin", name, "--out", "new_spin"], expect, {name: spin_job(mut)})

# --- demo, version -----------------------------------------------------------------------
case("demo-seed-negative", ["demo", "--out", "new_demo", "--seed", "-1"], "--seed")
case("demo-size-zero", ["demo", "--out", "new_demo", "--size", "0"], "size")
case("demo-size-text", ["demo", "--out", "new_demo", "--size", "abc"], "--size")
case("demo-out-file", ["demo", "--out", "notes.txt", "--size", "64"], "notes.txt")
case("version-unknown-option", ["version", "--verbose"], "--verbose")
case("no-such-command", ["reconstrukt", "job.toml"], "reconstrukt")


# ----------------------------------------------------------------------------------------
# the world: valid inputs every case starts from
# ----------------------------------------------------------------------------------------
def _snapshot(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        rel = os.path.relpath(dirpath, root)
        out[rel + "/"] = None
        for f in filenames:
            p = Path(dirpath) / f
            out[os.path.join(rel, f)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from monostereo.pipeline.simulate import simulate_default

    root = tmp_path_factory.mktemp("world")
    cwd = os.getcwd()
    os.chdir(root)
    try:
        simulate_default(root / "sim", size=64, render={"samples_per_pixel": 1}, check_points={"count": 5})
        for args in (["job-from-manifest", "sim", "--out", "job.toml"],
                     ["job-from-manifest", "sim", "--out", "eph.toml", "--trajectory", "ephemeris"]):
            r = runner.invoke(app, args)
            assert r.exit_code == 0, r.output
        (root / "sim" / "job.toml").write_text("# the user's own job\n")  # a foreign file in the simulation
        (root / "notes.txt").write_text("my notes\n")
        (root / "scene.toml").write_text((root / "sim" / "scene.toml").read_text())
        (root / "ij.toml").write_text(INTERSECT_JOB)
        (root / "obs.csv").write_text(OBS)
        (root / "spin_job.toml").write_text(SPIN_JOB)
        w = {"job": (root / "job.toml").read_text(), "scene": (root / "scene.toml").read_text(),
             "manifest": (root / "sim" / "manifest.json").read_text(),
             "ephemeris": (root / "eph_ephemeris.csv").read_text(), "eph_job": (root / "eph.toml").read_text(),
             "frame1": (root / "sim" / "frame_01.png").read_bytes()}
        for _, files, _, _ in CASES:
            for name, content in files.items():
                data = content(w) if callable(content) else content
                p = root / name
                if isinstance(data, bytes):
                    p.write_bytes(data)
                else:
                    p.write_text(data, encoding="utf-8")
    finally:
        os.chdir(cwd)
    return root


def test_the_catalogue_has_200_cases_across_all_commands():
    """Issue 11: at least 200 cases, and every command of the CLI appears."""
    assert len(CASES) >= 200
    assert len({c[0] for c in CASES}) == len(CASES)  # unique ids
    commands = {c[2][0] for c in CASES}
    assert {"tilt", "spin-geometry", "simulate", "accuracy", "intersect", "job-from-manifest", "reconstruct", "spin",
            "demo", "version"} <= commands


@pytest.mark.parametrize("cid,files,args,expect", CASES, ids=[c[0] for c in CASES])
def test_bad_input(world, monkeypatch, cid, files, args, expect):
    """Exit code 2, one line on stderr naming the value, no traceback, nothing changed."""
    monkeypatch.chdir(world)
    before = _snapshot(world)
    r = runner.invoke(app, args)
    after = _snapshot(world)
    err = r.stderr
    assert r.exit_code == 2, f"exit {r.exit_code}; stdout {r.stdout[-500:]!r}; stderr {err[-800:]!r}; {r.exception!r}"
    assert "Traceback" not in r.output
    assert isinstance(r.exception, SystemExit)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert expect.lower() in lines[0].lower(), f"{expect!r} not named in: {lines[0]}"
    assert after == before, sorted(set(after.items()) ^ set(before.items()))
