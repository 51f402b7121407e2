"""LoopClosurePipeline without DDS: rclpy message objects from a simulated loop driven twice.

The messages are the ones the node receives (sensor_msgs Image, PointCloud2 events built with
msg_adapters and serialized by rclpy as a ``raw=True`` subscription hands them over,
nav_msgs Odometry), converted at the boundary exactly as the node's callbacks do, so
everything from decoding to the map is exercised. A small network config (64x64 input) and
real checkpoints keep it fast.
"""

from __future__ import annotations

import array
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image, PointCloud2, PointField

from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.errors import ConfigError, FeFusionVprError
from fe_fusion_vpr_ros.network import build_model, save_checkpoint
from fe_fusion_vpr_ros.pipeline import (
    Keyframe,
    LoopClosurePipeline,
    NewestKeyframeWorker,
    PipelineConfig,
    PipelineError,
)
from fe_fusion_vpr_ros.sim import SimulationConfig, TraverseSimulation
from msg_adapters import (
    NS_PER_S,
    event_pointcloud_fields,
    fill_image,
    message_to_gray,
    pose_message_to_pose,
    stamp_to_ns,
)

pytestmark = pytest.mark.slow  # all but the config check drive the simulated lap (15 s to simulate)

TINY_MODEL = {'name': 'tiny', 'input': {'height': 64, 'width': 64}, 'netvlad_clusters': 8, 'fusion_channels': 32}
LAP_OFFSET_NS = 40_000_000_000  # the second lap starts 40 s after the first
_NS = NS_PER_S
# A pipeline built here with torch_threads sets torch's threads, as the node's process wants.
pytestmark = pytest.mark.usefixtures('torch_threads_restored')


def _time(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // _NS, nanosec=stamp_ns % _NS)


def image_msg(image: np.ndarray, stamp_ns: int) -> Image:
    msg = fill_image(Image(), image, 'mono8')
    msg.header.stamp, msg.header.frame_id = _time(stamp_ns), 'dvs'
    return msg


def events_msg(events: np.ndarray, stamp_ns: int) -> PointCloud2:
    fields = event_pointcloud_fields(events, stamp_ns=stamp_ns)
    msg = PointCloud2(height=fields['height'], width=fields['width'], is_bigendian=False,
                      point_step=fields['point_step'], row_step=fields['row_step'], is_dense=True)
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields['fields']]
    msg.data = array.array('B', fields['data'].tobytes())
    msg.header.stamp, msg.header.frame_id = _time(stamp_ns), 'dvs'
    return msg


def odometry_msg(x: float, y: float, stamp_ns: int, heading: float | None = None) -> Odometry:
    """Odometry at (x, y), with a yaw-only orientation when ``heading`` (rad from x) is given."""
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id = _time(stamp_ns), 'map'
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(x), float(y)
    if heading is not None:
        q = msg.pose.pose.orientation
        q.z, q.w = math.sin(heading / 2), math.cos(heading / 2)
    return msg


def feed_image(pipeline: LoopClosurePipeline, msg: object, now_ns: int) -> list[Keyframe]:
    """What vpr_node's image callback does (without the logging)."""
    with pipeline.ingestion.ingesting('images'):
        return pipeline.ingestion.add_image(message_to_gray(msg), stamp_to_ns(msg.header.stamp), now_ns=now_ns)


def feed_events(pipeline: LoopClosurePipeline, msg: PointCloud2, now_ns: int) -> list[Keyframe]:
    """What vpr_node's raw event callback does: the serialized bytes go to the pipeline."""
    with pipeline.ingestion.ingesting('events'):
        return pipeline.ingestion.add_events(serialize_message(msg), 'sensor_msgs/msg/PointCloud2', now_ns=now_ns)


def feed_odometry(pipeline: LoopClosurePipeline, msg: object) -> list[Keyframe]:
    with pipeline.ingestion.ingesting('odometry'):
        pose = pose_message_to_pose(msg)
        return pipeline.ingestion.add_pose(pose.stamp_ns, pose.position, pose.orientation)


@pytest.fixture(scope='module')
def lap() -> list:
    """One 60 m loop at 5 frames/s (about 24 s, with a stop), simulated once."""
    return list(TraverseSimulation(3, 'daytime', 1, route_length=60.0,
                                   config=SimulationConfig(frame_rate_hz=5.0)))


@pytest.fixture(scope='module')
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp('checkpoints')
    paths = folder / 'a.pt', folder / 'b.pt'
    for seed, path in enumerate(paths):
        save_checkpoint(path, build_model(TINY_MODEL, seed=seed))
    return paths


