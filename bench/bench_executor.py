"""Executor micro-benchmark: how many raw event packets/s one rclpy subscription takes at 1 kHz.

The soak benchmark's publisher (``_common.publisher_main``: 25 Hz 346x260 mono8
images and ``sensor_msgs/PointCloud2`` packets of 5000 events at ``--packet-hz``, each
re-stamped on one schedule, no bursts by default) runs in its own process; the subscriber
runs in another fresh process per variant (its own GIL and DDS participant, like the node)
with the node's subscriptions (images depth 10, events depth 1000, both best effort,
events ``raw=True``, a ``message_lost`` counter on each) and the node's 20 ms poll timer.

Variants: an executor (``single``: ``SingleThreadedExecutor``, ``multi2``:
``MultiThreadedExecutor(num_threads=2)``, ``events``: ``rclpy.experimental.EventsExecutor``,
``poll``: no executor, a thread that takes messages in a loop: what DDS delivers without
any executor) crossed with a callback (``noop``: count the message; ``decode``: the node's
path, ``KeyframeIngestion.add_events`` inside ``ingesting('events')`` for events and
``message_to_gray`` + ``add_image`` for images, keyframes counted and dropped) and
optionally ``+batch``: each callback also takes every further message already queued on
both subscriptions, round-robin (``Subscription.handle.take_message``, for up to the
node's own drain budget, ``vpr_node._DRAIN_BUDGET_S``; events alone would starve the
images) before it returns, as ``vpr_node`` does, so the executor's per-message cost is
paid once per batch.

Reported per variant: packets published (and the publisher's achieved rate, lag, CPU:
is the publisher the bottleneck?), packets and images received, packets/s accepted over
the publishing time, lost as reported by DDS (``message_lost``), missing (published -
received), and the subscriber's CPU (cores). Results go to ``bench/results/bench_executor.md``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import random
import sys
import threading
import time
from pathlib import Path
from typing import Any

import _common

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results' / 'bench_executor.md'
EXECUTORS = ('single', 'multi2', 'events', 'poll')
CALLBACKS = ('noop', 'decode')
EVENT_MSGTYPE = 'sensor_msgs/msg/PointCloud2'


def _make_executor(kind: str, context: Any) -> Any:
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    if kind == 'multi2':
        from rclpy.executors import MultiThreadedExecutor
        return MultiThreadedExecutor(num_threads=2, context=context)
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    msg = f'unknown executor {kind!r}'
    raise ValueError(msg)


def _subscriber_main(conn: Any, variant: str) -> None:
    """One variant in its own process: reports 'ready', spins until told 'stop', reports counts."""
    try:
        conn.send(_subscribe(conn, variant))
    except BaseException as err:
        import traceback

        conn.send({'error': f'subscriber failed: {type(err).__name__}: {err}\n{traceback.format_exc()}'})
    finally:
        conn.close()


def _subscribe(conn: Any, variant: str) -> dict[str, Any]:
    import rclpy
    from rclpy.event_handler import SubscriptionEventCallbacks
    from sensor_msgs.msg import Image, PointCloud2

    from fe_fusion_vpr_ros.node.qos import sensor_qos
    from fe_fusion_vpr_ros.node.vpr_node import _DRAIN_BUDGET_S  # +batch drains exactly as long as the node
    from fe_fusion_vpr_ros.pipeline import KeyframeIngestion, PipelineConfig
    from msg_adapters import message_to_gray, stamp_to_ns

    kind, callback, *options = variant.split('+')
    batch = 'batch' in options
    decode = callback == 'decode'

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_executor_subscriber', context=context)
    ingestion = KeyframeIngestion(PipelineConfig(keyframe_interval_s=0.2))  # as the soak node; no network
    counts = {'packets': 0, 'images': 0, 'keyframes': 0, 'batches': 0, 'largest_batch': 0,
              'lost_packets': 0, 'lost_images': 0, 'errors': 0}
    callback_s = [0.0]
    now_ns = node.get_clock().now

    def on_packet(data: bytes) -> None:
        counts['packets'] += 1
        if decode:
            try:
                with ingestion.ingesting('events'):
                    counts['keyframes'] += len(ingestion.add_events(data, EVENT_MSGTYPE, 'cdr',
                                                                    now_ns=now_ns().nanoseconds))
            except Exception:
                counts['errors'] += 1

    def on_image_message(msg: Any) -> None:
        counts['images'] += 1
        if decode:
            try:
                with ingestion.ingesting('images'):
                    gray = message_to_gray(msg)
                    counts['keyframes'] += len(ingestion.add_image(gray, stamp_to_ns(msg.header.stamp),
                                                                   now_ns=now_ns().nanoseconds))
            except Exception:
                counts['errors'] += 1

    subs: list[tuple[Any, Any]] = []  # (subscription, handler), filled below

    def drain() -> None:
        """Take what is queued on both subscriptions, round-robin, for up to the node's drain budget."""
        taken = 1
        deadline = time.monotonic() + _DRAIN_BUDGET_S
        while time.monotonic() < deadline:
            idle = True
            for sub, handler in subs:
                with sub.handle:
                    message = sub.handle.take_message(sub.msg_type, sub.raw)
                if message is not None:
                    handler(message[0])
                    idle = False
                    taken += 1
            if idle:
                break
        counts['batches'] += 1
        counts['largest_batch'] = max(counts['largest_batch'], taken)

    def on_events(data: bytes) -> None:
        started = time.perf_counter()
        on_packet(data)
        if batch:
            drain()
        callback_s[0] += time.perf_counter() - started

    def on_image(msg: Any) -> None:
        on_image_message(msg)
        if batch:
            drain()

    def on_timer() -> None:
        if decode:
            counts['keyframes'] += len(ingestion.poll(now_ns().nanoseconds))

    def lost(role: str) -> SubscriptionEventCallbacks:
        def count(info: Any) -> None:
            counts[f'lost_{role}'] += int(info.total_count_change)
        return SubscriptionEventCallbacks(message_lost=count)

    image_sub = node.create_subscription(Image, _common.IMAGE_TOPIC, on_image, sensor_qos(10), raw=not decode,
                                         event_callbacks=lost('images'))
    events_sub = node.create_subscription(PointCloud2, _common.EVENT_TOPIC, on_events, sensor_qos(1000), raw=True,
                                          event_callbacks=lost('packets'))
    subs.extend([(events_sub, on_packet), (image_sub, on_image_message)])
    stop = threading.Event()
    threading.Thread(target=lambda: (conn.recv(), stop.set()), daemon=True).start()
    conn.send({'ready': True})
    cpu_start, wall_start = time.process_time(), time.monotonic()
    if kind == 'poll':
        # No executor: take whatever is queued, sleep 0.1 ms when nothing is (what DDS delivers).
        while not stop.is_set():
            idle = True
            for sub, handler in ((events_sub, on_packet), (image_sub, on_image_message)):
                with sub.handle:
                    message = sub.handle.take_message(sub.msg_type, sub.raw)
                if message is not None:
                    handler(message[0])
                    idle = False
            if idle:
                time.sleep(1e-4)
    else:
        node.create_timer(0.02, on_timer)
        executor = _make_executor(kind, context)
        executor.add_node(node)
        # spin() is this loop for the two rclpy executors; the EventsExecutor's own spin() fires no
        # timer and ignores SIGINT here (rclpy 7.1.5), its spin_once() works.
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        executor.remove_node(node)
        executor.shutdown()
    result = {**counts, 'cpu_s': time.process_time() - cpu_start, 'wall_s': time.monotonic() - wall_start,
              'callback_s': callback_s[0], 'frames': ingestion.stats.frames,
              'accepted_events': ingestion.stats.event_messages}
    node.destroy_node()
    rclpy.shutdown(context=context)
    return result


