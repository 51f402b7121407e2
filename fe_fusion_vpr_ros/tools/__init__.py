"""The ``fe-fusion-vpr`` sub-commands, one module each, above the core they use.

Each module's ``main(argv)`` parses its arguments and returns an exit code;
:mod:`fe_fusion_vpr_ros.cli` dispatches to them. Nothing in the core or the node imports
this package; the demo wing (:mod:`fe_fusion_vpr_ros.demo`) sits above it.
"""

from __future__ import annotations

__all__: list[str] = []
