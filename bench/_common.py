"""What the benchmarks share: the machine they ran on, the command, the results file, a DDS camera.

A benchmark runs as ``.venv/bin/python bench/bench_NAME.py`` from the repository root, so
Python puts ``bench/`` first on the module path and it imports this module as ``_common``;
test data generators come from :mod:`fe_fusion_vpr_ros.testing`, as the tests import them.

- The machine: :func:`cpu_kind` (the model and its flags: the CPU kind a figure holds for),
  :func:`cpu_model`, :func:`isa_flags` (the vector and matrix extensions that decide which
  inference path is fast) and :func:`machine_header`, the ``Machine: ...`` line of every
  results file.
- The command and the results file: :func:`command_line` (what to type to rerun the
  benchmark, quoted at the top of its results) and :func:`write_results` (printed, then
  written atomically under ``bench/results/``, keeping the hand-written notes below
  :data:`NOTES_MARKER` where a benchmark has them).
- :func:`publisher_main`: a DAVIS346 driver over DDS in a process of its own (25 Hz mono8
  images and ``sensor_msgs/PointCloud2`` event packets on one schedule, optional bursts),
  which the soak and executor benchmarks play to ``vpr_node`` and to bare subscriptions.
"""

from __future__ import annotations

import os
import platform
import shlex
import struct
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.atomic import atomic_write_text

__all__ = ['EVENT_TOPIC', 'HEIGHT', 'IMAGE_TOPIC', 'ISA_FLAGS', 'NOTES_MARKER', 'NS', 'STAMP_OFFSET', 'WIDTH',
           'command_line', 'cpu_kind', 'cpu_model', 'cpuinfo', 'hand_written_notes', 'isa_flags', 'machine_header',
           'publisher_main', 'rmw_implementation', 'training_device', 'write_results']

NOTES_MARKER = '<!-- hand-written notes below: kept when the benchmark rewrites this file -->'
#: The instruction-set extensions :func:`isa_flags` reports, where /proc/cpuinfo lists them.
ISA_FLAGS = ('avx2', 'avx512f', 'avx512_vnni', 'avx_vnni', 'avx512_bf16', 'amx_tile', 'amx_int8')
IMAGE_TOPIC, EVENT_TOPIC = '/soak/image', '/soak/events'
WIDTH, HEIGHT = 346, 260
NS = 1_000_000_000
STAMP_OFFSET = 4  # CDR encapsulation (4 bytes), then std_msgs/Header: int32 sec, uint32 nanosec


# --------------------------------------------------------------------------- the machine

def cpuinfo(field: str) -> str | None:
    """The first value of ``field`` in /proc/cpuinfo (``'model name'``, ``'flags'``), None if absent."""
    try:
        lines = Path('/proc/cpuinfo').read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        key, _, value = line.partition(':')
        if key.strip() == field:
            return value.strip()
    return None


def cpu_kind() -> str:
    """The CPU kind a figure holds for: its model and the ISA flags that decide int8 / bf16 speed."""
    return f'{cpu_model()}, {isa_flags()}'


def cpu_model() -> str:
    """The CPU's model name (``AMD EPYC``, ``Intel(R) Xeon(R) Processor``), what decides the timings."""
    return cpuinfo('model name') or platform.processor() or 'unknown CPU'


def isa_flags() -> str:
    """``flags: avx2, ...``: which of :data:`ISA_FLAGS` the CPU has (int8 and bf16 speed depend on them)."""
    flags = cpuinfo('flags')
    if flags is None:
        return 'CPU flags unknown'
    present = set(flags.split())
    return 'flags: ' + ', '.join(flag for flag in ISA_FLAGS if flag in present)


def training_device() -> str:
    """Where the training benchmarks train: ``no GPU`` or the CUDA device's name (what ``train`` picks)."""
    import torch  # here, not at the top: most benchmarks that read this module never train

    return f'GPU: {torch.cuda.get_device_name()}' if torch.cuda.is_available() else 'no GPU'


def machine_header(*parts: str) -> str:
    """The ``Machine: ...`` line of a results file: ``parts`` (the CPU first, usually :func:`cpu_kind`) joined."""
    return 'Machine: ' + ', '.join(parts)


def rmw_implementation() -> str:
    """The ROS middleware the DDS benchmarks ran on."""
    return os.environ.get('RMW_IMPLEMENTATION', 'default (rmw_fastrtps_cpp)')


# --------------------------------------------------------------------------- the command and the results file

