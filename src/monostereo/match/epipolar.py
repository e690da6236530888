"""Epipolar geometry of two frames of one camera with KNOWN poses, in pixels.

Convention:
    * Our camera frame (docs/conventions.md): x right, y up, looking along -Z; a pose stores the
      projection centre S and ``R_object_from_camera`` (active).
    * OpenCV's camera frame: x right, y down, looking along +Z. The two differ by a turn of
      pi about x: ``p_opencv = C @ p_ours`` with ``C = diag(1, -1, -1)`` (a proper rotation).
      Hence ``R_opencvcam_from_object = C @ R_object_from_camera.T`` and
      ``t = -R_opencvcam_from_object @ S`` (OpenCV's world-to-camera translation).
    * Pixels ``(col, row)``: row down, origin at the centre of the top-left pixel, the
      same in both conventions; ``Camera.camera_matrix_px()`` is OpenCV's K of our camera.
    * The fundamental matrix F acts on UNDISTORTED pixel coordinates, homogeneous
      ``x = (col, row, 1)``, with ``x2.T @ F @ x1 = 0`` (image 1 -> image 2). Lens
      distortion is removed first with :func:`undistort_pixels` (the core's Newton inverse).
"""

from __future__ import annotations

import numpy as np

from monostereo.geometry.checks import check_pose
from monostereo.errors import DegenerateGeometryError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.pose import Pose

__all__ = [
    "OPENCV_FROM_CAMERA",
    "opencv_extrinsics",
    "relative_pose_opencv",
    "fundamental_from_poses",
    "sampson_distance",
    "undistort_pixels",
]

#: ``p_opencv = OPENCV_FROM_CAMERA @ p_ours``: our camera frame (y up, -Z view) to OpenCV's
#: (y down, +Z view). A rotation by pi about x; it is its own inverse.
OPENCV_FROM_CAMERA = np.diag([1.0, -1.0, -1.0])


def _pixels(name: str, colrow) -> np.ndarray:
    a = np.asarray(colrow, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"{name} has shape {a.shape}: expected (N, 2) pixel (col, row)")
    return a


def opencv_extrinsics(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's world-to-camera ``(R, t)`` of a pose: ``p_cv = R @ X + t``.

    Parameters
    ----------
    pose : Pose
        Projection centre S (m) and R_object_from_camera.

    Returns
    -------
    R : (3, 3) ndarray
        ``R_opencvcam_from_object``.
    t : (3,) ndarray
        Translation (m), ``-R @ S``.

    Convention: OpenCV's camera frame x right, y down, +Z forward;
    ``R = diag(1, -1, -1) @ R_object_from_camera.T``.

    >>> R, t = opencv_extrinsics(Pose.from_opk([0, 0, 1000.0], 0, 0, 0))
    >>> (R @ [10.0, 0.0, 0.0] + t).tolist()   # 1000 m in front (+Z), y flipped
    [10.0, 0.0, 1000.0]
    """
    check_pose(pose)
    R = OPENCV_FROM_CAMERA @ pose.rotation.T
    return R, -R @ pose.position


def relative_pose_opencv(pose1: Pose, pose2: Pose) -> tuple[np.ndarray, np.ndarray]:
    """``(R21, t21)`` with ``p_cv2 = R21 @ p_cv1 + t21`` (OpenCV camera frames, m).

    This is what ``cv2.stereoRectify`` and ``cv2.recoverPose`` call ``R, T``.

    Convention: OpenCV camera frames (y down, +Z forward) of both poses; ``t21`` in metres.
    """
    R1, t1 = opencv_extrinsics(pose1)
    R2, t2 = opencv_extrinsics(pose2)
    R21 = R2 @ R1.T
    return R21, t2 - R21 @ t1


def _skew(v) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_from_poses(camera: Camera, pose1: Pose, pose2: Pose) -> np.ndarray:
    """The fundamental matrix (undistorted pixels) that two known poses of ``camera`` imply.

    ``F = K^-T [t21]x R21 K^-1`` with OpenCV's K of the camera and the relative pose in
    OpenCV's camera convention; normalised to unit Frobenius norm.

    Parameters
    ----------
    camera : Camera
        Needs ``pixel_pitch`` and ``image_size``.
    pose1, pose2 : Pose
        Exterior orientations of the two frames.

    Returns
    -------
    (3, 3) ndarray
        F with ``x2.T F x1 = 0`` for undistorted pixels ``x = (col, row, 1)``.

    Raises
    ------
    DegenerateGeometryError
        If the two projection centres coincide (no base: no epipolar geometry).

    Convention: see the module docstring (our y-up/-Z camera mapped to OpenCV's
    y-down/+Z camera by ``diag(1, -1, -1)``).
    """
    base = np.linalg.norm(pose2.position - pose1.position)
    scale = max(np.linalg.norm(pose1.position), np.linalg.norm(pose2.position), 1.0)
    if base <= 1e-12 * scale:
        raise DegenerateGeometryError(
            f"the two projection centres coincide (base = {base:.3g} m): a pure rotation has no "
            "epipolar geometry; give frames taken from different positions"
        )
    R21, t21 = relative_pose_opencv(pose1, pose2)
    K = camera.camera_matrix_px()
    Kinv = np.linalg.inv(K)
    F = Kinv.T @ _skew(t21 / base) @ R21 @ Kinv
    return F / np.linalg.norm(F)


def sampson_distance(F, colrow1, colrow2) -> np.ndarray:
    """First-order geometric (Sampson) distance (pixels) of pairs to the epipolar geometry.

    ``|x2' F x1| / sqrt((F x1)_0^2 + (F x1)_1^2 + (F' x2)_0^2 + (F' x2)_1^2)``: the length
    of the smallest joint displacement of both points (a 4-vector, pixels) that makes the
    pair consistent with F, to first order.

    Parameters
    ----------
    F : (3, 3) array
        Fundamental matrix on undistorted pixels.
    colrow1, colrow2 : (N, 2) array
        Undistorted pixel coordinates in image 1 and image 2.

    Returns
    -------
    (N,) ndarray
        Distance in pixels.

    Convention: pixel (col, row), row down, origin at the centre of the top-left pixel.

    >>> F = np.array([[0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])   # rectified pair: rows equal
    >>> sampson_distance(F, [[10, 5.0]], [[3, 6.0]]).round(6).tolist()
    [0.707107]
    """
    F = np.asarray(F, dtype=float)
    a, b = _pixels("colrow1", colrow1), _pixels("colrow2", colrow2)
    if a.shape != b.shape:
        raise InputError(f"colrow1 {a.shape} and colrow2 {b.shape} must have the same shape")
    x1 = np.column_stack([a, np.ones(len(a))])
    x2 = np.column_stack([b, np.ones(len(b))])
    Fx1 = x1 @ np.ascontiguousarray(F.T)
    Ftx2 = x2 @ F
    num = np.abs(np.sum(x2 * Fx1, axis=1))
    den = np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / den, np.inf)


def undistort_pixels(camera: Camera, colrow) -> np.ndarray:
    """Pixel coordinates with the lens distortion removed (same K), shape (N, 2).

    Uses the core's ``photo_from_pixel`` -> ``undistort_photo`` -> ``pixel_from_photo``;
    identity for a camera without distortion.

    Convention: pixel (col, row), row down; the pinhole after undistortion has OpenCV's
    K = ``camera.camera_matrix_px()``.
    """
    cr = _pixels("colrow", colrow)
    if camera.distortion.is_zero or len(cr) == 0:
        return cr.copy()
    return camera.pixel_from_photo(camera.undistort_photo(camera.photo_from_pixel(cr)))
