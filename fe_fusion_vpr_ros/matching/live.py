"""Sequence matching one keyframe at a time, for the live pipeline.

Offline, every query's differences to every place are at hand
(:func:`~fe_fusion_vpr_ros.matching.sequence.match_sequences`). Live, a keyframe has its
descriptor and its single-frame top-k from the map's index; a full difference row per
keyframe would cost a pass over the whole map. :class:`LiveSequenceMatcher` keeps the last
``length - 1`` keyframes (descriptor and top-k) and scores only the lines that can matter:
those ending at the current top-k, or at a place that a recent keyframe's top-k reaches
when carried forward along a slope (a band along earlier matches, so a keyframe whose own
top-k missed the true place still finds it). The lines are scored exactly as offline
(:func:`~fe_fusion_vpr_ros.matching.sequence.best_lines`): with every place among the
candidates, the live answer equals the offline one. The work per keyframe is one read of
the places those lines touch and one small matrix product, whatever the map's size.

A keyframe stamped before the previous one, or more than ``settings.max_gap_s`` after it,
starts a new sequence: the earlier keyframes are forgotten, as offline at a traverse's start.

A term outside the candidate's traverse counts as the query's mean difference to the map,
``1 - q . mean(map descriptors)`` for L2-normalised descriptors: the same value offline.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.matching.sequence import SequenceSettings, best_lines, starts_traverse

__all__ = ['LiveSequenceMatcher', 'SequenceCandidates']


@dataclass(frozen=True)
class SequenceCandidates:
    """One keyframe's sequence-matched places, best first."""

    ids: np.ndarray  # (k,) int64 place ids (the line's end: the place matching this keyframe)
    differences: np.ndarray  # (k,) the line's mean difference (1 - mean cosine along it)
    frame_differences: np.ndarray  # (k,) this keyframe's own single-frame difference to each place
    slopes: np.ndarray  # (k,) places per keyframe of each line; negative = the map driven backwards
    length: int  # keyframes on the lines: ``settings.length`` once that many were seen
    scored_places: int  # candidate line ends scored (the cost driver)


class LiveSequenceMatcher:
    """The last keyframes of one session, matched as sequences against a map of L2-normalised descriptors."""

    def __init__(self, settings: SequenceSettings) -> None:
        self.settings = settings
        self._history: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=max(settings.length - 1, 0))
        self._last_stamp_ns: int | None = None

    def reset(self) -> None:
        """Forget the earlier keyframes (a new session, or a replaced map)."""
        self._history.clear()
        self._last_stamp_ns = None

    @property
    def history_length(self) -> int:
        """Earlier keyframes held: the next keyframe's lines span this many plus itself."""
        return len(self._history)

    def match(self, descriptor: np.ndarray, top_ids: np.ndarray, *, vectors: Callable[[np.ndarray], np.ndarray],
              map_traverses: np.ndarray, mean_descriptor: np.ndarray, k: int,
              eligible: np.ndarray | None = None, stamp_ns: int | None = None) -> SequenceCandidates:
        """Score this keyframe's lines, then remember it for the next keyframes.

        ``top_ids``: its single-frame top-k (eligible places only); ``vectors(ids)`` reads
        map descriptors; ``map_traverses`` labels every place's traverse; ``eligible``
        (a mask over the places, e.g. the temporal exclusion) limits which places may be a
        line's end, i.e. be returned; ``stamp_ns``, the keyframe's stamp, ends the sequence
        at a gap (without it every keyframe continues the one before).
        """
        if stamp_ns is not None:
            if self._last_stamp_ns is not None and starts_traverse(self._last_stamp_ns, stamp_ns,
                                                                   self.settings.max_gap_ns):
                self._history.clear()
            self._last_stamp_ns = stamp_ns
        query = np.asarray(descriptor, dtype=np.float32).reshape(-1)
        places = len(map_traverses)
        history = [(query, np.asarray(top_ids, dtype=np.int64).reshape(-1)), *reversed(self._history)]
        self._history.append(history[0])
        length = len(history)
        if places == 0:
            empty = np.empty(0)
            return SequenceCandidates(empty.astype(np.int64), empty, empty, empty, length, 0)
        slopes = self.settings.slopes
        ends = _line_ends(history, slopes, places, eligible)
        descriptors = np.stack([item[0] for item in history])  # (length, d), newest first
        steps = np.arange(length)
        touched = np.rint(ends[None, None, :] - slopes[:, None, None] * steps[None, :, None]).astype(np.int64)
        touched = np.unique(touched[(touched >= 0) & (touched < places)])
        read = np.asarray(vectors(touched), dtype=np.float32)
        if read.shape != (len(touched), len(query)):
            msg = f'vectors: expected ({len(touched)}, {len(query)}) descriptors, got {read.shape}'
            raise FeFusionVprError(msg)
        differences = 1.0 - descriptors @ read.T  # (length, touched)
        fill = 1.0 - descriptors @ np.asarray(mean_descriptor, dtype=np.float32)

        def lookup(step: np.ndarray, ids: np.ndarray) -> np.ndarray:
            return differences[step, np.searchsorted(touched, ids)]

        scores, best_slopes = best_lines(lookup, fill, ends, length, slopes, np.asarray(map_traverses))
        order = np.argsort(scores, kind='stable')[:k]
        chosen = ends[order]
        return SequenceCandidates(ids=chosen, differences=scores[order],
                                  frame_differences=differences[0, np.searchsorted(touched, chosen)],
                                  slopes=best_slopes[order], length=length, scored_places=len(ends))


def _line_ends(history: list[tuple[np.ndarray, np.ndarray]], slopes: np.ndarray, places: int,
               eligible: np.ndarray | None) -> np.ndarray:
    """Candidate line ends: the current top-k, and each earlier top-k carried forward along every slope."""
    ends = [history[0][1]]
    for step, (_, earlier) in enumerate(history[1:], start=1):
        ends.append(np.rint(earlier[None, :] + slopes[:, None] * step).astype(np.int64).reshape(-1))
    candidates = np.unique(np.concatenate(ends))
    candidates = candidates[(candidates >= 0) & (candidates < places)]
    if eligible is not None:
        candidates = candidates[np.asarray(eligible, dtype=bool)[candidates]]
    return candidates
