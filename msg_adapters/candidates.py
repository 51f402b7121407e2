"""Loop-closure candidates carried in a standard ``sensor_msgs/PointCloud2``: the schema.

``vpr_node`` publishes the matches of each query keyframe as one unorganized point cloud,
one point per candidate, best first, with ``header.stamp`` set to the query image stamp
and ``header.frame_id`` to the frame of the positions (the odometry's). A point cloud needs
no custom message package, RViz draws it at the matched places' positions, and any tool
reads it by field name. Every field is 4 bytes, little-endian, 164 bytes per point:

=========================  =========  ====================================================
``x``, ``y``, ``z``        FLOAT32    position of the matched place (NaN if unknown)
``similarity``             FLOAT32    the ranking score: the cosine similarity of the descriptors,
                                      or with sequence matching the mean cosine along the best
                                      sequence ending at this place
``place_id``               UINT32     id of the matched place in the map
``place_stamp_sec``        UINT32     image stamp of the matched place, seconds
``place_stamp_nanosec``    UINT32     ... and nanoseconds
``query_place_id``         INT32      the query's own id in a slam map; -1 in localize mode
``rank``                   UINT32     0 = best
``verified``               UINT32     1 = passed geometric verification, 0 = not (or not run;
                                      ``verify_method`` tells which)
``inliers``                UINT32     RANSAC inliers of the verification (0 if not run)
``ox``, ``oy``, ``oz``,    FLOAT32    orientation of the matched place, quaternion (NaN if
``ow``                                unknown)
``qx``, ``qy``, ``qz``,    FLOAT32    rotation of the matched place's camera relative to the
``qw``                                query's, quaternion (NaN if not verified)
``tx``, ``ty``, ``tz``     FLOAT32    unit translation direction of the same (monocular:
                                      scale unknown; NaN unless ``verify_method`` is essential:
                                      a rotation-only edge carries no translation)
``frame_similarity``       FLOAT32    the query keyframe's own cosine similarity to the place
                                      (equals ``similarity`` without sequence matching)
``sequence_length``        UINT32     keyframes the score spans: 1 = single frame; fewer than
                                      the node's ``sequence_length`` until that many were seen
``verify_method``          UINT32     what verification gave, an index into
                                      :data:`VERIFY_METHODS`: 0 not run, 1 failed, 2 essential
                                      (rotation and translation direction), 3 rotation (rotation
                                      only: too little parallax for a translation), 4 fundamental,
                                      5 homography (no intrinsics: inliers only, no pose);
                                      ``verified`` is 1 exactly when this is 2 or more
``verify_modality``        UINT32     the features matched, an index into :data:`VERIFY_MODALITIES`:
                                      0 none (not run, or nothing to match), 1 intensity (the
                                      frame), 2 events (the event image)
``verify_matches``         UINT32     ratio-test matches RANSAC ran on (0 if not run)
``bqx``, ``bqy``, ``bqz``, FLOAT32    the same rotation in the robot's base frame (REP 103: x
``bqw``                               forward, y left, z up): the orientation of the place's
                                      base in the query's base frame, R_bc R_qp R_bc^T with the
                                      node's ``camera_to_base`` (NaN when ``qx``.. are)
``btx``, ``bty``, ``btz``  FLOAT32    the translation direction in the query base's axes, R_bc t:
                                      unit, scale unknown; the base origin's direction when the
                                      camera sits at the base origin (the default), else add the
                                      lever arm once the scale is known (NaN when ``tx``.. are)
``var_tx``, ``var_ty``,    FLOAT32    variances of ``btx``, ``bty``, ``btz``: of the *unit*
``var_tz``                            direction (dimensionless; times the squared length for a
                                      metric translation), 1e6 on a rotation-only edge (no
                                      translation information); NaN without a pose
``var_roll``,              FLOAT32    variances (rad^2) of the base-frame rotation about base x,
``var_pitch``, ``var_yaw``            y, z; from the method, modality and inliers and measured
                                      errors (``fe_fusion_vpr_ros.verification.edge_variances``);
                                      NaN without a pose
``consistent``             UINT32     1 = verified, and the node's ``consistency_frames`` - 1
                                      query keyframes before this one matched places beside this
                                      place (one traverse, coherent motion); 0 otherwise
=========================  =========  ====================================================

Frames: ``qx``..``tz`` are in the query camera's optical frame (x right, y down, z forward;
what two views give), ``bqx``..``btz`` in the query robot's base frame, through the
``camera_to_base`` extrinsics (``fe_fusion_vpr_ros.verification.CameraMounting``), for a pose
graph whose nodes are base poses.

In memory candidates are a numpy structured array of :data:`CANDIDATE_DTYPE`. The decoder
reads fields by name, so extra fields or another order are accepted; clouds written before
the fields after ``place_stamp_nanosec`` existed decode with those at their defaults (the
``verify_*`` fields at 0, so an old verified row reads as method "not run"; ``bq*``, ``bt*``,
``var_*`` NaN, ``consistent`` 0).
:func:`candidate_record` is the one JSON form of a row (``run-bag`` and ``listen`` write it).
"""

