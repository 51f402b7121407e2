"""``fe-fusion-vpr live-demo`` (``./scripts/demo.sh --live``): vpr_node live, on the simulated drives.

1. The demo's simulated bags (made, or reused from an earlier ``./scripts/demo.sh``).
2. The network: the demo's trained checkpoint when an earlier demo left one, else the
   untrained network with k-means NetVLAD centroids (said so).
3. A map of the held-out daytime drive, with verification features, saved atomically.
4. ``vpr_node`` in localize mode on that map, as its own process, with the simulated
   camera's intrinsics; ``fe-fusion-vpr play`` publishes the held-out query drive (images
   and events, real time or ``--rate``) into DDS; this process listens to
   ``~/candidates`` and ``~/pose`` and prints each loop closure as it arrives, judged
   against the simulator's ground truth (correct within ``--radius``). Then it stops the
   node with SIGINT (the node exits 0) and writes ``live/results.json``.

Every process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on a domain of its own
(``ROS_DOMAIN_ID`` when set, else one picked from this process id), so the simulated
camera never reaches a robot's real topics.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.atomic import atomic_write_text
from fe_fusion_vpr_ros.bag import BagReader
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, DescriptorExtractor
from fe_fusion_vpr_ros.node.processes import ChildProcess, node_command
from fe_fusion_vpr_ros.pipeline import PipelineConfig
from fe_fusion_vpr_ros.positions import PositionTrack
from fe_fusion_vpr_ros.sim.writer import manifest_path
from fe_fusion_vpr_ros.verification import CameraIntrinsics
from msg_adapters import NS_PER_S, decode_candidate_pointcloud, pose_message_to_pose, stamp_to_ns

__all__ = ['main']

_READY_TIMEOUT_S = 120.0
_GRACE_S = 4.0  # after play ends: the last keyframes are still being answered


class LiveDemoError(FeFusionVprError):
    """The live demo could not run (a process failed to start or ended early)."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr live-demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('demo_output'), help='the demo output directory')
    parser.add_argument('--query', default='sunset', choices=demo.QUERIES, help='held-out drive to play')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed (1 = real time)')
    parser.add_argument('--interval', type=float, default=1.0, help="the node's keyframe_interval_s")
    parser.add_argument('--sequence-length', type=int, default=PipelineConfig.sequence_length,
                        help="the node's sequence_length (1 = single keyframes; default %(default)s)")
    parser.add_argument('--route-length', type=float, default=240.0, help='closed route length (m)')
    parser.add_argument('--seed', type=int, default=7, help='world seed')
    parser.add_argument('--duration', type=float, default=None, help='cut each traverse after this many seconds')
    parser.add_argument('--spacing', type=float, default=4.0, help='one map place per this many metres')
    parser.add_argument('--radius', type=float, default=10.0, help='a loop closure is correct within this many metres')
    parser.add_argument('--model', default=DEFAULT_MODEL, help='model variant of the untrained network')
    parser.add_argument('--optimization', default='auto', help="the node's inference path")
    return parser


def _network(args: argparse.Namespace, bags: dict) -> tuple[Path, str]:
    """The trained checkpoint of an earlier demo run, else a freshly initialized untrained one."""
    results = args.out / 'results.json'
    if results.is_file():
        trained = Path(json.loads(results.read_text(encoding='utf-8')).get('checkpoints', {}).get('trained', ''))
        if trained.is_file():
            return trained, 'trained'
    checkpoint = args.out / 'models' / 'fe_fusion_untrained.pt'
    print('  no trained network from an earlier ./scripts/demo.sh: using the untrained one (k-means NetVLAD)')
    demo.untrained_network(bags[('train', 'daytime')], args, checkpoint)
    return checkpoint, 'untrained'


def _ground_truth(bag: Path) -> PositionTrack:
    with BagReader(bag) as reader:
        poses = [pose_message_to_pose(reader.deserialize(message))
                 for message in reader.messages(topics=[demo.GROUND_TRUTH.position_topic])]
    if not poses:
        msg = f'{bag}: no {demo.GROUND_TRUTH.position_topic} messages (not a simulated bag?)'
        raise LiveDemoError(msg)
    return PositionTrack([p.stamp_ns for p in poses], [p.position for p in poses])


