"""Where the package's data lives: installed share/ directory or the source tree.

An installed package (colcon or system ROS 2) is found through ``ament_index_python``;
a source checkout (editable pip install, tests) falls back to the repository root, which
holds the same ``models/`` and ``config/`` folders; a plain ``pip install`` outside a ROS
environment (no ``AMENT_PREFIX_PATH``) to its install prefix's ``share/``, where
``setup.py`` puts them beside the ``lib/pythonX.Y/site-packages`` it installs the code to.
"""

from __future__ import annotations

from pathlib import Path

from fe_fusion_vpr_ros.errors import ConfigError

__all__ = ['PACKAGE_NAME', 'config_dir', 'models_dir', 'share_dir']

PACKAGE_NAME = 'fe_fusion_vpr_ros'
_SOURCE_ROOT = Path(__file__).resolve().parents[1]


def share_dir() -> Path:
    """Return the package's share directory (installed) or the source-tree root."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:  # ament_index_python absent: only a source checkout can work
        pass
    else:
        try:
            return Path(get_package_share_directory(PACKAGE_NAME))
        except (PackageNotFoundError, LookupError, ValueError, OSError):
            pass  # AMENT_PREFIX_PATH unset or lacks the package: use the source tree
    if (_SOURCE_ROOT / 'package.xml').is_file():
        return _SOURCE_ROOT
    # <prefix>/lib/pythonX.Y/site-packages/fe_fusion_vpr_ros/resources.py -> <prefix>/share/<package>
    ancestors = Path(__file__).resolve().parents
    installed = ancestors[min(4, len(ancestors) - 1)] / 'share' / PACKAGE_NAME
    if (installed / 'package.xml').is_file():
        return installed
    msg = (
        f'cannot find the {PACKAGE_NAME} share directory: not on AMENT_PREFIX_PATH, '
        f'{_SOURCE_ROOT} is not a source checkout and {installed} is not an installed one (no package.xml)'
    )
    raise ConfigError(msg)


def models_dir() -> Path:
    """Directory of model configurations (YAML) and trained checkpoints."""
    return share_dir() / 'models'


def config_dir() -> Path:
    """Directory of node parameter files."""
    return share_dir() / 'config'
