"""Loop-closure candidates as sensor_msgs/PointCloud2 (msg_adapters/candidates.py): round trips, schema, bad clouds."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from msg_adapters import (
    CANDIDATE_DTYPE,
    VARIANCE_FIELDS,
    VERIFY_METHODS,
    VERIFY_MODALITIES,
    MessageAdapterError,
    candidate_pointcloud_fields,
    candidate_record,
    decode_candidate_pointcloud,
    fill_candidate_pointcloud,
    fill_candidate_pose_array,
    make_candidates,
)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_NS = 1_000_000_000


def _candidates() -> np.ndarray:
    positions = [(1.5, -2.25, 0.5), None, (1e4, 3.0, -7.0)]
    half_turn = (0.0, 0.0, 1.0, 0.0)
    return make_candidates([7, 0, 4_000_000_000], [0.93, 0.81, -0.2],
                           [1_588_384_800 * _NS + 123, 5, 2 * _NS], positions, query_place_id=42,
                           orientations=[half_turn, None, (0.0, 0.0, 0.0, 1.0)], verified=[True, False, False],
                           inliers=[57, 3, 0], rotations=[(0.0, 0.0, 0.0871557, 0.9961947), None, None],
                           translations=[(0.0, 0.0, 1.0), None, None],
                           verify_methods=['essential', 'failed', 'not_run'],
                           verify_modalities=['intensity', 'events', ''], verify_matches=[80, 12, 0],
                           base_rotations=[(0.0, 0.0, 0.0871557, 0.9961947), None, None],
                           base_translations=[(1.0, 0.0, 0.0), None, None],
                           variances=[(0.02, 0.02, 0.02, 1e-4, 1e-4, 4e-4), None, None],
                           consistent=[True, False, False])


def _assert_same(decoded: np.ndarray, expected: np.ndarray) -> None:
    assert decoded.dtype == CANDIDATE_DTYPE
    for name in CANDIDATE_DTYPE.names:
        np.testing.assert_array_equal(decoded[name], expected[name])  # NaN == NaN here


def test_every_row_names_both_ends_of_the_constraint_and_unknowns_are_nan() -> None:
    rows = _candidates()
    assert rows['rank'].tolist() == [0, 1, 2] and set(rows['query_place_id']) == {42}
    assert rows['verified'].tolist() == [1, 0, 0] and rows['inliers'].tolist() == [57, 3, 0]
    assert np.isnan([rows['x'][1], rows['ox'][1], rows['qw'][1], rows['tz'][2]]).all()
    assert rows['qw'][0] == np.float32(0.9961947) and rows['tz'][0] == 1.0
    # The base frame's pose rides along, in the record too (None where unknown).
    assert candidate_record(rows[0])['base_translation'] == [1.0, 0.0, 0.0]
    assert candidate_record(rows[1])['base_rotation'] is None and np.isnan(rows['btx'][1])
    assert candidate_record(rows[0])['variances'] == pytest.approx([0.02, 0.02, 0.02, 1e-4, 1e-4, 4e-4])
    assert candidate_record(rows[2])['variances'] is None and np.isnan(rows['var_yaw'][2])
    assert rows['consistent'].tolist() == [1, 0, 0] and candidate_record(rows[0])['consistent'] is True


def test_the_verification_outcome_is_a_code_per_row_and_a_name_in_the_record() -> None:
    rows = _candidates()
    assert rows['verify_method'].tolist() == [2, 1, 0] and rows['verify_modality'].tolist() == [1, 2, 0]
    assert rows['verify_matches'].tolist() == [80, 12, 0]
    # verified exactly where the method is a model (code 2 or more).
    assert (rows['verified'] == (rows['verify_method'] >= VERIFY_METHODS.index('essential'))).all()
    records = [candidate_record(row) for row in rows]
    assert [(r['verify_method'], r['verify_modality'], r['verify_matches']) for r in records] == [
        ('essential', 'intensity', 80), ('failed', 'events', 12), ('not_run', 'none', 0)]
    # Codes are accepted as well as names; the codes are the documented ones.
    assert VERIFY_METHODS == ('not_run', 'failed', 'essential', 'rotation', 'fundamental', 'homography')
    assert VERIFY_MODALITIES == ('none', 'intensity', 'events')
    coded = make_candidates([1, 2], [0.5, 0.4], [0, 1], verified=[True, True], verify_methods=[3, 'homography'],
                            verify_modalities=np.array([1, 2]))
    assert coded['verify_method'].tolist() == [3, 5] and coded['verify_modality'].tolist() == [1, 2]
    assert candidate_record(coded[0])['verify_method'] == 'rotation'
    with pytest.raises(MessageAdapterError, match=r"'ransac' is none of \['not_run', 'failed'"):
        make_candidates([1], [0.5], [0], verify_methods=['ransac'])
    with pytest.raises(MessageAdapterError, match='verify modality: 7'):
        make_candidates([1], [0.5], [0], verify_modalities=[7])


def test_a_cloud_from_before_the_full_schema_decodes_with_defaults() -> None:
    """Bags recorded with the 7-field cloud (x, y, z, similarity, place id, stamp) still read."""
    old_fields = ('x', 'y', 'z', 'similarity', 'place_id', 'place_stamp_sec', 'place_stamp_nanosec')
    types = TYPESTORE.types
    fields = candidate_pointcloud_fields(_candidates())
    kept = [types['sensor_msgs/msg/PointField'](*f) for f in fields['fields'] if f[0] in old_fields]
    header = types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id='')
    decoded = decode_candidate_pointcloud(types['sensor_msgs/msg/PointCloud2'](header=header, **{**fields,
                                                                                               'fields': kept}))
    assert decoded['place_id'].tolist() == [7, 0, 4_000_000_000] and set(decoded['query_place_id']) == {-1}
    assert not decoded['verified'].any() and np.isnan(decoded['qw']).all()
    assert not decoded['verify_method'].any() and not decoded['verify_matches'].any()
    assert np.isnan(decoded['bqw']).all() and np.isnan(decoded['btx']).all() and np.isnan(decoded['var_yaw']).all()
    assert not decoded['consistent'].any()


def test_rclpy_round_trip_through_serialization() -> None:
    pytest.importorskip('rclpy')
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2, PointField

    expected = _candidates()
    msg = fill_candidate_pointcloud(PointCloud2(), expected, PointField)
    assert (msg.width, msg.height, msg.point_step, msg.row_step) == (3, 1, 164, 492)
    assert [f.name for f in msg.fields][:7] == ['x', 'y', 'z', 'similarity', 'place_id', 'place_stamp_sec',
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
    # 41 fields of 4 bytes: the schema of the module docstring and the README's table.
    assert (fields['point_step'], fields['row_step'], len(fields['fields'])) == (164, 492, 41)
    assert [f[0] for f in fields['fields']][-17:] == ['verify_method', 'verify_modality', 'verify_matches', 'bqx',
                                                      'bqy', 'bqz', 'bqw', 'btx', 'bty', 'btz', *VARIANCE_FIELDS,
                                                      'consistent']
    assert VARIANCE_FIELDS == ('var_tx', 'var_ty', 'var_tz', 'var_roll', 'var_pitch', 'var_yaw')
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
    with pytest.raises(MessageAdapterError, match='query_place_id'):
        make_candidates([1], [0.5], [0], query_place_id=-2)
    with pytest.raises(MessageAdapterError, match='rotations'):
        make_candidates([1], [0.5], [0], rotations=[(0.0, 0.0, 1.0)])
    with pytest.raises(MessageAdapterError, match='place ids'):
        make_candidates([-1], [0.5], [0])
    with pytest.raises(MessageAdapterError, match='positions'):
        make_candidates([1, 2], [0.5, 0.4], [0, 1], positions=[(0.0, 0.0, 0.0)])
    with pytest.raises(MessageAdapterError, match='CANDIDATE_DTYPE'):
        candidate_pointcloud_fields(np.zeros(3))
    with pytest.raises(MessageAdapterError, match='stamp_ns'):
        candidate_pointcloud_fields(make_candidates([1], [0.5], [-5]))


def test_the_pose_array_for_rviz_holds_no_nan_and_follows_the_rows_with_a_position() -> None:
    """rviz2 drops a whole PoseArray with one NaN: rows without a position are left out, by a rule the cloud states."""
    pytest.importorskip('rclpy')
    from geometry_msgs.msg import Pose, PoseArray
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2, PointField

    positions = [(1.0, 2.0, 0.0), None, (3.0, -1.0, 0.5), (np.nan, 0.0, 0.0), (5.0, 5.0, 0.0)]
    turn = (0.0, 0.0, 0.7071068, 0.7071068)
    orientations = [turn, turn, None, (0.0, 0.0, 0.0, 1.0), (np.nan,) * 4]  # None / NaN: a map from GPS
    rows = make_candidates(range(5), np.linspace(0.9, 0.5, 5), range(5), positions, orientations=orientations)
    poses = fill_candidate_pose_array(PoseArray(), Pose, positions, orientations)
    values = np.array([(p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                        p.orientation.z, p.orientation.w) for p in poses.poses])
    assert np.isfinite(values).all()
    # The documented rule: the poses are the cloud's rows with a finite position, in rank order.
    with_position = decode_candidate_pointcloud(fill_candidate_pointcloud(PointCloud2(), rows, PointField))
    with_position = with_position[np.isfinite(with_position['x'])]
    assert with_position['place_id'].tolist() == [0, 2, 4] and len(poses.poses) == 3
    np.testing.assert_allclose(values[:, :3], np.c_[with_position['x'], with_position['y'], with_position['z']])
    # An unknown orientation is the identity; the row's NaN ox..ow says it means nothing.
    np.testing.assert_allclose(values[:, 3:], [turn, (0, 0, 0, 1), (0, 0, 0, 1)], atol=1e-7)
    assert np.isnan(with_position['ow'][1:]).all()
    assert len(deserialize_message(serialize_message(poses), PoseArray).poses) == 3
    with pytest.raises(MessageAdapterError, match='expected 3 numbers'):
        fill_candidate_pose_array(PoseArray(), Pose, [(1.0, 2.0)], [None])
