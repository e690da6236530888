"""Evaluation against truth: stereo disparity maps, DEMs, tilts, poses and spin solutions.

The layer above the domain packages (products, spin, budget, refine: it grids the truth
through :mod:`monostereo.products.dem`) and below io (pyproject.toml's import-linter
contract). Plain ndarrays in, plain dicts of floats out.
:mod:`~monostereo.evaluate.stereo`: disparity maps; :mod:`~monostereo.evaluate.reconstruction`
and :mod:`~monostereo.evaluate.pair`: a reconstructed pair against its truth;
:mod:`~monostereo.evaluate.strip`: a strip's DEM and attitudes.
"""

from monostereo.evaluate.stereo import (
    THRESHOLDS_PX,
    disparity_metrics,
    lr_check_precision_recall,
    occlusion_mask,
    region_masks,
)
from monostereo.evaluate.reconstruction import dem_evaluation, paper_model_evaluation, seen_by_both, tilt_evaluation

__all__ = [
    "THRESHOLDS_PX",
    "disparity_metrics",
    "lr_check_precision_recall",
    "occlusion_mask",
    "region_masks",
    "tilt_evaluation",
    "paper_model_evaluation",
    "seen_by_both",
    "dem_evaluation",
]
