"""Geometric verification of retrieved places, ROS-free (OpenCV).

- :mod:`.features`: :class:`PlaceFeatures` (ORB keypoints and descriptors of a place's
  intensity frame and event image) and :func:`extract_features`, with the measured rule
  for a dark or low-contrast intensity frame (:func:`frame_quality`).
- :mod:`.geometry`: :func:`verify` (and :func:`verify_candidates` for a top-k list),
  ratio-test Hamming matching and a RANSAC essential matrix (with
  :class:`CameraIntrinsics`; relative rotation and translation direction) or a
  fundamental/homography fallback (inliers only), giving a :class:`Verification`;
  :func:`verify_matches` is the same fit on matched points (synthetic scenes).
- :mod:`.frames`: :class:`CameraMounting` (the ``camera_to_base`` extrinsics), relative poses
  from the query camera's optical frame to the robot's base frame.
- :mod:`.uncertainty`: :func:`edge_variances`, the measured variances of a verified pose in
  the base frame (method, modality, inliers).
- :mod:`.intrinsics`: :class:`CameraIntrinsics` from a ``sensor_msgs/CameraInfo``-like
  object or a simulated bag's manifest.
- :mod:`.packing`: :func:`pack_features`/:func:`unpack_features`, all places' features as
  flat arrays for one ``.npz`` per map version.

Typical use (one query keyframe, its top-k retrieved places)::

    query = extract_features(keyframe.gray, keyframe.event_frame.counts)
    results = verify_candidates(query, [place_features[i] for i in ids], intrinsics=intrinsics)
"""

from __future__ import annotations

from fe_fusion_vpr_ros.verification.errors import FeatureFormatError, IntrinsicsError, VerificationError
from fe_fusion_vpr_ros.verification.features import (
    EVENT_POLICIES,
    KEYPOINT_COLUMNS,
    FeatureConfig,
    FeatureSet,
    FrameQuality,
    PlaceFeatures,
    event_image,
    extract_features,
    frame_quality,
)
from fe_fusion_vpr_ros.verification.frames import OPTICAL_TO_BASE, UNIT_TOLERANCE, CameraMounting, base_yaw
from fe_fusion_vpr_ros.verification.geometry import (
    METHODS,
    MIN_INLIERS,
    Verification,
    quaternion_to_rotation,
    relative_yaw,
    rotation_to_quaternion,
    verify,
    verify_candidates,
    verify_matches,
)
from fe_fusion_vpr_ros.verification.intrinsics import DISTORTION_MODELS, CameraIntrinsics
from fe_fusion_vpr_ros.verification.packing import FEATURES_FORMAT_VERSION, pack_features, unpack_features
from fe_fusion_vpr_ros.verification.uncertainty import EDGE_SIGMAS_DEG, MAX_SHRINK, UNKNOWN_VARIANCE, edge_variances

__all__ = [
    'DISTORTION_MODELS',
    'EDGE_SIGMAS_DEG',
    'EVENT_POLICIES',
    'FEATURES_FORMAT_VERSION',
    'KEYPOINT_COLUMNS',
    'MAX_SHRINK',
    'METHODS',
    'MIN_INLIERS',
    'OPTICAL_TO_BASE',
    'UNIT_TOLERANCE',
    'UNKNOWN_VARIANCE',
    'CameraIntrinsics',
    'CameraMounting',
    'FeatureConfig',
    'FeatureFormatError',
    'FeatureSet',
    'FrameQuality',
    'IntrinsicsError',
    'PlaceFeatures',
    'Verification',
    'VerificationError',
    'base_yaw',
    'edge_variances',
    'event_image',
    'extract_features',
    'frame_quality',
    'pack_features',
    'quaternion_to_rotation',
    'relative_yaw',
    'rotation_to_quaternion',
    'unpack_features',
    'verify',
    'verify_candidates',
    'verify_matches',
]
