"""``fe-fusion-vpr run-bag BAG... --out FILE``: the live node's loop closures from a recording, without DDS.

The bags are fed, in log order and with their log time as the clock, through the very
:class:`~fe_fusion_vpr_ros.pipeline.LoopClosurePipeline` that ``vpr_node`` runs (slam
mode: every keyframe is searched, then added; localize mode with ``--map``), and every
keyframe's result is written as one JSON line: query stamp, query place id, and the
ranked candidates (place id, stamp, similarity, position, and the geometric verification:
verified, inliers, relative rotation and translation direction). ``-p name:=value`` sets
any pipeline parameter of the node, as ``--ros-args -p`` does (e.g. ``camera_fx`` for
the verification intrinsics: a bag's CameraInfo topic is not read).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from fe_fusion_vpr_ros.atomic import atomic_write_text
from fe_fusion_vpr_ros.bag import BagReader
from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.pipeline import LoopClosurePipeline, LoopClosureResult, PipelineConfig
from fe_fusion_vpr_ros.recordings import (
    GeoReference,
    RecordingOptions,
    check_overlap,
    find_topics,
    load_position_files,
    replay_bag,
)
from fe_fusion_vpr_ros.recordings.replay import ReplayReport

__all__ = ['main', 'result_record']


def result_record(result: LoopClosureResult) -> dict[str, Any]:
    """One keyframe's result as the JSON object run-bag writes."""
    return {'stamp_ns': result.stamp_ns, 'place_id': -1 if result.added_place_id is None else result.added_place_id,
            'candidates': [{'place_id': c.place_id, 'stamp_ns': c.stamp_ns, 'similarity': round(c.similarity, 6),
                            'position': list(c.position) if c.position is not None else None,
                            'verified': c.verified, 'inliers': c.inliers,
                            'rotation': list(c.rotation) if c.rotation is not None else None,
                            'translation': list(c.translation) if c.translation is not None else None}
                           for c in result.candidates]}


def _parameters(pairs: Sequence[str]) -> dict[str, Any]:
    names = {item.name for item in dataclasses.fields(PipelineConfig)}
    values = {}
    for pair in pairs:
        name, separator, text = pair.replace(':=', '=', 1).partition('=')
        if name not in names or not separator:
            raise ConfigError(f'-p {pair!r}: expected NAME:=VALUE with NAME one of {", ".join(sorted(names))}')
        values[name] = yaml.safe_load(text)  # the YAML typing `--ros-args -p` uses
    return values


def main(argv: Sequence[str] | None = None) -> int:
    """Replay bags through the pipeline; returns 0, or raises a package error naming the bad input."""
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr run-bag', description=__doc__.split('\n\n')[0])
    parser.add_argument('bags', nargs='+', type=Path, help='ROS 1 .bag, rosbag2 directory, .db3 or .mcap')
    parser.add_argument('--out', type=Path, required=True, help='JSON lines file of every keyframe result')
    parser.add_argument('--map', default='', help='localize against this map (default: slam, a new map)')
    parser.add_argument('-p', dest='parameters', action='append', default=[], metavar='NAME:=VALUE',
                        help='a vpr_node pipeline parameter (repeatable)')
    parser.add_argument('--gps', nargs='+', default=[], metavar='FILE', help='NMEA or CSV position files')
    parser.add_argument('--position-topic', help='NavSatFix, Odometry or PoseStamped topic (default: by type)')
    parser.add_argument('--image-topic', help='image topic (default: by type)')
    parser.add_argument('--event-topic', help='event topic (default: by type)')
    args = parser.parse_args(list(argv or []))
    values = _parameters(args.parameters)
    if args.map:
        values.update(map_mode='localize', map_path=args.map)
    options = RecordingOptions(args.image_topic, args.event_topic, args.position_topic, tuple(args.gps))
    lines, notes, pipeline = [], [], None
    for bag in args.bags:
        with BagReader(bag) as reader:
            topics = find_topics(bag, reader.topics, image=options.image_topic, events=options.event_topic,
                                 position=options.position_topic, use_position_topic=not options.gps_files)
        if pipeline is None:
            pipeline = LoopClosurePipeline(PipelineConfig(**values), live_poses=topics.position is not None)
            reference = GeoReference.of_map(pipeline.database.reference_frame)
            pipeline.ingestion.set_track(load_position_files(options.gps_files, reference))
        report = ReplayReport(bag)
        for keyframe in replay_bag(bag, pipeline.ingestion, topics, reference=reference, report=report):
            lines.append(json.dumps(result_record(pipeline.process(keyframe))))
        check_overlap(pipeline.ingestion.track, report, options.gps_files)
        notes += [f'  {bag}: {report.stopped}'] if report.stopped else []
    atomic_write_text(args.out, ''.join(f'{line}\n' for line in lines))
    stats = pipeline.stats
    notes.append(f'{stats.keyframes} keyframes, {stats.map_size} places in the map, results in {args.out}')
    print('\n'.join(notes))
    return 0
