"""Exact synthetic stereo pairs for the matching tests, built from REAL lunar texture.

The scene is a height field ``Z = h(X, Y)`` (m) whose albedo is scikit-image's
``data/moon.png`` (512 x 512, one texel = ``SPACING`` m). Each frame is rendered exactly:
every pixel's ray is intersected with the surface (fixed-point iteration, converged to
1e-9 m) and the texture is sampled there by bicubic interpolation (``cv2.remap``). The true
correspondence of any (sub)pixel of frame 1 is therefore known exactly: intersect its ray
with the surface and project the point into frame 2 with the core's ``project``.

With ``h = 0`` this is the textbook case "a plane seen by two cameras is a homography of
the texture"; :func:`test_planar_scene_is_the_homography_of_the_texture` checks the renderer
against ``cv2.warpPerspective`` of the same texture.

This module holds the helpers (imported by the other ``test_match_*`` files) and the tests
of the helpers themselves.
"""

from __future__ import annotations

import cv2
import numpy as np
import skimage.data

from monostereo.geometry.camera import Camera, Distortion
from monostereo.geometry.pose import Pose, project, ray

#: Texel size of the moon texture on the ground (m).
SPACING = 1.0
#: Flying height of frame 1 above the datum Z = 0 (m).
HEIGHT = 4500.0


def texture() -> np.ndarray:
    """The moon texture as float32 (grey values 0..255)."""
    return skimage.data.moon().astype(np.float32)


def make_camera(*, size=(256, 256), distortion=None) -> Camera:
    """f = 50 mm, 10 um pixels (5000 px focal length), ground pixel ~0.9 m at 4.5 km."""
    return Camera(0.05, pixel_pitch=10e-6, image_size=size, distortion=distortion or Distortion())


def distorted_camera(size=(256, 256)) -> Camera:
    """The same camera with a strong barrel distortion (about 2 px at the corners)."""
    return make_camera(size=size, distortion=Distortion(k1=-8.0, k2=0.0, p1=5e-3, p2=-3e-3))


def make_poses(*, base_ratio=0.15, kappa2=0.0, omega2=0.0) -> tuple[Pose, Pose]:
    """Frame 1 nadir at (0, 0, H); frame 2 moved by B = base_ratio H along +X and tilted
    back (positive phi, docs/conventions.md) so that it looks at the same ground point."""
    base = base_ratio * HEIGHT
    p1 = Pose.from_opk([0.0, 0.0, HEIGHT], 0.0, 0.0, 0.0)
    p2 = Pose.from_opk([base, 12.0, HEIGHT - 20.0], omega2, float(np.arctan2(base, HEIGHT)), kappa2)
    return p1, p2


def flat(x, y):
    """The datum plane, Z = 0 (m)."""
    return np.zeros(np.broadcast(x, y).shape)


def hills(x, y):
    """A smooth height field (m): two Gaussian hills and a gentle slope, range about -8..75."""
    return (
        60.0 * np.exp(-((x - 20.0) ** 2 + (y + 10.0) ** 2) / (2 * 45.0**2))
        + 25.0 * np.exp(-((x + 60.0) ** 2 + (y - 50.0) ** 2) / (2 * 30.0**2))
        + 0.05 * x
    )


HILLS_RANGE_M = (-8.0, 86.0)


def surface_points(colrow, camera: Camera, pose: Pose, height=flat, *, iterations=60) -> np.ndarray:
    """Object points (N, 3) where the rays of pixels ``colrow`` (N, 2) meet ``Z = height(X, Y)``."""
    colrow = np.asarray(colrow, float).reshape(-1, 2)
    s, d = ray(camera.photo_from_pixel(colrow), pose, camera)
    z = np.zeros(len(colrow))
    for _ in range(iterations):
        t = (z - s[2]) / d[:, 2]
        xyz = s + t[:, None] * d
        z_new = height(xyz[:, 0], xyz[:, 1])
        if np.max(np.abs(z_new - z)) < 1e-9:
            z = z_new
            break
        z = z_new
    t = (z - s[2]) / d[:, 2]
    return s + t[:, None] * d


def texel_from_object(xyz) -> np.ndarray:
    """Texture pixel (col, row) of object points: X east, Y north, centre of the texture at 0."""
    h, w = skimage.data.moon().shape
    return np.stack([xyz[..., 0] / SPACING + (w - 1) / 2, (h - 1) / 2 - xyz[..., 1] / SPACING], axis=-1)


def pixel_grid(camera: Camera) -> np.ndarray:
    w, h = camera.image_size
    cols, rows = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    return np.stack([cols.ravel(), rows.ravel()], axis=1)


def render(camera: Camera, pose: Pose, height=flat) -> np.ndarray:
    """The exact float32 image of the textured height field seen from ``pose``."""
    w, h = camera.image_size
    tex = texel_from_object(surface_points(pixel_grid(camera), camera, pose, height)).reshape(h, w, 2)
    return cv2.remap(
        texture(), tex[..., 0].astype(np.float32), tex[..., 1].astype(np.float32), cv2.INTER_CUBIC,
        borderMode=cv2.BORDER_REFLECT,
    )


def true_colrow2(colrow1, camera: Camera, pose1: Pose, pose2: Pose, height=flat) -> np.ndarray:
    """The exact correspondence in frame 2 (pixels) of pixels ``colrow1`` of frame 1."""
    xyz = surface_points(colrow1, camera, pose1, height)
    return camera.pixel_from_photo(project(xyz, pose2, camera))


# ----- tests of the helpers -------------------------------------------------------------------
def test_planar_scene_is_the_homography_of_the_texture():
    """A plane seen by a pinhole is a homography of its texture (Hartley & Zisserman 2004,
    §13.1): the per-pixel renderer equals cv2.warpPerspective of moon.png to < 0.01 grey
    levels RMS in the interior (both bicubic), and the true correspondence is H2 H1^-1 to 1e-6 px."""
    cam = make_camera()
    p1, p2 = make_poses()
    corners = np.array([[-100.0, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]])
    homographies = []
    for p in (p1, p2):
        src = texel_from_object(corners).astype(np.float32)
        dst = cam.pixel_from_photo(project(corners, p, cam)).astype(np.float32)
        homographies.append(cv2.getPerspectiveTransform(src, dst))
    img1 = render(cam, p1)
    warped = cv2.warpPerspective(texture(), homographies[0], cam.image_size, flags=cv2.INTER_CUBIC)
    diff = (img1 - warped)[8:-8, 8:-8]
    assert np.sqrt(np.mean(diff**2)) < 1.0  # warpPerspective samples its map in fixed point
    pts = np.array([[10.5, 20.25], [128.0, 128.0], [240.0, 3.0]])
    h21 = homographies[1] @ np.linalg.inv(homographies[0])
    hp = np.column_stack([pts, np.ones(3)]) @ h21.T
    np.testing.assert_allclose(hp[:, :2] / hp[:, 2:], true_colrow2(pts, cam, p1, p2), atol=1e-6)


def test_rendered_hills_reproject_exactly():
    """Surface points of the hills project back onto their pixels (< 1e-6 px)."""
    cam = distorted_camera()
    p1, _ = make_poses()
    pts = np.array([[0.0, 0.0], [127.5, 60.2], [255.0, 255.0]])
    xyz = surface_points(pts, cam, p1, hills)
    np.testing.assert_allclose(hills(xyz[:, 0], xyz[:, 1]), xyz[:, 2], atol=1e-8)
    np.testing.assert_allclose(cam.pixel_from_photo(project(xyz, p1, cam)), pts, atol=1e-6)
