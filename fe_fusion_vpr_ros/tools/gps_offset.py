"""``fe-fusion-vpr gps-offset BAG [--gps FILE...]``: estimate a GPS logger's clock offset from the recording.

The value to pass as ``--gps-offset-s BAG=SECONDS`` to ``build-map``, ``evaluate``,
``train`` and ``run-bag``: the shift of the fix stamps that best lines the vehicle's GPS
speed up with the event camera's activity (events per bin), which follows the image motion
and so the speed, stops above all (:mod:`fe_fusion_vpr_ros.positions.clock_offset`). The
fixes come from ``--gps`` files (NMEA or CSV, as the other tools read them) or, without
them, from the recording's NavSatFix topic (a DDD20 recording's GPS). The summary gives the
correlation at the best shift and the best one at least 3 s away; it says when the
recording does not decide the offset (a weak or a doubled peak: a drive without stops).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fe_fusion_vpr_ros.bag import BagReader
from fe_fusion_vpr_ros.events import EventStream
from fe_fusion_vpr_ros.positions import PositionError, geo_track
from fe_fusion_vpr_ros.positions.clock_offset import ClockOffset, activity_histogram, estimate_clock_offset
from fe_fusion_vpr_ros.recordings import GeoReference, RecordingError
from fe_fusion_vpr_ros.recordings.replay import load_position_files
from fe_fusion_vpr_ros.recordings.topics import pick_topic
from msg_adapters import NS_PER_S, MessageAdapterError, navsatfix_to_fix

__all__ = ['main', 'recording_offset']

_NAVSATFIX = 'sensor_msgs/msg/NavSatFix'


def _activity(bag: BagReader, topic: str, bin_ns: int) -> tuple[np.ndarray, int]:
    """Events per bin of ``topic`` from its first event, and that first event's time."""
    stream = EventStream()
    counts, start = None, None
    for index, message in enumerate(bag.messages([topic])):
        try:
            events = stream.decode(message.data, message.msgtype, message.serialization).events
        except MessageAdapterError as err:
            msg = f'{bag.path}: topic {topic}, message {index} (log time {message.timestamp_ns} ns): {err}'
            raise MessageAdapterError(msg) from err
        if events.size:
            start = int(events['t'].min()) if start is None else start
            counts = activity_histogram(counts, start, np.maximum(events['t'], start), bin_ns)
    if start is None:
        raise RecordingError(f'{bag.path}: topic {topic} holds no events')
    return counts, start


def _topic_fixes(bag: BagReader, position_topic: str | None) -> tuple[np.ndarray, np.ndarray]:
    """Fix stamps and local ENU positions of the recording's NavSatFix topic."""
    if position_topic is None:  # only NavSatFix topics: a pose topic has no logger clock to find
        found = sorted(name for name, kind in bag.topics.items() if kind == _NAVSATFIX)
        if len(found) != 1:
            msg = (f'{bag.path}: {"several" if found else "no"} {_NAVSATFIX} topics ({", ".join(found) or "none"}); '
                   'choose one with --position-topic, or give the logger\'s files with --gps')
            raise RecordingError(msg)
        position_topic = found[0]
    topic = pick_topic(bag.path, bag.topics, 'position', position_topic, required=True)
    if bag.topics[topic] != _NAVSATFIX:
        msg = f'{bag.path}: topic {topic} is {bag.topics[topic]}; the offset of a GPS clock needs {_NAVSATFIX} fixes'
        raise RecordingError(msg)
    fixes = [fix for fix in (navsatfix_to_fix(bag.deserialize(m)) for m in bag.messages([topic])) if fix is not None]
    if not fixes:
        raise RecordingError(f'{bag.path}: topic {topic} holds no valid fix')
    track, _ = geo_track([f.stamp_ns for f in fixes], [f.latitude for f in fixes], [f.longitude for f in fixes],
                         [f.altitude for f in fixes], None)
    return track.stamps_ns, track.positions


def recording_offset(bag_path: Path, gps_files: Sequence[str] = (), *, event_topic: str | None = None,
                     position_topic: str | None = None, bin_s: float = 0.1, max_offset_s: float = 30.0) -> ClockOffset:
    """The estimated ``--gps-offset-s`` of one recording (its event activity against its GPS speed)."""
    with BagReader(bag_path) as bag:
        topic = pick_topic(bag.path, bag.topics, 'events', event_topic, required=True)
        activity, start = _activity(bag, topic, round(bin_s * NS_PER_S))
        if gps_files:
            track = load_position_files(gps_files, GeoReference())
            stamps, positions = track.stamps_ns, track.positions
        else:
            stamps, positions = _topic_fixes(bag, position_topic)
    try:
        return estimate_clock_offset(activity, start, bin_s, stamps, positions, max_offset_s=max_offset_s)
    except PositionError as err:
        sources = ', '.join(map(str, gps_files)) or 'its NavSatFix topic'
        raise RecordingError(f'{bag_path} with GPS from {sources}: {err}') from err


def main(argv: Sequence[str] | None = None) -> int:
    """Print the estimated offset; returns 0 (1 when the recording does not decide it)."""
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr gps-offset', description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path, help='ROS 1 .bag, rosbag2 directory, .db3, .mcap or DDD20 .hdf5')
    parser.add_argument('--gps', nargs='+', default=[], metavar='FILE',
                        help='NMEA 0183 or CSV files of the logger (default: the recording\'s NavSatFix topic)')
    parser.add_argument('--event-topic', help='event topic (default: found by type)')
    parser.add_argument('--position-topic', help='NavSatFix topic when no --gps file is given (default: by type)')
    parser.add_argument('--max-offset-s', type=float, default=30.0, help='largest offset tried, either sign')
    parser.add_argument('--bin-s', type=float, default=0.1, help='activity and speed bins (the resolution)')
    args = parser.parse_args(list(argv or []))
    found = recording_offset(args.bag, args.gps, event_topic=args.event_topic, position_topic=args.position_topic,
                             bin_s=args.bin_s, max_offset_s=args.max_offset_s)
    print(f'bag              {args.bag}')
    print(f'offset           {found.offset_s:+.2f} s (add to the fix stamps): --gps-offset-s {args.bag}='
          f'{found.offset_s:g}')
    print(f'correlation      {found.correlation:.3f} over {found.overlap_s:.0f} s of overlap')
    runner = (f'{found.runner_up_correlation:.3f} at {found.runner_up_s:+.2f} s'
              if np.isfinite(found.runner_up_correlation) else 'none')
    print(f'runner-up        {runner} (the best shift at least 3 s away)')
    if found.ambiguous:
        print('ambiguous        the recording does not decide the offset (a weak or a doubled peak: too few '
              'stops or speed changes); do not use this value')
        return 1
    return 0
