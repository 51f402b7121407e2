"""``fe-fusion-vpr``: one entry point for the offline tools.

Sub-commands live in their own modules and are imported only when used, so ``--help``
stays fast and a tool's heavy imports (torch, faiss) are paid only by that tool. Each
entry maps a name to ``module:function``; the function takes the remaining argv and
returns an exit code.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from fe_fusion_vpr_ros.errors import FeFusionVprError

__all__ = ['COMMANDS', 'main']

#: name -> (``module:function``, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    'build-map': ('fe_fusion_vpr_ros.tools.build_map:main', 'build a place database from bags (+ GPS files)'),
    'db-info': ('fe_fusion_vpr_ros.tools.db_info:main', 'print a place database manifest and counts'),
    'demo': ('fe_fusion_vpr_ros.demo.demo:main', 'run the end-to-end demo on built-in data'),
    'evaluate': ('fe_fusion_vpr_ros.tools.evaluate:main', 'Recall@N, PR curve and F1-max of query bags on a map'),
    'events-info': ('fe_fusion_vpr_ros.tools.events_info:main', 'decode the event topics of a bag and summarize them'),
    'gps-offset': ('fe_fusion_vpr_ros.tools.gps_offset:main',
                   "estimate a GPS logger's clock offset from a recording's event activity"),
    'listen': ('fe_fusion_vpr_ros.node.listen:main', "print vpr_node's loop-closure candidates as they arrive"),
    'live-demo': ('fe_fusion_vpr_ros.demo.live_demo:main',
                  'vpr_node live on the simulated drives (play -> node -> listen), judged against ground truth'),
    'model-info': ('fe_fusion_vpr_ros.tools.model_info:main', 'describe a model config or verify a checkpoint'),
    'play': ('fe_fusion_vpr_ros.node.play:main', 'publish a bag into DDS (images, events, positions, /clock)'),
    'run-bag': ('fe_fusion_vpr_ros.tools.run_bag:main', "the node's loop closures from bags, as JSON lines"),
    'simulate': ('fe_fusion_vpr_ros.tools.simulate:main', 'write synthetic multi-condition driving bags'),
    'train': ('fe_fusion_vpr_ros.tools.train:main', 'train the network on your traverses (triplet ranking loss)'),
}


def _usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = [f'  {name:<{width}}  {help_text}' for name, (_, help_text) in sorted(COMMANDS.items())]
    return 'usage: fe-fusion-vpr COMMAND [ARGS...]\n\ncommands:\n' + '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch to a sub-command; errors on bad input print one line and exit 2."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in {'-h', '--help'}:
        print(_usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f'fe-fusion-vpr: unknown command {name!r}; expected one of {", ".join(sorted(COMMANDS))}',
              file=sys.stderr)
        return 2
    module_name, function_name = COMMANDS[name][0].split(':')
    command = getattr(importlib.import_module(module_name), function_name)
    try:
        return int(command(rest) or 0)
    except FeFusionVprError as err:
        print(f'fe-fusion-vpr {name}: error: {err}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