def _environment() -> dict[str, str]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    return env


def _judge(cloud: Any, truth: PositionTrack, radius_m: float) -> dict[str, Any]:
    """One query's outcome: top-1 and best verified match, with their errors against the ground truth."""
    stamp = stamp_to_ns(cloud.header.stamp)
    pose = truth.at(stamp, max_gap_ns=NS_PER_S)
    rows = decode_candidate_pointcloud(cloud)
    where = np.asarray(pose[0][:2]) if pose is not None else None  # (position, orientation)

    def error(row: Any) -> float:
        return float(np.hypot(row['x'] - where[0], row['y'] - where[1])) if where is not None else math.nan

    verified = rows[rows['verified'] == 1]
    record = {'stamp_ns': stamp, 'candidates': len(rows), 'top1_place': int(rows['place_id'][0]) if len(rows) else None,
              'top1_similarity': float(rows['similarity'][0]) if len(rows) else None,
              'top1_error_m': error(rows[0]) if len(rows) else math.nan,
              'verified_place': int(verified['place_id'][0]) if len(verified) else None,
              'verified_inliers': int(verified['inliers'][0]) if len(verified) else 0,
              'verified_error_m': error(verified[0]) if len(verified) else math.nan}
    record['top1_correct'] = bool(record['top1_error_m'] <= radius_m)
    record['verified_correct'] = bool(record['verified_error_m'] <= radius_m)
    return record


