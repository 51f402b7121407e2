"""Edge cases of build-map, evaluate and run-bag on real simulated bags.

Every expected value is derived here, from the simulation, from the bytes written, or from
rosbags' own index of a file, never from the code under test: a damaged bag's readable part
from its MCAP chunk index, places by time from the greedy interval rule applied to the
simulated frame stamps, GPS positions from linear interpolation of the CSV rows written
here, and the live node's answers from the node itself, run over DDS.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.bag import BagReader, BagWriter
from fe_fusion_vpr_ros.cli import main
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.pipeline import LoopClosurePipeline, PipelineConfig
from fe_fusion_vpr_ros.recordings import GeoReference, find_topics, replay_bag
from fe_fusion_vpr_ros.sim import SimulationConfig, TraverseSimulation
from fe_fusion_vpr_ros.sim.camera import CameraModel
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrive, SimulatedDrives
from msg_adapters import encode_event_pointcloud_cdr, image_fields, navsatfix_to_fix

pytestmark = pytest.mark.slow  # every test maps simulated drives or runs the node

TINY = {'name': 'tiny', 'input': {'height': 64, 'width': 64}, 'netvlad_clusters': 8, 'fusion_channels': 32}
FAST = ['--optimization', 'eager', '--batch-size', '4']
POSE = ['--position-topic', '/ground_truth/pose']
_NS = 1_000_000_000
_INTERVAL_NS = 500_000_000  # --interval-s 0.5


@pytest.fixture(scope='module')
def traverses(simulated_drive: SimulatedDrives) -> dict[str, SimulatedDrive]:
    """One daytime drive in each bag format, with the image stamps the simulation wrote (shared, read-only)."""
    return {fmt: simulated_drive(4, 'daytime', 1, route_length=60.0, duration_s=6.0, fmt=fmt)
            for fmt in ('mcap', 'sqlite3', 'ros1')}


def _storage_file(bag: Path, suffix: str = '.mcap') -> Path:
    """The storage file of a one-file rosbag2 directory."""
    (path,) = sorted(bag.glob(f'*{suffix}'))
    return path


def _places(map_path: Path) -> list:
    database = PlaceDatabase.load(map_path, model_fingerprint=None, dimension=None)
    return database.places(np.arange(len(database)))


def _by_interval(stamps: tuple[int, ...], interval_ns: int) -> list[int]:
    """The selection rule, written out: keep a frame once ``interval_ns`` passed since the last kept one."""
    kept: list[int] = []
    for stamp in stamps:
        if not kept or stamp >= kept[-1] + interval_ns:
            kept.append(stamp)
    return kept


# ----------------------------------------------------------------------------- damaged bags
def test_a_bag_cut_short_is_refused_by_rosbags_with_an_error_naming_it(traverses: dict, tiny_model: str,
                                                                      tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """An mcap, sqlite3 or ROS 1 bag cut at 60% of its bytes: rosbags 0.11 cannot open it at all.

    (The mcap and ROS 1 readers locate messages through the index at the end of the file,
    and SQLite finds the database malformed, so there is nothing to read "up to where it
    breaks"; the error must name the file, and no map is left.)
    """
    cuts = []
    for source in (_storage_file(traverses['mcap'].bag), _storage_file(traverses['sqlite3'].bag, '.db3'),
                   traverses['ros1'].bag):
        data = source.read_bytes()
        cut = tmp_path / f'cut{source.suffix}'
        cut.write_bytes(data[:len(data) * 6 // 10])
        cuts.append(cut)
    for cut in cuts:
        out = tmp_path / f'map_{cut.suffix[1:]}'
        assert main(['build-map', str(cut), '--out', str(out), '--model', tiny_model, *POSE, *FAST]) == 2
        err = capsys.readouterr().err
        assert f'bag {cut}: cannot open' in err and 'ReaderError' in err, err
        assert not out.exists()


def test_a_bag_damaged_at_60_percent_is_mapped_up_to_the_damage(traverses: dict, tiny_model: str, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Bytes 60-70% of an mcap zeroed (its index intact): the chunks before the damage are mapped.

    Expected from rosbags' chunk index of the intact file: the reader merges chunks by
    time, so every message logged before the first damaged chunk's start S is read and
    nothing after; the map then holds exactly the full map's places stamped before S.
    """
    from rosbags.rosbag2.storage_mcap import McapReader

    intact = _storage_file(traverses['mcap'].bag)
    data = bytearray(intact.read_bytes())
    start, stop = len(data) * 6 // 10, len(data) * 7 // 10
    data[start:stop] = bytes(stop - start)
    damaged = tmp_path / 'damaged.mcap'
    damaged.write_bytes(bytes(data))

    topics = ('/dvs/image_raw', '/dvs/events', '/ground_truth/pose')
    reader = McapReader(intact)
    reader.open()
    try:
        wanted = {channel.id for channel in reader.channels.values() if channel.topic in topics}
        first_damaged = min(chunk.message_start_time for chunk in reader.chunks
                            if chunk.chunk_start_offset + chunk.chunk_length > start
                            and chunk.chunk_start_offset < stop and wanted & set(chunk.channel_count))
    finally:
        reader.close()
    with BagReader(intact) as bag:
        readable = [m.timestamp_ns for m in bag.messages(list(topics)) if m.timestamp_ns < first_damaged]

    common = ['--model', tiny_model, '--interval-s', '0.5', *POSE, *FAST]
    assert main(['build-map', str(intact), '--out', str(tmp_path / 'full'), *common]) == 0
    capsys.readouterr()
    assert main(['build-map', str(damaged), '--out', str(tmp_path / 'part'), *common]) == 0
    summary = capsys.readouterr().out
    full = [p.stamp_ns for p in _places(tmp_path / 'full')]
    part = [p.stamp_ns for p in _places(tmp_path / 'part')]
    assert 0 < len(part) < len(full)
    assert part == [stamp for stamp in full if stamp < first_damaged]
    assert f'stopped after {len(readable)} messages, the last logged at {max(readable)} ns' in summary, summary
    assert str(damaged) in summary and 'ReaderError' in summary


# ----------------------------------------------------------------------------- no positions
def test_a_map_without_positions_is_built_by_time_and_evaluate_says_it_needs_positions(
        traverses: dict, tiny_model: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    traverse = traverses['mcap']
    bare = tmp_path / 'bare.mcap'  # the camera alone: images and events, no position topic
    with BagReader(traverse.bag) as reader, BagWriter(bare, 'mcap') as writer:
        kinds = reader.topics
        connections = {topic: writer.add_topic(topic, kinds[topic]) for topic in ('/dvs/image_raw', '/dvs/events')}
        for message in reader.messages(list(connections)):
            writer.write(connections[message.topic], message.timestamp_ns, message.data)
    common = ['--model', tiny_model, '--interval-s', '0.5', *FAST]
    assert main(['build-map', str(bare), '--out', str(tmp_path / 'map'), *common]) == 0
    summary = capsys.readouterr().out
    places = _places(tmp_path / 'map')
    expected = _by_interval(traverse.stamps_ns, _INTERVAL_NS)
    assert [p.stamp_ns for p in places] == expected
    assert all(p.position is None and p.latitude is None for p in places)
    assert f'{len(expected)} places from {len(traverse.stamps_ns)} images ({len(expected)} without position' in summary
    database = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None)
    assert database.reference_frame.get('enu_origin') is None

    # A query with no positions, and one with GPS positions: either way the map is what lacks them.
    for query in (['evaluate', str(bare)], ['evaluate', str(traverse.bag), '--position-topic', '/gps/fix']):
        out = tmp_path / f'eval{len(query)}'
        assert main([*query, '--map', str(tmp_path / 'map'), '--out', str(out), *common]) == 2
        err = capsys.readouterr().err
        assert 'has no place positions' in err and 'evaluate needs positions' in err, err
        assert not out.exists()


# ----------------------------------------------------------------------------- offline == node
@pytest.mark.parametrize('optimization', ['eager', 'fp32_frozen'])
def test_build_map_stores_the_descriptors_the_node_pipeline_computes(traverses: dict, tiny_model: str,
                                                                     tmp_path: Path, optimization: str) -> None:
    """Same bag, same settings: build-map (batches of 4) and LoopClosurePipeline.process (one at a time)."""
    bag = traverses['mcap'].bag
    assert main(['build-map', str(bag), '--out', str(tmp_path / 'map'), '--model', tiny_model, '--interval-s', '0.5',
                 *POSE, '--optimization', optimization, '--batch-size', '4']) == 0
    offline = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None)

    pipeline = LoopClosurePipeline(PipelineConfig(model=tiny_model, optimization=optimization,
                                                  keyframe_interval_s=0.5), live_poses=True)
    with BagReader(bag) as reader:
        topics = find_topics(bag, reader.topics, position='/ground_truth/pose')
    for keyframe in replay_bag(bag, pipeline.ingestion, topics, reference=GeoReference()):
        pipeline.process(keyframe)
    node = pipeline.database

    assert len(node) == len(offline) >= 10
    assert node.stamps_ns.tolist() == offline.stamps_ns.tolist()
    # Stored vectors, straight from the exact (IndexFlatIP) FAISS indexes.
    node_vectors = node._index.reconstruct_n(0, len(node))
    offline_vectors = offline._index.reconstruct_n(0, len(offline))
    np.testing.assert_allclose(np.linalg.norm(offline_vectors, axis=1), 1.0, atol=1e-5)
    cosines = np.sum(node_vectors * offline_vectors, axis=1) / (
        np.linalg.norm(node_vectors, axis=1) * np.linalg.norm(offline_vectors, axis=1))
    assert cosines.min() > 0.999, cosines
    # And by retrieval: each node descriptor finds its own place first in the offline map.
    results = offline.search(node_vectors, k=1)
    assert [int(r.ids[0]) for r in results] == list(range(len(node)))
    assert min(float(r.similarities[0]) for r in results) > 0.999


