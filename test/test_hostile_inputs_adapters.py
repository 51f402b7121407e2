"""Hostile message bytes at the adapters (issue 12): each attack first, then what must happen.

Compressed images whose header claims a huge size are refused from the header before
OpenCV allocates anything; event packets with a legal uint64 ``time_base`` past int64,
point clouds with NaN / infinite / negative fields, and random corruption of every event
message type end in :class:`MessageAdapterError` or in dropped, counted events, never in
another exception or a numpy warning. Every hostile input is built here byte by byte
(struct, zlib), so the expected values do not come from the code under test.
"""

from __future__ import annotations

import random
import struct
import warnings
import zlib
from collections.abc import Callable

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores
from sensor_msgs.msg import CompressedImage

from fe_fusion_vpr_ros.bag import make_typestore
from msg_adapters import (
    EventStreamDecoder,
    MessageAdapterError,
    compressed_image_to_array,
    encode_dvs_event_array_cdr,
    encode_dvs_event_array_ros1,
    encode_event_packet_cdr,
    encode_event_pointcloud_cdr,
    encode_evt3,
    make_events,
    message_to_gray,
)
from msg_adapters.events import encode_libcaer, encode_mono
from msg_adapters.events.decoder import SUPPORTED_MESSAGE_TYPES
from msg_adapters.image import MAX_IMAGE_PIXELS, compressed_image_size

PACKET = 'event_camera_msgs/msg/EventPacket'
CLOUD = 'sensor_msgs/msg/PointCloud2'
STAMP = 1_700_000_000_000_000_000
INT64_MAX = 2**63 - 1


# ------------------------------------------------------------------ hand-built images
def _segment(marker: int, payload: bytes) -> bytes:
    """One JPEG marker segment: FF, marker code, big-endian length (counting itself), payload."""
    return b'\xff' + bytes([marker]) + struct.pack('>H', len(payload) + 2) + payload


def _jpeg(width: int, height: int, *, size: int | None = None, before_frame: bytes = b'') -> bytes:
    """A complete baseline gray JPEG of ``width`` x ``height`` whose blocks are all mid-gray.

    SOI, a quantization table, the SOF0 frame header with the dimensions, one-code Huffman
    tables (DC difference 0, AC end-of-block), SOS, zero entropy bits, EOI; a COM segment
    pads it to ``size`` bytes. ``before_frame`` goes between SOI and the frame header.
    """
    quantization = _segment(0xDB, b'\x00' + b'\x01' * 64)
    frame = _segment(0xC0, struct.pack('>BHHB', 8, height, width, 1) + b'\x01\x11\x00')
    one_code = bytes([1] + [0] * 15) + b'\x00'  # one code of length 1, for symbol 0
    huffman = _segment(0xC4, b'\x00' + one_code) + _segment(0xC4, b'\x10' + one_code)
    scan = _segment(0xDA, b'\x01\x01\x00\x00\x3f\x00')
    body = quantization + frame + huffman + scan + b'\x00' * 4
    jpeg = b'\xff\xd8' + before_frame + body + b'\xff\xd9'
    if size is not None:
        jpeg = jpeg[:2] + _segment(0xFE, b'x' * (size - len(jpeg) - 4)) + jpeg[2:]
        assert len(jpeg) == size
    return jpeg


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack('>I', len(body)) + kind + body + struct.pack('>I', zlib.crc32(kind + body))


def _png(width: int, height: int, *, rows: int | None = None) -> bytes:
    """An 8-bit gray PNG of zeros; ``rows`` < height writes only that many rows of pixel data."""
    compressor = zlib.compressobj(9)
    row = b'\x00' * (width + 1)  # filter type 0, then the pixels
    pixels = b''.join(compressor.compress(row) for _ in range(height if rows is None else rows))
    header = struct.pack('>IIBBBBB', width, height, 8, 0, 0, 0, 0)
    return (b'\x89PNG\r\n\x1a\n' + _png_chunk(b'IHDR', header)
            + _png_chunk(b'IDAT', pixels + compressor.flush()) + _png_chunk(b'IEND', b''))


