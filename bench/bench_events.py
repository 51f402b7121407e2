"""Benchmark: event decoding and event-frame accumulation against the obvious baselines.

Measures events per second, each against a baseline run in the same process:
raw ROS 1 / CDR ``dvs_msgs/EventArray`` parsing (vs rosbags' generic deserializer),
EVT 3.0 decoding of a sensor-like vector-rich stream and of a single-event stream, in
64 KiB packets through one stream decoder as a driver delivers them (vs a word-by-word
Python loop), the real libcaer_cmp recording, and ON/OFF count
accumulation, alone and inside the frame builder (vs a per-event loop and ``np.add.at``). Timing is the best of
``--repeats`` runs after a warm-up, in thread CPU time (robust on a shared machine) with
wall time alongside; numpy runs these on one core. Results and the exact command go to
``bench/results/bench_events.md``.

Targets (issue 3): >= 50 M events/s for ROS 1 dvs parsing and accumulation, >= 20 M
events/s for EVT 3.0, on one core.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from _common import command_line, cpu_kind, machine_header, write_results
from rosbags.typesys import Stores

from fe_fusion_vpr_ros.bag import BagReader, make_typestore
from fe_fusion_vpr_ros.events import EventFrameBuilder, FrameBuilderConfig, accumulate_counts
from fe_fusion_vpr_ros.testing.evt3_reference import evt3_reference_decode, synthetic_evt3_words
from msg_adapters import (
    EventStreamDecoder,
    decode_dvs_event_array_cdr,
    decode_dvs_event_array_ros1,
    encode_dvs_event_array_cdr,
    encode_dvs_event_array_ros1,
    encode_evt3,
    make_events,
)
from msg_adapters.events import Evt3Decoder

REPO = Path(__file__).resolve().parents[1]
RECORDING = REPO.parent / 'shared' / 'data' / 'event_packets' / 'test_events_2'
WIDTH, HEIGHT = 346, 260
EVT3_PACKET_WORDS = 32768  # 64 KiB, a typical driver packet


@dataclass(frozen=True)
class Timing:
    cpu_s: float
    wall_s: float


@dataclass(frozen=True)
class Case:
    name: str
    events: int
    ours: Timing
    baseline_name: str
    baseline_events: int
    baseline: Timing | None
    target_meps: float | None

    def rate(self, timing: Timing, count: int) -> float:
        return count / timing.cpu_s / 1e6


def measure(function: Callable[[], object], repeats: int) -> Timing:
    """Best thread-CPU and wall time of ``repeats`` calls after one warm-up call."""
    function()
    cpu, wall = [], []
    for _ in range(repeats):
        cpu_start, wall_start = time.thread_time(), time.perf_counter()
        function()
        cpu.append(time.thread_time() - cpu_start)
        wall.append(time.perf_counter() - wall_start)
    return Timing(min(cpu), min(wall))


def random_events(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = 1_700_000_000 * 10**9 + np.sort(rng.integers(0, 10**9, count))
    return make_events(t, rng.integers(0, WIDTH, count), rng.integers(0, HEIGHT, count), rng.integers(0, 2, count))


def loop_accumulate(events: np.ndarray) -> np.ndarray:
    counts = np.zeros((2, HEIGHT, WIDTH), dtype=np.int32)
    for _t, x, y, p in events.tolist():
        counts[0 if p else 1, y, x] += 1
    return counts


def add_at_accumulate(events: np.ndarray) -> np.ndarray:
    counts = np.zeros((2, HEIGHT, WIDTH), dtype=np.int32)
    np.add.at(counts, ((events['p'] == 0).astype(np.intp), events['y'], events['x']), 1)
    return counts


def run(count: int, baseline_count: int, repeats: int) -> list[Case]:
    events = random_events(count)
    small = events[:baseline_count]
    header = {'stamp_ns': int(events['t'][0]), 'frame_id': 'dvs', 'width': WIDTH, 'height': HEIGHT}
    cases = []

    ros1 = make_typestore(Stores.ROS1_NOETIC)
    raw1 = encode_dvs_event_array_ros1(events, **header)
    raw1_small = encode_dvs_event_array_ros1(small, **header)
    cases.append(Case(
        'ROS 1 dvs_msgs/EventArray parse', count, measure(lambda: decode_dvs_event_array_ros1(raw1), repeats),
        'rosbags deserialize_ros1', baseline_count,
        measure(lambda: ros1.deserialize_ros1(raw1_small, 'dvs_msgs/msg/EventArray'), repeats), 50.0))
    ros2 = make_typestore()
    raw2 = encode_dvs_event_array_cdr(events, **header)
    raw2_small = encode_dvs_event_array_cdr(small, **header)
    cases.append(Case(
        'CDR dvs_msgs/EventArray parse', count, measure(lambda: decode_dvs_event_array_cdr(raw2), repeats),
        'rosbags deserialize_cdr', baseline_count,
        measure(lambda: ros2.deserialize_cdr(raw2_small, 'dvs_msgs/msg/EventArray'), repeats), None))

    words = synthetic_evt3_words(max(1, count // 14), seed=1)
    words_small = synthetic_evt3_words(max(1, baseline_count // 14), seed=1).tobytes()
    singles = np.frombuffer(encode_evt3(events), dtype='<u2')
    singles_small = encode_evt3(small)
    streams = (('sensor-like', words, words_small), ('single events only', singles, singles_small))
    for label, stream, reference in streams:
        chunks = np.array_split(stream, max(1, stream.size // EVT3_PACKET_WORDS))
        payloads = [chunk.view(np.uint8) for chunk in chunks]

        def decode_stream(payloads: list[np.ndarray] = payloads) -> int:
            decoder = Evt3Decoder()
            return sum(decoder.decode(payload)[0].size for payload in payloads)

        decoded = decode_stream()

        cases.append(Case(
            f'EVT 3.0 decode, {label} ({stream.size / decoded:.2f} words/event, 64 KiB packets)', decoded,
            measure(decode_stream, repeats), 'word-by-word Python loop', len(evt3_reference_decode(reference)),
            measure(lambda reference=reference: evt3_reference_decode(reference), max(1, repeats // 3)), 20.0))

    if RECORDING.is_dir():
        with BagReader(RECORDING) as bag:
            packets = [(message.data, message.msgtype) for message in bag.messages()]

        def decode_recording() -> int:
            decoder = EventStreamDecoder()
            return sum(decoder.decode_serialized(data, msgtype).events.size for data, msgtype in packets)

        cases.append(Case(
            'libcaer_cmp real recording (100 packets, stream decoder)', decode_recording(),
            measure(decode_recording, repeats), '(no reference decoder)', 0, None, None))

    cases.append(Case(
        f'accumulate ON/OFF counts ({WIDTH}x{HEIGHT})', count,
        measure(lambda: accumulate_counts(events, width=WIDTH, height=HEIGHT), repeats),
        'per-event Python loop', baseline_count, measure(lambda: loop_accumulate(small), 1), 50.0))
    cases.append(Case(
        f'accumulate ON/OFF counts ({WIDTH}x{HEIGHT})', count,
        measure(lambda: accumulate_counts(events, width=WIDTH, height=HEIGHT), repeats),
        'np.add.at', count, measure(lambda: add_at_accumulate(events), repeats), 50.0))
    packets = np.array_split(events, max(1, count // 20_000))

    def build_frames() -> int:
        builder = EventFrameBuilder(FrameBuilderConfig(width=WIDTH, height=HEIGHT))
        next_stamp, frames = int(events['t'][0]) + 33_000_000, 0
        for packet in packets:
            builder.add_events(packet)
            while next_stamp < int(packet['t'][-1]):
                builder.add_image(next_stamp, now_ns=0)
                next_stamp += 33_000_000
            frames += len(builder.poll(now_ns=0))
        return frames + len(builder.flush())

    cases.append(Case(
        f'frame builder, 20k-event packets, 30 Hz (t_(i-1), t_i] frames ({WIDTH}x{HEIGHT})', count,
        measure(build_frames, repeats), 'per-event Python loop', baseline_count,
        cases[-2].baseline, 50.0))
    return cases


def report(cases: list[Case], command: str) -> str:
    lines = [
        '# bench_events: event decoding and accumulation',
        '',
        f'Command: `{command}`',
        '',
        machine_header(cpu_kind(), f'{os.cpu_count()} CPUs', f'load average {os.getloadavg()[0]:.1f} at the end '
                       f'(a shared machine: wall time suffers, CPU time much less); Python {platform.python_version()}',
                       f'numpy {np.__version__}. Rates from thread CPU time (best of repeats, warm), wall time in '
                       'brackets.'),
        '',
        '| case | events | ours M ev/s | baseline | baseline M ev/s | ratio | target | met |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for case in cases:
        ours = case.rate(case.ours, case.events)
        ours_wall = case.events / case.ours.wall_s / 1e6
        base = case.rate(case.baseline, case.baseline_events) if case.baseline else None
        base_text = f'{base:.3f}' if base else '-'
        ratio_text = f'{ours / base:,.0f}x' if base else '-'
        target = f'{case.target_meps:.0f}' if case.target_meps else '-'
        met = '-' if case.target_meps is None else ('yes' if ours >= case.target_meps else 'no')
        lines.append(
            f'| {case.name} | {case.events:,} | {ours:.1f} ({ours_wall:.1f}) | {case.baseline_name} | '
            f'{base_text} | {ratio_text} | {target} | {met} |')
    return '\n'.join(lines) + '\n'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--events', type=int, default=2_000_000, help='events per measured call')
    parser.add_argument('--baseline-events', type=int, default=50_000, help='events for the slow baselines')
    parser.add_argument('--repeats', type=int, default=10)
    parser.add_argument('--output', type=Path, default=REPO / 'bench' / 'results' / 'bench_events.md')
    args = parser.parse_args(argv)
    text = report(run(args.events, args.baseline_events, args.repeats), command_line(__file__, argv))
    write_results(args.output, text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
