"""Epipolar geometry from known poses, checked against OpenCV (conventions y-up/-Z vs y-down/+Z)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monostereo.errors import DegenerateGeometryError
from monostereo.geometry.camera import Camera, Distortion
from monostereo.geometry.pose import Pose, project
from monostereo.match.epipolar import (
    fundamental_from_poses,
    opencv_extrinsics,
    sampson_distance,
    undistort_pixels,
)

CAM = Camera(0.05, principal_point=(1e-4, -2e-4), pixel_pitch=10e-6, image_size=(640, 480),
             distortion=Distortion(k1=-3.0, k2=1.0, p1=2e-3, p2=-1e-3))


def _scene(rng, n=50):
    return np.column_stack([rng.uniform(-300, 300, n), rng.uniform(-200, 200, n), rng.uniform(-50, 80, n)])


def _poses():
    p1 = Pose.from_opk([0.0, 0.0, 4000.0], 0.01, -0.02, 0.03)
    p2 = Pose.from_opk([600.0, 40.0, 3950.0], -0.015, 0.14, 0.05)
    return p1, p2


def test_opencv_projectpoints_agrees_with_core_projection():
    """cv2.projectPoints with (R, t) from opencv_extrinsics, K = camera_matrix_px() and the
    OpenCV distortion vector gives the core's projection to < 1e-6 px (OpenCV 5.1 docs,
    "Camera Calibration and 3D Reconstruction": x' = x/z, distortion, u = fx x'' + cx)."""
    rng = np.random.default_rng(1)
    xyz = _scene(rng)
    for pose in _poses():
        R, t = opencv_extrinsics(pose)
        rvec, _ = cv2.Rodrigues(R)
        cv_px, _ = cv2.projectPoints(xyz, rvec, t, CAM.camera_matrix_px(), CAM.distortion.opencv_coefficients())
        ours = CAM.pixel_from_photo(project(xyz, pose, CAM))
        np.testing.assert_allclose(cv_px[:, 0, :], ours, atol=1e-6)


def test_fundamental_matches_opencv_eight_point_on_exact_projections():
    """F = K^-T [t]x R K^-1 (Hartley & Zisserman 2004, eq. 9.2 and result 9.9) equals, up to
    scale and sign, cv2.findFundamentalMat(FM_8POINT) on exact undistorted projections, and
    the exact correspondences have Sampson distance < 1e-6 px."""
    rng = np.random.default_rng(2)
    xyz = _scene(rng, 200)
    p1, p2 = _poses()
    c1 = undistort_pixels(CAM, CAM.pixel_from_photo(project(xyz, p1, CAM)))
    c2 = undistort_pixels(CAM, CAM.pixel_from_photo(project(xyz, p2, CAM)))
    F = fundamental_from_poses(CAM, p1, p2)
    assert np.max(sampson_distance(F, c1, c2)) < 1e-6
    F8, _ = cv2.findFundamentalMat(c1, c2, cv2.FM_8POINT)
    F8 = F8 / np.linalg.norm(F8)
    assert min(np.abs(F - F8).max(), np.abs(F + F8).max()) < 1e-5


