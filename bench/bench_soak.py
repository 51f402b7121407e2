"""Soak benchmark: vpr_node over real DDS for a minute of 25 Hz images and 5 M events/s with bursts.

``vpr_node`` runs as its own process (slam mode, ``keyframe_interval_s`` 0.2, an isolated
``ROS_DOMAIN_ID`` with localhost-only discovery), as ``ros2 run`` would start it. A
publisher process plays a DAVIS346 driver: 346x260 mono8 images at ``--image-hz`` and
``sensor_msgs/PointCloud2`` event packets at ``--packet-hz`` carrying ``--rate`` events/s,
with bursts (every ``--burst-every`` s, ``--burst-s`` s at ``--burst-factor`` times the
packet rate, same packet size). All stamps are on one schedule in ROS (system) time: image
k at t0 + k/image_hz, each packet's events in (previous packet stamp, its stamp]. Payloads
are serialized once (the image set, one packet per packet period) and re-stamped by
patching the 8 header-stamp bytes, so the publisher keeps up; a message more than
``--max-lag-ms`` behind its slot is skipped and counted (its stamp would no longer be
"now"), and the rate actually achieved is reported.

This process samples the node's RSS (``/proc/<pid>/status`` VmRSS) and CPU time every
second and listens to ``/diagnostics`` and ``/vpr_node/candidates``. Reported: RSS over
time (first, max, last, least-squares slope over the second half of the run, less the
growth the slam map itself explains: places x descriptor bytes), drops by cause (the
node's counters, and messages published minus messages the node counted = lost on the way
in DDS / the subscription queue), per-keyframe latency (the node's ``last_latency_s``
samples: preprocess + network + search + add) and image-stamp-to-candidate latency of
every keyframe, the candidates rate, and whether SIGINT ends the node with exit code 0
within 10 s. Memory counts as flat when that excess slope is below ``--flat-mb-per-min``,
and as bounded when the high-water mark of the second half exceeds the first half's by less
than that per minute (less the map): allocator pools that fill and return memory make the
slope of a short window swing either way, a leak raises the high-water mark.

The default network is a small one (64x64 input, 8 NetVLAD clusters, 32 fusion channels,
eager, 1 torch thread) so the node can keep up on 2 shared cores; ``--model fe_fusion``
runs the full network. Results and the exact command go to ``bench/results/bench_soak.md``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import random
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import (
    EVENT_TOPIC,
    IMAGE_TOPIC,
    NS,
    STAMP_OFFSET,
    command_line,
    cpu_kind,
    machine_header,
    publisher_main,
    rmw_implementation,
    write_results,
)

from fe_fusion_vpr_ros.node.processes import ChildProcess, ProcessStartError, node_command

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results' / 'bench_soak.md'
NODE_NAME = '/vpr_node'
STATUS_NAME = f'{NODE_NAME}: loop closure'
TINY_MODEL_YAML = 'name: soak_tiny\ninput: {height: 64, width: 64}\nnetvlad_clusters: 8\nfusion_channels: 32\n'
# Counters of the node's /diagnostics that mean "something was lost or went wrong", by cause.
DROP_COUNTERS = (
    ('rejected_images', 'images the node could not convert or use'),
    ('rejected_events', 'event messages the node could not decode'),
    ('decoder_out_of_bounds', 'events outside the sensor'),
    ('decoder_invalid_events', 'malformed events (NaN, out of range)'),
    ('decoder_time_backwards', 'events whose time went backwards'),
    ('decoder_restarts', 'event-time restarts'),
    ('decoder_lost_packets', 'packet seq gaps (EventPacket only; PointCloud2 has no seq)'),
    ('time_reanchors', 'sensor-to-ROS time re-anchors'),
    ('frames_late_events', 'events after their frame was cut'),
    ('frames_dropped_events', 'events dropped by the buffer bound'),
    ('frames_late_images', 'images older than the last frame'),
    ('frames_incomplete_frames', 'frames cut by max_latency_s before their events were complete'),
    ('frames_empty_frames', 'frames without events'),
    ('frames_resets', 'frame-builder resets'),
    ('dropped_keyframes', 'keyframes replaced while the worker was busy'),
    ('failed_queries', 'keyframes whose query failed'),
    ('internal_errors', 'exceptions that are not the package\'s'),
    ('worker_restarts', 'keyframe worker restarts'),
)


# --------------------------------------------------------------------------- node and monitor

class NodeProcess(ChildProcess):
    """``vpr_node`` as a :class:`ChildProcess`, stopped with a stack dump when it does not stop."""

    def __init__(self, parameters: dict[str, object]) -> None:
        self.command = node_command(parameters)
        # PYTHONFAULTHANDLER: a node that ignores SIGINT gets SIGABRT before SIGKILL and dumps
        # every thread's stack into its output (in the report), so a hang says where it is.
        super().__init__('vpr_node', self.command, env={**os.environ, 'PYTHONFAULTHANDLER': '1'})
        self.lines_at_sigint = 0

    @property
    def pid(self) -> int:
        return self.process.pid

    def stop(self, timeout_s: float) -> tuple[int | None, float]:
        """SIGINT; (exit code or None if it had to be killed, seconds to exit)."""
        started = time.monotonic()
        if self.process.poll() is not None:
            return self.process.returncode, 0.0
        self.process.send_signal(signal.SIGINT)
        self.lines_at_sigint = len(self.lines)
        try:
            code: int | None = self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            code = None
            self.process.send_signal(signal.SIGABRT)  # faulthandler dumps the stacks
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        elapsed = time.monotonic() - started
        self._reader.join(5)
        return code, elapsed


def _proc_sample(pid: int) -> tuple[float, float, int] | None:
    """(VmRSS MB, CPU seconds user+system, threads) of ``pid``, None once it is gone."""
    try:
        status = Path(f'/proc/{pid}/status').read_text()
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = dict(line.split(':', 1) for line in status.splitlines() if ':' in line)
    rss_mb = int(fields['VmRSS'].split()[0]) / 1024
    after = stat.rsplit(')', 1)[1].split()
    cpu_s = (int(after[11]) + int(after[12])) / os.sysconf('SC_CLK_TCK')  # utime, stime
    return rss_mb, cpu_s, int(fields['Threads'])


class Monitor:
    """Subscribes to /diagnostics and the candidates in this process, on its own spin thread."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('vpr_soak_monitor', context=self.context)
        self.diagnostics: list[tuple[float, dict[str, str], int]] = []  # (wall s, values, level)
        self.candidates: list[tuple[int, int]] = []  # (received ns, keyframe stamp ns)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        self.node.create_subscription(PointCloud2, f'{NODE_NAME}/candidates', self._on_candidates, 100, raw=True)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name == STATUS_NAME:
                values = {kv.key: kv.value for kv in status.values}
                self.diagnostics.append((time.time(), values, int.from_bytes(status.level, 'little')
                                         if isinstance(status.level, bytes) else int(status.level)))

    def _on_candidates(self, data: bytes) -> None:
        sec, nanosec = struct.unpack_from('<iI', data, STAMP_OFFSET)
        self.candidates.append((time.time_ns(), sec * NS + nanosec))

    def connected(self) -> bool:
        return bool(self.node.count_publishers('/diagnostics') and
                    self.node.count_publishers(f'{NODE_NAME}/candidates'))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._executor.shutdown()
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)


