"""The README's main job, end to end at a tiny scale: simulate, train, map, query, evaluate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from fe_fusion_vpr_ros.cli import main
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, build_model, load_checkpoint, load_model_config, save_checkpoint
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives

TINY = {'name': 'tiny', 'input': {'height': 64, 'width': 64}, 'netvlad_clusters': 8, 'fusion_channels': 32}


@pytest.mark.slow
def test_demo_trains_and_writes_verified_maps_results_and_plot(tmp_path: Path) -> None:
    model = tmp_path / 'tiny.yaml'
    tiny = load_model_config({**load_model_config(DEFAULT_MODEL).to_dict(), **TINY})
    model.write_text(yaml.safe_dump(tiny.to_dict()))
    out = tmp_path / 'demo'
    # A stand-in for the shipped general checkpoint at the tiny size, trained (by its metadata)
    # on the demo's world 7 and on world 1, validated on world 5.
    general = tmp_path / 'general.pt'
    save_checkpoint(general, build_model(tiny, seed=1), metadata={'trained': True, 'data': {
        'train': {'traverses': ['00-database', 'area1:01-world7_sunset_t2', 'area2:01-world1_night_t3']},
        'validation': {'traverses': ['00-world5_daytime_t1', '01-world5_night_t3']}}})
    assert main(['demo', '--out', str(out), '--route-length', '40', '--duration', '12', '--spacing', '1',
                 '--radius', '2', '--train-seconds', '5', '--model', str(model),
                 '--general-checkpoint', str(general)]) == 0
    results = json.loads((out / 'results.json').read_text())
    rows = ['untrained', 'untrained + sequence 10', 'trained', 'trained + sequence 10', 'general',
            'general + sequence 10', 'sad', 'sad + sequence 10']
    assert results['general']['worlds'] == {'train': [1, 7], 'validation': [5]}
    assert results['general']['exposure'] == {
        'results': 'a training world of the general checkpoint too (its worlds: 1, 7)',
        'unseen_world': 'never seen by the general checkpoint either (trained on worlds 1, 7)'}
    assert list(results['results']) == rows and results['training']['epochs'] >= 1
    # The untrained rows are the training run's own k-means start, and its validation recall is reported.
    assert set(results['training']['start_validation_recall']) == {'1', '5', '10'}
    assert len(results['training']['epoch_step_seconds']) == results['training']['epochs']
    # The best epoch is chosen on a third world, neither trained on nor evaluated.
    assert results['training']['validation_world_seed'] == 5
    assert results['unseen_world']['world_seed'] == 11  # and 7 is trained on: three different worlds
    assert 'neither trained on nor evaluated' in results['training']['validation_exposure']
    start = load_checkpoint(results['checkpoints']['untrained'])
    validation_bags = start.metadata['data']['bags']['validation']
    assert [Path(bag).parent.name for bag in validation_bags] == ['validation_world'] * 3
    assert start.metadata['epoch'] == 0 and start.metadata['samples'] is not None
    assert 'places and conditions seen in training' in results['training_exposure']
    for by_condition in results['results'].values():
        assert set(by_condition) == {'sunset', 'night'}
        for metrics in by_condition.values():
            assert metrics['queries'] > 0
            assert 0.0 <= metrics['recall@1'] <= metrics['recall@5'] <= metrics['recall@10'] <= 1.0
            assert 0.0 <= metrics['recall@100%precision'] <= metrics['recall@1']
    # The baseline does not depend on the network: the same queries, the same keyframes.
    assert results['results']['sad']['night']['queries'] == results['results']['trained']['night']['queries']
    for network in ('untrained', 'trained'):
        checkpoint = load_checkpoint(results['checkpoints'][network])
        # A run whose best epoch is the k-means start (epoch 0) is not called trained.
        assert checkpoint.metadata['trained'] is (network == 'trained' and results['training']['best_epoch'] > 0)
        database = PlaceDatabase.load(out / 'maps' / network, model_fingerprint=checkpoint.fingerprint,
                                      dimension=checkpoint.descriptor_dim)
        assert len(database) == results['map_places'] > 0
    assert (out / 'pr_curves.png').stat().st_size > 1000
    # The world never trained on: its own map, a condition no training set has, said so.
    unseen = results['unseen_world']
    assert unseen['world_seed'] == 11 and 'never seen in training' in unseen['exposure']
    assert list(unseen['results']) == rows and unseen['map_places'] > 0
    for by_condition in unseen['results'].values():
        assert set(by_condition) == {'sunset', 'night', 'sunrise'}
        assert all(metrics['queries'] > 0 for metrics in by_condition.values())


def test_the_shipped_general_checkpoint_names_the_worlds_it_was_trained_and_validated_on() -> None:
    # Its model card: trained on worlds 7, 1, 2 and 3, validated on world 5.
    metadata = load_checkpoint(demo.GENERAL_CHECKPOINT).metadata
    assert demo.simulated_worlds(metadata) == {'train': [1, 2, 3, 7], 'validation': [5]}
    assert demo.simulated_worlds({'data': {'train': {'traverses': ['00-rec1501983083.hdf5']}}}) == {
        'train': [], 'validation': []}


@pytest.mark.slow
@pytest.mark.filterwarnings('ignore::fe_fusion_vpr_ros.training.NotTrainedWarning')  # a tiny set: R@5 1.0 at the start
def test_train_network_seeds_each_run_and_shares_the_sample_cache_it_is_given(
        tmp_path: Path, tiny_model: str, simulated_drive: SimulatedDrives) -> None:
    # Two of test_tools_train's drives (rendered once a session) in the demo's training and validation roles.
    daytime, sunset = (simulated_drive(9, condition, seed, route_length=40.0, duration_s=14.0).bag
                       for condition, seed in (('daytime', 1), ('sunset', 2)))
    bags = {('train', 'daytime'): daytime, ('train', 'sunset'): sunset, ('train', 'night'): sunset,
            ('validation', 'night'): sunset}
    args = demo._parser().parse_args(['--model', tiny_model, '--spacing', '1', '--radius', '2',
                                      '--train-seconds', '1'])
    cache = tmp_path / 'cache'
    _, first, _ = demo.train_network(bags, args, tmp_path / 'seed0', seed=0, cache=cache)
    written = {path: path.stat().st_mtime_ns for path in cache.rglob('*') if path.is_file()}
    _, second, summary = demo.train_network(bags, args, tmp_path / 'seed1', seed=1, cache=cache)
    assert summary['epochs'] >= 1 and not (tmp_path / 'seed0' / 'cache').exists()
    # The second run read the caches the first one wrote.
    assert written and {path: path.stat().st_mtime_ns for path in written} == written
    starts = [load_checkpoint(path) for path in (first, second)]
    assert [s.metadata['training_config']['seed'] for s in starts] == [0, 1]
    weights = [s.model.state_dict() for s in starts]
    assert any(not torch.equal(weights[0][name], weights[1][name]) for name in weights[0])
