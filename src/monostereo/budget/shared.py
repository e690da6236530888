"""The part of the points' height error that all points share: the pose (and tilt) part.

A reconstruction's pose unknowns (frame 2's tilt; in refinement mode ``eo`` both frames'
positions and angles, a common pitch) are estimated once for the whole pair. Their error
moves every point together: a common bias / tilt of the DEM with a known covariance, not a
random error per cell. Averaging the points of a cell does not reduce it, and it is not a
matching error (a matcher's slope term must not multiply it). This module gives it apart,
per point, so that the random part of a DEM cell is the image part only (issue 12):

* :func:`shared_height_part`: per point the pose part of the variance along ``up``
  (``u^T S C S^T u``, S = dP/d(pose unknowns) from
  :func:`monostereo.geometry.point_covariance.pose_covariance`, first order), and the sigma of
  the mean height over the points (``sqrt(s_bar^T C s_bar)``, ``s_bar`` the mean over the
  points of ``u^T S``: the sigma of the DEM's bias).

Reference check (``tests/test_budget_shared.py``): a common rotation of both cameras by theta
about the base line turns the model rigidly about that line, so every point's height moves
by ``theta (Y - Y_S1)`` exactly to first order (the two rays turn about the base line, their
intersection with them).

Convention: object-frame vectors; ``up`` a unit object-frame vector (the product frame's z);
generators as :func:`~monostereo.geometry.point_covariance.pose_covariance` (translations m/unit,
rotation vectors rad/unit, active ``R -> Exp(w dp) R``).
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from monostereo.errors import InputError

__all__ = ["SharedPart", "SharedSums", "bias_subset", "shared_height_part", "tilt_shared_part"]


@dataclass(frozen=True)
class SharedPart:
    """The shared (pose) part of the heights.

    Attributes
    ----------
    variance_up : (N,) float32 ndarray
        Per point: the pose part of the height variance (m^2) along ``up``; 0 where the point
        or its rays are not finite.
    bias_sigma : float
        Sigma (m) of the mean height error of the points from the pose part.
    rms : float
        ``sqrt(mean(variance_up))`` (m): the RMS over the points of the shared sigma.
    """

    variance_up: np.ndarray
    bias_sigma: float
    rms: float


def bias_subset(n: int, bias_points: int = 20000, seed: int = 0) -> np.ndarray:
    """The sorted indices of the points :func:`shared_height_part` averages ``s_bar`` over: all
    ``n`` when ``n <= bias_points``, else a fixed random subset (``seed``) of ``bias_points``.

    >>> bias_subset(3).tolist(), len(bias_subset(50_000))
    ([0, 1, 2], 20000)
    """
    if n > bias_points:
        return np.sort(np.random.default_rng(seed).choice(n, bias_points, replace=False))
    return np.arange(n)


def shared_height_part(xy, poses, camera, xyz, translations, rotations, covariance, up, *,
                       bias_points: int = 20000, seed: int = 0) -> SharedPart:
    """The pose part of every point's height variance, and the sigma of their mean.

    Parameters
    ----------
    xy : (n_frames, N, 2) array_like
        Photo coordinates (m) of the points' observations, as for ``intersect``.
    poses : sequence of Pose
        The poses the points were intersected with.
    camera : Camera
    xyz : (N, 3) array_like
        The points (m, object frame).
    translations, rotations : (K, n_frames, 3) array_like
        Generators of the K pose unknowns (see :func:`~monostereo.geometry.point_covariance.pose_covariance`).
    covariance : (K, K) array_like
        Their covariance (units^2).
    up : (3,) array_like
        The object-frame direction of "height" (the product frame's z).
    bias_points : int, keyword-only
        Points (a fixed random subset, ``seed``) over which ``s_bar`` is averaged.

    Returns
    -------
    SharedPart

    Convention: see the module docstring. The sensitivities are the rigorous model's (first
    order; the other models' points differ from it far below the pose sigmas' effect).

    >>> from monostereo.geometry.camera import Camera
    >>> from monostereo.geometry.pose import Pose
    >>> from monostereo.geometry.intersection import intersect
    >>> cam = Camera(0.1)
    >>> poses = [Pose.from_opk([0, 0, 0], 0, 0, 0), Pose.from_opk([1000.0, 0, 0], 0, 0, 0)]
    >>> xy = np.array([[[0.0, 0.01]], [[-0.01, 0.01]]])   # a point 10 km down, 1 km to the side
    >>> P = intersect(xy, poses, cam).xyz
    >>> w = np.zeros((1, 2, 3)); w[0, :, 0] = 1.0          # both cameras turned about the base (x)
    >>> sp = shared_height_part(xy, poses, cam, P, np.zeros((1, 2, 3)), w, [[1e-6]], [0, 0, 1.0])
    >>> round(float(np.sqrt(sp.variance_up[0])), 6)       # theta |Y - Y_S1| = 1e-3 rad x 1000 m
    1.0
    """
    from monostereo.geometry.point_covariance import pose_covariance

    u = np.asarray(up, dtype=float).reshape(3)
    nu = float(np.linalg.norm(u))
    if not (np.isfinite(nu) and nu > 0):
        raise InputError(f"up = {np.asarray(up).tolist()!r}: give a non-zero object-frame direction")
    u = u / nu
    C = np.asarray(covariance, dtype=float)
    xyz = np.asarray(xyz, dtype=float)
    cov, _ = pose_covariance(xy, poses, camera, xyz, translations, rotations, C, dtype=np.float32)
    var = np.einsum("i,nij,j->n", u.astype(np.float32), cov, u.astype(np.float32))
    var = np.where(np.isfinite(var), np.maximum(var, 0.0), 0.0).astype(np.float32)
    n = len(var)
    rms = float(np.sqrt(np.mean(var, dtype=np.float64))) if n else float("nan")
    if n == 0:
        return SharedPart(var, float("nan"), rms)
    # s_bar: the mean of u^T S over a subset of the points, one column per unknown
    xy = np.asarray(xy, dtype=float)
    sub = bias_subset(n, bias_points, seed)
    K = C.shape[0]
    s_bar = np.zeros(K)
    eye = np.eye(K)
    for k in range(K):
        _, s = pose_covariance(xy[:, sub], poses, camera, xyz[sub], translations, rotations, eye,
                               sensitivity_index=k)
        su = s @ u
        su = su[np.isfinite(su)]
        s_bar[k] = float(np.mean(su)) if su.size else 0.0
    bias = float(np.sqrt(max(s_bar @ C @ s_bar, 0.0)))
    return SharedPart(var, bias, rms)


def tilt_shared_part(alpha_sensitivity, alpha_sigma: float, up) -> SharedPart:
    """The shared part of the heights when the tilt is the only pose unknown.

    Each point's height moves by ``s . up`` per radian of tilt (``alpha_sensitivity`` s, (N, 3)
    m/rad); a tilt error is common to all points, so ``(alpha_sigma s . up)^2`` (m^2) of each
    point's height variance is shared and ``alpha_sigma |mean(s . up)|`` (m) is the sigma of
    the points' mean height. A non-finite ``alpha_sigma`` counts as 0 (no tilt reading sigma).

    >>> sp = tilt_shared_part([[0.0, 0.0, 2000.0], [0.0, 0.0, 1000.0]], 1e-3, [0, 0, 1.0])
    >>> [round(float(v), 6) for v in sp.variance_up], round(sp.bias_sigma, 6)
    ([4.0, 1.0], 1.5)
    """
    a_sig = float(alpha_sigma) if math.isfinite(alpha_sigma) else 0.0
    s_up = np.asarray(alpha_sensitivity, dtype=float) @ np.asarray(up, dtype=float)
    var = (a_sig * s_up) ** 2
    if len(s_up) == 0:
        return SharedPart(var, float("nan"), float("nan"))
    return SharedPart(var, float(a_sig * abs(np.mean(s_up))), float(np.sqrt(np.mean(var))))
class SharedSums:
    """The figures of a :class:`SharedPart` over points that come chunk by chunk: each chunk's
    ``variance_up`` (returned, per point) and the sums for ``rms`` and the tilt's ``bias_sigma``.

    ``add_tilt``: the tilt alone (:func:`tilt_shared_part` of the chunk); ``add``: a chunk's
    variance from elsewhere (mode "eo", whose bias comes from :func:`shared_height_part`'s subset).

    >>> t = SharedSums(1e-3, [0, 0, 1.0])
    >>> _ = t.add_tilt([[0.0, 0.0, 2000.0]]); _ = t.add_tilt([[0.0, 0.0, 1000.0]])
    >>> round(t.bias_sigma(), 6), round(t.rms(), 6)
    (1.5, 1.581139)
    """

    def __init__(self, alpha_sigma: float = float("nan"), up=None):
        self.alpha_sigma = float(alpha_sigma) if math.isfinite(alpha_sigma) else 0.0
        self.up = None if up is None else np.asarray(up, dtype=float)
        self.n, self.sum_var, self.sum_s_up = 0, 0.0, 0.0

    def add_tilt(self, alpha_sensitivity) -> np.ndarray:
        """A chunk's points with their tilt sensitivity s (n, 3) m/rad: their shared variance (m^2)."""
        s_up = np.asarray(alpha_sensitivity, dtype=float) @ self.up
        self.sum_s_up += float(np.sum(s_up))
        return self.add((self.alpha_sigma * s_up) ** 2)

    def add(self, variance_up) -> np.ndarray:
        """A chunk's shared variances (n,) m^2 (returned)."""
        v = np.asarray(variance_up)
        self.n += len(v)
        self.sum_var += float(np.sum(v, dtype=np.float64))
        return v

    def rms(self) -> float:
        """``sqrt(mean(variance_up))`` over every point added (m); NaN without points."""
        return float(np.sqrt(self.sum_var / self.n)) if self.n else float("nan")

    def bias_sigma(self) -> float:
        """The tilt's ``alpha_sigma |mean(s . up)|`` (m) over every point of :meth:`add_tilt`."""
        return float(self.alpha_sigma * abs(self.sum_s_up / self.n)) if self.n else float("nan")


