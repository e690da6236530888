"""Evaluation against truth: stereo disparity maps and DEMs (layer beside products/refine/budget).

Plain ndarrays in, plain dicts of floats out; imports only geometry / planet / match.
"""

from monostereo.evaluate.stereo import (
    THRESHOLDS_PX,
    dem_errors,
    disparity_metrics,
    lr_check_precision_recall,
    occlusion_mask,
    region_masks,
)

__all__ = [
    "THRESHOLDS_PX",
    "dem_errors",
    "disparity_metrics",
    "lr_check_precision_recall",
    "occlusion_mask",
    "region_masks",
]
