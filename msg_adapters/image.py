"""``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` <-> numpy.

Encoding tables and colour conversion come from rosbags-image; this module adds what it
lacks for messages seen on robots: row padding (``step`` larger than a packed row),
validation of every size field with an error naming it, and conversion to the network's
grayscale float input. Works on rclpy and rosbags message objects alike (duck-typed: only
the field attributes are read).
"""

from __future__ import annotations

import array
import sys
from typing import Any

import numpy as np
from rosbags.image import ImageError
from rosbags.image.image import convert_color, to_cvtype

from msg_adapters.errors import MessageAdapterError

__all__ = [
    'SUPPORTED_COMPRESSED_FORMATS',
    'SUPPORTED_ENCODINGS',
    'compressed_image_to_array',
    'fill_image',
    'image_fields',
    'image_to_array',
    'message_to_gray',
    'to_gray_float',
]

#: Raw encodings accepted by :func:`image_to_array` (rosbags-image's table, without the
#: planar YUV 4:2:0 layouts whose buffers are not height x width).
SUPPORTED_ENCODINGS: tuple[str, ...] = (
    'mono8', 'mono16', 'rgb8', 'bgr8', 'rgba8', 'bgra8', 'rgb16', 'bgr16', 'rgba16', 'bgra16',
    'bayer_rggb8', 'bayer_bggr8', 'bayer_gbrg8', 'bayer_grbg8',
    'bayer_rggb16', 'bayer_bggr16', 'bayer_gbrg16', 'bayer_grbg16',
    'uyvy', 'yuv422', 'yuyv', 'yuv422_yuy2',
)

#: Substrings of ``CompressedImage.format`` that name a codec OpenCV decodes here.
SUPPORTED_COMPRESSED_FORMATS: tuple[str, ...] = ('jpeg', 'jpg', 'png')


def _pixel_layout(encoding: str) -> tuple[np.dtype, int]:
    """Return (element dtype, channels) of a raw encoding, or raise naming ``encoding``."""
    if encoding not in SUPPORTED_ENCODINGS:
        expected = ', '.join(SUPPORTED_ENCODINGS)
        msg = f'Image.encoding {encoding!r} is not supported; expected one of {expected}'
        raise MessageAdapterError(msg)
    _, _, typestr, channels = to_cvtype(encoding)
    return np.dtype(typestr), channels


def image_to_array(msg: Any) -> np.ndarray:
    """Convert a ``sensor_msgs/Image`` to an array in its own encoding.

    Returns shape (height, width) for one channel, else (height, width, channels), in
    native byte order, as a fresh contiguous array (the message buffer is not kept).
    Raises :class:`MessageAdapterError` naming the field that is inconsistent.
    """
    encoding = str(msg.encoding)
    dtype, channels = _pixel_layout(encoding)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        msg_text = f'Image.height and Image.width must be positive, got {height}x{width}'
        raise MessageAdapterError(msg_text)
    packed_row = width * channels * dtype.itemsize
    if step < packed_row:
        msg_text = (
            f'Image.step {step} is shorter than one packed row of {width} {encoding} pixels '
            f'({packed_row} bytes)'
        )
        raise MessageAdapterError(msg_text)
    data = np.frombuffer(msg.data, dtype=np.uint8)
    # The last row needs only its packed bytes: some drivers omit the final row padding.
    needed = step * (height - 1) + packed_row
    if data.size < needed:
        msg_text = (
            f'Image.data has {data.size} bytes, expected at least {needed} '
            f'(step {step} x height {height})'
        )
        raise MessageAdapterError(msg_text)
    wire_dtype = dtype.newbyteorder('>' if msg.is_bigendian else '<')
    shape = (height, width) if channels == 1 else (height, width, channels)
    strides = (step, channels * dtype.itemsize) + ((dtype.itemsize,) if channels > 1 else ())
    view = np.ndarray(shape, dtype=wire_dtype, buffer=data, strides=strides)
    native = view.astype(dtype.newbyteorder('='), copy=True)
    return native


