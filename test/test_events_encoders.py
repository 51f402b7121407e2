"""Encoders produce exactly rosbags' bytes, go into real bags, and round-trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores

import msg_adapters
from fe_fusion_vpr_ros.bag import make_typestore
from msg_adapters import (
    EVENT_DTYPE,
    TRIGGER_DTYPE,
    MessageAdapterError,
    decode_dvs_event_array_cdr,
    decode_dvs_event_array_ros1,
    decode_event_packet,
    decode_event_pointcloud,
    encode_dvs_event_array_cdr,
    encode_dvs_event_array_ros1,
    encode_event_packet_cdr,
    encode_event_pointcloud_cdr,
    encode_evt3,
    make_events,
)
from msg_adapters.events import Evt3Decoder

STAMP = 1_700_000_000_123_456_789


def random_events(count: int, *, seed: int = 0, span_ns: int = 10**9, start: int = STAMP) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = start + np.sort(rng.integers(0, span_ns, count))
    return make_events(t, rng.integers(0, 640, count), rng.integers(0, 480, count), rng.integers(0, 2, count))


def test_event_dtype_layout() -> None:
    assert EVENT_DTYPE.names == ('t', 'x', 'y', 'p')
    assert [EVENT_DTYPE[name] for name in EVENT_DTYPE.names] == [
        np.dtype('int64'), np.dtype('uint16'), np.dtype('uint16'), np.dtype('uint8')]
    assert msg_adapters.EVENT_DTYPE is EVENT_DTYPE


@pytest.mark.parametrize('msgtype', ['dvs_msgs/msg/EventArray', 'prophesee_event_msgs/msg/EventArray'])
@pytest.mark.parametrize('count', [0, 1, 2, 33])
@pytest.mark.parametrize('frame_id', ['', 'c', 'cam', 'camera'])
def test_dvs_encoders_match_rosbags(msgtype: str, count: int, frame_id: str) -> None:
    events = random_events(count, seed=count)
    header = {'stamp_ns': STAMP, 'frame_id': frame_id, 'width': 640, 'height': 480}
    ros1 = make_typestore(Stores.ROS1_NOETIC)
    raw1 = encode_dvs_event_array_ros1(events, seq=7, **header)
    assert len(raw1) == 4 * 3 + 4 + len(frame_id) + 12 + 13 * count
    assert bytes(ros1.serialize_ros1(ros1.deserialize_ros1(raw1, msgtype), msgtype)) == raw1
    ros2 = make_typestore()
    raw2 = encode_dvs_event_array_cdr(events, **header)
    message = ros2.deserialize_cdr(raw2, msgtype)
    assert bytes(ros2.serialize_cdr(message, msgtype)) == raw2
    assert [event.x for event in message.events] == events['x'].tolist()
    for decoded in (decode_dvs_event_array_ros1(raw1), decode_dvs_event_array_cdr(raw2)):
        assert decoded.stamp_ns == STAMP and decoded.frame_id == frame_id
        assert (decoded.width, decoded.height) == (640, 480)
        np.testing.assert_array_equal(decoded.events, events)


def test_dvs_decoders_reject_truncated_and_padded_bytes() -> None:
    raw = encode_dvs_event_array_ros1(random_events(10), stamp_ns=STAMP, frame_id='cam', width=640, height=480)
    with pytest.raises(MessageAdapterError, match=r'truncated.*events'):
        decode_dvs_event_array_ros1(raw[:-1])
    with pytest.raises(MessageAdapterError, match='after the last event'):
        decode_dvs_event_array_ros1(raw + bytes(13))
    with pytest.raises(MessageAdapterError, match='encapsulation'):
        decode_dvs_event_array_cdr(b'\x07\x07' + raw)
    with pytest.raises(MessageAdapterError, match='unsigned 32-bit'):
        encode_dvs_event_array_ros1(random_events(3, start=-10**9), stamp_ns=0, frame_id='', width=1, height=1)


@pytest.mark.parametrize('encoding', ['evt3', 'mono', 'libcaer'])
@pytest.mark.parametrize('frame_id', ['', 'ab', 'cam', 'camera0'])
def test_event_packet_encoder_matches_rosbags(encoding: str, frame_id: str) -> None:
    typestore = make_typestore()
    payload = np.arange(11, dtype=np.uint8)
    raw = encode_event_packet_cdr(
        payload, encoding=encoding, stamp_ns=STAMP, frame_id=frame_id, width=1280, height=720, seq=3,
        time_base=2**40 + 5)
    for msgtype in ('event_camera_msgs/msg/EventPacket', 'event_array_msgs/msg/EventArray'):
        message = typestore.deserialize_cdr(raw, msgtype)
        assert bytes(typestore.serialize_cdr(message, msgtype)) == raw
        assert message.encoding == encoding and message.time_base == 2**40 + 5
    content = decode_event_packet(raw)
    assert (content.encoding, content.width, content.height, content.seq) == (encoding, 1280, 720, 3)
    assert content.payload.tobytes() == payload.tobytes()


def test_evt3_round_trip_across_wraps_and_packet_splits() -> None:
    # 40 s of events crosses the 2^24 us counter wrap twice; times decode relative to 0.
    events = random_events(5000, seed=3, span_ns=40 * 10**9, start=0)
    events['t'] -= events['t'] % 1000
    triggers = np.zeros(4, dtype=TRIGGER_DTYPE)
    triggers['t'] = [10**9, 17 * 10**9, 30 * 10**9, 39 * 10**9]
    triggers['edge'], triggers['id'] = [1, 0, 1, 0], [0, 1, 2, 3]
    payload = np.frombuffer(encode_evt3(events, triggers=triggers), dtype=np.uint8)
    decoded, decoded_triggers = Evt3Decoder().decode(payload)
    np.testing.assert_array_equal(decoded, events)
    np.testing.assert_array_equal(decoded_triggers, triggers)
    decoder = Evt3Decoder()
    cuts = np.sort(np.random.default_rng(0).choice(np.arange(2, payload.size, 2), 40, replace=False))
    parts = [decoder.decode(chunk) for chunk in np.split(payload, cuts)]
    np.testing.assert_array_equal(np.concatenate([part[0] for part in parts]), events)
    assert decoder.unknown_words == 0


def test_evt3_encoder_rejects_bad_events() -> None:
    events = random_events(3, start=0)
    with pytest.raises(MessageAdapterError, match='non-decreasing'):
        encode_evt3(events[::-1])
    events['x'][0] = 2048
    with pytest.raises(MessageAdapterError, match='11-bit'):
        encode_evt3(events)
    assert encode_evt3(np.zeros(0, dtype=EVENT_DTYPE)) == b''


@pytest.mark.parametrize('count', [0, 1, 9])
@pytest.mark.parametrize('frame_id', ['', 'xy', 'cam'])
def test_pointcloud_encoder_matches_rosbags(count: int, frame_id: str) -> None:
    typestore = make_typestore()
    events = random_events(count, seed=count)
    raw = encode_event_pointcloud_cdr(events, stamp_ns=STAMP, frame_id=frame_id)
    message = typestore.deserialize_cdr(raw, 'sensor_msgs/msg/PointCloud2')
    assert bytes(typestore.serialize_cdr(message, 'sensor_msgs/msg/PointCloud2')) == raw
    assert [field.name for field in message.fields] == ['x', 'y', 'p', 't']
    np.testing.assert_array_equal(decode_event_pointcloud(raw).events, events)


def test_encoded_messages_go_into_real_bags(tmp_path: Path) -> None:
    events = random_events(100)
    header = {'stamp_ns': STAMP, 'frame_id': 'cam', 'width': 640, 'height': 480}
    ros2 = make_typestore()
    with Ros2Writer(tmp_path / 'ros2', version=9) as writer:
        dvs = writer.add_connection('/dvs', 'dvs_msgs/msg/EventArray', typestore=ros2)
        packets = writer.add_connection('/events', 'event_camera_msgs/msg/EventPacket', typestore=ros2)
        writer.write(dvs, STAMP, encode_dvs_event_array_cdr(events, **header))
        evt3 = encode_evt3(events)
        writer.write(packets, STAMP, encode_event_packet_cdr(evt3, encoding='evt3', **header))
    ros1 = make_typestore(Stores.ROS1_NOETIC)
    with Ros1Writer(tmp_path / 'ros1.bag') as writer:
        connection = writer.add_connection('/dvs', 'dvs_msgs/msg/EventArray', typestore=ros1)
        writer.write(connection, STAMP, encode_dvs_event_array_ros1(events, **header))
    assert (tmp_path / 'ros1.bag').stat().st_size > 13 * 100
    assert any((tmp_path / 'ros2').iterdir())