from __future__ import annotations

import array
import math
from typing import Any

import numpy as np

from msg_adapters.errors import MessageAdapterError
from msg_adapters.stamp import MAX_STAMP_NS, NS_PER_S

__all__ = [
    'CANDIDATE_DTYPE',
    'CANDIDATE_POINT_FIELDS',
    'VARIANCE_FIELDS',
    'VERIFY_METHODS',
    'VERIFY_MODALITIES',
    'candidate_pointcloud_fields',
    'candidate_record',
    'decode_candidate_pointcloud',
    'fill_candidate_pointcloud',
    'fill_candidate_pose_array',
    'fill_loop_closure_marker',
    'fill_pose_with_covariance',
    'make_candidates',
]

_FLOAT32, _INT32, _UINT32 = 7, 5, 6  # sensor_msgs/PointField datatype constants
_QUATERNION = ('x', 'y', 'z', 'w')
#: The diagonal of an edge's covariance on [x, y, z, roll, pitch, yaw] of the base frame, as cloud fields.
VARIANCE_FIELDS: tuple[str, ...] = ('var_tx', 'var_ty', 'var_tz', 'var_roll', 'var_pitch', 'var_yaw')
#: ``verify_method`` codes: the index of the name. "failed" is any verification that ran and did not
#: verify; the others are the model of a verified row (its ``Verification.method``).
VERIFY_METHODS: tuple[str, ...] = ('not_run', 'failed', 'essential', 'rotation', 'fundamental', 'homography')
#: ``verify_modality`` codes: the index of the name (the package's ``Verification.modality``; '' is none).
VERIFY_MODALITIES: tuple[str, ...] = ('none', 'intensity', 'events')

#: One candidate, as the cloud carries it but with the stamp as int64 nanoseconds.
CANDIDATE_DTYPE = np.dtype([
    ('place_id', '<u4'), ('similarity', '<f4'), ('stamp_ns', '<i8'), ('query_place_id', '<i4'), ('rank', '<u4'),
    ('verified', '<u4'), ('inliers', '<u4'), ('x', '<f4'), ('y', '<f4'), ('z', '<f4'),
    *((f'o{a}', '<f4') for a in _QUATERNION), *((f'q{a}', '<f4') for a in _QUATERNION),
    ('tx', '<f4'), ('ty', '<f4'), ('tz', '<f4'), ('frame_similarity', '<f4'), ('sequence_length', '<u4'),
    ('verify_method', '<u4'), ('verify_modality', '<u4'), ('verify_matches', '<u4'),
    *((f'bq{a}', '<f4') for a in _QUATERNION), ('btx', '<f4'), ('bty', '<f4'), ('btz', '<f4'),
    *((name, '<f4') for name in VARIANCE_FIELDS), ('consistent', '<u4'),
])

