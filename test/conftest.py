"""Shared fixtures: paths to the repository and to the real event recordings, process-state checks."""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
EVENT_PACKETS = REPO_ROOT.parent / 'shared' / 'data' / 'event_packets'


@pytest.fixture(autouse=True, scope='session')
def _private_export_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Runtime exports (OpenVINO) of the tests go to a temporary cache, never the user's.

    So does torch's compile cache: the first optimizer of a process imports ``torch._dynamo``,
    which creates that directory and sets ``TORCHINDUCTOR_CACHE_DIR`` to it when unset. And
    OpenCV is imported here: its first import (through the package, in whichever test comes
    first) prepends its libraries to ``LD_LIBRARY_PATH``, a change that no test makes.
    """
    os.environ['FE_FUSION_VPR_CACHE_DIR'] = str(tmp_path_factory.mktemp('export_cache'))
    os.environ['TORCHINDUCTOR_CACHE_DIR'] = str(tmp_path_factory.mktemp('torchinductor_cache'))
    import cv2  # noqa: F401


# pytest itself sets this one around each phase of a test.
_PYTEST_ENVIRONMENT = ('PYTEST_CURRENT_TEST',)


def _environment() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in _PYTEST_ENVIRONMENT}


def _set_environment(values: dict[str, str]) -> None:
    for name in set(_environment()) - set(values):
        del os.environ[name]
    os.environ.update(values)


def _cwd() -> str | None:
    try:
        return os.getcwd()
    except FileNotFoundError:  # a directory removed under the process: nothing to compare or return to
        return None


def _torch_threads() -> int | None:
    # Not imported yet: no test can have changed its threads (and importing it costs seconds).
    torch = sys.modules.get('torch')
    return torch.get_num_threads() if torch is not None else None


def _handler(signum: signal.Signals) -> tuple[Callable[[], Any], Callable[[Any], object]]:
    return lambda: signal.getsignal(signum), lambda handler: signal.signal(signum, handler)


# What a test may change for every later test of its process: name -> (read it, set it back).
# None read before a test is not compared (a handler installed outside Python cannot be put back).
_PROCESS_STATE: dict[str, tuple[Callable[[], Any], Callable[[Any], object]]] = {
    'SIGINT handler': _handler(signal.SIGINT),
    'SIGTERM handler': _handler(signal.SIGTERM),
    'os.environ': (_environment, _set_environment),
    'cwd': (_cwd, os.chdir),
    'torch.get_num_threads()': (_torch_threads, lambda threads: sys.modules['torch'].set_num_threads(threads)),
}


def _describe_change(what: str, before: Any, after: Any) -> str:
    if what != 'os.environ':
        return f'{what} {before!r} -> {after!r}'
    added = sorted(set(after) - set(before))
    removed = sorted(set(before) - set(after))
    changed = sorted(k for k in set(before) & set(after) if before[k] != after[k])
    return f'os.environ: added {added}, removed {removed}, changed {changed}'


@pytest.fixture(autouse=True)
def _process_state_is_restored(_private_export_cache: None) -> Iterator[None]:
    """Every test leaves signal handlers, ``os.environ``, the cwd and torch's threads as it found them.

    They outlive the test: a test that changes them (to run the trainer with SIGINT ignored,
    say) must undo it (``monkeypatch``, ``try``/``finally``), or the tests after it in the
    same process run in another world. A change fails the test, naming it, and is undone so
    that the next tests are not affected. The snapshot is taken after the session's
    ``_private_export_cache`` has set its variable.
    """
    before = {what: read() for what, (read, _) in _PROCESS_STATE.items()}
    yield
    after = {what: read() for what, (read, _) in _PROCESS_STATE.items()}
    changes = [what for what in before if before[what] is not None and after[what] != before[what]]
    for what in changes:
        _PROCESS_STATE[what][1](before[what])
    if changes:
        details = '; '.join(_describe_change(what, before[what], after[what]) for what in changes)
        pytest.fail(f'the test changed process-wide state and did not restore it: {details}', pytrace=False)


@pytest.fixture
def torch_threads_restored() -> Iterator[None]:
    """Torch's threads put back after a test whose code sets them as a process of its own would.

    A pipeline with ``torch_threads`` (``run-bag``, ``LoopClosurePipeline``) sets them for the
    whole process, which is what the node's process wants and what a test's must undo.
    """
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope='session')
def event_packets_dir() -> Path:
    if not EVENT_PACKETS.is_dir():
        pytest.skip(f'real event recordings not found at {EVENT_PACKETS}')
    return EVENT_PACKETS


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> int:
    """Isolate a DDS test: its own domain id, discovery on this machine only."""
    import random

    # Parallel workers (pytest-xdist, gw0, gw1, ...) share a parent: one random base per run,
    # then one domain per worker, so two workers' DDS tests never hear each other.
    worker = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0').removeprefix('gw') or 0)
    domain = (random.Random(os.getppid()).randint(0, 99) + worker) % 100 + 1
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain


# ---------------------------------------------------------------------- shared simulated drives, markers
from typing import TYPE_CHECKING  # noqa: E402  (imports of this block kept in it, for merges)

if TYPE_CHECKING:
    from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives


@pytest.fixture(scope='session')
def simulated_drive(tmp_path_factory: pytest.TempPathFactory) -> SimulatedDrives:
    """``simulated_drive(world_seed, condition, traverse_seed, route_length=..., fmt=..., **config)``.

    A simulated drive written as a bag, rendered once per session (per pytest-xdist worker)
    for each set of parameters and shared by every module that asks for the same one:
    rendering is what these tests spend most of their time on. The bag is read-only: copy
    it before damaging it. See :mod:`fe_fusion_vpr_ros.testing.simulated_drives`.
    """
    from fe_fusion_vpr_ros.testing.simulated_drives import SimulatedDrives

    return SimulatedDrives(tmp_path_factory.mktemp('simulated_drives'))


@pytest.fixture(scope='session')
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A YAML config of the small test network (64x64 input, 8 clusters, 32 channels): the tools' ``--model``."""
    import yaml

    from fe_fusion_vpr_ros.network import DEFAULT_MODEL, load_model_config
    from fe_fusion_vpr_ros.testing.training_inputs import TINY

    path = tmp_path_factory.mktemp('model') / 'tiny.yaml'
    path.write_text(yaml.safe_dump(load_model_config({**load_model_config(DEFAULT_MODEL).to_dict(), **TINY}).to_dict()))
    return str(path)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test that talks over DDS (it requests ``ros_domain``) with ``dds``."""
    for item in items:
        if 'ros_domain' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.dds)
