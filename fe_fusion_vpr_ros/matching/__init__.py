"""Matching beside the network: the SAD pixel baseline and sequence matching for any descriptor.

:mod:`.sad` turns frames into patch-normalised thumbnails and compares them (the classic
robotics VPR yardstick); :mod:`.sequence` scores straight lines through a difference matrix
(SeqSLAM), for SAD and for network descriptors alike, offline over whole matrices and
live one keyframe at a time (:mod:`.live`).
"""

from __future__ import annotations

from fe_fusion_vpr_ros.matching.live import LiveSequenceMatcher, SequenceCandidates
from fe_fusion_vpr_ros.matching.sad import (
    SAD_PATCH,
    SAD_SIZE,
    THUMBNAIL_DIM,
    sad_differences,
    sad_thumbnail,
    sad_thumbnails,
)
from fe_fusion_vpr_ros.matching.sequence import (
    SequenceMatches,
    SequenceSettings,
    best_lines,
    match_sequences,
    rank_places,
    starts_traverse,
    traverse_labels,
)

__all__ = ['LiveSequenceMatcher', 'SAD_PATCH', 'SAD_SIZE', 'SequenceCandidates', 'SequenceMatches', 'SequenceSettings',
           'THUMBNAIL_DIM', 'best_lines', 'match_sequences', 'rank_places', 'sad_differences', 'sad_thumbnail',
           'sad_thumbnails', 'starts_traverse', 'traverse_labels']
