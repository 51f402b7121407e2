"""The trainer: it learns on a synthetic corridor, resumes exactly, saves what it promises."""

from __future__ import annotations

import json
import logging
import os
import signal
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import faiss
import numpy as np
import pytest
import torch

from fe_fusion_vpr_ros.evaluation import positives_within, recall_at_n
from fe_fusion_vpr_ros.network import DescriptorExtractor, build_model, load_checkpoint
from fe_fusion_vpr_ros.pipeline import LoopClosurePipeline, PipelineConfig, startup_notes
from fe_fusion_vpr_ros.testing.training_inputs import RADII, TINY, as_samples, corridor, corridor_sets, traverse_samples
from fe_fusion_vpr_ros.training import (
    NotTrainedWarning,
    Samples,
    StepReport,
    TrainingConfig,
    TrainingError,
    TrainingResult,
    TrainingStalledWarning,
    train,
)
from fe_fusion_vpr_ros.training.config import STALL_EPOCHS
from fe_fusion_vpr_ros.training.report import validation_score
from fe_fusion_vpr_ros.training.state import Progress

torch.set_num_threads(1)
TINY_ONE_SCALE = {**TINY, 'scales': [32], 'aggregation': 'concat'}  # no conv5_x: the cheapest full network
STEP_TIMING = ('train_seconds', 'triplets_per_s')

@pytest.fixture(scope='module')
def learned(tmp_path_factory: pytest.TempPathFactory) -> tuple[TrainingResult, Samples, Samples]:
    train_set, validation_set = corridor_sets(800.0, query_passes=3)
    config = TrainingConfig(trainable='aggregation', optimizer='adam', lr=1e-3, weight_decay=0.0, epochs=4,
                            candidate_negatives=100, pca_dim=32, pca_max_recall_loss=1.0, **RADII)
    result = train(build_model(TINY, seed=0), train_set, validation_set, config, tmp_path_factory.mktemp('run'),
                   data={'bags': ['synthetic'], 'traverses': 4})
    return result, train_set, validation_set


@pytest.mark.slow
def test_training_lowers_the_loss_and_raises_validation_recall(learned: tuple[TrainingResult, Samples, Samples],
                                                                ) -> None:
    result, _, _ = learned
    untrained, epochs = result.history[0], result.history[1:]
    assert untrained['epoch'] == 0 and untrained['loss'] is None and len(epochs) == 4
    assert epochs[-1]['loss'] < 0.8 * epochs[0]['loss']
    assert result.best_epoch > 0, 'no epoch beat the k-means-initialized network'
    assert result.recall[1] >= untrained['recall@1'] + 0.05
    assert result.recall[5] > untrained['recall@5']
    assert result.steps == epochs[-1]['steps'] > 0 and not result.interrupted and not result.stopped_early
    assert all(e['triplets_per_s'] > 0 for e in epochs)


@pytest.mark.slow
def test_the_run_writes_its_log_plot_and_checkpoints(learned: tuple[TrainingResult, Samples, Samples]) -> None:
    result, train_set, _ = learned
    out = result.output_dir
    lines = [json.loads(line) for line in (out / 'log.jsonl').read_text().splitlines()]
    assert lines == list(result.history)
    assert (out / 'curves.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert sorted(p.name for p in out.iterdir()) == ['best.pt', 'curves.png', 'log.jsonl', 'model.pt', 'start.pt',
                                                     'state.pt']
    # The k-means start, kept as the untrained baseline: epoch 0's validation, not called trained.
    start = load_checkpoint(result.start_checkpoint)
    assert start.metadata['epoch'] == 0 and start.metadata['trained'] is False
    assert start.metadata['validation'] == {f'recall@{n}': result.history[0][f'recall@{n}'] for n in (1, 5, 10)}
    final = load_checkpoint(result.checkpoint)
    metadata = final.metadata
    assert metadata['trained'] is True and metadata['data'] == {'bags': ['synthetic'], 'traverses': 4}
    assert metadata['training_config'] == TrainingConfig.from_dict(metadata['training_config']).to_dict()
    assert metadata['epoch'] == result.best_epoch and metadata['steps'] == result.steps
    assert metadata['validation'] == {f'recall@{n}': result.recall[n] for n in (1, 5, 10)}
    assert metadata['samples']['train']['content_sha256'] == train_set.content_sha256
    assert metadata['samples']['train']['query_samples'] == 240
    best = load_checkpoint(result.best_checkpoint)
    assert best.pca is None and best.metadata['epoch'] == result.best_epoch
    for name, tensor in best.model.state_dict().items():
        assert torch.equal(tensor, final.model.state_dict()[name]), f'model.pt does not hold the best weights: {name}'


