"""Several areas in one training set: one database, and no place of one area near another's.

``fe-fusion-vpr train --train A_DB A_QUERY... --train B_DB B_QUERY...`` trains on recordings
of several areas (towns, campuses, simulated worlds): more places and scenes than one area
holds, which is what teaches a network places it was not trained on
(``bench/results/bench_multiworld.md``). An area's positions may be in a frame of its own
(a local odometry map; the simulator's worlds all start at the same origin), so two areas'
coordinates say nothing about where they are relative to each other. The trainer mines
against one database traverse; :func:`join_areas` therefore makes the areas' database
traverses one (:data:`DATABASE_TRAVERSE`), names each query traverse after its area, and
moves every area along x so that it begins :data:`AREA_GAP_M` beyond the farthest place of
the one before: no sample of one area is then a positive or a near negative of another's,
only a far negative, which is what another area's places are.

When the areas do share a frame (geo-referenced recordings in the run's ENU frame), two
areas that come within ``overlap_radius_m`` of each other probably record one place: that is
warned about (:class:`AreasOverlapWarning`), since moving them apart makes those places
negatives of each other; recordings of one area belong in one ``--train``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from fe_fusion_vpr_ros.evaluation.metrics import positives_within
from fe_fusion_vpr_ros.training.cache import Samples
from fe_fusion_vpr_ros.training.errors import TrainingError

__all__ = ['AREA_GAP_M', 'DATABASE_TRAVERSE', 'AreasOverlapWarning', 'join_areas']

#: Metres between one area's farthest place and the next area's nearest: beyond any radius.
AREA_GAP_M = 10_000.0
#: The one database traverse of joined areas (first, so the trainer takes it as the database).
DATABASE_TRAVERSE = '00-database'


class AreasOverlapWarning(UserWarning):
    """Two areas given as separate ``--train`` sets come close in a shared frame."""


def _known(samples: Samples) -> np.ndarray:
    return samples.positions[np.isfinite(samples.positions).all(axis=1)]


def _warn_overlaps(areas: Sequence[Samples], radius_m: float) -> None:
    for first in range(len(areas)):
        for second in range(first + 1, len(areas)):
            a, b = _known(areas[first]), _known(areas[second])
            if len(a) and len(b) and any(len(hits) for hits in positives_within(a, b, radius_m)):
                warnings.warn(f'training areas {first + 1} and {second + 1} come within {radius_m:g} m of each '
                              'other in the shared frame: they are kept apart as different places, so what they '
                              'share becomes negatives; give recordings of one area in one --train',
                              AreasOverlapWarning, stacklevel=3)


def join_areas(areas: Sequence[Samples], *, shared_frame: bool = False, overlap_radius_m: float = 25.0) -> Samples:
    """One training set of ``areas`` (each: its database traverse first, then its queries).

    One area is returned as it is. Positions stay NaN where unknown; an area without a
    single known position cannot be placed and is refused. Joined samples are held in
    memory (the caches stay on disk for the next run).
    """
    if not areas:
        raise TrainingError('join_areas: no areas given')
    if len(areas) == 1:
        return areas[0]
    if shared_frame:
        _warn_overlaps(areas, overlap_radius_m)
    frames, events, stamps, positions, traverses = [], [], [], [], []
    start_x = 0.0
    for number, samples in enumerate(areas, start=1):
        known = _known(samples)
        if not len(known):
            msg = f'training area {number}: no sample has a position, so it cannot be kept apart from the others'
            raise TrainingError(msg)
        moved = samples.positions.copy()
        moved[:, 0] += start_x - known[:, 0].min()
        start_x = float(np.nanmax(moved[:, 0])) + AREA_GAP_M
        database = samples.traverse_names()[0]
        traverses.append(np.where(samples.traverses == database, DATABASE_TRAVERSE,
                                  np.char.add(f'area{number}:', samples.traverses.astype(str))))
        frames.append(np.asarray(samples.frames, dtype=np.float32))
        events.append(np.asarray(samples.events, dtype=np.float32))
        stamps.append(samples.stamps_ns)
        positions.append(moved)
    return Samples.from_arrays(np.concatenate(frames), np.concatenate(events), np.concatenate(stamps),
                               np.concatenate(positions), np.concatenate(traverses))