def command_line(script: str, argv: Sequence[str] | None = None, *, environment: Sequence[str] = ()) -> str:
    """The command that reruns this benchmark: ``.venv/bin/python bench/NAME.py ARGS``, quoted for a shell.

    ``script`` is the benchmark's ``__file__``; ``argv`` what its ``main`` got (None: the
    process's arguments). The variables of ``environment`` that are set go in front, in
    that order: they change what is measured (thread counts, compile caches).
    """
    arguments = sys.argv[1:] if argv is None else list(argv)
    settings = [f'{name}={shlex.quote(os.environ[name])}' for name in environment if os.environ.get(name)]
    return ' '.join([*settings, shlex.join(['.venv/bin/python', f'bench/{Path(script).name}', *arguments])])


def hand_written_notes(path: Path) -> str:
    """The part of a results file from :data:`NOTES_MARKER` on ('' when absent): kept across reruns."""
    try:
        text = path.read_text()
    except OSError:
        return ''
    return text[text.index(NOTES_MARKER):] if NOTES_MARKER in text else ''


def write_results(path: Path | None, text: str, *, keep_notes: bool = False) -> None:
    """Print a benchmark's report and write it to ``path`` atomically (None: print only).

    With ``keep_notes`` the file keeps what was written by hand below :data:`NOTES_MARKER`
    (the marker is added when the file has none yet), so a rerun replaces the measurements
    and leaves their discussion.
    """
    print(text)
    if path is None:
        return
    if keep_notes:
        text += '\n' + (hand_written_notes(path) or NOTES_MARKER + '\n')
    atomic_write_text(path, text)


# --------------------------------------------------------------------------- the DAVIS346 publisher process

