"""EventStreamDecoder: every message form, codec edge cases, bad input, time policy."""

from __future__ import annotations

import array

import numpy as np
import pytest
from rosbags.typesys import Stores

from fe_fusion_vpr_ros.bag import make_typestore
from fe_fusion_vpr_ros.testing.evt3_reference import evt3_reference_decode, synthetic_evt3_words
from msg_adapters import (
    EVENT_DTYPE,
    EventStreamDecoder,
    MessageAdapterError,
    SensorToRosTime,
    encode_dvs_event_array_cdr,
    encode_dvs_event_array_ros1,
    encode_event_packet_cdr,
    encode_event_pointcloud_cdr,
    encode_evt3,
    make_events,
)
from msg_adapters.events import PACKET_CODECS, Evt3Decoder, encode_libcaer, encode_mono
from msg_adapters.events.libcaer import LIBCAER_ROLLOVER_NS

STAMP = 1_700_000_000_000_000_000
PACKET = 'event_camera_msgs/msg/EventPacket'


def events_at(times: list[int], xs: list[int], ys: list[int], ps: list[int]) -> np.ndarray:
    return make_events(np.array(times), np.array(xs), np.array(ys), np.array(ps))


def packet(payload: bytes, encoding: str, *, stamp_ns: int = STAMP, time_base: int = 0,
           width: int = 640, height: int = 480) -> bytes:
    return encode_event_packet_cdr(payload, encoding=encoding, stamp_ns=stamp_ns, frame_id='cam',
                                   width=width, height=height, time_base=time_base)


def words(*values: int) -> bytes:
    return np.array(values, dtype='<u2').tobytes()


def test_evt3_vector_words_trigger_and_unknown_codes() -> None:
    payload = words(
        0x2000 | 9,            # ADDR_X before any time: no valid time yet, dropped
        0x8001, 0x6002,        # TIME_HIGH 1, TIME_LOW 2: t = 4098 us
        0x0005,                # ADDR_Y 5
        0x3800 | 100,          # VECT_BASE_X x=100, ON
        0x4000 | 0b101,        # VECT_12: x 100, 102; base -> 112
        0x5000 | 0x81,         # VECT_8: x 112, 119; base -> 120
        0x2000 | 7,            # ADDR_X 7, OFF
        0xA000 | 3 << 8 | 1,   # EXT_TRIGGER id 3, rising
        0xB000, 0xE123, 0xF000, 0x9000,  # unknown, OTHERS, CONTINUED_12, padding
        0x6003, 0x5000 | 0x02,  # TIME_LOW 3, VECT_8 at base 120: x 121
    )
    decoder = EventStreamDecoder()
    decoded = decoder.decode_serialized(packet(payload, 'evt3'), PACKET)
    events = decoded.events
    assert events['x'].tolist() == [100, 102, 112, 119, 7, 121]
    assert events['y'].tolist() == [5] * 6
    assert events['p'].tolist() == [1, 1, 1, 1, 0, 1]
    assert events['t'].tolist() == [4_098_000] * 5 + [4_099_000]
    assert decoded.triggers.tolist() == [(4_098_000, 1, 3)]
    assert decoder.stats.unknown_words == 1


def test_evt3_small_time_high_step_back_is_not_a_wrap() -> None:
    decoder = Evt3Decoder()
    first, _ = decoder.decode(np.frombuffer(words(0x8000 | 100, 0x6000, 0x0001, 0x2001), np.uint8))
    second, _ = decoder.decode(np.frombuffer(words(0x8000 | 95, 0x6000, 0x2002), np.uint8))
    wrapped, _ = decoder.decode(np.frombuffer(words(0x8000 | 3, 0x6000, 0x2003), np.uint8))
    assert second['t'][0] == 95 * 4096 * 1000  # stepped back a little, no wrap
    assert wrapped['t'][0] == (2**24 + 3 * 4096) * 1000
    assert first['t'][0] == 100 * 4096 * 1000


def test_stream_decoder_counts_and_skips_out_of_bounds_and_backward_events() -> None:
    decoder = EventStreamDecoder()
    events = events_at([10_000, 20_000, 15_000, 30_000], [1, 700, 2, 3], [1, 1, 500, 4], [1, 0, 1, 0])
    raw = encode_dvs_event_array_cdr(events, stamp_ns=STAMP, frame_id='cam', width=640, height=480)
    kept = decoder.decode_serialized(raw, 'dvs_msgs/msg/EventArray').events
    assert kept['t'].tolist() == [10_000, 30_000]
    stats = decoder.stats
    assert (stats.out_of_bounds, stats.time_backwards, stats.events) == (2, 0, 2)
    late = events_at([25_000, 40_000], [5, 6], [5, 6], [1, 1])
    kept = decoder.decode_serialized(
        encode_dvs_event_array_cdr(late, stamp_ns=STAMP, frame_id='cam', width=640, height=480),
        'dvs_msgs/msg/EventArray').events
    assert kept['t'].tolist() == [40_000]
    assert decoder.stats.time_backwards == 1


