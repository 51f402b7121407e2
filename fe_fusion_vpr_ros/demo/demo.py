"""``fe-fusion-vpr demo``: what training buys, on the built-in synthetic world.

1. Simulate one world driven seven times and write the traverses as real mcap bags
   (reused when already there): a training set (daytime database, sunset and night
   queries), a validation drive (night, against the training daytime) and held-out test
   drives (daytime map, sunset and night queries, other traverse seeds); and a validation
   world (``--validation-world-seed``): a daytime, a sunset and a night drive of a world
   neither trained on nor evaluated, so the best epoch is the one that generalises.
2. Trained: the default FE-Fusion network trained with the paper's weakly supervised
   triplet ranking loss (:mod:`fe_fusion_vpr_ros.training`; hard negatives; NetVLAD +
   DRW-Net on the frozen, cached encoder maps, which is what a 2-core CPU can train in
   minutes) within a fixed time budget, best epoch by Recall@5 of the validation world's
   sunset and night drives against its daytime drive (with ``--validation-world-seed``
   equal to ``--seed``: of the training world's validation night drive).
3. Untrained: that run's own start (``start.pt``: the random weights with the NetVLAD
   centroids k-means fitted on the training frames, epoch 0), so the comparison shows what
   training bought and nothing else; its validation recall is printed beside the best epoch's.
4. Map the held-out daytime drive with each network and query it with the held-out sunset
   and night drives: Recall@1/5/10, F1-max and recall at 100% precision side by side, each
   network alone and with sequence matching (the last 10 keyframes), beside the SAD pixel
   baseline on the very same keyframes (alone and with sequences); all PR curves in one plot.
   The held-out drives are new drives of the training world: its places were seen in
   training (other drives of them), and so were the sunset and night conditions.
5. The same on a world never seen in training (``--unseen-world-seed``, simulated once):
   new places, sunset and night queries (conditions seen in training) and sunrise (a
   condition in no training set), so what generalises shows beside what was fitted.

Beside the two, the shipped general checkpoint (``--general-checkpoint``, default
``fe_fusion_general``: NetVLAD + DRW-Net trained on four simulated worlds; ``''`` leaves it
out) is scored on the same drives, and the results say which of the demo's worlds it was
trained or validated on (:func:`simulated_worlds`, from its training bags' names): the
default demo world 7 is one of its training worlds, world 11 is not.

Every bag goes through the offline tools' path (:mod:`fe_fusion_vpr_ros.recordings`, the
live node's own ingestion). The radii are scaled to the 240 m loop: positives within
``--radius`` (10 m), negatives beyond 2.5 times that, a retrieval correct within
``--radius``; the paper's 25 / 75 m suit its kilometre-long traverses.
"""

from __future__ import annotations

import argparse
import io
import json
import re
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from fe_fusion_vpr_ros.atomic import atomic_write_bytes, atomic_write_text
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.evaluation import (
    PrecisionRecall,
    RetrievalEvaluation,
    compare_matchers,
    descriptor_differences,
    evaluate_retrieval,
)
from fe_fusion_vpr_ros.matching import sad_differences
from fe_fusion_vpr_ros.network import (
    DEFAULT_MODEL,
    OPTIMIZATIONS,
    RANDOM_ENCODERS,
    DescriptorExtractor,
    build_model,
    initialize_encoders,
    initialize_netvlad,
    save_checkpoint,
)
from fe_fusion_vpr_ros.pipeline import PipelineConfig, network_inputs
from fe_fusion_vpr_ros.recordings import (
    DescribedPlaces,
    GeoReference,
    RecordingOptions,
    describe_recording,
    open_recording,
    replay_bag,
)
from fe_fusion_vpr_ros.sim.writer import bag_name
from fe_fusion_vpr_ros.tools.simulate import main as simulate_main
from fe_fusion_vpr_ros.training import TrainingConfig, train
from fe_fusion_vpr_ros.training.augment import Augmentation
from fe_fusion_vpr_ros.training.recordings import Traverse, traverse_samples

