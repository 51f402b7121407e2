"""``fe-fusion-vpr evaluate --map MAP QUERY_BAG... --out DIR``: Recall@N, PR curve and F1-max.

Each query bag is replayed through the node's ingestion with the map's network and
ENU frame, its keyframes are searched in the map, and a retrieval counts as correct
within ``--radius-m`` (the paper's 75 m; comma-separated radii score one search at each,
the first is the plots' radius). Writes ``results.json``, ``results.md``,
``pr_curve.png``, ``recall_at_n.png`` and ``success_map.png`` (the query trajectory,
each keyframe correct, wrong or without position).

Recall@N is given over two denominators: the queries with a true place within the
radius (``recall@N``, the headline) and every query with a position (``recall@N_all_queries``,
as VPR-methods-evaluation counts, a query outside the map's coverage being a miss); the
number of queries without a true place is reported beside them. The PR curve, F1-max and
recall at 100% and 99% precision use the first denominator.

``--baseline sad`` adds the pixel baseline (patch-normalised SAD of 64 x 48 thumbnails)
computed on the very same query keyframes, against the map's thumbnails (``build-map
--thumbnails``) or, for a map built without them, those of its reference bags
(``--map-bags``, replayed with the same keyframe settings). ``--sequence-length 10``
(comma-separated lengths) adds sequence matching of each matcher
(:mod:`fe_fusion_vpr_ros.matching.sequence`); its lines stay within one traverse of the
map and of the query bag (a traverse ends where stamps step back or leave a gap longer than
the pipeline's ``sequence_max_gap_s``, as live). Every row has Recall@N, F1-max and recall
at 100% precision, and the report says what the network was trained on and whether the query bag was among it.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fe_fusion_vpr_ros.atomic import atomic_write_text
from fe_fusion_vpr_ros.database import DatabaseError, PlaceDatabase
from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.evaluation import (
    MatcherScores,
    RetrievalEvaluation,
    compare_matchers,
    descriptor_differences,
    map_positions,
    rank_database,
    score_rankings,
)
from fe_fusion_vpr_ros.matching import sad_differences, traverse_labels
from fe_fusion_vpr_ros.pipeline import PipelineConfig, build_extractor
from fe_fusion_vpr_ros.recordings import GeoReference, RecordingError, describe_recording, recording_thumbnails
from fe_fusion_vpr_ros.tools.recording_args import (
    add_network_options,
    add_recording_options,
    pipeline_config,
    recording_options,
)

__all__ = ['main']


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr evaluate', description=__doc__.split('\n\n')[0])
    parser.add_argument('queries', nargs='+', type=Path, help='query traverse bags (or DDD20 .hdf5 recordings)')
    parser.add_argument('--map', type=Path, required=True, help='place database (from build-map)')
    parser.add_argument('--out', type=Path, required=True, help='results directory')
    parser.add_argument('--radius-m', default='75', metavar='M[,M...]',
                        help='a match is correct within this distance; comma-separated radii are each scored')
    parser.add_argument('--k', default='1,5,10,20', help='the N of Recall@N, comma separated')
    parser.add_argument('--baseline', choices=('sad',), help='also score the pixel baseline on the same keyframes')
    parser.add_argument('--map-bags', nargs='+', type=Path, default=[], metavar='BAG',
                        help='the map\'s reference bags, for --baseline sad on a map built without --thumbnails '
                        '(replayed with the same keyframe flags as build-map)')
    parser.add_argument('--sequence-length', default='1', metavar='L[,L...]',
                        help='also score sequence matching over the last L query keyframes (1 = single frames)')
    add_recording_options(parser)
    add_network_options(parser)
    return parser


def _positive_integers(text: str, flag: str) -> tuple[int, ...]:
    try:
        values = tuple(sorted({int(part) for part in text.split(',') if part.strip()}))
    except ValueError as err:
        raise ConfigError(f'{flag} {text!r}: expected comma-separated positive integers') from err
    if not values or values[0] < 1:
        raise ConfigError(f'{flag} {text!r}: expected comma-separated positive integers')
    return values


def _radii(text: str) -> tuple[float, ...]:
    """``--radius-m`` as distinct positive radii in the order given (the first one is the plots')."""
    try:
        radii = tuple(dict.fromkeys(float(part) for part in text.split(',') if part.strip()))
    except ValueError as err:
        raise ConfigError(f'--radius-m {text!r}: expected comma-separated positive distances in metres') from err
    if not radii or not all(np.isfinite(radius) and radius > 0 for radius in radii):
        raise ConfigError(f'--radius-m {text!r}: expected comma-separated positive distances in metres')
    return radii


def _markdown_table(evaluations: dict[str, dict[float, RetrievalEvaluation]],
                    comparison: dict[str, list[MatcherScores]], ns: tuple[int, ...]) -> str:
    """One row per query, radius and matcher: both Recall@N denominators, F1-max, R@100%P and R@99%P."""
    header = ('| query | matcher | radius (m) | queries | no true place | '
              + ' | '.join(f'R@{n}' for n in ns) + ' | ' + ' | '.join(f'R@{n} all' for n in ns)
              + ' | F1-max | R@100%P | R@99%P |')
    lines = [header, '|' + ' --- |' * (2 * len(ns) + 8)]
    for name, by_radius in evaluations.items():
        for radius, score in by_radius.items():
            rows = [('fe_fusion', score), *((row.label, row.evaluation) for row in comparison[name]
                                            if row.evaluation.radius_m == radius)]
            for label, evaluation in rows:
                lines.append(f'| {name} | {label} | {radius:g} | {evaluation.queries} | '
                             f'{evaluation.curve.queries_without_positive} | '
                             + ' | '.join(f'{evaluation.recall[n]:.3f}' for n in ns) + ' | '
                             + ' | '.join(f'{evaluation.recall_all_queries[n]:.3f}' for n in ns)
                             + f' | {evaluation.curve.f1_max:.3f} | {evaluation.curve.recall_at_full_precision:.3f}'
                             f' | {evaluation.curve.recall_at_99_precision:.3f} |')
    return '\n'.join(lines)


def _map_thumbnails(database: PlaceDatabase, args: argparse.Namespace, config: PipelineConfig,
                    reference: GeoReference) -> np.ndarray:
    """The map's SAD thumbnails: stored in it, or made again from its reference bags."""
    if database.places_with_thumbnails == len(database):
        return database.thumbnails(np.arange(len(database)))
    if not args.map_bags:
        msg = (f'--baseline sad: map {args.map} stores SAD thumbnails for {database.places_with_thumbnails} of its '
               f'{len(database)} places; rebuild it with build-map --thumbnails, or pass its reference bags with '
               '--map-bags')
        raise ConfigError(msg)
    by_stamp: dict[int, np.ndarray] = {}
    for bag in args.map_bags:
        by_stamp.update(recording_thumbnails(bag, config, recording_options(args, bags=args.map_bags, gps_files=()),
                                             reference))
    stamps = database.stamps_ns
    missing = [int(stamp) for stamp in stamps if int(stamp) not in by_stamp]
    if missing:
        msg = (f'--map-bags {" ".join(map(str, args.map_bags))}: {len(missing)} of the map\'s {len(stamps)} places '
               f'(e.g. stamp {missing[0]} ns) are not keyframes of these bags with these keyframe flags; pass the '
               'bags and the --spacing-m / --interval-s the map was built with')
        raise ConfigError(msg)
    return np.stack([by_stamp[int(stamp)] for stamp in stamps])


def _map_descriptors(database: PlaceDatabase, args: argparse.Namespace) -> np.ndarray:
    """Every place's descriptor, for the network's sequence rows (only indexes that keep them can)."""
    try:
        return database.descriptors()
    except DatabaseError as err:
        msg = (f'--sequence-length {args.sequence_length}: map {args.map} cannot give back its descriptors for '
               f'sequence matching ({err}); build it with --index exact or hnsw')
        raise ConfigError(msg) from err


def _training_exposure(metadata: dict, bag: Path) -> str:
    """Whether ``bag`` was among the network's training traverses, as its checkpoint records them."""
    if not metadata.get('trained'):
        return 'untrained network'
    names = [str(name) for names in (metadata.get('data') or {}).values() for name in names]
    if not names:
        return 'trained; its training data is not recorded'
    seen = any(name == bag.name or name.endswith(f'-{bag.name}') for name in names)
    return 'query bag seen in training' if seen else 'query bag not among the training traverses'


def _save_figure(figure: object, path: Path) -> None:
    import matplotlib.pyplot as plt

    temporary = path.with_name(f'.{path.name}.tmp.png')
    figure.savefig(temporary, dpi=120)
    plt.close(figure)
    temporary.replace(path)


def _plots(out: Path, scores: dict[str, RetrievalEvaluation], radius: float,
           comparison: dict[str, list[MatcherScores]]) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 4.5))
    for name, score in scores.items():
        axes.plot(score.curve.recall, score.curve.precision, label=f'{name} (F1-max {score.curve.f1_max:.2f})')
        for row in comparison.get(name, []):
            axes.plot(row.evaluation.curve.recall, row.evaluation.curve.precision, '--',
                      label=f'{name}, {row.label} (F1-max {row.evaluation.curve.f1_max:.2f})')
    axes.set(xlabel='recall', ylabel='precision', xlim=(0, 1), ylim=(0, 1.02), title=f'correct within {radius:g} m')
    axes.legend(loc='lower left')
    _save_figure(figure, out / 'pr_curve.png')
    figure, axes = plt.subplots(figsize=(6, 4.5))
    for name, score in scores.items():
        axes.plot(list(score.recall), list(score.recall.values()), marker='o', label=name)
        for row in comparison.get(name, []):
            axes.plot(list(row.evaluation.recall), list(row.evaluation.recall.values()), '--', marker='.',
                      label=f'{name}, {row.label}')
    axes.set(xlabel='N', ylabel='Recall@N', ylim=(0, 1.02), title=f'correct within {radius:g} m')
    axes.legend(loc='lower right')
    _save_figure(figure, out / 'recall_at_n.png')
    figure, axes = plt.subplots(figsize=(6, 6))
    for name, score in scores.items():
        xy = score.query_positions[:, :2]
        axes.plot(xy[:, 0], xy[:, 1], color='0.8', linewidth=1)
        axes.scatter(*xy[score.top1_correct].T, s=12, color='tab:green', label=f'{name}: correct')
        axes.scatter(*xy[~score.top1_correct].T, s=12, color='tab:red', label=f'{name}: wrong')
    axes.set(xlabel='east (m)', ylabel='north (m)', title='top-1 retrievals along the query traverses')
    axes.set_aspect('equal', adjustable='datalim')
    axes.legend(loc='best', fontsize='small')
    _save_figure(figure, out / 'success_map.png')


