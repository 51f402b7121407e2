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


def test_events_info_refuses_an_evt3_packet_of_vector_words_naming_the_topic_and_message(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Real files: an mcap bag whose second EventPacket claims 12 x 5000 events at one time on a 64 x 48 sensor."""
    import numpy as np

    from fe_fusion_vpr_ros.bag import BagWriter
    from msg_adapters import encode_event_packet_cdr

    def packet(words: list[int], stamp_ns: int) -> bytes:
        return encode_event_packet_cdr(np.array(words, dtype='<u2').tobytes(), encoding='evt3', stamp_ns=stamp_ns,
                                       frame_id='cam', width=64, height=48)

    # TIME_HIGH 0, TIME_LOW 1 us, ADDR_Y 3, ADDR_X 5: one event; then VECT_BASE_X 0 and 5000 full VECT_12 words.
    good = packet([0x8000, 0x6001, 0x0003, 0x2005], 10**9)
    hostile = packet([0x6002, 0x3000] + [0x4FFF] * 5000, 10**9 + 10**6)
    bag = tmp_path / 'hostile'
    with BagWriter(bag, 'mcap') as writer:
        topic = writer.add_topic('/event_camera/events', 'event_camera_msgs/msg/EventPacket')
        writer.write(topic, 10**9, good)
        writer.write(topic, 10**9 + 10**6, hostile)
    assert main(['events-info', str(bag)]) == 2
    err = capsys.readouterr().err
    assert f'{bag}: topic /event_camera/events, message 1 (log time {10**9 + 10**6} ns)' in err
    assert 'claim 60000 events at 1 distinct time(s)' in err and '3072 pixels x 1 = 3072' in err
