"""A GPS logger's clock offset, estimated from the event activity against the GPS speed.

The expected offsets are the ones the tests inject: fixes whose stamps were moved by a
known number of seconds, on synthetic signals and on a simulated drive's bag.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.bag import BagReader
from fe_fusion_vpr_ros.cli import main
from fe_fusion_vpr_ros.positions import PositionError, geo_track
from fe_fusion_vpr_ros.positions.clock_offset import activity_histogram, estimate_clock_offset
from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives
from msg_adapters import navsatfix_to_fix

_NS = 1_000_000_000


def _drive(speeds_at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and positions (m) along x of a drive with these speeds, sampled every 0.1 s."""
    times = np.arange(len(speeds_at)) * 0.1
    return times, np.stack([np.cumsum(speeds_at) * 0.1, np.zeros(len(times))], axis=1)


def _stop_and_go(seconds: float, rng: np.random.Generator) -> np.ndarray:
    times = np.arange(0, seconds, 0.1)
    speed = 10 + 3 * np.sin(times / 7)
    for start in (20, 55, 90):  # three stops of 4 s with braking and starting
        speed *= np.clip(np.abs(times - start - 2) / 4, 0, 1)
    return np.maximum(speed + rng.normal(0, 0.2, len(times)), 0)


def test_the_offset_is_the_shift_that_was_put_on_the_logger_clock() -> None:
    rng = np.random.default_rng(3)
    speed = _stop_and_go(120, rng)
    times, positions = _drive(speed)
    start = 1_600_000_000 * _NS
    # Events on the recording's clock: a rate that follows the speed, plus noise and flicker.
    rate = 2000 * speed + 300 + rng.normal(0, 200, len(speed)).clip(-250)
    event_times = np.concatenate([start + (t + rng.random(int(n) // 10) * 0.1) * _NS
                                  for t, n in zip(times, rate, strict=True)]).astype(np.int64)
    counts = None
    for chunk in np.array_split(np.sort(event_times), 7):  # counted message by message
        counts = activity_histogram(counts, start, chunk, _NS // 10)
    assert counts.sum() == len(event_times)
    logger_behind_s = 8.3  # the logger's clock reads 8.3 s less than the recording's
    fix_stamps = (start + (times - logger_behind_s) * _NS).astype(np.int64)
    found = estimate_clock_offset(counts, start, 0.1, fix_stamps, positions, max_offset_s=30)
    assert found.offset_s == pytest.approx(logger_behind_s, abs=0.15)
    assert found.correlation > 0.8 and not found.ambiguous and found.overlap_s > 80
    # At a constant speed nothing in the recording times the fixes.
    steady = estimate_clock_offset(np.full(1200, 50), start, 0.1, fix_stamps, _drive(np.full(1200, 10.0))[1])
    assert steady.ambiguous


def test_fixes_that_never_overlap_the_events_are_refused() -> None:
    times, positions = _drive(np.full(100, 10.0))
    with pytest.raises(PositionError, match=r'do not overlap within \+-30 s'):
        estimate_clock_offset(np.ones(100), 0, 0.1, ((times + 500) * _NS).astype(np.int64), positions)
    with pytest.raises(PositionError, match='one finite position per fix stamp'):
        estimate_clock_offset(np.ones(100), 0, 0.1, (times * _NS).astype(np.int64), positions[:5])
    with pytest.raises(PositionError, match='precedes the histogram start'):
        activity_histogram(None, 10, np.array([5, 20]), 10)


def _offset(summary: str) -> float:
    return float(re.search(r'^offset +([-+][0-9.]+) s', summary, flags=re.M).group(1))


@pytest.mark.slow
def test_gps_offset_finds_a_simulated_drive_s_shifted_gps_file(simulated_drive: SimulatedDrives, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    # 20 s of the 240 m loop: braking to walking pace for a junction, then speeding up again.
    bag = simulated_drive(9, 'daytime', 1, route_length=240.0, duration_s=20.0, frame_rate_hz=10.0).bag
    assert main(['gps-offset', str(bag)]) == 0  # the bag's own NavSatFix fixes: on its clock
    own = _offset(capsys.readouterr().out)
    # Within half a second: the simulated camera's activity does not follow the speed exactly.
    assert abs(own) <= 0.5
    with BagReader(bag) as reader:
        fixes = [navsatfix_to_fix(reader.deserialize(m)) for m in reader.messages(['/gps/fix'])]
    track, _ = geo_track([f.stamp_ns for f in fixes], [f.latitude for f in fixes], [f.longitude for f in fixes],
                         [f.altitude for f in fixes], None)
    behind_s = 6
    rows = [f'{stamp - behind_s * _NS},{x},{y}' for stamp, (x, y, _) in zip(track.stamps_ns, track.positions,
                                                                            strict=True)]
    csv = tmp_path / 'logger.csv'
    csv.write_text('stamp_ns,x,y\n' + '\n'.join(rows) + '\n')
    assert main(['gps-offset', str(bag), '--gps', str(csv), '--max-offset-s', '10']) == 0
    out = capsys.readouterr().out
    assert _offset(out) - own == pytest.approx(behind_s, abs=0.15), out  # the injected shift, to a bin
    assert f'--gps-offset-s {bag}={_offset(out):g}' in out
    elsewhere = tmp_path / 'other_day.csv'  # a logger file of another drive: 100 s away
    elsewhere.write_text('stamp_ns,x,y\n' + '\n'.join(f'{stamp - 100 * _NS},{x},{y}' for stamp, (x, y, _) in
                                                       zip(track.stamps_ns, track.positions, strict=True)) + '\n')
    assert main(['gps-offset', str(bag), '--gps', str(elsewhere), '--max-offset-s', '10']) == 2
    assert f'{bag} with GPS from {elsewhere}' in (err := capsys.readouterr().err) and 'do not overlap' in err
