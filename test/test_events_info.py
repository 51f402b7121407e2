"""``fe-fusion-vpr events-info``: summarizes real recordings, reports bad input cleanly."""

from __future__ import annotations

from pathlib import Path

import pytest

from fe_fusion_vpr_ros.cli import main


def test_events_info_summarizes_a_real_recording(event_packets_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['events-info', str(event_packets_dir / 'test_events_2')]) == 0
    out = capsys.readouterr().out
    assert 'encoding libcaer_cmp' in out and '346x260' in out and '571,266' in out
    assert 'out_of_bounds=0 time_backwards=0 invalid=0 unknown_words=0 restarts=0' in out


def test_events_info_names_a_missing_topic(event_packets_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['events-info', str(event_packets_dir / 'test_data_mono_cd'), '--topic', '/dvs/events']) == 2
    assert "['/dvs/events'] not found; available: /event_camera/events" in capsys.readouterr().err
