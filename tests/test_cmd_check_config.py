"""`kpiod check-config`: the shipped SITL configuration passes with a summary; an unknown key, a
wrong type, a value out of range and a malformed file each exit 2 with a message, never a
traceback; and every configuration `kpiod run` refuses at start-up — the shipped vehicle example
with its simulator-fitted model, a `tcpin:` endpoint, a host name, a missing model file — is
refused with the message `run` logs and the same exit code 2."""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import pytest

from kpiod.commands import check_config
from kpiod.loop import EXIT_BAD_INPUT
from kpiod.loop import run as run_daemon

EXAMPLE = Path(__file__).resolve().parents[1] / "etc" / "kpiod.toml"
SITL = Path(__file__).resolve().parents[1] / "etc" / "sitl.toml"


def check(path, *extra: str) -> int:
    parser = argparse.ArgumentParser()
    check_config.add_arguments(parser)
    return check_config.run(parser.parse_args([str(path), *extra]))


def variant(tmp_path, old: str, new: str) -> Path:
    text = EXAMPLE.read_text()
    assert old in text
    path = tmp_path / "kpiod.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_the_shipped_sitl_configuration_is_valid(tmp_path, capsys):
    assert check(SITL, "--state-dir", str(tmp_path)) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and "valid" in out and "controller kpio," in out
    assert f"ctl {tmp_path / 'ctl.sock'}" in out  # where the daemon will put it


def run_refusal(path: Path, state_dir: Path) -> dict:
    """What `kpiod run` logs when it refuses `path` at start-up (exit 2)."""
    stream = io.StringIO()
    code = run_daemon(path, state_dir, rt_priority=0, lock_memory=False, stream=stream,
                      environ={})
    assert code == EXIT_BAD_INPUT
    return json.loads(stream.getvalue().splitlines()[-1].partition(">")[2])


@pytest.mark.parametrize("old, new, event, says", [
    (None, None, "bad_core", "fitted on simulated data"),
    ('endpoint = "tcp:127.0.0.1:5777"', 'endpoint = "tcpin:127.0.0.1:5777"', "bad_config",
     "$.autopilot.endpoint: expected an endpoint udpin|udpout|tcp:HOST:PORT"),
    ('host = "192.168.2.95"', 'host = "waterlinked-dvl.local"', "bad_config",
     "$.dvl: host 'waterlinked-dvl.local' is not a numeric IP address"),
    ('model_file = ""', 'model_file = "/nonexistent/model.npz"', "bad_model",
     "/nonexistent/model.npz"),
], ids=["the shipped sim model", "tcpin endpoint", "host name", "missing model file"])
def test_check_config_refuses_what_run_refuses_with_the_same_message(
        tmp_path, capsys, old, new, event, says):
    path = EXAMPLE if old is None else variant(tmp_path, old, new)
    logged = run_refusal(path, tmp_path)
    assert logged["event"] == event and says in logged["error"]
    capsys.readouterr()
    assert check(path, "--state-dir", str(tmp_path)) == EXIT_BAD_INPUT
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == f"kpiod check-config: {logged['error']}\n"


@pytest.mark.parametrize("old, new, expected", [
    ("late_max = 5", "late_max = 5\nlate_mx = 5",
     "$.loop: unknown key(s) ['late_mx']"),
    ("depth_max_m = 30.0", 'depth_max_m = "30"',
     "$.safety.depth_max_m: expected float, got str '30'"),
    ("watchdog_s = 0.6", "watchdog_s = 20.0",
     "$.dvl.watchdog_s: 20.0 outside [0.05, 10] s"),
], ids=["unknown key", "wrong type", "out of range"])
def test_a_bad_value_exits_2_naming_the_key_path(tmp_path, capsys, old, new, expected):
    assert check(variant(tmp_path, old, new)) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert expected in captured.err and str(tmp_path / "kpiod.toml") in captured.err


def test_an_unreadable_file_exits_2(tmp_path, capsys):
    assert check(tmp_path / "absent.toml") == 2
    assert "cannot read" in capsys.readouterr().err


def test_a_toml_nested_3000_deep_exits_2_with_a_message(tmp_path, capsys):
    path = tmp_path / "deep.toml"
    path.write_text("schema_version = 1\na = " + "[" * 3000 + "]" * 3000 + "\n")
    assert check(path) == 2
    assert capsys.readouterr().err == f"kpiod check-config: {path}: $: not valid TOML: nested too deeply\n"
