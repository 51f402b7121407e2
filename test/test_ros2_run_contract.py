"""The ``ros2 run fe_fusion_vpr_ros vpr_node`` contract, checked the way ros2 run works.

``colcon build`` installs the package into a temporary workspace; the executable is then
resolved like ``ros2 run`` does (package prefix from ament_index with AMENT_PREFIX_PATH,
then ``lib/<package>/<executable>``), started, and must come up and stop cleanly on SIGINT.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a colcon install, then the installed node

PACKAGE = 'fe_fusion_vpr_ros'


@pytest.fixture(scope='module')
def colcon_install(repo_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    colcon = Path(sys.executable).with_name('colcon')
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    workspace = tmp_path_factory.mktemp('colcon_ws')
    result = subprocess.run(
        [str(colcon), '--log-base', 'log', 'build', '--paths', str(repo_root),
         '--build-base', 'build', '--install-base', 'install'],
        cwd=workspace, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    return workspace / 'install' / PACKAGE


def _installed_env(prefix: Path) -> dict[str, str]:
    site_packages = next((prefix / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = str(prefix)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(site_packages), env.get('PYTHONPATH')]))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _resolve_like_ros2_run(prefix: Path, executable: str) -> Path:
    """What ``ros2 run`` does: ament index -> package prefix -> lib/<pkg>/<executable>."""
    query = (
        'from ament_index_python.packages import get_package_prefix;'
        f'print(get_package_prefix({PACKAGE!r}))'
    )
    found = subprocess.run([sys.executable, '-c', query], env=_installed_env(prefix),
                           capture_output=True, text=True, check=True).stdout.strip()
    path = Path(found) / 'lib' / PACKAGE / executable
    assert path.is_file() and os.access(path, os.X_OK), f'{path} is not an executable'
    return path


def test_install_layout_has_share_files(colcon_install: Path) -> None:
    share = colcon_install / 'share' / PACKAGE
    assert (share / 'package.xml').is_file()
    assert (share / 'config' / 'vpr_node.yaml').is_file()
    assert (share / 'launch' / 'vpr_node.launch.py').is_file()
    assert (colcon_install / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE).is_file()
    # The models/config folders are data in share/, never a top-level Python package.
    assert not list((colcon_install / 'lib').glob('python3*/site-packages/models'))


def test_installed_package_finds_its_share_directory(colcon_install: Path) -> None:
    query = 'from fe_fusion_vpr_ros.resources import share_dir, models_dir; print(share_dir()); print(models_dir())'
    out = subprocess.run([sys.executable, '-c', query], env=_installed_env(colcon_install),
                         capture_output=True, text=True, check=True).stdout.split()
    assert out == [str(colcon_install / 'share' / PACKAGE), str(colcon_install / 'share' / PACKAGE / 'models')]


@pytest.mark.parametrize('executable', ['vpr_node'])
def test_ros2_run_starts_the_node_and_it_stops_on_sigint(colcon_install: Path, executable: str,
                                                        ros_domain: int) -> None:
    path = _resolve_like_ros2_run(colcon_install, executable)
    env = _installed_env(colcon_install)
    env['ROS_DOMAIN_ID'] = str(ros_domain)
    process = subprocess.Popen([str(path)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
    lines: list[str] = []
    try:
        # The full network's warm-up: seconds on an idle machine, over a minute on a loaded one.
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line)
            if 'vpr_node ready' in line:
                break
        assert any('vpr_node ready' in line for line in lines), ''.join(lines)
        process.send_signal(signal.SIGINT)
        returncode = process.wait(timeout=30)
    finally:
        process.kill()
        process.wait()
    assert returncode == 0, ''.join(lines) + (process.stdout.read() or '')


def test_cli_entry_point_is_installed(colcon_install: Path) -> None:
    path = _resolve_like_ros2_run(colcon_install, 'fe-fusion-vpr')
    result = subprocess.run([str(path), '--help'], env=_installed_env(colcon_install),
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0 and 'usage: fe-fusion-vpr' in result.stdout