def main(argv: Sequence[str] | None = None) -> int:
    """Evaluate query bags against a map; returns 0, or raises a package error naming the bad input."""
    args = _parser().parse_args(list(argv or []))
    started = time.monotonic()
    ns = _positive_integers(args.k, '--k')
    lengths = _positive_integers(args.sequence_length, '--sequence-length')
    radii = _radii(args.radius_m)
    config = pipeline_config(args, verify=False)  # retrieval metrics: no verification features needed
    extractor = build_extractor(config)
    database = PlaceDatabase.load(args.map, model_fingerprint=extractor.fingerprint,
                                  dimension=extractor.descriptor_dim)
    if not any(place.position is not None for place in database.places(np.arange(len(database)))):
        # Checked before the (slow) query replay; a query with GPS would otherwise be told the
        # map is in another frame, when the map has no positions at all.
        msg = (f'map {args.map} has no place positions (built without --gps or a position topic): '
               'evaluate needs positions to judge retrievals')
        raise RecordingError(msg)
    reference = GeoReference.of_map(database.reference_frame)
    places = database.places(np.arange(len(database)))
    max_gap_ns = config.sequence.max_gap_ns
    map_traverses = traverse_labels([(place.source_bag, place.sequence) for place in places],
                                    [place.stamp_ns for place in places], max_gap_ns)
    map_thumbnails = _map_thumbnails(database, args, config, reference) if args.baseline else None
    map_descriptors = _map_descriptors(database, args) if max(lengths) > 1 else None
    positions = map_positions(database)
    evaluations: dict[str, dict[float, RetrievalEvaluation]] = {}
    comparison: dict[str, list[MatcherScores]] = {}
    exposure: dict[str, str] = {}
    options = recording_options(args, bags=[*args.queries, *args.map_bags])
    for bag in args.queries:
        recording = describe_recording(bag, extractor, config, options, reference,
                                       batch_size=args.batch_size, progress=True, thumbnails=bool(args.baseline))
        geodetic_query = reference.frame is not None and not database.reference_frame.get('enu_origin')
        if geodetic_query and database.reference_frame.get('frame_id') not in (None, 'enu'):
            msg = (f'query {bag} has GPS positions but map {args.map} is in the metric frame '
                   f'{database.reference_frame.get("frame_id")!r}: the two cannot be compared')
            raise RecordingError(msg)
        described = recording.described
        predictions, similarities = rank_database(database, described.descriptors, max(ns))
        evaluations[bag.name] = {radius: score_rankings(predictions, similarities, positions,
                                                        described.positions, radius_m=radius, ns=ns)
                                 for radius in radii}
        exposure[bag.name] = _training_exposure(extractor.metadata, bag)
        rows = []
        query_traverses = traverse_labels([bag] * len(described.stamps_ns), described.stamps_ns, max_gap_ns)
        if map_descriptors is not None:
            rows += compare_matchers({'fe_fusion': descriptor_differences(described.descriptors, map_descriptors)},
                                     positions, described.positions,
                                     sequence_lengths=[n for n in lengths if n > 1], map_traverses=map_traverses,
                                     query_traverses=query_traverses, radius_m=radii, ns=ns)
        if map_thumbnails is not None:
            rows += compare_matchers({'sad': sad_differences(described.thumbnails, map_thumbnails)},
                                     positions, described.positions, sequence_lengths=lengths,
                                     map_traverses=map_traverses, query_traverses=query_traverses,
                                     radius_m=radii, ns=ns)
        comparison[bag.name] = rows
    args.out.mkdir(parents=True, exist_ok=True)
    scores = {name: by_radius[radii[0]] for name, by_radius in evaluations.items()}
    report = {'map': str(args.map), 'map_places': len(database), 'map_traverses': int(map_traverses.max()) + 1,
              'radius_m': radii[0], 'radii_m': list(radii), 'network': extractor.fingerprint,
              'denominators': {'recall@N': 'queries with a true place within the radius',
                               'recall@N_all_queries': 'every query with a position (VPR-methods-evaluation)',
                               'precision_recall': 'queries with a true place within the radius'},
              'results': {name: s.summary() for name, s in scores.items()},
              'results_by_radius': {f'{radius:g}': {name: by_radius[radius].summary()
                                                    for name, by_radius in evaluations.items()} for radius in radii},
              'comparison': {name: [row.summary() for row in rows] for name, rows in comparison.items()},
              'training_exposure': exposure, 'seconds': round(time.monotonic() - started, 1)}
    atomic_write_text(args.out / 'results.json', json.dumps(report, indent=2) + '\n')
    table = _markdown_table(evaluations, comparison, ns)
    trained = '; '.join(f'{name}: {text}' for name, text in exposure.items())
    radius_text = ', '.join(f'{radius:g}' for radius in radii)
    atomic_write_text(args.out / 'results.md', f'Map {args.map} ({len(database)} places), correct within '
                      f'{radius_text} m; network {extractor.fingerprint[:12]} ({trained})\n\n'
                      'R@N counts the queries with a true place within the radius; R@N all counts every query '
                      '(as VPR-methods-evaluation does), a query without a true place being a miss. F1-max and '
                      'R@100%P / R@99%P (recall at 100% / 99% precision) use the first.\n\n'
                      f'{table}\n')
    _plots(args.out, scores, radii[0],
           {name: [row for row in rows if row.evaluation.radius_m == radii[0]] for name, rows in comparison.items()})
    print(table)
    print(f'network: {trained}')
    print(f'results in {args.out} ({np.round(time.monotonic() - started, 1)} s)')
    return 0
