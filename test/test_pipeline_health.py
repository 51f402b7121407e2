"""The pipeline's health, start-up notes, pose estimate and positions frame, without ROS.

What ``vpr_node`` publishes on ``/diagnostics`` and logs at start-up is decided here, from
plain numbers; every expected level, text and value below is worked out by hand from the
inputs (see the module docstring of :mod:`fe_fusion_vpr_ros.pipeline.health`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from fe_fusion_vpr_ros.database import IndexSpec, PlaceDatabase
from fe_fusion_vpr_ros.network import build_model, save_checkpoint
from fe_fusion_vpr_ros.pipeline import (
    CallerCounters,
    Candidate,
    Health,
    HealthLevel,
    HealthMonitor,
    LoopClosurePipeline,
    LoopClosureResult,
    LostMessages,
    PipelineConfig,
    PipelineError,
    PipelineStats,
    assess_health,
    startup_notes,
    verification_notes,
)
from fe_fusion_vpr_ros.pipeline.localization import UNKNOWN_VARIANCE
from fe_fusion_vpr_ros.pipeline.map_frames import built_frame, parse_frames, served_frame

TINY_MODEL = {'name': 'tiny', 'input': {'height': 64, 'width': 64}, 'netvlad_clusters': 8, 'fusion_channels': 32}
TINY_DIM = 8 * 32  # netvlad_clusters x fusion_channels: 256-d descriptors, 1 KiB of float32 per place
pytestmark = pytest.mark.usefixtures('torch_threads_restored')  # the pipelines here set torch_threads 1


def _assess(stats: PipelineStats, counters: CallerCounters | None = None, **overrides: object) -> Health:
    arguments = {'stream_counters': {}, 'ages_s': {'images': 0.5, 'events': 0.25},
                 'rates_hz': {'images_hz': 10.0, 'event_messages_hz': 100.04}, 'stale_input_s': 2.0,
                 'map_mode': 'slam', 'untrained': False, 'intrinsics_source': 'none', **overrides}
    return assess_health(stats, arguments.pop('stream_counters'), counters or CallerCounters(), **arguments)


def test_a_healthy_pipeline_is_ok_with_every_value_as_text() -> None:
    stats = PipelineStats(images=10, event_messages=100, map_size=3, queries=7, last_latency_s=0.0123)
    health = _assess(stats, CallerCounters(dropped_keyframes=4, dds_lost={'images': 0, 'events': 0}),
                     stream_counters={'decoder_messages': 100}, context={'image_topic': '/cam'})
    assert health.level is HealthLevel.OK and health.level == 0  # DiagnosticStatus.OK
    assert health.message == '3 places, 7 queries, last 12 ms'
    values = health.values
    assert list(values)[:len(dataclasses.fields(PipelineStats))] == [f.name for f in dataclasses.fields(stats)]
    assert (values['images'], values['map_size'], values['last_latency_s']) == ('10', '3', '0.0123')
    assert (values['decoder_messages'], values['dropped_keyframes'], values['internal_errors']) == ('100', '4', '0')
    assert (values['dds_lost_images'], values['dds_lost_events'], values['worker_restarts']) == ('0', '0', '0')
    assert (values['images_age_s'], values['events_age_s']) == ('0.50', '0.25')
    assert (values['images_hz'], values['event_messages_hz']) == ('10.0', '100.0')
    assert (values['map_mode'], values['untrained_network'], values['verification_intrinsics']) == \
        ('slam', 'False', 'none')
    assert list(values)[-1] == 'image_topic' and values['image_topic'] == '/cam'


def test_every_problem_is_a_warning_listed_in_the_summary() -> None:
    stats = PipelineStats(rejected_images=2, rejected_events=1, rejected_camera_info=1)  # 4 rejected
    counters = CallerCounters(internal_errors=2, dds_lost={'images': 1, 'events': 2})
    health = _assess(stats, counters, ages_s={'images': math.inf, 'events': 3.0}, untrained=True,
                     stream_counters={'decoder_lost_packets': 5, 'frames_reset_images': 0})
    assert health.level is HealthLevel.WARN
    assert health.message == ('0 places, 0 queries, last nan ms; no images for over 2 s; no events for over 2 s; '
                              '4 messages rejected; 3 messages lost in DDS; 5 event packets lost (seq gaps); '
                              'untrained network; 2 internal errors')
    assert (health.values['images_age_s'], health.values['events_age_s']) == ('inf', '3.00')
    assert health.values['untrained_network'] == 'True' and health.values['dds_lost_events'] == '2'
    reset = _assess(stats, CallerCounters(), stream_counters={'frames_reset_images': 3}, ages_s={})
    assert reset.level is HealthLevel.WARN
    assert reset.message == ('0 places, 0 queries, last nan ms; 4 messages rejected; '
                                 '3 images discarded by event-stream restarts')


def test_an_unusable_camera_info_is_a_warning_that_names_the_fallback() -> None:
    problem = 'camera focal lengths must be positive, got fx=0.0, fy=0.0 (an uncalibrated CameraInfo?)'
    health = _assess(PipelineStats(map_size=2), intrinsics_problem=problem)
    assert health.level is HealthLevel.WARN
    assert health.message == (f'2 places, 0 queries, last nan ms; unusable CameraInfo ({problem}): verification '
                              'without intrinsics, no relative pose')
    assert (health.values['verification_intrinsics'], health.values['verification_intrinsics_problem']) == \
        ('none', problem)
    assert _assess(PipelineStats()).values['verification_intrinsics_problem'] == ''


def test_a_restarted_worker_is_an_error_and_comes_first() -> None:
    counters = CallerCounters(worker_restarts=1, worker_restarted=True)
    health = _assess(PipelineStats(map_size=1), counters)
    assert health.level is HealthLevel.ERROR and health.level == 2  # DiagnosticStatus.ERROR
    assert health.message == '1 places, 0 queries, last nan ms; keyframe worker died and was restarted'
    health = _assess(PipelineStats(rejected_odometry=1), counters)
    assert health.level is HealthLevel.ERROR
    assert health.message.endswith('; keyframe worker died and was restarted; 1 messages rejected')
    assert health.values['worker_restarts'] == '1'


def test_the_monitor_keeps_input_ages_and_rates_between_checks() -> None:
    monitor = HealthMonitor(['images', 'events'], stale_input_s=1.0, now=100.0)
    monitor.note_input('images', now=101.0)
    monitor.note_input('odometry', now=101.0)  # not watched: no age, never stale
    assert monitor.ages(now=102.5) == {'images': 1.5, 'events': math.inf}
    # First period: since the monitor was made (2 s): 8 + 2 images, 40 + 10 event messages.
    first = PipelineStats(images=8, rejected_images=2, event_messages=40, rejected_events=10)
    assert monitor.rates(first, now=102.0) == {'images_hz': 5.0, 'event_messages_hz': 25.0}
    second = dataclasses.replace(first, images=18, event_messages=50)  # +10 images, +10 event messages in 4 s
    assert monitor.rates(second, now=106.0) == {'images_hz': 2.5, 'event_messages_hz': 2.5}


# ----------------------------------------------------------------------------- with a (tiny) pipeline
@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    path = tmp_path_factory.mktemp('health_checkpoint') / 'tiny.pt'
    return path, save_checkpoint(path, build_model(TINY_MODEL, seed=0))


def _pipeline(checkpoint: Path | None, **settings: object) -> LoopClosurePipeline:
    values = {'optimization': 'eager', 'torch_threads': 1, **settings}
    if checkpoint is not None:
        values['checkpoint'] = str(checkpoint)
    return LoopClosurePipeline(PipelineConfig(**values))


def test_the_monitor_checks_a_pipeline(checkpoint: tuple[Path, str]) -> None:
    pipeline = _pipeline(checkpoint[0])  # slam, no input yet
    monitor = HealthMonitor(['events'], stale_input_s=2.0, now=10.0)
    health = monitor.check(pipeline, CallerCounters(dds_lost={'events': 0}), context={'odom_topic': ''}, now=13.0)
    # A checkpoint without metadata ``trained: true`` is an untrained network: a problem too.
    assert health.level is HealthLevel.WARN
    assert health.message == '0 places, 0 queries, last nan ms; no events for over 2 s; untrained network'
    values = health.values
    assert (values['events_age_s'], values['images_hz'], values['event_messages_hz']) == ('inf', '0.0', '0.0')
    assert (values['map_mode'], values['untrained_network'], values['verification_intrinsics']) == \
        ('slam', 'True', 'none')
    assert 'decoder_messages' in values and values['odom_topic'] == ''
    # A CameraInfo verification cannot use reaches the check through the pipeline.
    pipeline.apply_camera_info(SimpleNamespace(width=346, height=260, k=[0.0] * 9, d=[], distortion_model=''))
    health = monitor.check(pipeline, CallerCounters(), now=14.0)
    assert health.values['verification_intrinsics_problem'] == pipeline.intrinsics_problem
    assert 'focal lengths must be positive' in pipeline.intrinsics_problem
    assert health.message.endswith(f'unusable CameraInfo ({pipeline.intrinsics_problem}): verification without '
                                   'intrinsics, no relative pose')


def test_start_up_notes_name_what_to_change(checkpoint: tuple[Path, str], tmp_path: Path) -> None:
    model = tmp_path / 'tiny.yaml'
    model.write_text(yaml.safe_dump(TINY_MODEL))
    pca_note = (logging.INFO, f'descriptors are {TINY_DIM}-d: the network has no PCA-whitening (fe-fusion-vpr '
                              'train fits one), so the map costs 1 KiB per place')
    travel_note = (logging.WARNING, 'min_travel_m has no effect without odom_topic: keyframes follow time only')
    by_time = (logging.INFO, 'sequence matching over 10 keyframes chosen by time: lines of 0.5-2 places per keyframe, '
                             'and a stop breaks them; odometry with min_travel_m gives keyframes by distance')
    untrained = _pipeline(None, model=str(model), seed=3, min_travel_m=2.0)
    # The shipped general checkpoint is named as the alternative to training.
    alternatives = ('(fe-fusion-vpr train on your own recordings, or the shipped fe_fusion_general '
                    '(see models/fe_fusion_general.md))')
    assert startup_notes(untrained, odometry=False) == [
        (logging.WARNING, f"UNTRAINED network: '{model}' with random weights (seed 3); pass a trained checkpoint "
                          f'for real loop closures {alternatives}'), pca_note, travel_note, by_time]
    assert startup_notes(untrained, odometry=True)[-1] == pca_note  # keyframes by distance: no sequence note
    unmarked = _pipeline(checkpoint[0])
    assert startup_notes(unmarked, odometry=False) == [
        (logging.WARNING, f'UNTRAINED network: checkpoint {checkpoint[0]} is not marked trained (metadata trained: '
                          f'None); pass a trained checkpoint for real loop closures {alternatives}'), pca_note,
        by_time]
    assert startup_notes(_pipeline(checkpoint[0], sequence_length=1), odometry=False)[-1] == pca_note
    # A map whose index keeps no descriptors is searched with single keyframes, and the notes say why.
    rng = np.random.default_rng(0)
    training = rng.normal(size=(64, TINY_DIM)).astype(np.float32)
    compressed = PlaceDatabase.create(TINY_DIM, checkpoint[1], IndexSpec('hnsw', {'m': 8, 'pca_dim': 8}),
                                      training_descriptors=training)
    compressed.save(tmp_path / 'compressed')
    localize = _pipeline(checkpoint[0], map_mode='localize', map_path=str(tmp_path / 'compressed'))
    assert localize.sequences is None
    assert startup_notes(localize, odometry=False)[-1] == (
        logging.WARNING, 'sequence_length 10: candidates from single keyframes instead, because the map\'s '
                         'PCA8,L2norm,HNSW8,Flat index keeps no full descriptors, which sequence matching reads; '
                         'build it with --index exact or hnsw (without pca_dim)')


def test_verification_notes_say_whether_and_how_candidates_are_verified(checkpoint: tuple[Path, str],
                                                                        tmp_path: Path) -> None:
    assert verification_notes(_pipeline(checkpoint[0], verify=False), camera_info_topic='/cam/info') == [
        (logging.INFO, 'geometric verification is off (verify false): candidates are never verified')]
    waits = 'for intrinsics; until then it counts inliers of a fundamental matrix or homography, with no relative pose'
    assert verification_notes(_pipeline(checkpoint[0]), camera_info_topic='/cam/info') == [
        (logging.INFO, f'verification waits for CameraInfo on /cam/info {waits}')]
    assert verification_notes(_pipeline(checkpoint[0]), camera_info_topic='') == [
        (logging.INFO, f'verification waits for CameraInfo on (no camera_info_topic) {waits}')]
    map_path = tmp_path / 'map'
    PlaceDatabase.create(TINY_DIM, checkpoint[1]).save(map_path)  # no places, so none with features
    localize = _pipeline(checkpoint[0], map_mode='localize', map_path=str(map_path), camera_fx=400.0)
    assert verification_notes(localize, camera_info_topic='/cam/info') == [
        (logging.WARNING, f'the map {map_path} stores no verification features (built with --no-features?): its '
                          'candidates can never be verified; rebuild it with fe-fusion-vpr build-map'),
        (logging.INFO, 'verification intrinsics from the camera_fx.. parameters (fx 400)')]


def test_the_pose_estimate_follows_the_current_settings(checkpoint: tuple[Path, str]) -> None:
    pipeline = _pipeline(checkpoint[0])
    pipeline.reconfigure(min_inliers=10, pose_sigma_m=2.0)
    unverified = Candidate(1, 0.9, 100, (9.0, 9.0, 0.0), None)
    verified = Candidate(2, 0.8, 200, (1.0, 2.0, 3.0), None, verified=True, inliers=40)
    assert pipeline.pose_estimate(LoopClosureResult(300, (unverified,), None, 0.01)) is None
    estimate = pipeline.pose_estimate(LoopClosureResult(300, (unverified, verified), None, 0.01))
    # 40 inliers, 4 times min_inliers: scale sqrt(10 / 40) = 0.5, position sigma 2 m * 0.5 = 1 m.
    assert (estimate.place_id, estimate.place_stamp_ns, estimate.inliers) == (2, 200, 40)
    assert estimate.position == (1.0, 2.0, 3.0) and estimate.orientation == (0.0, 0.0, 0.0, 1.0)
    assert [estimate.covariance[i * 7] for i in range(6)] == [1.0] * 3 + [UNKNOWN_VARIANCE] * 3
    assert not estimate.orientation_known


def test_a_run_publishes_its_positions_in_one_frame_decided_once(checkpoint: tuple[Path, str],
                                                                  tmp_path: Path) -> None:
    """Issue 20: a slam run's frame_id used to switch from map_frame to the odometry's mid-run."""
    # Slam with odometry: nothing to name before the first odometry message, then its frame for good.
    pipeline = _pipeline(checkpoint[0])
    assert pipeline.positions_frame('map', odometry_expected=True) is None
    pipeline.note_positions_frame('odom')
    assert pipeline.frame_conflict == ''
    pipeline.note_positions_frame('other')  # the first one stays: the places already stored are in odom
    assert pipeline.positions_frame('map', odometry_expected=True) == 'odom'
    # ... and the mix is said: the first conflict stays, for /diagnostics.
    assert pipeline.frame_conflict == "odometry in 'other' but the positions are named 'odom'"
    pipeline.note_positions_frame('third')
    assert pipeline.frame_conflict == "odometry in 'other' but the positions are named 'odom'"
    health = HealthMonitor([], stale_input_s=1.0, now=0.0).check(pipeline, CallerCounters(), now=1.0)
    assert health.values['frame_conflict'] == pipeline.frame_conflict
    assert health.message.endswith(f'; {pipeline.frame_conflict}: new places mix two frames')
    # odom is a session frame: the map records whose (map_frames), so a later session can tell.
    assert pipeline.database.reference_frame == {'frame_id': 'odom', 'session': pipeline.session_tag}
    # Odometry without a frame_id names nothing: the default, and a later name does not change it
    # (nor does the map claim it: the results already out were labelled map).
    unnamed = _pipeline(checkpoint[0])
    unnamed.note_positions_frame('')
    assert unnamed.positions_frame('map', odometry_expected=True) == 'map'
    unnamed.note_positions_frame('odom')
    assert unnamed.positions_frame('map', odometry_expected=True) == 'map' and unnamed.database.reference_frame == {}
    assert unnamed.frame_conflict == "odometry in 'odom' but the positions are named 'map'"
    # Without odometry: the default from the first result on.
    assert _pipeline(checkpoint[0]).positions_frame('map') == 'map'
    # A map that names its frame: that one, from the start.
    map_path = tmp_path / 'map'
    database = PlaceDatabase.create(TINY_DIM, checkpoint[1])
    database.reference_frame['frame_id'] = 'enu'
    database.save(map_path)
    loaded = _pipeline(checkpoint[0], map_path=str(map_path))  # a slam map continued
    assert loaded.positions_frame('map', odometry_expected=True) == 'enu'
    loaded.note_positions_frame('odom')
    assert loaded.positions_frame('map', odometry_expected=True) == 'enu'
    assert loaded.frame_conflict == "odometry in 'odom' but the positions are named 'enu'"
    # Localize: the map's positions are never named after the live odometry.
    bare = tmp_path / 'bare'
    PlaceDatabase.create(TINY_DIM, checkpoint[1]).save(bare)
    localize = _pipeline(checkpoint[0], map_mode='localize', map_path=str(bare))
    localize.note_positions_frame('odom')
    assert localize.positions_frame('map', odometry_expected=True) == 'map'
    assert localize.database.reference_frame == {}
    assert localize.frame_conflict == ''  # localize adds no places: the live odometry's name is its own business


def test_a_save_map_path_holding_a_map_the_pipeline_did_not_load_is_a_start_up_warning(
        checkpoint: tuple[Path, str], tmp_path: Path) -> None:
    """Issue 21: a second slam node given the first one's save_map_path hears at start that its saves will fail."""
    taken = tmp_path / 'taken'
    _pipeline(checkpoint[0]).save_map(str(taken))
    warning = (logging.WARNING, f'save_map_path {taken} holds a map this node did not load: saves there will be '
                                'refused; set map_path to it to continue that map, or choose another save_map_path')
    assert warning in startup_notes(_pipeline(checkpoint[0], save_map_path=str(taken)), odometry=False)
    continuing = _pipeline(checkpoint[0], map_path=str(taken), save_map_path=str(taken))
    assert warning not in startup_notes(continuing, odometry=False)
    assert all('save_map_path' not in text
               for _, text in startup_notes(_pipeline(checkpoint[0], save_map_path=str(tmp_path / 'new')),
                                            odometry=False))


