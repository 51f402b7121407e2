"""Sequence matching for any descriptor: SeqSLAM's straight lines through a difference matrix.

A single frame at night or at dusk is often closer to a wrong place than to the right one;
a short run of frames rarely is. For a query ``i`` and a candidate place ``j`` the sequence
difference is the mean of the single-frame differences along a straight line through the
last ``length`` queries that ends at ``(i, j)``: query ``i - t`` is compared with place
``round(j - v * t)``, for slopes ``v`` of ``min_slope`` to ``max_slope`` places per query
(negative slopes too when ``reverse``: the robot drives the map's route backwards). The
best (lowest) slope wins. Slopes follow the keyframe rule: with keyframes by travelled
distance a map and a query advance by about one place per keyframe whatever the speed (and
a stop adds no keyframes), so 0.8-1.25 covers spacing jitter; with keyframes by time the
slope is the ratio of the two speeds and the range must cover it.

Lines live inside one traverse of the map: places are ordered by id, and a map built from
several traverses (bags, sessions) is cut where ``Place.source_bag`` / ``sequence`` change,
and where consecutive stamps step back or lie more than ``max_gap_s`` apart (the stream
stopped, a bag was played again: what follows need not continue what went before). The
query keyframes are cut the same way.
A term of a line that would leave the candidate's traverse counts as the query's mean
difference to the map (it carries no evidence either way). The first queries of a traverse
have fewer predecessors: their lines are as long as the history, and the length used is
reported per query.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass

import numpy as np

from fe_fusion_vpr_ros.errors import ConfigError, FeFusionVprError
from fe_fusion_vpr_ros.settings import check_ranges, setting

__all__ = ['SequenceMatches', 'SequenceSettings', 'best_lines', 'match_sequences', 'rank_places', 'starts_traverse',
           'traverse_labels']

#: lookup(steps_back, place_ids) -> single-frame differences of query ``i - steps_back`` to those places.
DifferenceLookup = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class SequenceSettings:
    """How long the lines are and which slopes they may have."""

    length: int = setting(10, 'queries per sequence (1 = single-frame matching)', bounds=(1, 1000))
    min_slope: float = setting(0.8, 'smallest slope, in map places per query keyframe', bounds=(0.01, 100.0))
    max_slope: float = setting(1.25, 'largest slope, in map places per query keyframe', bounds=(0.01, 100.0))
    reverse: bool = setting(True, 'also match the map route driven backwards (negative slopes)')
    max_gap_s: float = setting(
        10.0, 'consecutive keyframes or places further apart in time (or stepping back) start a new traverse',
        bounds=(1e-3, 1e9))

    def __post_init__(self) -> None:
        if isinstance(self.length, bool) or not isinstance(self.length, int):
            raise ConfigError(f'sequence length must be a whole number of keyframes, got {self.length!r}')
        check_ranges(self, ConfigError)
        if self.min_slope > self.max_slope:
            msg = f'min_slope ({self.min_slope:g}) must not exceed max_slope ({self.max_slope:g})'
            raise ConfigError(msg)

    @property
    def max_gap_ns(self) -> int:
        """``max_gap_s`` in nanoseconds, the unit of every stamp."""
        return round(self.max_gap_s * 1e9)

    @functools.cached_property  # read per keyframe; the settings never change
    def slopes(self) -> np.ndarray:
        """The slopes tried: spaced so neighbouring lines part by at most one place at the far end."""
        count = max(1, math.ceil((self.max_slope - self.min_slope) * max(self.length - 1, 0)) + 1)
        forward = np.unique(np.linspace(self.min_slope, self.max_slope, count))
        return np.concatenate([forward, -forward[::-1]]) if self.reverse else forward


@dataclass(frozen=True)
class SequenceMatches:
    """Sequence differences of every query to every place (lower = more alike)."""

    differences: np.ndarray  # (Q, N) float32: the best line's mean difference
    slopes: np.ndarray  # (Q, N) float32: that line's slope
    lengths: np.ndarray  # (Q,) int: queries on each line (shorter at a traverse's start)

    def ranked(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` best place ids per query and their sequence differences, best first."""
        return rank_places(self.differences, k)