def make_pipeline(checkpoint: Path, *, live_poses: bool = True, **settings: object) -> LoopClosurePipeline:
    values = {'checkpoint': str(checkpoint), 'optimization': 'eager', 'torch_threads': 1,
              'exclude_recent_s': 20.0, 'max_pose_gap_s': 0.2, **settings}
    return LoopClosurePipeline(PipelineConfig(**values), live_poses=live_poses)


def drive(pipeline: LoopClosurePipeline, frames: list, offset_ns: int = 0, odometry: bool = True,
          headings: bool = False) -> list:
    """Feed frames as the node would (events, odometry, image, poll) and process every keyframe.

    With ``headings`` the odometry carries each frame's heading as its orientation.
    """
    results = []
    for frame in frames:
        stamp = frame.stamp_ns + offset_ns
        events = frame.events.copy()
        events['t'] += offset_ns
        keyframes = feed_events(pipeline, events_msg(events, stamp), now_ns=stamp)
        if odometry:
            keyframes += feed_odometry(pipeline, odometry_msg(frame.x, frame.y, stamp,
                                                              frame.heading if headings else None))
        keyframes += feed_image(pipeline, image_msg(frame.image, stamp), now_ns=stamp)
        keyframes += pipeline.ingestion.poll(stamp + 10_000_000)
        results += [(keyframe, pipeline.process(keyframe)) for keyframe in keyframes]
    return results


def test_keyframes_follow_interval_and_travel_and_a_revisit_finds_the_first_lap(lap: list,
                                                                                checkpoints: tuple) -> None:
    pipeline = make_pipeline(checkpoints[0], keyframe_interval_s=1.0, min_travel_m=1.0, k=3)
    first = drive(pipeline, lap)
    stamps = np.array([keyframe.stamp_ns for keyframe, _ in first])
    assert np.diff(stamps).min() >= _NS  # one keyframe per second at most
    positions = np.array([keyframe.position[:2] for keyframe, _ in first])
    assert np.linalg.norm(np.diff(positions, axis=0), axis=1).min() >= 1.0  # the stop adds no keyframes
    assert len(first) < len(lap) / 5 and len(pipeline.database) == len(first)
    for keyframe, result in first:  # recent places never fill the k slots
        assert all(abs(c.stamp_ns - keyframe.stamp_ns) > 20 * _NS for c in result.candidates)

    second = drive(pipeline, lap, offset_ns=LAP_OFFSET_NS)
    matched = 0
    for keyframe, result in second:
        assert result.candidates and all(abs(c.stamp_ns - keyframe.stamp_ns) > 20 * _NS for c in result.candidates)
        best = result.candidates[0]
        similarities = [c.similarity for c in result.candidates]
        assert similarities == sorted(similarities, reverse=True)
        matched += np.linalg.norm(np.subtract(best.position[:2], keyframe.position[:2])) < 2.0
    assert matched >= 0.9 * len(second), f'{matched} of {len(second)} revisits matched the first lap'
    stats = pipeline.stats
    assert stats.queries == stats.keyframes == len(first) + len(second) == stats.map_size
    assert stats.rejected_images == stats.rejected_events == 0 and stats.last_latency_s > 0


def test_bad_messages_are_counted_and_skipped(lap: list, checkpoints: tuple) -> None:
    pipeline = make_pipeline(checkpoints[0])
    bad_image = image_msg(lap[1].image, lap[1].stamp_ns)
    bad_image.encoding = 'no_such_encoding'
    bad_cloud = events_msg(lap[1].events, lap[1].stamp_ns)
    bad_cloud.fields = bad_cloud.fields[:2]  # x, y only
    bad_odometry = odometry_msg(float('nan'), 0.0, lap[1].stamp_ns)
    for feed, msg in ((feed_image, bad_image), (feed_events, bad_cloud),
                      (feed_odometry, bad_odometry), (feed_odometry, Image())):
        with pytest.raises(FeFusionVprError):
            feed(pipeline, msg, 0) if feed != feed_odometry else feed(pipeline, msg)
    small = image_msg(lap[2].image[:100, :100].copy(), lap[2].stamp_ns)
    drive(pipeline, lap[:4])
    with pytest.raises(PipelineError, match='100x100'):
        feed_image(pipeline, small, now_ns=0)
    results = drive(pipeline, lap[4:12], odometry=False)
    stats = pipeline.stats
    assert (stats.rejected_images, stats.rejected_events, stats.rejected_odometry) == (2, 1, 2)
    assert stats.images == 12 and stats.keyframes >= 2 and results
    assert all(keyframe.position is None for keyframe, _ in results)  # no odometry: positions unknown