_CLOUD_COLUMNS: tuple[tuple[str, int], ...] = (  # (name, datatype), in point order
    ('x', _FLOAT32), ('y', _FLOAT32), ('z', _FLOAT32), ('similarity', _FLOAT32), ('place_id', _UINT32),
    ('place_stamp_sec', _UINT32), ('place_stamp_nanosec', _UINT32), ('query_place_id', _INT32), ('rank', _UINT32),
    ('verified', _UINT32), ('inliers', _UINT32), *((f'o{a}', _FLOAT32) for a in _QUATERNION),
    *((f'q{a}', _FLOAT32) for a in _QUATERNION), ('tx', _FLOAT32), ('ty', _FLOAT32), ('tz', _FLOAT32),
    ('frame_similarity', _FLOAT32), ('sequence_length', _UINT32), ('verify_method', _UINT32),
    ('verify_modality', _UINT32), ('verify_matches', _UINT32), *((f'bq{a}', _FLOAT32) for a in _QUATERNION),
    ('btx', _FLOAT32), ('bty', _FLOAT32), ('btz', _FLOAT32), *((name, _FLOAT32) for name in VARIANCE_FIELDS),
    ('consistent', _UINT32),
)
#: (name, offset, datatype, count) of the points the encoder writes.
CANDIDATE_POINT_FIELDS: tuple[tuple[str, int, int, int], ...] = tuple(
    (name, 4 * i, datatype, 1) for i, (name, datatype) in enumerate(_CLOUD_COLUMNS))
_REQUIRED = ('x', 'y', 'z', 'similarity', 'place_id', 'place_stamp_sec', 'place_stamp_nanosec')
_TYPE_CODES = {_FLOAT32: 'f4', _INT32: 'i4', _UINT32: 'u4'}
_POINT_STEP = 4 * len(_CLOUD_COLUMNS)
_POINT_DTYPE = np.dtype({
    'names': [name for name, *_ in CANDIDATE_POINT_FIELDS],
    'formats': ['<' + _TYPE_CODES[datatype] for _, _, datatype, _ in CANDIDATE_POINT_FIELDS],
    'offsets': [offset for _, offset, _, _ in CANDIDATE_POINT_FIELDS], 'itemsize': _POINT_STEP,
})
_WHAT = 'candidates sensor_msgs/msg/PointCloud2'


def _rows(values: Any, width: int, count: int, what: str) -> np.ndarray:
    """(count, width) float64 of an array or a sequence of rows that may be None (NaN: unknown)."""
    if values is None:
        return np.full((count, width), np.nan)
    if not isinstance(values, np.ndarray):
        values = [row if row is not None else (np.nan,) * width for row in values]
    try:
        rows = np.asarray(values, dtype=np.float64).reshape(-1, width) if count else np.zeros((0, width))
    except ValueError as err:  # ragged rows, or not a multiple of the width
        msg = f'candidate {what}: expected {count} rows of {width} numbers: {err}'
        raise MessageAdapterError(msg) from err
    if rows.shape != (count, width):
        msg = f'candidate {what}: expected shape ({count}, {width}), got {rows.shape}'
        raise MessageAdapterError(msg)
    return rows


