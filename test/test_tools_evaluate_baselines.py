"""evaluate --baseline sad and --sequence-length on real simulated bags, against a longhand SAD.

The expected SAD figures are computed here from the replayed keyframes with OpenCV and
numpy written out (resize, patch normalisation, mean absolute difference, argmin, distance
to the query's ground truth), not with :mod:`fe_fusion_vpr_ros.matching`.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from fe_fusion_vpr_ros.cli import main
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.pipeline import PipelineConfig
from fe_fusion_vpr_ros.recordings import GeoReference, RecordingOptions, open_recording, replay_bag
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives

SPACING, RADIUS = '2', 3.0
TRUTH = RecordingOptions(position_topic='/ground_truth/pose')


pytestmark = pytest.mark.slow  # two simulated drives through the tools


@pytest.fixture(scope='module')
def drives(simulated_drive: SimulatedDrives) -> dict[str, Path]:
    """A daytime map drive and a sunset query drive of one world."""
    return {condition: simulated_drive(5, condition, seed, route_length=60.0, duration_s=9.0).bag
            for condition, seed in (('daytime', 1), ('sunset', 2))}


def _longhand_thumbnail(gray: np.ndarray) -> np.ndarray:
    small = cv2.resize(gray.astype(np.float32), (64, 48), interpolation=cv2.INTER_AREA).astype(np.float64)
    out = np.zeros_like(small)
    for row in range(0, 48, 8):
        for col in range(0, 64, 8):
            patch = small[row:row + 8, col:col + 8]
            if patch.std() > 1e-3:
                out[row:row + 8, col:col + 8] = (patch - patch.mean()) / patch.std()
    return out.reshape(-1)


def _keyframes(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    config = PipelineConfig.distance_keyframes(float(SPACING))
    topics, ingestion = open_recording(bag, TRUTH, config, GeoReference())
    frames = list(replay_bag(bag, ingestion, topics, reference=GeoReference()))
    return (np.stack([_longhand_thumbnail(k.gray) for k in frames]),
            np.array([k.position for k in frames], dtype=np.float64))


def _rows(out: Path, bag: Path, radius: float = RADIUS) -> dict[str, dict]:
    report = json.loads((out / 'results.json').read_text())
    return {('sad' if row['matcher'] == 'sad' else 'fe_fusion') + (f'+{row["sequence_length"]}'
            if row['sequence_length'] > 1 else ''): row for row in report['comparison'][bag.name]
            if row['radius_m'] == radius}


def test_the_sad_baseline_is_scored_on_the_same_keyframes_with_sequences(drives: dict, tiny_model: str,
                                                                         tmp_path: Path, capsys) -> None:
    common = ['--model', tiny_model, '--position-topic', '/ground_truth/pose', '--optimization', 'eager',
              '--spacing-m', SPACING]
    assert main(['build-map', str(drives['daytime']), '--out', str(tmp_path / 'map'), '--thumbnails',
                 '--no-features', *common]) == 0
    assert main(['evaluate', '--map', str(tmp_path / 'map'), str(drives['sunset']), '--out', str(tmp_path / 'eval'),
                 '--baseline', 'sad', '--sequence-length', '1,4', '--radius-m', f'{RADIUS},1', '--k', '1,5',
                 *common]) == 0
    rows = _rows(tmp_path / 'eval', drives['sunset'])
    assert set(rows) == {'fe_fusion+4', 'sad', 'sad+4'}
    map_thumbnails, map_positions = _keyframes(drives['daytime'])
    query_thumbnails, query_positions = _keyframes(drives['sunset'])
    differences = np.abs(query_thumbnails[:, None, :] - map_thumbnails[None, :, :]).mean(axis=2)
    best = differences.argmin(axis=1)
    correct = np.linalg.norm(map_positions[best] - query_positions, axis=1) <= RADIUS
    has_positive = (np.linalg.norm(query_positions[:, None] - map_positions[None], axis=2) <= RADIUS).any(axis=1)
    assert rows['sad']['queries'] == len(query_positions)
    assert rows['sad']['recall@1'] == pytest.approx(correct[has_positive].mean())
    assert rows['sad+4']['shorter_sequences'] == 3
    assert 0.0 <= rows['sad']['recall@100%precision'] <= rows['sad']['recall@99%precision'] <= rows['sad']['recall@1']
    # Every query in the denominator (VPR-methods-evaluation), and a second radius from the same run.
    assert rows['sad']['recall@1_all_queries'] == pytest.approx(correct.mean())
    assert rows['sad']['queries_without_positive'] == int((~has_positive).sum())
    distances = np.linalg.norm(query_positions[:, None] - map_positions[None], axis=2)
    near = _rows(tmp_path / 'eval', drives['sunset'], radius=1.0)['sad']
    assert near['recall@1_all_queries'] == pytest.approx((distances[np.arange(len(best)), best] <= 1.0).mean())
    assert near['queries_without_positive'] == int((distances.min(axis=1) > 1.0).sum())
    report = json.loads((tmp_path / 'eval' / 'results.json').read_text())
    assert report['radii_m'] == [RADIUS, 1.0] and set(report['results_by_radius']) == {'3', '1'}
    assert report['results'][drives['sunset'].name] == report['results_by_radius']['3'][drives['sunset'].name]
    table = (tmp_path / 'eval' / 'results.md').read_text()
    assert '| sad + sequence 4 | 1 |' in table and '| sad + sequence 4 | 3 |' in table
    assert 'untrained network' in table and 'R@1 all' in table and 'R@99%P' in table
    # The same figures from a map without thumbnails, given its reference bag instead.
    assert main(['build-map', str(drives['daytime']), '--out', str(tmp_path / 'bare'), '--no-features',
                 *common]) == 0
    assert main(['evaluate', '--map', str(tmp_path / 'bare'), str(drives['sunset']), '--out', str(tmp_path / 'e2'),
                 '--baseline', 'sad', '--map-bags', str(drives['daytime']), '--radius-m', str(RADIUS),
                 '--k', '1,5', *common]) == 0
    assert _rows(tmp_path / 'e2', drives['sunset'])['sad']['recall@1'] == rows['sad']['recall@1']
    capsys.readouterr()
    assert main(['evaluate', '--map', str(tmp_path / 'bare'), str(drives['sunset']), '--out', str(tmp_path / 'e3'),
                 '--baseline', 'sad', *common]) == 2
    assert 'stores SAD thumbnails for 0 of its' in capsys.readouterr().err
    assert PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None).places_with_thumbnails > 0


@pytest.mark.parametrize('lengths', ['0', '-2', '3,x'])
def test_a_bad_sequence_length_is_refused_before_any_replay(lengths: str, tmp_path: Path, capsys) -> None:
    assert main(['evaluate', '--map', str(tmp_path / 'none'), str(tmp_path / 'none.mcap'), '--out', str(tmp_path),
                 '--sequence-length', lengths]) == 2
    assert '--sequence-length' in capsys.readouterr().err


@pytest.mark.parametrize('radii', ['0', '10,-5', '10,x', 'nan'])
def test_a_bad_radius_is_refused_before_any_replay(radii: str, tmp_path: Path, capsys) -> None:
    assert main(['evaluate', '--map', str(tmp_path / 'none'), str(tmp_path / 'none.mcap'), '--out', str(tmp_path),
                 '--radius-m', radii]) == 2
    assert 'expected comma-separated positive distances' in capsys.readouterr().err


def test_live_sequence_matching_through_run_bag_equals_the_offline_matcher(drives: dict, tiny_model: str,
                                                                           tmp_path: Path) -> None:
    common = ['--model', tiny_model, '--position-topic', '/ground_truth/pose', '--optimization', 'eager']
    assert main(['build-map', str(drives['daytime']), '--out', str(tmp_path / 'map'), '--no-features',
                 '--spacing-m', SPACING, *common]) == 0
    parameters = [f'model:={tiny_model}', 'optimization:=eager', 'map_mode:=localize', f'map_path:={tmp_path / "map"}',
                  'verify:=false', 'sequence_length:=4', 'sequence_band_k:=1000', 'exclude_recent_s:=0', 'k:=3',
                  f'min_travel_m:={SPACING}', 'keyframe_interval_s:=0.000000001']
    assert main(['run-bag', str(drives['sunset']), '--out', str(tmp_path / 'live.jsonl'), '--position-topic',
                 '/ground_truth/pose', *[arg for p in parameters for arg in ('-p', p)]]) == 0
    live = [json.loads(line) for line in (tmp_path / 'live.jsonl').read_text().splitlines()]
    # Offline: the same keyframes described by the same network, every place a line end.
    from fe_fusion_vpr_ros.matching import SequenceSettings, match_sequences
    from fe_fusion_vpr_ros.pipeline import build_extractor
    from fe_fusion_vpr_ros.recordings import describe_recording

    config = PipelineConfig.distance_keyframes(float(SPACING), model=tiny_model, optimization='eager', verify=False)
    queries = describe_recording(drives['sunset'], build_extractor(config), config, TRUTH, GeoReference()).described
    database = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None)
    map_descriptors = database.descriptors()
    # Keyframes by distance: lines of 0.8-1.25 places per keyframe (the node's rule for min_travel_m).
    offline = match_sequences(1 - queries.descriptors @ map_descriptors.T,
                              SequenceSettings(length=4, min_slope=0.8, max_slope=1.25))
    ids, differences = offline.ranked(3)
    assert [r['stamp_ns'] for r in live] == list(queries.stamps_ns)
    for index, record in enumerate(live):
        got = record['candidates']
        assert [c['place_id'] for c in got] == list(ids[index])
        np.testing.assert_allclose([c['similarity'] for c in got], 1 - differences[index], atol=2e-5)
        assert {c['sequence_length'] for c in got} == {min(4, index + 1)}
        frame = map_descriptors[ids[index]] @ queries.descriptors[index]
        np.testing.assert_allclose([c['frame_similarity'] for c in got], frame, atol=2e-5)
