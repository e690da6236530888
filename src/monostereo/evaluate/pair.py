"""A reconstructed pair against its truth, as one call: the ``evaluation`` of ``summary.json``.

:func:`evaluate_pair` puts together the figures of :mod:`monostereo.evaluate.reconstruction`:
the tilt errors (the true tilt given, or from the true poses:
:func:`monostereo.refine.relative_tilt`), the paper model's error, and, with a truth DEM
(read by the caller: ``io.products.read_dem``), the DEM statistics on the DEM's grid (the
truth resampled bilinearly: :func:`monostereo.products.dem.resample_to_grid`; statistics:
:func:`monostereo.products.dem.dem_error_stats`), then the predicted precision.

Convention: object frame of the reconstruction; product frame ``pf``
(:class:`monostereo.planet.product_frame.ProductFrame`, x, y, z up, m); tilts in rad about
the conventional Y axis (rows of ``frame``: the conventional X, Y, Z in the object frame);
poses R_object_from_camera.
"""

from __future__ import annotations

import numpy as np

from monostereo.evaluate.reconstruction import dem_evaluation, paper_model_evaluation, seen_by_both, tilt_evaluation
from monostereo.products.dem import Dem, GridSpec, dem_error_stats, resample_to_grid
from monostereo.refine import relative_tilt

__all__ = ["evaluate_pair"]


def evaluate_pair(*, alphas: dict, refined_alpha: float, refined_sigma: float, frame, xyz, xyz_paper, paper_index,
                  flags, pf, camera, poses, dem: Dem, predicted: dict, true_tilt: float | None = None,
                  true_poses=None, truth_grid: GridSpec | None = None,
                  truth_z: np.ndarray | None = None) -> tuple[dict, np.ndarray | None]:
    """The truth figures of a pair and the truth DEM on the DEM's grid (None without one).

    Parameters
    ----------
    alphas : dict
        The tilt by every curve method (rad); ``refined_alpha``, ``refined_sigma``: the refined one.
    frame : (3, 3) array
        The conventional frame (rows X, Y, Z in the object frame).
    xyz, xyz_paper, paper_index, flags
        The intersected points (N, 3) m, the paper model's on the subset ``paper_index``, the flags.
    pf : ProductFrame
    camera : Camera
    poses : sequence of two Pose
        The reconstruction's poses (used for the cells seen by both frames without true poses).
    dem : Dem
        The reconstructed DEM (product frame).
    predicted : dict
        The predicted precision figures, copied last into the result (m).
    true_tilt : float, optional
        The true tilt (rad); else from ``true_poses`` when given.
    true_poses : sequence of two Pose, optional
    truth_grid, truth_z : optional
        The truth DEM (the part under ``dem``) in the product frame.

    Returns
    -------
    (dict, array or None)

    >>> import numpy as np
    >>> ev, _ = evaluate_pair(alphas={"circle": 0.1}, refined_alpha=0.1, refined_sigma=0.0, frame=np.eye(3),
    ...                       xyz=np.zeros((0, 3)), xyz_paper=np.zeros((0, 3)), paper_index=np.zeros(0, int),
    ...                       flags=np.zeros(0, int), pf=None, camera=None, poses=None, dem=None,
    ...                       predicted={"predicted_sigma_z_m": 1.5}, true_tilt=0.1)
    >>> ev["tilt_error_rad"], ev["predicted_sigma_z_m"]
    ({'circle': 0.0, 'refined': 0.0}, 1.5)
    """
    ev: dict = {}
    if true_tilt is None and true_poses is not None:
        true_tilt = relative_tilt(true_poses[0], true_poses[1], frame)
    if true_tilt is not None:
        ev.update(tilt_evaluation(alphas, refined_alpha, refined_sigma, true_tilt))
    if len(paper_index):
        ev.update(paper_model_evaluation(xyz, xyz_paper, paper_index, flags, pf.R_object_from_local))
    truth_on_grid = None
    if truth_z is not None:
        truth_on_grid = resample_to_grid(truth_grid, truth_z, dem.grid)
        seen = seen_by_both(dem.grid, truth_on_grid, pf, camera, true_poses or poses)
        ev.update(dem_evaluation(dem.z, truth_on_grid, dem.count, seen, dem_error_stats(dem.z, truth_on_grid)))
    ev.update(predicted)
    return ev, truth_on_grid
