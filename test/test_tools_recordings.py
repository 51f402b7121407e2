"""build-map, evaluate and run-bag on real simulated bags (every format, every position source).

Expected values come from the construction, not from the code: a traverse queried against
a map of itself retrieves each place's own keyframe (Recall@1 = 1), NMEA sentences are
written here from the bag's own NavSatFix fixes with checksums computed here, and the
node's pipeline (run-bag) and the offline mapper must select the very same stamps.
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.bag import BagReader, BagWriter
from fe_fusion_vpr_ros.cli import main
from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives
from msg_adapters import navsatfix_to_fix

pytestmark = pytest.mark.slow  # every test maps the simulated drives of the bags fixture

FAST = ['--optimization', 'eager', '--batch-size', '4']


@pytest.fixture(scope='module')
def bags(simulated_drive: SimulatedDrives) -> dict[str, Path]:
    """One daytime drive in each bag format (the same drives as test_tools_recordings_edge.py)."""
    return {fmt: simulated_drive(4, 'daytime', 1, route_length=60.0, duration_s=6.0, fmt=fmt).bag
            for fmt in ('mcap', 'sqlite3', 'ros1')}


def _checksum(body: str) -> str:
    value = 0
    for char in body:
        value ^= ord(char)
    return f'{value:02X}'


def _nmea_from_bag(bag: Path, path: Path) -> Path:
    """RMC + GGA sentences, one fix per second, from the bag's NavSatFix messages; one bad checksum."""
    lines, last_second = [], None
    with BagReader(bag) as reader:
        for message in reader.messages(['/gps/fix']):
            fix = navsatfix_to_fix(reader.deserialize(message))
            second = fix.stamp_ns // 1_000_000_000
            if fix is None or second == last_second or fix.stamp_ns % 1_000_000_000:
                continue
            last_second = second
            when = datetime.datetime.fromtimestamp(second, tz=datetime.UTC)
            lat, lon = abs(fix.latitude), abs(fix.longitude)
            lat_text = f'{int(lat):02d}{(lat % 1) * 60:09.6f}'
            lon_text = f'{int(lon):03d}{(lon % 1) * 60:09.6f}'
            ns, ew = ('N' if fix.latitude >= 0 else 'S'), ('E' if fix.longitude >= 0 else 'W')
            hms = when.strftime('%H%M%S.00')
            for body in (f'GPRMC,{hms},A,{lat_text},{ns},{lon_text},{ew},0.0,0.0,{when.strftime("%d%m%y")},,',
                         f'GPGGA,{hms},{lat_text},{ns},{lon_text},{ew},1,08,0.9,{fix.altitude:.1f},M,0.0,M,,'):
                lines.append(f'${body}*{_checksum(body)}')
    lines.insert(2, lines[2][:-2] + '00')  # a corrupted copy: skipped and counted, never used
    path.write_text('\n'.join(lines) + '\n')
    return path


def _results(out: Path) -> dict:
    return json.loads((out / 'results.json').read_text())['results']


@pytest.mark.parametrize('fmt', ['mcap', 'sqlite3', 'ros1'])
def test_a_traverse_finds_itself_in_its_own_map_from_every_bag_format(bags: dict, fmt: str, tiny_model: str,
                                                                     tmp_path: Path) -> None:
    bag = bags[fmt]
    common = ['--model', tiny_model, '--position-topic', '/ground_truth/pose', *FAST]
    assert main(['build-map', str(bag), '--out', str(tmp_path / 'map'), '--interval-s', '0.5', *common]) == 0
    assert main(['evaluate', '--map', str(tmp_path / 'map'), str(bag), '--out', str(tmp_path / 'eval'),
                 '--interval-s', '0.5', '--radius-m', '1', '--k', '1,5', *common]) == 0
    results = _results(tmp_path / 'eval')[bag.name]
    assert results['recall@1'] == 1.0 and results['f1_max'] == 1.0 and results['queries'] >= 10
    for name in ('pr_curve.png', 'recall_at_n.png', 'success_map.png', 'results.md'):
        assert (tmp_path / 'eval' / name).stat().st_size > 100


