"""ROS message objects <-> numpy, for rclpy and rosbags messages alike.

Depends on numpy and rosbags-image only (never on rclpy), so the same functions serve the
live node and the offline bag tools.
"""

from __future__ import annotations

from msg_adapters.errors import MessageAdapterError
from msg_adapters.image import (
    SUPPORTED_COMPRESSED_FORMATS,
    SUPPORTED_ENCODINGS,
    compressed_image_to_array,
    fill_image,
    image_fields,
    image_to_array,
    message_to_gray,
    to_gray_float,
)

__all__ = [
    'SUPPORTED_COMPRESSED_FORMATS',
    'SUPPORTED_ENCODINGS',
    'MessageAdapterError',
    'compressed_image_to_array',
    'fill_image',
    'image_fields',
    'image_to_array',
    'message_to_gray',
    'to_gray_float',
]
