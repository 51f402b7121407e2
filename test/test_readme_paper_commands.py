"""The README's "Reproduce the paper" blocks use only sub-commands and options that exist.

Nobody can run them here (the datasets are not in this environment), so each command of
that section is checked against the ``--help`` of the sub-command it calls: every
``--option`` it passes must be one that sub-command declares.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from fe_fusion_vpr_ros.cli import main

README = Path(__file__).resolve().parents[1] / 'README.md'


def _paper_commands() -> list[list[str]]:
    text = README.read_text()
    section = text[text.index('## Reproduce the paper'):]
    section = section[:section.index('\n## ', 1)]
    commands = []
    for block in re.findall(r'```bash\n(.*?)```', section, flags=re.S):
        for command in block.replace('\\\n', ' ').splitlines():
            if command.startswith('fe-fusion-vpr '):
                commands.append(shlex.split(command, comments=True)[1:])
    return commands


def _declared_options(subcommand: str, capsys: pytest.CaptureFixture[str]) -> set[str]:
    with pytest.raises(SystemExit):
        main([subcommand, '--help'])
    return set(re.findall(r'(--[a-z0-9-]+)', capsys.readouterr().out))


def test_every_paper_command_uses_options_its_subcommand_declares(capsys: pytest.CaptureFixture[str]) -> None:
    commands = _paper_commands()
    # Four Brisbane and two DDD20 experiments, each a train, a build-map and an evaluate.
    assert [words[0] for words in commands].count('train') == 6
    assert [words[0] for words in commands].count('evaluate') == 6
    declared: dict[str, set[str]] = {}
    for words in commands:
        options = declared.setdefault(words[0], _declared_options(words[0], capsys))
        used = {word.split('=')[0] for word in words[1:] if word.startswith('--')}
        assert used <= options, f'{words[0]}: {sorted(used - options)} not declared'
