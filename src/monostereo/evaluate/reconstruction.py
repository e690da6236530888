"""A reconstructed pair against its truth: tilt errors, the paper model's error, DEM figures.

Plain arrays and dicts of floats in, dicts of floats out (the ``evaluation`` of a
reconstruction's ``summary.json``); the truth DEM is read and resampled by the caller
(``io.products.read_dem``, ``products.dem.resample_to_grid``, ``products.dem.dem_error_stats``).

Convention: product frame ``local = (object - origin) @ R_object_from_local`` (x, y, z up, m;
:class:`monostereo.planet.product_frame.ProductFrame`); tilts in rad; heights in m.
"""

from __future__ import annotations

import numpy as np

from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import depth, project
from monostereo.geometry.rows import rows_dot

__all__ = ["tilt_evaluation", "paper_model_evaluation", "seen_by_both", "dem_evaluation"]


def tilt_evaluation(alphas: dict, refined_alpha: float, refined_sigma: float, true_tilt: float) -> dict:
    """``tilt_truth_rad``, ``tilt_error_rad`` (per reading and "refined", rad) and
    ``refined_alpha_error_sigmas`` (None without a sigma).

    >>> round(tilt_evaluation({"circle": 0.1}, 0.2, 0.05, 0.1)["refined_alpha_error_sigmas"], 9)
    2.0
    """
    err = {m: a - true_tilt for m, a in alphas.items()}
    err["refined"] = refined_alpha - true_tilt
    return {"tilt_truth_rad": true_tilt, "tilt_error_rad": err,
            "refined_alpha_error_sigmas": (refined_alpha - true_tilt) / refined_sigma if refined_sigma > 0 else None}


def paper_model_evaluation(xyz, xyz_paper, paper_index, flags, R_object_from_local) -> dict:
    """The paper model's points against the rigorous ones on the points ``paper_index``.

    ``paper_model_error_m`` (RMS of the 3-D difference), ``paper_model_height_error_rms_m``
    and ``_mean_m`` (along the product frame's up); {} when the model did not apply (NaN) or
    no point has flag 0. ``xyz`` (N, 3), ``xyz_paper`` (len(paper_index), 3) m, object frame.
    """
    pi = np.asarray(paper_index)
    ok = (flags[pi] == 0) & np.all(np.isfinite(xyz[pi]), axis=1)
    diff = xyz_paper[ok] - xyz[pi[ok]]
    if not (np.isfinite(diff).all() and ok.any()):
        return {}
    # local(paper) - local(rigorous) = (paper - rigorous) R: one product, no origin
    d_local = rows_dot(diff, R_object_from_local)
    return {"paper_model_error_m": float(np.sqrt(np.mean(np.sum(d_local**2, axis=1)))),
            "paper_model_height_error_rms_m": float(np.sqrt(np.mean(d_local[:, 2] ** 2))),
            "paper_model_height_error_mean_m": float(np.mean(d_local[:, 2]))}


def seen_by_both(grid, truth_z, pf, camera: Camera, poses) -> np.ndarray:
    """(H, W) bool: DEM cells whose (true) ground point projects inside both frames, in front.

    ``grid``: the DEM's ``products.dem.GridSpec`` (cell centres in the product frame ``pf``).
    Occlusions are not tested (a cell hidden behind relief in one frame still counts).
    """
    xs, ys = grid.cell_centres()
    X, Y = np.meshgrid(xs, ys) if np.ndim(xs) == 1 else (xs, ys)
    pts = np.stack([X.ravel(), Y.ravel(), np.nan_to_num(np.asarray(truth_z, float)).ravel()], -1)
    obj = pf.object_from_local(pts)
    w, h = camera.image_size
    seen = np.isfinite(np.asarray(truth_z, float)).ravel()
    for p in poses:
        cr = camera.pixel_from_photo(project(obj, p, camera))
        seen &= (depth(obj, p) > 0) & (cr[:, 0] >= 0) & (cr[:, 0] <= w - 1) & (cr[:, 1] >= 0) & (cr[:, 1] <= h - 1)
    return seen.reshape(np.shape(truth_z))


def dem_evaluation(z, truth_z, count, seen, stats: dict) -> dict:
    """The DEM figures of the evaluation: ``dem`` (the statistics ``stats`` of ``z - truth_z``,
    ``products.dem.dem_error_stats``), ``dem_fill_fraction`` (cells with a height among those
    ``seen`` by both frames), ``dem_cells_seen``, ``dem_rmse_own_cells_m`` (only the cells
    with an own point, ``count > 0``, not hole-filled) and ``dem_mean_error_m`` (m)."""
    filled_seen = np.isfinite(z) & seen
    e = z - truth_z
    own = np.isfinite(e) & (count > 0)
    return {"dem": {k: float(v) for k, v in stats.items()},
            "dem_fill_fraction": float(filled_seen.sum() / max(int(seen.sum()), 1)),
            "dem_cells_seen": int(seen.sum()),
            "dem_rmse_own_cells_m": float(np.sqrt(np.mean(e[own] ** 2))) if own.any() else float("nan"),
            "dem_mean_error_m": float(stats["mean"])}
