"""A reconstructed strip against its truth: the fused and the pairs' DEMs, the adjusted attitudes.

:func:`strip_dem_evaluation`: the fused DEM's RMSE, mean error, NMAD and bias over NMAD
against the true heights on its grid, and each pair's own DEM (cleaned like the fusion's input,
not co-registered) with the fused DEM's RMSE on the same cells; the best pair.
:func:`attitude_evaluation`: the adjusted attitudes against the true poses, their errors over
their sigmas (camera axes) and Mahalanobis distances, and the position errors.

Plain ndarrays and poses in, plain dicts of floats out.

Convention: heights z up (m), NaN = no data; attitude errors ``Log(R_true^T R)`` as rotation
vectors in camera axes (rad; reported in deg); R_object_from_camera.
"""

from __future__ import annotations

import numpy as np

from monostereo.geometry.rotation import attitude_errors
from monostereo.geometry.statistics import nmad

__all__ = ["strip_dem_evaluation", "attitude_evaluation"]


def strip_dem_evaluation(pair_z, fused_z, truth_z, pair_names, *, min_cells: int = 10) -> dict:
    """The fused DEM and each pair's DEM against the truth on the same grid (m).

    Parameters
    ----------
    pair_z : (P, H, W)
        Each pair's DEM (NaN = no data).
    fused_z, truth_z : (H, W)
    pair_names : list of [name_i, name_j]
    min_cells : int
        A pair is evaluated on its cells that have a fused and a true height, when it has this many.

    Returns
    -------
    dict
        ``dem_rmse_m``, ``dem_mean_error_m``, ``dem_nmad_m``, ``dem_bias_over_nmad``, ``per_pair``
        (pair, cells, rmse_m, fused_rmse_m on its cells, mean_m, nmad_m) and, when a pair was
        evaluated, ``best_pair``, ``best_pair_rmse_m``, ``fused_rmse_on_best_pair_cells_m``.
    """
    e_f = fused_z - truth_z
    per_pair = []
    for p, names in enumerate(pair_names):
        cells = np.isfinite(pair_z[p]) & np.isfinite(truth_z) & np.isfinite(fused_z)
        if cells.sum() < min_cells:
            continue
        ep, ef = (pair_z[p] - truth_z)[cells], e_f[cells]
        per_pair.append(dict(pair=list(names), cells=int(cells.sum()),
                             rmse_m=float(np.sqrt(np.mean(ep**2))), fused_rmse_m=float(np.sqrt(np.mean(ef**2))),
                             mean_m=float(ep.mean()), nmad_m=nmad(ep)))
    ok = np.isfinite(e_f)
    ev = dict(dem_rmse_m=float(np.sqrt(np.mean(e_f[ok] ** 2))), dem_mean_error_m=float(e_f[ok].mean()),
              dem_nmad_m=nmad(e_f[ok]), per_pair=per_pair)
    ev["dem_bias_over_nmad"] = abs(ev["dem_mean_error_m"]) / ev["dem_nmad_m"]
    if per_pair:
        best = min(per_pair, key=lambda d: d["rmse_m"])
        ev["best_pair"] = best["pair"]
        ev["best_pair_rmse_m"] = best["rmse_m"]
        ev["fused_rmse_on_best_pair_cells_m"] = best["fused_rmse_m"]
    return ev


def attitude_evaluation(prior_rotations, adjusted, attitude_covariance, truth) -> dict:
    """Adjusted attitudes against the true poses: errors over their sigmas (camera axes).

    Parameters
    ----------
    prior_rotations : (n, 3, 3)
        The a-priori R_object_from_camera.
    adjusted, truth : list of Pose
    attitude_covariance : (n, 3, 3)
        Of the adjusted attitudes (rad^2, camera axes).

    Returns
    -------
    dict
        ``attitude_error_deg`` and ``attitude_error_prior_deg`` (per frame, the angle),
        ``attitude_error_over_sigma`` (per frame and axis) and its largest absolute value
        ``_max``, ``attitude_mahalanobis`` (per frame), ``position_error_m`` (per frame).
    """
    err = attitude_errors(adjusted, truth)
    err0 = attitude_errors(np.asarray(prior_rotations, float), np.stack([p.rotation for p in truth]))
    sig = np.sqrt(np.abs(np.diagonal(attitude_covariance, axis1=1, axis2=2)))
    z = err / sig
    md = np.einsum("ni,nij,nj->n", err, np.linalg.inv(attitude_covariance), err)
    return dict(attitude_error_deg=np.degrees(np.linalg.norm(err, axis=1)).tolist(),
                attitude_error_prior_deg=np.degrees(np.linalg.norm(err0, axis=1)).tolist(),
                attitude_error_over_sigma_max=float(np.abs(z).max()), attitude_error_over_sigma=z.tolist(),
                attitude_mahalanobis=md.tolist(),
                position_error_m=[float(np.linalg.norm(a.position - b.position)) for a, b in zip(adjusted, truth)])
