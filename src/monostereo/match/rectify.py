"""Epipolar rectification of two frames from their KNOWN poses (not estimated).

The two rectified cameras share one attitude ``R_object_from_rect`` (Fusiello, Trucco &
Verri 2000, "A compact algorithm for rectification of stereo pairs"): their x axis is along
the base S1 -> S2 (sign chosen so that it agrees with the cameras' own x axes, so the images
are not turned upside down), their viewing direction is the mean of the two optical axes
made perpendicular to the base. Rectified cameras are plain pinholes (no distortion, square
pixels, focal length in pixels the mean of the original fx and fy), so every scene point
projects onto the SAME row in both rectified images, and its disparity
``d = col1_rect - col2_rect`` is ``(cx1 - cx2) + f_px * s * B / depth_rect``.

The principal point of rectified image 2 is shifted by a whole number of pixels so that the
disparities of the expected depth range are centred on zero, and the common canvas is wide
enough to hold every column of BOTH frames (no pixel of image 2 is cropped; rows are the
rows the two frames share, the only ones that can match).

Each rectified camera is represented by the core's own :class:`~monostereo.geometry.camera.Camera`
and :class:`~monostereo.geometry.pose.Pose`, so one code path (the core's projection and
distortion model) maps pixels in both directions, and the image warp and the mapping of
matches back to the original images agree exactly.

Convention:
    * Rectified cameras use OUR convention (docs/conventions.md): camera x right, y up, looking along
      -Z; ``R_object_from_rect`` columns are the rectified x, y, z axes in object coordinates.
    * Pixels (col, row): row down, origin at the centre of the top-left pixel.
    * ``depth_range_m`` is ``(near, far)``: distances (m) in front of camera 1 along its
      optical axis (the core's :func:`~monostereo.geometry.pose.depth`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from monostereo.geometry.checks import check_camera, check_pose
from monostereo.errors import DataError, DegenerateGeometryError, InputError
from monostereo.geometry.camera import Camera
from monostereo.geometry.camera_kernels import distort_one
from monostereo.geometry.intersection import intersect
from monostereo.geometry.pose import Pose
from monostereo.geometry.rows import rows_dot

__all__ = ["RectifiedPair", "rectify_pair", "rectified_geometry", "rectified_window", "rectifying_rotation", "disparity_search_range", "depth_range_of_points",
           "depth_range_from_heights", "depth_range_from_tie_points"]

_INTERPOLATION = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC}


def _unit(v) -> np.ndarray:
    return v / np.linalg.norm(v)


def rectifying_rotation(pose1: Pose, pose2: Pose) -> tuple[np.ndarray, int]:
    """The common attitude ``R_object_from_rect`` of the rectified cameras, and the sign s.

    Parameters
    ----------
    pose1, pose2 : Pose
        Exterior orientations of the two frames.

    Returns
    -------
    R : (3, 3) ndarray
        ``R_object_from_rect``: columns = rectified x (``s`` times the unit base
        S1 -> S2), y, z (z = minus the mean viewing direction made perpendicular to x).
    s : int
        +1 when the base S1 -> S2 points along the cameras' +x (disparities positive),
        -1 otherwise (the rectified x axis is then S2 -> S1 and disparities are negative).

    Raises
    ------
    DegenerateGeometryError
        Coincident projection centres, or a base along the viewing direction.

    Convention: active rotation, our camera frame (x right, y up, looking along -Z).

    >>> R, s = rectifying_rotation(Pose.from_opk([0, 0, 1e3], 0, 0, 0), Pose.from_opk([50, 0, 1e3], 0, 0, 0))
    >>> np.round(R, 12).tolist(), s
    ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], 1)
    """
    base = pose2.position - pose1.position
    b = np.linalg.norm(base)
    if b <= 1e-12 * max(np.linalg.norm(pose1.position), 1.0):
        raise DegenerateGeometryError(
            f"the projection centres coincide (base = {b:.3g} m): no stereo from a pure rotation; "
            "give two frames taken from different positions"
        )
    x = base / b
    view = _unit(pose1.optical_axis + pose2.optical_axis)
    cam_x = pose1.rotation[:, 0] + pose2.rotation[:, 0]
    s = 1 if float(x @ cam_x) >= 0 else -1
    x = s * x
    z = -(view - (view @ x) * x)
    nz = np.linalg.norm(z)
    if nz < math.sin(math.radians(5.0)):
        raise DegenerateGeometryError(
            f"the base is within {math.degrees(math.asin(min(nz, 1.0))):.1f} deg of the viewing "
            "direction (forward motion): epipolar rectification is impossible; use tie points "
            "(match_tie_points) or frames with a sideways base"
        )
    z = z / nz
    y = np.cross(z, x)
    return np.column_stack([x, y, z]), s


def _rays_object(colrow, camera: Camera, pose: Pose) -> np.ndarray:
    """Unit object-frame directions of original pixels (distortion removed)."""
    return rows_dot(camera.ray_from_photo(camera.photo_from_pixel(colrow)), pose.rotation.T)


def _rect_pixels(dirs_object, rect_camera: Camera, rect_pose: Pose) -> np.ndarray:
    """Rectified pixels of object-frame directions; NaN behind the rectified camera."""
    p = rows_dot(dirs_object, rect_pose.rotation)
    behind = p[:, 2] >= 0
    p = np.where(behind[:, None], np.nan, p)
    return rect_camera.pixel_from_photo(rect_camera.photo_from_camera(p))


def depth_range_of_points(xyz, pose1: Pose, *, margin: float = 0.02) -> tuple[float, float]:
    """``(near, far)`` depth (m) in front of camera 1 of object points, widened by ``margin``.

    Give the corners of the expected terrain box (e.g. the lowest and highest heights at the
    corners of the area) to get the ``depth_range_m`` of :func:`rectify_pair`.

    Convention: depth along camera 1's optical axis (its -Z), metres.

    >>> depth_range_of_points([[0, 0, 0], [0, 0, 100.0]], Pose.from_opk([0, 0, 1e3], 0, 0, 0), margin=0)
    (900.0, 1000.0)
    """
    xyz = np.asarray(xyz, float).reshape(-1, 3)
    d = pose1.camera_from_object(xyz)[:, 2] * -1.0
    if np.any(d <= 0) or not np.all(np.isfinite(d)):
        raise InputError(f"points at depths {d.min():.6g}..{d.max():.6g} m: all must be in front of camera 1")
    span = d.max() - d.min()
    near = max(d.min() - margin * max(span, 0.01 * d.min()), 1e-3 * d.min())
    return float(near), float(d.max() + margin * max(span, 0.01 * d.min()))


def depth_range_from_tie_points(colrow1, colrow2, camera: Camera, poses, *, widen: float = 0.25) -> tuple[float, float]:
    """``(near, far)`` depth (m) in front of camera 1 of the terrain the tie points see.

    The tie points (pixels ``colrow1`` in frame 1, ``colrow2`` in frame 2) are intersected
    (optimal model); their depth range (:func:`depth_range_of_points`, with its margin) is
    widened by ``widen`` of its span on both sides: the tie points need not reach the highest
    and lowest terrain.

    Raises
    ------
    DataError
        Fewer than 8 tie points intersect cleanly (give a height range instead).

    Convention: depth along camera 1's optical axis (its -Z), metres; ``poses`` as for
    :func:`~monostereo.geometry.intersection.intersect`.
    """
    xy = np.stack([camera.photo_from_pixel(colrow1), camera.photo_from_pixel(colrow2)])
    res = intersect(xy, poses, camera, model="optimal")
    pts = res.xyz[res.ok]
    if len(pts) < 8:
        raise DataError(
            f"only {len(pts)} tie points intersect cleanly, too few to bound the terrain's depth: give "
            "options.height_range_m (product-frame z of the terrain, m)"
        )
    near, far = depth_range_of_points(pts, poses[0])
    pad = widen * (far - near)
    return max(near - pad, 1e-3), far + pad


def _frame_rays(camera: Camera, pose: Pose, n: int = 17) -> np.ndarray:
    """Unit object-frame directions (n*n, 3) of a regular n x n grid of the frame's pixels."""
    w, h = camera.image_size
    cols, rows = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    xy = camera.photo_from_pixel(np.stack([cols.ravel(), rows.ravel()], -1))
    return camera.ray_from_photo(xy) @ pose.rotation.T


