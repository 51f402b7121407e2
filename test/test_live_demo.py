"""``./scripts/demo.sh --live`` at a tiny scale: vpr_node over DDS, fed by play, judged by the listener.

The live demo must make its map (with verification features), run the node in localize
mode as its own process, play the held-out sunset drive into it, print each loop closure
as it arrives, stop the node cleanly (exit 0) and write its results, whose figures must
agree with the printed lines.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip('rclpy')
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, load_model_config

TINY = {'name': 'tiny', 'input': {'height': 64, 'width': 64}, 'netvlad_clusters': 8, 'fusion_channels': 32}


@pytest.mark.slow
def test_live_demo_runs_the_node_on_the_played_drive_and_stops_it_cleanly(tmp_path: Path, ros_domain: int) -> None:
    model = tmp_path / 'tiny.yaml'
    tiny = load_model_config({**load_model_config(DEFAULT_MODEL).to_dict(), **TINY})
    model.write_text(yaml.safe_dump(tiny.to_dict()))
    out = tmp_path / 'demo'
    run = subprocess.run([sys.executable, '-m', 'fe_fusion_vpr_ros.cli', 'live-demo', '--out', str(out),
                          '--route-length', '40', '--duration', '6', '--spacing', '1', '--radius', '2',
                          '--model', str(model), '--interval', '0.5', '--optimization', 'eager'],
                         capture_output=True, text=True, timeout=600, check=False)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    results = json.loads((out / 'live' / 'results.json').read_text())
    assert results['network'] == 'untrained' and results['node_stopped_cleanly']
    lines = [line for line in run.stdout.splitlines() if re.match(r'\s+t=\s*[\d.]+ s ', line)]
    assert results['queries'] == len(lines) >= 5, run.stdout
    assert results['verified_queries'] == sum('none verified' not in line for line in lines)
    assert 0.0 <= results['recall@1'] <= 1.0
    database = PlaceDatabase.load(out / 'live' / 'map', model_fingerprint=None, dimension=None)
    assert len(database) == results['map_places'] and database.places_with_features == len(database)
