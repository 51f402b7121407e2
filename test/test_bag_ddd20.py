"""DDD20 recordings (HDF5) read as bags, and the tools on them.

Every recording is written here in the dataset's raw layout
(:func:`fe_fusion_vpr_ros.testing.ddd20_recordings.write_ddd20_recording`); the expected
event counts, frame stamps and fixes are what the writer put in, never what the reader says.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from fe_fusion_vpr_ros.bag import BagError, BagReader, make_typestore
from fe_fusion_vpr_ros.bag.ddd20 import EVENT_TOPIC, FIX_TOPIC, IMAGE_TOPIC, Ddd20Reader
from fe_fusion_vpr_ros.cli import main
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.events import EventStream
from fe_fusion_vpr_ros.testing.ddd20_recordings import ORIGIN, write_ddd20_recording
from msg_adapters import message_to_gray, navsatfix_to_fix, stamp_to_ns

FAST = ['--optimization', 'eager', '--batch-size', '4']


def _read_all(path: Path) -> tuple[dict, str | None]:
    """Events, frame stamps and fixes of a recording, and the error that ended it (None: its end)."""
    found: dict = {'events': 0, 'on': 0, 'packets': 0, 'frames': [], 'fixes': [], 'shape': None}
    stream = EventStream()
    with BagReader(path) as reader:
        try:
            for message in reader.messages():
                if message.topic == EVENT_TOPIC:
                    events = stream.decode(message.data, message.msgtype, message.serialization).events
                    found['events'] += events.size
                    found['on'] += int(np.count_nonzero(events['p']))
                    found['packets'] += 1
                elif message.topic == IMAGE_TOPIC:
                    image = reader.deserialize(message)
                    found['frames'].append(stamp_to_ns(image.header.stamp))
                    found['shape'] = message_to_gray(image).shape
                else:
                    fix = navsatfix_to_fix(reader.deserialize(message))
                    found['fixes'].append((fix.stamp_ns, fix.latitude, fix.longitude))
        except BagError as err:
            return found, str(err)
    return found, None


def _assert_same_fixes(found: list, written: tuple) -> None:
    assert [stamp for stamp, _, _ in found] == [stamp for stamp, _, _ in written]
    assert np.allclose([fix[1:] for fix in found], [fix[1:] for fix in written], rtol=0, atol=1e-9)


def test_a_ddd20_recording_reads_as_a_bag_of_frames_events_and_fixes(tmp_path: Path) -> None:
    written = write_ddd20_recording(tmp_path / 'rec1501983083.hdf5')
    with BagReader(written.path) as reader:
        assert reader.topics == {IMAGE_TOPIC: 'sensor_msgs/msg/Image', EVENT_TOPIC: 'event_camera_msgs/msg/EventPacket',
                                 FIX_TOPIC: 'sensor_msgs/msg/NavSatFix'}
        assert reader.message_count(IMAGE_TOPIC) == len(written.frame_stamps_ns)
        assert reader.message_count(EVENT_TOPIC) == written.event_packets
    with Ddd20Reader(written.path, typestore=make_typestore()) as recording:
        assert recording.signals == ('latitude', 'longitude', 'vehicle_speed')
        speed_ns, speed = recording.signal('vehicle_speed')
    assert speed_ns.tolist() == [stamp for stamp, _, _ in written.fixes] and np.allclose(speed, 36.0)  # km/h
    found, stopped = _read_all(written.path)
    assert stopped is None
    assert (found['events'], found['on'], found['packets']) == (written.events, written.on_events,
                                                                written.event_packets)
    assert tuple(found['frames']) == written.frame_stamps_ns  # device time put on the host clock
    assert found['shape'] == (written.height, written.width)
    _assert_same_fixes(found['fixes'], written.fixes)
    assert found['fixes'][0][1:] == pytest.approx(ORIGIN)


def test_a_recording_longer_than_one_read_block_is_read_whole(tmp_path: Path) -> None:
    written = write_ddd20_recording(tmp_path / 'rec1501191354.hdf5', frames=60, packets_per_frame=20,
                                    events_per_packet=5)  # 1261 packets: more than the reader's 1024-row blocks
    found, stopped = _read_all(written.path)
    assert stopped is None
    assert (found['events'], found['packets']) == (written.events, written.event_packets) == (6000, 1200)
    assert tuple(found['frames']) == written.frame_stamps_ns


def test_a_recording_damaged_part_way_is_read_up_to_the_damage(tmp_path: Path) -> None:
    written = write_ddd20_recording(tmp_path / 'rec1502648048.hdf5', cut_packet=10)
    found, stopped = _read_all(written.path)
    assert stopped is not None and f'row {written.damaged_row}' in stopped and 'read up to there' in stopped
    assert (found['events'], found['packets']) == (written.events, written.event_packets)
    assert tuple(found['frames']) == written.frame_stamps_ns
    _assert_same_fixes(found['fixes'], written.fixes)


def test_an_hdf5_file_that_is_not_ddd20_is_one_clear_error(tmp_path: Path, tiny_model: str,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / 'rec0000000000.hdf5'
    with h5py.File(path, 'w') as file:
        file.create_dataset('images', data=np.zeros((2, 4, 4), dtype=np.uint8))
    with pytest.raises(BagError) as caught, BagReader(path):
        pass
    text = str(caught.value)
    assert str(path) in text and 'not a DDD20 recording' in text and '"dvs" group' in text and 'images' in text
    out = tmp_path / 'map'
    assert main(['build-map', str(path), '--out', str(out), '--model', tiny_model, *FAST]) == 2
    assert f'{path} is not a DDD20 recording' in capsys.readouterr().err
    assert not out.exists()


def test_an_hdf5_file_cut_short_is_one_clear_error(tmp_path: Path) -> None:
    written = write_ddd20_recording(tmp_path / 'whole.hdf5')
    path = tmp_path / 'rec1502325857.hdf5'
    content = written.path.read_bytes()
    path.write_bytes(content[:len(content) // 2])
    with pytest.raises(BagError, match='cut short') as caught, BagReader(path):
        pass
    assert str(path) in str(caught.value)


@pytest.mark.slow
def test_the_tools_take_ddd20_recordings_as_they_take_bags(tmp_path: Path, tiny_model: str,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    drive = write_ddd20_recording(tmp_path / 'rec1501983083.hdf5', frames=60)
    common = ['--model', tiny_model, '--interval-s', '0.2', *FAST]
    assert main(['build-map', str(drive.path), '--out', str(tmp_path / 'map'), *common]) == 0
    database = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None)
    places = database.places(np.arange(len(database)))
    assert len(places) >= 10 and all(place.position is not None for place in places)
    assert {place.stamp_ns for place in places} <= set(drive.frame_stamps_ns)
    assert main(['evaluate', '--map', str(tmp_path / 'map'), str(drive.path), '--out', str(tmp_path / 'eval'),
                 '--radius-m', '1', '--k', '1', *common]) == 0
    results = json.loads((tmp_path / 'eval' / 'results.json').read_text())['results'][drive.path.name]
    assert results['recall@1'] == 1.0 and results['queries'] == len(places)  # a drive finds itself in its map
    assert main(['run-bag', str(drive.path), '--out', str(tmp_path / 'run.jsonl'), '-p', f'model:={tiny_model}',
                 '-p', 'optimization:=eager', '-p', 'keyframe_interval_s:=0.2']) == 0
    assert len((tmp_path / 'run.jsonl').read_text().splitlines()) >= 10
    capsys.readouterr()
    assert main(['events-info', str(drive.path)]) == 0
    out = capsys.readouterr().out
    assert f'{drive.events:,}' in out and f'{drive.width}x{drive.height}' in out
    assert f'signal           vehicle_speed: {len(drive.fixes)} samples' in out


@pytest.mark.slow
def test_build_map_says_where_a_damaged_recording_stopped(tmp_path: Path, tiny_model: str,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    drive = write_ddd20_recording(tmp_path / 'rec1502648048.hdf5', frames=60, cut_packet=80)
    assert main(['build-map', str(drive.path), '--out', str(tmp_path / 'map'), '--model', tiny_model,
                 '--interval-s', '0.2', *FAST]) == 0
    out = capsys.readouterr().out
    assert f'row {drive.damaged_row}' in out and 'read up to there' in out
    assert main(['events-info', str(drive.path)]) == 0
    out = capsys.readouterr().out
    assert f'{drive.events:,}' in out and f'stopped          DDD20 recording {drive.path}: dvs/data row' in out
    stamps = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None).stamps_ns
    assert set(stamps.tolist()) <= set(drive.frame_stamps_ns)


def _place_positions(map_path: Path) -> dict[int, np.ndarray]:
    database = PlaceDatabase.load(map_path, model_fingerprint=None, dimension=None)
    return {place.stamp_ns: np.asarray(place.position) for place in database.places(np.arange(len(database)))
            if place.position is not None}


def _gps_csv(fixes: tuple, path: Path) -> Path:
    """The written fixes as a geodetic position CSV (decimal seconds, degrees)."""
    rows = [f'{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d},{lat:.10f},{lon:.10f}' for stamp, lat, lon in fixes]
    path.write_text('stamp,lat,lon\n' + '\n'.join(rows) + '\n')
    return path


@pytest.mark.slow
@pytest.mark.parametrize('source', ['topic', 'file'])
def test_a_gps_offset_moves_the_fixes_on_the_recordings_clock(tmp_path: Path, tiny_model: str, source: str) -> None:
    drive = write_ddd20_recording(tmp_path / 'rec1501983083.hdf5', frames=60, speed_mps=10.0)
    gps = ['--gps', str(_gps_csv(drive.fixes, tmp_path / 'fixes.csv'))] if source == 'file' else []
    common = [str(drive.path), '--model', tiny_model, '--interval-s', '0.2', '--no-features', *gps, *FAST]
    assert main(['build-map', *common, '--out', str(tmp_path / 'plain')]) == 0
    assert main(['build-map', *common, '--out', str(tmp_path / 'late'), '--gps-offset-s', f'{drive.path}=0.5']) == 0
    plain, late = _place_positions(tmp_path / 'plain'), _place_positions(tmp_path / 'late')
    shared = sorted(set(plain) & set(late))
    assert len(shared) >= 5
    # Fixes put 0.5 s later: a frame gets the fix taken 0.5 s before it, 10 m/s x 0.5 s = 5 m further south.
    north = np.array([plain[stamp][1] - late[stamp][1] for stamp in shared])
    assert np.allclose(north, 5.0, atol=0.05)


@pytest.mark.slow
@pytest.mark.parametrize('source', ['topic', 'file'])
def test_a_gps_offset_that_leaves_no_overlap_is_one_clear_error(tmp_path: Path, tiny_model: str, source: str,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    drive = write_ddd20_recording(tmp_path / 'rec1501983083.hdf5', frames=20)
    gps = ['--gps', str(_gps_csv(drive.fixes, tmp_path / 'fixes.csv'))] if source == 'file' else []
    out = tmp_path / 'map'
    assert main(['build-map', str(drive.path), '--out', str(out), '--model', tiny_model, *gps, *FAST,
                 '--gps-offset-s', f'{drive.path}=3600']) == 2
    err = capsys.readouterr().err
    assert f'--gps-offset-s {drive.path}=3600' in err and 'does not overlap' in err
    assert not out.exists()
    assert main(['build-map', str(drive.path), '--out', str(out), '--model', tiny_model, *FAST,
                 '--gps-offset-s', 'rec0.hdf5=2']) == 2
    assert 'rec0.hdf5 is not one of the recordings given' in capsys.readouterr().err
    assert not out.exists()


TRAIN_QUICK = ['--set', 'epochs=1', '--set', 'trainable=aggregation', '--set', 'pca_dim=0', '--set', 'kmeans_images=8',
               '--set', 'kmeans_per_image=20', '--set', 'positive_radius_m=3', '--set', 'negative_radius_m=6',
               '--set', 'recall_radius_m=3', '--set', 'candidate_negatives=6', '--set', 'negatives_per_query=2',
               '--spacing-m', '2']


@pytest.mark.slow
def test_train_takes_ddd20_recordings_and_refuses_a_validation_query_it_trains_on(
        tmp_path: Path, tiny_model: str, capsys: pytest.CaptureFixture[str]) -> None:
    drives = [write_ddd20_recording(tmp_path / f'rec150198308{seed}.hdf5', frames=60, seed=seed).path
              for seed in range(4)]
    base = ['--out', str(tmp_path / 'run'), '--model', tiny_model, *TRAIN_QUICK]
    assert main(['train', '--train', str(drives[0]), str(drives[1]), '--validate', str(drives[2]), str(drives[1]),
                 *base]) == 2
    assert f'--validate query {drives[1]} is also in --train' in capsys.readouterr().err
    assert not (tmp_path / 'run').exists()
    with pytest.warns(UserWarning, match=f'validation database {drives[0]} is a training bag'):
        assert main(['train', '--train', str(drives[0]), str(drives[1]), '--validate', str(drives[0]),
                     str(drives[3]), *base]) == 0
    assert (tmp_path / 'run' / 'model.pt').exists()