def depth_range_from_heights(camera: Camera, pose1: Pose, pf, heights) -> tuple[float, float]:
    """``(near, far)`` depth (m, in front of camera 1) of the terrain between two heights.

    ``pf``: the :class:`~monostereo.planet.product_frame.ProductFrame` the heights are z of.
    The rays of a 17 x 17 grid of frame-1 pixels are cut with the surfaces of the lowest and
    highest height (spheres of radius R + h for a planet, planes z = h in the conventional
    frame); their depths, widened by 2 %, bound the terrain.

    Convention: product frame ``local = (object - origin) @ R_object_from_local``, z up.

    Raises
    ------
    DegenerateGeometryError
        Some rays miss the lowest surface (the camera sees beyond the limb) or the surfaces
        are behind the camera.
    """
    d = _frame_rays(camera, pose1)
    s = pose1.position
    pts = []
    for h in heights:
        if pf.sphere_radius is not None:
            rc = pf.sphere_radius + float(h)
            o = s - pf.sphere_centre
            b = d @ o
            disc = b * b - (o @ o - rc * rc)
            if np.any(disc < 0):
                raise DegenerateGeometryError(
                    f"frame 1 sees beyond the limb of the sphere at height {h:g} m: narrow options.height_range_m "
                    "or give options.depth_range_m"
                )
            t = -b - np.sqrt(disc)
        else:
            up = pf.R_object_from_local[:, 2]
            denom = d @ up
            t = (pf.origin @ up + float(h) - s @ up) / np.where(np.abs(denom) > 1e-12, denom, np.nan)
        if not np.all(np.isfinite(t)) or np.any(t <= 0):
            raise DegenerateGeometryError(
                f"the surface at height {h:g} m is not in front of camera 1 for every pixel: check "
                "options.height_range_m (product-frame z, m) or give options.depth_range_m"
            )
        pts.append(s + t[:, None] * d)
    return depth_range_of_points(np.concatenate(pts), pose1)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _original_one(col, row, M, par):  # pragma: no cover - compiled
    """The original pixel (col, row) of one rectified pixel; NaN behind the original camera."""
    fxp, fyp, cxp, cyp, fxo, fyo, cxo, cyo, k1, k2, k3, p1, p2 = par
    u = (col - cxp) / fxp
    v = (cyp - row) / fyp
    px = M[0, 0] * u + M[0, 1] * v - M[0, 2]
    py = M[1, 0] * u + M[1, 1] * v - M[1, 2]
    pz = M[2, 0] * u + M[2, 1] * v - M[2, 2]
    if not pz < 0:  # behind the original camera
        return np.nan, np.nan
    ud, vd = distort_one(px / -pz, py / -pz, k1, k2, k3, p1, p2)  # the camera model's kernel
    return ud * fxo + cxo, cyo - vd * fyo  # pixels: row = cy - v_d fy


