"""Command-line options shared by the tools that read recordings (build-map, evaluate, run-bag, train)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.pipeline import PipelineConfig
from fe_fusion_vpr_ros.recordings import RecordingOptions

__all__ = ['add_gps_offset_option', 'add_network_options', 'add_recording_options', 'add_topic_options',
           'pipeline_config', 'recording_options']


def add_topic_options(group: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--position-topic``, ``--image-topic`` and ``--event-topic`` (each found by type when not given)."""
    group.add_argument('--position-topic', help='NavSatFix, Odometry or PoseStamped topic (default: found by type)')
    group.add_argument('--image-topic', help='Image or CompressedImage topic (default: found by type)')
    group.add_argument('--event-topic', help='event topic (default: found by type)')


def add_gps_offset_option(group: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--gps-offset-s BAG=SECONDS`` (repeatable): a GPS logger's clock offset for one recording."""
    group.add_argument('--gps-offset-s', action='append', default=[], metavar='BAG=SECONDS',
                       help='seconds added to the GPS fix stamps of BAG (files or NavSatFix topic) to put them on '
                       'the bag\'s clock, e.g. a logger 8 s behind the bag: BAG=8 (repeatable, one per bag)')


def add_recording_options(parser: argparse.ArgumentParser, *, keyframes: bool = True) -> None:
    """GPS files, GPS clock offsets and topics; with ``keyframes``, keyframe selection too (run-bag: ``-p``)."""
    group = parser.add_argument_group('recordings')
    group.add_argument('--gps', nargs='+', default=[], metavar='FILE',
                       help='NMEA 0183 (.nmea, .txt, ...) or CSV position files beside the bags (UTC stamps)')
    add_gps_offset_option(group)
    add_topic_options(group)
    if not keyframes:
        return
    spacing = group.add_mutually_exclusive_group()
    spacing.add_argument('--spacing-m', type=float, help='one place per this many metres travelled (needs positions)')
    spacing.add_argument('--interval-s', type=float, help='one place per this many seconds (default 1)')
    group.add_argument('--max-pose-gap-s', type=float, default=PipelineConfig.max_pose_gap_s,
                       help='an image gets a position when a fix is within this many seconds (default %(default)s)')


def add_network_options(parser: argparse.ArgumentParser) -> None:
    """Which network describes the places."""
    group = parser.add_argument_group('network')
    source = group.add_mutually_exclusive_group()
    source.add_argument('--checkpoint', default='', help='trained checkpoint (.pt)')
    source.add_argument('--model', default=PipelineConfig.model, help='untrained model variant (default %(default)s)')
    group.add_argument('--seed', type=int, default=0, help='weight seed of an untrained model')
    group.add_argument('--optimization', default='auto', help='inference path (default: the fastest here)')
    group.add_argument('--batch-size', type=int, default=8, help='keyframes per network batch')


def pipeline_config(args: argparse.Namespace, **overrides: Any) -> PipelineConfig:
    """The one ingestion and network config the node would use with these flags."""
    values: dict[str, Any] = {'checkpoint': args.checkpoint, 'model': args.model, 'seed': args.seed,
                              'optimization': args.optimization, 'max_pose_gap_s': args.max_pose_gap_s}
    if args.interval_s is not None:
        values['keyframe_interval_s'] = args.interval_s
    if args.spacing_m is not None:
        return PipelineConfig.distance_keyframes(args.spacing_m, **{**values, **overrides})
    return PipelineConfig(**{**values, **overrides})


def _gps_offsets(pairs: Sequence[str], bags: Sequence[Path]) -> tuple[tuple[str, float], ...]:
    """``BAG=SECONDS`` pairs, each naming one of ``bags`` (by resolved path) at most once."""
    known = {Path(bag).resolve(): bag for bag in bags}
    offsets: dict[Path, tuple[str, float]] = {}
    for pair in pairs:
        bag, separator, text = pair.rpartition('=')
        try:
            seconds = float(text)
        except ValueError:
            seconds = float('nan')
        if not separator or not bag or not math.isfinite(seconds):
            raise ConfigError(f'--gps-offset-s {pair!r}: expected BAG=SECONDS (a finite number of seconds)')
        resolved = Path(bag).resolve()
        if resolved not in known:
            listing = ', '.join(map(str, bags)) or 'none'
            raise ConfigError(f'--gps-offset-s {pair!r}: {bag} is not one of the recordings given ({listing})')
        if resolved in offsets:
            raise ConfigError(f'--gps-offset-s: {bag} is given twice')
        offsets[resolved] = (str(resolved), seconds)
    return tuple(offsets.values())


def recording_options(args: argparse.Namespace, *, bags: Sequence[Path] = (),
                      gps_files: Sequence[str] | None = None) -> RecordingOptions:
    """The topics of :func:`add_topic_options`, the GPS files (``--gps``, unless ``gps_files`` gives them)
    and the ``--gps-offset-s`` of ``bags`` (the recordings the command reads; an offset for another is an error).
    """
    return RecordingOptions(image_topic=args.image_topic, event_topic=args.event_topic,
                            position_topic=args.position_topic,
                            gps_files=tuple(args.gps if gps_files is None else gps_files),
                            gps_offsets_s=_gps_offsets(getattr(args, 'gps_offset_s', []), bags))