def _map_in(frame: dict[str, str], path: Path, fingerprint: str) -> str:
    database = PlaceDatabase.create(TINY_DIM, fingerprint)
    database.reference_frame.update(frame)
    database.save(path)
    return str(path)


def test_a_map_saved_in_another_sessions_odometry_frame_is_renamed_in_localize_and_refused_in_slam(
        checkpoint: tuple[Path, str], tmp_path: Path) -> None:
    """Issue 20: a slam map saved in odom was served later as odom, another session's odometry."""
    recorded = {'frame_id': 'odom', 'session': '20261220T130000Z'}
    odom_map = _map_in(recorded, tmp_path / 'odom_map', checkpoint[1])
    localize = _pipeline(checkpoint[0], map_mode='localize', map_path=odom_map)
    assert localize.loaded_map_frame == 'odom@20261220T130000Z'
    localize.note_positions_frame('odom')  # this session's odom names nothing of the map's
    assert localize.positions_frame('map', odometry_expected=True) == 'odom@20261220T130000Z'
    notes = startup_notes(localize, odometry=True)
    assert (logging.WARNING, f"the map {odom_map} holds positions in 'odom' of an earlier session, not this "
                             "session's 'odom': they are published as 'odom@20261220T130000Z' (persistent_frames: "
                             "map,earth,enu)") in notes
    # A map that records no session (saved before sessions were recorded): the map directory names it.
    legacy = _map_in({'frame_id': 'odom'}, tmp_path / 'legacy', checkpoint[1])
    assert _pipeline(checkpoint[0], map_mode='localize', map_path=legacy).loaded_map_frame == 'odom@legacy'
    # Continuing it in slam would put this session's odometry positions under the same name: refused.
    with pytest.raises(PipelineError, match=r"its positions are in 'odom' of session 20261220T130000Z, an "
                                            r'odometry frame that does not outlive its session'):
        _pipeline(checkpoint[0], map_path=odom_map)
    # Unless the user says that frame's origin persists; persistent frames are served as they are.
    kept = _pipeline(checkpoint[0], map_path=odom_map, persistent_frames='map, odom')
    assert kept.loaded_map_frame == 'odom' and kept.positions_frame('map', odometry_expected=True) == 'odom'
    enu = _map_in({'frame_id': 'enu'}, tmp_path / 'enu_map', checkpoint[1])
    assert _pipeline(checkpoint[0], map_mode='localize', map_path=enu).loaded_map_frame == 'enu'
    assert not [n for n in startup_notes(_pipeline(checkpoint[0], map_path=enu), odometry=True)
                if 'earlier session' in n[1]]
    # A slam run records its session only with a session frame: a persistent one is the same in every run.
    in_map = _pipeline(checkpoint[0])
    in_map.note_positions_frame('map')
    assert in_map.database.reference_frame == {'frame_id': 'map'}
    # The whole round trip: a slam run in odom saves, a later localize run serves it renamed.
    first = _pipeline(checkpoint[0])
    first.note_positions_frame('odom')
    first.save_map(str(tmp_path / 'first'))
    again = _pipeline(checkpoint[0], map_mode='localize', map_path=str(tmp_path / 'first'))
    assert again.loaded_map_frame == f'odom@{first.session_tag}'


