"""Geometric verification of a retrieved place: matching, RANSAC, inliers, relative pose.

:func:`verify` matches the query's ORB descriptors with the place's in one modality:
intensity with intensity where both have intensity features, else events with events
(both share the sensor's pixel grid and calibration). Measured on the synthetic world,
pooling the event matches into an intensity match added more chance inliers on wrong
places than real ones, at four times the cost, so modalities are not mixed. A match is
kept when it passes Lowe's ratio test (Hamming distance < ``ratio`` x the second best)
and is the closest one to its place keypoint (one-to-one), and a two-view model is fitted
by RANSAC (OpenCV's USAC, iterations bounded by what finding ``min_inliers`` inliers among
the matches needs, see :func:`_iterations`):

- with :class:`CameraIntrinsics`: the essential matrix (``cv2.findEssentialMat`` with
  MAGSAC++, ``ransac_threshold_px`` in pixels; inliers: Sampson distance within it) and
  ``cv2.recoverPose`` for the relative pose; ``method='essential'``. Five-point samples
  cannot find a true place whose matches are mostly outliers in the iterations a keyframe
  can afford (60 true among 460: one clean sample in 26 000), so when MAGSAC++ leaves most
  matches outliers, two-point samples of a planar motion (a ground vehicle's turn and
  drive) pick the matches near one, and MAGSAC++ refits the general model on those; the
  model with more inliers wins (:func:`_fit_essential`). The essential pose is kept
  whenever it is supported: the parallax left after the least-squares pure rotation of the
  inliers' bearings exceeds half the threshold (median), at least a fifth of the inliers
  are off that rotation by more than the noise and most of those triangulate in front of
  both cameras (cheirality), and its rotation is within 2 degrees plus three times the
  parallax angle of the pure rotation (the pure rotation absorbs the translation's mean
  parallax, so it is the biased one: up to 2.5 times the residual parallax on the
  synthetic grid; beyond that the essential decomposition is off, e.g. inliers sliding
  along epipolar lines). Otherwise the translation is not observable and the place is
  verified with the pure rotation and no translation: ``method='rotation'`` (also when no
  essential matrix exists but half the matches fit a pure rotation). Measured:
  bench/results/bench_relative_pose.md (synthetic two-camera grid, ground truth known)
  and bench/results/bench_verification.md (simulated revisits);
- without: the fundamental matrix (``cv2.findFundamentalMat``), or, when that fails
  (fewer than 8 matches or a degenerate set), a homography (``cv2.findHomography``);
  ``method='fundamental'``/``'homography'``: an inlier count but no pose (rotation and
  translation cannot be recovered without the calibration).

A place is ``verified`` when the inliers reach ``min_inliers``; the pose is given only
then. Failures to verify are results (``verified=False`` with a ``reason``), not errors;
invalid arguments raise :class:`VerificationError`.

Pose convention: both cameras use the OpenCV optical frame (x right, y down, z
forward). ``rotation`` (x, y, z, w) is R_qp, the orientation of the *place* camera in the
*query* camera frame (a vector in place-camera coordinates maps to query-camera
coordinates as v_q = R_qp v_p), and ``translation`` is the unit direction from the query
camera's centre to the place camera's centre, in the query camera frame (monocular: the
scale is unknown). So the place camera's pose in the query camera frame is
(R_qp, s * translation) for an unknown s > 0. For a ground vehicle,
:attr:`Verification.yaw_rad` is the heading change from query to place (about the
camera's up axis; counter-clockwise seen from above, i.e. the place camera turned left,
is positive).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import faiss
import numpy as np

from fe_fusion_vpr_ros.openmp import calling_thread_only
from fe_fusion_vpr_ros.verification.errors import VerificationError
from fe_fusion_vpr_ros.verification.features import FeatureSet, PlaceFeatures
from fe_fusion_vpr_ros.verification.intrinsics import CameraIntrinsics

__all__ = ['METHODS', 'MIN_INLIERS', 'Verification', 'quaternion_to_rotation', 'relative_yaw', 'rotation_to_quaternion',
           'verify', 'verify_candidates', 'verify_matches']

#: ``essential`` (pose), ``rotation`` (too little parallax for a translation: rotation only),
#: ``fundamental``/``homography`` (no intrinsics: inliers only), ``none`` (no model fitted).
METHODS: tuple[str, ...] = ('essential', 'rotation', 'fundamental', 'homography', 'none')
#: Default inlier threshold. Measured (bench/results/bench_verification.md and ~3500 more
#: pairs of scripted drives): wrong places more than 50 m away reached at most 20-25 inliers
#: (repeated road markings), so 30 leaves a margin; true revisits by day reach 100+.
MIN_INLIERS = 30
_MIN_ESSENTIAL = 5
_MIN_FUNDAMENTAL = 8
_MIN_ITERATIONS, _MAX_ITERATIONS = 50, 1000
_ROTATION_MIN_SHARE = 0.5  # of the matches a pure rotation must fit when there is no essential matrix
# Median parallax (x ransac_threshold_px) below which the translation is not observable: the same
# pose seen twice measured 0.01-0.02 px, a 5 degree turn in place 0.65-0.75 px.
_NO_PARALLAX = 0.5
# The essential pose is kept when at least _INFORMATIVE_SHARE of its inliers are informative (a pure
# rotation leaves them more than _INFORMATIVE thresholds off: they carry the translation) and at least
# _CHEIRALITY_SHARE of those triangulate in front of both cameras. Measured: simulated true revisits
# 1-3 m apart had 39-84% informative inliers, 72-100% of them in front (matches slid along an epipolar
# line by a repeated texture take the rest); the synthetic grid at zero baseline with 0.5 px noise
# about 2%, with an essential matrix fitted to that noise putting half of all points behind a camera.
_INFORMATIVE, _INFORMATIVE_SHARE, _CHEIRALITY_SHARE = 2.0, 0.2, 0.6
_FAR = 1e6  # recoverPose's distance limit, in baselines: far points count for cheirality too
# A pure rotation fitted to a translated view absorbs the inliers' mean parallax, so it is off by a
# few times their median residual parallax (synthetic grid: at most 2.5 times, e.g. 4.9 degrees at
# 2.4 degrees of parallax for a 20 degree turn 1 m sideways and 2 m ahead). An essential rotation
# further than _AGREEMENT_DEG plus _PARALLAX_BIAS times that from it is the one that is off: with
# few inliers (30-60) and small baselines it can be. Measured on the 197 verified simulated revisits
# of bench_verification: factor 3 keeps 144 essential poses, yaw error p90 1.6 degrees, 7 above 3;
# factor 1 (the rule before) 119, p90 1.8, 5 above 3; factor 4 150, p90 1.8, 10 above 3; no check
# at all 167, p90 2.7, 18 above 3.
_AGREEMENT_DEG, _PARALLAX_BIAS = 2.0, 3.0
# Planar-motion seed (see _planar_seed): run when MAGSAC++ left more than this share of the matches
# outliers, at most _PLANAR_MAX_SAMPLES two-point samples (30 inliers among 500 at 0.999 confidence:
# 1915), scored _PLANAR_CHUNK at a time; matches within _SEED_LOOSE thresholds of it are refitted.
_SEED_SKIP_SHARE = 0.5
_PLANAR_MAX_SAMPLES, _PLANAR_CHUNK = 2000, 250
_SEED_LOOSE = 3.0
_REFITS = 3
_SEED = 20


@dataclass(frozen=True)
class Verification:
    """Outcome of verifying one (query, place) pair; see the module docstring for the pose convention."""

    verified: bool
    inliers: int
    matches: int
    method: str
    rotation: tuple[float, float, float, float] | None = None  # x, y, z, w of R_qp
    translation: tuple[float, float, float] | None = None  # unit, place centre in the query frame; None: unobservable
    modality: str = ''  # the feature sets matched: 'intensity' or 'events'
    reason: str = ''  # why it is not verified; empty when verified

    @property
    def yaw_rad(self) -> float:
        """Heading of the place camera minus heading of the query camera (rad, left positive); NaN without pose."""
        return math.nan if self.rotation is None else relative_yaw(self.rotation)


def relative_yaw(rotation: tuple[float, float, float, float]) -> float:
    """Heading change (rad, left positive) of a relative rotation R_qp (x, y, z, w) in optical frames."""
    matrix = quaternion_to_rotation(rotation)
    # The place camera's optical axis (third column) seen in the query camera's x-z plane.
    return math.atan2(-matrix[0, 2], matrix[2, 2])


def rotation_to_quaternion(matrix: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation matrix, with w >= 0 (Shepperd's method, stable for all angles)."""
    m = np.asarray(matrix, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    norm = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[3] < 0 else 1.0
    x, y, z, w = (float(sign * v / norm) for v in q)
    return (x, y, z, w)


def quaternion_to_rotation(q: tuple[float, float, float, float]) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (x, y, z, w): the inverse of :func:`rotation_to_quaternion`."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _two_nearest(query: np.ndarray, place: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hamming distances (Q, 2) and rows (Q, 2) of the two nearest ``place`` descriptors of each ``query`` one.

    What OpenCV's knnMatch computes, by FAISS's popcount search on the calling thread: half
    the time of ``cv2.batchDistance`` for 500 x 500 ORB descriptors
    (bench/results/bench_verification.md). A tie between the two nearest fails the ratio
    test, so which of them comes first never changes a match.
    """
    index = faiss.IndexBinaryFlat(place.shape[1] * 8)
    index.add(np.ascontiguousarray(place))
    with calling_thread_only():
        return index.search(np.ascontiguousarray(query), 2)


def _match(query: FeatureSet, place: FeatureSet, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (M, 2) of ratio-test, one-to-one matches: query side, place side."""
    if len(query) < 2 or len(place) < 2:
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
    distances, nearest = _two_nearest(query.descriptors, place.descriptors)
    keep = distances[:, 0] < ratio * distances[:, 1]
    q_index = np.flatnonzero(keep)
    p_index, best = nearest[keep, 0], distances[keep, 0]
    # One-to-one: of the query keypoints matched to one place keypoint keep the closest,
    # so a repeated texture cannot pile many matches onto one place point.
    order = np.lexsort((best, p_index))
    first = np.ones(len(order), dtype=bool)
    first[1:] = p_index[order][1:] != p_index[order][:-1]
    chosen = order[first]
    return query.points[q_index[chosen]], place.points[p_index[chosen]]


def _check_arguments(query: PlaceFeatures, place: PlaceFeatures, intrinsics: CameraIntrinsics | None,
                     min_inliers: int, ratio: float, ransac_threshold_px: float, confidence: float) -> None:
    for name, value in (('query', query), ('place', place)):
        if not isinstance(value, PlaceFeatures):
            msg = f'verify: {name} must be PlaceFeatures (from extract_features), got {type(value).__name__}'
            raise VerificationError(msg)
    if intrinsics is not None:
        if not isinstance(intrinsics, CameraIntrinsics):
            msg = f'verify: intrinsics must be CameraIntrinsics or None, got {type(intrinsics).__name__}'
            raise VerificationError(msg)
        intrinsics.check_image(query.width, query.height)
    if not isinstance(min_inliers, int) or isinstance(min_inliers, bool) or min_inliers < _MIN_ESSENTIAL:
        msg = f'verify: min_inliers must be an integer >= {_MIN_ESSENTIAL} (a two-view model needs that many), ' \
              f'got {min_inliers!r}'
        raise VerificationError(msg)
    if not 0 < ratio <= 1:
        msg = f'verify: ratio must be in (0, 1], got {ratio!r}'
        raise VerificationError(msg)
    if not (ransac_threshold_px > 0 and math.isfinite(ransac_threshold_px)):
        msg = f'verify: ransac_threshold_px must be a positive number, got {ransac_threshold_px!r}'
        raise VerificationError(msg)
    if not 0 < confidence < 1:
        msg = f'verify: confidence must be in (0, 1), got {confidence!r}'
        raise VerificationError(msg)


def verify(query: PlaceFeatures, place: PlaceFeatures, *, intrinsics: CameraIntrinsics | None,
           min_inliers: int = MIN_INLIERS, ratio: float = 0.8, ransac_threshold_px: float = 1.0,
           confidence: float = 0.999) -> Verification:
    """Match ``query`` with ``place`` and fit a two-view model; see the module docstring."""
    _check_arguments(query, place, intrinsics, min_inliers, ratio, ransac_threshold_px, confidence)
    method = 'essential' if intrinsics is not None else 'fundamental'

    def failed(reason: str, matches: int = 0, inliers: int = 0, used: str = 'none',
               modality: str = '') -> Verification:
        return Verification(False, inliers, matches, used, modality=modality, reason=reason)

    if (query.width, query.height) != (place.width, place.height):
        return failed(f'image sizes differ: query {query.width}x{query.height}, place {place.width}x{place.height}')
    if query.empty:
        return failed('query has no features (dark intensity frame and too few events?)')
    if place.empty:
        return failed('place has no features')
    # Intensity with intensity where both have it (measured: fewer chance inliers than pooling
    # events in too, at a quarter of the time), else events with events.
    modality = next((name for name in ('intensity', 'events')
                     if len(getattr(query, name)) and len(getattr(place, name))), '')
    if not modality:
        have_q = 'intensity' if len(query.intensity) else 'events'
        have_p = 'intensity' if len(place.intensity) else 'events'
        return failed(f'no modality in common: query has {have_q} features only, place has {have_p} features only')
    q_points, p_points = _match(getattr(query, modality), getattr(place, modality), ratio)
    matches = len(q_points)
    if intrinsics is not None:
        q_points, p_points = intrinsics.undistort(q_points), intrinsics.undistort(p_points)
    if matches < min_inliers:  # min_inliers >= 5 covers every model's minimal set
        return failed(f'{matches} matches, fewer than min_inliers={min_inliers}', matches, modality=modality)
    if intrinsics is not None:
        return _essential(q_points.astype(np.float64), p_points.astype(np.float64), intrinsics, min_inliers,
                          ransac_threshold_px, confidence, modality)
    return _uncalibrated(q_points, p_points, min_inliers, ransac_threshold_px, confidence, modality, method)


def verify_candidates(query: PlaceFeatures, places: Sequence[PlaceFeatures | None], *,
                      intrinsics: CameraIntrinsics | None, min_inliers: int = MIN_INLIERS,
                      **options: float) -> list[Verification]:
    """:func:`verify` the query against each retrieved place, in order; ``None``: the map stored no features.

    ``options`` are :func:`verify`'s ``ratio``, ``ransac_threshold_px`` and ``confidence``.
    """
    return [verify(query, place, intrinsics=intrinsics, min_inliers=min_inliers, **options)
            if place is not None else
            Verification(False, 0, 0, 'none', reason='the map holds no features for this place')
            for place in places]


def _iterations(matches: int, min_inliers: int, confidence: float, sample: int = _MIN_ESSENTIAL,
                cap: int = _MAX_ITERATIONS) -> int:
    """RANSAC iterations that find a model with min_inliers of matches inliers with this confidence.

    A model with fewer inliers is rejected anyway, so sampling longer only spends time on
    wrong places (measured: a wrong place's median RANSAC time fell from 8 to 0.9 ms, a
    true place's inlier counts stayed the same).
    """
    share = min(min_inliers / matches, 0.999)
    needed = math.log(1 - confidence) / math.log1p(-share ** sample)
    return int(min(max(math.ceil(needed), _MIN_ITERATIONS), cap))


def verify_matches(query_points: np.ndarray, place_points: np.ndarray, *, intrinsics: CameraIntrinsics,
                   min_inliers: int = MIN_INLIERS, ransac_threshold_px: float = 1.0, confidence: float = 0.999,
                   modality: str = '') -> Verification:
    """Fit the essential matrix and the relative pose to matched points; what :func:`verify` does after matching.

    ``query_points`` and ``place_points`` are (M, 2) pixel coordinates of the same scene
    points, already undistorted to ``intrinsics``' ideal pinhole (:meth:`CameraIntrinsics.undistort`).
    Public so that the pose can be checked on synthetic scenes with a known answer, without
    features or matching in the way. See the module docstring for the pose rule and convention.
    """
    if not isinstance(intrinsics, CameraIntrinsics):
        msg = f'verify_matches: intrinsics must be CameraIntrinsics, got {type(intrinsics).__name__}'
        raise VerificationError(msg)
    q64 = np.asarray(query_points, dtype=np.float64).reshape(-1, 2)
    p64 = np.asarray(place_points, dtype=np.float64).reshape(-1, 2)
    if q64.shape != p64.shape:
        msg = f'verify_matches: query_points {q64.shape} and place_points {p64.shape} differ'
        raise VerificationError(msg)
    if len(q64) < min_inliers:
        return Verification(False, 0, len(q64), 'essential', modality=modality,
                            reason=f'{len(q64)} matches, fewer than min_inliers={min_inliers}')
    return _essential(q64, p64, intrinsics, min_inliers, ransac_threshold_px, confidence, modality)


def _normalized(points: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Pixel coordinates (M, 2) on the z = 1 plane of the camera."""
    return np.c_[(points[:, 0] - intrinsics.cx) / intrinsics.fx, (points[:, 1] - intrinsics.cy) / intrinsics.fy]


def _sampson_px(essential: np.ndarray, query: np.ndarray, place: np.ndarray, focal: float) -> np.ndarray:
    """Sampson distance (pixels) of each normalized match (query, place) to place^T E query = 0."""
    q = np.c_[query, np.ones(len(query))]
    p = np.c_[place, np.ones(len(place))]
    line_p, line_q = q @ essential.T, p @ essential  # E q (a line in the place image), E^T p
    residual = np.sum(p * line_p, axis=1)
    scale = line_p[:, 0] ** 2 + line_p[:, 1] ** 2 + line_q[:, 0] ** 2 + line_q[:, 1] ** 2
    return np.sqrt(residual ** 2 / np.maximum(scale, 1e-300)) * focal


def _usac_essential(q64: np.ndarray, p64: np.ndarray, k: np.ndarray, threshold: float, confidence: float,
                    iterations: int) -> np.ndarray | None:
    """MAGSAC++ essential matrix (3x3) of pixel matches, or None (no model, or a degenerate set)."""
    try:
        essential, _ = cv2.findEssentialMat(q64, p64, k, method=cv2.USAC_MAGSAC, prob=confidence,
                                            threshold=threshold, maxIters=iterations)
    except cv2.error:  # degenerate sets (no parallax, all points on a line) trip OpenCV's solver
        return None
    # findEssentialMat may stack several solutions; RANSAC scored the first one.
    return essential[:3] if essential is not None and essential.shape[0] >= 3 else None


def _planar_essentials(query: np.ndarray, place: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Essential matrices (N, 4: tz, tx, a, b) of planar motions through each pair of normalized matches.

    Planar motion (a turn about the optical y axis by theta, a translation (tx, 0, tz)) has
    E = [[0, -tz, 0], [a, 0, b], [0, tx, 0]] with a = tz cos + tx sin, b = tz sin - tx cos,
    so a^2 + b^2 = tx^2 + tz^2: two matches leave a pencil of solutions (the null space of
    a 2x4 linear system) and that quadratic constraint picks up to two (Ortin and Montiel's
    two-point solver).
    """
    u1, v1, u2, v2 = query[pairs, 0], query[pairs, 1], place[pairs, 0], place[pairs, 1]
    rows = np.stack([-u2 * v1, v1, v2 * u1, v2], axis=-1)  # (N, 2, 4): coefficients of (tz, tx, a, b)
    null = np.linalg.svd(rows)[2][:, 2:]  # (N, 2, 4): the pencil's two ends
    e1, e2 = null[:, 0], null[:, 1]
    sign = np.array([-1.0, -1.0, 1.0, 1.0])  # e^T diag(sign) e = a^2 + b^2 - tz^2 - tx^2 = 0
    qa, qb, qc = np.sum(e2 * e2 * sign, 1), 2 * np.sum(e1 * e2 * sign, 1), np.sum(e1 * e1 * sign, 1)
    discriminant = qb * qb - 4 * qa * qc
    ok = (discriminant >= 0) & (np.abs(qa) > 1e-12)
    root, qa = np.sqrt(np.where(ok, discriminant, 0.0)), np.where(ok, qa, 1.0)
    return np.concatenate([(e1 + ((-qb + side * root) / (2 * qa))[:, None] * e2)[ok] for side in (1.0, -1.0)])


def _planar_fits(models: np.ndarray, query: np.ndarray, place: np.ndarray, limit_px: float,
                 focal: float) -> np.ndarray:
    """(N, M) bool: match m is within ``limit_px`` (Sampson distance) of planar model n (:func:`_planar_essentials`).

    Squared and in float32: this is the seed's inner loop, and a threshold needs no root.
    """
    tz, tx, a, b = (models[:, i:i + 1].astype(np.float32) for i in range(4))
    q32, p32 = query.astype(np.float32), place.astype(np.float32)
    u1, v1, u2, v2 = q32[None, :, 0], q32[None, :, 1], p32[None, :, 0], p32[None, :, 1]
    middle = a * u1 + b  # the only non-trivial entry of E q
    residual = -tz * u2 * v1 + v2 * middle + tx * v1
    scale = (tz * v1) ** 2 + middle ** 2 + (a * v2) ** 2 + (tx - tz * u2) ** 2
    return residual * residual <= np.float32((limit_px / focal) ** 2) * scale


def _planar_seed(query: np.ndarray, place: np.ndarray, min_inliers: int, threshold: float, confidence: float,
                 focal: float) -> np.ndarray:
    """Which matches (bool mask) fit the best planar motion within ``_SEED_LOOSE`` thresholds.

    Two-point samples find a ground vehicle's motion among many outliers where five-point
    samples cannot (60 true matches among 460: one in 26 000 five-point samples is clean,
    one in 60 two-point samples), and the loose band keeps a mildly non-planar motion's
    matches for the general fit that follows. Seeded, so a pair always gives the same answer.
    """
    rng = np.random.default_rng(_SEED)
    count = len(query)
    budget = _iterations(count, min_inliers, confidence, sample=2, cap=_PLANAR_MAX_SAMPLES)
    best_mask, best = np.zeros(count, dtype=bool), 0
    done = 0
    while done < budget:
        chunk = min(_PLANAR_CHUNK, budget - done)
        pairs = rng.integers(0, count, (chunk, 2))
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        done += chunk
        models = _planar_essentials(query, place, pairs)
        if not len(models):
            continue
        scores = np.count_nonzero(_planar_fits(models, query, place, threshold, focal), axis=1)
        top = int(np.argmax(scores))
        if scores[top] > best:
            best = int(scores[top])
            best_mask = _planar_fits(models[top:top + 1], query, place, _SEED_LOOSE * threshold, focal)[0]
            # Adaptive stop: enough samples for this share of inliers to have been found.
            budget = min(budget, _iterations(count, best, confidence, sample=2, cap=_PLANAR_MAX_SAMPLES))
    return best_mask


def _fit_essential(q64: np.ndarray, p64: np.ndarray, intrinsics: CameraIntrinsics, min_inliers: int,
                   threshold: float, confidence: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The essential matrix with the most inliers (Sampson distance <= threshold) and its inlier mask.

    MAGSAC++ over all matches, its iterations bounded by what finding ``min_inliers``
    needs (:func:`_iterations`). When that leaves most matches outliers, its model and a
    planar-motion seed (:func:`_planar_seed`) are both starts, refitted by MAGSAC++ on the
    matches near them (:func:`_refits`).
    """
    k, focal = intrinsics.matrix, 0.5 * (intrinsics.fx + intrinsics.fy)
    query, place = _normalized(q64, intrinsics), _normalized(p64, intrinsics)
    essential = _usac_essential(q64, p64, k, threshold, confidence, _iterations(len(q64), min_inliers, confidence))
    models = [] if essential is None else [essential]
    best = 0 if essential is None else int(np.count_nonzero(_sampson_px(essential, query, place, focal) <= threshold))
    if best < _SEED_SKIP_SHARE * len(q64):
        # Mostly outliers: MAGSAC++'s model may hold only part of the true matches, or none.
        if essential is not None:
            models += _refits(_sampson_px(essential, query, place, focal) <= _SEED_LOOSE * threshold, q64, p64, k,
                              query, place, min_inliers, threshold, confidence, focal)
        models += _refits(_planar_seed(query, place, min_inliers, threshold, confidence, focal), q64, p64, k,
                          query, place, min_inliers, threshold, confidence, focal)
    if not models:
        return None
    masks = [_sampson_px(e, query, place, focal) <= threshold for e in models]
    chosen = max(range(len(models)), key=lambda i: int(np.count_nonzero(masks[i])))
    return models[chosen], masks[chosen]


def _refits(near: np.ndarray, q64: np.ndarray, p64: np.ndarray, k: np.ndarray, query: np.ndarray,
            place: np.ndarray, min_inliers: int, threshold: float, confidence: float,
            focal: float) -> list[np.ndarray]:
    """Essential matrices refitted on the matches ``near`` a model, then near each refit, up to _REFITS times.

    A local optimization: a start that holds part of the true matches (a model from a sample
    with noise, or a planar model of a motion with some pitch) gathers more of them with each
    refit on the loose band around it, where the true matches are a large share. A refit
    samples what finding ``min_inliers`` in the band needs, and the loop stops when the
    inliers stop growing (a wrong place's band does not converge: it costs one or two fits).
    """
    refits: list[np.ndarray] = []
    best = 0
    for _ in range(_REFITS):
        count = int(np.count_nonzero(near))
        if count < min_inliers:
            break
        refit = _usac_essential(q64[near], p64[near], k, threshold, confidence,
                                _iterations(count, min_inliers, confidence))
        if refit is None:
            break
        distances = _sampson_px(refit, query, place, focal)
        inliers = int(np.count_nonzero(distances <= threshold))
        if inliers <= best:
            break
        refits.append(refit)
        best, near = inliers, distances <= _SEED_LOOSE * threshold
    return refits


def _essential(q64: np.ndarray, p64: np.ndarray, intrinsics: CameraIntrinsics, min_inliers: int,
               threshold: float, confidence: float, modality: str) -> Verification:
    matches = len(q64)
    k = intrinsics.matrix
    fitted = _fit_essential(q64, p64, intrinsics, min_inliers, threshold, confidence)
    if fitted is None:
        # No essential matrix: the views may differ by a rotation only (a zero baseline).
        found = _pure_rotation(q64, p64, intrinsics, threshold, confidence)
        fitting = int(np.count_nonzero(found[1])) if found is not None else 0
        if found is None or fitting < min_inliers or fitting < _ROTATION_MIN_SHARE * matches:
            return Verification(False, fitting, matches, 'essential', modality=modality,
                                reason='essential matrix: RANSAC found no model, nor a pure rotation of '
                                       f'min_inliers={min_inliers}')
        return _rotation_result(found[0], fitting, matches, modality)
    essential, chosen = fitted
    inliers = int(np.count_nonzero(chosen))
    if inliers < min_inliers:
        return Verification(False, inliers, matches, 'essential', modality=modality,
                            reason=f'{inliers} inliers < min_inliers={min_inliers}')
    query, place = _bearings(q64[chosen], intrinsics), _bearings(p64[chosen], intrinsics)
    r_pure = _kabsch(query, place)
    focal = 0.5 * (intrinsics.fx + intrinsics.fy)
    # What is left of the inliers' motion once the best pure rotation is taken out: the parallax.
    residual_px = _angles(place, query @ r_pure.T) * focal
    parallax_px = float(np.median(residual_px))
    if parallax_px <= _NO_PARALLAX * threshold:
        # A pure rotation explains the inliers to within the noise: the translation is not
        # observable and the essential decomposition is arbitrary (measured: it turned the
        # same pose seen twice into a 162 degree turn); the rotation is exact.
        return _rotation_result(r_pure, inliers, matches, modality)
    mask = chosen.astype(np.uint8).reshape(-1, 1)
    try:
        # A far distance limit: every inlier counts for cheirality, near or far.
        _, rotation, translation, front, _ = cv2.recoverPose(essential, q64, p64, k, distanceThresh=_FAR,
                                                             mask=mask.copy())
    except cv2.error as err:
        return Verification(False, inliers, matches, 'essential', modality=modality,
                            reason=f'recoverPose failed: {str(err).strip().splitlines()[-1]}')
    # Support for the translation: enough inliers with parallax beyond the noise, and those (the
    # only ones whose side of the cameras is decided by the data) mostly in front of both cameras.
    informative = residual_px > _INFORMATIVE * threshold
    voters = int(np.count_nonzero(informative))
    in_front = int(np.count_nonzero(front.ravel()[chosen].astype(bool) & informative))
    if voters < max(_MIN_ESSENTIAL, _INFORMATIVE_SHARE * inliers) or in_front < _CHEIRALITY_SHARE * voters:
        return _rotation_result(r_pure, inliers, matches, modality)
    disagreement = math.degrees(math.acos(min(max((float(np.trace(rotation.T @ r_pure)) - 1) / 2, -1.0), 1.0)))
    if disagreement > _AGREEMENT_DEG + _PARALLAX_BIAS * math.degrees(parallax_px / focal):
        return _rotation_result(r_pure, inliers, matches, modality)
    # recoverPose: X_place = R X_query + t. The place camera in the query frame: R^T, centre -R^T t.
    r_qp = rotation.T
    centre = -r_qp @ translation.reshape(3)
    norm = float(np.linalg.norm(centre))
    if not math.isfinite(norm) or norm == 0:
        return Verification(False, inliers, matches, 'essential', modality=modality,
                            reason='recoverPose gave no translation direction')
    direction = tuple(float(v) for v in centre / norm)
    return Verification(True, inliers, matches, 'essential', rotation=rotation_to_quaternion(r_qp),
                        translation=(direction[0], direction[1], direction[2]), modality=modality)


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (rad) between rows of unit vectors."""
    return np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0))


def _bearings(points: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    rays = np.c_[(points[:, 0] - intrinsics.cx) / intrinsics.fx, (points[:, 1] - intrinsics.cy) / intrinsics.fy,
                 np.ones(len(points))]
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _kabsch(query: np.ndarray, place: np.ndarray) -> np.ndarray:
    """The rotation R minimizing sum |place - R query|^2 over unit bearing pairs."""
    u, _, vt = np.linalg.svd(place.T @ query)
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def _pure_rotation(q_points: np.ndarray, p_points: np.ndarray, intrinsics: CameraIntrinsics, threshold: float,
                   confidence: float) -> tuple[np.ndarray, np.ndarray] | None:
    """R_pq of the best pure rotation (place bearings = R_pq query bearings), and which points it fits.

    A homography found by RANSAC picks the consistent points, a least-squares rotation on
    its inliers (refined once on the points it fits) is the model; a point fits when its
    rotated bearing lands within ``threshold`` pixels.
    """
    try:
        homography, mask = cv2.findHomography(q_points, p_points, cv2.RANSAC, threshold, confidence=confidence)
    except cv2.error:
        return None
    if homography is None or mask is None or np.count_nonzero(mask) < 3:
        return None
    query, place = _bearings(q_points, intrinsics), _bearings(p_points, intrinsics)
    focal = 0.5 * (intrinsics.fx + intrinsics.fy)
    fits = mask.ravel().astype(bool)
    for _ in range(2):
        rotation = _kabsch(query[fits], place[fits])
        error_px = np.arccos(np.clip(np.sum(place * (query @ rotation.T), axis=1), -1.0, 1.0)) * focal
        fits = error_px <= threshold
        if np.count_nonzero(fits) < 3:
            return None
    return rotation, fits


def _rotation_result(r_pq: np.ndarray, inliers: int, matches: int, modality: str) -> Verification:
    return Verification(True, inliers, matches, 'rotation', rotation=rotation_to_quaternion(r_pq.T),
                        modality=modality)


def _uncalibrated(q_points: np.ndarray, p_points: np.ndarray, min_inliers: int, threshold: float,
                  confidence: float, modality: str, method: str) -> Verification:
    matches = len(q_points)
    model, mask = None, None
    if matches >= _MIN_FUNDAMENTAL:
        try:
            model, mask = cv2.findFundamentalMat(q_points, p_points, cv2.USAC_MAGSAC, threshold, confidence,
                                                 _iterations(matches, min_inliers, confidence, _MIN_FUNDAMENTAL))
        except cv2.error:
            model = None
    if model is None or mask is None or model.shape[0] < 3:
        # Too few points for F, or a degenerate set (one plane, pure rotation): a homography fits those.
        method = 'homography'
        try:
            model, mask = cv2.findHomography(q_points, p_points, cv2.RANSAC, threshold, confidence=confidence)
        except cv2.error:
            model = None
    if model is None or mask is None:
        return Verification(False, 0, matches, method, modality=modality, reason=f'{method}: RANSAC found no model')
    inliers = int(np.count_nonzero(mask))
    if inliers < min_inliers:
        return Verification(False, inliers, matches, method, modality=modality,
                            reason=f'{inliers} inliers < min_inliers={min_inliers} ({method}, no intrinsics)')
    return Verification(True, inliers, matches, method, modality=modality)