def make_candidates(place_ids: Any, similarities: Any, stamps_ns: Any, positions: Any = None, *,
                    query_place_id: int = -1, orientations: Any = None, verified: Any = None, inliers: Any = None,
                    rotations: Any = None, translations: Any = None, frame_similarities: Any = None,
                    sequence_lengths: Any = None, verify_methods: Any = None, verify_modalities: Any = None,
                    verify_matches: Any = None, base_rotations: Any = None,
                    base_translations: Any = None, variances: Any = None, consistent: Any = None) -> np.ndarray:
    """A :data:`CANDIDATE_DTYPE` array from columns, in rank order.

    ``positions`` (n, 3), ``orientations`` and ``rotations`` (n, 4) quaternions x, y, z, w,
    ``translations`` (n, 3): arrays, or sequences whose rows may be None (unknown: NaN).
    ``frame_similarities`` default to ``similarities`` and ``sequence_lengths`` to 1 (single
    frames). ``verify_methods`` and ``verify_modalities`` are names of :data:`VERIFY_METHODS`
    and :data:`VERIFY_MODALITIES` or their codes (default: not run, none);
    ``verify_matches`` default to 0. ``base_rotations`` (n, 4) and ``base_translations``
    (n, 3) are ``rotations`` and ``translations`` in the query's base frame, like them;
    ``variances`` (n, 6) the diagonal of :data:`VARIANCE_FIELDS` (rows None: no pose, NaN);
    ``consistent`` booleans (default all 0).
    """
    ids = np.asarray(place_ids, dtype=np.int64).reshape(-1)
    count = ids.size
    candidates = np.zeros(count, dtype=CANDIDATE_DTYPE)
    if count and (ids.min() < 0 or ids.max() > np.iinfo(np.uint32).max):
        msg = f'candidate place ids must be in 0..{np.iinfo(np.uint32).max}, got {ids.min()}..{ids.max()}'
        raise MessageAdapterError(msg)
    if not -1 <= int(query_place_id) <= np.iinfo(np.int32).max:
        msg = f'candidate query_place_id must be -1 or a place id that fits int32, got {query_place_id}'
        raise MessageAdapterError(msg)
    candidates['place_id'] = ids
    candidates['similarity'] = np.asarray(similarities, dtype=np.float32).reshape(-1)
    candidates['stamp_ns'] = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    candidates['query_place_id'] = int(query_place_id)
    candidates['rank'] = np.arange(count)
    candidates['verified'] = 0 if verified is None else np.asarray(verified, dtype=bool).reshape(-1)
    candidates['consistent'] = 0 if consistent is None else np.asarray(consistent, dtype=bool).reshape(-1)
    candidates['inliers'] = 0 if inliers is None else np.asarray(inliers, dtype=np.uint32).reshape(-1)
    candidates['frame_similarity'] = (candidates['similarity'] if frame_similarities is None
                                      else np.asarray(frame_similarities, dtype=np.float32).reshape(-1))
    lengths = 1 if sequence_lengths is None else np.asarray(sequence_lengths, dtype=np.int64).reshape(-1)
    if np.any(np.asarray(lengths) < 1):
        msg = f'candidate sequence lengths must be at least 1, got {lengths}'
        raise MessageAdapterError(msg)
    candidates['sequence_length'] = lengths
    candidates['verify_method'] = _codes(verify_methods, VERIFY_METHODS, count, 'verify method')
    candidates['verify_modality'] = _codes(verify_modalities, VERIFY_MODALITIES, count, 'verify modality')
    candidates['verify_matches'] = 0 if verify_matches is None else np.asarray(verify_matches,
                                                                               dtype=np.uint32).reshape(-1)
    for names, values, what in ((('x', 'y', 'z'), positions, 'positions'),
                                (tuple(f'o{a}' for a in _QUATERNION), orientations, 'orientations'),
                                (tuple(f'q{a}' for a in _QUATERNION), rotations, 'rotations'),
                                (('tx', 'ty', 'tz'), translations, 'translations'),
                                (tuple(f'bq{a}' for a in _QUATERNION), base_rotations, 'base rotations'),
                                (('btx', 'bty', 'btz'), base_translations, 'base translations'),
                                (VARIANCE_FIELDS, variances, 'variances')):
        for name, column in zip(names, _rows(values, len(names), count, what).T, strict=True):
            candidates[name] = column
    return candidates


def _codes(values: Any, names: tuple[str, ...], count: int, what: str) -> np.ndarray:
    """Codes (indices into ``names``) of names or codes; None: all 0. Unknown ones raise, listing the valid."""
    if values is None:
        return np.zeros(count, dtype=np.uint32)
    by_name = {name: code for code, name in enumerate(names)} | {'': 0}
    codes = [by_name.get(v, -1) if isinstance(v, str) else int(v) for v in (
        values.tolist() if isinstance(values, np.ndarray) else values)]
    bad = [v for v, code in zip(values, codes, strict=True) if not 0 <= code < len(names)]
    if bad:
        msg = f'candidate {what}: {bad[0]!r} is none of {list(names)} (or their codes 0-{len(names) - 1})'
        raise MessageAdapterError(msg)
    return np.asarray(codes, dtype=np.uint32)


def _known(row: np.void, names: tuple[str, ...]) -> list[float] | None:
    """The row's values of ``names`` as a list; None when any is unknown (NaN) or infinite."""
    values = _finite([row[name] for name in names], len(names))
    return None if values is None else list(values)