__all__ = ['EXPOSURE', 'GENERAL_CHECKPOINT', 'GROUND_TRUTH', 'QUERIES', 'SEQUENCE_LENGTH', 'UNSEEN_EXPOSURE',
           'UNSEEN_QUERIES', 'VALIDATION_EXPOSURE', 'describe_drive', 'evaluate_held_out', 'main', 'simulate_drives',
           'simulate_unseen_world', 'simulate_validation_world', 'simulated_worlds', 'train_network',
           'training_config', 'untrained_network']

#: (role, condition) per traverse seed 1..7.
TRAVERSES: tuple[tuple[str, str], ...] = (
    ('train', 'daytime'), ('train', 'sunset'), ('train', 'night'), ('validation', 'night'),
    ('test', 'daytime'), ('test', 'sunset'), ('test', 'night'),
)
QUERIES = ('sunset', 'night')
SEQUENCE_LENGTH = 10  # keyframes per sequence in the sequence-matching rows
#: What the held-out evaluation has in common with the training set, printed with every table.
EXPOSURE = 'held-out drives of the training world: places and conditions seen in training (other drives)'
#: Query conditions on the world never trained on: sunset and night were trained on, sunrise never.
UNSEEN_QUERIES = ('sunset', 'night', 'sunrise')
UNSEEN_EXPOSURE = ('a world never seen in training: new places; sunset and night conditions seen in training, '
                   'sunrise not')
#: What chooses the best epoch when the validation world is not the training world.
VALIDATION_EXPOSURE = ('a world neither trained on nor evaluated (its daytime map, sunset and night queries): '
                       'the best epoch is the one that generalises to new places')
_INIT_IMAGES = 24
#: The simulator writes exact poses on /ground_truth/pose beside its noisy /gps/fix.
GROUND_TRUTH = RecordingOptions(position_topic='/ground_truth/pose')
#: The shipped checkpoint scored beside the demo's own networks (models/fe_fusion_general.md).
GENERAL_CHECKPOINT = 'fe_fusion_general'


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('demo_output'), help='output directory')
    parser.add_argument('--route-length', type=float, default=240.0, help='closed route length (m)')
    parser.add_argument('--seed', type=int, default=7, help='world seed')
    parser.add_argument('--duration', type=float, default=None, help='cut each traverse after this many seconds')
    parser.add_argument('--spacing', type=float, default=4.0, help='one place per this many metres')
    parser.add_argument('--radius', type=float, default=10.0,
                        help='a match is correct within this many metres (the paper uses 75 m on km-long routes)')
    parser.add_argument('--unseen-world-seed', type=int, default=11,
                        help='seed of the world the networks never see in training (evaluated last)')
    parser.add_argument('--validation-world-seed', type=int, default=5,
                        help='seed of the world whose daytime, sunset and night drives choose the best epoch '
                             '(neither trained on nor evaluated); the --seed value validates on the training '
                             "world's own night drive instead")
    parser.add_argument('--train-seconds', type=float, default=180.0, help='time budget of the training epochs')
    parser.add_argument('--model', default=DEFAULT_MODEL, help='model variant from models/ or a YAML path')
    parser.add_argument('--optimization', default='auto', choices=('auto', *sorted(OPTIMIZATIONS)),
                        help='inference path of the maps and queries (training always runs eager)')
    parser.add_argument('--general-checkpoint', default=GENERAL_CHECKPOINT,
                        help="a trained checkpoint scored beside the demo's own (path or shipped name; '' = none)")
    return parser


def simulated_worlds(metadata: Mapping[str, Any]) -> dict[str, list[int]]:
    """The simulated world seeds a ``train`` checkpoint learnt from and was validated on, by set.

    Read from its traverse names (``data.<set>.traverses``), which name the simulator's bags
    (``world7_sunset_t2``, :func:`~fe_fusion_vpr_ros.sim.writer.bag_name`); a set of other
    recordings gives no seeds.
    """
    data = metadata.get('data', {})
    return {name: sorted({int(seed) for traverse in data.get(name, {}).get('traverses', [])
                          for seed in re.findall(r'world(\d+)_', str(traverse))})
            for name in ('train', 'validation')}


