"""``fe-fusion-vpr evaluate --map MAP QUERY_BAG... --out DIR``: Recall@N, PR curve and F1-max.

Each query bag is replayed through the node's ingestion with the map's network and
ENU frame, its keyframes are searched in the map, and a retrieval counts as correct
within ``--radius-m`` (the paper's 75 m). Writes ``results.json``, ``results.md``,
``pr_curve.png``, ``recall_at_n.png`` and ``success_map.png`` (the query trajectory,
each keyframe correct, wrong or without position).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fe_fusion_vpr_ros.atomic import atomic_write_text
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.evaluation import RetrievalEvaluation, evaluate_retrieval
from fe_fusion_vpr_ros.pipeline import build_extractor
from fe_fusion_vpr_ros.recordings import GeoReference, RecordingError, describe_recording
from fe_fusion_vpr_ros.tools.recording_args import (
    add_network_options,
    add_recording_options,
    pipeline_config,
    recording_options,
)

__all__ = ['main']


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr evaluate', description=__doc__.split('\n\n')[0])
    parser.add_argument('queries', nargs='+', type=Path, help='query traverse bags')
    parser.add_argument('--map', type=Path, required=True, help='place database (from build-map)')
    parser.add_argument('--out', type=Path, required=True, help='results directory')
    parser.add_argument('--radius-m', type=float, default=75.0, help='a match is correct within this distance')
    parser.add_argument('--k', default='1,5,10,20', help='the N of Recall@N, comma separated')
    add_recording_options(parser)
    add_network_options(parser)
    return parser


def _ns(text: str) -> tuple[int, ...]:
    try:
        ns = tuple(sorted({int(part) for part in text.split(',') if part.strip()}))
    except ValueError as err:
        raise ConfigError(f'--k {text!r}: expected comma-separated positive integers') from err
    if not ns or ns[0] < 1:
        raise ConfigError(f'--k {text!r}: expected comma-separated positive integers')
    return ns


def _save_figure(figure: object, path: Path) -> None:
    import matplotlib.pyplot as plt

    temporary = path.with_name(f'.{path.name}.tmp.png')
    figure.savefig(temporary, dpi=120)
    plt.close(figure)
    temporary.replace(path)


def _plots(out: Path, scores: dict[str, RetrievalEvaluation], radius: float) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 4.5))
    for name, score in scores.items():
        axes.plot(score.curve.recall, score.curve.precision, label=f'{name} (F1-max {score.curve.f1_max:.2f})')
    axes.set(xlabel='recall', ylabel='precision', xlim=(0, 1), ylim=(0, 1.02), title=f'correct within {radius:g} m')
    axes.legend(loc='lower left')
    _save_figure(figure, out / 'pr_curve.png')
    figure, axes = plt.subplots(figsize=(6, 4.5))
    for name, score in scores.items():
        axes.plot(list(score.recall), list(score.recall.values()), marker='o', label=name)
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
    ns = _ns(args.k)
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
    scores: dict[str, RetrievalEvaluation] = {}
    for bag in args.queries:
        recording = describe_recording(bag, extractor, config, recording_options(args), reference,
                                       batch_size=args.batch_size, progress=True)
        geodetic_query = reference.frame is not None and not database.reference_frame.get('enu_origin')
        if geodetic_query and database.reference_frame.get('frame_id') not in (None, 'enu'):
            msg = (f'query {bag} has GPS positions but map {args.map} is in the metric frame '
                   f'{database.reference_frame.get("frame_id")!r}: the two cannot be compared')
            raise RecordingError(msg)
        scores[bag.name] = evaluate_retrieval(database, recording.described.descriptors,
                                              recording.described.positions, radius_m=args.radius_m, ns=ns)
    args.out.mkdir(parents=True, exist_ok=True)
    report = {'map': str(args.map), 'map_places': len(database), 'radius_m': args.radius_m,
              'network': extractor.fingerprint, 'results': {name: s.summary() for name, s in scores.items()},
              'seconds': round(time.monotonic() - started, 1)}
    atomic_write_text(args.out / 'results.json', json.dumps(report, indent=2) + '\n')
    header = '| query | queries | ' + ' | '.join(f'R@{n}' for n in ns) + ' | F1-max |'
    rows = [f'| {name} | {s.queries} | ' + ' | '.join(f'{s.recall[n]:.3f}' for n in ns) + f' | {s.curve.f1_max:.3f} |'
            for name, s in scores.items()]
    table = '\n'.join([header, '|' + ' --- |' * (len(ns) + 3), *rows])
    atomic_write_text(args.out / 'results.md', f'Map {args.map} ({len(database)} places), correct within '
                      f'{args.radius_m:g} m\n\n{table}\n')
    _plots(args.out, scores, args.radius_m)
    print(table)
    print(f'results in {args.out} ({np.round(time.monotonic() - started, 1)} s)')
    return 0
