"""Several writers of one map (issue 12): no silent lost update, the lock holder named, no leftover
builds, umask modes.

Real processes load, add to and save one map; a killed writer's build folder is removed
by the next save (also one that fails), but a live writer's is not; what a save creates
has the modes the user's umask gives, where :mod:`tempfile` would give 0o600 / 0o700.
"""

from __future__ import annotations

import logging
import os
import signal
import stat
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros import atomic
from fe_fusion_vpr_ros.atomic import CURRENT_POINTER, atomic_write_text
from fe_fusion_vpr_ros.database import ConcurrentWriteError, DatabaseError, Place, PlaceDatabase
from fe_fusion_vpr_ros.database import place_database as place_database_module

FINGERPRINT = '0badcafe0badcafe'
DIMENSION = 8
BASE_PLACES = 100
ADDED = 50
REPO_ROOT = Path(__file__).resolve().parents[1]

# A writer process: loads MAP, adds ADDED places of its own (stamps from FIRST), then
# obeys commands on stdin: "save" (print saved / conflict), "merge" (load the map again,
# add its places again and save: how a refused writer keeps its work).
_WRITER = """
import sys
import numpy as np
from fe_fusion_vpr_ros.database import ConcurrentWriteError, Place, PlaceDatabase

target, first = sys.argv[1], int(sys.argv[2])
rows = np.random.default_rng(first).standard_normal(({added}, {dimension})).astype(np.float32)
places = [Place(stamp_ns=first + i, sequence=f'writer-{{first}}') for i in range({added})]

def loaded_with_mine():
    database = PlaceDatabase.load(target, model_fingerprint='{fingerprint}', dimension={dimension})
    database.add(rows, places)
    return database

database = loaded_with_mine()
print('ready', len(database), flush=True)
for command in sys.stdin:
    try:
        if command.strip() == 'merge':
            database = loaded_with_mine()
        version = database.save(target)
        print('saved', version.name, len(database), flush=True)
    except ConcurrentWriteError as err:
        print('conflict', str(err).replace(chr(10), ' '), flush=True)
"""


def _environment() -> dict[str, str]:
    return {**os.environ, 'PYTHONPATH': str(REPO_ROOT), 'OMP_NUM_THREADS': '1'}


def _script(tmp_path: Path, name: str, body: str) -> Path:
    script = tmp_path / name
    script.write_text(textwrap.dedent(body.format(added=ADDED, dimension=DIMENSION, fingerprint=FINGERPRINT)))
    return script


def _base_map(target: Path) -> PlaceDatabase:
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    rows = np.random.default_rng(0).standard_normal((BASE_PLACES, DIMENSION)).astype(np.float32)
    database.add(rows, [Place(stamp_ns=i) for i in range(BASE_PLACES)])
    database.save(target)
    return database


def _stamps(target: Path) -> list[int]:
    return PlaceDatabase.load(target, model_fingerprint=FINGERPRINT, dimension=DIMENSION).stamps_ns.tolist()


class _Writer:
    """A writer process (see ``_WRITER``) whose places have stamps ``first .. first + ADDED - 1``."""

    def __init__(self, script: Path, target: Path, first: int) -> None:
        self.first = first
        self.process = subprocess.Popen([sys.executable, str(script), str(target), str(first)],
                                        env=_environment(), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        text=True)
        assert self.reply() == f'ready {BASE_PLACES + ADDED}'

    @property
    def stamps(self) -> list[int]:
        return list(range(self.first, self.first + ADDED))

    def send(self, command: str) -> None:
        self.process.stdin.write(command + '\n')
        self.process.stdin.flush()

    def reply(self) -> str:
        return self.process.stdout.readline().strip()

    def close(self) -> None:
        self.process.stdin.close()
        assert self.process.wait(timeout=60) == 0
        self.process.stdout.close()


@pytest.fixture
def writers(tmp_path: Path) -> Iterator[tuple[Path, _Writer, _Writer]]:
    target = tmp_path / 'map'
    _base_map(target)
    script = _script(tmp_path, 'writer.py', _WRITER)
    pair = _Writer(script, target, 10_000), _Writer(script, target, 20_000)  # both loaded the same version
    yield target, *pair
    for writer in pair:
        writer.close()


