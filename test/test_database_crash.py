"""A save killed at any point leaves the previous database loadable and intact.

Two ways of killing a real saving process with SIGKILL: deterministically just before
each file-system step of the save (fsync, rename, delete: patched in the child to kill
itself at the Nth one), and at random moments while it saves a larger map repeatedly.
After every kill the parent loads the map and checks it is one complete version,
place for place.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.database import PlaceDatabase

FINGERPRINT = '00c0ffee00c0ffee'
REPO_ROOT = Path(__file__).resolve().parents[1]

# The child builds version `count` deterministically: rows 0..count-1 of one seeded matrix.
_CHILD_COMMON = """
import os, shutil, signal, sys, tempfile
import numpy as np
from fe_fusion_vpr_ros.database import Place, PlaceDatabase

ROWS, DIMENSION = {rows}, {dimension}
table = np.random.default_rng(11).standard_normal((ROWS + 1000, DIMENSION)).astype(np.float32)

def database(count):
    db = PlaceDatabase.create(DIMENSION, '{fingerprint}')
    db.add(table[:count], [Place(stamp_ns=i, sequence=f'v{{count}}') for i in range(count)])
    return db
"""

_CHILD_STEP_KILL = """
target, kill_at = sys.argv[1], int(sys.argv[2])
database(ROWS).save(target)
steps = 0
def dying(function):
    def step(*args, **kwargs):
        global steps
        steps += 1
        if steps == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return function(*args, **kwargs)
    return step
for module, name in ((os, 'fsync'), (os, 'replace'), (shutil, 'rmtree'), (tempfile, 'mkdtemp')):
    setattr(module, name, dying(getattr(module, name)))
database(ROWS + 1).save(target, replace=True)  # a new database: it replaces the map on purpose
print('completed after', steps, 'steps', flush=True)
"""

_CHILD_SAVE_LOOP = """
target = sys.argv[1]
db = database(ROWS)
for count in range(ROWS + 1, ROWS + 1000):
    db.save(target, replace=True)  # the runs before this one left versions it never loaded
    print('saved', len(db), flush=True)
    db.add(table[count - 1:count], [Place(stamp_ns=count - 1, sequence=f'v{{count}}')])
"""


def _child(tmp_path: Path, body: str, rows: int, dimension: int) -> Path:
    script = tmp_path / 'child.py'
    header = _CHILD_COMMON.format(rows=rows, dimension=dimension, fingerprint=FINGERPRINT)
    script.write_text(textwrap.dedent(header) + textwrap.dedent(body))
    return script


def _environment() -> dict[str, str]:
    return {**os.environ, 'PYTHONPATH': str(REPO_ROOT), 'OMP_NUM_THREADS': '1'}


def _assert_complete_version(target: Path, rows: int, dimension: int, allowed: range) -> int:
    database = PlaceDatabase.load(target, model_fingerprint=FINGERPRINT, dimension=dimension)
    count = len(database)
    assert count in allowed
    table = np.random.default_rng(11).standard_normal((rows + 1000, dimension)).astype(np.float32)
    expected = table[:count] / np.linalg.norm(table[:count], axis=1, keepdims=True)
    stored = database._index.reconstruct_n(0, count)
    np.testing.assert_allclose(stored, expected, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(database.stamps_ns, np.arange(count))
    return count


def test_kill_before_each_save_step_keeps_a_complete_version(tmp_path: Path) -> None:
    rows, dimension = 200, 16
    script = _child(tmp_path, _CHILD_STEP_KILL, rows, dimension)
    outcomes = []
    for kill_at in range(1, 40):
        target = tmp_path / f'map-{kill_at}'
        run = subprocess.run([sys.executable, str(script), str(target), str(kill_at)],
                             env=_environment(), capture_output=True, text=True, timeout=60)
        if run.returncode == 0:
            assert 'completed' in run.stdout
            assert _assert_complete_version(target, rows, dimension, range(rows + 1, rows + 2)) == rows + 1
            break
        assert run.returncode == -signal.SIGKILL, run.stderr
        outcomes.append(_assert_complete_version(target, rows, dimension, range(rows, rows + 2)))
        # The next save after a crash cleans up and succeeds.
        PlaceDatabase.load(target, model_fingerprint=FINGERPRINT, dimension=dimension).save(target)
        assert sorted(p.name for p in target.iterdir())[:2] == ['.lock', 'CURRENT']
        assert len(list(target.iterdir())) == 3
    else:
        pytest.fail('the save never completed within 40 steps')
    assert outcomes[0] == rows and outcomes[-1] in (rows, rows + 1)
    assert len(outcomes) >= 8  # fsyncs, renames and deletes were all interrupted once


@pytest.mark.slow
def test_random_sigkill_during_repeated_saves(tmp_path: Path) -> None:
    rows, dimension = 20000, 128  # ~10 MB index: a kill mostly lands inside a write
    script = _child(tmp_path, _CHILD_SAVE_LOOP, rows, dimension)
    target = tmp_path / 'map'
    rng = random.Random(3)
    for _ in range(4):
        child = subprocess.Popen([sys.executable, str(script), str(target)], env=_environment(),
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().startswith('saved')
        time.sleep(rng.uniform(0.05, 0.4))
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
        child.stdout.close()
        _assert_complete_version(target, rows, dimension, range(rows, rows + 1000))