@numba.njit(cache=True, error_model="numpy")
def _original_kernel(cols, rows, M, par, out_col, out_row):  # pragma: no cover - compiled
    """Original pixels of rectified pixels (see ``RectifiedPair._original_cols_rows``)."""
    for k in range(cols.shape[0]):
        out_col[k], out_row[k] = _original_one(cols[k], rows[k], M, par)


@numba.njit(cache=True, error_model="numpy")
def _warp_maps_kernel(col0, row0, width, height, M, par, map_col, map_row):  # pragma: no cover - compiled
    """The float32 ``cv2.remap`` maps of the rectified window of ``height`` x ``width`` pixels
    from rectified pixel ``(col0, row0)`` (``_original_one`` of every pixel, rounded to
    float32), with ``np.nan_to_num(nan=-1e6)``'s replacements (NaN -> -1e6, +-inf -> +-float32
    max) in the same pass: no (H, W) float64 grids, no second pass. A window's maps are the
    whole grid's maps cropped, bit for bit (the same pixel, the same arithmetic)."""
    big = np.float32(3.4028234663852886e38)
    for r in range(height):
        for c in range(width):
            a, b = _original_one(np.float64(col0 + c), np.float64(row0 + r), M, par)
            for out, v in ((map_col, np.float32(a)), (map_row, np.float32(b))):
                if np.isnan(v):
                    v = np.float32(-1e6)
                elif np.isinf(v):
                    v = big if v > 0 else -big
                out[r, c] = v