def test_second_of_two_writer_processes_is_refused_and_loses_nothing(
        writers: tuple[Path, _Writer, _Writer]) -> None:
    target, first, second = writers
    base = list(range(BASE_PLACES))
    first.send('save')
    assert first.reply().startswith('saved v000002-')
    # The lost update of the issue: the second writer saving over the first one's places.
    second.send('save')
    answer = second.reply()
    assert answer.startswith('conflict ') and 'another writer saved version v000002-' in answer
    assert 'after this database read version v000001-' in answer and 'nothing was written' in answer
    assert _stamps(target) == base + first.stamps  # the first writer's places are all there
    second.send('merge')  # the refused writer still has its places: it loads again and adds them
    assert second.reply().startswith('saved v000003-') and _stamps(target) == base + first.stamps + second.stamps


def test_two_writer_processes_saving_at_once_one_wins_and_one_is_told(
        writers: tuple[Path, _Writer, _Writer]) -> None:
    target, first, second = writers
    first.send('save')
    second.send('save')  # both at once: the directory's writer lock orders them
    answers = {writer.first: writer.reply() for writer in (first, second)}
    winners = [writer for writer in (first, second) if answers[writer.first].startswith('saved ')]
    losers = [writer for writer in (first, second) if answers[writer.first].startswith('conflict ')]
    assert len(winners) == 1 and len(losers) == 1, answers
    assert _stamps(target) == list(range(BASE_PLACES)) + winners[0].stamps


# A process that holds MAP's writer lock until a line arrives on stdin, then leaves the
# block by an exception, so it publishes nothing.
_LOCK_HOLDER = """
import sys
from fe_fusion_vpr_ros import atomic

try:
    with atomic.versioned_directory(sys.argv[1]):
        print('holding', flush=True)
        sys.stdin.readline()
        raise KeyboardInterrupt
except KeyboardInterrupt:
    print('released', flush=True)
"""