def _name(names: tuple[str, ...], code: Any) -> str:
    """The name of a code; a code from a newer writer reads as ``code N``."""
    code = int(code)
    return names[code] if code < len(names) else f'code {code}'


def candidate_record(row: np.void) -> dict[str, Any]:
    """One :data:`CANDIDATE_DTYPE` row as a JSON-ready dict: the candidate in ``run-bag`` and ``listen`` lines.

    Keys: ``rank``, ``place_id``, ``stamp_ns`` and ``place_stamp_ns`` (both the matched
    place's stamp: run-bag wrote the one, listen the other), ``similarity`` (rounded to 6
    decimals; the ranking score), ``frame_similarity`` (the keyframe's own, rounded alike),
    ``sequence_length``, ``verified`` (bool), ``inliers``, ``verify_method`` and
    ``verify_modality`` (names of :data:`VERIFY_METHODS` and :data:`VERIFY_MODALITIES`),
    ``verify_matches``, and ``position`` [x, y, z], ``orientation`` and ``rotation``
    [x, y, z, w], ``translation`` [x, y, z], ``base_rotation`` [x, y, z, w] and
    ``base_translation`` [x, y, z] (the base frame's), ``variances`` [x, y, z, roll, pitch,
    yaw] (:data:`VARIANCE_FIELDS`), each None when unknown (NaN in the row), and ``consistent``
    (bool). The
    query's own stamp and place id are the caller's envelope.
    """
    stamp = int(row['stamp_ns'])
    return {'rank': int(row['rank']), 'place_id': int(row['place_id']), 'stamp_ns': stamp, 'place_stamp_ns': stamp,
            'similarity': round(float(row['similarity']), 6),
            'frame_similarity': round(float(row['frame_similarity']), 6),
            'sequence_length': int(row['sequence_length']), 'verified': bool(row['verified']),
            'inliers': int(row['inliers']), 'verify_method': _name(VERIFY_METHODS, row['verify_method']),
            'verify_modality': _name(VERIFY_MODALITIES, row['verify_modality']),
            'verify_matches': int(row['verify_matches']), 'position': _known(row, ('x', 'y', 'z')),
            'orientation': _known(row, tuple(f'o{a}' for a in _QUATERNION)),
            'rotation': _known(row, tuple(f'q{a}' for a in _QUATERNION)),
            'translation': _known(row, ('tx', 'ty', 'tz')),
            'base_rotation': _known(row, tuple(f'bq{a}' for a in _QUATERNION)),
            'base_translation': _known(row, ('btx', 'bty', 'btz')),
            'variances': _known(row, VARIANCE_FIELDS), 'consistent': bool(row['consistent'])}


def candidate_pointcloud_fields(candidates: np.ndarray) -> dict[str, Any]:
    """PointCloud2 fields (all but ``header``) for candidates in rank order.

    ``fields`` is a list of (name, offset, datatype, count) tuples for the caller's own
    ``PointField`` type; ``data`` is a uint8 numpy array.
    """
    if not isinstance(candidates, np.ndarray) or candidates.dtype != CANDIDATE_DTYPE or candidates.ndim != 1:
        msg = f'candidates: expected a 1-d array of CANDIDATE_DTYPE, got {getattr(candidates, "dtype", candidates)!r}'
        raise MessageAdapterError(msg)
    stamps = candidates['stamp_ns']
    if stamps.size and (stamps.min() < 0 or stamps.max() > MAX_STAMP_NS):
        msg = 'candidates: stamp_ns must be non-negative and fit builtin_interfaces/Time (uint32 seconds)'
        raise MessageAdapterError(msg)
    points = np.zeros(candidates.size, dtype=_POINT_DTYPE)
    for name in _POINT_DTYPE.names:
        if name in CANDIDATE_DTYPE.names:
            points[name] = candidates[name]
    points['place_stamp_sec'], points['place_stamp_nanosec'] = np.divmod(stamps, NS_PER_S)
    return {
        'height': 1, 'width': candidates.size, 'fields': list(CANDIDATE_POINT_FIELDS), 'is_bigendian': False,
        'point_step': _POINT_STEP, 'row_step': _POINT_STEP * candidates.size,
        'data': points.view(np.uint8), 'is_dense': False,  # NaN positions are allowed
    }