def test_stream_restart_resets_instead_of_dropping_everything() -> None:
    decoder = EventStreamDecoder()
    events = events_at([5 * 10**9, 6 * 10**9], [1, 2], [1, 2], [1, 1])
    for stamp in (STAMP, STAMP - 10 * 10**9):  # the bag plays again from its start
        raw = encode_dvs_event_array_ros1(events, stamp_ns=stamp, frame_id='', width=640, height=480)
        assert decoder.decode_serialized(raw, 'dvs_msgs/msg/EventArray', serialization='ros1').events.size == 2
    assert decoder.stats.restarts == 1


def test_bad_packets_raise_errors_that_name_the_problem() -> None:
    decoder = EventStreamDecoder()
    with pytest.raises(MessageAdapterError, match=r"encoding 'evt4'.*evt3, libcaer, libcaer_cmp, mono, trigger"):
        decoder.decode_serialized(packet(b'\x00\x00', 'evt4'), PACKET)
    with pytest.raises(MessageAdapterError, match=r'3 bytes.*16-bit words'):
        decoder.decode_serialized(packet(b'\x00\x80\x00', 'evt3'), PACKET)
    with pytest.raises(MessageAdapterError, match=r'12 bytes.*multiple of 8'):
        decoder.decode_serialized(packet(bytes(12), 'libcaer'), PACKET)
    with pytest.raises(MessageAdapterError, match='truncated'):
        decoder.decode_serialized(packet(bytes(16), 'mono')[:-3], PACKET)
    with pytest.raises(MessageAdapterError, match=r"serialized event message type 'sensor_msgs/msg/Image'; expected"):
        decoder.decode_serialized(b'', 'sensor_msgs/msg/Image')
    assert sorted(PACKET_CODECS) == ['evt3', 'libcaer', 'libcaer_cmp', 'mono', 'trigger']


def test_libcaer_wrap_inside_one_packet() -> None:
    time_base = STAMP
    near_wrap = time_base + (2**31 - 2) * 1000
    events = events_at([near_wrap, near_wrap + 1000, near_wrap + 3000], [1, 2, 3], [4, 5, 6], [1, 0, 1])
    decoded = EventStreamDecoder().decode_serialized(
        packet(encode_libcaer(events, time_base=time_base), 'libcaer', time_base=time_base), PACKET).events
    np.testing.assert_array_equal(decoded, events)
    assert decoded['t'][-1] - time_base > LIBCAER_ROLLOVER_NS


def test_mono_and_trigger_round_trip_and_legacy_type_name() -> None:
    events = events_at([STAMP + 5, STAMP + 900], [639, 0], [479, 3], [1, 0])
    decoder = EventStreamDecoder()
    raw = packet(encode_mono(events, time_base=STAMP), 'mono', time_base=STAMP)
    np.testing.assert_array_equal(decoder.decode_serialized(raw, 'event_array_msgs/msg/EventArray').events, events)
    trigger_word = np.array([(1 << 63) | 77], dtype='<u8').tobytes()
    decoded = decoder.decode_serialized(packet(trigger_word, 'trigger', time_base=STAMP), PACKET)
    assert decoded.events.size == 0
    assert decoded.triggers.tolist() == [(STAMP + 77, 1, 0)]