def _message(data: bytes, fmt: str = 'jpeg') -> CompressedImage:
    return CompressedImage(format=fmt, data=data)


@pytest.fixture
def imdecode_calls(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Sizes of the buffers OpenCV is asked to decode (the real decoder still runs)."""
    calls: list[int] = []
    real = cv2.imdecode

    def spy(buffer: np.ndarray, flags: int) -> np.ndarray | None:
        calls.append(buffer.size)
        return real(buffer, flags)

    monkeypatch.setattr(cv2, 'imdecode', spy)
    return calls


# ------------------------------------------------------------------ compressed images
def test_335_byte_jpeg_claiming_65000_squared_is_refused_before_decoding(imdecode_calls: list[int]) -> None:
    bomb = _jpeg(65000, 65000, size=335)
    # The attack: OpenCV itself raises cv2.error on these 335 bytes (it ended the node).
    with pytest.raises(cv2.error):
        cv2.imdecode(np.frombuffer(bomb, np.uint8), cv2.IMREAD_UNCHANGED)
    imdecode_calls.clear()
    assert compressed_image_size(bomb) == ('jpeg', 65000, 65000)
    with pytest.raises(MessageAdapterError, match=r'CompressedImage\.data: the jpeg header claims '
                                                  r'65000x65000 = 4225000000 pixels; expected at most '
                                                  rf'max_pixels = {MAX_IMAGE_PIXELS}'):
        compressed_image_to_array(_message(bomb))
    with pytest.raises(MessageAdapterError, match='65000x65000'):
        message_to_gray(_message(bomb))
    assert imdecode_calls == []  # refused from the header: OpenCV never saw the data


def test_12000_squared_jpeg_is_refused_by_default_and_decodes_when_allowed(imdecode_calls: list[int]) -> None:
    claim = _jpeg(12000, 12000, size=335)  # decoded, this took 2.7 GB of RSS in the node
    with pytest.raises(MessageAdapterError, match='12000x12000 = 144000000 pixels'):
        message_to_gray(_message(claim))
    assert imdecode_calls == []
    small = _jpeg(16, 8)
    gray = message_to_gray(_message(small), max_pixels=16 * 8)  # exactly at the limit: decoded
    np.testing.assert_allclose(gray, np.full((8, 16), 128 / 255, np.float32))
    with pytest.raises(MessageAdapterError, match='16x8 = 128 pixels; expected at most max_pixels = 127'):
        message_to_gray(_message(small), max_pixels=127)


def test_png_decompression_bomb_header_is_refused_before_decoding(imdecode_calls: list[int]) -> None:
    bomb = _png(30000, 30000, rows=4)  # IHDR claims 900 MB of pixels; 4 rows of data follow
    assert len(bomb) < 1000
    assert compressed_image_size(bomb) == ('png', 30000, 30000)
    with pytest.raises(MessageAdapterError, match=r'the png header claims 30000x30000 = 900000000 pixels'):
        compressed_image_to_array(_message(bomb, 'png'))
    assert imdecode_calls == []


def test_real_png_bomb_expands_a_thousandfold_and_is_refused(imdecode_calls: list[int]) -> None:
    bomb = _png(5000, 5000)  # a complete PNG: 24 kB that decode to 25 MB
    assert len(bomb) < 30_000
    decoded = compressed_image_to_array(_message(bomb, 'png'), max_pixels=25_000_000)  # the attack, allowed
    assert decoded.shape == (5000, 5000) and decoded.nbytes > 800 * len(bomb) and not decoded.any()
    imdecode_calls.clear()
    with pytest.raises(MessageAdapterError, match='5000x5000 = 25000000 pixels'):
        compressed_image_to_array(_message(bomb, 'png'))
    assert imdecode_calls == []


@pytest.mark.parametrize(('cut', 'text'), [
    (7, 'does not decode: it starts with'),      # inside the signature
    (20, 'ends at byte 20, before the IHDR chunk does'),
    (32, 'ends at byte 32, before the IHDR chunk does'),  # the IHDR CRC is cut
    (60, r"does not decode as 'png'"),          # inside IDAT: libpng stops, OpenCV returns None
])
def test_truncated_png_is_an_adapter_error(cut: int, text: str) -> None:
    png = _png(64, 48)
    assert len(png) > 60
    with pytest.raises(MessageAdapterError, match=text):
        compressed_image_to_array(_message(png[:cut], 'png'))


def test_png_header_damage_is_named() -> None:
    png = bytearray(_png(64, 48))
    png[20] ^= 0x01  # height 48 -> 304 without a new CRC
    with pytest.raises(MessageAdapterError, match='IHDR chunk fails its CRC check'):
        compressed_image_to_array(_message(bytes(png), 'png'))
    zero_width = _png(64, 48).replace(struct.pack('>II', 64, 48), struct.pack('>II', 0, 48))
    zero_width = zero_width[:29] + struct.pack('>I', zlib.crc32(zero_width[12:29])) + zero_width[33:]
    with pytest.raises(MessageAdapterError, match='IHDR claims 0x48'):
        compressed_image_to_array(_message(zero_width, 'png'))


def test_jpeg_header_walk_skips_segments_and_names_damage() -> None:
    # An EXIF thumbnail inside APP1 has its own frame header: it is skipped with its segment.
    thumbnail = b'\xff\xd8' + _segment(0xC0, struct.pack('>BHHB', 8, 65000, 65000, 1) + b'\x01\x11\x00')
    with_exif = _jpeg(16, 8, before_frame=_segment(0xE1, b'Exif\x00\x00' + thumbnail) + b'\xff\xff')
    assert compressed_image_size(with_exif) == ('jpeg', 16, 8)  # fill bytes before DQT are skipped too
    assert compressed_image_to_array(_message(with_exif)).shape == (8, 16)
    no_frame = b'\xff\xd8' + _segment(0xDA, b'\x01\x01\x00\x00\x3f\x00') + b'\xff\xd9'
    with pytest.raises(MessageAdapterError, match='marker FFDA at byte 2 comes before any frame header'):
        compressed_image_to_array(_message(no_frame))
    with pytest.raises(MessageAdapterError, match='segment length 1'):
        compressed_image_to_array(_message(b'\xff\xd8\xff\xe0\x00\x01'))
    with pytest.raises(MessageAdapterError, match=r'frame header \(FFC0\) at byte 2 is truncated'):
        compressed_image_to_array(_message(_jpeg(16, 8)[:2] + b'\xff\xc0\x00\x11\x08\x00'))
    with pytest.raises(MessageAdapterError, match='the frame header claims 16x0'):
        compressed_image_size(_jpeg(16, 0))  # height 0 (DNL) is refused like libjpeg does
    with pytest.raises(MessageAdapterError, match='ends before a frame header'):
        compressed_image_size(_jpeg(16, 8)[:40])


def test_data_that_is_neither_jpeg_nor_png_is_not_handed_to_opencv(imdecode_calls: list[int]) -> None:
    ok, bmp = cv2.imencode('.bmp', np.zeros((4, 4), np.uint8))  # OpenCV would decode it whatever the format
    assert ok
    signatures = r'expected the JPEG \(ffd8ff\) or PNG \(89504e470d0a1a0a\) signature'
    with pytest.raises(MessageAdapterError, match=signatures):
        compressed_image_to_array(_message(bmp.tobytes(), 'jpeg'))
    assert imdecode_calls == []


@pytest.mark.parametrize('error', [cv2.error('decoder assertion'), OverflowError('int too large'),
                                   MemoryError()])
def test_decoder_errors_become_adapter_errors(monkeypatch: pytest.MonkeyPatch, error: BaseException) -> None:
    def failing(buffer: np.ndarray, flags: int) -> None:
        raise error

    monkeypatch.setattr(cv2, 'imdecode', failing)
    expected = r'CompressedImage\.data \(\d+ bytes, jpeg 16x8\) does not decode'
    with pytest.raises(MessageAdapterError, match=expected) as info:
        message_to_gray(_message(_jpeg(16, 8)))
    assert info.value.__cause__ is error


@pytest.mark.parametrize('limit', [0, -5, True, 2.5, None])
def test_max_pixels_must_be_a_positive_integer(limit: object) -> None:
    with pytest.raises(MessageAdapterError, match='max_pixels: expected a positive integer'):
        compressed_image_to_array(_message(_jpeg(16, 8)), max_pixels=limit)  # type: ignore[arg-type]


@pytest.mark.parametrize('codec', ['.jpg', '.png'])
def test_normal_images_still_decode(codec: str) -> None:
    image = np.zeros((260, 346, 3), np.uint8)
    image[40:200, 50:300] = (30, 140, 220)
    ok, encoded = cv2.imencode(codec, image)
    assert ok
    assert compressed_image_size(encoded.tobytes()) == (codec.strip('.').replace('jpg', 'jpeg'), 346, 260)
    decoded = compressed_image_to_array(_message(encoded.tobytes(), codec.strip('.')))
    assert decoded.shape == image.shape
    assert np.abs(decoded.astype(int) - image).mean() < 3
    assert message_to_gray(_message(encoded.tobytes(), codec.strip('.'))).shape == (260, 346)


@pytest.mark.parametrize('codec', ['.jpg', '.png'])
def test_corrupted_images_only_ever_raise_adapter_errors(codec: str) -> None:
    ok, encoded = cv2.imencode(codec, np.random.default_rng(1).integers(0, 255, (24, 32), dtype=np.uint8))
    assert ok
    valid = encoded.tobytes()
    rng = random.Random(12)
    outcomes = {'decoded': 0, 'refused': 0}
    for _ in range(300):
        data = bytearray(valid[:rng.randrange(1, len(valid) + 1)])
        for _ in range(rng.randrange(0, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        try:
            assert isinstance(compressed_image_to_array(_message(bytes(data))), np.ndarray)
            outcomes['decoded'] += 1
        except MessageAdapterError:
            outcomes['refused'] += 1
    assert outcomes['refused'] > 0


# ------------------------------------------------------------------ event packets
def _events(count: int = 3, t0: int = 0) -> np.ndarray:
    return make_events(np.arange(count) * 1000 + t0, np.arange(count) + 1, np.arange(count) + 2, np.arange(count) % 2)


def _packet(payload: bytes, encoding: str, time_base: int) -> bytes:
    return encode_event_packet_cdr(payload, encoding=encoding, stamp_ns=STAMP, frame_id='cam', width=640,
                                   height=480, time_base=time_base)


def _libcaer_cmp_payload() -> bytes:
    # TIME_LOW 5 us, ADDR_X column 7, ADDR_Y row 9 with polarity ON: one event at 5 us.
    return np.array([0x1005, 0x2007, 0x3000 | 1 << 11 | 9], dtype='<u2').tobytes()


@pytest.mark.parametrize(('encoding', 'payload'), [
    ('mono', encode_mono(_events(), time_base=0)),
    ('trigger', np.array([1000 | 1 << 63], dtype='<u8').tobytes()),
    ('libcaer', encode_libcaer(_events(), time_base=0)),
    ('libcaer_cmp', _libcaer_cmp_payload()),
])
@pytest.mark.parametrize('time_base', [2**63, 2**64 - 1, INT64_MAX - 10])
def test_time_base_past_int64_is_an_adapter_error(encoding: str, payload: bytes, time_base: int) -> None:
    raw = _packet(payload, encoding, time_base)
    # The field is a legal uint64: the bytes carry it exactly (before the fix: OverflowError,
    # or for INT64_MAX - 10 times silently wrapped to -9.2e18).
    assert struct.pack('<Q', time_base) in raw
    decoder = EventStreamDecoder()
    with pytest.raises(MessageAdapterError, match=rf'{encoding} EventPacket\.time_base {time_base} ns'):
        decoder.decode_serialized(raw, PACKET)
    # The stream goes on: the next sane packet decodes, at its own time base.
    decoded = decoder.decode_serialized(_packet(payload, encoding, 10**9), PACKET)
    times = decoded.triggers['t'] if encoding == 'trigger' else decoded.events['t']
    assert times.size and times.min() >= 10**9


def test_time_base_up_to_the_int64_limit_is_exact() -> None:
    offsets = np.array([0, 7, 2**32 - 1])
    words = (offsets.astype(np.uint64) | np.uint64(3) << np.uint64(32)).astype('<u8').tobytes()
    base = INT64_MAX - (2**32 - 1)
    events = EventStreamDecoder().decode_serialized(_packet(words, 'mono', base), PACKET).events
    assert events['t'].tolist() == [base, base + 7, INT64_MAX]


def test_evt3_ignores_time_base_whatever_its_value() -> None:
    payload = encode_evt3(_events())
    events = EventStreamDecoder().decode_serialized(_packet(payload, 'evt3', 2**64 - 1), PACKET).events
    assert events['t'].tolist() == [0, 1000, 2000]


# EVT 3.0 words (top 4 bits the type): TIME_HIGH 8, TIME_LOW 6, ADDR_Y 0, ADDR_X 2, VECT_BASE_X 3, VECT_12 4.
_TIME_HIGH_0, _TIME_LOW, _ADDR_Y, _ADDR_X, _BASE_X_0, _VECT_12_ALL = 0x8000, 0x6000, 0x0000, 0x2000, 0x3000, 0x4FFF


def _evt3_packet(words: list[int], *, width: int, height: int) -> bytes:
    return encode_event_packet_cdr(np.array(words, dtype='<u2').tobytes(), encoding='evt3', stamp_ns=STAMP,
                                   frame_id='cam', width=width, height=height)


def test_evt3_vector_words_claiming_more_than_one_event_per_pixel_per_tick_are_refused_and_counted() -> None:
    """A 24 x 2 sensor emits at most 48 events in one microsecond: 48 pass, 60 are refused."""
    full_rows = [_TIME_HIGH_0, _TIME_LOW | 1, _ADDR_Y | 0, _BASE_X_0, _VECT_12_ALL, _VECT_12_ALL,
                 _ADDR_Y | 1, _BASE_X_0, _VECT_12_ALL, _VECT_12_ALL]
    decoder = EventStreamDecoder()
    events = decoder.decode_serialized(_evt3_packet(full_rows, width=24, height=2), PACKET).events
    assert events.size == 48 and set(events['t'].tolist()) == {1000}  # every pixel once, at 1 us
    with pytest.raises(MessageAdapterError, match=r'evt3 EventPacket\.events: 11 words claim 60 events at 1 '
                                                  r'distinct time\(s\); expected at most one event per pixel per '
                                                  r'microsecond, 48 pixels x 1 = 48; the packet is refused'):
        decoder.decode_serialized(_evt3_packet([*full_rows, _VECT_12_ALL], width=24, height=2), PACKET)
    assert decoder.stats.refused_events == 60 and decoder.stats.events == 48
    # The refused packet's time and row words still hold: an ADDR_X after TIME_LOW 2 us is at row 1.
    after = decoder.decode_serialized(_evt3_packet([_TIME_LOW | 2, _ADDR_X | 3], width=24, height=2), PACKET).events
    assert after[['t', 'x', 'y']].tolist() == [(2000, 3, 1)]


def test_evt3_packet_of_a_million_vector_words_is_refused_before_it_expands() -> None:
    """The probe's attack (2 MB of VECT_12 at one time): refused in a small multiple of its size.

    Expanded, it would be 12 million events of 13 bytes, about 80x the payload before the
    intermediate arrays (the probe measured 240x); the check reads the words only.
    """
    import tracemalloc

    words = [_TIME_HIGH_0, _TIME_LOW, _ADDR_Y, _BASE_X_0] + [_VECT_12_ALL] * 1_000_000
    raw = _evt3_packet(words, width=640, height=480)
    decoder = EventStreamDecoder()
    tracemalloc.start()
    try:
        with pytest.raises(MessageAdapterError, match=r'claim 12000000 events at 1 distinct time\(s\).*307200 pixels'):
            decoder.decode_serialized(raw, PACKET)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 * len(raw), f'peak {peak / len(raw):.0f}x the message'
    assert decoder.stats.refused_events == 12_000_000


def test_libcaer_packet_of_wraps_that_overflow_int64_is_an_adapter_error() -> None:
    count = 4_300_001  # each record's timestamp below the last: one 2^31 us wrap per record
    records = np.zeros(count, dtype=[('data', '<u4'), ('ts', '<i4')])
    records['data'] = 1
    records['ts'] = np.arange(count - 1, -1, -1)
    # 4.3e6 wraps x 2.147e12 ns = 9.23e18 ns > int64: numpy would wrap the times silently.
    assert (count - 1) * 2**31 * 1000 > INT64_MAX
    with pytest.raises(MessageAdapterError, match='4300000 timestamp wraps in one packet overflow int64'):
        EventStreamDecoder().decode_serialized(_packet(records.tobytes(), 'libcaer', 0), PACKET)


# ------------------------------------------------------------------ point clouds
def _cloud(points: np.ndarray, layout: tuple[tuple[str, int, int], ...]) -> bytes:
    typestore = make_typestore()
    point_field = typestore.types['sensor_msgs/msg/PointField']
    header = typestore.types['std_msgs/msg/Header'](
        stamp=typestore.types['builtin_interfaces/msg/Time'](sec=STAMP // 10**9, nanosec=0), frame_id='c')
    cloud = typestore.types[CLOUD](
        header=header, height=1, width=points.size,
        fields=[point_field(name=name, offset=offset, datatype=kind, count=1) for name, offset, kind in layout],
        is_bigendian=False, point_step=points.itemsize, row_step=points.nbytes, data=points.view(np.uint8),
        is_dense=False)
    return bytes(typestore.serialize_cdr(cloud, CLOUD))


@pytest.mark.filterwarnings('error')  # a RuntimeWarning (invalid cast) fails the test
def test_pointcloud_non_finite_and_negative_fields_are_dropped_and_counted() -> None:
    nan, inf = float('nan'), float('inf')
    rows = [  # (x, y, t seconds after the stamp, p, kept)
        (3.0, 4.0, 0.5e-6, 1.0, True),
        (nan, 4.0, 0.0, 1.0, False),    # before the fix: an event at x = 0
        (3.0, inf, 0.0, 1.0, False),
        (-1.0, 4.0, 0.0, 1.0, False),
        (70000.0, 4.0, 0.0, 1.0, False),  # beyond uint16
        (5.0, 6.0, nan, 1.0, False),    # before the fix: t = -9.2e18 and a RuntimeWarning
        (5.0, 6.0, -inf, 0.0, False),
        (5.0, 6.0, 1e300, 0.0, False),  # finite, but no int64 nanosecond time
        (5.0, 6.0, 1.0, nan, False),
        (7.0, 8.0, 2e-3, 0.0, True),
    ]
    points = np.array([row[:4] for row in rows], dtype=[('x', '<f4'), ('y', '<f4'), ('t', '<f8'), ('p', '<f4')])
    raw = _cloud(points, (('x', 0, 7), ('y', 4, 7), ('t', 8, 8), ('p', 16, 7)))
    decoder = EventStreamDecoder(width=640, height=480)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        events = decoder.decode_serialized(raw, CLOUD).events
    assert events.tolist() == [(STAMP + 500, 3, 4, 1), (STAMP + 2_000_000, 7, 8, 0)]
    assert decoder.stats.invalid_events == 8
    assert decoder.stats.events == 2 and decoder.stats.out_of_bounds == 0


def test_pointcloud_integer_coordinates_out_of_uint16_are_dropped_not_fatal() -> None:
    points = np.zeros(4, dtype={'names': ['x', 'y', 't', 'p'], 'formats': ['<i4', '<i2', '<i4', 'i1'],
                                'offsets': [0, 4, 8, 12], 'itemsize': 16})
    points['x'], points['y'], points['t'], points['p'] = [1, -3, 70000, 2], [1, 1, 1, -2], [10, 20, 30, 40], 1
    raw = _cloud(points, (('x', 0, 5), ('y', 4, 3), ('t', 8, 5), ('p', 12, 1)))  # INT32, INT16, INT8
    decoder = EventStreamDecoder()
    events = decoder.decode_serialized(raw, CLOUD).events  # before the fix: the whole cloud raised
    assert events.tolist() == [(STAMP + 10, 1, 1, 1)]
    assert decoder.stats.invalid_events == 3


def test_pointcloud_message_objects_count_invalid_events_too() -> None:
    typestore = make_typestore()
    points = np.zeros(2, dtype=[('x', '<f4'), ('y', '<f4'), ('t', '<f8'), ('p', 'u1')])
    points['x'], points['y'], points['t'], points['p'] = [1, float('nan')], [2, 2], [0, 0], [1, 1]
    raw = _cloud(points, (('x', 0, 7), ('y', 4, 7), ('t', 8, 8), ('p', 16, 2)))
    decoder = EventStreamDecoder()
    assert decoder.decode(typestore.deserialize_cdr(raw, CLOUD)).events.tolist() == [(STAMP, 1, 2, 1)]
    assert decoder.stats.invalid_events == 1


# ------------------------------------------------------------------ any malformed bytes
def _valid_messages() -> list[tuple[str, str, bytes]]:
    events = _events(20, t0=STAMP)
    cdr_cloud = encode_event_pointcloud_cdr(events, stamp_ns=STAMP, frame_id='c')
    message = make_typestore().deserialize_cdr(cdr_cloud, CLOUD)
    ros1 = make_typestore(Stores.ROS1_NOETIC)
    header = ros1.types['std_msgs/msg/Header'](
        seq=0, stamp=ros1.types['builtin_interfaces/msg/Time'](sec=STAMP // 10**9, nanosec=0), frame_id='c')
    point_fields = [ros1.types['sensor_msgs/msg/PointField'](name=f.name, offset=f.offset, datatype=f.datatype,
                                                             count=f.count) for f in message.fields]
    ros1_cloud = bytes(ros1.serialize_ros1(ros1.types[CLOUD](
        header=header, height=message.height, width=message.width, fields=point_fields, is_bigendian=False,
        point_step=message.point_step, row_step=message.row_step, data=message.data, is_dense=True), CLOUD))
    relative = _events(20)
    return [
        (PACKET, 'cdr', _packet(encode_evt3(relative), 'evt3', 0)),
        (PACKET, 'cdr', _packet(encode_mono(relative, time_base=0), 'mono', STAMP)),
        (PACKET, 'cdr', _packet(encode_libcaer(relative, time_base=0), 'libcaer', STAMP)),
        (PACKET, 'cdr', _packet(_libcaer_cmp_payload() * 5, 'libcaer_cmp', STAMP)),
        ('dvs_msgs/msg/EventArray', 'cdr',
         encode_dvs_event_array_cdr(events, stamp_ns=STAMP, frame_id='c', width=64, height=48)),
        ('dvs_msgs/msg/EventArray', 'ros1',
         encode_dvs_event_array_ros1(events, stamp_ns=STAMP, frame_id='c', width=64, height=48)),
        (CLOUD, 'cdr', cdr_cloud),
        (CLOUD, 'ros1', ros1_cloud),
    ]


def _corruptions(valid: bytes, rng: random.Random) -> list[bytes]:
    found = []
    for _ in range(150):
        data = bytearray(valid[:rng.randrange(0, len(valid) + 1)] if rng.random() < 0.3 else valid)
        for _ in range(rng.randrange(1, 5)):
            if data:
                data[rng.randrange(len(data))] = rng.randrange(256)
        found.append(bytes(data))
    return found


@pytest.mark.filterwarnings('error')
def test_corrupted_event_messages_only_ever_raise_adapter_errors() -> None:
    rng = random.Random(5)
    refused = 0
    for msgtype, serialization, valid in _valid_messages():
        assert msgtype in SUPPORTED_MESSAGE_TYPES
        EventStreamDecoder().decode_serialized(valid, msgtype, serialization=serialization)
        for data in _corruptions(valid, rng):
            try:
                EventStreamDecoder().decode_serialized(data, msgtype, serialization=serialization)
            except MessageAdapterError:
                refused += 1
    assert refused > 100


@pytest.mark.parametrize(('data', 'cause'), [
    ([1, 2, 300], OverflowError),   # a uint8[] field holding a value past 255
    (object(), TypeError),          # not bytes at all
])
def test_library_errors_on_bad_buffers_become_adapter_errors(data: object, cause: type[BaseException]) -> None:
    with pytest.raises(MessageAdapterError, match=r'sensor_msgs/msg/PointCloud2 \(cdr\): malformed message') as info:
        EventStreamDecoder().decode_serialized(data, CLOUD)
    assert isinstance(info.value.__cause__, cause)


def test_guard_keeps_the_cause_of_errors_raised_inside_codecs(monkeypatch: pytest.MonkeyPatch) -> None:
    from msg_adapters.events import decoder as decoder_module

    def broken() -> Callable[..., object]:
        class Codec:
            def reset(self) -> None: ...

            def decode(self, payload: np.ndarray, *, time_base: int, sensor_pixels: int = 0) -> object:
                return struct.unpack('<I', payload[:2].tobytes())  # struct.error on 2 bytes

        return Codec()

    monkeypatch.setitem(decoder_module.PACKET_CODECS, 'mono', broken)
    with pytest.raises(MessageAdapterError, match=r'malformed message \(error: unpack requires') as info:
        EventStreamDecoder().decode_serialized(_packet(b'\x00' * 8, 'mono', 0), PACKET)
    assert isinstance(info.value.__cause__, struct.error)


def test_gaps_in_event_packet_seq_are_counted_as_lost_packets() -> None:
    """Issue 12: packets dropped on the way (a full queue, a lossy link) must not vanish uncounted."""
    from msg_adapters import EventStreamDecoder, encode_event_packet_cdr, make_events
    from msg_adapters.events import encode_mono

    decoder = EventStreamDecoder()
    events = make_events(t=[1_000, 2_000], x=[1, 2], y=[1, 2], p=[1, 0])
    for seq in (1, 2, 5, 6, 10, 3):  # 3, 4 and 7, 8, 9 lost; then a driver restart (seq steps back)
        payload = encode_mono(events, time_base=0)
        decoder.decode_serialized(encode_event_packet_cdr(payload, encoding='mono', stamp_ns=10**9 * seq, frame_id='',
                                                          width=640, height=480, seq=seq),
                                  'event_camera_msgs/msg/EventPacket')
    assert decoder.stats.lost_packets == 5