@pytest.mark.slow
def test_pca_whitening_round_trips_through_the_checkpoint(learned: tuple[TrainingResult, Samples, Samples]) -> None:
    result, _, validation_set = learned
    assert result.pca_dim == 32 and result.recall_pca is not None
    extractor = DescriptorExtractor.from_checkpoint(result.checkpoint, device='cpu', optimization='eager')
    assert extractor.descriptor_dim == 32 and extractor.pca is not None
    database = validation_set.indices_of('reference')
    queries = validation_set.indices_of('held_out')
    descriptors = extractor(*validation_set.inputs(np.arange(len(validation_set)))).numpy()
    torch.testing.assert_close(torch.from_numpy(descriptors).norm(dim=1), torch.ones(len(descriptors)))
    index = faiss.IndexFlatIP(32)
    index.add(descriptors[database])
    _, predictions = index.search(descriptors[queries], 10)
    positives = positives_within(validation_set.positions[database], validation_set.positions[queries], 20.0)
    recalls = recall_at_n(predictions, positives)
    assert recalls == pytest.approx(result.recall_pca, abs=1 / len(queries) + 1e-9)
    assert load_checkpoint(result.checkpoint).metadata['validation_pca'] == {
        f'recall@{n}': result.recall_pca[n] for n in (1, 5, 10)}


@pytest.mark.slow
def test_fusion_training_trains_conv5_x_and_the_head_and_leaves_everything_before_it(tmp_path: Path) -> None:
    train_set, validation_set = corridor_sets(300.0, query_passes=2)
    model = build_model(TINY, seed=0)
    config = TrainingConfig(trainable='fusion', lr=1e-3, epochs=2, candidate_negatives=50, pca_dim=0, **RADII)
    result = train(model, train_set, validation_set, config, tmp_path)
    start, best = (load_checkpoint(path).model.state_dict()
                   for path in (result.start_checkpoint, result.best_checkpoint))
    assert result.best_epoch > 0, 'no trained epoch: nothing to compare'
    frozen = ('tsfe.', 'msf.attn1.', 'msf.conv4_x.', 'msf.attn2.')
    changed = {name for name in start if not torch.equal(start[name], best[name])}
    assert not {name for name in changed if name.startswith(frozen)}, 'a frozen stage changed'
    assert any(name.startswith('msf.conv5_x.') and name.endswith('conv1.weight') for name in changed)
    assert any(name.startswith('msf.m3_same.') for name in changed)
    assert any(name.startswith('netvlads.') for name in changed)
    # BatchNorm statistics stay those of the k-means start, in the trained stages too.
    assert not {name for name in changed if name.endswith(('running_mean', 'running_var', 'num_batches_tracked'))}
    # The recall training reported (the head on cached S1/S2) is the whole network's, run from the frames.
    extractor = DescriptorExtractor.from_checkpoint(result.best_checkpoint, device='cpu', optimization='eager')
    database, queries = validation_set.indices_of('reference'), validation_set.indices_of('held_out')
    descriptors = extractor(*validation_set.inputs(np.arange(len(validation_set)))).numpy()
    index = faiss.IndexFlatIP(descriptors.shape[1])
    index.add(descriptors[database])
    _, predictions = index.search(descriptors[queries], 10)
    positives = positives_within(validation_set.positions[database], validation_set.positions[queries], 20.0)
    assert recall_at_n(predictions, positives) == pytest.approx(result.recall, abs=1 / len(queries) + 1e-9)


def _signalling(signals: Mapping[int, signal.Signals]) -> tuple[Callable[[StepReport], None], list[StepReport]]:
    """An ``on_step`` that records the steps and sends this process ``signals[step]`` after that step."""
    reports: list[StepReport] = []

    def on_step(report: StepReport) -> None:
        reports.append(report)
        if report.step in signals:
            os.kill(os.getpid(), signals[report.step])  # as Ctrl-C or kill would: the step finishes

    return on_step, reports


def _run(model_config: dict, sets: tuple[Samples, Samples], config: TrainingConfig, out: Path, *,
         interrupt_at: int | None = None, resume: bool = False) -> tuple[TrainingResult, list[StepReport]]:
    on_step, reports = _signalling({interrupt_at: signal.SIGINT} if interrupt_at else {})
    result = train(build_model(model_config, seed=0), *sets, config, out, resume=resume, on_step=on_step)
    return result, reports