def _general_exposure(worlds: Mapping[str, Sequence[int]], world_seed: int) -> str:
    """What the general checkpoint saw of ``world_seed``, for a table's title."""
    if world_seed in worlds['train']:
        return f'a training world of the general checkpoint too (its worlds: {_listed(worlds["train"])})'
    if world_seed in worlds['validation']:
        return 'the general checkpoint\'s validation world (it chose its best epoch)'
    return f'never seen by the general checkpoint either (trained on worlds {_listed(worlds["train"])})'


def _listed(seeds: Sequence[int]) -> str:
    return ', '.join(str(seed) for seed in seeds) or 'none named'


def simulate_drives(out: Path, args: argparse.Namespace, *, step: str = '[1/5]') -> dict[tuple[str, str], Path]:
    """The demo's seven simulated bags by (role, condition), reused when ``out`` has them for these settings."""
    return _simulate(out, args.seed, dict(enumerate(TRAVERSES, start=1)), args, step=step)


def simulate_unseen_world(out: Path, world_seed: int, args: argparse.Namespace,
                          conditions: Sequence[str] = ('daytime', *UNSEEN_QUERIES)) -> dict[tuple[str, str], Path]:
    """One ``('test', condition)`` drive per condition (traverse seeds 5, 6, ...) of world ``world_seed``."""
    traverses = {seed: ('test', condition) for seed, condition in enumerate(conditions, start=5)}
    return _simulate(out, world_seed, traverses, args, step='[5/5]')


def simulate_validation_world(out: Path, world_seed: int, args: argparse.Namespace) -> dict[tuple[str, str], Path]:
    """A ``('validation', condition)`` drive per condition (daytime, then :data:`QUERIES`) of world ``world_seed``."""
    traverses = {seed: ('validation', condition) for seed, condition in enumerate(('daytime', *QUERIES), start=1)}
    return _simulate(out, world_seed, traverses, args, step='[1/5]')


def _simulate(out: Path, world_seed: int, traverses: dict[int, tuple[str, str]], args: argparse.Namespace, *,
              step: str) -> dict[tuple[str, str], Path]:
    """Bags by (role, condition) for traverse seed -> (role, condition), reused when ``out`` has them."""
    bags = {traverse: out / bag_name(world_seed, traverse[1], seed, 'mcap') for seed, traverse in traverses.items()}
    settings = {'world_seed': world_seed, 'route_length_m': args.route_length,
                'duration_limit_s': args.duration}
    index = out / 'simulation.json'
    reusable = index.is_file() and all(bag.exists() for bag in bags.values())
    if reusable:
        recorded = json.loads(index.read_text())
        reusable = {key: recorded.get(key) for key in settings} == settings
    if reusable:
        print(f'{step} reusing simulated bags in {out}')
        return bags
    print(f'{step} simulating {len(traverses)} traverses of a {args.route_length:g} m loop (world {world_seed}) '
          f'-> {out}')
    argv = ['--out', str(out), '--conditions', ','.join(c for _, c in traverses.values()),
            '--traverse-seeds', ','.join(str(seed) for seed in traverses),
            '--route-length', str(args.route_length), '--seed', str(world_seed), '--overwrite']
    if args.duration is not None:
        argv += ['--duration', str(args.duration)]
    simulate_main(argv)
    return bags


