"""The priors of a pair's refinement under an attitude law (paper §2.4).

Law "follow": the law-implied attitude is the tangent frame of the trajectory, so the tilt's
prior is the chosen tilt reading's sigma (with its model error); no further keyword. Any other
law: mode "eo" with the law-implied attitude of EACH frame as a prior of its sigma per axis,
the mount's shared sigma, and the positions of S1 and S2 within their sigmas, turned onto the
conventional axes (0 holds them: the datum); the keywords of :func:`monostereo.refine.refine_poses`.

Convention: ``F`` rows = the conventional X, Y, Z in object coordinates
(``geometry.trajectory.Tilt.frame``); sigmas in rad and m; per-axis object sigmas a_j map to
conventional sigmas ``sqrt(sum_j F_ij^2 a_j^2)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["conventional_sigmas", "law_priors", "tilt_covariance"]


def conventional_sigmas(F, sigma) -> np.ndarray:
    """Per-axis object-frame sigmas (a number or (3,)) -> sigmas along the rows of ``F`` (3,).

    >>> conventional_sigmas(np.eye(3)[[1, 0, 2]], [1.0, 2.0, 3.0]).tolist()
    [2.0, 1.0, 3.0]
    """
    F = np.asarray(F, float)
    a = np.broadcast_to(np.asarray(sigma, float), (3,))
    return np.sqrt(np.maximum((F**2) @ (a**2), 0.0))


def law_priors(law: str, F, *, attitude_sigma, mount_sigma, s1_sigma, s2_sigma) -> dict:
    """The extra keywords of ``refine_poses`` for an attitude ``law`` (see the module docstring).

    ``attitude_sigma`` / ``mount_sigma``: (3,) rad per conventional axis; ``s1_sigma`` /
    ``s2_sigma``: position sigmas (m, a number or per object axis).
    """
    if law == "follow":
        return {}
    return {"frame_attitude_sigma": np.asarray(attitude_sigma, float), "mount_sigma": np.asarray(mount_sigma, float),
            "position_sigma": conventional_sigmas(F, s2_sigma), "frame1_position_sigma": conventional_sigmas(F, s1_sigma)}


def tilt_covariance(alpha_sigma: float) -> dict:
    """The pose covariance of a pair that is not refined: the tilt's alone,
    ``{"names": ["frame2.dtheta_y"], "covariance": [[alpha_sigma^2]]}`` (rad^2; 0 for a
    sigma that is not finite), in the layout of ``RefineStage.pose_covariance``.

    >>> tilt_covariance(1e-3)["covariance"], tilt_covariance(float("inf"))["covariance"]
    ([[1e-06]], [[0.0]])
    """
    a_var = alpha_sigma**2 if np.isfinite(alpha_sigma) else 0.0
    return {"names": ["frame2.dtheta_y"], "covariance": [[a_var]]}
