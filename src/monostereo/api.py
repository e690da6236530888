"""The headline tasks of monostereo, one call each, with typed results.

``import monostereo as ms`` gives them as ``ms.reconstruct``, ``ms.simulate``, ``ms.accuracy``,
``ms.spin``, ``ms.tilt`` and ``ms.intersect`` (the manual's "Python API" page). This module sits
at the top of the layers, beside the CLI: it only calls the pipelines and the core, and turns
paths and keyword options into their inputs.

Convention: SI units in and out (m, s, rad), as everywhere below the edges of the toolkit.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from monostereo.errors import InputError
from monostereo.budget.plan import Plan
from monostereo.budget.study import plan_study
from monostereo.geometry.intersection import intersect
from monostereo.geometry.trajectory import tilt_from_three_points
from monostereo.io.plan_file import PlanFile, load_plan_file, plan_from_file
from monostereo.pipeline.reconstruct import ReconstructionResult
from monostereo.pipeline.reconstruct import reconstruct as _reconstruct
from monostereo.pipeline.simulate import Manifest, run_scene, simulate_default
from monostereo.pipeline.spin import run_spin, spin_demo

__all__ = ["reconstruct", "simulate", "accuracy", "spin", "tilt", "intersect", "BudgetStudy", "SpinResult",
           "ReconstructionResult", "Manifest"]

#: ``ms.tilt(s1, d, s2, method=..., times=..., mu=...)``: the tilt alpha from three trajectory points.
tilt = tilt_from_three_points


def reconstruct(job: str | os.PathLike, *, out: str | os.PathLike, start: int = 1, progress=None) -> ReconstructionResult:
    """Run a reconstruction job (a job TOML path or a loaded job) into the folder ``out``.

    ``start`` resumes from a stage (1-8; the earlier stages are read from ``out/stages``).
    Returns the :class:`~monostereo.pipeline.reconstruct.ReconstructionResult` (its
    ``summary`` is what ``summary.json`` holds).
    """
    return _reconstruct(job, out, start=start, progress=progress)


def simulate(scene: str | os.PathLike | None = None, *, out: str | os.PathLike, size: int | None = None,
             seed: int | None = None, progress=None) -> Manifest:
    """Render a scene (a scene TOML path; None: the built-in lunar scene) into ``out``.

    ``size`` (px, square) applies to the built-in scene (default 1024). Returns the
    :class:`~monostereo.pipeline.simulate.Manifest` (frames, poses, truth).
    """
    if scene is None:
        return simulate_default(out, size=1024 if size is None else size, seed=seed, progress=progress)
    if size is not None:
        raise InputError(f"size = {size!r} applies to the built-in scene only: set camera.image_size_px in the scene file")
    return run_scene(scene, out, seed=seed, progress=progress)


@dataclass(frozen=True)
class BudgetStudy:
    """The error budget of a plan (analytic, first order; Monte Carlo when trials > 0).

    Attributes
    ----------
    sigma_alpha_rad : float
        1-sigma of the tilt alpha (rad).
    sigma_xyz_m : tuple of float
        1-sigma of the point under the middle of the base, local frame x east, y north, z up (m).
    dominant_source : str
        The error source that contributes most to sigma_z.
    details : dict
        Everything ``monostereo accuracy --json`` prints.
    """

    sigma_alpha_rad: float
    sigma_xyz_m: tuple[float, float, float]
    dominant_source: str
    details: dict = field(repr=False)


def accuracy(plan: str | os.PathLike | Plan | None = None, *, trials: int | None = None, **tables) -> BudgetStudy:
    """The error budget before launch: a plan file, a :class:`~monostereo.budget.plan.Plan` (SI), or plan tables.

    ``tables`` are the plan file's tables as dicts (``orbit={"altitude_km": 120}``,
    ``trajectory={"d_sigma_m": 0.02}``, ...; docs/budget.md); they override the file's keys.
    ``trials`` overrides the plan's Monte Carlo trials (0 skips it).
    """
    if isinstance(plan, Plan):
        if tables:
            raise InputError("ms.accuracy: give plan tables with a plan file or alone, not with a Plan "
                             "(change a Plan with plan.with_(...))")
        cfg = plan
    else:
        model = PlanFile() if plan is None else load_plan_file(Path(plan))
        changes = {}
        for table, keys in tables.items():
            if not isinstance(keys, dict):
                raise InputError(f"ms.accuracy: {table}={keys!r}: give a plan table as a dict, e.g. "
                                 "orbit={'altitude_km': 120}")
            changes.update({f"{table}.{k}": v for k, v in keys.items()})
        cfg = plan_from_file(model.updated(changes, source="ms.accuracy") if changes else model)
    study = plan_study(cfg, monte_carlo_trials=trials)
    return BudgetStudy(
        sigma_alpha_rad=float(study["sigma_alpha_rad"]),
        sigma_xyz_m=(float(study["sigma_x_m"]), float(study["sigma_y_m"]), float(study["sigma_z_m"])),
        dominant_source=str(study["dominant_source"]),
        details=study,
    )


@dataclass(frozen=True)
class SpinResult:
    """What a spin job found: the summary (``summary.json``) and where the products are."""

    out_dir: Path
    summary: dict = field(repr=False)


def spin(job: str | os.PathLike | None = None, *, out: str | os.PathLike, progress=None, **demo) -> SpinResult:
    """Spin axis, rate and shape from the frames of one fixed camera (a spin job TOML).

    ``job=None`` runs the built-in demo (a rendered spinning body; ``demo`` takes its options,
    e.g. ``n_frames=12``, ``size_px=320``, ``seed=0``).
    """
    if job is None:
        summary = spin_demo(out, **demo)
    else:
        if demo:
            raise InputError(f"options {sorted(demo)} apply to the built-in demo only: call ms.spin(out=...) without a job")
        summary = run_spin(job, out, progress=progress)
    return SpinResult(out_dir=Path(out), summary=summary)
