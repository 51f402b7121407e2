"""Keyframes replayed from real simulated bags through the node's ingestion: frames, event frames, poses, spacing."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.bag import BagError
from fe_fusion_vpr_ros.bag.reader import BagReader
from fe_fusion_vpr_ros.pipeline import Keyframe, PipelineConfig
from fe_fusion_vpr_ros.recordings import GeoReference, RecordingOptions, open_recording, replay_bag
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives
from msg_adapters import EventStreamDecoder, SensorToRosTime

pytestmark = pytest.mark.slow  # every test replays simulated drives


@pytest.fixture(scope='module', params=[('mcap', 'dvs'), ('ros1', 'evt3')])
def traverse_bag(request: pytest.FixtureRequest, simulated_drive: SimulatedDrives) -> Path:
    fmt, encoding = request.param
    return simulated_drive(5, 'daytime', 1, route_length=60.0, duration_s=2.0, fmt=fmt, event_encoding=encoding).bag


POSE = RecordingOptions(position_topic='/ground_truth/pose')


def iter_keyframes(bag: Path, options: RecordingOptions = POSE, **settings: object) -> list[Keyframe]:
    """Every image a keyframe (interval 1 ns) unless settings say otherwise."""
    config = PipelineConfig(**{'keyframe_interval_s': 1e-9, **settings})
    topics, ingestion = open_recording(bag, options, config, GeoReference())
    return list(replay_bag(bag, ingestion, topics, reference=GeoReference()))


def _all_events(bag: Path) -> np.ndarray:
    decoder, clock = EventStreamDecoder(), SensorToRosTime()
    with BagReader(bag) as reader:
        chunks = [clock.to_ros(decoder.decode_serialized(m.data, m.msgtype, serialization=m.serialization))
                  for m in reader.messages(['/dvs/events'])]
        stamps = [reader.deserialize(m).header.stamp for m in reader.messages(['/dvs/image_raw'])]
    return np.concatenate(chunks), [s.sec * 1_000_000_000 + s.nanosec for s in stamps]


def test_every_image_becomes_a_sample_with_its_interval_events_and_pose(traverse_bag: Path) -> None:
    samples = iter_keyframes(traverse_bag)
    events, image_stamps = _all_events(traverse_bag)
    assert [s.stamp_ns for s in samples] == image_stamps
    assert all(s.gray.shape == (260, 346) and s.gray.dtype == np.float32 for s in samples)
    assert all(s.position is not None and s.orientation is not None for s in samples)
    # Interval windows (t_{i-1}, t_i]: each sample holds exactly the events of its interval.
    for previous, sample in itertools.pairwise(samples):
        expected = np.count_nonzero((events['t'] > previous.stamp_ns) & (events['t'] <= sample.stamp_ns))
        assert sample.event_frame.event_count == expected == int(sample.event_frame.counts.sum())
        assert sample.event_frame.start_ns == previous.stamp_ns


def test_min_spacing_keeps_one_place_per_distance(traverse_bag: Path) -> None:
    every = iter_keyframes(traverse_bag)
    spaced = iter_keyframes(traverse_bag, min_travel_m=1.0)
    assert 1 < len(spaced) < len(every)
    positions = np.array([s.position for s in spaced])
    assert np.all(np.linalg.norm(np.diff(positions, axis=0), axis=1) >= 1.0)


def test_missing_topic_names_the_bag_and_lists_what_is_there(traverse_bag: Path) -> None:
    with pytest.raises(BagError, match=r"no events topic '/davis/events'.*/dvs/events"):
        iter_keyframes(traverse_bag, RecordingOptions(event_topic='/davis/events', position_topic='/gps/fix'))
    with pytest.raises(BagError, match='expected one of sensor_msgs/msg/CompressedImage, sensor_msgs/msg/Image'):
        iter_keyframes(traverse_bag, RecordingOptions(image_topic='/gps/fix', position_topic='/gps/fix'))
    with pytest.raises(BagError, match=r'several position topics \(/gps/fix, /ground_truth/pose\); choose one'):
        iter_keyframes(traverse_bag, RecordingOptions())


def test_navsatfix_positions_land_in_one_enu_frame_near_the_ground_truth(traverse_bag: Path) -> None:
    truth = iter_keyframes(traverse_bag)
    gps = iter_keyframes(traverse_bag, RecordingOptions(position_topic='/gps/fix'))
    assert [k.stamp_ns for k in gps] == [k.stamp_ns for k in truth]
    # The simulator's GPS is 10 Hz with metre-level noise around the truth (sim/gps.py); the ENU
    # origin is the first fix, so compare displacements from the first keyframe.
    start_truth, start_gps = np.array(truth[0].position), np.array(gps[0].position)
    for a, b in zip(truth, gps, strict=True):
        displacement = (np.array(a.position) - start_truth) - (np.array(b.position) - start_gps)
        assert np.linalg.norm(displacement[:2]) < 10.0
