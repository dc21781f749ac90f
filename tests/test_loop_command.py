"""`kpiod run`'s arguments and its hand-over to the daemon."""

from __future__ import annotations

import argparse

import pytest

from kpiod.commands import run as command


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_defaults_match_the_systemd_unit():
    args = parse("--config", "/etc/kpiod/kpiod.toml", "--state-dir", "/var/lib/kpiod")
    assert (args.rt_priority, args.cpus, args.no_mlock, args.log_level) == (50, None, False, "info")


def test_cpus_and_priority_are_checked():
    assert parse("--config", "c", "--cpus", "2,3", "--rt-priority", "0").cpus == {2, 3}
    for bad in (
        ["--cpus", "x"],
        ["--cpus", ","],
        ["--rt-priority", "100"],
        ["--rt-priority", "-1"],
    ):
        with pytest.raises(SystemExit):
            parse("--config", "c", *bad)


def test_a_missing_config_file_exits_2(tmp_path, capsys):
    args = parse("--config", str(tmp_path / "absent.toml"), "--rt-priority", "0", "--no-mlock")
    assert command.run(args) == 2
    assert '"event": "bad_config"' in capsys.readouterr().out