def _stamped(head: bytes, tail: bytes, stamp_ns: int) -> bytes:
    """``head + tail`` with the header stamp set to ``stamp_ns`` (one copy of the payload)."""
    patched = bytearray(head)
    struct.pack_into('<iI', patched, STAMP_OFFSET, stamp_ns // NS, stamp_ns % NS)
    return b''.join((patched, tail))


def _split(message: bytes) -> tuple[bytes, bytes]:
    return message[:64], message[64:]


def _image_payloads(count: int, seed: int) -> list[tuple[bytes, bytes]]:
    """``count`` serialized mono8 images: views of one smooth texture, shifted as if driving."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from msg_adapters import fill_image

    rng = np.random.default_rng(seed)
    step = 4
    noise = rng.random((HEIGHT, WIDTH + step * count)).astype(np.float32)
    texture = noise.copy()
    for size in (3, 9, 27):  # sum of box blurs along both axes: blobs at three scales
        kernel = np.ones(size, dtype=np.float32) / size
        blurred = np.apply_along_axis(np.convolve, 1, noise, kernel, mode='same')
        texture += np.apply_along_axis(np.convolve, 0, blurred, kernel, mode='same')
    texture = (texture - texture.min()) / (texture.max() - texture.min()) * 255
    payloads = []
    for index in range(count):
        image = np.ascontiguousarray(texture[:, index * step:index * step + WIDTH]).astype(np.uint8)
        msg = fill_image(Image(), image, 'mono8')
        msg.header.frame_id = 'dvs'
        payloads.append(_split(bytes(serialize_message(msg))))
    return payloads


def _event_payload(count: int, period_ns: int, seed: int) -> tuple[bytes, bytes]:
    """One serialized packet of ``count`` random events spread over (stamp - period, stamp]."""
    from msg_adapters import encode_event_pointcloud_cdr, make_events

    rng = np.random.default_rng(seed)
    base = 1000 * NS
    offsets = (np.arange(1, count + 1, dtype=np.int64) * period_ns) // count - period_ns  # increasing, last = 0
    events = make_events(base + offsets, rng.integers(0, WIDTH, count), rng.integers(0, HEIGHT, count),
                         rng.integers(0, 2, count))
    return _split(encode_event_pointcloud_cdr(events, stamp_ns=base, frame_id='dvs'))


def publisher_main(conn: Any, settings: dict[str, Any]) -> None:
    """The driver: runs in its own process (its own GIL and DDS participant)."""
    try:
        _publish(conn, settings)
    except BaseException as err:  # report it to the bench instead of ending without a result
        import traceback

        conn.send({'error': f'publisher failed: {type(err).__name__}: {err}\n{traceback.format_exc()}'})
    finally:
        conn.close()


def _publish(conn: Any, settings: dict[str, Any]) -> None:
    import rclpy
    from sensor_msgs.msg import Image, PointCloud2

    from fe_fusion_vpr_ros.node.qos import sensor_qos  # the node's own input QoS

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('vpr_soak_publisher', context=context)
    try:
        images = _image_payloads(settings['distinct_images'], seed=1)
        per_packet = max(1, round(settings['rate'] / settings['packet_hz']))
        normal_ns = round(NS / settings['packet_hz'])
        burst_ns = max(1, round(normal_ns / settings['burst_factor']))
        packets = {normal_ns: _event_payload(per_packet, normal_ns, seed=2),
                   burst_ns: _event_payload(per_packet, burst_ns, seed=3)}
        image_pub = node.create_publisher(Image, IMAGE_TOPIC, sensor_qos(10))
        event_pub = node.create_publisher(PointCloud2, EVENT_TOPIC, sensor_qos(1000))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (image_pub.get_subscription_count()
                                                   and event_pub.get_subscription_count()):
            time.sleep(0.05)
        if not (image_pub.get_subscription_count() and event_pub.get_subscription_count()):
            conn.send({'error': 'the node\'s subscriptions were not discovered within 30 s'})
            return
        time.sleep(0.5)  # let discovery settle on both sides
        seconds = settings['seconds']
        burst_every_ns = round(settings['burst_every'] * NS)
        burst_len_ns = round(settings['burst_s'] * NS)
        max_lag_ns = round(settings['max_lag_ms'] * 1e6)
        image_period_ns = round(NS / settings['image_hz'])
        cpu_start = time.process_time()
        t0 = time.time_ns()
        end = t0 + round(seconds * NS)
        conn.send({'started_ns': t0})
        next_image, next_packet, image_index = t0 + image_period_ns, t0 + normal_ns, 0
        step = normal_ns
        seconds_bins = int(np.ceil(seconds)) + 1
        per_second = np.zeros((seconds_bins, 3), dtype=np.int64)  # packets, events, images published
        counts = {'images': 0, 'packets': 0, 'events': 0, 'burst_packets': 0, 'burst_events': 0,
                  'skipped_images': 0, 'skipped_packets': 0}
        max_lag, publish_s = 0, 0.0
        while True:
            now = time.time_ns()
            if min(next_image, next_packet) >= end:
                break
            due = min(next_image, next_packet)
            if due > now:
                time.sleep((due - now) / NS)
                continue
            lag = now - due
            second = min(seconds_bins - 1, (due - t0) // NS)
            if next_packet <= next_image:
                if lag > max_lag_ns:
                    counts['skipped_packets'] += 1
                else:
                    started = time.perf_counter()
                    event_pub.publish(_stamped(*packets[step], next_packet))
                    publish_s += time.perf_counter() - started
                    counts['packets'] += 1
                    counts['events'] += per_packet
                    per_second[second, :2] += (1, per_packet)
                    if step == burst_ns:
                        counts['burst_packets'] += 1
                        counts['burst_events'] += per_packet
                    max_lag = max(max_lag, lag)
                elapsed = next_packet - t0
                in_burst = burst_every_ns > 0 and elapsed >= burst_every_ns and elapsed % burst_every_ns < burst_len_ns
                step = burst_ns if in_burst else normal_ns
                next_packet += step  # the next packet covers (this stamp, this stamp + step]
            else:
                if lag > max_lag_ns:
                    counts['skipped_images'] += 1
                else:
                    started = time.perf_counter()
                    image_pub.publish(_stamped(*images[image_index % len(images)], next_image))
                    publish_s += time.perf_counter() - started
                    counts['images'] += 1
                    per_second[second, 2] += 1
                    max_lag = max(max_lag, lag)
                image_index += 1
                next_image += image_period_ns
        duration_s = (time.time_ns() - t0) / NS
        conn.send({**counts, 'duration_s': duration_s, 'max_lag_ms': max_lag / 1e6, 'publish_s': publish_s,
                   'cpu_s': time.process_time() - cpu_start, 'per_packet': per_packet,
                   'per_second': per_second.tolist(), 'bursts_s': [
                       (k * settings['burst_every'], k * settings['burst_every'] + settings['burst_s'])
                       for k in range(1, int(seconds / settings['burst_every']) + 1)
                       if k * settings['burst_every'] < seconds] if settings['burst_every'] > 0 else []})
        time.sleep(0.5)  # the last samples leave before the participant goes
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
