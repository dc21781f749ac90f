"""`kpiod --help` and every command's `--help` print and exit 0 (argparse %-formats help text)."""

from __future__ import annotations

import pytest

from kpiod.cli import COMMANDS, main


def test_the_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)
    assert "95 % interval" in out  # a literal % survives argparse's formatting


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_commands_help_prints(name, capsys):
    with pytest.raises(SystemExit) as info:
        main([name, "--help"])
    assert info.value.code == 0
    assert f"usage: kpiod {name}" in capsys.readouterr().out