# --------------------------------------------------------------------------- analysis and report

def _number(values: dict[str, str], key: str) -> float:
    try:
        return float(values.get(key, 'nan'))
    except ValueError:
        return float('nan')


def _slope_per_min(times_s: np.ndarray, values: np.ndarray) -> float:
    if len(times_s) < 3:
        return float('nan')
    return float(np.polyfit(times_s / 60.0, values, 1)[0])


def _percentiles(values: list[float], scale: float = 1e3) -> str:
    if not values:
        return 'n/a | n/a | n/a'
    array = np.asarray(values) * scale
    return f'{np.percentile(array, 50):.1f} | {np.percentile(array, 90):.1f} | {array.max():.1f}'


def _fmt(value: float, digits: int = 1) -> str:
    return 'n/a' if value != value else f'{value:.{digits}f}'


def _report(args: argparse.Namespace, command: str, node_command: list[str], pub: dict[str, Any],
            samples: list[tuple[float, float, float, int]], monitor: Monitor, node_output: str,
            stop: tuple[int | None, float], load: tuple[float, float], dim: int, *,
            node_lines_at_sigint: int = 0) -> tuple[str, bool]:
    seconds = args.seconds
    lines = ['# bench_soak: vpr_node over DDS under a minute of images and 5 M events/s with bursts', '',
             f'Command: `{command}`', '',
             machine_header(cpu_kind(), f'{os.cpu_count()} CPUs shared with other processes (so load may vary '
                            f'between runs)', f'Python {platform.python_version()}',
                            f'RMW {rmw_implementation()}; load average {load[0]:.1f} before, {load[1]:.1f} after. '
                            f'ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]}, localhost discovery.'), '',
             f'Node: `{" ".join(Path(p).name if i == 0 else p for i, p in enumerate(node_command))}` '
             f'(network `{args.model}`, {dim}-d descriptors, slam mode, keyframe_interval_s '
             f'{args.keyframe_interval}).', '']
    if 'error' in pub:
        lines += [f'**Publisher failed: {pub["error"]}**', '']
        return '\n'.join(lines) + '\n', False
    t0 = pub['started_ns'] / NS
    duration = pub['duration_s']
    per_second = np.asarray(pub['per_second'])
    bursts = pub['bursts_s']
    in_burst = np.zeros(len(per_second), dtype=bool)
    for start, _ in bursts:
        if int(start) < len(in_burst):
            in_burst[int(start)] = True  # the second a burst starts in (bursts are <= 1 s)
    full = np.arange(len(per_second)) < int(seconds)
    normal_rate = per_second[full & ~in_burst, 1].mean() if (full & ~in_burst).any() else float('nan')
    burst_second = per_second[full & in_burst, 1].mean() if (full & in_burst).any() else float('nan')
    target_burst_second = args.rate * (1 - args.burst_s) + args.rate * args.burst_factor * args.burst_s
    target_events = args.rate * (seconds + len(bursts) * args.burst_s * (args.burst_factor - 1))
    lines += ['## Publisher (synthetic DAVIS346 driver, its own process)', '',
              '| stream | target | published | achieved rate | skipped (> '
              f'{args.max_lag_ms:g} ms behind) |', '|---|---|---|---|---|',
              f'| images 346x260 mono8 | {args.image_hz:g} Hz | {pub["images"]} | {pub["images"] / duration:.1f} Hz '
              f'| {pub["skipped_images"]} |',
              f'| event packets ({pub["per_packet"]} events) | {args.packet_hz:g} Hz, {args.burst_factor:g}x in '
              f'bursts | {pub["packets"]} ({pub["burst_packets"]} in bursts) | {pub["packets"] / duration:.0f} Hz '
              f'| {pub["skipped_packets"]} |',
              f'| events | {target_events / 1e6:.0f} M ({args.rate / 1e6:g} M/s + bursts) | '
              f'{pub["events"] / 1e6:.1f} M | {pub["events"] / duration / 1e6:.2f} M/s overall, '
              f'{normal_rate / 1e6:.2f} M/s outside bursts, {burst_second / 1e6:.2f} M/s in a second with a burst '
              f'(target {target_burst_second / 1e6:.1f}) | |', '',
              f'{len(bursts)} bursts of {args.burst_s:g} s every {args.burst_every:g} s; publishing took '
              f'{duration:.1f} s, largest lag behind schedule {pub["max_lag_ms"]:.1f} ms, {pub["publish_s"]:.1f} s '
              f'inside `publish()`, publisher CPU {pub["cpu_s"] / duration:.2f} cores.', '']

    # Counters: the last status, taken after the settle time.
    diagnostics = monitor.diagnostics
    last = diagnostics[-1][1] if diagnostics else {}
    node_images = _number(last, 'images') + _number(last, 'rejected_images')
    node_packets = _number(last, 'event_messages') + _number(last, 'rejected_events')
    lines += ['## Delivered: published vs counted by the node', '',
              '| stream | published | node counted | lost before the node (DDS / queue) | of which DDS reported '
              '(`dds_lost_*`) |', '|---|---|---|---|---|',
              f'| images | {pub["images"]} | {node_images:.0f} | {pub["images"] - node_images:.0f} '
              f'({(pub["images"] - node_images) / max(pub["images"], 1):.1%}) | '
              f'{_number(last, "dds_lost_images"):.0f} |',
              f'| event packets | {pub["packets"]} | {node_packets:.0f} | {pub["packets"] - node_packets:.0f} '
              f'({(pub["packets"] - node_packets) / max(pub["packets"], 1):.1%}) | '
              f'{_number(last, "dds_lost_events"):.0f} |',
              f'| events | {pub["events"]} | {_number(last, "events"):.0f} | '
              f'{pub["events"] - _number(last, "events"):.0f} | |', '',
              f'The node accepted {node_packets / duration:.0f} event packets/s on average '
              f'(published {pub["packets"] / duration:.0f}/s).', '',
              "`dds_lost_*` is what DDS reports lost (the subscriptions' message_lost events); a message "
              'overwritten in a full subscription queue (keep-last history) is reported nowhere, so the '
              'difference is the queue overflow (bench/bench_executor.py shows the same).', '']
    lines += ['## Drops by cause (node /diagnostics, last status)', '', '| counter | value | meaning |',
              '|---|---|---|']
    for key, meaning in DROP_COUNTERS:
        lines.append(f'| `{key}` | {last.get(key, "absent")} | {meaning} |')
    frames = _number(last, 'frames')
    images_without_frame = _number(last, 'images') - frames - _number(last, 'frames_late_images')
    keyframes, queries = _number(last, 'keyframes'), _number(last, 'queries')
    lines += ['', f'Images {last.get("images")}, event frames {last.get("frames")} (images without a frame at the end: '
              f'{images_without_frame:.0f}), keyframes {last.get("keyframes")}, queries {last.get("queries")}, '
              f'map {last.get("map_size")} places; keyframes neither queried nor counted as dropped: '
              f'{keyframes - queries - _number(last, "dropped_keyframes") - _number(last, "failed_queries"):.0f}. '
              f'Status level of the last message: {diagnostics[-1][2] if diagnostics else "none"} '
              '(0 OK, 1 WARN, 2 ERROR); summary levels seen: '
              f'{sorted({level for _, _, level in diagnostics})}.', '']

    # Latency.
    latencies, seen = [], None
    for _, values, _ in diagnostics:
        if values.get('queries') != seen:
            seen = values.get('queries')
            value = _number(values, 'last_latency_s')
            if value == value:
                latencies.append(value)
    published_window = [(received, stamp) for received, stamp in monitor.candidates
                        if t0 * NS <= stamp <= t0 * NS + duration * NS]
    end_to_end = [(received - stamp) / NS for received, stamp in published_window]
    expected_keyframes = duration / args.keyframe_interval
    lines += ['## Per-keyframe latency', '', '| measure | samples | p50 ms | p90 ms | max ms |',
              '|---|---|---|---|---|',
              f'| node `last_latency_s` (process: preprocess + network + search + add; one sample per diagnostics '
              f'period) | {len(latencies)} | {_percentiles(latencies)} |',
              f'| image stamp -> candidates received here (event wait + worker queue + process + DDS) | '
              f'{len(end_to_end)} | {_percentiles(end_to_end)} |', '',
              f'Candidates: {len(published_window)} messages for keyframes stamped while publishing = '
              f'{len(published_window) / duration:.2f} Hz (one per {args.keyframe_interval:g} s of image time would be '
              f'{expected_keyframes / duration:.2f} Hz); {len(monitor.candidates)} in all.', '']

    # Memory.
    times = np.asarray([s[0] - t0 for s in samples])
    rss = np.asarray([s[1] for s in samples])
    cpu = np.asarray([s[2] for s in samples])
    during = (times >= 0) & (times <= duration)
    second_half = during & (times >= duration / 2)
    slope = _slope_per_min(times[second_half], rss[second_half])
    map_points = [(when - t0, _number(values, 'map_size')) for when, values, _ in diagnostics
                  if duration / 2 <= when - t0 <= duration]
    map_rate = (_slope_per_min(np.asarray([p[0] for p in map_points]), np.asarray([p[1] for p in map_points]))
                if len(map_points) >= 3 else float('nan'))
    map_mb_per_min = map_rate * dim * 4 / 2**20 if map_rate == map_rate else 0.0
    excess = slope - map_mb_per_min
    flat_slope = bool(excess == excess and excess < args.flat_mb_per_min)
    # The high-water mark: a leak raises it, allocator pools that fill and return memory do not
    # (they make the least-squares slope of a short window swing either way).
    first_half = during & (times < duration / 2)
    peaks = (rss[first_half].max() if first_half.any() else float('nan'),
             rss[second_half].max() if second_half.any() else float('nan'))
    peak_growth = (peaks[1] - peaks[0]) / (duration / 2 / 60) - map_mb_per_min if duration > 0 else float('nan')
    flat_peak = bool(peak_growth == peak_growth and peak_growth < args.flat_mb_per_min)
    flat = flat_slope or flat_peak
    verdict = ('**Memory stayed flat**: both criteria below' if flat_slope and flat_peak else
               '**Memory stayed bounded**: the high-water mark did not grow, but the least-squares slope is '
               'above the threshold (see the RSS series below)' if flat_peak else
               '**Memory stayed flat by the slope; its high-water mark grew** (see the RSS series below)'
               if flat_slope else '**Memory did NOT stay flat**: both criteria above')
    cpu_cores = ((cpu[during][-1] - cpu[during][0]) / (times[during][-1] - times[during][0])
                 if during.sum() >= 2 else float('nan'))
    before = rss[times < 0]
    lines += ['## Node memory (VmRSS, sampled every second)', '', '| measure | value |', '|---|---|',
              f'| before publishing (node ready, idle) | {_fmt(before[-1] if before.size else float("nan"))} MB |',
              f'| first sample while publishing | {_fmt(rss[during][0] if during.any() else float("nan"))} MB |',
              f'| max | {_fmt(rss.max() if rss.size else float("nan"))} MB |',
              f'| last sample while publishing | {_fmt(rss[during][-1] if during.any() else float("nan"))} MB |',
              f'| after the settle time (before SIGINT) | {_fmt(rss[-1] if rss.size else float("nan"))} MB |',
              f'| slope over the second half ({int(second_half.sum())} samples, least squares) | '
              f'{_fmt(slope, 2)} MB/min |',
              f'| of which the slam map explains ({_fmt(map_rate, 0)} places/min x {dim * 4} B) | '
              f'{_fmt(map_mb_per_min, 2)} MB/min |',
              f'| excess slope | {_fmt(excess, 2)} MB/min |',
              f'| max RSS, first half / second half | {_fmt(peaks[0])} / {_fmt(peaks[1])} MB |',
              f'| high-water mark growth less the map, per minute of the second half | '
              f'{_fmt(peak_growth, 2)} MB/min |',
              f'| node CPU while publishing | {_fmt(cpu_cores, 2)} cores |', '',
              f'{verdict}: threshold {args.flat_mb_per_min:g} MB/min for the excess slope over the second half '
              'of the run (the first half is warm-up: allocator pools, DDS history, torch caches) and for the '
              'growth of the high-water mark from the first half to the second, less the map.', '',
              'RSS every 5 s (s since publishing started: MB): '
              + ', '.join(f'{t:.0f}: {r:.0f}' for t, r in zip(times, rss, strict=True)
                          if t >= 0 and round(t) % 5 == 0) + '.', '']

    lines += _timeline(t0, duration, per_second, diagnostics, times, rss, bursts)

    code, stop_s = stop
    ok_stop = code == 0 and stop_s <= 10.0
    lines += ['## Shutdown', '',
              f'SIGINT -> exit code {code if code is not None else "none (killed after 10 s)"} in {stop_s:.1f} s: '
              f'{"OK" if ok_stop else "FAILED"} (required: 0 within 10 s).', '']
    if not ok_stop:
        after = node_output.splitlines()[node_lines_at_sigint:]
        lines += [f'Node output after SIGINT ({len(after)} lines, with the stacks SIGABRT dumped; last 80):', '',
                  *(f'    {line[:300]}' for line in after[-80:]), '']
    problems = [line.rstrip() for line in node_output.splitlines()
                if any(tag in line for tag in ('[WARN]', '[ERROR]', '[FATAL]', 'Traceback', 'Error:'))]
    distinct: list[str] = []
    for line in problems:
        key = line.split(']: ', 1)[-1][:80]
        if all(key != d.split(']: ', 1)[-1][:80] for d in distinct):
            distinct.append(line)
    lines += ['## Node log: warnings and errors', '',
              f'{len(problems)} lines; distinct ones (first 10):', '']
    lines += [f'    {line[:300]}' for line in distinct[:10]] or ['    (none)']
    return '\n'.join(lines) + '\n', flat and ok_stop