# ----------------------------------------------------------------------------- CSV positions
def _csv_from_bag(bag: Path, path: Path) -> list[tuple[int, float, float]]:
    """``stamp,lat,lon`` rows (seconds, exact to the nanosecond, UTC) of the bag's NavSatFix messages."""
    rows = []
    with BagReader(bag) as reader:
        for message in reader.messages(['/gps/fix']):
            fix = navsatfix_to_fix(reader.deserialize(message))
            if fix is not None:
                rows.append((fix.stamp_ns, fix.latitude, fix.longitude))
    lines = [f'{stamp // _NS}.{stamp % _NS:09d},{lat!r},{lon!r}' for stamp, lat, lon in rows]
    path.write_text('stamp,lat,lon\n' + '\n'.join(lines) + '\n')
    return rows


def test_csv_positions_give_the_map_an_enu_origin_and_queries_land_in_it(traverses: dict, tiny_model: str,
                                                                        tmp_path: Path) -> None:
    bag = traverses['mcap'].bag
    csv_path = tmp_path / 'traverse.csv'
    rows = _csv_from_bag(bag, csv_path)
    stamps = np.array([r[0] for r in rows])
    latitudes, longitudes = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
    common = ['--model', tiny_model, '--gps', str(csv_path), *FAST]
    assert main(['build-map', str(bag), '--out', str(tmp_path / 'map'), '--spacing-m', '3', *common]) == 0
    database = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None)
    origin = database.reference_frame['enu_origin']
    assert database.reference_frame['frame_id'] == 'enu'
    # The origin is the earliest fix of the file.
    first = int(np.argmin(stamps))
    assert origin['latitude'] == pytest.approx(latitudes[first], abs=1e-12)
    assert origin['longitude'] == pytest.approx(longitudes[first], abs=1e-12)
    places = database.places(np.arange(len(database)))
    assert len(places) >= 3
    for place in places:
        if stamps.min() <= place.stamp_ns <= stamps.max():
            # Linear interpolation between the two CSV rows around the stamp (~1 cm = 1e-7 deg).
            assert place.position is not None
            assert place.latitude == pytest.approx(np.interp(place.stamp_ns, stamps, latitudes), abs=1e-7)
            assert place.longitude == pytest.approx(np.interp(place.stamp_ns, stamps, longitudes), abs=1e-7)
        else:
            assert place.position is None  # outside the file's span: no position
    positioned = np.array([p.position for p in places if p.position is not None])
    assert len(positioned) >= 3
    assert np.linalg.norm(np.diff(positioned, axis=0), axis=1).min() >= 3.0  # the spacing rule
    assert main(['evaluate', '--map', str(tmp_path / 'map'), str(bag), '--out', str(tmp_path / 'eval'),
                 '--spacing-m', '3', '--radius-m', '1', *common]) == 0
    results = json.loads((tmp_path / 'eval' / 'results.json').read_text())['results'][bag.name]
    assert results['recall@1'] == 1.0 and results['queries'] == len(positioned)


