"""``fe-fusion-vpr events-info BAG``: decode every event topic of a bag and summarize it.

The quickest check that a recording (a bag, a DDD20 ``.hdf5``, or a simulated bag) carries
events this package understands: message type and encoding, sensor size, counts, time span and rate, and
the decoder's counters of skipped events and unknown words, which should all be zero. A
message that does not decode (an evt3 packet claiming more events than its sensor can
emit, for one) ends the summary with an error naming the bag, the topic and the message; a
recording damaged part-way is summarized up to the damage, and a last line says where it stopped.
A DDD20 recording also gets one line per vehicle signal (samples and time span).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fe_fusion_vpr_ros.bag import BagError, BagReader
from fe_fusion_vpr_ros.bag.ddd20 import Ddd20Reader
from fe_fusion_vpr_ros.events import EventStream
from msg_adapters import NS_PER_S, MessageAdapterError
from msg_adapters.events import SUPPORTED_MESSAGE_TYPES

__all__ = ['main']


def _summarize(bag: BagReader, topic: str) -> list[str]:
    stream = EventStream()
    header = None
    count = on = 0
    first = last = None
    x_max = y_max = -1
    encodings: set[str] = set()
    stopped = None
    bag.message_count(topic)  # a missing topic is an error naming the topics, not a damaged recording
    messages = enumerate(bag.messages([topic]))
    while True:
        try:
            index, message = next(messages)
        except StopIteration:
            break
        except BagError as err:  # a recording damaged part-way (DDD20): summarize what was read before it
            stopped = str(err)
            break
        try:
            decoded = stream.decode(message.data, message.msgtype, message.serialization)
        except MessageAdapterError as err:
            msg = f'{bag.path}: topic {topic}, message {index} (log time {message.timestamp_ns} ns): {err}'
            raise MessageAdapterError(msg) from err
        header, events = decoded.header, decoded.events
        encodings.add(header.encoding or '-')
        if events.size:
            count += events.size
            on += int(np.count_nonzero(events['p']))
            first = int(events['t'][0]) if first is None else first
            last = int(events['t'][-1])
            x_max, y_max = max(x_max, int(events['x'].max())), max(y_max, int(events['y'].max()))
    stats = stream.stats.decoder
    span_s = (last - first) / NS_PER_S if count else 0.0
    rate = f'{count / span_s / 1e6:.2f} M events/s' if span_s > 0 else '-'
    size = f'{header.width}x{header.height}' if header and header.width else 'not in the messages'
    return [
        f'topic            {topic} ({bag.topics[topic]}, encoding {", ".join(sorted(encodings))})',
        f'sensor           {size}; coordinates up to x={x_max}, y={y_max}',
        f'messages         {stats.messages}',
        f'events           {count:,} ({on / count:.1%} ON)' if count else 'events           0',
        f'time (ROS)       {first} .. {last} ns ({span_s:.3f} s, {rate})' if count else 'time             -',
        f'skipped          out_of_bounds={stats.out_of_bounds} time_backwards={stats.time_backwards} '
        f'invalid={stats.invalid_events} unknown_words={stats.unknown_words} restarts={stats.restarts} '
        f'refused={stats.refused_events}',
    ] + ([f'stopped          {stopped}'] if stopped else [])


def main(argv: Sequence[str] | None = None) -> int:
    """Print a summary per event topic; returns 0, or raises BagError / MessageAdapterError."""
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr events-info', description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path, help='ROS 1 .bag, rosbag2 directory, .db3, .mcap or DDD20 .hdf5')
    parser.add_argument('--topic', action='append', help='event topic (default: every event topic)')
    args = parser.parse_args(list(argv or []))
    with BagReader(args.bag) as bag:
        topics = args.topic or sorted(name for name, kind in bag.topics.items() if kind in SUPPORTED_MESSAGE_TYPES)
        print(f'bag              {args.bag}')
        if not topics:
            print('event topics     none (types: ' + ', '.join(SUPPORTED_MESSAGE_TYPES) + ')')
        for topic in topics:
            print('\n'.join(_summarize(bag, topic)))
        if bag.ddd20 is not None:
            print('\n'.join(_signals(bag.ddd20)))
    return 0


def _signals(recording: Ddd20Reader) -> list[str]:
    """One line per vehicle signal of a DDD20 recording: samples and host-time span."""
    lines = []
    for name in recording.signals:
        stamps, _ = recording.signal(name)
        span = f', {(stamps[-1] - stamps[0]) / NS_PER_S:.1f} s' if stamps.size else ''
        lines.append(f'signal           {name}: {stamps.size} samples{span}')
    return lines or ['signals          none']
