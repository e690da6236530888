"""The raw-array camera kernels (monostereo.geometry.camera_kernels) and non-square pixels.

References: OpenCV's ``cv2.projectPoints`` and ``cv2.undistortPoints`` (an independent
implementation of the same Brown-Conrady model; OpenCV's camera frame is ours with y and z
flipped) on an anamorphic camera (fx != fy) with non-square pixels (7 x 9 um) and strong
distortion; tolerances in pixels. Non-square pixels end to end: the exact synthetic pair of
``test_match_synthetic`` (real lunar texture on a height field) rendered with 10 x 12 um
pixels is rectified, matched and intersected; the heights agree with the true surface.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from monostereo.geometry.camera import Camera, Distortion
from monostereo.geometry.camera_kernels import photo_from_camera_kernel, undistort_kernel
from monostereo.geometry.pose import Pose, project
from monostereo.geometry.rotation import ry
from monostereo.refine import refine_poses

CAM = Camera(0.02, principal_point=(3e-5, -2e-5), pixel_pitch=(7e-6, 9e-6), image_size=(1200, 900),
             focal_length_y=0.0201, distortion=Distortion(k1=-0.3, k2=0.1, k3=-0.02, p1=1e-3, p2=-2e-3))


def _points(n=500, seed=0):
    """Camera-frame points filling the frame (z < 0), 50-150 m deep."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(50, 150, n)
    u, v = rng.uniform(-0.2, 0.2, n), rng.uniform(-0.17, 0.17, n)
    return np.stack([u * depth, v * depth, -depth], -1)


def test_photo_from_camera_kernel_is_opencv_project_points():
    """The kernel on raw arrays = cv2.projectPoints with K = camera_matrix_px() and OpenCV's dist (< 1e-6 px)."""
    p = _points()
    out = np.empty((len(p), 2))
    photo_from_camera_kernel(p, CAM.kernel_parameters(), out)
    px = CAM.pixel_from_photo(out)
    p_cv = p * np.array([1.0, -1.0, -1.0])  # OpenCV: y down, looking along +Z
    ref, _ = cv2.projectPoints(p_cv, np.zeros(3), np.zeros(3), CAM.camera_matrix_px(),
                               CAM.distortion.opencv_coefficients())
    assert np.abs(px - ref.reshape(-1, 2)).max() < 1e-6
    # the Camera method is the kernel
    assert np.array_equal(CAM.photo_from_camera(p), out)


def test_undistort_kernel_is_opencv_undistort_points():
    """Newton on the analytic Jacobian = cv2.undistortPoints (iterated to 1e-15) within 1e-6 px."""
    p = _points(seed=1)
    px = CAM.pixel_from_photo(CAM.photo_from_camera(p))
    K, dist = CAM.camera_matrix_px(), CAM.distortion.opencv_coefficients()
    und = cv2.undistortPoints(px.reshape(-1, 1, 2), K, dist, P=K,
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)).reshape(-1, 2)
    x0, y0 = CAM.principal_point
    xy = CAM.photo_from_pixel(px)
    ud, vd = (xy[:, 0] - x0) / CAM.fx, (xy[:, 1] - y0) / CAM.fy
    u, v = np.empty_like(ud), np.empty_like(vd)
    undistort_kernel(ud, vd, *CAM.distortion.coefficients(), u, v)
    mine = CAM.pixel_from_photo(np.stack([x0 + CAM.fx * u, y0 + CAM.fy * v], -1))
    assert np.abs(mine - und).max() < 1e-6
    # and the exact inverse: the undistorted coordinates are the points' own
    assert np.abs(u - p[:, 0] / -p[:, 2]).max() * CAM.fx / 7e-6 < 1e-9  # px
    assert np.abs(v - p[:, 1] / -p[:, 2]).max() * CAM.fy / 9e-6 < 1e-9