# ----------------------------------------------------------------------------- run-bag == vpr_node over DDS
IMAGE_TOPIC, EVENT_TOPIC = '/edge/image', '/edge/events'


def _pointcloud_bag(path: Path, camera: CameraModel | None = None) -> list[int]:
    """A small camera's images and one PointCloud2 of events per frame interval; returns the image stamps.

    The events of frame i (stamps in (t_{i-1}, t_i]) are logged just before image i, as a
    driver publishing per frame would. ``camera``: 120 x 90 px unless given.
    """
    camera = camera or CameraModel(width=120, height=90, focal_px=84.0, cx=59.5, cy=44.5)
    simulation = TraverseSimulation(3, 'daytime', 1, route_length=60.0,
                                    config=SimulationConfig(frame_rate_hz=10.0, duration_s=4.0, camera=camera))
    stamps = []
    with BagWriter(path, 'mcap') as bag:
        types = bag.typestore.types
        images = bag.add_topic(IMAGE_TOPIC, 'sensor_msgs/msg/Image')
        events = bag.add_topic(EVENT_TOPIC, 'sensor_msgs/msg/PointCloud2')
        for frame in simulation:
            if len(frame.events):
                bag.write(events, frame.stamp_ns,
                          encode_event_pointcloud_cdr(frame.events, stamp_ns=frame.stamp_ns, frame_id='dvs'))
            stamp = types['builtin_interfaces/msg/Time'](sec=frame.stamp_ns // _NS, nanosec=frame.stamp_ns % _NS)
            header = types['std_msgs/msg/Header'](stamp=stamp, frame_id='dvs')
            bag.write_message(images, frame.stamp_ns,
                              types['sensor_msgs/msg/Image'](header=header, **image_fields(frame.image, 'mono8')))
            stamps.append(frame.stamp_ns)
    return stamps


@pytest.mark.usefixtures('torch_threads_restored')  # run-bag in this process applies torch_threads
def test_run_bag_writes_what_vpr_node_publishes_over_dds(tmp_path: Path, ros_domain: int) -> None:
    """The bag's raw records published into a running vpr_node; its ``~/candidates`` == run-bag's lines.

    Exact equality holds because nothing the node's clock decides changes a keyframe here:
    each events message is published before its image and each image before the next
    events message (which completes its frame), with pauses so the node's executor takes
    them in that order and its worker is idle when the next keyframe comes (no keyframe
    dropped); the last frame is released by ``max_latency_s`` on the node's clock, where
    run-bag flushes it at the end of the bag. Keyframes follow image time only (no
    positions), so both select the same stamps from the same bytes.
    """
    rclpy = pytest.importorskip('rclpy')
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image, PointCloud2
    from test_vpr_node_dds import NodeProcess, _spin

    from fe_fusion_vpr_ros.network import build_model, save_checkpoint
    from msg_adapters import decode_candidate_pointcloud

    bag = tmp_path / 'camera.mcap'
    stamps = _pointcloud_bag(bag)
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, build_model(TINY, seed=0))
    parameters = {'checkpoint': checkpoint, 'optimization': 'eager', 'torch_threads': 1, 'keyframe_interval_s': 0.3,
                  'exclude_recent_s': 0.0, 'k': 3, 'max_latency_s': 1.0}
    run_bag = [item for name, value in parameters.items() for item in ('-p', f'{name}:={value}')]
    assert main(['run-bag', str(bag), '--out', str(tmp_path / 'run.jsonl'), *run_bag]) == 0
    records = [json.loads(line) for line in (tmp_path / 'run.jsonl').read_text().splitlines()]
    assert [r['stamp_ns'] for r in records] == _by_interval(tuple(stamps), 300_000_000)

    node = NodeProcess({**parameters, 'image_topic': IMAGE_TOPIC, 'event_topic': EVENT_TOPIC})
    context = rclpy.Context()
    rclpy.init(context=context)
    clouds: list[PointCloud2] = []
    try:
        node.wait_for('vpr_node ready', timeout_s=60)
        client = rclpy.create_node('edge_feed', context=context)
        publishers = {IMAGE_TOPIC: client.create_publisher(Image, IMAGE_TOPIC, qos_profile_sensor_data),
                      EVENT_TOPIC: client.create_publisher(PointCloud2, EVENT_TOPIC, qos_profile_sensor_data)}
        client.create_subscription(PointCloud2, '/vpr_node/candidates', clouds.append, 100)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(client)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (
                all(p.get_subscription_count() for p in publishers.values())
                and client.count_publishers('/vpr_node/candidates')):
            _spin(executor, 0.1)
        assert all(p.get_subscription_count() for p in publishers.values()), 'node subscriptions not discovered'
        _spin(executor, 0.5)  # let the node's side of the match settle before the first record
        with BagReader(bag) as reader:
            for message in reader.messages():
                publishers[message.topic].publish(bytes(message.data))  # the recorded CDR bytes, as recorded
                _spin(executor, 0.03 if message.topic == EVENT_TOPIC else 0.1)
        deadline = time.monotonic() + 15
        while len(clouds) < len(records) and time.monotonic() < deadline:
            _spin(executor, 0.1)
        _spin(executor, 0.3)  # nothing more may come
        client.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        returncode = node.stop()
    assert returncode == 0, node.output

    published = []
    for cloud in clouds:
        rows = decode_candidate_pointcloud(cloud)
        published.append((cloud.header.stamp.sec * _NS + cloud.header.stamp.nanosec, rows['place_id'].tolist(),
                          rows['similarity'].tolist()))
    assert [p[0] for p in published] == [r['stamp_ns'] for r in records], node.output
    assert [p[1] for p in published] == [[c['place_id'] for c in r['candidates']] for r in records]
    for (_, _, similarities), record in zip(published, records, strict=True):
        np.testing.assert_allclose(similarities, [c['similarity'] for c in record['candidates']], atol=1e-4)
    assert sum(bool(r['candidates']) for r in records) == len(records) - 1  # all but the first found places