def test_persistent_frames_are_a_comma_separated_list() -> None:
    assert parse_frames(' map, enu ,,earth ') == frozenset({'map', 'enu', 'earth'})
    assert parse_frames('') == frozenset()
    assert served_frame({}, persistent=frozenset(), map_mode='slam', map_path='m') is None


def test_a_map_built_from_bags_records_their_pose_frame_and_for_a_session_frame_the_bags() -> None:
    persistent = parse_frames('map,earth,enu')
    assert built_frame({}, {}, persistent=persistent) == {'frame_id': 'map'}  # no pose topic: as before
    assert built_frame({}, {'/b/one.mcap': ''}, persistent=persistent) == {'frame_id': 'map'}
    assert built_frame({}, {'/b/one.mcap': 'map', '/b/two': 'map'}, persistent=persistent) == {'frame_id': 'map'}
    assert built_frame({}, {'/b/one.mcap': 'odom', '/b/two': ''}, persistent=persistent) == \
        {'frame_id': 'odom', 'session': 'one.mcap'}
    # Appended to a map of that frame: the sessions add up, so the name says whose odometry it holds.
    previous = {'frame_id': 'odom', 'session': 'one.mcap', 'enu_origin': None}
    assert built_frame(previous, {'/b/two': 'odom'}, persistent=persistent) == \
        {'frame_id': 'odom', 'session': 'one.mcap+two'}
    assert built_frame(previous, {}, persistent=persistent) == {'frame_id': 'odom', 'session': 'one.mcap'}
    with pytest.raises(PipelineError, match=r"in different frames \(one.mcap: 'map', two: 'odom'\)"):
        built_frame({}, {'/b/one.mcap': 'map', '/b/two': 'odom'}, persistent=persistent)
    with pytest.raises(PipelineError, match=r"\(two: 'odom'; the map appended to: 'map'\)"):
        built_frame({'frame_id': 'map'}, {'/b/two': 'odom'}, persistent=persistent)


def test_a_message_lost_report_no_subscription_could_have_lost_is_counted_apart() -> None:
    lost = LostMessages(('images', 'events'))
    lost.report('events', 3)
    lost.report('events', 2**31 + 17)  # what Fast DDS reported once in the DDS test (about 20 real losses)
    lost.report('images', -1)
    lost.report('images', 1)
    assert lost.lost == {'images': 1, 'events': 3} and lost.ignored_reports == 2
    health = _assess(PipelineStats(), CallerCounters(dds_lost=lost.lost, dds_lost_reports_ignored=lost.ignored_reports),
                     ages_s={})
    assert '4 messages lost in DDS' in health.message and health.values['dds_lost_reports_ignored'] == '2'
