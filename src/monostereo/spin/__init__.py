"""A spinning body seen by one fixed camera (Gospodinov 2021, §1), corrected and carried through.

* :mod:`monostereo.spin.body` - a star-shaped body with a real lunar albedo and an exact ray
  caster that renders it, turned about its axis, through the project camera.
* :mod:`monostereo.spin.estimate` - the spin axis, the angles and the rate from SIFT tracks
  (essential matrices, then a bundle adjustment of axis, rate and points), the shape by
  intersection with the equivalent poses, the scale from the camera-to-axis distance L.
* :mod:`monostereo.spin.refine` - long tracks: every point re-measured in every frame that
  sees it (correlation of a patch cast on the local surface), for a second adjustment.
* :mod:`monostereo.spin.scale` - the scale from a known length between two body points
  picked in one frame (or that length as a check of L).

The geometry (equivalent poses, exact chord base vs the paper's ``2 L tan(a/2)``) is
:mod:`monostereo.geometry.rotating_body`; the stages on disk are
:mod:`monostereo.pipeline.spin`.

Convention: lab frame = the fixed frame of the camera pose and the axis; body frame = the lab
frame at the first frame (it turns with the body); the body turns right-handed about +k by
``a = spin_rate * (t - t0)``; see :mod:`monostereo.geometry.rotating_body`.
"""

from monostereo.spin.body import SpinningBody, cast_body_rays, potato_body, render_body
from monostereo.spin.estimate import (
    PairMotion,
    PrecessionAdjustment,
    SpinMotion,
    SpinSolution,
    adjust_precession,
    adjust_spin,
    body_mask,
    fixed_axis_check,
    initial_motion,
    pair_motions,
    reconstruct_spin,
)
from monostereo.spin.refine import RefinedTracks, refine_tracks
from monostereo.spin.scale import KnownLength, apply_known_length, locate_point, scale_solution

__all__ = [
    "SpinningBody",
    "potato_body",
    "render_body",
    "cast_body_rays",
    "PairMotion",
    "SpinMotion",
    "SpinSolution",
    "pair_motions",
    "initial_motion",
    "adjust_spin",
    "body_mask",
    "reconstruct_spin",
    "fixed_axis_check",
    "adjust_precession",
    "PrecessionAdjustment",
    "RefinedTracks",
    "refine_tracks",
    "KnownLength",
    "locate_point",
    "scale_solution",
    "apply_known_length",
]
