"""play -> vpr_node -> listen over real DDS: a ROS 1 bag with dvs_msgs events (not installed here).

``fe-fusion-vpr play`` must convert the ROS 1 image bytes to ROS 2 CDR and re-publish the
dvs_msgs/EventArray events as the standard PointCloud2 transport the node reads;
``fe-fusion-vpr listen`` must print the node's candidates in the documented schema.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip('rclpy')
from test_vpr_node_dds import TINY_MODEL, NodeProcess

from fe_fusion_vpr_ros.network import build_model, save_checkpoint
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives


@pytest.mark.slow
def test_play_feeds_the_node_and_listen_prints_its_candidates(tmp_path: Path, ros_domain: int,
                                                              simulated_drive: SimulatedDrives) -> None:
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, build_model(TINY_MODEL, seed=0))
    bag = simulated_drive(3, 'daytime', 1, route_length=60.0, frame_rate_hz=5.0, duration_s=6.0,
                          fmt='ros1').bag  # dvs_msgs/EventArray events
    node = NodeProcess({'checkpoint': checkpoint, 'optimization': 'eager', 'torch_threads': 1,
                        'keyframe_interval_s': 0.5, 'exclude_recent_s': 0.0, 'k': 3})
    try:
        node.wait_for('vpr_node ready', 60)
        listener = subprocess.Popen([sys.executable, '-m', 'fe_fusion_vpr_ros.cli', 'listen', '--seconds', '25',
                                     '--count', '8'], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        played = subprocess.run([sys.executable, '-m', 'fe_fusion_vpr_ros.cli', 'play', str(bag), '--rate', '2',
                                 '--topics', '/dvs/image_raw', '/dvs/events'],
                                capture_output=True, text=True, timeout=60, check=False)
        out, err = listener.communicate(timeout=40)
    finally:
        returncode = node.stop()
    assert played.returncode == 0, played.stderr
    assert 'played' in played.stdout and returncode == 0, node.output
    rows = [json.loads(line) for line in out.splitlines()]
    assert rows, f'listen printed nothing; node: {node.output}\nlisten: {err}'
    assert all(r['query_place_id'] >= 0 and 0 <= r['place_id'] < r['query_place_id'] for r in rows)
    assert all(set(r) >= {'rank', 'similarity', 'place_stamp_ns', 'verified', 'inliers'} for r in rows)
    assert int(node.output.count('skipped a message')) == 0, node.output  # every played message was valid
