"""The daemon with `assumed_delay_s = "auto"` (kpio-exact, and kpio's moving chain) flying the
SITL over real sockets (the shell in
lockstep, tools/make_captures.py): it runs its initial delay (2 s) until the first estimate,
then the SITL's delay to the tick, and says so
in `ctl status`, NAMED_VALUE_FLOAT and the recording (a `delay_switch` event, the controller
summary's τ and τ̂)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from kpiod import DT_S
from kpiod.core import SUMMARY_PARTS
from kpiod.protocol.mavlink import MavlinkCodec
from kpiod.record.format import Channel, summary_map
from kpiod.record.reader import open_segments
from tests.conftest import load_make_captures

TAU_S = 1.0


@pytest.fixture(scope="module", params=["kpio-exact", "kpio"])
def flight(tmp_path_factory, request):
    """25 s of the SITL at τ = 1 s: engage at 6 s, the set-point step of the nominal capture at
    7 s; the core, its status every second, the recording."""
    tool = load_make_captures()
    faults = [{"fault": "topside_engage", "at_s": 6.0},
              {**tool.NOMINAL[1], "at_s": 7.0}]
    statuses, cores = [], []

    def look(k, core):
        if k % 25 == 0:
            statuses.append((k, core.status()))
        cores[:] = [core]

    out = tool.capture(tmp_path_factory.mktemp("auto") / "auto.kprec", 25.0, faults,
                       controller=request.param, delay_s=TAU_S, assumed_delay_s="auto",
                       on_tick=look)
    return cores[0], statuses, out


def _frames(path: Path, channel: int):
    for reader in open_segments(path):
        for frame in reader:
            if frame.channel == channel:
                yield frame


def test_status_says_searching_then_the_sitls_delay(flight):
    core, statuses, _ = flight
    first = statuses[2][1]["delay"]
    assert first["mode"] == "auto" and first["state"] == "searching"
    assert first["estimate_s"] is None and first["running_s"] == pytest.approx(2.0)
    last = core.status()["delay"]
    assert last["state"] == "following" and last["confident"]
    assert last["estimate_s"] == pytest.approx(TAU_S, abs=DT_S * 1.01)
    assert last["running_s"] == last["estimate_s"]
    assert any(s["engaged"] for _, s in statuses)


def test_the_recording_holds_the_switch_event_and_the_delay_in_the_controller_summary(flight):
    _, _, path = flight
    events = [f.payload for f in _frames(path, Channel.EVENT)]
    switches = [e for e in events if e.get("event") == "delay_switch"]
    assert switches and switches[0]["from_s"] == pytest.approx(2.0)
    assert switches[-1]["to_s"] == pytest.approx(TAU_S, abs=DT_S * 1.01)
    rows = [summary_map(f.payload, SUMMARY_PARTS["controller"])
            for f in _frames(path, Channel.CONTROLLER)]
    assert math.isnan(rows[0]["tau_hat_s"]) and rows[0]["tau_run_s"] == pytest.approx(2.0)
    assert rows[-1]["tau_hat_s"] == pytest.approx(TAU_S, abs=DT_S * 1.01)
    assert rows[-1]["tau_run_s"] == rows[-1]["tau_hat_s"]


def test_the_autopilot_receives_the_estimate_as_named_values(flight):
    _, _, path = flight
    codec, values = MavlinkCodec(255, 0), {}
    for frame in _frames(path, Channel.TX_AUTOPILOT):
        for msg in codec.parse(frame.payload):
            if msg.get_type() == "NAMED_VALUE_FLOAT":
                name = msg.name.decode() if isinstance(msg.name, bytes) else msg.name
                values.setdefault(name.rstrip("\x00"), []).append(msg.value)
    assert math.isnan(values["KP_TAU"][0]) and values["KP_TAUOK"][0] == 0.0
    assert values["KP_TAU"][-1] == pytest.approx(TAU_S, abs=DT_S * 1.01)
    assert values["KP_TAUOK"][-1] == 1.0 and 0.5 < values["KP_TAUC"][-1] <= 1.0


def test_a_replay_of_the_auto_flight_is_identical_bit_for_bit(flight):
    from kpiod.analysis.replay import replay

    _, _, path = flight
    result = replay(path)
    assert result.identical, result.first_difference
    assert result.ticks > 600 and result.lost == [] and result.bad_frames == 0