def test_a_waiting_writer_names_the_lock_holder_and_saves_once_it_lets_go(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    target = tmp_path / 'map'
    _base_map(target)
    holder = subprocess.Popen([sys.executable, str(_script(tmp_path, 'holder.py', _LOCK_HOLDER)), str(target)],
                              env=_environment(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'holding'
        named = (target / '.lock').read_text()
        assert named.startswith(f'pid {holder.pid} on ') and '(holder.py), writing since ' in named
        database = PlaceDatabase.load(target, model_fingerprint=FINGERPRINT, dimension=DIMENSION)
        database.add(np.ones((1, DIMENSION), np.float32), [Place(stamp_ns=5000)])
        saved: list[Path] = []
        with caplog.at_level(logging.WARNING, logger='fe_fusion_vpr_ros.atomic'):
            saver = threading.Thread(target=lambda: saved.append(database.save(target)))
            saver.start()
            deadline = time.monotonic() + 30
            while 'waiting for the writer' not in caplog.text and time.monotonic() < deadline:
                time.sleep(0.02)
            assert saver.is_alive() and not saved  # it waits for the lock; it neither fails nor writes
            holder.stdin.write('\n')
            holder.stdin.flush()
            assert holder.stdout.readline().strip() == 'released'
            saver.join(30)
        expected = f'{target}: waiting for the writer holding {target / ".lock"}: pid {holder.pid} on '
        assert expected in caplog.text
        assert saved and saved[0].name.startswith('v000002-') and _stamps(target) == [*range(BASE_PLACES), 5000]
        assert (target / '.lock').read_text() == ''  # no writer holds it now
    finally:
        holder.kill()
        holder.wait(timeout=30)
        holder.stdin.close()
        holder.stdout.close()


def test_two_database_objects_of_one_process_are_checked_alike(tmp_path: Path) -> None:
    target = tmp_path / 'map'
    _base_map(target)
    one, two = (PlaceDatabase.load(target, model_fingerprint=FINGERPRINT, dimension=DIMENSION) for _ in range(2))
    one.add(np.ones((1, DIMENSION), np.float32), [Place(stamp_ns=1000)])
    saved = one.save(target)
    one.save(target)  # a writer may save its own versions again and again
    two.add(np.ones((1, DIMENSION), np.float32), [Place(stamp_ns=2000)])
    versions_before = sorted(p.name for p in target.iterdir())
    with pytest.raises(ConcurrentWriteError, match='another writer saved version v000003-'):
        two.save(target)
    assert sorted(p.name for p in target.iterdir()) == versions_before  # no build left behind
    assert saved.name.startswith('v000002-') and _stamps(target)[-1] == 1000
    two.save(tmp_path / 'elsewhere')  # the refused places can still go to another map
    assert _stamps(tmp_path / 'elsewhere')[-1] == 2000
    # A database that never saw the map replaces it only when its caller says so.
    PlaceDatabase.create(DIMENSION, FINGERPRINT).save(target, replace=True)
    assert _stamps(target) == []


def test_a_writer_that_started_from_no_map_is_refused_over_another_writers_map(tmp_path: Path) -> None:
    """Issue 21: two slam nodes, one save_map_path, neither loaded a map. B must not replace A's places."""
    target = tmp_path / 'map'
    writer_a, writer_b = (PlaceDatabase.create(DIMENSION, FINGERPRINT) for _ in range(2))
    rows = np.random.default_rng(1).standard_normal((15, DIMENSION)).astype(np.float32)
    writer_a.add(rows[:10], [Place(stamp_ns=100 + i) for i in range(10)])
    writer_b.add(rows[10:], [Place(stamp_ns=900 + i) for i in range(5)])
    first = writer_a.save(target)
    with pytest.raises(ConcurrentWriteError, match=rf'{target}: it holds version {first.name}, which this database '
                                                   r'never loaded; .*nothing was written.*replace=True'):
        writer_b.save(target)
    assert _stamps(target) == list(range(100, 110))  # A's ten places are still the map
    writer_a.add(rows[:1], [Place(stamp_ns=110)])
    writer_a.save(target)  # A is not refused: it wrote the version there
    assert _stamps(target) == list(range(100, 111))
    writer_b.save(tmp_path / 'b')  # B keeps its places elsewhere
    assert _stamps(tmp_path / 'b') == list(range(900, 905))


# ------------------------------------------------------------------ abandoned builds
_KILLED_SAVER = """
import os, signal, sys
import numpy as np
from fe_fusion_vpr_ros.database import Place, PlaceDatabase

target = sys.argv[1]
database = PlaceDatabase.load(target, model_fingerprint='{fingerprint}', dimension={dimension})
database.add(np.ones((5000, {dimension}), np.float32), [Place(stamp_ns=10**6 + i) for i in range(5000)])
os.fsync = lambda fd: os.kill(os.getpid(), signal.SIGKILL)  # dies with its build written, unpublished
database.save(target)
"""


def _kill_a_saver(tmp_path: Path, target: Path) -> list[Path]:
    script = _script(tmp_path, 'killed.py', _KILLED_SAVER)
    run = subprocess.run([sys.executable, str(script), str(target)], env=_environment(), capture_output=True,
                         timeout=120, check=False)
    assert run.returncode == -signal.SIGKILL, run.stderr
    return sorted(target.glob('.build-*'))


def test_a_killed_writers_build_is_removed_by_the_next_save(tmp_path: Path) -> None:
    target = tmp_path / 'map'
    _base_map(target)
    first = _kill_a_saver(tmp_path, target)
    # The leak of the issue: a killed save leaves its whole build (6.1 GB on the robot).
    assert len(first) == 1 and (first[0] / 'index.faiss').stat().st_size > 5000 * DIMENSION * 4
    assert _stamps(target) == list(range(BASE_PLACES))  # the published version is intact
    second = _kill_a_saver(tmp_path, target)  # killed too, but only after removing the first build
    assert len(second) == 1 and second != first
    PlaceDatabase.load(target, model_fingerprint=FINGERPRINT, dimension=DIMENSION).save(target)
    assert not list(target.glob('.build-*'))
    assert sorted(p.name for p in target.iterdir())[:2] == ['.lock', CURRENT_POINTER]


def test_abandoned_builds_are_removed_even_when_the_next_save_fails(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / 'map'
    database = _base_map(target)
    builds = _kill_a_saver(tmp_path, target)
    orphan = target / 'v000007-0123abcd'  # renamed, then killed before CURRENT named it
    orphan.mkdir()
    (target / f'.{CURRENT_POINTER}.tmp-0123').write_text('v000007-0123abcd\n')
    assert builds

    def disk_full(*args: object) -> None:
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr(place_database_module, 'write_version', disk_full)
    with pytest.raises(DatabaseError, match='No space left on device'):
        database.save(target)  # the abandoned builds went first, freeing their space
    assert sorted(p.name for p in target.iterdir() if p.name != '.lock') == [
        CURRENT_POINTER, (target / CURRENT_POINTER).read_text().strip()]
    assert _stamps(target) == list(range(BASE_PLACES))


def test_a_first_save_killed_before_its_pointer_does_not_block_the_directory(tmp_path: Path) -> None:
    target = tmp_path / 'map'
    target.mkdir()
    (target / '.lock').touch()
    (target / 'v000001-0123abcd').mkdir()  # complete, but never named by CURRENT
    (target / '.build-1234').mkdir()
    saved = _base_map(target).save(target)
    assert sorted(p.name for p in target.iterdir()) == ['.lock', CURRENT_POINTER, saved.name]


_OTHER_SAVER = """
import sys
import numpy as np
from fe_fusion_vpr_ros.database import Place, PlaceDatabase

database = PlaceDatabase.create({dimension}, '{fingerprint}')
database.add(np.ones((3, {dimension}), np.float32), [Place(stamp_ns=i) for i in (7, 8, 9)])
print('saving', flush=True)
print('saved', database.save(sys.argv[1], replace=True).name, flush=True)  # replaces the map on purpose
"""


def test_a_live_writers_build_is_left_alone(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / 'map'
    database = _base_map(target)
    inside, release = threading.Event(), threading.Event()
    real_write = place_database_module.write_version
    builds: list[Path] = []

    def slow_write(build: Path, *args: object) -> None:
        builds.append(build)
        inside.set()
        assert release.wait(timeout=60)
        real_write(build, *args)

    monkeypatch.setattr(place_database_module, 'write_version', slow_write)
    saver = threading.Thread(target=database.save, args=(target,))
    saver.start()
    assert inside.wait(timeout=60)
    other = subprocess.Popen([sys.executable, str(_script(tmp_path, 'other.py', _OTHER_SAVER)), str(target)],
                             env=_environment(), stdout=subprocess.PIPE, text=True)
    try:
        assert other.stdout.readline().strip() == 'saving'
        time.sleep(1.0)  # the other process waits for the writer lock meanwhile
        assert other.poll() is None and builds[0].is_dir()  # this live writer's build is untouched
        release.set()
        saver.join(timeout=60)
        assert other.stdout.readline().startswith('saved v000003-')  # it ran after this save
    finally:
        release.set()
        assert other.wait(timeout=60) == 0
        other.stdout.close()
    assert _stamps(target) == [7, 8, 9]
    with pytest.raises(ConcurrentWriteError):  # and this database now knows it is behind
        database.save(target)


# ------------------------------------------------------------------ modes
@pytest.fixture(params=[0o022, 0o002, 0o077])
def umask(request: pytest.FixtureRequest) -> Iterator[int]:
    previous = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(previous)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_saved_files_follow_the_umask(tmp_path: Path, umask: int) -> None:
    # The cause: tempfile ignores the umask, so whatever was renamed from it was private.
    fd, name = tempfile.mkstemp(dir=tmp_path)
    os.close(fd)
    assert _mode(Path(name)) == 0o600 and _mode(Path(tempfile.mkdtemp(dir=tmp_path))) == 0o700
    target = tmp_path / 'map'
    version = _base_map(target).save(target)
    files = [target / '.lock', target / CURRENT_POINTER, *version.iterdir()]
    assert {path.name: _mode(path) for path in files} == {path.name: 0o666 & ~umask for path in files}
    assert _mode(version) == 0o777 & ~umask
    written = atomic_write_text(tmp_path / 'result.json', '{}')
    assert _mode(written) == 0o666 & ~umask
    with atomic.atomic_directory(tmp_path / 'cache') as staged:
        (staged / 'entry').write_text('x')
    assert _mode(tmp_path / 'cache') == 0o777 & ~umask
