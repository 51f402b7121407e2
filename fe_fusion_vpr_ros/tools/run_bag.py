"""``fe-fusion-vpr run-bag BAG... --out FILE``: the live node's loop closures from a recording, without DDS.

The bags are fed, in log order and with their log time as the clock, through the very
:class:`~fe_fusion_vpr_ros.pipeline.LoopClosurePipeline` that ``vpr_node`` runs (slam
mode: every keyframe is searched, then added; localize mode with ``--map``), and every
keyframe's result is written as one JSON line: query stamp, query place id, and the
ranked candidates as ``listen`` prints them (:func:`msg_adapters.candidate_record`: rank,
place id, stamp, similarity, position, orientation, and the geometric verification:
verified, inliers, verify method, modality and matches, relative rotation and translation
direction). ``-p name:=value`` sets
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
from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.pipeline import LoopClosurePipeline, LoopClosureResult, PipelineConfig
from fe_fusion_vpr_ros.recordings import GeoReference, ReplayReport, check_overlap, open_recording, replay_bag
from fe_fusion_vpr_ros.tools.recording_args import add_recording_options, recording_options
from msg_adapters import candidate_record

__all__ = ['main', 'result_record']


def result_record(result: LoopClosureResult) -> dict[str, Any]:
    """One keyframe's result as the JSON object run-bag writes.

    The query's ``stamp_ns`` and ``place_id`` (its id in a slam map, -1 in localize mode),
    and its ``candidates``, best first, each a :func:`msg_adapters.candidate_record` of the
    rows the node publishes (the candidate objects ``listen`` prints, too).
    """
    return {'stamp_ns': result.stamp_ns, 'place_id': -1 if result.added_place_id is None else result.added_place_id,
            'candidates': [candidate_record(row) for row in result.candidate_rows()]}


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
    parser.add_argument('bags', nargs='+', type=Path, help='ROS 1 .bag, rosbag2 directory, .db3, .mcap or DDD20 .hdf5')
    parser.add_argument('--out', type=Path, required=True, help='JSON lines file of every keyframe result')
    parser.add_argument('--map', default='', help='localize against this map (default: slam, a new map)')
    parser.add_argument('-p', dest='parameters', action='append', default=[], metavar='NAME:=VALUE',
                        help='a vpr_node pipeline parameter (repeatable)')
    add_recording_options(parser, keyframes=False)
    args = parser.parse_args(list(argv or []))
    values = _parameters(args.parameters)
    if args.map:
        values.update(map_mode='localize', map_path=args.map)
    options = recording_options(args, bags=args.bags)
    pipeline = LoopClosurePipeline(PipelineConfig(**values))
    reference = GeoReference.of_map(pipeline.database.reference_frame)
    # One ingestion for all the bags, as one live run would see them; the pipeline only processes.
    lines, notes, ingestion = [], [], None
    for bag in args.bags:
        topics, ingestion = open_recording(bag, options, pipeline.config, reference, ingestion=ingestion)
        report = ReplayReport(bag)
        for keyframe in replay_bag(bag, ingestion, topics, reference=reference, report=report):
            lines.append(json.dumps(result_record(pipeline.process(keyframe))))
        check_overlap(ingestion.track, report, options.gps_files, offset_ns=ingestion.gps_offset_ns)
        notes += [f'  {bag}: {report.stopped}'] if report.stopped else []
    atomic_write_text(args.out, ''.join(f'{line}\n' for line in lines))
    notes.append(f'{ingestion.stats.keyframes} keyframes, {len(pipeline.database)} places in the map, '
                 f'results in {args.out}')
    print('\n'.join(notes))
    return 0