def test_nmea_positions_give_the_map_an_enu_origin_and_queries_land_in_it(bags: dict, tiny_model: str,
                                                                          tmp_path: Path) -> None:
    bag = bags['mcap']
    nmea = _nmea_from_bag(bag, tmp_path / 'traverse.nmea')
    common = ['--model', tiny_model, '--gps', str(nmea), *FAST]
    assert main(['build-map', str(bag), '--out', str(tmp_path / 'map'), '--spacing-m', '3', *common]) == 0
    database = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None)
    origin = database.reference_frame['enu_origin']
    places = database.places(np.arange(len(database)))
    assert origin is not None and len(places) >= 3 and all(p.position is not None for p in places)
    positions = np.array([p.position for p in places])
    assert np.linalg.norm(np.diff(positions, axis=0), axis=1).min() >= 3.0  # the spacing rule, in 3-D
    assert abs(places[0].latitude - origin['latitude']) < 1e-3
    assert main(['evaluate', '--map', str(tmp_path / 'map'), str(bag), '--out', str(tmp_path / 'eval'),
                 '--spacing-m', '3', '--radius-m', '1', *common]) == 0
    assert _results(tmp_path / 'eval')[bag.name]['recall@1'] == 1.0


def test_the_offline_map_and_the_nodes_pipeline_hold_the_same_places(bags: dict, tiny_model: str,
                                                                     tmp_path: Path) -> None:
    bag = bags['ros1']
    assert main(['build-map', str(bag), '--out', str(tmp_path / 'map'), '--model', tiny_model, '--interval-s', '0.5',
                 '--position-topic', '/ground_truth/pose', *FAST]) == 0
    assert main(['run-bag', str(bag), '--out', str(tmp_path / 'run.jsonl'), '--position-topic', '/ground_truth/pose',
                 '-p', f'model:={tiny_model}', '-p', 'optimization:=eager', '-p', 'keyframe_interval_s:=0.5',
                 '-p', 'exclude_recent_s:=0']) == 0
    records = [json.loads(line) for line in (tmp_path / 'run.jsonl').read_text().splitlines()]
    database = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None)
    offline = database.places(np.arange(len(database)))
    assert [r['stamp_ns'] for r in records] == [p.stamp_ns for p in offline]
    assert [r['place_id'] for r in records] == list(range(len(records)))
    # With no exclusion window each slam query finds the places before it; from the second
    # keyframe on the best match of a keyframe is a place the node added earlier.
    assert all(r['candidates'] and r['candidates'][0]['place_id'] < r['place_id'] for r in records[1:])


def test_bad_inputs_are_named_and_leave_no_map(bags: dict, tiny_model: str, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    bag, out = bags['mcap'], tmp_path / 'map'
    common = ['--model', tiny_model, *FAST]
    assert main(['build-map', str(bag), '--out', str(out), '--event-topic', '/davis/events', *common]) == 2
    assert "no events topic '/davis/events'" in capsys.readouterr().err and not out.exists()
    assert main(['build-map', str(bag), '--out', str(out), *common]) == 2
    assert 'several position topics' in capsys.readouterr().err and not out.exists()
    elsewhere = tmp_path / 'elsewhere.csv'
    elsewhere.write_text('stamp,lat,lon\n1000.0,-27.47,153.02\n1001.0,-27.4701,153.02\n')
    assert main(['build-map', str(bag), '--out', str(out), '--gps', str(elsewhere), *common]) == 2
    assert 'does not overlap' in capsys.readouterr().err and not out.exists()
    empty = tmp_path / 'empty.mcap'
    with BagWriter(empty, 'mcap') as writer:
        writer.add_topic('/dvs/image_raw', 'sensor_msgs/msg/Image')
        writer.add_topic('/dvs/events', 'dvs_msgs/msg/EventArray')
    assert main(['build-map', str(empty), '--out', str(out), *common]) == 2
    assert 'nothing to map' in capsys.readouterr().err and not out.exists()
    # Appending with another network is refused by fingerprint; the map stays as it was.
    assert main(['build-map', str(bag), '--out', str(out), '--position-topic', '/gps/fix', *common]) == 0
    before = len(PlaceDatabase.load(out, model_fingerprint=None, dimension=None))
    assert main(['build-map', str(bag), '--out', str(out), '--position-topic', '/gps/fix', '--model', tiny_model,
                 '--seed', '1', '--append', *FAST]) == 2
    assert 'fingerprint' in capsys.readouterr().err
    assert len(PlaceDatabase.load(out, model_fingerprint=None, dimension=None)) == before
