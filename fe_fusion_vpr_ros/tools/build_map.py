"""``fe-fusion-vpr build-map BAG... --out MAP``: a place database from your recordings.

Each bag is replayed through the live node's own ingestion (the same event frames,
positions and keyframe selection as ``vpr_node``), its keyframes are described in
batches, and the places are saved atomically, with the map's local ENU origin in its
manifest so later traverses land in the same frame. Positions come from ``--gps`` files
(NMEA 0183, CSV) or a position topic; without any, places are kept by time only. Each
place keeps its geometric-verification features (ORB, for the node's ``verify``) unless
``--no-features``; a keyframe too small for them (under 64 px) is mapped without features,
as the node does, and the summary counts it. ``--thumbnails`` also keeps each place's
SAD-baseline thumbnail (12 KiB per place), so ``evaluate --baseline sad`` can score the map
against the pixel baseline without its reference bags.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.database.index_types import INDEX_TYPES
from fe_fusion_vpr_ros.pipeline import build_extractor
from fe_fusion_vpr_ros.pipeline.map_frames import parse_frames
from fe_fusion_vpr_ros.recordings import GeoReference, RecordingError, describe_recording
from fe_fusion_vpr_ros.tools.recording_args import (
    add_network_options,
    add_recording_options,
    pipeline_config,
    recording_options,
)

__all__ = ['main']


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr build-map', description=__doc__.split('\n\n')[0])
    parser.add_argument('bags', nargs='+', type=Path, help='ROS 1 .bag, rosbag2 directory, .db3, .mcap or DDD20 .hdf5')
    parser.add_argument('--out', type=Path, required=True, help='place database directory (saved atomically)')
    parser.add_argument('--index', default='exact', choices=sorted(INDEX_TYPES), help='index type (default exact)')
    parser.add_argument('--append', action='store_true', help='add to the map at --out (same network)')
    parser.add_argument('--no-features', action='store_true',
                        help='store no geometric-verification features (about 50 KiB per place); the node then '
                        'cannot verify candidates from this map')
    parser.add_argument('--thumbnails', action='store_true',
                        help='also store each place\'s 64x48 SAD-baseline thumbnail (12 KiB per place), for '
                        'evaluate --baseline sad')
    add_recording_options(parser)
    add_network_options(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Build (or extend) a map; returns 0, or raises a package error naming the bad input."""
    args = _parser().parse_args(list(argv or []))
    started = time.monotonic()
    config = pipeline_config(args, verify=not args.no_features)
    extractor = build_extractor(config)
    if args.append:
        database = PlaceDatabase.load(args.out, model_fingerprint=extractor.fingerprint,
                                      dimension=extractor.descriptor_dim)
    elif args.out.exists() and any(args.out.iterdir()):
        msg = f'--out {args.out} exists: pass --append to add to it, or choose a new folder'
        raise RecordingError(msg)
    else:
        database = PlaceDatabase.create(extractor.descriptor_dim, extractor.fingerprint, args.index)
    reference = GeoReference.of_map(database.reference_frame)
    options = recording_options(args, bags=args.bags)
    lines, stopped, position_frames = [], [], {}
    for bag in args.bags:
        recording = describe_recording(bag, extractor, config, options, reference, batch_size=args.batch_size,
                                       progress=True, thumbnails=args.thumbnails)
        if len(recording.described.places):
            database.add(recording.described.descriptors, list(recording.described.places),
                         features=recording.described.features or None, thumbnails=recording.described.thumbnails)
        stats = recording.stats
        position_frames[str(bag)] = recording.report.position_frame
        # The node's small-frame policy: such a place is searched but can never be verified.
        unverifiable = recording.described.without_features
        lines.append(f'  {bag}: {stats.keyframes} places from {stats.images} images '
                     f'({stats.keyframes_without_position} without position; rejected: {stats.rejected_images} '
                     f'images, {stats.rejected_events} event messages, {stats.rejected_odometry} poses)'
                     + (f'; {unverifiable} without verification features (frames too small or featureless)'
                        if unverifiable else '')
                     + (f'; {recording.report.stopped}' if recording.report.stopped else ''))
        stopped += [f'{bag} {recording.report.stopped}'] if recording.report.stopped else []
    if len(database) == 0:
        # A bag damaged before its first keyframe is not an empty bag: say where it broke.
        why = f' ({"; ".join(stopped)})' if stopped else ' (are the bags empty?)'
        msg = f'no keyframes in {", ".join(map(str, args.bags))}: nothing to map{why}'
        raise RecordingError(msg)
    database.reference_frame = reference.as_map_frame(database.reference_frame, position_frames,
                                                      persistent=parse_frames(config.persistent_frames))
    version = database.save(args.out)
    print('\n'.join(lines))
    print(f'map {args.out}: {len(database)} places ({version.name}), network {extractor.fingerprint[:12]}, '
          f'{time.monotonic() - started:.1f} s')
    return 0
