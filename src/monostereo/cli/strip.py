"""The strip branch of ``monostereo reconstruct`` (a job of N != 2 frames, or with a [strip] table)."""

from __future__ import annotations

import math


def _f(v, spec=".4g") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def strip_rows(s: dict) -> list[tuple[str, str]]:
    """Rows (name, value) of the strip summary table."""
    rows = [("frames", f"{s['n_frames']} ({len(s['substrips'])} sub-strip(s))"),
            ("overlapping pairs / dense pairs", f"{len(s['pairs'])} / {len(s['dense_pairs'])}"),
            ("tracks / observations (rejected)", f"{s['tracks']} / {s['observations']} ({s['observations_rejected']})"),
            ("sigma0", ", ".join(_f(v, ".3f") for v in s["sigma0"]))]
    for fl in s["flagged"]:
        rows.append((f"flagged {fl['name']}", f"{fl['kind']} {fl['prior_residual_sigma']:.1f} sigma off: {fl['action']}"
                     + (f" ({fl['correction_deg']:.3f} deg)" if "correction_deg" in fl else "")))
    if "ray_miss_adjusted_median_m" in s:
        rows.append(("tracks' ray miss, median: a priori / adjusted (m)",
                     f"{_f(s.get('ray_miss_prior_median_m'), '.1f')} / {_f(s['ray_miss_adjusted_median_m'], '.1f')}"))
    rows += [("DEM", f"{s['dem_shape'][1]} x {s['dem_shape'][0]} cells of {s['dem_spacing_m']:g} m"),
             ("DEM sigma, median (m)", _f(s.get("dem_sigma_median_m"))),
             ("seam: max |mean| / NMAD (neighbouring pairs)", _f(s.get("seam_max_abs_mean_over_nmad"), ".3f"))]
    by_span = s.get("seam_max_abs_mean_over_nmad_by_span") or {}
    if len(by_span) > 1:
        rows.append(("seam by pair span " + " / ".join(by_span), " / ".join(_f(v, ".3f") for v in by_span.values())
                     + f" (max {_f(s.get('seam_max_abs_mean_over_se'), '.1f')} standard errors)"))
    ev = s.get("evaluation") or {}
    if "dem_rmse_m" in ev:
        rows += [("DEM RMSE / mean / NMAD vs truth (m)", f"{ev['dem_rmse_m']:.1f} / {ev['dem_mean_error_m']:+.1f} / "
                                                         f"{ev['dem_nmad_m']:.1f}")]
        if "best_pair" in ev:
            rows.append((f"best pair {'-'.join(ev['best_pair'])}: RMSE, fused on its cells (m)",
                         f"{ev['best_pair_rmse_m']:.1f}, {ev['fused_rmse_on_best_pair_cells_m']:.1f}"))
    if "attitude_error_over_sigma_max" in ev:
        rows.append(("attitude error / sigma, max", _f(ev["attitude_error_over_sigma_max"], ".2f")))
    for note in s.get("notes", []):
        rows.append(("note", note))
    rows.append(("total time (s)", f"{sum(s['timings_s'].values()):.1f}"))
    return rows


__all__ = ["strip_rows"]