def untrained_network(bag: Path, args: argparse.Namespace, checkpoint: Path, *,
                      encoders: Mapping[str, Any] | None = None) -> DescriptorExtractor:
    """Random weights with NetVLAD centroids by k-means on ``bag``'s frames, saved to ``checkpoint``.

    A network without a training run (the live demo, bench_normalization); the demo's own
    untrained row is its training run's start instead, for a like-for-like comparison.
    ``encoders``: keyword arguments of :func:`~fe_fusion_vpr_ros.network.initialize_encoders`
    to set the encoders from the same frames first (data-dependent init; bench_encoder_init);
    ``None`` keeps them random. The checkpoint's ``encoder_init`` metadata says which.
    """
    torch.manual_seed(args.seed)
    model = build_model(args.model)
    spacing = PipelineConfig.distance_keyframes(args.route_length / _INIT_IMAGES)
    topics, ingestion = open_recording(bag, GROUND_TRUTH, spacing, GeoReference())
    keyframes = replay_bag(bag, ingestion, topics, reference=GeoReference())
    inputs = [(torch.as_tensor(frame)[None], torch.as_tensor(events)[None])
              for _, frame, events in network_inputs(keyframes, model.config)]
    encoder_init = dict(RANDOM_ENCODERS)
    if encoders is not None:
        encoder_init = initialize_encoders(model, inputs, **{'seed': args.seed, **encoders}).metadata()
    initialize_netvlad(model, inputs, seed=args.seed)
    save_checkpoint(checkpoint, model, metadata={'trained': False, 'note': 'demo: k-means init only',
                                                 'encoder_init': encoder_init})
    return DescriptorExtractor.from_checkpoint(checkpoint, optimization=args.optimization)


def train_network(bags: dict[tuple[str, str], Path], args: argparse.Namespace, out: Path, *,
                  seed: int | None = None, cache: Path | None = None, augment_copies: int = 0,
                  validation_world: tuple[int, Mapping[tuple[str, str], Path]] | None = None,
                  trainable: str = 'aggregation') -> tuple[Path, Path, dict]:
    """Step 2: train ``args.model`` on the training drives of :func:`simulate_drives` into ``out / 'training'``.

    Triplets against the training daytime drive; validation on the validation night drive
    against it, or with ``validation_world`` (seed, bags of :func:`simulate_validation_world`)
    on that world's sunset and night drives against its daytime drive; NetVLAD + DRW-Net
    only (``trainable: aggregation``, Adam 1e-3; ``trainable`` can say ``fusion`` or ``all``,
    with their default optimizer settings), ``args.train_seconds`` of epochs. ``seed`` seeds
    the weights and the training (default ``args.seed``, the world's seed, as the demo does);
    ``cache`` is the folder of the sample caches (default
    ``out / 'cache'``), which runs of models with one input contract may share (a cache is
    rebuilt when its contract changes). ``augment_copies``: perturbed copies of each training
    keyframe as extra queries (:mod:`fe_fusion_vpr_ros.training.augment`, seeded by ``seed``;
    their cache is ``train-aug<N>``). Returns the trained checkpoint, the run's k-means
    start (``start.pt``: the untrained baseline of the very same run) and a summary.
    """
    seed = args.seed if seed is None else seed
    spacing = PipelineConfig.distance_keyframes(args.spacing)
    daytime = Traverse(bags[('train', 'daytime')], name='0-daytime')
    sets = {'train': [daytime, *(Traverse(bags[('train', c)], name=f'1-{c}') for c in QUERIES)],
            'validation': [daytime, Traverse(bags[('validation', 'night')], name='1-night')]}
    folders = {'train': f'train-aug{augment_copies}' if augment_copies else 'train', 'validation': 'validation'}
    if validation_world is not None:
        world_seed, world_bags = validation_world
        sets['validation'] = [Traverse(world_bags[('validation', condition)], name=f'{rank}-{condition}')
                              for rank, condition in ((0, 'daytime'), *((1, c) for c in QUERIES))]
        folders['validation'] = f'validation-world{world_seed}'
    model = build_model(args.model, seed=seed)
    reference = GeoReference()  # the simulator's ground truth is metric already
    caches = out / 'cache' if cache is None else cache
    augmentation = {'train': Augmentation(copies=augment_copies, seed=seed), 'validation': None}
    samples = {name: traverse_samples(caches / folders[name], traverses, model.config, spacing, GROUND_TRUTH,
                                      reference, augmentation=augmentation[name]) for name, traverses in sets.items()}
    config = training_config(args, seed=seed, trainable=trainable, augment_copies=augment_copies)
    run = out / 'training'
    if run.exists():  # a finished earlier run: train again from scratch
        for child in run.iterdir():
            if child.is_file():
                child.unlink()
    result = train(model, samples['train'], samples['validation'], config, run,
                   data={**{name: [t.name for t in traverses] for name, traverses in sets.items()},
                         'bags': {name: [str(t.bag) for t in traverses] for name, traverses in sets.items()}})
    summary = {'epochs': result.epochs, 'steps': result.steps, 'best_epoch': result.best_epoch,
               'converged': result.converged,
               # Seconds each epoch spent in its optimization steps (no mining or validation pass).
               'epoch_step_seconds': [entry['train_seconds'] for entry in result.history[1:]],
               'validation_world_seed': args.seed if validation_world is None else validation_world[0],
               'validation_recall': {str(n): v for n, v in result.recall.items()},
               'start_validation_recall': {key.split('@')[1]: value for key, value in result.history[0].items()
                                           if key.startswith('recall@')}}
    return result.checkpoint or result.best_checkpoint, result.start_checkpoint, summary