def _timeline(t0: float, duration: float, per_second: np.ndarray, diagnostics: list[tuple[float, dict[str, str], int]],
              times: np.ndarray, rss: np.ndarray, bursts: list[tuple[float, float]], step: int = 5) -> list[str]:
    """Per ``step`` s: what was published, what the node counted in that window, and RSS at its end."""
    keys = ('images', 'event_messages', 'frames', 'frames_resets', 'frames_late_events', 'frames_incomplete_frames',
            'keyframes', 'queries')

    def counters_at(offset: float) -> dict[str, float]:
        before = [values for when, values, _ in diagnostics if when - t0 <= offset]
        # The frame builder's counters appear with the first image: absent means 0 so far.
        return {key: _number(before[-1], key) if before and key in before[-1] else 0.0 for key in keys}

    lines = [f'## Timeline (every {step} s; node counters are deltas of its /diagnostics over the window)', '',
             '| window s | burst | images pub / node | packets pub / node | frames | frame resets | late events (M) '
             '| incomplete frames | keyframes / queries | RSS at end MB |', '|---|---|---|---|---|---|---|---|---|---|']
    previous = counters_at(0.0)
    for start in range(0, int(np.ceil(duration)), step):
        end = min(start + step, duration)
        now = counters_at(end)
        delta = {key: now[key] - previous[key] for key in keys}
        previous = now
        published = per_second[start:int(np.ceil(end))].sum(axis=0)
        burst = any(start <= b < end for b, _ in bursts)
        at_end = rss[(times <= end)]
        lines.append(f'| {start}-{end:.0f} | {"yes" if burst else ""} | {published[2]} / {delta["images"]:.0f} | '
                     f'{published[0]} / {delta["event_messages"]:.0f} | {delta["frames"]:.0f} | '
                     f'{delta["frames_resets"]:.0f} | {delta["frames_late_events"] / 1e6:.2f} | '
                     f'{delta["frames_incomplete_frames"]:.0f} | {delta["keyframes"]:.0f} / {delta["queries"]:.0f} | '
                     f'{at_end[-1] if at_end.size else float("nan"):.0f} |')
    return [*lines, '']


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0, help='publishing time')
    parser.add_argument('--rate', type=float, default=5e6, help='events per second outside bursts')
    parser.add_argument('--packet-hz', type=float, default=1000.0, help='event packets per second outside bursts')
    parser.add_argument('--image-hz', type=float, default=25.0, help='images per second')
    parser.add_argument('--burst-every', type=float, default=10.0, help='a burst every this many seconds (0: none)')
    parser.add_argument('--burst-s', type=float, default=0.5, help='length of a burst')
    parser.add_argument('--burst-factor', type=float, default=4.0, help='packet rate multiplier during a burst')
    parser.add_argument('--max-lag-ms', type=float, default=50.0,
                        help='the publisher skips (and counts) a message this far behind its slot')
    parser.add_argument('--model', default='tiny',
                        help="'tiny' (64x64, 8 clusters, 32 channels: keeps up on 2 cores) or a model name/YAML")
    parser.add_argument('--keyframe-interval', type=float, default=0.2, help='keyframe_interval_s of the node')
    parser.add_argument('--event-queue-depth', type=int, default=None,
                        help="the node's event_queue_depth (default: the node's default)")
    parser.add_argument('--settle-s', type=float, default=3.0, help='wait after publishing before the last counters')
    parser.add_argument('--flat-mb-per-min', type=float, default=1.0,
                        help='memory is flat when the RSS slope beyond the map growth is below this')
    parser.add_argument('--domain', type=int, default=None, help='ROS_DOMAIN_ID (default: random in 101-200)')
    parser.add_argument('--results', type=Path, default=RESULTS, help='where the report goes')
    args = parser.parse_args(argv)
    command = command_line(__file__, argv)
    os.environ['ROS_DOMAIN_ID'] = str(args.domain if args.domain is not None else random.randint(101, 200))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    load_before = os.getloadavg()[0]

    from fe_fusion_vpr_ros.network.config import load_model_config

    with tempfile.TemporaryDirectory(prefix='bench_soak_') as folder:
        model = args.model
        if model == 'tiny':
            model = str(Path(folder) / 'soak_tiny.yaml')
            Path(model).write_text(TINY_MODEL_YAML, encoding='utf-8')
        dim = load_model_config(model).descriptor_dim
        node = NodeProcess({'model': model, 'optimization': 'eager', 'torch_threads': 1, 'map_mode': 'slam',
                            'keyframe_interval_s': args.keyframe_interval, 'image_topic': IMAGE_TOPIC,
                            'event_topic': EVENT_TOPIC, 'diagnostics_period_s': 1.0,
                            **({'event_queue_depth': args.event_queue_depth} if args.event_queue_depth else {})})
        monitor = None
        samples: list[tuple[float, float, float, int]] = []
        publisher_result: dict[str, Any] = {'error': 'not started'}
        try:
            try:
                node.wait_for('vpr_node ready', timeout_s=180)
            except ProcessStartError as err:  # its message ends with the node's output
                print(err, file=sys.stderr)
                return 1
            monitor = Monitor()
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not monitor.connected():
                time.sleep(0.1)
            spawn = multiprocessing.get_context('spawn')
            receiver, sender = spawn.Pipe(duplex=False)
            publisher = spawn.Process(target=publisher_main, name='soak-publisher', args=(sender, {
                'seconds': args.seconds, 'rate': args.rate, 'packet_hz': args.packet_hz, 'image_hz': args.image_hz,
                'burst_every': args.burst_every, 'burst_s': args.burst_s, 'burst_factor': args.burst_factor,
                'max_lag_ms': args.max_lag_ms, 'distinct_images': 50}), daemon=True)
            publisher.start()
            sender.close()
            started = None
            next_sample = time.time()
            finished_at = None
            while True:
                now = time.time()
                if now >= next_sample:
                    sample = _proc_sample(node.pid)
                    if sample is not None:
                        samples.append((now, *sample))
                    next_sample += 1.0
                if finished_at is None and receiver.poll(0.05):
                    try:
                        message = receiver.recv()
                    except EOFError:
                        publisher.join(5)
                        publisher_result = {'error': 'the publisher process ended without a result '
                                                     f'(exit code {publisher.exitcode})'}
                        break
                    if 'started_ns' in message:
                        started = message['started_ns']
                        print(f'publishing for {args.seconds:g} s ...', flush=True)
                    else:
                        publisher_result = {**message, 'started_ns': started} if 'error' not in message else message
                        finished_at = time.time()
                if finished_at is not None:
                    if time.time() >= finished_at + args.settle_s:
                        break
                    time.sleep(0.05)
                if node.process.poll() is not None:
                    print(f'vpr_node exited early with {node.process.returncode}', file=sys.stderr)
                    if finished_at is None:
                        publisher_result = {'error': f'vpr_node exited with {node.process.returncode} '
                                                     'while publishing'}
                    break
                if not publisher.is_alive() and not receiver.poll() and finished_at is None:
                    publisher_result = {'error': f'the publisher process exited ({publisher.exitcode})'}
                    break
            publisher.join(10)
        finally:
            if monitor is not None:
                monitor_result = monitor
                monitor.close()
            stop = node.stop(timeout_s=10.0)
    if monitor is None:
        return 1
    text, ok = _report(args, command, node.command, publisher_result, samples, monitor_result, node.output, stop,
                       (load_before, os.getloadavg()[0]), dim, node_lines_at_sigint=node.lines_at_sigint)
    write_results(args.results, text)
    return 0 if ok else 2


if __name__ == '__main__':
    sys.exit(main())