def compressed_image_to_array(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/CompressedImage`` (jpeg or png) to an array.

    Colour images come back as bgr8 (OpenCV order), gray ones as (height, width), 16-bit
    png as uint16. Raises :class:`MessageAdapterError` for an unsupported ``format`` or
    ``data`` that does not decode.
    """
    import cv2  # imported here: only compressed streams need OpenCV at call time

    fmt = str(msg.format).lower()
    if not any(name in fmt for name in SUPPORTED_COMPRESSED_FORMATS):
        msg_text = (
            f'CompressedImage.format {msg.format!r} is not supported; expected a format naming '
            f'one of {", ".join(SUPPORTED_COMPRESSED_FORMATS)}'
        )
        raise MessageAdapterError(msg_text)
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size == 0:
        raise MessageAdapterError('CompressedImage.data is empty')
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        msg_text = f'CompressedImage.data ({data.size} bytes) does not decode as {msg.format!r}'
        raise MessageAdapterError(msg_text)
    return image


def _compressed_encoding(image: np.ndarray) -> str:
    """The raw encoding name that describes an OpenCV-decoded image."""
    depth = 16 if image.dtype == np.uint16 else 8
    channels = 1 if image.ndim == 2 else image.shape[2]
    name = {1: 'mono', 3: 'bgr', 4: 'bgra'}[channels]
    return f'{name}{depth}'


def to_gray_float(image: np.ndarray, encoding: str) -> np.ndarray:
    """Convert an array in ``encoding`` to float32 grayscale in [0, 1], shape (H, W)."""
    dtype, _ = _pixel_layout(encoding)
    gray_encoding = 'mono16' if dtype.itemsize == 2 else 'mono8'
    try:
        gray = convert_color(np.ascontiguousarray(image), encoding, gray_encoding)
    except ImageError as err:
        msg = f'cannot convert encoding {encoding!r} to grayscale: {err}'
        raise MessageAdapterError(msg) from err
    scale = 65535.0 if gray_encoding == 'mono16' else 255.0
    return np.asarray(gray, dtype=np.float32) / np.float32(scale)


def message_to_gray(msg: Any) -> np.ndarray:
    """Convert an Image or CompressedImage message to float32 grayscale in [0, 1]."""
    if hasattr(msg, 'format'):
        image = compressed_image_to_array(msg)
        return to_gray_float(image, _compressed_encoding(image))
    return to_gray_float(image_to_array(msg), str(msg.encoding))


def image_fields(image: np.ndarray, encoding: str) -> dict[str, Any]:
    """Return the ``sensor_msgs/Image`` fields (all but ``header``) for an array.

    ``data`` is a uint8 numpy array, as rosbags message constructors expect; rows are
    packed (``step`` = width x channels x bytes) in this machine's byte order.
    """
    dtype, channels = _pixel_layout(encoding)
    expected_ndim = 2 if channels == 1 else 3
    if image.ndim != expected_ndim or (channels > 1 and image.shape[2] != channels):
        msg = f'array of shape {image.shape} does not fit encoding {encoding!r} ({channels} channels)'
        raise MessageAdapterError(msg)
    packed = np.ascontiguousarray(image, dtype=dtype)
    height, width = packed.shape[:2]
    return {
        'height': height,
        'width': width,
        'encoding': encoding,
        'is_bigendian': int(sys.byteorder == 'big'),
        'step': width * channels * dtype.itemsize,
        'data': packed.reshape(-1).view(np.uint8),
    }


def fill_image(msg: Any, image: np.ndarray, encoding: str) -> Any:
    """Fill an existing Image message object (rclpy or rosbags) from an array; returns it.

    rclpy's ``uint8[]`` fields hold ``array.array('B')`` (assigning one skips rclpy's
    per-element type check), rosbags' hold numpy arrays: the type already there decides.
    """
    fields = image_fields(image, encoding)
    if isinstance(msg.data, (array.array, bytes, list)):
        fields['data'] = array.array('B', fields['data'].tobytes())
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg
