"""Layering and lint: the core stays ROS-free, msg_adapters stays numpy-only, code is clean.

Layers, bottom up: ``msg_adapters`` (ROS messages <-> numpy), the core (every
``fe_fusion_vpr_ros`` subpackage and module but those below), the rclpy node
(``fe_fusion_vpr_ros.node``), the tools (``fe_fusion_vpr_ros.tools``,
``fe_fusion_vpr_ros.cli``) and the demo wing (``fe_fusion_vpr_ros.demo``). A module imports
only its own layer or those below, and the core's subpackages import each other without
cycles. Only the node and the demo wing may import rclpy. ``fe_fusion_vpr_ros.testing``
(inputs and references shared by the tests and the benchmarks) sits on the core like any
of its subpackages, but only the tests and benchmarks import it: nothing in the package does.
"""

from __future__ import annotations

import ast
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import fe_fusion_vpr_ros

#: The packages that may import rclpy (left out of the ROS-free import check).
CORE_EXCLUDED = ('fe_fusion_vpr_ros.node', 'fe_fusion_vpr_ros.demo')
#: The layers above the core, bottom up.
LAYERS_ABOVE_CORE: tuple[tuple[str, ...], ...] = (
    ('fe_fusion_vpr_ros.node',),
    ('fe_fusion_vpr_ros.tools', 'fe_fusion_vpr_ros.cli'),
    ('fe_fusion_vpr_ros.demo',),
)
ABOVE_CORE = tuple(package for layer in LAYERS_ABOVE_CORE for package in layer)
TEST_SUPPORT = 'fe_fusion_vpr_ros.testing'


def _imports(repo_root: Path) -> dict[str, set[str]]:
    """Module name -> the fe_fusion_vpr_ros modules it imports (anywhere in the file)."""
    graph: dict[str, set[str]] = {}
    for path in sorted((repo_root / 'fe_fusion_vpr_ros').rglob('*.py')):
        parts = path.relative_to(repo_root).with_suffix('').parts
        name = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                found |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module)
        graph[name] = {module for module in found if module.split('.')[0] == 'fe_fusion_vpr_ros'}
    return graph


def _layer(module: str) -> int:
    """0 for the core, else 1 + the index of the module's layer in :data:`LAYERS_ABOVE_CORE`."""
    for level, packages in enumerate(LAYERS_ABOVE_CORE, start=1):
        if any(module == package or module.startswith(f'{package}.') for package in packages):
            return level
    return 0


def _unit(module: str) -> str:
    """The core unit of a module: its subpackage, or the top-level module itself."""
    return '.'.join(module.split('.')[:2])


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph, or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for successor in sorted(edges.get(node, ())):
            if state.get(successor) == 1:
                return [*stack[stack.index(successor):], successor]
            if successor not in state and (found := visit(successor)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_core_subpackages_import_each_other_without_cycles(repo_root: Path) -> None:
    edges: dict[str, set[str]] = {}
    for module, imported in _imports(repo_root).items():
        if module == 'fe_fusion_vpr_ros' or module.startswith(ABOVE_CORE):
            continue
        edges.setdefault(_unit(module), set()).update(
            _unit(target) for target in imported if _unit(target) not in {_unit(module), 'fe_fusion_vpr_ros'})
    assert _cycle(edges) is None, f'import cycle between core subpackages: {" -> ".join(_cycle(edges))}'


def test_no_module_imports_a_layer_above_its_own(repo_root: Path) -> None:
    names = ('the core', *(' / '.join(layer) for layer in LAYERS_ABOVE_CORE))
    for module, imported in _imports(repo_root).items():
        level = _layer(module)
        wrong = sorted(target for target in imported if _layer(target) > level)
        assert not wrong, f'{module} ({names[level]}) imports {wrong} from a layer above its own'


def test_the_layers_are_node_then_tools_then_demo() -> None:
    assert [_layer(m) for m in ('fe_fusion_vpr_ros.pipeline.loop_closure', 'fe_fusion_vpr_ros.node.vpr_node',
                                'fe_fusion_vpr_ros.tools.run_bag', 'fe_fusion_vpr_ros.cli',
                                'fe_fusion_vpr_ros.demo.live_demo', 'fe_fusion_vpr_ros.nodes')] == [0, 1, 2, 2, 3, 0]


def test_only_tests_and_benchmarks_import_the_test_support(repo_root: Path) -> None:
    for module, imported in _imports(repo_root).items():
        if module.startswith(TEST_SUPPORT):
            continue
        wrong = sorted(target for target in imported if target.startswith(TEST_SUPPORT))
        assert not wrong, f'{module} imports {wrong}: the test support is for test/ and bench/ only'


def test_tests_and_benchmarks_share_code_through_imports_not_sys_path(repo_root: Path) -> None:
    for path in sorted([*(repo_root / 'test').rglob('*.py'), *(repo_root / 'bench').rglob('*.py')]):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if (isinstance(node, ast.Attribute) and node.attr == 'path' and isinstance(node.value, ast.Name)
                    and node.value.id == 'sys'):
                pytest.fail(f'{path.relative_to(repo_root)}:{node.lineno} uses sys.path: shared code belongs in '
                            f'{TEST_SUPPORT} (or bench/_common.py for the benchmarks)')


def test_the_layer_checks_find_a_cycle() -> None:
    assert _cycle({'a': {'b'}, 'b': {'c'}, 'c': {'a'}}) == ['a', 'b', 'c', 'a']
    assert _cycle({'a': {'b'}, 'b': {'c'}}) is None


def _core_modules() -> list[str]:
    names = [
        info.name for info in pkgutil.walk_packages(fe_fusion_vpr_ros.__path__, 'fe_fusion_vpr_ros.')
        if not info.name.startswith(CORE_EXCLUDED)
    ]
    return ['fe_fusion_vpr_ros', 'msg_adapters', *names]


@pytest.mark.slow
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
    targets = [p for p in ('fe_fusion_vpr_ros', 'msg_adapters', 'test', 'bench', 'launch', 'examples', 'setup.py')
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
