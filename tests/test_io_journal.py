"""The journald logger: one JSON object per line, prefixed with the syslog priority of its
level, filtered by level; events logged at the level they carry."""

from __future__ import annotations

import io
import json

import pytest

from kpiod.io.journal import log_event, make_logger


def lines(stream: io.StringIO) -> list[tuple[str, dict]]:
    out = []
    for line in stream.getvalue().splitlines():
        prefix, _, body = line.partition(">")
        out.append((prefix + ">", json.loads(body)))
    return out


def test_levels_map_to_syslog_prefixes_and_json_bodies():
    stream = io.StringIO()
    log = make_logger(stream, "debug")
    log.debug("d")
    log.info("started", config="/etc/kpiod/kpiod.toml")
    log.warning("link_down", link="dvl")
    log.error("bad_config", error="$.loop.rate_hz: expected float")
    log.critical("internal_fault")
    got = lines(stream)
    assert [prefix for prefix, _ in got] == ["<7>", "<6>", "<4>", "<3>", "<2>"]
    assert got[1][1]["event"] == "started" and got[1][1]["config"] == "/etc/kpiod/kpiod.toml"
    assert got[1][1]["level"] == "info" and got[1][1]["timestamp"].endswith("Z")


def test_the_level_filters():
    stream = io.StringIO()
    log = make_logger(stream, "warning")
    log.info("quiet")
    log.warning("loud")
    assert [body["event"] for _, body in lines(stream)] == ["loud"]


def test_core_events_are_logged_at_their_level_without_mutating_them():
    stream = io.StringIO()
    log = make_logger(stream)
    event = {"event": "failsafe", "tick": 42, "level": "warning", "state": "HOLD"}
    log_event(log, event)
    log_event(log, {"event": "engaged", "tick": 43, "level": "bogus"})
    (p1, b1), (p2, b2) = lines(stream)
    assert (p1, b1["event"], b1["tick"], b1["state"]) == ("<4>", "failsafe", 42, "HOLD")
    assert (p2, b2["level"]) == ("<6>", "info")
    assert event == {"event": "failsafe", "tick": 42, "level": "warning", "state": "HOLD"}


def test_an_unknown_level_name_is_a_value_error():
    with pytest.raises(ValueError, match="log level 'loud'"):
        make_logger(io.StringIO(), "loud")