def test_sampson_distance_grows_with_a_shift_across_the_epipolar_line():
    """Moving image-2 points 1 px across their epipolar line gives a Sampson distance of
    1/sqrt(2)..1 px (the joint displacement is shared by both points)."""
    rng = np.random.default_rng(3)
    xyz = _scene(rng)
    p1, p2 = _poses()
    cam = CAM.without_distortion()
    c1 = cam.pixel_from_photo(project(xyz, p1, cam))
    c2 = cam.pixel_from_photo(project(xyz, p2, cam))
    F = fundamental_from_poses(cam, p1, p2)
    line = np.column_stack([c1, np.ones(len(c1))]) @ F.T
    normal = line[:, :2] / np.linalg.norm(line[:, :2], axis=1, keepdims=True)
    d = sampson_distance(F, c1, c2 + normal)
    assert np.all((d > 0.7) & (d < 1.0 + 1e-6))


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-np.pi, np.pi),
    st.floats(-800, 800), st.floats(-800, 800), st.floats(-200, 200),
)
def test_exact_correspondences_satisfy_the_pose_fundamental_matrix(omega, phi, kappa, bx, by, bz):
    """Property: for any second pose, exact projections inside both frames (distortion
    removed) lie on the epipolar lines of F from the poses to < 1e-5 px."""
    if np.hypot(np.hypot(bx, by), bz) < 10:
        return
    rng = np.random.default_rng(4)
    xyz = _scene(rng, 60)
    p1 = Pose.from_opk([0.0, 0.0, 4000.0], 0.0, 0.0, 0.0)
    p2 = Pose.from_opk([bx, by, 4000.0 + bz], omega, phi, kappa)
    c1 = CAM.pixel_from_photo(project(xyz, p1, CAM))
    c2 = CAM.pixel_from_photo(project(xyz, p2, CAM))
    inside = np.all((c1 >= 0) & (c1 <= [639, 479]) & (c2 >= 0) & (c2 <= [639, 479]), axis=1)
    if inside.sum() < 2:
        return
    c1, c2 = undistort_pixels(CAM, c1[inside]), undistort_pixels(CAM, c2[inside])
    assert np.max(sampson_distance(fundamental_from_poses(CAM, p1, p2), c1, c2)) < 1e-5


def test_coincident_projection_centres_raise():
    """A pure rotation has no epipolar geometry: DegenerateGeometryError naming the base."""
    p1 = Pose.from_opk([0.0, 0.0, 4000.0], 0.0, 0.0, 0.0)
    p2 = Pose.from_opk([0.0, 0.0, 4000.0], 0.0, 0.1, 0.0)
    with pytest.raises(DegenerateGeometryError, match="base"):
        fundamental_from_poses(CAM, p1, p2)


def test_undistort_pixels_inverts_the_camera_distortion():
    """undistort_pixels equals cv2.undistortPoints(..., P=K) to < 1e-4 px."""
    rng = np.random.default_rng(5)
    px = np.column_stack([rng.uniform(0, 639, 40), rng.uniform(0, 479, 40)])
    K = CAM.camera_matrix_px()
    cv = cv2.undistortPoints(px[:, None, :], K, CAM.distortion.opencv_coefficients(), P=K,
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))[:, 0, :]
    np.testing.assert_allclose(undistort_pixels(CAM, px), cv, atol=1e-4)


def test_relative_pose_feeds_cv2_stereo_rectify():
    """relative_pose_opencv gives the (R, T) that cv2.stereoRectify expects (OpenCV 5.1 docs:
    "R, T: rotation and translation from the first to the second camera's coordinate
    system"): true correspondences, undistorted and rectified by cv2.undistortPoints with
    its (R1, P1) and (R2, P2), share a row to < 1e-3 px."""
    from monostereo.match.epipolar import relative_pose_opencv

    rng = np.random.default_rng(6)
    xyz = _scene(rng, 40)
    p1, p2 = _poses()
    c1 = CAM.pixel_from_photo(project(xyz, p1, CAM))
    c2 = CAM.pixel_from_photo(project(xyz, p2, CAM))
    K, dist = CAM.camera_matrix_px(), CAM.distortion.opencv_coefficients()
    R, T = relative_pose_opencv(p1, p2)
    R1, R2, P1, P2, *_ = cv2.stereoRectify(K, dist, K, dist, CAM.image_size, R, T.reshape(3, 1), alpha=0)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    r1 = cv2.undistortPoints(c1[:, None], K, dist, R=R1, P=P1, criteria=crit)[:, 0]
    r2 = cv2.undistortPoints(c2[:, None], K, dist, R=R2, P=P2, criteria=crit)[:, 0]
    assert np.max(np.abs(r1[:, 1] - r2[:, 1])) < 1e-3
