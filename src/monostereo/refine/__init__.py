"""Tilt and pose refinement: a small sparse bundle adjustment with the trajectory as a prior.

See :mod:`monostereo.refine.adjust`.
"""

from monostereo.refine.adjust import (
    Refinement,
    TiltPrior,
    refine_poses,
    relative_tilt,
    tilt_prior,
)

__all__ = ["Refinement", "TiltPrior", "refine_poses", "relative_tilt", "tilt_prior"]