def rank_places(differences: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` least different place ids per query row (ties by id) and their differences, best first."""
    matrix = np.asarray(differences)
    k = min(k, matrix.shape[1])
    order = np.argsort(matrix, axis=1, kind='stable')[:, :k]
    return order, np.take_along_axis(matrix, order, axis=1)


def traverse_labels(sources: Sequence[Hashable], stamps_ns: Sequence[int] | np.ndarray | None = None,
                    max_gap_ns: int | None = None) -> np.ndarray:
    """One integer per item, new at each change of ``sources`` (consecutive runs are traverses).

    With ``stamps_ns`` and ``max_gap_ns`` a traverse also ends where the next stamp steps
    back or lies more than ``max_gap_ns`` later (:func:`starts_traverse`).
    """
    labels = np.zeros(len(sources), dtype=np.int64)
    split = stamps_ns is not None and max_gap_ns is not None
    if split and len(stamps_ns) != len(sources):
        msg = f'traverse_labels: {len(stamps_ns)} stamps for {len(sources)} items'
        raise FeFusionVprError(msg)
    for index in range(1, len(sources)):
        new = sources[index] != sources[index - 1] or (
            split and starts_traverse(int(stamps_ns[index - 1]), int(stamps_ns[index]), max_gap_ns))
        labels[index] = labels[index - 1] + new
    return labels


def starts_traverse(previous_ns: int, stamp_ns: int, max_gap_ns: int) -> bool:
    """Whether a keyframe or place stamped ``stamp_ns`` cannot continue the one before it."""
    return stamp_ns < previous_ns or stamp_ns - previous_ns > max_gap_ns


def best_lines(lookup: DifferenceLookup, fill: np.ndarray, ends: np.ndarray, length: int, slopes: np.ndarray,
               map_traverses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The best line's mean difference and slope for each candidate end place of one query.

    ``lookup`` gives the single-frame differences of the query ``t`` steps back to given
    places; ``fill[t]`` is that query's mean difference to the map, used for a term outside
    the end place's traverse. The offline matcher and the live one (which looks up only
    the places its candidate lines touch) both score through here.
    """
    ends = np.asarray(ends, dtype=np.int64)
    places = len(map_traverses)
    steps = np.arange(length)
    best = np.full(len(ends), np.inf, dtype=np.float64)
    best_slope = np.zeros(len(ends), dtype=np.float64)
    for slope in slopes:
        positions = np.rint(ends[None, :] - slope * steps[:, None]).astype(np.int64)  # (length, ends)
        inside = (positions >= 0) & (positions < places)
        end_traverse = np.broadcast_to(map_traverses[ends], positions.shape)
        inside[inside] = map_traverses[positions[inside]] == end_traverse[inside]
        values = np.broadcast_to(np.asarray(fill, dtype=np.float64)[:length, None], positions.shape).copy()
        step_of = np.broadcast_to(steps[:, None], positions.shape)
        values[inside] = lookup(step_of[inside], positions[inside])
        score = values.mean(axis=0)
        better = score < best
        best[better] = score[better]
        best_slope[better] = slope
    return best, best_slope


def match_sequences(differences: np.ndarray, settings: SequenceSettings, *,
                    map_traverses: np.ndarray | None = None,
                    query_traverses: np.ndarray | None = None) -> SequenceMatches:
    """Sequence differences of a (queries, places) single-frame difference matrix, queries in travel order.

    ``map_traverses`` / ``query_traverses`` label each place / query with its traverse
    (:func:`traverse_labels`); by default each side is one traverse. A query's line never
    reaches back past the first query of its own traverse.
    """
    matrix = np.asarray(differences, dtype=np.float32)
    if matrix.ndim != 2 or not np.isfinite(matrix).all():
        msg = f'differences must be a finite (queries, places) matrix, got shape {matrix.shape}'
        raise FeFusionVprError(msg)
    queries, places = matrix.shape
    map_labels = np.zeros(places, dtype=np.int64) if map_traverses is None else np.asarray(map_traverses)
    query_labels = np.zeros(queries, dtype=np.int64) if query_traverses is None else np.asarray(query_traverses)
    if map_labels.shape != (places,) or query_labels.shape != (queries,):
        msg = (f'need one traverse label per place ({places}) and per query ({queries}), got '
               f'{map_labels.shape} and {query_labels.shape}')
        raise FeFusionVprError(msg)
    result = np.zeros((queries, places), dtype=np.float32)
    slopes = np.zeros((queries, places), dtype=np.float32)
    lengths = np.zeros(queries, dtype=np.int64)
    if places == 0:
        return SequenceMatches(result, slopes, lengths)
    mean_difference = matrix.mean(axis=1)
    all_places = np.arange(places)
    traverse_start = 0
    for query in range(queries):
        if query and query_labels[query] != query_labels[query - 1]:
            traverse_start = query
        length = min(settings.length, query - traverse_start + 1)
        rows = query - np.arange(length)
        lengths[query] = length
        result[query], slopes[query] = best_lines(
            lambda steps, ids, rows=rows: matrix[rows[steps], ids], mean_difference[rows], all_places, length,
            settings.slopes, map_labels)
    return SequenceMatches(result, slopes, lengths)