@dataclass(frozen=True)
class RectifiedPair:
    """Two frames resampled so that corresponding points share a row.

    Attributes
    ----------
    image1, image2 : (H_r, W_r) float32 ndarray
        Rectified images (0 outside the footprint of the original frame).
    mask1, mask2 : (H_r, W_r) bool ndarray
        True where the rectified pixel comes from inside the original frame (and its mask).
    camera1, camera2 : Camera
        Rectified pinhole cameras: same focal length and principal-point y, principal-point
        x differing by the disparity offset; no distortion; ``image_size = (W_r, H_r)``.
    pose1, pose2 : Pose
        Rectified poses: the original projection centres, the common attitude
        ``R_object_from_rect``.
    camera : Camera
        The original camera (with its distortion).
    original_pose1, original_pose2 : Pose
        The original poses.
    sign : int
        +1 if disparities grow positive with nearness, -1 if negative (see
        :func:`rectifying_rotation`).
    disparity_bounds : (float, float)
        Smallest and largest disparity (px) of the depth range over frame 1 (geometry only).
    min_disparity, num_disparities : int
        The StereoSGBM search range: ``[min_disparity, min_disparity + num_disparities)``,
        the bounds plus a margin, ``num_disparities`` a multiple of 16.
    depth_range_m : (float, float)
        The depth range it was derived from (m).

    Convention: rectified cameras in our convention (x right, y up, looking along -Z);
    disparity ``d = col1_rect - col2_rect`` (pixels) on the same row.
    """

    image1: np.ndarray
    image2: np.ndarray
    mask1: np.ndarray
    mask2: np.ndarray
    camera1: Camera
    camera2: Camera
    pose1: Pose
    pose2: Pose
    camera: Camera
    original_pose1: Pose
    original_pose2: Pose
    sign: int
    disparity_bounds: tuple[float, float]
    min_disparity: int
    num_disparities: int
    depth_range_m: tuple[float, float]

    @property
    def R_object_from_rect(self) -> np.ndarray:
        """The common rectified attitude (Convention: active, our camera frame)."""
        return self.pose1.rotation

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the rectified images (of the canvas, also for a geometry-only
        pair of :func:`rectified_geometry`)."""
        w, h = self.camera1.image_size
        return int(h), int(w)

    @property
    def disparity_offset_px(self) -> float:
        """``cx1 - cx2`` (px): the disparity of a point at infinity."""
        return float(self.camera1.camera_matrix_px()[0, 2] - self.camera2.camera_matrix_px()[0, 2])

    def _which(self, which):
        if which not in (1, 2):
            raise InputError(f"which = {which!r}: expected 1 or 2 (the frame)")
        if which == 1:
            return self.camera1, self.pose1, self.original_pose1
        return self.camera2, self.pose2, self.original_pose2

    def rectified_from_original(self, colrow, which: int) -> np.ndarray:
        """Rectified pixels (N, 2) of ORIGINAL (distorted) pixels of frame ``which``.

        Convention: pixel (col, row), row down; NaN where the ray is behind the rectified camera.
        """
        rcam, rpose, opose = self._which(which)
        cr = np.asarray(colrow, float).reshape(-1, 2)
        return _rect_pixels(_rays_object(cr, self.camera, opose), rcam, rpose)

    def original_from_rectified(self, colrow, which: int) -> np.ndarray:
        """ORIGINAL pixels (N, 2) of rectified pixels of frame ``which`` (distortion re-applied).

        Convention: pixel (col, row), row down; NaN where the ray is behind the original camera.
        """
        cr = np.asarray(colrow, float).reshape(-1, 2)
        if not np.all(np.isfinite(cr)):
            raise InputError("rectified pixel coordinates contain NaN or inf: drop them first")
        out = np.empty_like(cr)  # written in place by columns (no stack of two temporaries)
        M, par = self._kernel_parameters(which)
        _original_kernel(cr[:, 0], cr[:, 1], M, par, out[:, 0], out[:, 1])
        return out

    def _kernel_parameters(self, which: int) -> tuple[np.ndarray, np.ndarray]:
        """``(M, par)`` of :func:`_original_one` for frame ``which``."""
        rcam, rpose, opose = self._which(which)
        K = rcam.camera_matrix_px()  # ours: u = (col - cx) / f, v = (cy - row) / f
        M = np.ascontiguousarray(opose.rotation.T @ rpose.rotation)
        cam = self.camera
        dist = cam.distortion
        Ko = cam.camera_matrix_px()
        pitch = np.asarray(cam.pixel_pitch, float)
        par = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], cam.fx / pitch[0], cam.fy / pitch[1], Ko[0, 2], Ko[1, 2],
                        dist.k1, dist.k2, dist.k3, dist.p1, dist.p2], float)
        return M, par

    def _warp_maps(self, which: int, rows=None, cols=None) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.remap`` maps float32 of frame ``which``: the original pixel of every rectified
        pixel of the window ``rows`` x ``cols`` (``(start, stop)`` rectified pixels; default the
        whole canvas, (H_r, W_r)), -1e6 behind the original camera (as ``nan_to_num`` of
        :meth:`_original_cols_rows` with ``dtype=np.float32``, bit for bit)."""
        w, h = self.camera1.image_size
        r0, r1 = (0, h) if rows is None else (int(rows[0]), int(rows[1]))
        c0, c1 = (0, w) if cols is None else (int(cols[0]), int(cols[1]))
        M, par = self._kernel_parameters(which)
        mx, my = np.empty((r1 - r0, c1 - c0), np.float32), np.empty((r1 - r0, c1 - c0), np.float32)
        _warp_maps_kernel(c0, r0, c1 - c0, r1 - r0, M, par, mx, my)
        return mx, my

    def _original_cols_rows(self, cols, rows, which: int, *, dtype=float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`original_from_rectified` on separate col / row arrays (broadcast together, finite).

        Elementwise, in one numba loop without intermediates (the warp maps every rectified
        pixel): the rectified pixel's image vector ``m = (u, v, -1)`` (the rectified cameras
        are pinholes) is turned into camera ``which`` by ``M = R_orig^T R_rect``; the
        projection ``-p_xy / p_z`` does not need a unit ray; then the camera's distortion
        (:meth:`Distortion.apply`) and its pixel grid. The same numbers as the ray chain of
        :meth:`rectified_from_original` to rounding. ``dtype=np.float32`` returns the warp's
        maps directly (computed in float64). NaN behind the original camera.
        """
        cols, rows = np.broadcast_arrays(np.asarray(cols, float), np.asarray(rows, float))
        M, par = self._kernel_parameters(which)
        col = np.empty(cols.shape, dtype)
        row = np.empty(cols.shape, dtype)
        _original_kernel(np.ascontiguousarray(cols).reshape(-1), np.ascontiguousarray(rows).reshape(-1), M, par,
                         col.reshape(-1), row.reshape(-1))
        return col, row

    def disparity_from_depth(self, depth_rect_m) -> np.ndarray:
        """Disparity (px) of points at rectified depth (m): ``offset + s f_px B / depth``."""
        f_px = self.camera1.camera_matrix_px()[0, 0]
        base = np.linalg.norm(self.pose2.position - self.pose1.position)
        return self.disparity_offset_px + self.sign * f_px * base / np.asarray(depth_rect_m, float)


def _check_inputs(camera, pose1, pose2, depth_range_m):
    check_camera(camera)
    check_pose(pose1, "pose1")
    check_pose(pose2, "pose2")
    dr = np.asarray(depth_range_m, float)
    if dr.shape != (2,) or not np.all(np.isfinite(dr)) or not (0 < dr[0] < dr[1]):
        raise InputError(
            f"depth_range_m = {depth_range_m!r}: expected (near, far) in metres with 0 < near < far, "
            "the distances in front of camera 1 of the lowest/highest terrain (see depth_range_of_points)"
        )
    camera.camera_matrix_px()  # InputError if pixel_pitch / image_size are missing
    return float(dr[0]), float(dr[1])


def _boundary(size, n=64) -> np.ndarray:
    """Pixels along the outer edges (pixel borders) of a (width, height) frame."""
    w, h = size
    t = np.linspace(0, 1, n)
    xs, ys = -0.5 + t * w, -0.5 + t * h
    return np.concatenate(
        [
            np.column_stack([xs, np.full(n, -0.5)]),
            np.column_stack([xs, np.full(n, h - 0.5)]),
            np.column_stack([np.full(n, -0.5), ys]),
            np.column_stack([np.full(n, w - 0.5), ys]),
        ]
    )


def _grid(size, n=17) -> np.ndarray:
    w, h = size
    c, r = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    return np.column_stack([c.ravel(), r.ravel()])


#: The sub-pixel phase (px) at which every frame is read by the rectification (see
#: :func:`_aligned_centres`): 0, so that where the map is a translation the rectified frame
#: is the original, not a resampled copy. Measured with ``benchmarks/calibration.py --stages``
#: (15 scenes, with the cubic B-spline sub-pixel refinement of ``match.dense``): frames read
#: at the frames' own phase left the inertial 300 km scenes biased by +160 m (Mars, 0.54
#: NMAD) and +104 m (Earth, 0.38); read at 0 they are within 0.25 NMAD (+66 m, -2 m) and
#: 12 of 15 scenes meet every target (11 before); read at 0.5 (the cubic kernel's smoothest)
#: Mars 120 km came out +68 m (0.29 NMAD) and 10 of 15 met them.
READ_PHASE_PX = 0.0


def _phase(x: np.ndarray) -> float:
    """Circular mean (px, in [-0.5, 0.5)) of the offsets of ``x`` from the read phase."""
    return float(np.angle(np.mean(np.exp(2j * np.pi * (x - READ_PHASE_PX)))) / (2 * np.pi))


def _aligned_centres(camera: Camera, poses, rposes, rect_camera, cxs, width, n: int = 9):
    """Principal points (px) of the two rectified cameras that read both frames at one phase.

    The interpolation kernel's phase bias (a sub-pixel shift of the resampled texture that
    depends on where between original pixels a sample falls; Schreier, Braasch & Sutton 2000,
    Opt. Eng. 39(11)) cancels over an image where the phase sweeps all values, but not where
    the rectification is close to a translation (an inertial or nadir pair): then every pixel
    of a frame is read at nearly one phase, and the two frames' biases differ by a common
    disparity offset, i.e. a height bias of the whole DEM. A rectified camera's principal
    point is free (cx of each frame: the disparity offset absorbs it; cy: shared by both), so
    it is moved, by less than a pixel, until the original pixel of a whole rectified pixel
    sits on average (circular mean over an ``n x n`` grid of the frame) at
    :data:`READ_PHASE_PX` from a whole pixel: columns of both frames, rows of frame 1 (frame
    2's row phase is fixed by the geometry; a row offset does not bias the disparity).

    The phase is not the whole story: on a coherent velocity pair (Mars 120 km, resultant
    length 0.96) the alignment moved the DEM's bias from -11 to +38 m (0.17 NMAD, within the
    calibration target); the default is the calibration suite's (:data:`READ_PHASE_PX`).

    Returns
    -------
    cx1, cx2, cy : float
        The principal points (px) of rectified camera 1 and 2 (column) and of both (row).
    """
    cx = list(cxs)
    cy = None
    grid = _grid(camera.image_size, n)
    for _ in range(2):  # the map's slope is ~1: a second pass removes what the first left
        shifts = []
        for k in range(2):
            rcam = rect_camera(cx[k], width, cy)
            rect = np.round(_rect_pixels(_rays_object(grid, camera, poses[k]), rcam, rposes[k]))
            rect = rect[np.all(np.isfinite(rect), axis=1)]
            at = [_rect_pixels(_rays_object(rect + d, rcam, rposes[k]), camera, poses[k])
                  for d in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))]
            slope_col = float(np.median(at[1][:, 0] - at[0][:, 0]))
            slope_row = float(np.median(at[2][:, 1] - at[0][:, 1]))
            shifts.append((_phase(at[0][:, 0]) / slope_col, _phase(at[0][:, 1]) / slope_row))
        cy = rect_camera(cx[0], width, cy).camera_matrix_px()[1, 2] + shifts[0][1]
        cx = [cx[0] + shifts[0][0], cx[1] + shifts[1][0]]
    return cx[0], cx[1], cy


def _check_epipoles(camera: Camera, pose1: Pose, pose2: Pose):
    """Forward motion: the epipole inside a frame makes row-wise rectification impossible."""
    w, h = camera.image_size
    pinhole = camera.without_distortion()  # a distortion polynomial can fold far points back in
    for a, b, name in ((pose1, pose2, "1"), (pose2, pose1, "2")):
        p = a.camera_from_object(b.position[None])
        if p[0, 2] < 0:  # the other centre is in front of this camera
            e = pinhole.pixel_from_photo(pinhole.photo_from_camera(p))[0]
            if -0.5 <= e[0] <= w - 0.5 and -0.5 <= e[1] <= h - 0.5:
                raise DegenerateGeometryError(
                    f"the epipole lies inside frame {name} at pixel ({e[0]:.1f}, {e[1]:.1f}): the "
                    "camera moved along its viewing direction and the pair cannot be rectified; "
                    "use tie points (match_tie_points) or a pair with a sideways base"
                )


def disparity_search_range(
    *,
    camera: Camera,
    pose1: Pose,
    rect_camera1: Camera,
    rect_camera2: Camera,
    rect_pose1: Pose,
    rect_pose2: Pose,
    depth_range_m: tuple[float, float],
    margin_px: float = 2.0,
) -> tuple[float, float, int, int]:
    """Disparity bounds (px) of the depth range over frame 1, and the SGBM range.

    Rays of a 17 x 17 grid of frame-1 pixels are cut at the near and far depth (m, along
    camera 1's optical axis) and projected through both rectified cameras; for a fixed
    pixel the disparity is monotonic in depth, so the extremes are at the two depths.

    Returns
    -------
    (d_min, d_max, min_disparity, num_disparities)
        Geometric bounds (px) and the SGBM search range ``[min_disparity,
        min_disparity + num_disparities)`` widened by ``margin_px``, ``num_disparities`` a
        multiple of 16.

    Convention: disparity ``d = col1_rect - col2_rect``; depth along camera 1's -Z.
    """
    near, far = depth_range_m
    pix = _grid(camera.image_size)
    dirs = _rays_object(pix, camera, pose1)
    along = dirs @ pose1.optical_axis
    ds = []
    for depth in (near, far):
        xyz = pose1.position + dirs * (depth / along)[:, None]
        c1 = _rect_pixels(xyz - rect_pose1.position, rect_camera1, rect_pose1)
        c2 = _rect_pixels(xyz - rect_pose2.position, rect_camera2, rect_pose2)
        ds.append(c1[:, 0] - c2[:, 0])
    d = np.concatenate(ds)
    if not np.all(np.isfinite(d)):
        raise DataError(
            f"part of the depth range {near:g}..{far:g} m lies behind camera 2: give a depth range "
            "of the terrain actually seen by both frames"
        )
    d_min, d_max = float(d.min()), float(d.max())
    lo = math.floor(d_min - margin_px)
    num = 16 * math.ceil((math.ceil(d_max + margin_px) - lo + 1) / 16)
    return d_min, d_max, lo, num


def rectified_geometry(
    *,
    camera: Camera,
    pose1: Pose,
    pose2: Pose,
    depth_range_m: tuple[float, float],
    margin_px: float = 2.0,
    align_phase: bool = True,
    max_size_factor: float = 3.0,
) -> RectifiedPair:
    """The rectified cameras, canvas and disparity search range of two frames, without images.

    Everything of :func:`rectify_pair` that the geometry alone sets (the same numbers); its
    ``image1``, ``image2``, ``mask1``, ``mask2`` are None: a window of the rectified images is
    made from the original frames by :func:`rectified_window`, so that a pair of any size is
    rectified in pieces (the dense stage's tiles) and never held whole.

    Parameters are those of :func:`rectify_pair` (without the images and masks).

    Returns
    -------
    RectifiedPair
        Geometry only (``shape`` is the canvas).

    Raises
    ------
    DegenerateGeometryError, DataError
        As :func:`rectify_pair`.

    Convention: rectified cameras share ``R_object_from_rect`` (our y-up, -Z-looking
    camera frame); disparity ``d = col1_rect - col2_rect``.
    """
    near, far = _check_inputs(camera, pose1, pose2, depth_range_m)
    w, h = camera.image_size
    _check_epipoles(camera, pose1, pose2)
    R, sign = rectifying_rotation(pose1, pose2)

    K = camera.camera_matrix_px()
    f_px = 0.5 * (K[0, 0] + K[1, 1])
    pitch = camera.pitch_m  # the rectified camera's square pixels (any length: f and x0, y0 scale with it)
    # normalised coordinates (u, v) = (x / -z, y / -z) of the frame edges in the rectified frame
    uv = []
    for pose in (pose1, pose2):
        p = _rays_object(_boundary(camera.image_size), camera, pose) @ R
        if np.any(p[:, 2] >= -1e-9):
            raise DegenerateGeometryError(
                "part of a frame looks away from the common rectified direction (the two "
                "cameras diverge by more than 90 deg): such a pair cannot be rectified onto one plane"
            )
        uv.append(p[:, :2] / -p[:, 2:])
    u1min, u1max = uv[0][:, 0].min(), uv[0][:, 0].max()
    u2min, u2max = uv[1][:, 0].min(), uv[1][:, 0].max()
    vmin = max(uv[0][:, 1].min(), uv[1][:, 1].min())
    vmax = min(uv[0][:, 1].max(), uv[1][:, 1].max())
    if not vmax > vmin:
        raise DataError("the two frames share no rows after rectification: they do not overlap; give overlapping frames")
    # aligning the phase moves the grids by up to half a pixel: one more row and column keep every pixel
    slack = 1 if align_phase else 0
    height = int(math.ceil(f_px * (vmax - vmin))) + slack
    cy0 = -0.5 + f_px * vmax + 0.5 * slack

    def rect_camera(cx, width, cy_px=None):
        cy = cy_px if cy_px is not None else cy0
        x0 = (cx - (width - 1) / 2) * pitch
        y0 = ((height - 1) / 2 - cy) * pitch
        return Camera(f_px * pitch, principal_point=(x0, y0), pixel_pitch=pitch, image_size=(width, height))

    rpose1, rpose2 = Pose(pose1.position, R), Pose(pose2.position, R)
    # disparity without offset (independent of the common principal point), then shift camera 2's
    # principal point by a whole number of pixels to centre the range on 0
    probe_cam = rect_camera(-0.5 - f_px * u1min, int(math.ceil(f_px * (u1max - u1min))))
    d_lo, d_hi, _, _ = disparity_search_range(
        camera=camera, pose1=pose1, rect_camera1=probe_cam, rect_camera2=probe_cam, rect_pose1=rpose1,
        rect_pose2=rpose2, depth_range_m=(near, far), margin_px=margin_px,
    )
    shift = round(0.5 * (d_lo + d_hi))
    # the canvas holds every column of BOTH frames: col1 = cx1 + f u1, col2 = cx1 + shift + f u2
    # (cropping frame 2 to frame 1's columns loses the matches near the frame edge, issue 16)
    # only columns a match can reach: col1 - d for d in the (centred) search range
    reach = 0.5 * (d_hi - d_lo) + margin_px + 1.0
    left_edge = max(min(f_px * u1min, shift + f_px * u2min), f_px * u1min - reach)
    right_edge = min(max(f_px * u1max, shift + f_px * u2max), f_px * u1max + reach)
    width = int(math.ceil(right_edge - left_edge)) + slack
    if width > max_size_factor * w:  # an absurd depth range: keep frame 1's columns (dense_match refuses it)
        left_edge, right_edge = f_px * u1min, f_px * u1max
        width = int(math.ceil(right_edge - left_edge)) + slack
    if width > max_size_factor * w or height > max_size_factor * h:
        raise DegenerateGeometryError(
            f"the rectified images would be {width} x {height} px from {w} x {h} px frames (more "
            f"than max_size_factor = {max_size_factor} times larger): the frames are too oblique "
            "to the base; raise max_size_factor or use tie points"
        )
    cx1 = -0.5 - left_edge + 0.5 * slack
    cx2 = cx1 + shift
    cy = None
    if align_phase:
        cx1, cx2, cy = _aligned_centres(camera, (pose1, pose2), (rpose1, rpose2), rect_camera, (cx1, cx2), width)
    cam1 = rect_camera(cx1, width, cy)
    cam2 = rect_camera(cx2, width, cy)
    d_min, d_max, lo, num = disparity_search_range(
        camera=camera, pose1=pose1, rect_camera1=cam1, rect_camera2=cam2, rect_pose1=rpose1,
        rect_pose2=rpose2, depth_range_m=(near, far), margin_px=margin_px,
    )
    return RectifiedPair(image1=None, image2=None, mask1=None, mask2=None, camera1=cam1, camera2=cam2, pose1=rpose1,
                         pose2=rpose2, camera=camera, original_pose1=pose1, original_pose2=pose2, sign=sign,
                         disparity_bounds=(d_min, d_max), min_disparity=lo, num_disparities=num,
                         depth_range_m=(near, far))


def _window(name: str, value, size: int) -> tuple[int, int]:
    """``(start, stop)`` of a window of a canvas axis of ``size`` px (the whole axis for None)."""
    if value is None:
        return 0, int(size)
    try:
        a, b = (int(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: give (start, stop) rectified pixels") from None
    if not 0 <= a < b <= size:
        raise InputError(f"{name} = {value!r}: expected 0 <= start < stop <= {size} (the rectified canvas)")
    return a, b


#: Source pixels (px) beyond a window's extreme map coordinates that its interpolation may read:
#: bicubic reads 1 pixel left of the sample's whole pixel and 2 right, OpenCV rounds the sample
#: to 1/32 px first (which may move it up to the next whole pixel), and the mask's 3 x 3 erosion
#: reads one more; 4 on every side covers all of them.
_SOURCE_PAD_PX = 4


def rectified_window(pair: RectifiedPair, image, *, which: int, rows=None, cols=None, mask=None,
                     interpolation: str = "cubic") -> tuple[np.ndarray, np.ndarray]:
    """A window of rectified image ``which`` (1 or 2) of ``pair``, made from the original frame.

    The maps of the window only (:meth:`RectifiedPair._warp_maps`), and ``cv2.remap`` of the
    part of the frame they reach (their bounding box, :data:`_SOURCE_PAD_PX` wider): the same
    values and mask as the window of :func:`rectify_pair`'s whole images, bit for bit (the maps
    are the same numbers, moved by a whole number of source pixels, which a float32 map
    coordinate below 2^24 represents exactly, and every source pixel the interpolation reads is
    in the cut; ``tests/test_match_rectify_window.py``). Memory: about 30 B per window pixel
    while it runs, plus the cut of the frame.

    Parameters
    ----------
    pair : RectifiedPair
        The rectification (:func:`rectified_geometry`, or a pair with images).
    image : (rows, cols) array
        The ORIGINAL frame ``which`` (any numeric dtype; NaN/inf pixels are masked), of the
        camera's ``image_size``.
    which : {1, 2}, keyword-only
        The frame.
    rows, cols : (int, int), optional, keyword-only
        ``(start, stop)`` rectified pixels of the window (default the whole canvas).
    mask : bool array, optional, keyword-only
        True where the original pixels are usable (the frame's shape).
    interpolation : {"linear", "cubic", "nearest"}, keyword-only
        Resampling of the image (``cv2.remap``).

    Returns
    -------
    image : (rows, cols) float32 ndarray
        The rectified window (0 outside the footprint of the frame).
    mask : (rows, cols) bool ndarray
        True where the rectified pixel comes from inside the frame (and its mask).

    Convention: pixels (col, row), row down, origin at the centre of the top-left pixel, of
    the rectified canvas (``rows``, ``cols``) and of the original frame (the maps).
    """
    if interpolation not in _INTERPOLATION:
        raise InputError(f"interpolation = {interpolation!r}: expected one of {sorted(_INTERPOLATION)}")
    pair._which(which)
    name = f"image{which}"
    w, h = pair.camera.image_size
    a = np.asarray(image)
    if a.shape != (h, w):
        raise InputError(f"{name} has shape {a.shape}: the camera's image_size {pair.camera.image_size} means ({h}, {w})")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != a.shape:
            raise InputError(f"mask{which} has shape {mask.shape}: expected the image shape {a.shape}")
    H, W = pair.shape
    r0, r1 = _window("rows", rows, H)
    c0, c1 = _window("cols", cols, W)
    mx, my = pair._warp_maps(which, (r0, r1), (c0, c1))  # -1e6 behind the original camera
    # bicubic reads one more pixel on each side than bilinear
    pad = 1 if interpolation == "cubic" else 0
    inside = (mx >= pad) & (mx <= w - 1 - pad) & (my >= pad) & (my <= h - 1 - pad)
    # the part of the frame the window reads: the samples that touch the frame, padded
    e = _SOURCE_PAD_PX
    near = (mx >= -e) & (mx <= w - 1 + e) & (my >= -e) & (my <= h - 1 + e)
    if near.any():
        sx0 = max(int(math.floor(float(mx[near].min()))) - e, 0)
        sx1 = min(int(math.floor(float(mx[near].max()))) + e + 1, w)
        sy0 = max(int(math.floor(float(my[near].min()))) - e, 0)
        sy1 = min(int(math.floor(float(my[near].max()))) + e + 1, h)
    else:  # the window sees none of the frame
        sx0, sx1, sy0, sy1 = 0, min(w, 1), 0, min(h, 1)
    del near
    src = a[sy0:sy1, sx0:sx1].astype(np.float32)
    ok = np.isfinite(src)
    if mask is not None:
        ok &= mask[sy0:sy1, sx0:sx1].astype(bool)
    clean = np.where(ok, src, 0).astype(np.float32)
    del src
    if pad:
        ok = cv2.erode(ok.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)
    if sx0 or sy0:  # the maps in the cut's pixels: a whole-pixel shift, exact in float32
        mx -= np.float32(sx0)
        my -= np.float32(sy0)
    warped = cv2.remap(clean, mx, my, _INTERPOLATION[interpolation], borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    del clean
    # a rectified pixel is usable if no unusable original pixel takes part in its interpolation
    usable = cv2.remap(ok.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    del mx, my, ok
    m = inside & (usable > 0.999)
    del usable, inside
    return np.where(m, warped, 0).astype(np.float32), m


def rectify_pair(
    image1,
    image2,
    *,
    camera: Camera,
    pose1: Pose,
    pose2: Pose,
    depth_range_m: tuple[float, float],
    mask1=None,
    mask2=None,
    margin_px: float = 2.0,
    interpolation: str = "cubic",
    align_phase: bool = True,
    max_size_factor: float = 3.0,
) -> RectifiedPair:
    """Rectify two frames of one camera from their known poses.

    The geometry of :func:`rectified_geometry` and the whole canvas of both frames by
    :func:`rectified_window` (a pair too large to hold whole is rectified window by window
    with those two).

    Parameters
    ----------
    image1, image2 : (rows, cols) array
        The original (distorted) frames, any numeric dtype; NaN/inf pixels are masked.
    camera : Camera
        The camera (with ``pixel_pitch``, ``image_size`` and its distortion).
    pose1, pose2 : Pose
        Known exterior orientations.
    depth_range_m : (float, float)
        ``(near, far)`` distance (m) of the terrain in front of camera 1 along its axis.
        Sets the disparity search range (never a blind 0..N).
    mask1, mask2 : bool array, optional
        True where the original pixels are usable.
    margin_px : float
        Widening of the disparity range (px) on both sides.
    interpolation : {"linear", "cubic", "nearest"}
        Resampling of the images (``cv2.remap``).
    align_phase : bool
        Place the rectified grids so that both frames are read at the same sub-pixel phase
        (:data:`READ_PHASE_PX`; columns of each frame, rows of frame 1): see
        :func:`_aligned_centres`. Default True; False keeps the grids at the frames' edges.
    max_size_factor : float
        Refuse rectified images more than this many times wider/taller than the original.

    Returns
    -------
    RectifiedPair

    Raises
    ------
    DegenerateGeometryError
        No base, forward motion (epipole inside a frame), or an excessive rectified size.
    DataError
        The frames do not overlap in rows, or the depth range is behind camera 2.

    Convention: rectified cameras share ``R_object_from_rect`` (our y-up, -Z-looking
    camera frame); disparity ``d = col1_rect - col2_rect``.
    """
    _check_inputs(camera, pose1, pose2, depth_range_m)
    if interpolation not in _INTERPOLATION:
        raise InputError(f"interpolation = {interpolation!r}: expected one of {sorted(_INTERPOLATION)}")
    w, h = camera.image_size
    for name, img in (("image1", image1), ("image2", image2)):
        if np.shape(img) != (h, w):
            raise InputError(f"{name} has shape {np.shape(img)}: the camera's image_size {camera.image_size} means ({h}, {w})")
    for name, m in (("mask1", mask1), ("mask2", mask2)):
        if m is not None and np.shape(m) != (h, w):
            raise InputError(f"{name} has shape {np.shape(m)}: expected the image shape {(h, w)}")
    geom = rectified_geometry(camera=camera, pose1=pose1, pose2=pose2, depth_range_m=depth_range_m,
                              margin_px=margin_px, align_phase=align_phase, max_size_factor=max_size_factor)
    im1, m1 = rectified_window(geom, image1, which=1, mask=mask1, interpolation=interpolation)
    im2, m2 = rectified_window(geom, image2, which=2, mask=mask2, interpolation=interpolation)
    return dataclasses.replace(geom, image1=im1, image2=im2, mask1=m1, mask2=m2)
