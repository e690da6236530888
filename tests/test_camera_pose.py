"""Camera and pose: the project's one camera model against OpenCV (independent implementation)."""

import cv2
import numpy as np
import pytest

from monostereo import Camera, Distortion, Pose, depth, project, ray
from monostereo.errors import InputError
from monostereo.units import MILLIMETRE

PIXEL = 1.0


def _opencv_pixels(xyz, pose, camera):
    """Project with cv2.projectPoints. OpenCV's camera frame is ours with y and z flipped."""
    flip = np.diag([1.0, -1.0, -1.0])
    R_cv_from_object = flip @ pose.rotation.T
    rvec, _ = cv2.Rodrigues(R_cv_from_object)
    tvec = -R_cv_from_object @ pose.position
    px, _ = cv2.projectPoints(xyz, rvec, tvec, camera.camera_matrix_px(), camera.distortion.opencv_coefficients())
    return px[:, 0, :]


@pytest.mark.parametrize("distortion", [Distortion(), Distortion(k1=-0.12, k2=0.03, k3=-0.004, p1=1e-3, p2=-7e-4)])
def test_projection_matches_cv2_project_points(distortion):
    """cv2.projectPoints on the same camera, pose and points: < 1e-6 px (OpenCV 5.1)."""
    cam = Camera(0.05, principal_point=(0.1 * MILLIMETRE, -0.2 * MILLIMETRE), pixel_pitch=5e-6,
                 image_size=(2000, 1500), distortion=distortion)
    pose = Pose.from_opk([100.0, -50.0, 5000.0], 0.05, -0.1, 0.3)
    rng = np.random.default_rng(1)
    xyz = np.column_stack([rng.uniform(-1500, 1500, 200), rng.uniform(-1000, 1000, 200), rng.uniform(-100, 300, 200)])
    ours = cam.pixel_from_photo(project(xyz, pose, cam))
    np.testing.assert_allclose(ours, _opencv_pixels(xyz, pose, cam), atol=1e-6 * PIXEL)


def test_ray_passes_through_the_point():
    cam = Camera(0.1, distortion=Distortion(k1=0.2, p2=1e-3))
    pose = Pose.from_opk([0.0, 0.0, 1e4], 0.02, 0.01, -0.5)
    xyz = np.array([[300.0, -200.0, 50.0], [-900.0, 400.0, -20.0]])
    origin, d = ray(project(xyz, pose, cam), pose, cam)
    to_point = xyz - origin
    along = np.sum(to_point * d, axis=1)
    np.testing.assert_allclose(origin + along[:, None] * d, xyz, atol=1e-6)
    assert np.all(depth(xyz, pose) > 0)


def test_anamorphic_camera_scales_each_axis_by_its_focal_length():
    """Gospodinov 2021 §1: a non-metric camera with two focal lengths."""
    cam = Camera(0.10, focal_length_y=0.12)
    xy = project([[100.0, 100.0, 0.0]], Pose.from_opk([0, 0, 1000.0], 0, 0, 0), cam)
    np.testing.assert_allclose(xy, [[0.010, 0.012]], atol=1e-12)


def test_pixel_convention_top_left_centre_row_down():
    cam = Camera(0.1, pixel_pitch=(10e-6, 20e-6), image_size=(11, 5))
    np.testing.assert_allclose(cam.photo_from_pixel([0, 0]), [-50e-6, 40e-6])
    np.testing.assert_allclose(cam.photo_from_pixel([5, 2]), [0.0, 0.0])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(focal_length=0.0), "focal_length = 0.0"),
        (dict(focal_length=-1.0), "positive"),
        (dict(focal_length=np.nan), "positive"),
        (dict(focal_length=0.1, pixel_pitch=0.0), "pixel_pitch"),
        (dict(focal_length=0.1, image_size=(10.5, 3)), "image_size"),
        (dict(focal_length=0.1, principal_point=(0, np.inf)), "principal_point"),
    ],
)
def test_bad_camera_values_are_named(kwargs, match):
    with pytest.raises(InputError, match=match):
        Camera(**kwargs)


def test_pixel_conversion_without_grid_says_what_to_add():
    with pytest.raises(InputError, match="pixel_pitch and image_size"):
        Camera(0.1).photo_from_pixel([0, 0])


@pytest.mark.parametrize("position,rotation,match", [
    ([0, 0], np.eye(3), "position"),
    ([0, 0, np.nan], np.eye(3), "position"),
    ([0, 0, 0], np.eye(3) * 2, "proper rotation"),
])
def test_bad_poses_are_named(position, rotation, match):
    with pytest.raises(InputError, match=match):
        Pose(position, rotation)
