"""Calibration suite: does the tool's own precision hold on every planet and attitude law?

Each scene is what a new user does, with the defaults they get: ``simulate`` (the default scene
with the scene's overrides) -> ``job-from-manifest`` (:func:`write_job_from_manifest`, every
option left at its default: ``method = "auto"``, refinement on) -> ``reconstruct``. The scenes
span the Moon, Mars and the Earth; velocity, nadir and inertial attitude; B/H 0.1-0.6;
altitudes 20-400 km; D noise 1 cm - 1 m; with and without lens distortion; 8- and 16-bit
frames; two real DEMs that ship with matplotlib (``jacksboro_fault_dem.npz``, SRTM 3", and
``topobathy.npz``, a real topography/bathymetry grid of the Pacific North-West).

Columns: the refined tilt's error and its sigma (rad), the best trajectory reading's error, the
DEM's bias (mean error), NMAD and RMSE against the truth (m), the predicted random sigma per
cell (median) and the predicted systematic (pose/tilt) sigma, and RMSE / predicted, predicted =
hypot(random, systematic). The targets of issue 12 per scene: |bias| < 0.25 NMAD or within 2
predicted systematic sigmas; RMSE / predicted in [0.8, 1.25]; |refined tilt error| <= |best
reading's error| + its sigma. The PEER of the ratio is the achieved RMSE of the same run.

The ``holdout-`` scenes (``HOLDOUT``) were added after the fitted parameters of the
precision model (``options.dense_sigma_px``, the curvature term ``match.dense.CURVATURE_GAIN``
/ ``CURVATURE_NOISE`` and ``products.dem.SLOPE_MATCH_GAIN``: 0.067 px, 0.05, 0, 0.26, fitted
together on the fifteen others by ``benchmarks/calibration_fit.py``, the third fit; 0.09 px,
0.10, 0.02, 0.4 before) and were never used to fit anything: they validate that fit (four after
the second fit, three more with the fix of the matcher at the frames' edges, docs/calibration.md,
"The frames' edges", and three after the third fit, "The third fit"). ``--stages`` adds, per scene, the decomposition of the height error against the truth
(``benchmarks/calibration_stages.py``: the pose part, the matcher's part and its bias in px,
the gridding part).

Run: ``.venv/bin/python benchmarks/calibration.py [--size 384] [--only NAME ...] [--json] [--stages]
[--keep DIR]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

#: The scenes: name -> overrides of the default scene (the Moon, 50 km, velocity, B/H 0.25).
SCENES: dict[str, dict] = {
    "moon-velocity-50km": dict(),
    "mars-velocity-120km-bh0.1": dict(planet={"name": "mars"}, orbit={"altitude_km": 120.0},
                                      frames={"count": 2, "base_to_height": 0.1}, inertial_unit={"noise_sigma_m": 0.02}),
    "mars-nadir-120km-bh0.1": dict(planet={"name": "mars"}, orbit={"altitude_km": 120.0}, attitude={"law": "nadir"},
                                   frames={"count": 2, "base_to_height": 0.1}, inertial_unit={"noise_sigma_m": 0.02}),
    "earth-velocity-400km-bh0.6-1m-16bit": dict(planet={"name": "earth"}, orbit={"altitude_km": 400.0},
                                               frames={"count": 2, "base_to_height": 0.6},
                                               inertial_unit={"noise_sigma_m": 1.0}, render={"bit_depth": 16},
                                               terrain={"dem": "topobathy", "relief_scale": 2.0}),
    "earth-nadir-200km-bh0.3-distortion": dict(planet={"name": "earth"}, orbit={"altitude_km": 200.0, "heading_deg": 60.0},
                                              attitude={"law": "nadir"}, frames={"count": 2, "base_to_height": 0.3},
                                              inertial_unit={"noise_sigma_m": 0.1},
                                              camera={"distortion": {"k1": -0.05, "k2": 0.01}}),
    "moon-inertial-20km-bh0.4-16bit-distortion": dict(orbit={"altitude_km": 20.0}, attitude={"law": "inertial"},
                                                     frames={"count": 2, "base_to_height": 0.4},
                                                     inertial_unit={"noise_sigma_m": 0.05}, render={"bit_depth": 16},
                                                     camera={"distortion": {"k1": 0.03}}, terrain={"relief_scale": 1.0}),
    "mars-inertial-300km-bh0.2-1m": dict(planet={"name": "mars"}, orbit={"altitude_km": 300.0}, attitude={"law": "inertial"},
                                         frames={"count": 2, "base_to_height": 0.2}, inertial_unit={"noise_sigma_m": 1.0},
                                         terrain={"dem": "topobathy", "relief_scale": 1.5}),
    "moon-nadir-100km-bh0.5-16bit": dict(orbit={"altitude_km": 100.0}, attitude={"law": "nadir"},
                                         frames={"count": 2, "base_to_height": 0.5}, render={"bit_depth": 16},
                                         terrain={"dem": "topobathy"}),
    "mars-velocity-20km-bh0.6-10cm-distortion": dict(planet={"name": "mars"}, orbit={"altitude_km": 20.0},
                                                     frames={"count": 2, "base_to_height": 0.6},
                                                     inertial_unit={"noise_sigma_m": 0.1},
                                                     camera={"distortion": {"k1": -0.03, "p1": 0.001}},
                                                     terrain={"relief_scale": 1.0}),
    "moon-velocity-400km-bh0.15-1m": dict(orbit={"altitude_km": 400.0}, frames={"count": 2, "base_to_height": 0.15},
                                          inertial_unit={"noise_sigma_m": 1.0}, terrain={"relief_scale": 6.0}),
    "earth-inertial-120km-bh0.35": dict(planet={"name": "earth"}, orbit={"altitude_km": 120.0, "heading_deg": 30.0},
                                        attitude={"law": "inertial"}, frames={"count": 2, "base_to_height": 0.35},
                                        inertial_unit={"noise_sigma_m": 0.01}),
    "earth-velocity-60km-bh0.25-16bit-topobathy": dict(planet={"name": "earth"}, orbit={"altitude_km": 60.0, "heading_deg": 120.0},
                                                       frames={"count": 2, "base_to_height": 0.25},
                                                       inertial_unit={"noise_sigma_m": 0.05}, render={"bit_depth": 16},
                                                       terrain={"dem": "topobathy", "relief_scale": 1.5}),
    # held out of the first fit (dense_sigma_px 0.09 px and products.dem.SLOPE_MATCH_GAIN, on eight of
    # the twelve scenes above), fitted on in the second (the curvature term, match.dense.CURVATURE_GAIN)
    "mars-nadir-60km-bh0.3-topobathy": dict(planet={"name": "mars"}, orbit={"altitude_km": 60.0, "heading_deg": 200.0},
                                                   attitude={"law": "nadir"}, frames={"count": 2, "base_to_height": 0.3},
                                                   inertial_unit={"noise_sigma_m": 0.05},
                                                   terrain={"dem": "topobathy", "relief_scale": 2.0}),
    "moon-velocity-150km-bh0.45-16bit-distortion": dict(orbit={"altitude_km": 150.0},
                                                               frames={"count": 2, "base_to_height": 0.45},
                                                               inertial_unit={"noise_sigma_m": 0.2}, render={"bit_depth": 16},
                                                               camera={"distortion": {"k1": -0.02}},
                                                               terrain={"relief_scale": 3.0}),
    "earth-inertial-300km-bh0.15-50cm": dict(planet={"name": "earth"}, orbit={"altitude_km": 300.0, "heading_deg": 300.0},
                                                     attitude={"law": "inertial"}, frames={"count": 2, "base_to_height": 0.15},
                                                     inertial_unit={"noise_sigma_m": 0.5}, terrain={"relief_scale": 4.0}),
    # held out: added after the second fit (the curvature term and the slope gain 0.3, on the fifteen
    # scenes above), and run once with the fitted values; nothing was fitted on these (HOLDOUT)
    "holdout-mars-velocity-250km-bh0.4-16bit-distortion": dict(planet={"name": "mars"}, orbit={"altitude_km": 250.0},
                                                              frames={"count": 2, "base_to_height": 0.4},
                                                              inertial_unit={"noise_sigma_m": 0.3}, render={"bit_depth": 16},
                                                              camera={"distortion": {"k1": 0.02}},
                                                              terrain={"relief_scale": 2.0}),
    "holdout-moon-nadir-40km-bh0.2-topobathy": dict(orbit={"altitude_km": 40.0, "heading_deg": 150.0}, attitude={"law": "nadir"},
                                                   frames={"count": 2, "base_to_height": 0.2},
                                                   inertial_unit={"noise_sigma_m": 0.03},
                                                   terrain={"dem": "topobathy", "relief_scale": 1.0}),
    "holdout-earth-velocity-150km-bh0.5-20cm": dict(planet={"name": "earth"}, orbit={"altitude_km": 150.0, "heading_deg": 240.0},
                                                   frames={"count": 2, "base_to_height": 0.5},
                                                   inertial_unit={"noise_sigma_m": 0.2}, terrain={"relief_scale": 2.0}),
    "holdout-mars-inertial-80km-bh0.3-topobathy": dict(planet={"name": "mars"}, orbit={"altitude_km": 80.0, "heading_deg": 330.0},
                                                      attitude={"law": "inertial"}, frames={"count": 2, "base_to_height": 0.3},
                                                      inertial_unit={"noise_sigma_m": 0.1},
                                                      terrain={"dem": "topobathy", "relief_scale": 1.0}),
    # held out: added with the edge fix of the dense matcher (docs/calibration.md, "The frames' edges"),
    # run with the values above; nothing was fitted on these either (HOLDOUT)
    "holdout-moon-inertial-250km-bh0.35-50cm": dict(orbit={"altitude_km": 250.0, "heading_deg": 75.0},
                                                   attitude={"law": "inertial"}, frames={"count": 2, "base_to_height": 0.35},
                                                   inertial_unit={"noise_sigma_m": 0.5}, terrain={"relief_scale": 3.0}),
    "holdout-earth-nadir-80km-bh0.2-16bit-topobathy": dict(planet={"name": "earth"},
                                                          orbit={"altitude_km": 80.0, "heading_deg": 280.0},
                                                          attitude={"law": "nadir"}, frames={"count": 2, "base_to_height": 0.2},
                                                          inertial_unit={"noise_sigma_m": 0.03}, render={"bit_depth": 16},
                                                          terrain={"dem": "topobathy", "relief_scale": 1.5}),
    "holdout-mars-velocity-40km-bh0.5-distortion": dict(planet={"name": "mars"}, orbit={"altitude_km": 40.0, "heading_deg": 170.0},
                                                       frames={"count": 2, "base_to_height": 0.5},
                                                       inertial_unit={"noise_sigma_m": 0.05},
                                                       camera={"distortion": {"k1": 0.04, "p2": -0.0005}},
                                                       terrain={"relief_scale": 1.5}),
    # held out: added after the third fit (benchmarks/calibration_fit.py on the fifteen scenes above the
    # first holdout, with the refinement's false-match rule), run once with its values (HOLDOUT)
    "holdout-moon-velocity-300km-bh0.3-40cm": dict(orbit={"altitude_km": 300.0, "heading_deg": 20.0},
                                                  frames={"count": 2, "base_to_height": 0.3},
                                                  inertial_unit={"noise_sigma_m": 0.4}, terrain={"relief_scale": 4.0}),
    "holdout-earth-inertial-50km-bh0.25-16bit-topobathy": dict(planet={"name": "earth"},
                                                              orbit={"altitude_km": 50.0, "heading_deg": 100.0},
                                                              attitude={"law": "inertial"},
                                                              frames={"count": 2, "base_to_height": 0.25},
                                                              inertial_unit={"noise_sigma_m": 0.02}, render={"bit_depth": 16},
                                                              terrain={"dem": "topobathy", "relief_scale": 1.0}),
    "holdout-mars-nadir-200km-bh0.45-distortion": dict(planet={"name": "mars"}, orbit={"altitude_km": 200.0, "heading_deg": 210.0},
                                                      attitude={"law": "nadir"}, frames={"count": 2, "base_to_height": 0.45},
                                                      inertial_unit={"noise_sigma_m": 0.5},
                                                      camera={"distortion": {"k1": -0.04, "k2": 0.005}},
                                                      terrain={"relief_scale": 2.5}),
}

#: Scenes on which no parameter of the precision model was fitted (validation, issue 12).
HOLDOUT = tuple(k for k in SCENES if k.startswith("holdout-"))

COLUMNS = ("scene", "method", "tilt_err", "tilt_sig", "best_err", "bias_m", "nmad_m", "rmse_m", "rmse_own_m",
           "pred_rand_m", "pred_rms_m", "pred_sys_m", "rmse/pred", "ok")


def _topobathy_npz(folder: Path) -> Path:
    """matplotlib's topobathy.npz as the simulator's DEM layout (``elevation``, row 0 north)."""
    from matplotlib import cbook

    with cbook.get_sample_data("topobathy.npz") as d:
        z = np.asarray(d["topo"], float)
        lat = np.asarray(d["latitude"], float)
    if lat[0] < lat[-1]:  # rows south -> north in the file: flip to row 0 north
        z = z[::-1]
    path = folder / "topobathy_dem.npz"
    np.savez(path, elevation=z)
    return path


def _inertial_opk(tmp: Path, size: int, over: dict) -> list:
    """The inertial attitude that looks nadir at the middle of the pair (from a velocity twin)."""
    from monostereo.geometry.rotation import opk_from_rotation
    from monostereo.orbit import nadir_attitude
    from monostereo.pipeline.simulate import simulate_default
    from monostereo.planet import R_inertial_from_fixed

    twin = {k: v for k, v in over.items() if k != "attitude"}
    twin["render"] = {**twin.get("render", {}), "samples_per_pixel": 1}
    m = simulate_default(tmp / "twin", size=64, **twin)
    f = m.data["trajectory"]
    body = m.data["body"]["name"]
    R_i = R_inertial_from_fixed(float(f.get("epoch_s", 0.0) or 0.0), body) @ nadir_attitude(f["D_m"], f["D_velocity_m_s"])
    return np.degrees(opk_from_rotation(R_i)).tolist()


def run_scene(name: str, over: dict, tmp: Path, size: int) -> dict:
    from monostereo.pipeline.demo import write_job_from_manifest
    from monostereo.pipeline.reconstruct import reconstruct
    from monostereo.pipeline.simulate import simulate_default

    over = {k: (dict(v) if isinstance(v, dict) else v) for k, v in over.items()}
    if over.get("terrain", {}).get("dem") == "topobathy":
        over["terrain"]["dem"] = str(_topobathy_npz(tmp))
    if "camera" in over:  # keep the default camera's keys (size, pitch are set by simulate_default)
        from monostereo.io.scene import default_scene_toml
        import tomllib

        cam = tomllib.loads(default_scene_toml(size=size))["camera"]
        over["camera"] = {**cam, **over["camera"]}
    if over.get("attitude", {}).get("law") == "inertial":
        over["attitude"] = {"law": "inertial", "inertial_opk_deg": _inertial_opk(tmp, size, over)}
    t0 = time.perf_counter()
    m = simulate_default(tmp / "sim", size=size, **over)
    job = write_job_from_manifest(m, tmp / "job.toml")  # the user's defaults
    res = reconstruct(job, tmp / "recon")
    s = res.summary
    ev = s["evaluation"]
    dem = ev.get("dem", {})
    err = ev.get("tilt_error_rad", {})
    readings = {k: v for k, v in err.items() if k != "refined"}
    best = min(readings, key=lambda k: s["tilt_sigma_rad"].get(k, math.inf)) if readings else None
    rand, sys_ = s["predicted_sigma_z_m"], s["predicted_systematic_sigma_z_m"]
    pred = math.hypot(s["predicted_sigma_z_rms_m"], sys_)  # the RMS of the cells' sigmas is RMSE's peer
    rmse_own = ev.get("dem_rmse_own_cells_m", float("nan"))
    row = {
        "scene": name,
        "method": s["tilt_method"],
        "tilt_err": err.get("refined", float("nan")),
        "tilt_sig": s["alpha_sigma_rad"],
        "best_err": err.get(best, float("nan")) if best else float("nan"),
        "best_sigma": s["tilt_sigma_rad"].get(best, float("nan")) if best else float("nan"),
        "bias_m": dem.get("mean", float("nan")),
        "nmad_m": dem.get("nmad", float("nan")),
        "rmse_m": dem.get("rmse", float("nan")),
        "pred_rand_m": rand,
        "pred_sys_m": sys_,
        "pred_bias_sigma_m": s["predicted_bias_sigma_m"],
        "rmse_own_m": rmse_own,
        "pred_rms_m": s["predicted_sigma_z_rms_m"],
        "rmse/pred": rmse_own / pred if pred > 0 else float("nan"),
        "warnings": s.get("warnings", []),
        "seconds": time.perf_counter() - t0,
    }
    checks = {
        "bias": abs(row["bias_m"]) < 0.25 * row["nmad_m"] or abs(row["bias_m"]) <= 2 * sys_,
        "ratio": 0.8 <= row["rmse/pred"] <= 1.25,
        "tilt": abs(row["tilt_err"]) <= abs(row["best_err"]) + max(row["best_sigma"], row["tilt_sig"]),
    }
    row["checks"] = checks
    row["ok"] = "yes" if all(checks.values()) else "NO:" + ",".join(k for k, v in checks.items() if not v)
    return row


STAGE_COLUMNS = ("scene", "z_pose_mean_m", "z_match_mean_m", "match_bias_px", "match_nmad_px", "height_per_px_m",
                 "points_mean_m", "grid_m")


def _stage_columns(folder: Path, row: dict) -> dict:
    """Which term makes the height error: the pose part (true matches, refined poses), the
    matcher's (its matches, true poses; its bias along the parallax in px) and the gridding
    (the DEM's bias minus the points' mean error). See benchmarks/calibration_stages.py."""
    sys.path.insert(0, str(Path(__file__).parent))
    from calibration_stages import decompose

    d = decompose(folder)
    return {"z_pose_mean_m": d["z_pose"]["mean"], "z_match_mean_m": d["z_match"]["mean"],
            "match_bias_px": d["match_along_px"]["mean"], "match_nmad_px": d["match_along_px"]["nmad"],
            "height_per_px_m": d["height_per_px"], "points_mean_m": d["z_total"]["mean"],
            "grid_m": row["bias_m"] - d["z_total"]["mean"]}


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=384, help="frame size (px; the field of view is kept)")
    ap.add_argument("--only", nargs="*", help="run only these scenes")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    ap.add_argument("--keep", type=Path, help="keep each scene's sim/, job.toml and recon/ in KEEP/<scene>")
    ap.add_argument("--stages", action="store_true",
                    help="also decompose each scene's height error against the truth (benchmarks/calibration_stages.py)")
    args = ap.parse_args(argv)
    names = args.only or list(SCENES)
    rows = []
    for name in names:
        with tempfile.TemporaryDirectory(prefix="ms-cal-") as tmp:
            where = Path(tmp)
            if args.keep is not None:
                where = args.keep / name
                where.mkdir(parents=True, exist_ok=True)
            try:
                rows.append(run_scene(name, SCENES[name], where, args.size))
                if args.stages:
                    rows[-1].update(_stage_columns(where, rows[-1]))
            except Exception as exc:  # a scene that fails is a row, not the end of the suite
                rows.append({"scene": name, "error": f"{type(exc).__name__}: {exc}", "ok": "NO:error"})
        if not args.json:
            r = rows[-1]
            print("  ".join(_fmt(r.get(c, "")) for c in COLUMNS) if "error" not in r else f"{name}  ERROR {r['error']}",
                  flush=True)
    if args.json:
        print(json.dumps(rows, indent=1, default=float))
    else:
        print()
        print("| " + " | ".join(COLUMNS) + " |")
        print("|" + "---|" * len(COLUMNS))
        for r in rows:
            print("| " + " | ".join(_fmt(r.get(c, r.get("error", ""))) for c in COLUMNS) + " |")
        if args.stages:
            print("\n| " + " | ".join(STAGE_COLUMNS) + " |")
            print("|" + "---|" * len(STAGE_COLUMNS))
            for r in rows:
                print("| " + " | ".join(_fmt(r.get(c, "")) for c in STAGE_COLUMNS) + " |")
        n_ok = sum(r.get("ok") == "yes" for r in rows)
        print(f"\n{n_ok} / {len(rows)} scenes meet every target (peer: each scene's achieved RMSE, same run)")
        held = [r for r in rows if r["scene"] in HOLDOUT]
        if held:
            print(f"held out (nothing fitted on them): {sum(r.get('ok') == 'yes' for r in held)} / {len(held)} meet every target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
