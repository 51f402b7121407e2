"""Image adapters on rclpy and rosbags message objects: every encoding, padding, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import CompressedImage as RclpyCompressedImage
from sensor_msgs.msg import Image as RclpyImage

from msg_adapters import (
    MessageAdapterError,
    compressed_image_to_array,
    fill_image,
    image_fields,
    image_to_array,
    message_to_gray,
    stamp_to_ns,
)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
BagImage = TYPESTORE.types['sensor_msgs/msg/Image']
BagCompressedImage = TYPESTORE.types['sensor_msgs/msg/CompressedImage']
BagHeader = TYPESTORE.types['std_msgs/msg/Header']
BagTime = TYPESTORE.types['builtin_interfaces/msg/Time']

CHANNELS = {'mono8': 1, 'mono16': 1, 'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4}


def _pattern(encoding: str, height: int = 7, width: int = 5) -> np.ndarray:
    rng = np.random.default_rng(hash(encoding) % 2**32)
    dtype = np.uint16 if encoding.endswith('16') else np.uint8
    shape = (height, width) if CHANNELS[encoding] == 1 else (height, width, CHANNELS[encoding])
    return rng.integers(0, np.iinfo(dtype).max, size=shape, dtype=dtype, endpoint=True)


def _bag_image(**fields) -> object:
    return BagImage(header=BagHeader(stamp=BagTime(sec=1, nanosec=2), frame_id='cam'), **fields)


def _padded(image: np.ndarray, encoding: str, pad: int, *, bigendian: bool = False) -> dict:
    """Image fields with ``pad`` junk bytes after each row, optionally big-endian."""
    fields = image_fields(image, encoding)
    rows = image.astype(image.dtype.newbyteorder('>' if bigendian else '<')).reshape(image.shape[0], -1)
    row_bytes = rows.view(np.uint8).reshape(image.shape[0], -1)
    junk = np.full((image.shape[0], pad), 0xAB, dtype=np.uint8)
    fields.update(step=row_bytes.shape[1] + pad, is_bigendian=int(bigendian),
                  data=np.ascontiguousarray(np.hstack([row_bytes, junk])).reshape(-1))
    return fields


@pytest.mark.parametrize('encoding', sorted(CHANNELS))
def test_every_encoding_round_trips_through_rosbags_messages(encoding: str) -> None:
    image = _pattern(encoding)
    msg = _bag_image(**image_fields(image, encoding))
    np.testing.assert_array_equal(image_to_array(msg), image)


@pytest.mark.parametrize('encoding', sorted(CHANNELS))
def test_every_encoding_round_trips_through_rclpy_messages(encoding: str) -> None:
    image = _pattern(encoding)
    msg = fill_image(RclpyImage(), image, encoding)
    assert msg.step == image.shape[1] * CHANNELS[encoding] * image.dtype.itemsize
    np.testing.assert_array_equal(image_to_array(msg), image)


@pytest.mark.parametrize('encoding', ['mono8', 'mono16', 'bgr8', 'rgba8'])
@pytest.mark.parametrize('bigendian', [False, True])
def test_padded_rows_and_byte_order(encoding: str, bigendian: bool) -> None:
    image = _pattern(encoding)
    msg = _bag_image(**_padded(image, encoding, pad=3, bigendian=bigendian))
    np.testing.assert_array_equal(image_to_array(msg), image)


def test_last_row_padding_may_be_omitted() -> None:
    image = _pattern('mono8')
    fields = _padded(image, 'mono8', pad=4)
    fields['data'] = fields['data'][:-4]
    np.testing.assert_array_equal(image_to_array(_bag_image(**fields)), image)


def test_gray_conversion_matches_opencv_luma() -> None:
    rgb = _pattern('rgb8')
    gray = message_to_gray(_bag_image(**image_fields(rgb, 'rgb8')))
    expected = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255
    assert gray.dtype == np.float32 and gray.shape == rgb.shape[:2]
    np.testing.assert_allclose(gray, expected, atol=1 / 255)
    rgb_as_bgr = message_to_gray(_bag_image(**image_fields(rgb[..., ::-1], 'bgr8')))
    np.testing.assert_allclose(rgb_as_bgr, gray, atol=1 / 255)


def test_mono16_gray_is_scaled_to_unit_range() -> None:
    image = np.array([[0, 65535], [32768, 1000]], dtype=np.uint16)
    gray = message_to_gray(_bag_image(**image_fields(image, 'mono16')))
    np.testing.assert_allclose(gray, image / 65535.0, atol=1e-6)


@pytest.mark.parametrize('codec', ['.jpg', '.png'])
def test_compressed_images_decode(codec: str) -> None:
    bgr = np.zeros((32, 48, 3), dtype=np.uint8)
    bgr[8:24, 12:36] = (40, 160, 250)
    ok, encoded = cv2.imencode(codec, bgr)
    assert ok
    fmt = 'bgr8; jpeg compressed bgr8' if codec == '.jpg' else 'png'
    bag_msg = BagCompressedImage(header=BagHeader(stamp=BagTime(sec=0, nanosec=0), frame_id=''),
                                 format=fmt, data=encoded.reshape(-1))
    rclpy_msg = RclpyCompressedImage(format=fmt, data=encoded.tobytes())
    # jpeg is lossy (chroma subsampling smears saturated edges): compare the mean error.
    tolerance = 6.0 if codec == '.jpg' else 0.0
    for msg in (bag_msg, rclpy_msg):
        decoded = compressed_image_to_array(msg)
        assert decoded.shape == bgr.shape
        assert np.abs(decoded.astype(int) - bgr).mean() <= tolerance
        assert message_to_gray(msg).shape == (32, 48)


def test_compressed_mono16_png_keeps_depth() -> None:
    depth = (np.arange(64, dtype=np.uint16).reshape(8, 8) * 1000)
    ok, encoded = cv2.imencode('.png', depth)
    assert ok
    msg = RclpyCompressedImage(format='png', data=encoded.tobytes())
    np.testing.assert_array_equal(compressed_image_to_array(msg), depth)
    np.testing.assert_allclose(message_to_gray(msg), depth / 65535.0, atol=1e-6)


@pytest.mark.parametrize(('change', 'field'), [
    ({'encoding': '32FC7x'}, 'Image.encoding'),
    ({'encoding': 'nv12'}, 'Image.encoding'),
    ({'height': 0}, 'Image.height'),
    ({'width': 0}, 'Image.width'),
    ({'step': 4}, 'Image.step'),
    ({'data': np.zeros(10, dtype=np.uint8)}, 'Image.data'),
])
def test_bad_raw_images_name_the_field(change: dict, field: str) -> None:
    fields = image_fields(_pattern('mono8'), 'mono8')
    fields.update(change)
    with pytest.raises(MessageAdapterError, match=field.replace('.', r'\.')):
        image_to_array(_bag_image(**fields))


def test_unknown_encoding_lists_the_supported_ones() -> None:
    fields = image_fields(_pattern('mono8'), 'mono8')
    fields['encoding'] = 'weird'
    with pytest.raises(MessageAdapterError, match=r"unknown Image.encoding 'weird'; expected one of .*mono16, mono8"):
        image_to_array(_bag_image(**fields))


@pytest.mark.parametrize(('fmt', 'data', 'text'), [
    ('tiff', b'\x00' * 8, 'CompressedImage.format'),
    ('jpeg', b'', 'CompressedImage.data is empty'),
    ('jpeg', b'not a jpeg at all', 'does not decode'),
])
def test_bad_compressed_images(fmt: str, data: bytes, text: str) -> None:
    with pytest.raises(MessageAdapterError, match=text):
        compressed_image_to_array(RclpyCompressedImage(format=fmt, data=data))


def test_array_that_does_not_fit_the_encoding_is_refused() -> None:
    with pytest.raises(MessageAdapterError, match="does not fit encoding 'rgb8'"):
        image_fields(np.zeros((4, 4), dtype=np.uint8), 'rgb8')


@pytest.mark.parametrize(('sec', 'nanosec'), [(-1, 0), (-2**31, 999_999_999), (5, 10**9), (5, 2**32 - 1)])
def test_an_image_stamp_before_the_epoch_or_with_a_second_of_nanoseconds_is_refused(sec: int, nanosec: int) -> None:
    """rclpy and rosbags stamps alike; the error names the field and the accepted range."""
    from builtin_interfaces.msg import Time as RclpyTime

    for stamp in (RclpyTime(sec=sec, nanosec=nanosec), BagTime(sec=sec, nanosec=nanosec)):
        with pytest.raises(MessageAdapterError, match=rf'/cam header.stamp: sec {sec}, nanosec {nanosec}; expected '
                                                      r'a time since the Unix epoch \(sec >= 0 and 0 <= nanosec < '):
            stamp_to_ns(stamp, '/cam header.stamp')
    assert stamp_to_ns(BagTime(sec=0, nanosec=999_999_999)) == 999_999_999  # the last valid nanosec
