"""The planning study: analytic budget, Monte Carlo check and the sweeps behind the plots.

:func:`plan_study` answers, for one :class:`~monostereo.budget.plan.Plan`: how precise
are the tilt and the point under the middle of the base (analytic, confirmed by Monte
Carlo), which source dominates, what D sigma would halve the height error, how far off the
paper's model and the curve methods are. The ``sweep_*`` functions vary one input for the
plots of :mod:`monostereo.report.accuracy_plots`.

Convention: sigmas of points are in the local frame of the point (x along track, y cross
track, z up; :func:`~monostereo.budget.plan.local_frames`), tilts in rad, lengths in m
(km only in key names that say so).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from monostereo.budget.analytic import (
    SOURCES,
    ErrorSources,
    d_sigma_to_halve,
    paper_model_error,
    point_budget,
    tilt_method_bias,
)
from monostereo.budget.montecarlo import monte_carlo
from monostereo.budget.plan import METHODS, Plan, PlanGeometry, build_geometry, local_frames
from monostereo.errors import InputError
from monostereo.geometry.trajectory import tilt_from_three_points
from monostereo.units import KILOMETRE

__all__ = [
    "analytic_at",
    "plan_study",
    "sweep_base",
    "sweep_d_sigma",
    "paper_error_vs_tilt",
    "tilt_error_vs_arc",
    "overlap_map",
    "plot_data",
]


def _coupled(geometry: PlanGeometry) -> bool:
    return geometry.attitude != "inertial"


def analytic_at(geometry: PlanGeometry, sources: ErrorSources, points=None):
    """:func:`~monostereo.budget.analytic.point_budget` of the plan's pair at ``points``.

    Default points: the whole grid (the point under the middle of the base first).
    """
    pts = geometry.grid if points is None else np.atleast_2d(points)
    return point_budget(
        pts, geometry.camera, geometry.poses, sources, d=geometry.d, method=geometry.method, mu=geometry.gm,
        velocities=geometry.velocities[[0, 2]], tilt_coupled=_coupled(geometry), frame=local_frames(pts),
    )


def plan_study(
    plan: Plan,
    *,
    monte_carlo_trials: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """The full planning study of ``plan`` as a JSON-ready dict.

    Parameters
    ----------
    plan : Plan
        In SI units (:func:`monostereo.io.plan_file.load_plan` reads one from a plan file).
    monte_carlo_trials : int, optional
        Overrides ``plan.trials``; 0 skips the Monte Carlo.
    progress : callable, optional
        ``progress(done, total)`` of the Monte Carlo.

    Returns
    -------
    dict
        ``sigma_alpha_rad``, ``sigma_x_m``, ``sigma_y_m``, ``sigma_z_m`` (analytic, at the
        point under the middle of the base, local frame), ``monte_carlo`` (the same keys, plus
        ``trials``, ``seed``, ``mean_error_m``, ``ratio_to_analytic``), ``sigma_z_by_source_m``,
        ``dominant_source``, ``d_sigma_to_halve_sigma_z_m``, ``paper_model_error_m``,
        ``tilt_method_bias_rad``, ``normal_case_sigma_z_m``, ``grid``, ``geometry``, ``plan``.
    """
    t0 = time.perf_counter()
    geometry = build_geometry(plan)
    sources = plan.sources
    pb = analytic_at(geometry, sources)
    sig = pb.sigma_local
    by = pb.sigma_local_by_source()
    by_z = {k: float(v[0, 2]) for k, v in by.items()}
    coupled = _coupled(geometry)
    sigma_alpha = pb.tilt.sigma if coupled else 0.0
    dominant = max(by_z, key=by_z.get)
    half = d_sigma_to_halve(float(sig[0, 2]), by_z["d"], sources.d) if coupled else None
    # systematic errors
    paper = paper_model_error(geometry.grid, geometry.camera, geometry.poses)
    paper_local = np.einsum("nij,nj->ni", pb.frame, paper)
    biases = {m: tilt_method_bias(geometry.s1, geometry.d, geometry.s2, geometry.theta, method=m, mu=geometry.gm)
              for m in METHODS}
    method_point_error = pb.alpha_sensitivity[0] * biases[geometry.method] if coupled else np.zeros(3)
    cam = geometry.camera
    H, B, f = geometry.altitude, geometry.base, cam.focal_length
    footprint = 2 * cam.frame_half_size[0] * H / f
    out = {
        "sigma_alpha_rad": sigma_alpha,
        "sigma_x_m": float(sig[0, 0]),
        "sigma_y_m": float(sig[0, 1]),
        "sigma_z_m": float(sig[0, 2]),
        "sigma_xy_m": float(pb.sigma_xy[0]),
        "sigma_z_by_source_m": by_z,
        "sigma_xy_by_source_m": {k: float(np.hypot(v[0, 0], v[0, 1])) for k, v in by.items()},
        "sigma_alpha_by_source_rad": dict(pb.tilt.contributions) if coupled else {},
        "dominant_source": dominant,
        "d_sigma_to_halve_sigma_z_m": half,
        "normal_case_sigma_z_m": (H / B) * (H / f) * math.sqrt(2) * sources.image,
        "paper_model_error_m": float(np.linalg.norm(paper[0])),
        "paper_model_error_z_m": float(paper_local[0, 2]),
        "paper_model_error_max_m": float(np.linalg.norm(paper, axis=1).max()),
        "tilt_method_bias_rad": biases,
        "tilt_method_point_error_m": float(np.linalg.norm(method_point_error)),
        "tilt_coupled": coupled,
        "grid": {
            "n_points": int(geometry.grid.shape[0]),
            "sigma_z_rms_m": float(np.sqrt(np.mean(sig[:, 2] ** 2))),
            "sigma_z_max_m": float(sig[:, 2].max()),
            "sigma_xy_rms_m": float(np.sqrt(np.mean(pb.sigma_xy**2))),
        },
        "geometry": {
            "altitude_m": H,
            "orbit_radius_m": geometry.orbit_radius,
            "base_m": B,
            "time_between_frames_s": float(geometry.times[2] - geometry.times[0]),
            "true_tilt_rad": geometry.theta,
            "b_over_h": B / H,
            "gsd_m": H * cam.pitch_m / f,
            "footprint_m": footprint,
            "overlap_fraction": max(0.0, 1 - B / footprint),
            "speed_m_s": float(np.linalg.norm(geometry.velocities[1])),
        },
        "plan": plan.summary(),
    }
    trials = plan.trials if monte_carlo_trials is None else int(monte_carlo_trials)
    if trials:
        t1 = time.perf_counter()
        mc = monte_carlo(
            geometry.point, cam, geometry.poses, sources, d=geometry.d, method=geometry.method, mu=geometry.gm,
            velocities=geometry.velocities[[0, 2]], tilt_coupled=coupled, true_tilt=geometry.tilt if coupled else None,
            frame=local_frames(geometry.point), trials=trials, seed=plan.seed, progress=progress,
        )
        ms = mc.sigma_local[0]
        mc_out = {
            "sigma_alpha_rad": mc.sigma_alpha if coupled else 0.0,
            "sigma_x_m": float(ms[0]),
            "sigma_y_m": float(ms[1]),
            "sigma_z_m": float(ms[2]),
            "trials": mc.trials,
            "seed": mc.seed,
            "alpha_mean_error_rad": mc.alpha_mean_error if coupled else 0.0,
            "mean_error_m": mc.mean_error[0].tolist(),
            "elapsed_s": time.perf_counter() - t1,
        }
        mc_out["ratio_to_analytic"] = {
            k: (mc_out[k] / out[k] if out[k] > 0 else None)
            for k in ("sigma_alpha_rad", "sigma_x_m", "sigma_y_m", "sigma_z_m")
        }
        out["monte_carlo"] = mc_out
    else:
        out["monte_carlo"] = None
    out["elapsed_s"] = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------------------------
# sweeps for the plots (analytic; cheap)
# --------------------------------------------------------------------------------------------
def _max_base_km(plan: Plan) -> float:
    """The longest base (km) whose middle point is still in both frames (about the footprint)."""
    cam_half = plan.camera.frame_half_size[0]
    return 2 * plan.altitude * cam_half / plan.camera.focal_length * 0.95 / KILOMETRE


def sweep_base(plan: Plan, bases_km=None) -> dict:
    """sigma_Z and sigma_XY (m) at the middle point against the base (km).

    Default bases: 40 values from 2 % to 95 % of the footprint (the longest base whose
    middle point both frames still see).
    """
    if bases_km is None:
        top = _max_base_km(plan)
        bases_km = np.linspace(0.02 * top, top, 40)
    bases_km = np.asarray(bases_km, dtype=float)
    sources = plan.sources
    z, xy, zsrc = [], [], {k: [] for k in SOURCES}
    normal = []
    for b in bases_km:
        g = build_geometry(plan.with_(base=float(b) * KILOMETRE, grid=1))
        pb = analytic_at(g, sources, g.point)
        z.append(pb.sigma_local[0, 2])
        xy.append(pb.sigma_xy[0])
        for k, v in pb.sigma_local_by_source().items():
            zsrc[k].append(v[0, 2])
        normal.append((g.altitude / g.base) * (g.altitude / g.camera.focal_length) * math.sqrt(2) * sources.image)
    return {"base_km": bases_km, "sigma_z_m": np.array(z), "sigma_xy_m": np.array(xy),
            "sigma_z_by_source_m": {k: np.array(v) for k, v in zsrc.items()},
            "normal_case_sigma_z_m": np.array(normal), "plan_base_km": _plan_base_km(plan)}


def _plan_base_km(plan: Plan) -> float:
    return build_geometry(plan.with_(grid=1)).base / KILOMETRE


def sweep_d_sigma(plan: Plan, d_sigmas_m=None) -> dict:
    """sigma_Z, sigma_XY (m) at the middle point and sigma_alpha (rad) against D's sigma (m).

    Default: 41 values from 0.1 mm to 10 m (log-spaced).
    """
    d_sigmas_m = np.logspace(-4, 1, 41) if d_sigmas_m is None else np.asarray(d_sigmas_m, dtype=float)
    if np.any(d_sigmas_m < 0):
        raise InputError(f"D sigmas {d_sigmas_m.tolist()}: give values >= 0 in metres")
    g = build_geometry(plan.with_(grid=1))
    base_sources = plan.sources
    z, xy, a = [], [], []
    for s in d_sigmas_m:
        pb = analytic_at(g, base_sources.with_(d=float(s)), g.point)
        z.append(pb.sigma_local[0, 2])
        xy.append(pb.sigma_xy[0])
        a.append(pb.tilt.sigma if pb.tilt is not None else 0.0)
    return {"d_sigma_m": d_sigmas_m, "sigma_z_m": np.array(z), "sigma_xy_m": np.array(xy),
            "sigma_alpha_rad": np.array(a), "plan_d_sigma_m": plan.sources.d}


def paper_error_vs_tilt(plan: Plan, tilts_rad=None) -> dict:
    """The paper model's error (m) against the tilt between the frames (rad).

    The tilt is varied through the base on the plan's orbit (velocity attitude), up to the
    longest base the frames allow; for each, the error at the middle point and the largest
    over a 5 x 5 grid of the overlap.
    """
    r = (build_geometry(plan.with_(grid=1))).orbit_radius
    top = 2 * math.asin(min(1.0, _max_base_km(plan) * KILOMETRE / (2 * r)))
    tilts_rad = np.geomspace(top / 300, top, 30) if tilts_rad is None else np.asarray(tilts_rad, dtype=float)
    mid, worst, mid_z = [], [], []
    for th in tilts_rad:
        base_km = 2 * r * math.sin(th / 2) / KILOMETRE
        g = build_geometry(plan.with_(base=base_km * KILOMETRE, grid=5, attitude="velocity"))
        e = paper_model_error(g.grid, g.camera, g.poses)
        n = np.linalg.norm(e, axis=1)
        mid.append(n[0])
        worst.append(n.max())
        mid_z.append(abs((local_frames(g.point)[0] @ e[0])[2]))
    return {"tilt_rad": tilts_rad, "error_middle_m": np.array(mid), "error_middle_z_m": np.array(mid_z),
            "error_max_m": np.array(worst), "plan_tilt_rad": build_geometry(plan.with_(grid=1)).theta}


def tilt_error_vs_arc(plan: Plan, arcs_km=None) -> dict:
    """|alpha_method - theta| (rad) of each curve method against the arc length (km).

    Exact points on the plan's circular orbit, D at the middle time; arcs from 1 km to a
    quarter of the orbit by default. Also the closed form theta^3 / 16 of the parabola.
    """
    g = build_geometry(plan.with_(grid=1))
    r, mu = g.orbit_radius, g.gm
    arcs_km = np.geomspace(1.0, 0.5 * math.pi * r / KILOMETRE, 40) if arcs_km is None else np.asarray(arcs_km, float)
    errors = {m: [] for m in METHODS}
    for s in arcs_km:
        th = s * KILOMETRE / r
        pts = [r * np.array([math.sin(p), 0.0, math.cos(p)]) for p in (-th / 2, 0.0, th / 2)]
        for m in METHODS:
            errors[m].append(abs(tilt_from_three_points(*pts, method=m, mu=mu).alpha - th))
    theta = arcs_km * KILOMETRE / r
    return {"arc_km": arcs_km, "theta_rad": theta, "error_rad": {m: np.array(v) for m, v in errors.items()},
            "parabola_closed_form_rad": np.abs(2 * np.arctan(2 * np.tan(theta / 4)) - theta),
            "plan_arc_km": g.theta * r / KILOMETRE}


def overlap_map(plan: Plan) -> dict:
    """sigma_Z (m, analytic, all sources) and the paper model's error (m) over the overlap grid.

    Returns the along-track and cross-track positions (km, along the surface from the point
    under the middle of the base) of the grid points, with both values per point.
    """
    g = build_geometry(plan)
    pb = analytic_at(g, plan.sources)
    paper = np.linalg.norm(paper_model_error(g.grid, g.camera, g.poses), axis=1)
    unit = g.grid / np.linalg.norm(g.grid, axis=1, keepdims=True)
    along = np.arctan2(unit[:, 0], unit[:, 2]) * g.radius / KILOMETRE
    cross = np.arcsin(np.clip(unit[:, 1], -1, 1)) * g.radius / KILOMETRE
    return {"along_km": along, "cross_km": cross, "sigma_z_m": pb.sigma_local[:, 2], "paper_error_m": paper,
            "base_km": g.base / KILOMETRE}


def plot_data(plan: Plan) -> dict:
    """All sweeps: ``{"base", "d_sigma", "paper", "methods", "map"}`` (see each function)."""
    return {
        "base": sweep_base(plan),
        "d_sigma": sweep_d_sigma(plan),
        "paper": paper_error_vs_tilt(plan),
        "methods": tilt_error_vs_arc(plan),
        "map": overlap_map(plan),
    }
