"""Matching: SIFT tie points, tracks across frames, epipolar rectification from known poses,
dense matching (StereoSGBM or More Global Matching, with left-right check and sub-pixel refinement).

Plain ndarrays in and out, keyword-only options; see ``docs/matching.md``.

Convention: pixels (col, row), row down, origin at the centre of the top-left pixel; poses
store S and R_object_from_camera with the camera looking along -Z, y up (converted to
OpenCV's y-down/+Z camera frame by ``diag(1, -1, -1)`` where OpenCV is called).
"""

from monostereo.match.dense import (
    DenseMatches,
    DenseMatchWarning,
    dense_match,
    dense_points,
    match_rectified_pair,
    sgbm_memory_bytes,
)
from monostereo.match.epipolar import (
    fundamental_from_poses,
    opencv_extrinsics,
    relative_pose_opencv,
    sampson_distance,
    undistort_pixels,
)
from monostereo.match.rectify import RectifiedPair, depth_range_of_points, rectify_pair, rectifying_rotation
from monostereo.match.tiepoints import (
    Features,
    TiePoints,
    detect_features,
    match_features,
    match_tie_points,
    normalize_to_uint8,
    stretch_limits,
)
from monostereo.match.tracks import Tracks, match_tracks

__all__ = [
    "TiePoints",
    "Features",
    "match_tie_points",
    "match_features",
    "detect_features",
    "normalize_to_uint8",
    "stretch_limits",
    "Tracks",
    "match_tracks",
    "fundamental_from_poses",
    "sampson_distance",
    "undistort_pixels",
    "opencv_extrinsics",
    "relative_pose_opencv",
    "RectifiedPair",
    "rectify_pair",
    "rectifying_rotation",
    "depth_range_of_points",
    "DenseMatches",
    "dense_match",
    "dense_points",
    "sgbm_memory_bytes",
    "DenseMatchWarning",
    "match_rectified_pair",
]
