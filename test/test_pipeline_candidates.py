"""Loop-closure candidates as sensor_msgs/PointCloud2: rclpy and rosbags round trips, bad clouds."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from msg_adapters import (
    CANDIDATE_DTYPE,
    MessageAdapterError,
    candidate_pointcloud_fields,
    decode_candidate_pointcloud,
    fill_candidate_pointcloud,
    make_candidates,
)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_NS = 1_000_000_000


def _candidates() -> np.ndarray:
    positions = [(1.5, -2.25, 0.5), (np.nan, np.nan, np.nan), (1e4, 3.0, -7.0)]
    return make_candidates([7, 0, 4_000_000_000], [0.93, 0.81, -0.2],
                           [1_588_384_800 * _NS + 123, 5, 2 * _NS], positions)


def _assert_same(decoded: np.ndarray, expected: np.ndarray) -> None:
    assert decoded.dtype == CANDIDATE_DTYPE
    for name in ('place_id', 'similarity', 'stamp_ns'):
        np.testing.assert_array_equal(decoded[name], expected[name])
    for name in ('x', 'y', 'z'):
        np.testing.assert_array_equal(decoded[name], expected[name])  # NaN == NaN here


def test_rclpy_round_trip_through_serialization() -> None:
    pytest.importorskip('rclpy')
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2, PointField

    expected = _candidates()
    msg = fill_candidate_pointcloud(PointCloud2(), expected, PointField)
    assert (msg.width, msg.height, msg.point_step, msg.row_step) == (3, 1, 28, 84)
    assert [f.name for f in msg.fields] == ['x', 'y', 'z', 'similarity', 'place_id', 'place_stamp_sec',
                                            'place_stamp_nanosec']
    _assert_same(decode_candidate_pointcloud(msg), expected)
    received = deserialize_message(serialize_message(msg), PointCloud2)
    _assert_same(decode_candidate_pointcloud(received), expected)
    empty = fill_candidate_pointcloud(PointCloud2(), make_candidates([], [], []), PointField)
    assert decode_candidate_pointcloud(empty).size == 0


def test_rosbags_round_trip_through_cdr() -> None:
    expected = _candidates()
    types = TYPESTORE.types
    fields = candidate_pointcloud_fields(expected)
    fields['fields'] = [types['sensor_msgs/msg/PointField'](*field) for field in fields['fields']]
    header = types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](sec=10, nanosec=5),
                                          frame_id='map')
    msg = types['sensor_msgs/msg/PointCloud2'](header=header, **fields)
    _assert_same(decode_candidate_pointcloud(msg), expected)
    raw = TYPESTORE.serialize_cdr(msg, msg.__msgtype__)
    _assert_same(decode_candidate_pointcloud(TYPESTORE.deserialize_cdr(raw, msg.__msgtype__)), expected)
    # Fields are found by name: another order of the field list decodes the same.
    msg.fields = list(reversed(msg.fields))
    _assert_same(decode_candidate_pointcloud(msg), expected)


def test_bad_clouds_and_columns_are_refused_naming_the_field() -> None:
    types = TYPESTORE.types
    fields = candidate_pointcloud_fields(_candidates())
    point_fields = [types['sensor_msgs/msg/PointField'](*field) for field in fields['fields']]
    header = types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
                                          frame_id='map')

    def cloud(**changes: object) -> object:
        return types['sensor_msgs/msg/PointCloud2'](header=header, **{**fields, 'fields': point_fields, **changes})

    with pytest.raises(MessageAdapterError, match='similarity'):
        decode_candidate_pointcloud(cloud(fields=[f for f in point_fields if f.name != 'similarity']))
    with pytest.raises(MessageAdapterError, match='place_id has datatype 7'):
        decode_candidate_pointcloud(cloud(fields=[types['sensor_msgs/msg/PointField'](
            f.name, f.offset, 7, 1) for f in point_fields]))
    with pytest.raises(MessageAdapterError, match='bytes'):
        decode_candidate_pointcloud(cloud(data=fields['data'][:50]))
    with pytest.raises(MessageAdapterError, match='point_step'):
        decode_candidate_pointcloud(cloud(point_step=20, row_step=60, data=fields['data'][:60]))
    with pytest.raises(MessageAdapterError, match='place ids'):
        make_candidates([-1], [0.5], [0])
    with pytest.raises(MessageAdapterError, match='positions'):
        make_candidates([1, 2], [0.5, 0.4], [0, 1], positions=[(0.0, 0.0, 0.0)])
    with pytest.raises(MessageAdapterError, match='CANDIDATE_DTYPE'):
        candidate_pointcloud_fields(np.zeros(3))
    with pytest.raises(MessageAdapterError, match='stamp_ns'):
        candidate_pointcloud_fields(make_candidates([1], [0.5], [-5]))
