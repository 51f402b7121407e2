"""Shared fixtures: paths to the repository and to the real event recordings."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope='session')
def _private_export_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Runtime exports (OpenVINO) of the tests go to a temporary cache, never the user's."""
    import os

    os.environ['FE_FUSION_VPR_CACHE_DIR'] = str(tmp_path_factory.mktemp('export_cache'))
EVENT_PACKETS = REPO_ROOT.parent / 'shared' / 'data' / 'event_packets'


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
    import os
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

    from fe_fusion_vpr_ros.network import load_model_config
    from fe_fusion_vpr_ros.testing.training_inputs import TINY

    path = tmp_path_factory.mktemp('model') / 'tiny.yaml'
    path.write_text(yaml.safe_dump(load_model_config({**load_model_config('fe_fusion').to_dict(), **TINY}).to_dict()))
    return str(path)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test that talks over DDS (it requests ``ros_domain``) with ``dds``."""
    for item in items:
        if 'ros_domain' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.dds)