def training_config(args: argparse.Namespace, *, seed: int, trainable: str = 'aggregation',
                    augment_copies: int = 0) -> TrainingConfig:
    """The demo's training settings: radii scaled to ``args.radius``, ``args.train_seconds`` of epochs, no PCA.

    ``trainable``'s default optimizer settings (Adam 1e-3 for the head); at most 50 epochs, as
    patient as that, so the time budget or an epoch without a step ends the run.
    """
    return TrainingConfig(epochs=50, patience=50, trainable=trainable, positive_radius_m=args.radius,
                          negative_radius_m=2.5 * args.radius, recall_radius_m=args.radius,
                          candidate_negatives=200, negatives_per_query=10, queries_per_step=4, pca_dim=0,
                          seed=seed, time_budget_s=args.train_seconds, augment_copies=augment_copies)


def describe_drive(bag: Path, extractor: DescriptorExtractor, spacing_m: float, *,
                   features: bool = False, thumbnails: bool = False) -> DescribedPlaces:
    """One place per ``spacing_m`` of a simulated drive, positioned by its ground truth.

    ``features``: each place also gets its verification features (for a map, not for
    queries); ``thumbnails``: its SAD-baseline thumbnail.
    """
    config = PipelineConfig.distance_keyframes(spacing_m, verify=features)
    return describe_recording(bag, extractor, config, GROUND_TRUTH, GeoReference(), progress=True,
                              thumbnails=thumbnails).described


def _metrics(scores: RetrievalEvaluation) -> dict[str, float | int]:
    return {'recall@1': scores.recall[1], 'recall@5': scores.recall[5], 'recall@10': scores.recall[10],
            'f1_max': scores.curve.f1_max, 'recall@100%precision': scores.curve.recall_at_full_precision,
            'queries': scores.queries}


def evaluate_held_out(name: str, extractor: DescriptorExtractor, bags: dict, args: argparse.Namespace, maps: Path,
                      *, baseline: bool = False, queries: Sequence[str] = QUERIES,
                      ) -> tuple[dict[str, dict], dict[str, dict[str, PrecisionRecall]], int]:
    """Steps 4 and 5 for one network: map the ``('test', 'daytime')`` drive, query it with ``queries``' drives.

    Returns the rows by label (``name``, ``name + sequence 10``; with ``baseline`` the SAD
    rows too), each by condition, their PR curves alike, and the map's place count.
    """
    reference = describe_drive(bags[('test', 'daytime')], extractor, args.spacing, features=True, thumbnails=baseline)
    database = PlaceDatabase.create(extractor.descriptor_dim, extractor.fingerprint)
    database.add(reference.descriptors, list(reference.places), features=reference.features or None)
    database.save(maps, replace=True)  # a demo run again maps its drive again
    database = PlaceDatabase.load(maps, model_fingerprint=extractor.fingerprint, dimension=extractor.descriptor_dim)
    report: dict[str, dict] = {}
    curves: dict[str, dict[str, PrecisionRecall]] = {}
    for condition in queries:
        described = describe_drive(bags[('test', condition)], extractor, args.spacing, thumbnails=baseline)
        scores = evaluate_retrieval(database, described.descriptors, described.positions, radius_m=args.radius,
                                    ns=(1, 5, 10))
        report.setdefault(name, {})[condition] = _metrics(scores)
        curves.setdefault(name, {})[condition] = scores.curve
        differences = {name: descriptor_differences(described.descriptors, database.descriptors())}
        if baseline:
            differences['sad'] = sad_differences(described.thumbnails, reference.thumbnails)
        rows = compare_matchers(differences, reference.positions, described.positions, radius_m=args.radius,
                                ns=(1, 5, 10), sequence_lengths=[1, SEQUENCE_LENGTH] if baseline else [SEQUENCE_LENGTH])
        for row in rows:
            if row.label != name:  # the network alone is the search above
                report.setdefault(row.label, {})[condition] = _metrics(row.evaluation)
                curves.setdefault(row.label, {})[condition] = row.evaluation.curve
    return report, curves, len(database)