def decode_candidate_pointcloud(msg: Any) -> np.ndarray:
    """Candidates of a PointCloud2 message object (rclpy or rosbags), in rank order."""
    by_name = {str(f.name): (int(f.offset), int(f.datatype)) for f in msg.fields}
    expected = dict(_CLOUD_COLUMNS)
    missing = sorted(set(_REQUIRED) - set(by_name))
    if missing:
        msg_text = f'{_WHAT}: fields {sorted(by_name)} lack {missing}; expected {list(expected)}'
        raise MessageAdapterError(msg_text)
    count, point_step = int(msg.width) * int(msg.height), int(msg.point_step)
    data = msg.data if isinstance(msg.data, np.ndarray) else np.frombuffer(msg.data, dtype=np.uint8)
    if data.size < count * point_step:
        msg_text = f'{_WHAT}: data has {data.size} bytes, expected {count} points x {point_step} bytes'
        raise MessageAdapterError(msg_text)
    order = '>' if msg.is_bigendian else '<'
    columns: dict[str, np.ndarray] = {}
    for name, datatype in expected.items():
        if name not in by_name:
            continue  # a field newer than the cloud's writer: its default below
        offset, found = by_name[name]
        if found != datatype:
            msg_text = f'{_WHAT}: field {name} has datatype {found}, expected {datatype}'
            raise MessageAdapterError(msg_text)
        dtype = np.dtype(order + _TYPE_CODES[datatype])
        if offset + dtype.itemsize > point_step:
            msg_text = f'{_WHAT}: field {name} at offset {offset} does not fit point_step {point_step}'
            raise MessageAdapterError(msg_text)
        columns[name] = (np.ndarray(count, dtype=dtype, buffer=data, offset=offset, strides=(point_step,))
                         if count else np.zeros(0, dtype=dtype))
    stamps = columns['place_stamp_sec'].astype(np.int64) * NS_PER_S + columns['place_stamp_nanosec']

    def stacked(names: list[str]) -> np.ndarray | None:
        return np.stack([columns[n] for n in names], axis=1) if all(n in columns for n in names) else None

    query = columns.get('query_place_id')
    candidates = make_candidates(
        columns['place_id'], columns['similarity'], stamps, stacked(['x', 'y', 'z']),
        query_place_id=int(query[0]) if query is not None and count else -1,
        orientations=stacked([f'o{a}' for a in _QUATERNION]), verified=columns.get('verified'),
        inliers=columns.get('inliers'), rotations=stacked([f'q{a}' for a in _QUATERNION]),
        translations=stacked(['tx', 'ty', 'tz']), frame_similarities=columns.get('frame_similarity'),
        sequence_lengths=columns.get('sequence_length'), base_rotations=stacked([f'bq{a}' for a in _QUATERNION]),
        base_translations=stacked(['btx', 'bty', 'btz']), variances=stacked(list(VARIANCE_FIELDS)),
        consistent=columns.get('consistent'))
    # Codes as written (a newer writer's unknown code included): the decoder reads, it does not judge.
    for name in ('verify_method', 'verify_modality', 'verify_matches'):
        if name in columns:
            candidates[name] = columns[name]
    if 'rank' in columns:
        candidates['rank'] = columns['rank']
    return candidates