@pytest.mark.slow
def test_non_square_pixels_rectify_match_and_intersect_to_the_true_surface():
    """10 x 12 um pixels: rectification row-aligns true correspondences (< 0.1 px) and the dense
    points' heights agree with the true surface to a median of 1.2 m (as for square pixels,
    test_match_dense: 0.3 px of disparity is ~1.8 m at B/H = 0.15; 12 um rows are coarser)."""
    from test_match_dense import DEPTHS, _truth_in_both
    from test_match_synthetic import hills, make_poses, render

    from monostereo.match import dense_points, rectify_pair

    cam = Camera(0.05, pixel_pitch=(10e-6, 12e-6), image_size=(256, 214))
    p1, p2 = make_poses()
    i1, i2 = render(cam, p1, hills), render(cam, p2, hills)
    rp = rectify_pair(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS)
    c1, c2 = _truth_in_both(cam, p1, p2, hills)
    r1, r2 = rp.rectified_from_original(c1, 1), rp.rectified_from_original(c2, 2)
    assert np.max(np.abs(r1[:, 1] - r2[:, 1])) < 0.1
    inter, _ = dense_points(i1, i2, camera=cam, pose1=p1, pose2=p2, depth_range_m=DEPTHS, step=5)
    ok = inter.flags == 0
    assert ok.mean() > 0.95
    xyz = inter.xyz[ok]
    assert np.median(np.abs(xyz[:, 2] - hills(xyz[:, 0], xyz[:, 1]))) < 1.2


def test_refinement_reports_true_pixels_for_non_square_pixels():
    """The refinement's RMS in pixels converts each axis by its own pitch (10 x 14 um).

    0.3 px of noise per axis in PIXELS, two frames: a point has 4 coordinates and 3 unknowns,
    so the RMS after is 0.3 sqrt(1/4) = 0.15 px on both axes (measured 0.150 for square
    pixels in test_refine); a conversion by the first pitch only would give 0.18 px.
    """
    cam = Camera(0.014, pixel_pitch=(10e-6, 14e-6), image_size=(1024, 732))
    rng = np.random.default_rng(4)
    H, B = 50e3, 12.5e3
    truth = [Pose(np.array([-B / 2, 0, H]), np.eye(3)), Pose(np.array([B / 2, 0, H]), ry(0.0))]
    pts = np.stack([rng.uniform(-7e3, 7e3, 3000), rng.uniform(-12e3, 12e3, 3000), rng.uniform(-800, 800, 3000)], -1)
    xy = project(pts, truth, cam)
    half = np.array(cam.frame_half_size)
    inside = np.all(np.abs(xy) < half, axis=(0, 2))
    xy = xy[:, inside][:, :1200]
    xy = xy + rng.normal(0, 0.3, xy.shape) * np.array(cam.pixel_pitch)
    ref = refine_poses(xy, truth, cam, frame=np.eye(3), sigma_image=0.3 * cam.pitch_m, alpha_sigma=1e-4,
                       mode="tilt")
    assert ref.n_points == xy.shape[1]
    assert np.all(np.abs(ref.rms_after_px - 0.15) < 0.01)


def test_distortion_jacobian_kernel_is_the_central_difference_of_distort():
    """The analytic Jacobian of the kernel (used by Newton and by the adjusters' projection
    Jacobians) = central differences of cv2.projectPoints' model (our Distortion.apply), 1e-8."""
    from monostereo.geometry.camera_kernels import distort_jacobian_kernel

    p = _points(n=200, seed=2)
    u, v = p[:, 0] / -p[:, 2], p[:, 1] / -p[:, 2]
    J = np.empty((u.size, 2, 2))
    distort_jacobian_kernel(u, v, *CAM.distortion.coefficients(), J)
    h = 1e-6
    d = CAM.distortion
    for j, (du, dv) in enumerate(((h, 0.0), (0.0, h))):
        plus, minus = d.apply(u + du, v + dv), d.apply(u - du, v - dv)
        for i in range(2):
            assert np.abs((plus[i] - minus[i]) / (2 * h) - J[:, i, j]).max() < 1e-8