def _plot(curves: dict[str, dict[str, PrecisionRecall]], path: Path, radius: float) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(10.5, 5.5))
    colours = {'untrained': 'tab:gray', 'trained': 'tab:green', 'general': 'tab:blue', 'sad': 'tab:purple'}
    markers = {'sunset': None, 'night': '.'}
    for label, by_condition in curves.items():
        matcher = label.split(' + ')[0]
        style = ':' if ' + ' in label else '-'
        for condition, curve in by_condition.items():
            axes.plot(curve.recall, curve.precision, style, marker=markers.get(condition), markevery=0.1,
                      color=colours.get(matcher), label=f'{condition}, {label} (F1-max {curve.f1_max:.2f})')
    axes.set(xlabel='recall', ylabel='precision', xlim=(0, 1), ylim=(0, 1.02),
             title=f'held-out daytime map, correct within {radius:g} m\n{EXPOSURE}')
    axes.title.set_fontsize('small')
    axes.legend(loc='center left', bbox_to_anchor=(1.02, 0.5), fontsize='small')  # beside: curves stay visible
    figure.tight_layout()
    image = io.BytesIO()
    figure.savefig(image, format='png', dpi=120)
    plt.close(figure)
    atomic_write_bytes(path, image.getvalue())


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns 0 on success."""
    args = _parser().parse_args(list(argv or []))
    if args.unseen_world_seed == args.seed:
        msg = f'--unseen-world-seed {args.unseen_world_seed} is the training world (--seed): choose another'
        raise SystemExit(msg)
    if args.validation_world_seed == args.unseen_world_seed:
        msg = (f'--validation-world-seed {args.validation_world_seed} is the world evaluated as never seen '
               f'(--unseen-world-seed): choose another')
        raise SystemExit(msg)
    started = time.monotonic()
    out = args.out
    bags = simulate_drives(out / 'bags', args)
    validation_world = None
    validation_exposure = 'another night drive of the training world'
    if args.validation_world_seed != args.seed:
        validation_world = (args.validation_world_seed, simulate_validation_world(
            out / 'validation_world', args.validation_world_seed, args))
        validation_exposure = f'world {args.validation_world_seed}, {VALIDATION_EXPOSURE}'
    print(f'[2/5] training on daytime / sunset / night (validation: {validation_exposure}), '
          f'{args.train_seconds:g} s budget')
    train_started = time.monotonic()
    checkpoint, start, training = train_network(bags, args, out, validation_world=validation_world)
    training['validation_exposure'] = validation_exposure
    training['seconds'] = round(time.monotonic() - train_started, 1)
    trained = DescriptorExtractor.from_checkpoint(checkpoint, optimization=args.optimization)
    recall = training['validation_recall']
    begun = training['start_validation_recall']
    print(f'[3/5] untrained network: the run\'s k-means start (epoch 0), validation R@1 {begun["1"]:.2f} '
          f'R@5 {begun["5"]:.2f}; best epoch {training["best_epoch"]}: R@1 {recall["1"]:.2f} R@5 {recall["5"]:.2f}')
    untrained = DescriptorExtractor.from_checkpoint(start, optimization=args.optimization)
    networks: tuple[tuple[str, DescriptorExtractor], ...] = (('untrained', untrained), ('trained', trained))
    general = None
    if args.general_checkpoint:
        extractor = DescriptorExtractor.from_checkpoint(args.general_checkpoint, optimization=args.optimization)
        networks += (('general', extractor),)
        general = {'checkpoint': args.general_checkpoint, 'fingerprint': extractor.fingerprint,
                   'worlds': simulated_worlds(extractor.metadata)}
    order = [label for name, _ in networks for label in (name, f'{name} + sequence {SEQUENCE_LENGTH}')]
    order += ['sad', f'sad + sequence {SEQUENCE_LENGTH}']
    print('[4/5] held-out drives: daytime map, sunset and night queries')
    report, curves, places = _evaluate_networks(networks, bags, args, out / 'maps', QUERIES)
    report = {label: report[label] for label in order}
    _plot({label: curves[label] for label in order}, out / 'pr_curves.png', args.radius)
    unseen_bags = simulate_unseen_world(out / 'unseen_world', args.unseen_world_seed, args)
    unseen, _, unseen_places = _evaluate_networks(networks, unseen_bags, args, out / 'maps' / 'unseen_world',
                                                  UNSEEN_QUERIES)
    summary = {'network': args.model, 'optimization': trained.optimization, 'radius_m': args.radius,
               'spacing_m': args.spacing, 'route_length_m': args.route_length, 'map_places': places,
               'training_exposure': EXPOSURE, 'sequence_length': SEQUENCE_LENGTH, 'results': report,
               'unseen_world': {'world_seed': args.unseen_world_seed, 'exposure': UNSEEN_EXPOSURE,
                                'map_places': unseen_places, 'results': {label: unseen[label] for label in order}},
               'training': training,
               'checkpoints': {'untrained': str(start), 'trained': str(checkpoint)},
               'seconds': round(time.monotonic() - started, 1)}
    held_out_title = f'held-out daytime map: {places} places; {EXPOSURE}'
    unseen_title = f'world {args.unseen_world_seed}, daytime map: {unseen_places} places; {UNSEEN_EXPOSURE}'
    if general is not None:
        general['exposure'] = {'results': _general_exposure(general['worlds'], args.seed),
                               'unseen_world': _general_exposure(general['worlds'], args.unseen_world_seed)}
        summary['general'] = general
        held_out_title += f'; general: {general["exposure"]["results"]}'
        unseen_title += f'; general: {general["exposure"]["unseen_world"]}'
    atomic_write_text(out / 'results.json', json.dumps(summary, indent=2) + '\n')
    _print_table(held_out_title, report, order, QUERIES)
    _print_table(unseen_title, summary['unseen_world']['results'], order, UNSEEN_QUERIES)
    print(f'\ntrained {training["epochs"]} epochs ({training["steps"]} steps, {training["seconds"]:.0f} s); '
          f'results in {out}/results.json, PR curves in {out}/pr_curves.png ({summary["seconds"]:.0f} s)')
    return 0


def _evaluate_networks(networks: Sequence[tuple[str, DescriptorExtractor]], bags: dict, args: argparse.Namespace,
                       maps: Path, queries: Sequence[str],
                       ) -> tuple[dict[str, dict], dict[str, dict[str, PrecisionRecall]], int]:
    report: dict[str, dict] = {}
    curves: dict[str, dict[str, PrecisionRecall]] = {}
    places = 0
    for name, extractor in networks:
        rows, row_curves, places = evaluate_held_out(name, extractor, bags, args, maps / name, queries=queries,
                                                     baseline=name == networks[0][0])  # SAD needs no network: once
        report.update(rows)
        curves.update(row_curves)
    return report, curves, places


def _print_table(title: str, report: dict[str, dict], order: Sequence[str], queries: Sequence[str]) -> None:
    print(f'\n  {title}')
    print('  query    matcher                  places  R@1   R@5   R@10  F1-max  R@100%P')
    for condition in queries:
        for label in order:
            metrics = report[label][condition]
            print(f'  {condition:<8} {label:<24} {metrics["queries"]:>5}  {metrics["recall@1"]:.2f}  '
                  f'{metrics["recall@5"]:.2f}  {metrics["recall@10"]:.2f}  {metrics["f1_max"]:.2f}    '
                  f'{metrics["recall@100%precision"]:.2f}')
