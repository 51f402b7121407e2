"""``fe-fusion-vpr listen``: print vpr_node's loop-closure candidates as they arrive.

One JSON line per candidate row of ``~/candidates``: the query's stamp, place id and
frame, then the candidate as run-bag writes it (rank, matched place id and stamp,
similarity, verified, inliers, position, orientation, relative rotation and translation
direction; null where unknown), until ``--count`` clouds or ``--seconds`` have passed
(or Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

import rclpy
from rclpy.qos import QoSProfile
from sensor_msgs.msg import PointCloud2

from msg_adapters import candidate_record, decode_candidate_pointcloud, stamp_to_ns

__all__ = ['candidate_lines', 'main']


def candidate_lines(cloud: PointCloud2) -> list[str]:
    """The JSON lines of one candidates cloud: the query's stamp, place id and frame, and one candidate each.

    The candidate keys are :func:`msg_adapters.candidate_record`'s, the objects of run-bag's ``candidates``.
    """
    query_stamp = stamp_to_ns(cloud.header.stamp)
    return [json.dumps({'query_stamp_ns': query_stamp, 'query_place_id': int(row['query_place_id']),
                        'frame_id': cloud.header.frame_id, **candidate_record(row)})
            for row in decode_candidate_pointcloud(cloud)]


def main(argv: Sequence[str] | None = None) -> int:
    """Print candidates; returns 0."""
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr listen', description=__doc__.split('\n\n')[0])
    parser.add_argument('--topic', default='/vpr_node/candidates', help='the candidates topic')
    parser.add_argument('--count', type=int, default=0, help='stop after this many clouds (0 = never)')
    parser.add_argument('--seconds', type=float, default=0.0, help='stop after this long (0 = never)')
    args = parser.parse_args(list(argv or []))
    rclpy.init()
    node = rclpy.create_node('fe_fusion_vpr_listen')
    received = [0]

    def on_cloud(cloud: PointCloud2) -> None:
        received[0] += 1
        try:
            lines = candidate_lines(cloud)
        except Exception as err:  # a malformed cloud is reported and skipped; listening goes on
            print(f'skipped a cloud on {args.topic}: {type(err).__name__}: {err}', file=sys.stderr, flush=True)
            return
        for line in lines:
            print(line, flush=True)

    node.create_subscription(PointCloud2, args.topic, on_cloud, QoSProfile(depth=100))
    deadline = time.monotonic() + args.seconds if args.seconds else None
    try:
        while rclpy.ok() and not (args.count and received[0] >= args.count) and not (
                deadline and time.monotonic() > deadline):
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
