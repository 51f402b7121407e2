"""``fe-fusion-vpr train`` on real simulated bags: traverses -> cached samples -> a trained checkpoint.

The learning itself (loss down, recall up, exact resume, torchrun equivalence) is tested on
synthetic samples in test_training_*.py; here the command is exercised end to end: bags and
GPS files in, a verified checkpoint whose metadata says what it was trained on, a sample
cache reused on the next run, and bad inputs named.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from fe_fusion_vpr_ros.cli import main
from fe_fusion_vpr_ros.network import load_checkpoint
from fe_fusion_vpr_ros.resources import config_dir
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives
from fe_fusion_vpr_ros.training import NotTrainedWarning, TrainingConfig

QUICK = ['--set', 'epochs=1', '--set', 'trainable=aggregation', '--set', 'pca_dim=4', '--set', 'kmeans_images=8',
         '--set', 'kmeans_per_image=20', '--set', 'positive_radius_m=3', '--set', 'negative_radius_m=6',
         '--set', 'recall_radius_m=3', '--set', 'candidate_negatives=20', '--set', 'negatives_per_query=2',
         '--position-topic', '/ground_truth/pose', '--spacing-m', '2']


@pytest.fixture(scope='module')
def setup(tiny_model: str, simulated_drive: SimulatedDrives) -> dict:
    bags = {name: simulated_drive(9, condition, seed, route_length=40.0, duration_s=14.0).bag
            for name, condition, seed in (('ref', 'daytime', 1), ('query', 'sunset', 2), ('vref', 'daytime', 3),
                                          ('vquery', 'night', 4), ('ref2', 'sunset', 5))}
    other_world = {name: simulated_drive(10, condition, seed, route_length=40.0, duration_s=14.0).bag
                   for name, condition, seed in (('w10ref', 'daytime', 1), ('w10query', 'night', 2))}
    return {'model': tiny_model, **bags, **other_world}


def test_the_training_yaml_lists_every_setting_with_its_default() -> None:
    values = yaml.safe_load((config_dir() / 'training.yaml').read_text())
    # The declared defaults: null where a setting follows `trainable` (resolved in the config).
    assert values == {item.name: item.default for item in dataclasses.fields(TrainingConfig)}
    assert TrainingConfig.from_dict(values) == TrainingConfig()


@pytest.mark.slow
def test_train_writes_a_trained_checkpoint_and_reuses_its_sample_cache(setup: dict, tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'run'
    argv = ['train', '--train', str(setup['ref']), str(setup['query']), '--validate', str(setup['vref']),
            str(setup['vquery']), '--out', str(out), '--model', setup['model'], *QUICK,
            '--set', 'pca_max_recall_loss=1.0',  # keep the PCA whatever it costs on this tiny set
            '--init-encoders', 'data']
    with pytest.warns(NotTrainedWarning, match='marked trained: false'):
        assert main(argv) == 0
    checkpoint = load_checkpoint(out / 'model.pt')
    metadata = checkpoint.metadata
    encoder_init = metadata['data']['encoder_init']
    assert encoder_init['encoders'] == 'data' and encoder_init['method'] == 'pca' and encoder_init['layers'] == 14
    printed = capsys.readouterr().out
    assert 'data-dependent encoder init: 14 convolutions' in printed
    # Validation R@5 is already 1.0 at the k-means start of this tiny set, so no epoch can beat
    # it: the checkpoint holds the initial weights and must not be called trained.
    assert metadata['epoch'] == 0 and metadata['trained'] is False
    assert 'best epoch 0' in metadata['untrained_reason']
    assert 'best epoch 0 (the k-means start: the checkpoint is marked trained: false)' in printed
    assert checkpoint.pca is not None and checkpoint.descriptor_dim == 4
    assert (out / 'log.jsonl').stat().st_size > 0 and (out / 'curves.png').stat().st_size > 1000
    caches = sorted(p.name for p in (out / 'cache').iterdir())
    assert caches == ['train', 'validation']
    stamp = (out / 'cache' / 'train' / 'meta.json').stat().st_mtime_ns
    capsys.readouterr()
    assert main([*argv, '--set', 'epochs=2', '--resume']) == 0
    assert (out / 'cache' / 'train' / 'meta.json').stat().st_mtime_ns == stamp  # not rebuilt
    assert '2 epochs' in capsys.readouterr().out
    # Not computed again (the state holds the weights); the metadata still says how they began.
    assert load_checkpoint(out / 'model.pt').metadata['data']['encoder_init'] == encoder_init


@pytest.mark.slow
def test_bad_training_inputs_are_named(setup: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ['--out', str(tmp_path / 'run'), '--model', setup['model'], *QUICK]
    assert main(['train', '--train', str(setup['ref']), '--validate', str(setup['vref']), str(setup['vquery']),
                 *base]) == 2
    assert 'at least one query traverse' in capsys.readouterr().err
    assert main(['train', '--train', str(setup['ref']), str(setup['query']), '--validate', str(setup['vref']),
                 str(setup['vquery']), *base, '--set', 'learning_rate=1']) == 2
    assert "unknown setting(s) ['learning_rate']" in capsys.readouterr().err
    assert main(['train', '--train', str(setup['ref']), str(setup['query']), '--validate', str(setup['vref']),
                 str(setup['vquery']), *base, '--gps', 'nowhere']) == 2
    assert 'expected BAG=FILE' in capsys.readouterr().err
    assert main(['train', '--train', str(setup['ref']), str(setup['query']), '--train-database-bags', '2',
                 '--validate', str(setup['vref']), str(setup['vquery']), *base]) == 2
    assert 'give 2 database bag(s) and at least one query traverse (3 bags or more), got 2' in capsys.readouterr().err


@pytest.mark.slow
def test_the_first_n_training_bags_form_one_database(setup: dict, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    def summary(out: Path, *train: str, database_bags: int, settings: tuple[str, ...] = ()) -> dict:
        with pytest.warns(NotTrainedWarning):  # this tiny set's k-means start is not beaten in one epoch
            assert main(['train', '--train', *train, '--train-database-bags', str(database_bags), '--validate',
                         str(setup['vref']), str(setup['vquery']), '--out', str(out), '--model', setup['model'],
                         *QUICK, *settings]) == 0
        return load_checkpoint(out / 'model.pt').metadata['samples']['train']

    alone = summary(tmp_path / 'alone', str(setup['ref']), str(setup['query']), database_bags=1)
    both = summary(tmp_path / 'both', str(setup['ref']), str(setup['ref2']), str(setup['query']), database_bags=2)
    name = f'00-{setup["ref"].name}+{setup["ref2"].name}'
    assert both['traverses'] == [name, f'01-{setup["query"].name}'] and both['database_traverse'] == name
    # One database of both drives (the second drive's samples join the first's), the same queries.
    assert both['database_samples'] > alone['database_samples'] and both['query_samples'] == alone['query_samples']
    assert both['samples'] == both['database_samples'] + both['query_samples']
    # augment_copies: one perturbed copy of every training keyframe, each a query of its own
    # (the database's copies too), the validation set as recorded.
    augmented = summary(tmp_path / 'augmented', str(setup['ref']), str(setup['query']), database_bags=1,
                        settings=('--set', 'augment_copies=1'))
    assert augmented['database_samples'] == alone['database_samples']
    assert augmented['query_samples'] == alone['query_samples'] + alone['samples']
    metadata = load_checkpoint(tmp_path / 'augmented' / 'model.pt').metadata
    assert metadata['data']['augmentation']['copies'] == 1
    assert metadata['samples']['validation'] == load_checkpoint(tmp_path / 'alone' / 'model.pt').metadata[
        'samples']['validation']


@pytest.mark.slow
def test_each_train_option_adds_an_area_with_its_own_database_kept_apart(setup: dict, tmp_path: Path) -> None:
    # Two simulated worlds: their ground truth both starts at the origin of the map frame.
    def run(out: Path, *areas: tuple[str, str]) -> dict:
        argv = ['train']
        for reference, query in areas:
            argv += ['--train', str(setup[reference]), str(setup[query])]
        with pytest.warns(NotTrainedWarning):
            assert main([*argv, '--validate', str(setup['vref']), str(setup['vquery']), '--out', str(out),
                         '--model', setup['model'], *QUICK]) == 0
        return load_checkpoint(out / 'model.pt').metadata

    first = run(tmp_path / 'first', ('ref', 'query'))['samples']['train']
    second = run(tmp_path / 'second', ('w10ref', 'w10query'))['samples']['train']
    both = run(tmp_path / 'both', ('ref', 'query'), ('w10ref', 'w10query'))
    summary = both['samples']['train']
    assert both['data']['train']['areas'] == 2
    assert summary['traverses'] == ['00-database', f'area1:01-{setup["query"].name}',
                                    f'area2:01-{setup["w10query"].name}']
    assert summary['database_samples'] == first['database_samples'] + second['database_samples']
    assert summary['query_samples'] == first['query_samples'] + second['query_samples']
    assert sorted(p.name for p in (tmp_path / 'both' / 'cache').iterdir()) == ['train-area1', 'train-area2',
                                                                                'validation']
    # Every training query still finds a positive: in its own area (the other is 10 km away).
    assert summary['queries_without_positive'] == 0


@pytest.mark.slow
def test_a_time_budget_ends_training_after_the_epoch_that_used_it_up(setup: dict, tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    argv = ['train', '--train', str(setup['ref']), str(setup['query']), '--validate', str(setup['vref']),
            str(setup['vquery']), '--out', str(tmp_path / 'run'), '--model', setup['model'], *QUICK,
            '--set', 'epochs=5', '--set', 'time_budget_s=1e-6']
    assert main(argv) == 0
    assert capsys.readouterr().out.startswith('1 epochs')  # the first epoch always runs, no second one
    checkpoint = load_checkpoint(tmp_path / 'run' / 'model.pt')
    assert checkpoint.metadata['trained'] is (checkpoint.metadata['epoch'] > 0)
    assert checkpoint.metadata['data']['encoder_init'] == {'encoders': 'random'}
    # PCA is kept only when it costs at most 0.01 of validation Recall@1 (the default tolerance).
    full, whitened = checkpoint.metadata['validation']['recall@1'], checkpoint.metadata['validation_pca']['recall@1']
    assert (checkpoint.pca is not None) == (full - whitened <= 0.01), checkpoint.metadata['pca']


@pytest.mark.slow
def test_the_pipeline_calls_a_checkpoint_untrained_unless_its_metadata_says_trained(setup: dict,
                                                                                   tmp_path: Path) -> None:
    from fe_fusion_vpr_ros.network import build_model, save_checkpoint
    from fe_fusion_vpr_ros.pipeline import LoopClosurePipeline, PipelineConfig

    for trained in (False, True):
        path = tmp_path / f'{trained}.pt'
        save_checkpoint(path, build_model(setup['model']), metadata={'trained': trained})
        pipeline = LoopClosurePipeline(PipelineConfig(checkpoint=str(path), optimization='eager'))
        assert pipeline.untrained is (not trained)
