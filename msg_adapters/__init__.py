"""ROS message objects <-> numpy, for rclpy and rosbags messages alike.

Depends on numpy and rosbags-image only (never on rclpy), so the same functions serve the
live node and the offline bag tools.
"""

from __future__ import annotations

from msg_adapters.candidates import (
    CANDIDATE_DTYPE,
    candidate_pointcloud_fields,
    candidate_record,
    decode_candidate_pointcloud,
    fill_candidate_pointcloud,
    fill_candidate_pose_array,
    fill_loop_closure_marker,
    fill_pose_with_covariance,
    make_candidates,
)
from msg_adapters.errors import FeFusionVprError, MessageAdapterError
from msg_adapters.events import (
    EVENT_DTYPE,
    TRIGGER_DTYPE,
    DecodedMessage,
    DecoderStats,
    EventStreamDecoder,
    SensorToRosTime,
    decode_dvs_event_array_cdr,
    decode_dvs_event_array_ros1,
    decode_event_packet,
    decode_event_pointcloud,
    encode_dvs_event_array_cdr,
    encode_dvs_event_array_ros1,
    encode_event_packet_cdr,
    encode_event_pointcloud_cdr,
    encode_evt3,
    event_pointcloud_fields,
    make_events,
)
from msg_adapters.image import (
    MAX_IMAGE_PIXELS,
    SUPPORTED_COMPRESSED_FORMATS,
    SUPPORTED_ENCODINGS,
    compressed_image_size,
    compressed_image_to_array,
    fill_image,
    image_fields,
    image_to_array,
    message_to_gray,
    to_gray_float,
)
from msg_adapters.positions import (
    POSITION_MESSAGE_TYPES,
    GeoFix,
    StampedPose,
    navsatfix_to_fix,
    pose_message_to_pose,
)
from msg_adapters.stamp import MAX_STAMP_NS, NS_PER_S, checked_stamp_ns, stamp_to_ns

__all__ = [
    'CANDIDATE_DTYPE',
    'DecodedMessage',
    'DecoderStats',
    'EVENT_DTYPE',
    'EventStreamDecoder',
    'FeFusionVprError',
    'GeoFix',
    'MAX_IMAGE_PIXELS',
    'MAX_STAMP_NS',
    'MessageAdapterError',
    'NS_PER_S',
    'POSITION_MESSAGE_TYPES',
    'SUPPORTED_COMPRESSED_FORMATS',
    'SUPPORTED_ENCODINGS',
    'SensorToRosTime',
    'StampedPose',
    'TRIGGER_DTYPE',
    'candidate_pointcloud_fields',
    'candidate_record',
    'checked_stamp_ns',
    'compressed_image_size',
    'compressed_image_to_array',
    'decode_candidate_pointcloud',
    'decode_dvs_event_array_cdr',
    'decode_dvs_event_array_ros1',
    'decode_event_packet',
    'decode_event_pointcloud',
    'encode_dvs_event_array_cdr',
    'encode_dvs_event_array_ros1',
    'encode_event_packet_cdr',
    'encode_event_pointcloud_cdr',
    'encode_evt3',
    'event_pointcloud_fields',
    'fill_candidate_pointcloud',
    'fill_candidate_pose_array',
    'fill_image',
    'fill_loop_closure_marker',
    'fill_pose_with_covariance',
    'image_fields',
    'image_to_array',
    'make_candidates',
    'make_events',
    'message_to_gray',
    'navsatfix_to_fix',
    'pose_message_to_pose',
    'stamp_to_ns',
    'to_gray_float',
]