def test_message_objects_from_rosbags_and_rclpy_alike() -> None:
    typestore = make_typestore()
    events = events_at([STAMP + 1000, STAMP + 2000], [3, 4], [5, 6], [1, 0])
    for msgtype, raw in (
        ('dvs_msgs/msg/EventArray',
         encode_dvs_event_array_cdr(events, stamp_ns=STAMP, frame_id='c', width=640, height=480)),
        ('sensor_msgs/msg/PointCloud2', encode_event_pointcloud_cdr(events, stamp_ns=STAMP, frame_id='c')),
        (PACKET, packet(encode_mono(events, time_base=STAMP), 'mono', time_base=STAMP)),
    ):
        message = typestore.deserialize_cdr(raw, msgtype)
        np.testing.assert_array_equal(EventStreamDecoder().decode(message).events, events)

    class EventPacket:  # what rclpy generates: module pkg.msg._name, uint8[] as array.array
        __module__ = 'event_camera_msgs.msg._event_packet'

    stamp = type('Time', (), {'sec': STAMP // 10**9, 'nanosec': 0})()
    rclpy_like = EventPacket()
    rclpy_like.header = type('Header', (), {'stamp': stamp, 'frame_id': 'c'})()
    rclpy_like.width, rclpy_like.height, rclpy_like.seq, rclpy_like.time_base = 640, 480, 0, STAMP
    rclpy_like.encoding, rclpy_like.is_bigendian = 'mono', False
    rclpy_like.events = array.array('B', encode_mono(events, time_base=STAMP))
    np.testing.assert_array_equal(EventStreamDecoder().decode(rclpy_like).events, events)


def test_time_policy_anchors_packets_and_passes_ros_times_through() -> None:
    decoder, policy = EventStreamDecoder(), SensorToRosTime()
    sensor = events_at([1000, 5000], [1, 2], [1, 2], [1, 1])
    raw = packet(encode_mono(sensor, time_base=0), 'mono', stamp_ns=STAMP)
    mapped = policy.to_ros(decoder.decode_serialized(raw, PACKET))
    assert mapped['t'].tolist() == [STAMP, STAMP + 4000]
    later = sensor.copy()
    later['t'] += 10**6
    raw = packet(encode_mono(later, time_base=10**6), 'mono', stamp_ns=STAMP + 10**6 + 300, time_base=10**6)
    assert policy.to_ros(decoder.decode_serialized(raw, PACKET))['t'][0] == STAMP + 10**6
    later['t'] += 10**6
    raw = packet(encode_mono(later, time_base=2 * 10**6), 'mono', stamp_ns=STAMP + 60 * 10**9, time_base=2 * 10**6)
    assert policy.to_ros(decoder.decode_serialized(raw, PACKET))['t'][0] == STAMP + 60 * 10**9
    assert policy.reanchors == 1
    ros_times = events_at([STAMP + 7, STAMP + 9], [1, 2], [1, 2], [0, 1])
    raw = encode_dvs_event_array_cdr(ros_times, stamp_ns=0, frame_id='', width=640, height=480)
    dvs = EventStreamDecoder()
    decoded = dvs.decode_serialized(raw, 'dvs_msgs/msg/EventArray')
    assert SensorToRosTime().to_ros(decoded) is decoded.events


def test_ros1_event_packet_and_evt3_through_the_stream_decoder() -> None:
    typestore = make_typestore(Stores.ROS1_NOETIC)
    events = events_at([0, 4096_000, 9_000_000], [1, 2, 3], [7, 7, 8], [1, 0, 1])
    msg_type = typestore.types[PACKET]
    header = typestore.types['std_msgs/msg/Header']
    time = typestore.types['builtin_interfaces/msg/Time']
    message = msg_type(
        header=header(seq=1, stamp=time(sec=1, nanosec=0), frame_id='cam'), height=480, width=640, seq=0,
        time_base=0, encoding='evt3', is_bigendian=False,
        events=np.frombuffer(encode_evt3(events), dtype=np.uint8))
    raw = typestore.serialize_ros1(message, PACKET)
    decoded = EventStreamDecoder().decode_serialized(raw, PACKET, serialization='ros1').events
    np.testing.assert_array_equal(decoded, events)
    assert decoded.dtype == EVENT_DTYPE


def test_evt3_matches_the_word_by_word_reference_on_any_packet_split() -> None:
    words = synthetic_evt3_words(3000, seed=7)
    expected = evt3_reference_decode(words.tobytes())
    assert len(expected) > 10_000
    rng = np.random.default_rng(1)
    for _ in range(5):
        cuts = np.sort(rng.choice(np.arange(1, words.size), 25, replace=False))
        decoder = Evt3Decoder()
        decoded = np.concatenate([decoder.decode(part.view(np.uint8))[0] for part in np.split(words, cuts)])
        assert [tuple(event) for event in decoded.tolist()] == expected


def test_libcaer_cmp_carries_column_and_vector_base_across_packets() -> None:
    decoder = EventStreamDecoder()
    first = words(0x0001, 0x1002, 0x2000 | 5, 0x4800 | 10, 0x5000 | 0b11, 0x3000 | 7)  # t = 4098 us
    events = decoder.decode_serialized(packet(first, 'libcaer_cmp', time_base=STAMP), PACKET).events
    assert events.tolist() == [(STAMP + 4_098_000, 5, 10, 1), (STAMP + 4_098_000, 5, 11, 1),
                               (STAMP + 4_098_000, 5, 7, 0)]
    second = words(0x1001, 0x5000 | 0b100, 0x3800 | 9)  # base row 18 (10 + 8), column 5 carried
    events = decoder.decode_serialized(packet(second, 'libcaer_cmp', time_base=STAMP + 10**7), PACKET).events
    assert events.tolist() == [(STAMP + 10**7 + 1000, 5, 20, 1), (STAMP + 10**7 + 1000, 5, 9, 1)]
    assert decoder.decode_serialized(packet(words(0xB000), 'libcaer_cmp', time_base=STAMP + 2 * 10**7),
                                     PACKET).events.size == 0
    assert decoder.stats.unknown_words == 1


def test_pointcloud_from_a_ros1_bag_serialization() -> None:
    typestore = make_typestore(Stores.ROS1_NOETIC)
    events = events_at([STAMP + 1000, STAMP + 2000], [3, 4], [5, 6], [1, 0])
    message = make_typestore().deserialize_cdr(
        encode_event_pointcloud_cdr(events, stamp_ns=STAMP, frame_id='c'), 'sensor_msgs/msg/PointCloud2')
    fields = {name: getattr(message, name) for name in message.__dataclass_fields__ if name != '__msgtype__'}
    header = typestore.types['std_msgs/msg/Header'](
        seq=0, stamp=typestore.types['builtin_interfaces/msg/Time'](sec=STAMP // 10**9, nanosec=0), frame_id='c')
    point_field = typestore.types['sensor_msgs/msg/PointField']
    fields['fields'] = [point_field(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
                        for f in message.fields]
    ros1 = typestore.types['sensor_msgs/msg/PointCloud2'](**{**fields, 'header': header})
    raw = typestore.serialize_ros1(ros1, 'sensor_msgs/msg/PointCloud2')
    decoded = EventStreamDecoder(width=640, height=480).decode_serialized(
        raw, 'sensor_msgs/msg/PointCloud2', serialization='ros1').events
    np.testing.assert_array_equal(decoded, events)


def test_rclpy_messages_decode_as_objects_and_as_raw_bytes() -> None:
    sensor_msgs = pytest.importorskip('sensor_msgs.msg', reason='rclpy message packages are not installed')
    serialization = pytest.importorskip('rclpy.serialization')
    from msg_adapters import event_pointcloud_fields

    events = events_at([STAMP + 10, STAMP + 20], [1, 2], [3, 4], [1, 0])
    fields = event_pointcloud_fields(events, stamp_ns=STAMP)
    message = sensor_msgs.PointCloud2()
    message.header.stamp.sec, message.header.frame_id = STAMP // 10**9, 'cam'
    message.fields = [sensor_msgs.PointField(name=name, offset=offset, datatype=kind, count=count)
                      for name, offset, kind, count in fields['fields']]
    for name in ('height', 'width', 'is_bigendian', 'point_step', 'row_step', 'is_dense'):
        setattr(message, name, fields[name])
    message.data = fields['data'].tobytes()
    np.testing.assert_array_equal(EventStreamDecoder(width=640, height=480).decode(message).events, events)
    raw = serialization.serialize_message(message)
    np.testing.assert_array_equal(
        EventStreamDecoder(width=640, height=480).decode_serialized(raw, 'sensor_msgs/msg/PointCloud2').events, events)


def test_pointcloud_from_other_tools_layouts_and_bad_fields() -> None:
    typestore = make_typestore()
    point_field = typestore.types['sensor_msgs/msg/PointField']
    header = typestore.types['std_msgs/msg/Header'](
        stamp=typestore.types['builtin_interfaces/msg/Time'](sec=STAMP // 10**9, nanosec=0), frame_id='c')
    points = np.zeros(2, dtype=[('x', '<f4'), ('y', '<f4'), ('t', '<f8'), ('polarity', 'i1')])
    points['x'], points['y'], points['t'], points['polarity'] = [3, 4], [5, 6], [0.5e-6, 1e-3], [1, -1]
    layout = (('x', 0, 7), ('y', 4, 7), ('t', 8, 8), ('polarity', 16, 1))  # FLOAT32, FLOAT64, INT8
    fields = [point_field(name=name, offset=offset, datatype=kind, count=1) for name, offset, kind in layout]
    cloud = typestore.types['sensor_msgs/msg/PointCloud2'](
        header=header, height=1, width=2, fields=fields, is_bigendian=False, point_step=points.itemsize,
        row_step=points.nbytes, data=points.view(np.uint8), is_dense=True)
    decoded = EventStreamDecoder(width=640, height=480).decode(cloud).events
    assert decoded.tolist() == [(STAMP + 500, 3, 5, 1), (STAMP + 1_000_000, 4, 6, 0)]
    cloud.fields = fields[:3]
    with pytest.raises(MessageAdapterError, match=r"lack \['p'\]"):
        EventStreamDecoder().decode(cloud)
    cloud.fields, cloud.width = fields, 3
    with pytest.raises(MessageAdapterError, match='expected 3 points'):
        EventStreamDecoder().decode(cloud)
