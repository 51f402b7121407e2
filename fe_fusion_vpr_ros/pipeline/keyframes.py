"""What flows through the live pipeline: keyframes in, candidates and counters out."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fe_fusion_vpr_ros.events import EventFrame
from msg_adapters import make_candidates

__all__ = ['Candidate', 'IngestionStats', 'Keyframe', 'LoopClosureResult', 'PipelineStats']


@dataclass(frozen=True)
class Keyframe:
    """An image selected for a query, with its event frame and (from odometry) pose."""

    stamp_ns: int
    gray: np.ndarray  # (H, W) float32 in [0, 1], sensor size
    event_frame: EventFrame
    position: tuple[float, float, float] | None = None
    orientation: tuple[float, float, float, float] | None = None  # x, y, z, w


@dataclass(frozen=True)
class Candidate:
    """One matched place, as the map knows it, and what geometric verification found.

    ``similarity`` is the ranking score: the cosine similarity of the descriptors, or with
    sequence matching the mean cosine along the best line of recent keyframes ending here.
    ``rotation`` (x, y, z, w) and ``translation`` (unit vector) follow
    :mod:`fe_fusion_vpr_ros.verification.geometry`: the place camera's orientation and
    centre direction in the query camera's optical frame; None when not recovered (not
    verified, no intrinsics, or no parallax for the translation). ``base_rotation`` and
    ``base_translation`` are the same in the query's robot base frame (the pipeline's
    ``camera_to_base``, :class:`~fe_fusion_vpr_ros.verification.CameraMounting`): the place
    base's orientation, and the camera centre's displacement direction in base axes.
    ``verify_method`` is a name of ``msg_adapters.VERIFY_METHODS``: ``not_run`` (verification
    did not run for this keyframe), ``failed`` (it ran and did not verify, for any reason), or
    the model of a verified candidate (``essential``, ``rotation``: no translation,
    ``fundamental``/``homography``: no pose); ``modality`` the features matched
    (``intensity``, ``events``, '' none) and ``matches`` the ratio-test matches.
    """

    place_id: int
    similarity: float
    stamp_ns: int
    position: tuple[float, float, float] | None
    orientation: tuple[float, float, float, float] | None
    verified: bool = False
    inliers: int = 0
    rotation: tuple[float, float, float, float] | None = None
    translation: tuple[float, float, float] | None = None
    #: The query keyframe's own cosine similarity to the place; None = ``similarity`` (no sequence matching).
    frame_similarity: float | None = None
    #: Keyframes ``similarity`` spans: 1 = single frame; shorter than asked until that many were seen.
    sequence_length: int = 1
    verify_method: str = 'not_run'
    modality: str = ''
    matches: int = 0
    base_rotation: tuple[float, float, float, float] | None = None
    base_translation: tuple[float, float, float] | None = None
    #: Variances on [x, y, z, roll, pitch, yaw] of the base-frame pose (x, y, z: of the unit direction),
    #: :func:`~fe_fusion_vpr_ros.verification.edge_variances`; None without a pose.
    variances: tuple[float, float, float, float, float, float] | None = None
    #: Verified, and the keyframes before matched places beside it (:mod:`~fe_fusion_vpr_ros.pipeline.consistency`).
    consistent: bool = False


@dataclass(frozen=True)
class LoopClosureResult:
    """What one keyframe query found; ``added_place_id`` is its id in a slam map."""

    stamp_ns: int
    candidates: tuple[Candidate, ...]
    added_place_id: int | None
    latency_s: float  # preprocess + network + search + verification + add
    position: tuple[float, float, float] | None = None  # the query keyframe's own (from odometry or GPS)
    verification_ran: bool = False  # False: verify off, or a localize map without features

    def candidate_rows(self) -> np.ndarray:
        """The candidates as ``vpr_node`` publishes them: a ``msg_adapters.CANDIDATE_DTYPE`` array, best first.

        ``run-bag`` writes these very rows (:func:`msg_adapters.candidate_record`), so its
        lines hold what the node's ``~/candidates`` carries, float32 included.
        """
        candidates = self.candidates
        return make_candidates(
            [c.place_id for c in candidates], [c.similarity for c in candidates], [c.stamp_ns for c in candidates],
            [c.position for c in candidates],
            query_place_id=-1 if self.added_place_id is None else self.added_place_id,
            orientations=[c.orientation for c in candidates], verified=[c.verified for c in candidates],
            inliers=[c.inliers for c in candidates], rotations=[c.rotation for c in candidates],
            translations=[c.translation for c in candidates],
            frame_similarities=[c.similarity if c.frame_similarity is None else c.frame_similarity
                                for c in candidates],
            sequence_lengths=[c.sequence_length for c in candidates],
            verify_methods=[c.verify_method for c in candidates], verify_modalities=[c.modality for c in candidates],
            verify_matches=[c.matches for c in candidates],
            base_rotations=[c.base_rotation for c in candidates],
            base_translations=[c.base_translation for c in candidates],
            variances=[c.variances for c in candidates], consistent=[c.consistent for c in candidates])


@dataclass(frozen=True)
class IngestionStats:
    """Input counters (a snapshot): what arrived, what was rejected, what became a keyframe."""

    images: int = 0
    event_messages: int = 0
    events: int = 0
    odometry: int = 0
    camera_infos: int = 0
    rejected_images: int = 0
    rejected_events: int = 0
    rejected_odometry: int = 0
    rejected_camera_info: int = 0
    frames: int = 0
    incomplete_frames: int = 0
    keyframes: int = 0
    keyframes_without_position: int = 0
    resolution_changes: int = 0


@dataclass(frozen=True)
class PipelineStats(IngestionStats):
    """Counters since start (a snapshot): the ingestion's, and what processing did."""

    queries: int = 0
    failed_queries: int = 0
    verified_candidates: int = 0
    unverified_candidates: int = 0  # failed verification (flagged or dropped, see verify_failed)
    failed_feature_extractions: int = 0  # keyframes searched but not verified (no features)
    map_size: int = 0
    index_upgrades: int = 0
    failed_index_upgrades: int = 0
    last_latency_s: float = float('nan')
