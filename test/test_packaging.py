"""What a ROS user installs: package.xml matches the imports, the launch file matches the node, a LICENSE."""

from __future__ import annotations

import ast
import dataclasses
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

#: Python import roots that are ROS packages (the ones package.xml must name).
ROS_PACKAGES = {'rclpy', 'rcl_interfaces', 'sensor_msgs', 'std_msgs', 'geometry_msgs', 'nav_msgs', 'std_srvs',
                'diagnostic_msgs', 'visualization_msgs', 'builtin_interfaces', 'ament_index_python', 'launch',
                'launch_ros'}


def _imported_roots(paths: list[Path]) -> set[str]:
    roots = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                roots |= {alias.name.split('.')[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots.add(node.module.split('.')[0])
    return roots


def test_package_xml_exec_depends_are_the_ros_packages_the_code_imports(repo_root: Path) -> None:
    manifest = ET.parse(repo_root / 'package.xml').getroot()
    depends = {element.text for element in manifest.iter('exec_depend')}
    sources = [*(repo_root / 'fe_fusion_vpr_ros').rglob('*.py'), *(repo_root / 'msg_adapters').rglob('*.py'),
               *(repo_root / 'launch').glob('*.launch.py')]
    imported = _imported_roots(sources) & ROS_PACKAGES
    assert imported == depends & ROS_PACKAGES, 'package.xml exec_depends and the imported ROS packages differ'
    assert manifest.findtext('license') == 'Apache-2.0'
    license_text = (repo_root / 'LICENSE').read_text()
    assert 'Apache License' in license_text and 'Version 2.0' in license_text


def test_the_launch_file_sets_only_parameters_the_node_declares(repo_root: Path) -> None:
    pytest.importorskip('rclpy')
    from fe_fusion_vpr_ros.node.vpr_node import NodeConfig
    from fe_fusion_vpr_ros.pipeline import PipelineConfig

    tree = ast.parse((repo_root / 'launch' / 'vpr_node.launch.py').read_text())
    arguments = next(node.value for node in tree.body if isinstance(node, ast.Assign)
                     and any(getattr(t, 'id', None) == 'ARGUMENTS' for t in node.targets))
    names = {key.value for key in arguments.keys}
    declared = {f.name for cls in (PipelineConfig, NodeConfig) for f in dataclasses.fields(cls)}
    assert names and names <= declared, f'launch arguments the node does not declare: {names - declared}'
    defaults = {key.value: value.value for key, value in zip(arguments.keys, arguments.values, strict=True)}
    fields = {f.name: f.default for cls in (PipelineConfig, NodeConfig) for f in dataclasses.fields(cls)}
    assert all(defaults[name] == fields[name] for name in names), 'launch defaults differ from the node defaults'
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description' for n in tree.body)


def test_the_parameter_file_applies_to_any_node_name_and_lists_every_parameter(repo_root: Path) -> None:
    import yaml

    pytest.importorskip('rclpy')
    from fe_fusion_vpr_ros.node.vpr_node import NodeConfig
    from fe_fusion_vpr_ros.pipeline import PipelineConfig

    content = yaml.safe_load((repo_root / 'config' / 'vpr_node.yaml').read_text())
    assert list(content) == ['/**']
    parameters = content['/**']['ros__parameters']
    fields = {f.name: f.default for cls in (PipelineConfig, NodeConfig) for f in dataclasses.fields(cls)}
    assert set(parameters) == set(fields)
    assert all(parameters[name] == fields[name] for name in fields), 'the file and the defaults differ'


@pytest.mark.slow
def test_a_plain_pip_install_outside_ros_finds_its_models_and_the_shipped_checkpoint(repo_root: Path,
                                                                                     tmp_path: Path) -> None:
    # Built from a copy, so the checkout gets no build/ folder; --ignore-installed, so pip
    # leaves this environment's own (editable) install of the package alone.
    source = tmp_path / 'source'
    for folder in ('fe_fusion_vpr_ros', 'msg_adapters', 'models', 'config', 'launch', 'resource'):
        shutil.copytree(repo_root / folder, source / folder, ignore=shutil.ignore_patterns('__pycache__'))
    for name in ('setup.py', 'setup.cfg', 'package.xml'):
        shutil.copy2(repo_root / name, source / name)
    prefix = tmp_path / 'prefix'
    subprocess.run([sys.executable, '-m', 'pip', 'install', '--quiet', '--no-deps', '--ignore-installed',
                    '--prefix', str(prefix), str(source)],
                   check=True, env={**os.environ, 'PIP_DISABLE_PIP_VERSION_CHECK': '1'}, timeout=300)
    site_packages = next(prefix.glob('lib/python*/site-packages'))
    # No ROS environment: nothing on AMENT_PREFIX_PATH, and not run from a checkout.
    env = {key: value for key, value in os.environ.items() if key not in ('AMENT_PREFIX_PATH', 'PYTHONPATH')}
    env['PYTHONPATH'] = str(site_packages)
    where = subprocess.run([sys.executable, '-c', 'import fe_fusion_vpr_ros.resources as r; '
                            'print(r.__file__); print(r.share_dir())'],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert where.returncode == 0, where.stderr
    module, share = where.stdout.split()
    assert Path(module).is_relative_to(site_packages) and Path(share) == prefix / 'share' / 'fe_fusion_vpr_ros'
    info = subprocess.run([str(prefix / 'bin' / 'fe-fusion-vpr'), 'model-info', '--checkpoint', 'fe_fusion_general'],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert info.returncode == 0, info.stderr
    from fe_fusion_vpr_ros.network import load_checkpoint

    expected = load_checkpoint(repo_root / 'models' / 'fe_fusion_general.pt').fingerprint
    assert f'fingerprint: {expected}' in info.stdout
    assert f'checkpoint: {prefix / "share" / "fe_fusion_vpr_ros" / "models" / "fe_fusion_general.pt"}' in info.stdout
