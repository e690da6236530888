"""A spinning body seen by one fixed camera (Gospodinov 2021, §1), corrected and carried through.

* :mod:`monostereo.spin.body` - a star-shaped body with a real lunar albedo and an exact ray
  caster that renders it, turned about its axis, through the project camera.
* :mod:`monostereo.spin.mask` - where features may be taken (the body without its limb).
* :mod:`monostereo.spin.motion` - the spin axis, the angles and the rate from SIFT tracks in
  closed form (essential matrices of frame pairs, then the initial motion).
* :mod:`monostereo.spin.adjust` - the bundle adjustment of axis, rate (or angles) and points.
* :mod:`monostereo.spin.precession` - the fixed-axis check (two halves) and the adjustment of
  a steady precession.
* :mod:`monostereo.spin.reconstruct` - all of it: the shape by intersection with the
  equivalent poses, the scale from the camera-to-axis distance L.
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
from monostereo.spin.adjust import SpinAdjustment, adjust_spin
from monostereo.spin.mask import body_mask
from monostereo.spin.motion import PairMotion, SpinMotion, initial_motion, pair_motions
from monostereo.spin.precession import PrecessionAdjustment, adjust_precession, fixed_axis_check
from monostereo.spin.reconstruct import SpinSolution, paper_base_effect, reconstruct_spin
from monostereo.spin.refine import RefinedTracks, refine_tracks
from monostereo.spin.scale import KnownLength, apply_known_length, locate_point, scale_solution

__all__ = [
    "SpinningBody",
    "potato_body",
    "render_body",
    "cast_body_rays",
    "PairMotion",
    "SpinMotion",
    "SpinAdjustment",
    "SpinSolution",
    "paper_base_effect",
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
