"""Layering and lint: the core stays ROS-free, msg_adapters stays numpy-only, code is clean."""

from __future__ import annotations

import ast
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import fe_fusion_vpr_ros

CORE_EXCLUDED = ('fe_fusion_vpr_ros.node',)


def _core_modules() -> list[str]:
    names = [
        info.name for info in pkgutil.walk_packages(fe_fusion_vpr_ros.__path__, 'fe_fusion_vpr_ros.')
        if not info.name.startswith(CORE_EXCLUDED)
    ]
    return ['fe_fusion_vpr_ros', 'msg_adapters', *names]


def test_core_and_adapters_never_import_rclpy() -> None:
    modules = _core_modules()
    script = (
        'import importlib, sys\n'
        f'for name in {modules!r}:\n'
        '    importlib.import_module(name)\n'
        "ros = {'rclpy', 'rcl_interfaces', 'sensor_msgs'}\n"
        "leaked = sorted(m for m in sys.modules if m.split('.')[0] in ros)\n"
        'print(leaked)\n'
    )
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == '[]', f'ROS modules imported by the core: {result.stdout}'


def test_msg_adapters_depend_on_numpy_and_rosbags_image_only(repo_root: Path) -> None:
    allowed = {'numpy', 'rosbags', 'cv2', 'msg_adapters', '__future__', *sys.stdlib_module_names}
    for path in (repo_root / 'msg_adapters').rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                tops = {alias.name.split('.')[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                tops = {node.module.split('.')[0]}
            else:
                continue
            assert tops <= allowed, f'{path.name} imports {tops - allowed}: msg_adapters must stay numpy-only'


def test_ruff_lint_is_clean(repo_root: Path) -> None:
    ruff = shutil.which('ruff') or str(Path(sys.executable).with_name('ruff'))
    if not Path(ruff).exists():
        pytest.skip('ruff is not installed')
    targets = [p for p in ('fe_fusion_vpr_ros', 'msg_adapters', 'test', 'bench', 'setup.py')
               if (repo_root / p).exists()]
    result = subprocess.run([ruff, 'check', *targets], cwd=repo_root, capture_output=True, text=True,
                            check=False)
    assert result.returncode == 0, result.stdout + result.stderr


def test_cli_lists_commands_and_rejects_unknown_ones() -> None:
    from fe_fusion_vpr_ros.cli import main

    assert main(['--help']) == 0
    assert main(['no-such-command']) == 2


def test_resources_fall_back_to_the_source_tree_without_ament(repo_root: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    from fe_fusion_vpr_ros.resources import config_dir, models_dir

    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    assert models_dir() == repo_root / 'models'
    assert (config_dir() / 'vpr_node.yaml').is_file()
