"""The error budget: analytic (first-order) propagation, Monte Carlo, and planning studies.

Modules: :mod:`~monostereo.budget.analytic` (sigmas of the tilt and covariances of points, per
source; the paper model's and the curve methods' systematic errors;
:func:`reconstruction_budget`), :mod:`~monostereo.budget.montecarlo` (the same by simulation),
:mod:`~monostereo.budget.plan` (a plan in SI units and its geometry; plan files are read by
:mod:`monostereo.io.plan_file`) and
:mod:`~monostereo.budget.study` (:func:`plan_study` and the sweeps behind the plots).

Convention: SI units; ``R_object_from_camera = Rx(omega) Ry(phi) Rz(kappa)``; a tilt error
turns camera 2 about its own +Y; point sigmas in a local frame (x, y, z = up).
"""

from monostereo.budget.analytic import (
    SOURCES,
    ErrorSources,
    PointBudget,
    ReconstructionBudget,
    TiltBudget,
    d_sigma_to_halve,
    paper_model_error,
    point_budget,
    reconstruction_budget,
    tilt_gradient,
    tilt_method_bias,
    tilt_sigma,
)
from monostereo.budget.readings import TiltChoice, TiltReading, check_positions, choose_tilt, tilt_readings
from monostereo.budget.montecarlo import MonteCarloResult, intersect_batch, monte_carlo, tilt_batch
from monostereo.budget.plan import Plan, PlanGeometry, build_geometry, local_frames
from monostereo.budget.study import plan_study, plot_data

__all__ = [
    "SOURCES",
    "ErrorSources",
    "TiltBudget",
    "PointBudget",
    "ReconstructionBudget",
    "MonteCarloResult",
    "Plan",
    "PlanGeometry",
    "tilt_gradient",
    "tilt_sigma",
    "point_budget",
    "paper_model_error",
    "tilt_method_bias",
    "d_sigma_to_halve",
    "reconstruction_budget",
    "monte_carlo",
    "tilt_batch",
    "intersect_batch",
    "build_geometry",
    "local_frames",
    "plan_study",
    "plot_data",
    "TiltChoice",
    "TiltReading",
    "check_positions",
    "choose_tilt",
    "tilt_readings",
]