def test_saved_map_loads_and_a_map_of_another_network_is_refused(lap: list, checkpoints: tuple,
                                                                tmp_path: Path) -> None:
    map_path = tmp_path / 'map'
    pipeline = make_pipeline(checkpoints[0], save_map_path=str(map_path))
    drive(pipeline, lap[:30])
    pipeline.save_map()
    loaded = PlaceDatabase.load(map_path, model_fingerprint=pipeline.extractor.fingerprint,
                                dimension=pipeline.extractor.descriptor_dim)
    assert len(loaded) == len(pipeline.database) > 0
    assert loaded.places([0])[0].position is not None

    localize = make_pipeline(checkpoints[0], map_mode='localize', map_path=str(map_path))
    results = drive(localize, lap[:30], offset_ns=LAP_OFFSET_NS)
    assert len(localize.database) == len(loaded) and all(r.added_place_id is None for _, r in results)
    with pytest.raises(PipelineError, match='localize'):
        localize.save_map(str(tmp_path / 'other'))
    with pytest.raises(PipelineError, match='fingerprint'):
        make_pipeline(checkpoints[1], map_mode='localize', map_path=str(map_path))
    with pytest.raises(PipelineError, match='no such place database'):
        make_pipeline(checkpoints[0], map_path=str(tmp_path / 'missing'))


def test_config_is_validated_and_only_dynamic_settings_change(checkpoints: tuple) -> None:
    for bad in ({'map_mode': 'mapping'}, {'k': 0}, {'k': True}, {'keyframe_interval_s': -1.0},
                {'min_similarity': 2.0}, {'map_mode': 'localize'}, {'optimization': 'fast'},
                {'index_type': 'ivfpq'}, {'exclude_recent_s': float('nan')}, {'seed': 'one'}):
        with pytest.raises(FeFusionVprError):
            PipelineConfig(**bad)
    assert PipelineConfig(keyframe_interval_s=2).keyframe_interval_s == 2.0  # ints are accepted as floats
    pipeline = make_pipeline(checkpoints[0])
    assert pipeline.reconfigure(k=7, min_similarity=0.5).k == 7
    with pytest.raises(ConfigError, match='read-only'):
        pipeline.reconfigure(map_mode='localize')
    with pytest.raises(ConfigError):
        pipeline.reconfigure(k=-1)
    assert pipeline.config.k == 7


def test_worker_keeps_the_newest_keyframe_and_counts_the_dropped(lap: list, checkpoints: tuple) -> None:
    pipeline = make_pipeline(checkpoints[0], keyframe_interval_s=0.2)
    keyframes = []
    for frame in lap[:12]:
        keyframes += feed_events(pipeline, events_msg(frame.events, frame.stamp_ns), now_ns=frame.stamp_ns)
        keyframes += feed_image(pipeline, image_msg(frame.image, frame.stamp_ns), now_ns=frame.stamp_ns)
    results, errors = [], []
    gate = threading.Event()

    def slow_process(keyframe: object) -> object:
        gate.wait(10)
        return pipeline.process(keyframe)

    worker = NewestKeyframeWorker(slow_process, results.append, errors.append)
    for keyframe in keyframes:
        worker.submit(keyframe)
    gate.set()
    deadline = time.monotonic() + 30
    while not worker.idle() and time.monotonic() < deadline:
        time.sleep(0.01)
    worker.stop()
    assert len(keyframes) >= 5 and not errors
    assert worker.dropped + len(results) == len(keyframes) and worker.dropped >= len(keyframes) - 2
    assert results[-1].stamp_ns == keyframes[-1].stamp_ns  # the newest one is never dropped


def test_compressed_images_feed_the_same_keyframes(lap: list, checkpoints: tuple) -> None:
    import cv2
    from sensor_msgs.msg import CompressedImage

    pipeline = make_pipeline(checkpoints[0], keyframe_interval_s=0.4)
    keyframes = []
    for frame in lap[:10]:
        keyframes += feed_events(pipeline, events_msg(frame.events, frame.stamp_ns), now_ns=frame.stamp_ns)
        _, png = cv2.imencode('.png', frame.image)
        msg = CompressedImage(format='mono8; png compressed', data=array.array('B', png.tobytes()))
        msg.header.stamp = _time(frame.stamp_ns)
        keyframes += feed_image(pipeline, msg, now_ns=frame.stamp_ns)
    assert len(keyframes) >= 3 and pipeline.stats.rejected_images == 0
    by_stamp = {frame.stamp_ns: frame for frame in lap}
    for keyframe in keyframes:  # png is lossless: the very pixels of the raw image
        np.testing.assert_allclose(keyframe.gray, by_stamp[keyframe.stamp_ns].image / 255.0, atol=1e-6)