def _run_variant(variant: str, args: argparse.Namespace) -> dict[str, Any]:
    spawn = multiprocessing.get_context('spawn')
    sub_conn, sub_child = spawn.Pipe()
    subscriber = spawn.Process(target=_subscriber_main, args=(sub_child, variant), daemon=True)
    subscriber.start()
    ready = sub_conn.recv() if sub_conn.poll(120) else {'error': 'subscriber not ready within 120 s'}
    if 'ready' not in ready:
        subscriber.kill()
        return {'variant': variant, 'pub': {}, 'sub': ready}
    receiver, sender = spawn.Pipe(duplex=False)
    publisher = spawn.Process(target=_common.publisher_main, args=(sender, {
        'seconds': args.seconds, 'rate': args.rate, 'packet_hz': args.packet_hz, 'image_hz': args.image_hz,
        'burst_every': 0, 'burst_s': 0, 'burst_factor': 1, 'max_lag_ms': 50.0, 'distinct_images': 10}),
        daemon=True)
    publisher.start()
    sender.close()
    published: dict[str, Any] = {'error': 'publisher gave no result'}
    deadline = time.monotonic() + args.seconds + 120
    while time.monotonic() < deadline:
        if receiver.poll(0.5):
            try:
                message = receiver.recv()
            except EOFError:
                break
            if 'started_ns' not in message:
                published = message
                break
    publisher.join(10)
    time.sleep(args.settle_s)
    sub_conn.send('stop')
    received = sub_conn.recv() if sub_conn.poll(60) else {'error': 'subscriber gave no result'}
    subscriber.join(10)
    if subscriber.is_alive():
        subscriber.kill()
    return {'variant': variant, 'pub': published, 'sub': received}


