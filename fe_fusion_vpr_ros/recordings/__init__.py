"""Recordings (ROS 1 and ROS 2 bags, with GPS files or position topics) -> keyframes and places.

Everything here drives the live node's own ingestion
(:class:`~fe_fusion_vpr_ros.pipeline.KeyframeIngestion`) with bag records, so offline maps
and live maps of the same recording hold the same places:

- :mod:`.topics`: which topics carry images, events and positions;
- :mod:`.replay`: one bag through the ingestion, positions from topics or NMEA / CSV files
  in one local ENU frame per map;
- :mod:`.describe`: keyframes to descriptors and place rows, in batches;
- :mod:`.mapping`: both, for one recording (what ``build-map`` and ``evaluate`` share), and
  a recording's SAD-baseline thumbnails alone.
"""

from __future__ import annotations

from fe_fusion_vpr_ros.recordings.describe import DescribedPlaces, describe_keyframes
from fe_fusion_vpr_ros.recordings.errors import RecordingError
from fe_fusion_vpr_ros.recordings.mapping import (
    DescribedRecording,
    RecordingOptions,
    describe_recording,
    open_recording,
    recording_thumbnails,
)
from fe_fusion_vpr_ros.recordings.replay import (
    GeoReference,
    ReplayReport,
    check_overlap,
    load_position_files,
    replay_bag,
)
from fe_fusion_vpr_ros.recordings.topics import IMAGE_MESSAGE_TYPES, RecordingTopics, find_topics

__all__ = [
    'IMAGE_MESSAGE_TYPES',
    'DescribedPlaces',
    'DescribedRecording',
    'GeoReference',
    'RecordingError',
    'RecordingOptions',
    'RecordingTopics',
    'ReplayReport',
    'check_overlap',
    'describe_keyframes',
    'describe_recording',
    'find_topics',
    'load_position_files',
    'open_recording',
    'recording_thumbnails',
    'replay_bag',
]