def test_one_odd_first_image_does_not_lock_the_sensor_size(lap: list, checkpoints: tuple) -> None:
    """Issue 12: a well-formed 1x1 image sent first used to reject every real image after it."""
    pipeline = make_pipeline(checkpoints[0], keyframe_interval_s=0.2, live_poses=False)
    feed_image(pipeline, image_msg(np.zeros((1, 1), dtype=np.uint8), lap[0].stamp_ns - 1), now_ns=0)
    keyframes, rejected = [], 0
    for frame in lap[:12]:
        keyframes += feed_events(pipeline, events_msg(frame.events, frame.stamp_ns), now_ns=frame.stamp_ns)
        try:
            keyframes += feed_image(pipeline, image_msg(frame.image, frame.stamp_ns), now_ns=frame.stamp_ns)
        except PipelineError:
            rejected += 1
    stats = pipeline.stats
    assert rejected == 2 and stats.rejected_images == 2 and stats.resolution_changes == 1
    real = [k for k in keyframes if k.gray.shape == lap[0].image.shape]
    assert len(real) >= 3 and len(keyframes) - len(real) <= 1  # at most the odd frame itself
    with pytest.raises(PipelineError, match='1x1 pixels'):  # one odd frame later is rejected, not followed
        feed_image(pipeline, image_msg(np.zeros((1, 1), dtype=np.uint8), lap[12].stamp_ns), now_ns=0)


def test_an_event_camera_without_frames_gets_event_frames_on_a_fixed_period(lap: list, tmp_path: Path) -> None:
    """Issue 12: event_only models need no image topic; frames follow event time."""
    checkpoint = tmp_path / 'event_only.pt'
    save_checkpoint(checkpoint, build_model({**TINY_MODEL, 'modalities': ['event']}, seed=0))
    height, width = lap[0].image.shape
    period_ns = 200_000_000
    pipeline = make_pipeline(checkpoint, event_frame_period_s=0.2, keyframe_interval_s=0.2, live_poses=False,
                             sensor_width=width, sensor_height=height)
    keyframes = []
    for frame in lap[:20]:
        keyframes += feed_events(pipeline, events_msg(frame.events, frame.stamp_ns), now_ns=frame.stamp_ns)
    keyframes += pipeline.ingestion.poll(lap[19].stamp_ns + 10**9)
    assert len(keyframes) >= 10
    assert all(k.stamp_ns % period_ns == 0 and k.gray.shape == (height, width) and not k.gray.any()
               for k in keyframes)
    events = np.concatenate([frame.events for frame in lap[:20]])
    for keyframe in keyframes[1:]:  # (the first period starts at the first event message)
        expected = np.count_nonzero((events['t'] > keyframe.stamp_ns - period_ns) & (events['t'] <= keyframe.stamp_ns))
        assert keyframe.event_frame.event_count == expected
    result = pipeline.process(keyframes[-1])
    assert result.added_place_id is not None
    blind = make_pipeline(checkpoint, event_frame_period_s=0.2, live_poses=False)  # point clouds carry no size
    with pytest.raises(PipelineError, match='set sensor_width and sensor_height'):
        feed_events(blind, events_msg(lap[0].events, lap[0].stamp_ns), now_ns=0)


def test_a_growing_slam_map_becomes_approximate_in_the_background(lap: list, checkpoints: tuple) -> None:
    """Issue 14: past index_upgrade_places the exact map is rebuilt as HNSW while queries go on."""
    pipeline = make_pipeline(checkpoints[0], keyframe_interval_s=0.2, index_upgrade_places=8)
    first = drive(pipeline, lap)
    pipeline._upgrade.join(30)  # the test waits; the pipeline never does
    assert pipeline.database.index_spec.kind == 'hnsw' and pipeline.stats.index_upgrades == 1
    second = drive(pipeline, lap, offset_ns=LAP_OFFSET_NS)
    assert len(pipeline.database) == len(first) + len(second)
    for keyframe, result in second:  # the exclusion window still applies on the new index
        assert all(abs(c.stamp_ns - keyframe.stamp_ns) > 20 * _NS for c in result.candidates)
    assert sum(bool(result.candidates) for _, result in second) >= 0.9 * len(second)
