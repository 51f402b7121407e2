"""The README's main job, end to end at a tiny scale: simulate, map, query, evaluate."""

from __future__ import annotations

import json
from pathlib import Path

from fe_fusion_vpr_ros.cli import main
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.network import load_checkpoint


def test_demo_writes_a_verified_map_results_and_plot(tmp_path: Path) -> None:
    out = tmp_path / 'demo'
    assert main(['demo', '--out', str(out), '--route-length', '40', '--duration', '2', '--spacing', '2']) == 0
    results = json.loads((out / 'results.json').read_text())
    assert results['trained'] is False and set(results['results']) == {'sunset', 'night'}
    for metrics in results['results'].values():
        assert metrics['queries'] > 0
        assert 0.0 <= metrics['recall@1'] <= metrics['recall@5'] <= metrics['recall@10'] <= 1.0
    checkpoint = load_checkpoint(out / 'models' / 'fe_fusion_demo.pt')
    database = PlaceDatabase.load(out / 'maps' / 'daytime', model_fingerprint=checkpoint.fingerprint,
                                  dimension=checkpoint.descriptor_dim)
    assert len(database) == results['map_places'] > 0
    assert (out / 'pr_curves.png').stat().st_size > 1000