def _listen(env: dict[str, str], play: ChildProcess, truth: PositionTrack, radius_m: float,
            ) -> tuple[list[dict], list[float]]:
    """Spin a listener until ``play`` has ended and the node had time to answer the last keyframes."""
    os.environ.update({key: env[key] for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import PointCloud2

    records: list[dict] = []
    pose_errors: list[float] = []

    def on_cloud(cloud: PointCloud2) -> None:
        record = _judge(cloud, truth, radius_m)
        records.append(record)
        seconds = (record['stamp_ns'] - int(truth.stamps_ns[0])) / NS_PER_S  # since the drive began
        verified = (f'verified {record["verified_place"]} ({record["verified_inliers"]} inliers, '
                    f'{record["verified_error_m"]:.1f} m {"ok" if record["verified_correct"] else "WRONG"})'
                    if record['verified_place'] is not None else 'none verified')
        top = (f'best {record["top1_place"]} sim {record["top1_similarity"]:.2f} {record["top1_error_m"]:.1f} m '
               f'{"ok" if record["top1_correct"] else "WRONG"}' if record['top1_place'] is not None else 'no candidate')
        print(f'  t={seconds:6.1f} s  {top}; {verified}', flush=True)

    def on_pose(msg: PoseWithCovarianceStamped) -> None:
        pose = truth.at(stamp_to_ns(msg.header.stamp), max_gap_ns=NS_PER_S)
        if pose is not None:
            p = msg.pose.pose.position
            pose_errors.append(float(math.hypot(p.x - pose[0][0], p.y - pose[0][1])))

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('fe_fusion_vpr_live_demo', context=context)
        node.create_subscription(PointCloud2, '/vpr_node/candidates', on_cloud, QoSProfile(depth=100))
        node.create_subscription(PoseWithCovarianceStamped, '/vpr_node/pose', on_pose, QoSProfile(depth=100))
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        ended: float | None = None
        while ended is None or time.monotonic() < ended + _GRACE_S:
            executor.spin_once(timeout_sec=0.05)
            if ended is None and play.process.poll() is not None:
                ended = time.monotonic()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    return records, pose_errors


def _summary(records: list[dict], pose_errors: list[float]) -> dict[str, Any]:
    answered = [r for r in records if r['candidates']]
    verified = [r for r in records if r['verified_place'] is not None]
    return {'queries': len(records), 'queries_with_candidates': len(answered),
            'recall@1': sum(r['top1_correct'] for r in records) / len(records) if records else 0.0,
            'verified_queries': len(verified),
            'verified_precision': sum(r['verified_correct'] for r in verified) / len(verified) if verified else None,
            'pose_messages': len(pose_errors),
            'pose_error_median_m': float(np.median(pose_errors)) if pose_errors else None,
            'pose_error_p90_m': float(np.percentile(pose_errors, 90)) if pose_errors else None}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the live demo; returns 0 when the node answered and stopped cleanly."""
    args = _parser().parse_args(list(argv or []))
    started = time.monotonic()
    bags = demo.simulate_drives(args.out / 'bags', args, step='[1/4]')
    print('[2/4] network')
    checkpoint, kind = _network(args, bags)
    extractor = DescriptorExtractor.from_checkpoint(checkpoint)
    print(f'  {kind} network {extractor.fingerprint[:12]} ({checkpoint})')
    print('[3/4] map: the held-out daytime drive, with verification features')
    reference = demo.describe_drive(bags[('test', 'daytime')], extractor, args.spacing, features=True)
    database = PlaceDatabase.create(extractor.descriptor_dim, extractor.fingerprint)
    database.add(reference.descriptors, list(reference.places), features=reference.features or None)
    map_path = args.out / 'live' / 'map'
    version = database.save(map_path, replace=True)  # replaces an earlier live demo's map
    print(f'  {len(database)} places -> {version}')
    query_bag = bags[('test', args.query)]
    camera = CameraIntrinsics.from_manifest(manifest_path(query_bag))
    truth = _ground_truth(query_bag)
    env = _environment()
    print(f'[4/4] live: vpr_node (localize) <- play {query_bag.name} at {args.rate:g}x '
          f'(ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}, localhost only)')
    parameters = {'checkpoint': checkpoint, 'map_mode': 'localize', 'map_path': map_path, 'k': 5,
                  'keyframe_interval_s': args.interval, 'exclude_recent_s': 0.0, 'optimization': args.optimization,
                  'camera_fx': camera.fx, 'camera_fy': camera.fy, 'camera_cx': camera.cx, 'camera_cy': camera.cy,
                  'camera_info_topic': '', 'sequence_length': args.sequence_length}
    node = ChildProcess('vpr_node', node_command(parameters), env)
    records: list[dict] = []
    pose_errors: list[float] = []
    try:
        node.wait_for('vpr_node ready', _READY_TIMEOUT_S)
        time.sleep(1.0)  # discovery: the node's subscriptions must see play's publishers
        play = ChildProcess('play', [sys.executable, '-u', '-m', 'fe_fusion_vpr_ros.cli', 'play', str(query_bag),
                                     '--rate', str(args.rate), '--topics', '/dvs/image_raw', '/dvs/events',
                                     '--no-clock'], env)
        records, pose_errors = _listen(env, play, truth, args.radius)
        if play.stop() != 0:
            msg = f'play failed:\n{play.output[-2000:]}'
            raise LiveDemoError(msg)
    finally:
        returncode = node.stop()
    if returncode != 0:
        msg = f'vpr_node exited with {returncode}:\n{node.output[-3000:]}'
        raise LiveDemoError(msg)
    summary = {'network': kind, 'checkpoint': str(checkpoint), 'query': args.query, 'rate': args.rate,
               'sequence_length': args.sequence_length,
               'radius_m': args.radius, 'map_places': len(database), **_summary(records, pose_errors),
               'node_stopped_cleanly': True, 'seconds': round(time.monotonic() - started, 1)}
    atomic_write_text(args.out / 'live' / 'results.json', json.dumps(summary, indent=2) + '\n')
    precision = summary['verified_precision']
    print(f'\n  {summary["queries"]} loop-closure queries answered live; Recall@1 {summary["recall@1"]:.2f} '
          f'(correct within {args.radius:g} m); {summary["verified_queries"]} verified, precision '
          + (f'{precision:.2f}' if precision is not None else '-')
          + (f'; ~/pose error median {summary["pose_error_median_m"]:.1f} m' if pose_errors else '')
          + f'\n  node stopped cleanly; results in {args.out}/live/results.json ({summary["seconds"]:.0f} s)')
    return 0
