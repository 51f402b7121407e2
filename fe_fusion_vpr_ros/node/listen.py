"""``fe-fusion-vpr listen``: print vpr_node's loop-closure candidates as they arrive.

One line per candidate row of ``~/candidates`` in the documented schema (query stamp and
place id, rank, matched place id and stamp, similarity, verified, inliers, position,
orientation, relative rotation and translation direction; null where unknown), as JSON,
until ``--count`` clouds or ``--seconds`` have passed (or Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import numpy as np
import rclpy
from rclpy.qos import QoSProfile
from sensor_msgs.msg import PointCloud2

from msg_adapters import decode_candidate_pointcloud, stamp_to_ns

__all__ = ['candidate_lines', 'main']


def candidate_lines(cloud: PointCloud2) -> list[str]:
    """The JSON lines of one candidates cloud."""
    query_stamp = stamp_to_ns(cloud.header.stamp)
    lines = []
    def known(names: tuple[str, ...], row: np.void) -> list[float] | None:
        values = [float(row[name]) for name in names]
        return None if np.isnan(values).any() else values

    for row in decode_candidate_pointcloud(cloud):
        lines.append(json.dumps({
            'query_stamp_ns': query_stamp, 'query_place_id': int(row['query_place_id']), 'rank': int(row['rank']),
            'place_id': int(row['place_id']), 'place_stamp_ns': int(row['stamp_ns']),
            'similarity': round(float(row['similarity']), 6), 'verified': bool(row['verified']),
            'inliers': int(row['inliers']), 'frame_id': cloud.header.frame_id,
            'position': known(('x', 'y', 'z'), row), 'orientation': known(('ox', 'oy', 'oz', 'ow'), row),
            'rotation': known(('qx', 'qy', 'qz', 'qw'), row), 'translation': known(('tx', 'ty', 'tz'), row)}))
    return lines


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
        for line in candidate_lines(cloud):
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
