"""Evaluation against truth: stereo disparity maps and DEMs (layer beside products/refine/budget).

Plain ndarrays in, plain dicts of floats out; imports only geometry / planet / match.
:mod:`~monostereo.evaluate.reconstruction`: a reconstructed pair against its truth.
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