def _short_config(**changes: object) -> TrainingConfig:
    """One epoch of aggregation training on ``corridor_sets(300.0, query_passes=1)``, no PCA."""
    return TrainingConfig(**{'trainable': 'aggregation', 'optimizer': 'adam', 'lr': 1e-3, 'epochs': 1,
                             'candidate_negatives': 50, 'pca_dim': 0, **RADII, **changes})


@pytest.fixture
def sigint_handled() -> Iterator[None]:
    """SIGINT handled as in a Python started in the foreground, whatever this process inherited.

    A process started in the background by a shell (``cmd &`` in a script, nohup, CI
    wrappers) inherits SIGINT ignored, and ``train`` leaves it ignored; restored after.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


# Both interruptions fall in the middle of a mining block.
@pytest.mark.slow
# trainable: fusion resumes through the same cached-head path as aggregation (only what is
# cached and the head differ, both covered by the fusion test): not run a third time here.
@pytest.mark.parametrize(('trainable', 'interrupt_at'), [('aggregation', 7), ('all', 4)])
@pytest.mark.usefixtures('sigint_handled')
def test_a_resumed_run_continues_exactly_like_an_uninterrupted_one(tmp_path: Path, trainable: str,
                                                                   interrupt_at: int) -> None:
    if trainable == 'aggregation':
        sets, model_config = corridor_sets(300.0, query_passes=2), TINY
        config = TrainingConfig(trainable=trainable, optimizer='adam', lr=1e-3, epochs=2, cache_refresh_queries=16,
                                candidate_negatives=50, pca_dim=8, **RADII)
    else:
        sets, model_config = corridor_sets(150.0, query_passes=1), TINY_ONE_SCALE
        config = TrainingConfig(trainable=trainable, optimizer='sgd', lr=1e-3, epochs=1, queries_per_step=2,
                                negatives_per_query=2, cache_refresh_queries=6, candidate_negatives=20, pca_dim=4,
                                kmeans_images=8, kmeans_per_image=16, **RADII)
    whole, whole_steps = _run(model_config, sets, config, tmp_path / 'whole')
    assert len(whole_steps) > interrupt_at + 2
    before = signal.getsignal(signal.SIGINT)
    stopped, first_steps = _run(model_config, sets, config, tmp_path / 'split', interrupt_at=interrupt_at)
    assert stopped.interrupted and stopped.checkpoint is None and len(first_steps) == interrupt_at
    assert signal.getsignal(signal.SIGINT) is before, 'the SIGINT handler was not restored'
    resumed, rest_steps = _run(model_config, sets, config, tmp_path / 'split', resume=True)
    assert [r.step for r in rest_steps][:1] == [interrupt_at + 1]
    assert first_steps + rest_steps == whole_steps, 'the resumed run took different steps'

    def untimed(history: tuple[dict, ...]) -> list[dict]:
        return [{k: v for k, v in h.items() if k not in STEP_TIMING} for h in history]

    assert untimed(resumed.history) == untimed(whole.history)
    assert resumed.recall == whole.recall and resumed.recall_pca == whole.recall_pca
    assert load_checkpoint(resumed.checkpoint).fingerprint == load_checkpoint(whole.checkpoint).fingerprint


@pytest.mark.slow
def test_whole_network_training_in_the_channels_last_layout_computes_the_same_network(tmp_path: Path) -> None:
    # The layout whole-network training uses by default, against NCHW. Later steps are not compared:
    # on this tiny corridor a rounding-level change (even another thread count) already
    # changes which hard negatives are mined after the first refresh, and the runs part.
    sets = corridor_sets(150.0, query_passes=1)
    config = TrainingConfig(trainable='all', optimizer='sgd', lr=1e-3, epochs=1, queries_per_step=2,
                            negatives_per_query=2, cache_refresh_queries=6, candidate_negatives=20, pca_dim=0,
                            kmeans_images=8, kmeans_per_image=16, **RADII)
    runs = {}
    for channels_last in (False, True):
        model = build_model(TINY_ONE_SCALE, seed=0)
        reports: list[StepReport] = []
        result = train(model, *sets, config, tmp_path / str(channels_last), channels_last=channels_last,
                       on_step=reports.append)
        runs[channels_last] = model, reports, result
    (_, plain_steps, plain_result), (nhwc, nhwc_steps, nhwc_result) = runs[False], runs[True]
    first_conv = next(p for p in nhwc.parameters() if p.dim() == 4)
    assert first_conv.is_contiguous(memory_format=torch.channels_last), 'the run did not use the NHWC layout'
    assert len(nhwc_steps) == len(plain_steps) > 2 and nhwc_result.steps == plain_result.steps
    # The same first step (same weights, same triplets) and the same start's validation recall.
    assert (nhwc_steps[0].queries, nhwc_steps[0].triplets) == (plain_steps[0].queries, plain_steps[0].triplets)
    assert nhwc_steps[0].loss == pytest.approx(plain_steps[0].loss, rel=1e-3)
    assert {k: v for k, v in nhwc_result.history[0].items() if k.startswith('recall')} == \
        {k: v for k, v in plain_result.history[0].items() if k.startswith('recall')}
    # The run ends holding its best epoch's weights; what it saved is that network, read back
    # in the ordinary layout.
    saved = load_checkpoint(nhwc_result.best_checkpoint).model.eval()
    held = nhwc.eval().state_dict()
    assert all(torch.equal(held[name], value) for name, value in saved.state_dict().items())
    frames, events = sets[1].inputs(np.arange(len(sets[1])))
    with torch.no_grad():
        expected = nhwc(frames.to(memory_format=torch.channels_last), events.to(memory_format=torch.channels_last))
        assert torch.allclose(saved(frames, events), expected, atol=1e-4)


@pytest.mark.slow
def test_sigterm_stops_after_the_step_and_a_finished_run_can_be_extended(tmp_path: Path) -> None:
    sets, config = corridor_sets(300.0, query_passes=1), _short_config()
    on_step, reports = _signalling({2: signal.SIGTERM})
    stopped = train(build_model(TINY, seed=0), *sets, config, tmp_path, on_step=on_step)
    assert stopped.interrupted and stopped.steps == 2 and len(reports) == 2
    finished = train(build_model(TINY, seed=0), *sets, config, tmp_path, resume=True)
    assert finished.epochs == 1 and finished.recall_pca is None and finished.pca_dim == 0
    longer = train(build_model(TINY, seed=0), *sets, _short_config(epochs=2), tmp_path, resume=True)
    assert longer.epochs == 2 and longer.steps > finished.steps and len(longer.history) == 3


def test_a_run_started_with_sigint_ignored_leaves_it_ignored_and_stops_on_sigterm(tmp_path: Path) -> None:
    # The SIGINT after step 1 is Ctrl-C under nohup: nothing happens; SIGTERM still stops the run.
    on_step, reports = _signalling({1: signal.SIGINT, 3: signal.SIGTERM})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        stopped = train(build_model(TINY, seed=0), *corridor_sets(300.0, query_passes=1), _short_config(), tmp_path,
                        on_step=on_step)
        after = signal.getsignal(signal.SIGINT)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert stopped.interrupted and stopped.steps == 3 and len(reports) == 3
    assert after is signal.SIG_IGN, 'the ignored SIGINT was not left ignored'


def test_bad_sets_and_settings_are_refused_with_the_reason(tmp_path: Path) -> None:
    train_set, validation_set = corridor_sets(300.0, query_passes=1)
    config = TrainingConfig(trainable='aggregation', **RADII)
    model = build_model(TINY, seed=0)
    database_only = as_samples(traverse_samples(corridor(300.0), np.arange(0.0, 300.0, 10.0), 'reference'))
    with pytest.raises(TrainingError, match=r'train set: only the traverse .reference.; .*query traverse'):
        train(model, database_only, validation_set, config, tmp_path / 'a')
    with pytest.raises(TrainingError, match=r"no traverse 'map'; its traverses are \['reference', 'pass0'\]"):
        train(model, train_set, validation_set, TrainingConfig(database_traverse='map', **RADII), tmp_path / 'b')
    with pytest.raises(TrainingError, match=r'samples are \(64, 64\) but the model input size is \(128, 128\)'):
        train(build_model({**TINY, 'input': {'height': 128, 'width': 128}}), train_set, validation_set, config,
              tmp_path / 'c')
    lost = Samples.from_arrays(train_set.frames, train_set.events, train_set.stamps_ns,
                               np.where(np.arange(len(train_set))[:, None] == 40, np.nan, train_set.positions),
                               train_set.traverses)
    with pytest.raises(TrainingError, match='training query samples have no position'):
        train(model, lost, validation_set, config, tmp_path / 'd')
    with pytest.raises(TrainingError, match=r'no database sample lies beyond the negative distance 500\.0 m'):
        train(model, train_set, validation_set, TrainingConfig(negative_radius_m=500.0), tmp_path / 'e')
    moved = validation_set.positions + np.where(validation_set.traverses == 'reference', 0.0, 1e4)[:, None]
    far = Samples.from_arrays(validation_set.frames, validation_set.events, validation_set.stamps_ns, moved,
                              validation_set.traverses)
    with pytest.raises(TrainingError, match=r'validation set: no query lies within 20\.0 m'):
        train(model, train_set, far, config, tmp_path / 'f')
    with pytest.raises(TrainingError, match='data must be plain JSON'):
        train(model, train_set, validation_set, config, tmp_path / 'g', data={'path': tmp_path})
    with pytest.raises(TrainingError, match='nothing to resume'):
        train(model, train_set, validation_set, config, tmp_path / 'h', resume=True)


@pytest.mark.slow
def test_a_training_state_is_never_overwritten_or_resumed_with_other_settings(tmp_path: Path) -> None:
    sets = corridor_sets(300.0, query_passes=1)
    config = TrainingConfig(trainable='aggregation', epochs=1, candidate_negatives=50, pca_dim=0, **RADII)
    train(build_model(TINY, seed=0), *sets, config, tmp_path)
    with pytest.raises(TrainingError, match='holds a training state'):
        train(build_model(TINY, seed=0), *sets, config, tmp_path)
    with pytest.raises(TrainingError, match=r"differ from the interrupted run in \['lr', 'margin'\]"):
        train(build_model(TINY, seed=0), *sets, TrainingConfig(**{**config.to_dict(), 'lr': 1.0, 'margin': 0.2}),
              tmp_path, resume=True)
    with pytest.raises(TrainingError, match='another model config'):
        train(build_model({**TINY, 'netvlad_clusters': 4}), *sets, config, tmp_path, resume=True)
    other = corridor_sets(300.0, query_passes=1, world_seed=5)
    with pytest.raises(TrainingError, match='the train samples differ'):
        train(build_model(TINY, seed=0), *other, config, tmp_path, resume=True)
    (tmp_path / 'state.pt').write_bytes(b'garbage')
    with pytest.raises(TrainingError, match='not a readable training state'):
        train(build_model(TINY, seed=0), *sets, config, tmp_path, resume=True)


@pytest.mark.parametrize(('settings', 'words'), [
    ({'optimizer': 'rmsprop'}, 'optimizer must be one of'),
    ({'trainable': 'encoders'}, "trainable one of \\['all', 'fusion', 'aggregation'\\]"),
    ({'lr': 0}, 'lr must be a positive number'),
    ({'epochs': 0}, 'epochs must be an integer >= 1'),
    ({'pca_dim': -1}, 'pca_dim must be an integer >= 0'),
    ({'negative_radius_m': 10.0}, 'negative_radius_m .* must be >= positive_radius_m'),
    ({'momentum': -0.1}, 'momentum must be a number >= 0'),
    ({'batch': 4}, r"unknown setting\(s\) \['batch'\]"),
])
def test_invalid_training_settings_name_the_setting(settings: dict, words: str) -> None:
    with pytest.raises(TrainingError, match=words):
        TrainingConfig.from_dict(settings)


def test_unset_optimizer_settings_follow_what_is_trained_and_set_ones_are_kept() -> None:
    head = TrainingConfig(trainable='aggregation')
    assert (head.optimizer, head.lr, head.weight_decay) == ('adam', 1e-3, 0.0)
    deeper = TrainingConfig(trainable='fusion')
    assert (deeper.optimizer, deeper.lr, deeper.weight_decay) == ('adam', 1e-4, 0.0)
    whole = TrainingConfig(trainable='all')
    assert (whole.optimizer, whole.lr, whole.weight_decay) == ('sgd', 1e-4, 1e-3)
    mine = TrainingConfig(trainable='aggregation', optimizer='sgd', lr=0.05)
    assert (mine.optimizer, mine.lr, mine.weight_decay) == ('sgd', 0.05, 0.0)
    # The file's nulls mean the same; the resolved values are what a checkpoint records.
    assert TrainingConfig.from_dict({'trainable': 'aggregation', 'lr': None}).to_dict()['lr'] == 1e-3


@pytest.mark.filterwarnings('ignore::fe_fusion_vpr_ros.training.NotTrainedWarning')  # nothing trained: the point
def test_a_run_stops_after_an_epoch_in_which_every_query_met_the_margin(tmp_path: Path) -> None:
    # Queries that are the database's own keyframes: each positive is its query (distance 0),
    # so no negative comes within the margin and no step is ever taken; a second epoch would
    # mine the very same nothing from the very same weights.
    world = corridor(300.0, seed=2)
    places = np.arange(0.0, 300.0, 10.0)
    database = traverse_samples(world, places, 'reference', seed=100)
    train_set = as_samples(database, traverse_samples(world, places, 'again', seed=100))
    _, validation_set = corridor_sets(300.0, query_passes=1)
    config = TrainingConfig(trainable='aggregation', epochs=30, patience=30, candidate_negatives=50, pca_dim=0,
                            **RADII)
    result = train(build_model(TINY, seed=0), train_set, validation_set, config, tmp_path)
    assert result.converged and result.stopped_early and not result.interrupted
    assert result.epochs == 1 and result.steps == 0 and result.best_epoch == 0
    assert result.history[1]['skipped_queries'] == len(places)


def test_epochs_rank_by_recall_at_5_and_ties_by_recall_at_1() -> None:
    start = validation_score({1: 0.80, 5: 1.00, 10: 1.00})  # a small set: Recall@5 saturated at the start
    assert validation_score({1: 0.86, 5: 1.00, 10: 1.00}) > start  # the tie at 5 is broken by 1
    assert not validation_score({1: 0.80, 5: 1.00, 10: 1.00}) > start  # the same is no improvement
    assert validation_score({1: 0.50, 5: 0.90, 10: 1.00}) > validation_score({1: 0.70, 5: 0.85, 10: 1.00})


def test_a_state_from_before_the_tie_break_resumes_with_its_best_epochs_recall_at_1() -> None:
    history = [{'epoch': 0, 'recall@1': 0.5, 'recall@5': 0.9}, {'epoch': 1, 'recall@1': 0.7, 'recall@5': 0.95}]
    state = Progress(epoch=2, best_epoch=1, best_recall5=0.95, history=history).to_state()
    del state['best_recall1']
    assert Progress.from_state(state).best_recall1 == 0.7


@pytest.mark.slow
def test_a_run_whose_recall_never_leaves_the_start_is_warned_about(tmp_path: Path) -> None:
    # A learning rate too small to move a weight: every epoch validates exactly like the start.
    sets = corridor_sets(300.0, query_passes=1)
    config = _short_config(epochs=STALL_EPOCHS, lr=1e-30, patience=STALL_EPOCHS + 1)
    with (pytest.warns(TrainingStalledWarning, match=f'no better than the k-means start .* after {STALL_EPOCHS} '
                                                      'epochs with adam lr 1e-30'),
          pytest.warns(NotTrainedWarning, match='marked trained: false')):
        result = train(build_model(TINY, seed=0), *sets, config, tmp_path)
    assert result.best_epoch == 0
    # Epoch 0's k-means weights are not called trained, and the node keeps warning about them.
    for path in (result.checkpoint, result.best_checkpoint):
        metadata = load_checkpoint(path).metadata
        assert metadata['trained'] is False and 'best epoch 0' in metadata['untrained_reason']
    pipeline = LoopClosurePipeline(PipelineConfig(checkpoint=str(result.checkpoint), optimization='eager',
                                                  torch_threads=1))
    assert pipeline.untrained
    level, note = startup_notes(pipeline, odometry=False)[0]
    assert level == logging.WARNING and note.startswith(
        f'UNTRAINED network: checkpoint {result.checkpoint} is not marked trained (metadata trained: False: no '
        'trained epoch beat the k-means start')


def test_training_queries_without_a_database_sample_nearby_are_skipped_and_counted(tmp_path: Path) -> None:
    # Two query samples of the pass 5 km off the route (a GPS offset, a detour): not fatal.
    train_set, validation_set = corridor_sets(300.0, query_passes=1)
    astray = np.flatnonzero(train_set.traverses == 'pass0')[[4, 9]]
    moved = train_set.positions + np.isin(np.arange(len(train_set)), astray)[:, None] * 5000.0
    offset = Samples.from_arrays(train_set.frames, train_set.events, train_set.stamps_ns, moved,
                                 train_set.traverses)
    result = train(build_model(TINY, seed=0), offset, validation_set, _short_config(), tmp_path)
    assert result.queries_without_positive == 2 and result.query_samples == int((train_set.traverses == 'pass0').sum())
    assert result.history[1]['queries'] + result.history[1]['skipped_queries'] == result.query_samples - 2
    assert load_checkpoint(result.best_checkpoint).metadata['samples']['train']['queries_without_positive'] == 2
