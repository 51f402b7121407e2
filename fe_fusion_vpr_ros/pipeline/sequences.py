"""Sequence matching of the live keyframes against the pipeline's map (``sequence_length`` > 1).

:class:`MapSequences` holds what :class:`~fe_fusion_vpr_ros.matching.LiveSequenceMatcher`
needs of the map beside its index: each place's traverse (consecutive places with one
``Place.source_bag`` / ``sequence``, cut where stamps step back or leave a gap longer than
``SequenceSettings.max_gap_s``; a slam session's places carry the session's name, so a
line never runs from a saved session into this one) and the sum of the descriptors (a
line's term outside its traverse counts as the query's mean difference to the map). Both
grow with the slam map, one place at a time. Line ends may only be places the temporal
exclusion allows, as for the single-frame search.
"""

from __future__ import annotations

import numpy as np

from fe_fusion_vpr_ros.database import Place, PlaceDatabase, TemporalExclusion
from fe_fusion_vpr_ros.database.exclusion import eligible_mask
from fe_fusion_vpr_ros.matching import (
    LiveSequenceMatcher,
    SequenceCandidates,
    SequenceSettings,
    starts_traverse,
    traverse_labels,
)
from fe_fusion_vpr_ros.pipeline.errors import PipelineError

__all__ = ['MapSequences']

_SUM_CHUNK = 4096  # places read back at a time to sum the descriptors at start-up


class MapSequences:
    """The live keyframes' sequences against one map; see the module docstring."""

    def __init__(self, database: PlaceDatabase, settings: SequenceSettings) -> None:
        reason = self.unavailable(database)
        if reason:
            raise PipelineError(f'sequence_length {settings.length}: {reason}')
        self.database = database
        self.matcher = LiveSequenceMatcher(settings)
        count = len(database)
        places = database.places(np.arange(count)) if count else []
        self._keys = [(place.source_bag, place.sequence) for place in places]
        self._stamps = [place.stamp_ns for place in places]
        self._labels = traverse_labels(self._keys, self._stamps, settings.max_gap_ns)  # grown by doubling
        self._count = count
        self._sum = np.zeros(database.dimension, dtype=np.float64)
        for start in range(0, count, _SUM_CHUNK):
            chunk = np.arange(start, min(count, start + _SUM_CHUNK))
            self._sum += database.descriptors(chunk).sum(axis=0, dtype=np.float64)

    @staticmethod
    def unavailable(database: PlaceDatabase) -> str:
        """Why sequences cannot be matched against ``database`` ('' when they can)."""
        spec = database.index_spec
        if spec.keeps_vectors:
            return ''
        return (f'the map\'s {spec.factory_string} index keeps no full descriptors, which sequence matching reads; '
                'build it with --index exact or hnsw (without pca_dim)')

    def retune(self, settings: SequenceSettings) -> None:
        """New slopes (the keyframe rule changed); the length, the gap and the recent keyframes stay."""
        if (settings.length, settings.max_gap_s) != (self.matcher.settings.length, self.matcher.settings.max_gap_s):
            msg = 'retune changes only the slopes: sequence length and gap are fixed for the pipeline\'s life'
            raise PipelineError(msg)
        self.matcher.settings = settings

    def rank(self, descriptor: np.ndarray, band_ids: np.ndarray, stamp_ns: int, exclusion: TemporalExclusion,
             k: int) -> SequenceCandidates:
        """The ``k`` best sequence matches of this keyframe (``band_ids``: its single-frame top matches)."""
        count = self._count
        eligible = eligible_mask(self.database.stamps_ns[:count], exclusion, stamp_ns)
        mean = (self._sum / count).astype(np.float32) if count else self._sum.astype(np.float32)
        return self.matcher.match(descriptor, band_ids, vectors=self.database.descriptors,
                                  map_traverses=self._labels[:count], mean_descriptor=mean, k=k,
                                  eligible=eligible, stamp_ns=stamp_ns)

    def added(self, descriptor: np.ndarray, place: Place) -> None:
        """A place the slam map just took (after this keyframe's query)."""
        key = (place.source_bag, place.sequence)
        count = self._count
        if count == len(self._labels):
            self._labels = np.concatenate([self._labels, np.zeros(max(count, 16), dtype=np.int64)])
        new = count and (key != self._keys[-1] or starts_traverse(self._stamps[-1], place.stamp_ns,
                                                                 self.matcher.settings.max_gap_ns))
        self._labels[count] = self._labels[count - 1] + bool(new) if count else 0
        self._count = count + 1
        self._keys.append(key)
        self._stamps.append(place.stamp_ns)
        self._sum += np.asarray(descriptor, dtype=np.float64).reshape(-1)