def _row(result: dict[str, Any]) -> str:
    pub, sub = result['pub'], result['sub']
    if 'error' in pub or 'error' in sub:
        return f"| {result['variant']} | {pub.get('error', '')} {sub.get('error', '')} |" .replace('\n', ' ')
    duration = pub['duration_s']
    missing = pub['packets'] - sub['packets']
    batch = (f"{sub['packets'] / max(sub['batches'], 1):.1f} / {sub['largest_batch']}" if sub['batches'] else '')
    return (f"| {result['variant']} | {pub['packets']} ({pub['packets'] / duration:.0f}/s, lag max "
            f"{pub['max_lag_ms']:.1f} ms, {pub['skipped_packets']} skipped, CPU "
            f"{pub['cpu_s'] / duration:.2f}) | {sub['packets']} | **{sub['packets'] / duration:.0f}** | "
            f"{missing} ({100 * missing / max(pub['packets'], 1):.1f}%) | {sub['lost_packets']} | "
            f"{pub['images']} / {sub['images']} ({sub['lost_images']}) | {sub['cpu_s'] / sub['wall_s']:.2f} | "
            f"{1e6 * sub['callback_s'] / max(sub['packets'], 1):.0f} | {batch} | {sub['errors']} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=15.0, help='publishing time per variant')
    parser.add_argument('--rate', type=float, default=5e6, help='events per second')
    parser.add_argument('--packet-hz', type=float, default=1000.0, help='event packets per second')
    parser.add_argument('--image-hz', type=float, default=25.0, help='images per second')
    parser.add_argument('--settle-s', type=float, default=1.0, help='wait after publishing before the counts')
    parser.add_argument('--variants', nargs='*', default=None,
                        help='EXECUTOR+CALLBACK[+batch] (default: every executor x callback, then +batch for '
                             'single and multi2)')
    parser.add_argument('--domain', type=int, default=None, help='ROS_DOMAIN_ID (default: random in 101-200)')
    parser.add_argument('--results', type=Path, default=RESULTS, help='where the report goes')
    args = parser.parse_args(argv)
    command = _common.command_line(__file__, argv)
    variants = args.variants or ([f'{e}+{c}' for c in CALLBACKS for e in EXECUTORS]
                                 + [f'{e}+{c}+batch' for c in CALLBACKS for e in ('single', 'multi2')])
    os.environ['ROS_DOMAIN_ID'] = str(args.domain if args.domain is not None else random.randint(101, 200))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    load_before = os.getloadavg()[0]
    results = []
    for variant in variants:
        print(f'{variant} ...', flush=True)
        results.append(_run_variant(variant, args))
        print(_row(results[-1]), flush=True)
    lines = [
        '# bench_executor: raw event packets/s one rclpy subscription takes, per executor and callback', '',
        f'Command: `{command}`', '',
        _common.machine_header(
            _common.cpu_kind(), f'{os.cpu_count()} CPUs shared with other processes (timings are noisy: compare rows '
            'of one run)', f'Python {platform.python_version()}', f'RMW {_common.rmw_implementation()}; load average '
            f'{load_before:.1f} before, {os.getloadavg()[0]:.1f} after. Publisher and subscriber are separate '
            f'processes; {args.seconds:g} s per variant at {args.packet_hz:g} packets/s of '
            f'{round(args.rate / args.packet_hz)} events plus {args.image_hz:g} Hz images.'), '',
        '| variant | packets published (rate, lag, publisher CPU cores) | received | accepted /s | missing '
        '| DDS message_lost | images pub / recv (DDS lost) | subscriber CPU cores | event callback us / packet '
        '| batch mean / max | errors |',
        '|---|---|---|---|---|---|---|---|---|---|---|',
        *(_row(result) for result in results), '',
    ]
    _common.write_results(args.results, '\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