def fill_candidate_pointcloud(msg: Any, candidates: np.ndarray, point_field: Any) -> Any:
    """Fill a PointCloud2 object (rclpy or rosbags; not its header) from candidates; returns it.

    ``point_field`` is the caller's ``PointField`` type, called with keyword arguments
    (rclpy's and rosbags' message classes both are). rclpy's ``uint8[]`` fields hold
    ``array.array('B')``, rosbags' hold numpy arrays: the type already there decides.
    """
    fields = candidate_pointcloud_fields(candidates)
    fields['fields'] = [point_field(name=name, offset=offset, datatype=datatype, count=count)
                        for name, offset, datatype, count in fields['fields']]
    if isinstance(msg.data, (array.array, bytes, list)):
        fields['data'] = array.array('B', fields['data'].tobytes())
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def fill_candidate_pose_array(msg: Any, pose_type: Any, positions: Any, orientations: Any) -> Any:
    """Append a ``geometry_msgs/Pose`` per candidate that has a position to a PoseArray; returns it.

    ``positions`` are (x, y, z) or None, ``orientations`` (x, y, z, w) or None, one per row
    of the candidates cloud in rank order. The array never holds a NaN (rviz2 drops a whole
    PoseArray with one non-finite pose): a row without a finite position is left out, and a
    row with a position but no finite orientation (a map built from GPS) gets the identity
    orientation. The rule for a consumer: the poses are, in order, the cloud's rows whose
    ``x``, ``y``, ``z`` are finite (``rows[np.isfinite(rows['x'])]`` of
    :func:`decode_candidate_pointcloud`); a pose's orientation is meaningful only where that
    row's ``ox``..``ow`` are finite. ``pose_type`` is the caller's ``Pose`` class, called
    with no arguments (rclpy's; rosbags' classes need their fields at construction).
    """
    for position, orientation in zip(positions, orientations, strict=True):
        point = _finite(position, 3)
        if point is None:
            continue
        pose = pose_type()
        pose.position.x, pose.position.y, pose.position.z = point
        q = pose.orientation
        q.x, q.y, q.z, q.w = _finite(orientation, 4) or (0.0, 0.0, 0.0, 1.0)
        msg.poses.append(pose)
    return msg


def _finite(values: Any, width: int) -> tuple[float, ...] | None:
    """``width`` floats of ``values``, or None when it is None or holds a NaN or an infinity."""
    if values is None:
        return None
    numbers = tuple(float(v) for v in values)
    if len(numbers) != width:
        msg = f'candidate pose: expected {width} numbers, got {len(numbers)}'
        raise MessageAdapterError(msg)
    return numbers if all(math.isfinite(v) for v in numbers) else None


def fill_pose_with_covariance(msg: Any, position: Any, orientation: Any, covariance: Any) -> Any:
    """Fill a ``geometry_msgs/PoseWithCovarianceStamped`` (not its header); returns it.

    ``position`` (x, y, z), ``orientation`` (x, y, z, w), ``covariance`` 36 finite values
    (row-major 6x6: x, y, z, rotation about x, y, z). rclpy's ``double[36]`` field holds a
    numpy array, rosbags' too; either accepts the float64 array written here.
    """
    values = np.asarray(covariance, dtype=np.float64).reshape(-1)
    if values.size != 36 or not np.isfinite(values).all():
        found = f'{values.size} values' if values.size != 36 else 'NaN or infinite values'
        message = f'pose covariance: expected 36 finite numbers (row-major 6x6), got {found}'
        raise MessageAdapterError(message)
    pose = msg.pose.pose
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in orientation)
    msg.pose.covariance = values
    return msg


def fill_loop_closure_marker(marker: Any, point_type: Any, query_position: Any, place_positions: Any, *,
                             marker_id: int, namespace: str = 'loop_closures', width_m: float = 0.15) -> Any:
    """A ``visualization_msgs/Marker`` LINE_LIST from the query to each matched place (not its header).

    One line per place position (x, y, z); ``point_type`` is the caller's
    ``geometry_msgs/Point`` class. Green, opaque, ``width_m`` wide, kept until replaced
    (lifetime 0), so successive ids draw every loop closure found.
    """
    marker.ns, marker.id = namespace, int(marker_id)
    marker.type, marker.action = type(marker).LINE_LIST, type(marker).ADD
    marker.scale.x = float(width_m)
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = 0.1, 0.9, 0.2, 1.0
    marker.pose.orientation.w = 1.0
    start = tuple(float(v) for v in query_position)
    points = []
    for place in place_positions:
        points += [point_type(x=start[0], y=start[1], z=start[2]),
                   point_type(x=float(place[0]), y=float(place[1]), z=float(place[2]))]
    marker.points = points
    return marker