# ----------------------------------------------------------------------------- frames under 64 px
def test_build_map_maps_frames_too_small_for_features_without_them_as_the_node_does(
        tiny_model: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A 56 x 42 camera: every frame is under the 64 px ORB needs for verification features.

    The node describes and searches such keyframes, counts ``failed_feature_extractions``
    and goes on; build-map (features on, the default) must do the same, not fail: the same
    places (one per 0.5 s of image time, no positions), every one without features, and
    its summary says how many.
    """
    bag = tmp_path / 'small.mcap'
    stamps = _pointcloud_bag(bag, CameraModel(width=56, height=42, focal_px=39.0, cx=27.5, cy=20.5))
    capsys.readouterr()
    assert main(['build-map', str(bag), '--out', str(tmp_path / 'map'), '--model', tiny_model, '--interval-s', '0.5',
                 *FAST]) == 0
    expected = _by_interval(tuple(stamps), _INTERVAL_NS)
    assert f'{len(expected)} without verification features' in capsys.readouterr().out
    offline = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None)
    assert offline.stamps_ns.tolist() == expected and len(expected) >= 5
    assert offline.places_with_features == 0

    pipeline = LoopClosurePipeline(PipelineConfig(model=tiny_model, optimization='eager', keyframe_interval_s=0.5,
                                                  exclude_recent_s=0.0))
    with BagReader(bag) as reader:
        topics = find_topics(bag, reader.topics)
    results = [pipeline.process(keyframe)
               for keyframe in replay_bag(bag, pipeline.ingestion, topics, reference=GeoReference())]
    assert pipeline.database.stamps_ns.tolist() == expected
    assert pipeline.stats.failed_feature_extractions == len(expected) and pipeline.stats.failed_queries == 0
    assert not any(r.verification_ran for r in results) and all(r.candidates for r in results[1:])
    node_vectors = pipeline.database._index.reconstruct_n(0, len(expected))
    offline_vectors = offline._index.reconstruct_n(0, len(expected))
    assert np.sum(node_vectors * offline_vectors, axis=1).min() > 0.999  # the same descriptors, as for large frames


def test_a_gps_offset_for_a_bag_whose_positions_are_odometry_is_refused(traverses: dict, tiny_model: str,
                                                                        tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    bag = traverses['mcap'].bag
    for command in (['build-map', str(bag), '--out', str(tmp_path / 'map'), '--model', tiny_model, *FAST],
                    ['run-bag', str(bag), '--out', str(tmp_path / 'run.jsonl')]):
        assert main([*command, '--position-topic', '/ground_truth/pose', '--gps-offset-s', f'{bag}=2']) == 2
        err = capsys.readouterr().err
        assert f'--gps-offset-s {bag}=2: its positions come from /ground_truth/pose' in err, err
        assert 'a GPS offset needs GPS fixes' in err
    assert not (tmp_path / 'map').exists() and not (tmp_path / 'run.jsonl').exists()


def _reframed(bag: Path, path: Path, frame_id: str) -> Path:
    """A copy of ``bag`` whose pose topic names ``frame_id`` (the images, events and poses as they were)."""
    with BagReader(bag) as reader, BagWriter(path, 'mcap') as writer:
        kinds = reader.topics
        connections = {topic: writer.add_topic(topic, kinds[topic])
                       for topic in ('/dvs/image_raw', '/dvs/events', '/ground_truth/pose')}
        for message in reader.messages(list(connections)):
            if message.topic == '/ground_truth/pose':
                pose = reader.deserialize(message)
                pose.header.frame_id = frame_id
                writer.write_message(connections[message.topic], message.timestamp_ns, pose)
            else:
                writer.write(connections[message.topic], message.timestamp_ns, message.data)
    return path


def test_build_map_records_the_frame_of_the_pose_topic_with_the_bag_as_the_session_of_an_odometry_frame(
        traverses: dict, tiny_model: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 20: a map built from odometry in odom recorded 'map', and was served later as that."""
    bag = traverses['mcap'].bag  # its poses name 'map' (the simulator's)
    odom = _reframed(bag, tmp_path / 'drive_odom.mcap', 'odom')
    common = ['--model', tiny_model, '--interval-s', '0.5', *FAST, *POSE]
    assert main(['build-map', str(odom), '--out', str(tmp_path / 'odom_map'), *common]) == 0
    database = PlaceDatabase.load(tmp_path / 'odom_map', model_fingerprint=None, dimension=None)
    assert database.reference_frame == {'frame_id': 'odom', 'session': 'drive_odom.mcap', 'enu_origin': None}
    assert main(['build-map', str(bag), '--out', str(tmp_path / 'map_map'), *common]) == 0
    database = PlaceDatabase.load(tmp_path / 'map_map', model_fingerprint=None, dimension=None)
    assert database.reference_frame == {'frame_id': 'map', 'enu_origin': None}  # persistent: no session
    capsys.readouterr()
    # Bags whose poses name two frames cannot share one map's name: refused, nothing written.
    assert main(['build-map', str(bag), str(odom), '--out', str(tmp_path / 'mixed'), *common]) == 2
    err = capsys.readouterr().err
    assert f"the positions of these bags are in different frames ({bag.name}: 'map', drive_odom.mcap: 'odom')" in err
    assert not (tmp_path / 'mixed').exists()
