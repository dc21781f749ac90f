"""The SITL's A50 over its real protocols: JSON reports on TCP at the simulated DVL's own rate,
commands, several clients, the serial pty with CRCs, and the byte-level faults. Time is the
tick count (lockstep); the only waits are on sockets, with a timeout."""

from __future__ import annotations

import math
import select

import pytest
import serial
from test_sitl_support import TIMEOUT_S, A50Client, make_sitl

from kpiod.protocol.a50_serial import A50SerialDecoder, encode_serial_command
from kpiod.protocol.dvl_records import (
    DvlError,
    DvlPosition,
    DvlResponse,
    DvlTransducer,
    DvlVelocity,
)
from kpiod.sim.sensors import DvlPositionSample, DvlVelocitySample
from kpiod.sim.sitl_a50 import GYRO_CALIBRATION_S
from kpiod.sim.vehicle import NEUTRAL_PWM6, SimConfig, SimVehicle

TICKS = 250  # 10 s


@pytest.fixture
def sitl():
    s = make_sitl()
    yield s
    s.close()


def connect(sitl) -> A50Client:
    client = A50Client(sitl.ports()["a50"])
    sitl.poll(TIMEOUT_S)  # accept
    assert sitl.a50.clients >= 1
    return client


def marker(sitl, client: A50Client) -> int:
    """Receive everything sent so far: a get_config is answered at once, after it."""
    client.command(sitl, "get_config")
    client.until_response("get_config")
    return client.answered


def reports_until_marker(sitl, client: A50Client, ticks: int) -> list:
    """The records the A50 sends during the next `ticks` ticks."""
    start = marker(sitl, client)
    sitl.advance(ticks)
    return client.records[start:marker(sitl, client) - 1]


def test_tcp_reports_are_crlf_compact_json_one_per_sensor_event(sitl):
    twin = SimVehicle(SimConfig(delay_s=0.0))
    events = [e for _ in range(TICKS) for e in twin.step_tick(NEUTRAL_PWM6)]
    expected = [e for e in events if isinstance(e, DvlVelocitySample)]
    client = connect(sitl)
    records = reports_until_marker(sitl, client, TICKS)
    velocities = [r for r in records if isinstance(r, DvlVelocity)]
    positions = [r for r in records if isinstance(r, DvlPosition)]
    assert len(velocities) == len(expected)
    assert 50 <= len(velocities) <= 60  # 7 m altitude: range mode 2, 5–6 Hz
    assert [v.time_of_validity_us for v in velocities] == [e.time_of_validity_us for e in expected]
    assert [v.vx for v in velocities] == [e.vx for e in expected]
    assert len(positions) == sum(isinstance(e, DvlPositionSample) for e in events) == 49  # 5 Hz
    lines = bytes(client.raw).split(b"\n")
    assert lines[-1] == b""
    assert all(line.endswith(b"\r") and b", " not in line for line in lines[:-1])
    assert client.decoder.stats.errors == {}
    v = velocities[-1]
    assert v.valid and v.altitude_valid and len(v.beams) == 4 and all(b.valid for b in v.beams)
    assert v.altitude_m == pytest.approx(7.0, abs=0.5)


def test_reports_are_invalid_beyond_the_dvl_range():
    s = make_sitl(sim=SimConfig(delay_s=0.0, seafloor_depth_m=80.0))  # 77 m altitude
    try:
        client = connect(s)
        velocities = [r for r in reports_until_marker(s, client, 50) if isinstance(r, DvlVelocity)]
        assert velocities and not any(v.valid for v in velocities)
        assert all(math.isnan(v.altitude_m) and v.vx == 0.0 for v in velocities)
        assert not any(b.valid for v in velocities for b in v.beams)
    finally:
        s.close()


def test_commands_are_answered_on_the_connection_that_asked(sitl):
    asker, other = connect(sitl), connect(sitl)
    asker.command(sitl, "get_version_info")
    asker.command(sitl, "set_config", speed_of_sound=1480.0, range_mode="=2")
    asker.command(sitl, "set_config", speed_of_sound=5000.0)
    asker.command(sitl, "frobnicate")
    sitl.advance(1)
    version = asker.until_response("get_version_info")
    assert version.success and version.result["product_name"] == "DVL A50"
    answers = [r for r in asker.until(lambda recs: sum(
        isinstance(r, DvlResponse) and r.response_to == "set_config" for r in recs) == 2)
        if isinstance(r, DvlResponse)]
    assert [(r.response_to, r.success) for r in answers[1:3]] == [("set_config", True),
                                                                  ("set_config", False)]
    assert "speed_of_sound" in answers[2].error_message
    unknown = asker.until_response("frobnicate")
    assert not unknown.success and unknown.error_message
    asker.command(sitl, "get_config")
    sitl.advance(1)
    config = asker.until_response("get_config")
    assert config.result["speed_of_sound"] == 1480.0 and config.result["range_mode"] == "=2"
    other.command(sitl, "get_config")
    sitl.advance(1)
    other.until_response("get_config")
    assert not any(isinstance(r, DvlResponse) and r.response_to != "get_config"
                   for r in other.records)
    assert sum(isinstance(r, DvlVelocity) for r in other.records) > 0  # both clients get reports


def test_commands_without_terminator_and_malformed_ones_are_handled(sitl):
    client = connect(sitl)
    client.send(b'{"command":"get_config"}{"command":"trigger_ping"}')  # WL-CPP sends no LF
    sitl.poll(TIMEOUT_S)
    client.send(b'{"command": oops\n')
    sitl.poll(TIMEOUT_S)
    sitl.advance(1)
    assert client.until_response("get_config").success
    assert client.until_response("trigger_ping").success
    malformed = client.until_response("")
    assert not malformed.success and "malformed" in malformed.error_message


def test_reset_dead_reckoning_zeroes_the_position_and_gyro_calibration_takes_time():
    s = make_sitl(sim=SimConfig(delay_s=0.0, initial_eta6=(0, 0, 3, 0, 0, 0)), arm=True)
    try:
        client = connect(s)
        s.autopilot.rc.set_override(4, 1700, 0.0)  # forward, so dead reckoning moves
        s.autopilot.rc.override_time_s = -1.0
        moved = [r for r in reports_until_marker(s, client, 100) if isinstance(r, DvlPosition)]
        assert moved[-1].x > 1.0
        client.command(s, "reset_dead_reckoning")
        client.command(s, "calibrate_gyro")
        s.advance(10)
        assert client.until_response("reset_dead_reckoning").success
        after = [r for r in client.records[client.answered:]
                 if isinstance(r, DvlPosition)]
        assert len(after) >= 2 and abs(after[1].x) < 0.5  # the first may predate the reset
        assert not any(isinstance(r, DvlResponse) and r.response_to == "calibrate_gyro"
                       for r in client.records)
        s.advance(round(GYRO_CALIBRATION_S * 25))
        assert client.until_response("calibrate_gyro").success
    finally:
        s.close()


def test_with_acoustics_off_the_dvl_reports_only_triggered_pings(sitl):
    client = connect(sitl)
    client.command(sitl, "set_config", acoustic_enabled=False)
    sitl.advance(1)
    assert client.until_response("set_config").success
    assert not any(isinstance(r, DvlVelocity) for r in reports_until_marker(sitl, client, 25))
    client.command(sitl, "trigger_ping")
    client.command(sitl, "trigger_ping")
    records = reports_until_marker(sitl, client, 100)
    assert sum(isinstance(r, DvlVelocity) for r in records) == 2
    assert sum(isinstance(r, DvlPosition) for r in records) >= 19  # dead reckoning goes on
    assert sitl.device.counters["unpinged"] > 0


def test_garbage_and_torn_lines_are_counted_by_the_decoder_and_the_stream_recovers(sitl):
    client = connect(sitl)
    sitl.advance(10)
    sitl.apply({"fault": "dvl_garbage", "bytes": 40})
    sitl.apply({"fault": "dvl_torn"})
    records = reports_until_marker(sitl, client, 100)
    errors = [r for r in records if isinstance(r, DvlError)]
    assert errors and client.decoder.stats.errors
    assert sum(isinstance(r, DvlVelocity) for r in records) >= 15


def test_silence_stops_reports_for_its_interval(sitl):
    client = connect(sitl)
    sitl.advance(25)
    sitl.apply({"fault": "dvl_silence", "duration_s": 3.0})
    silent = reports_until_marker(sitl, client, 70)
    assert sum(isinstance(r, (DvlVelocity, DvlPosition)) for r in silent) <= 2  # latency 0.1 s
    resumed = reports_until_marker(sitl, client, 50)
    assert sum(isinstance(r, DvlVelocity) for r in resumed) >= 5


def test_dropped_connection_is_closed_and_reconnects_are_refused_for_the_interval(sitl):
    client = connect(sitl)
    sitl.advance(1)
    sitl.apply({"fault": "dvl_disconnect", "duration_s": 1.0})
    client.until_closed()
    early = A50Client(sitl.ports()["a50"])
    sitl.poll(TIMEOUT_S)
    assert early.sock.recv(100) == b""  # accepted and closed at once
    sitl.advance(25)
    late = connect(sitl)
    sitl.advance(10)
    late.until(lambda recs: any(isinstance(r, DvlPosition) for r in recs))
    assert sitl.a50.counters["dropped"] == 2
    for c in (client, early, late):
        c.close()


@pytest.fixture
def serial_sitl():
    s = make_sitl(serial=True, a50_port=None)
    yield s
    s.close()


class SerialClient:
    def __init__(self, path: str) -> None:
        self.port = serial.Serial(path, 115200, timeout=TIMEOUT_S)
        self.decoder = A50SerialDecoder()
        self.records: list = []

    def until(self, done) -> list:
        while not done(self.records):
            assert select.select([self.port.fileno()], [], [], TIMEOUT_S)[0], "serial silent"
            self.records += self.decoder.feed(self.port.read(self.port.in_waiting or 1))
        return self.records

    def ask(self, sitl, command: bytes) -> DvlResponse:
        self.records.clear()
        self.port.write(command)
        sitl.poll(TIMEOUT_S)
        return next(r for r in self.until(lambda recs: any(isinstance(r, DvlResponse)
                                                             for r in recs))
                    if isinstance(r, DvlResponse))


def test_serial_pty_round_trip_with_checksums(serial_sitl):
    sitl = serial_sitl
    client = SerialClient(sitl.ports()["serial"])
    try:
        assert client.ask(sitl, encode_serial_command("v")).result == {"version": "2.8.0"}
        assert client.ask(sitl, encode_serial_command("w")).result["name"] == "dvl-a50"
        config = client.ask(sitl, encode_serial_command("c")).result
        assert config["speed_of_sound"] == 1475.0 and config["acoustic_enabled"] is True
        assert client.ask(sitl, encode_serial_command("s", 1490.0, None, None, None, None, None)
                          ).success
        assert client.ask(sitl, encode_serial_command("c")).result["speed_of_sound"] == 1490.0
        assert client.ask(sitl, b"wcv*00\n").error_message == "checksum mismatch"  # wr!
        assert client.ask(sitl, b"wcv\n").success  # a command's checksum is optional
        assert client.ask(sitl, b"hello\n").error_message == "malformed request"  # wr?
        assert not client.ask(sitl, encode_serial_command("p", 6)).success  # wrn
        client.records.clear()
        sitl.advance(50)
        client.port.write(encode_serial_command("v"))
        sitl.poll(TIMEOUT_S)
        records = client.until(lambda recs: any(isinstance(r, DvlResponse) for r in recs))
        assert sum(isinstance(r, DvlVelocity) for r in records) >= 8
        assert any(isinstance(r, DvlPosition) for r in records)
        assert client.decoder.stats.errors == {} and sitl.serial.counters["overflow_bytes"] == 0
        assert client.decoder.stats.records["wru"] == 4 * client.decoder.stats.records["wrz"]
        assert all(r.valid for r in records if isinstance(r, DvlVelocity))
        assert {r.beam_id for r in records if isinstance(r, DvlTransducer)} == {0, 1, 2, 3}
        assert client.ask(sitl, encode_serial_command("p", 0)).success  # output off
        sitl.advance(1)
        client.records.clear()
        sitl.advance(50)
        client.port.write(encode_serial_command("v"))
        sitl.poll(TIMEOUT_S)
        quiet = client.until(lambda recs: any(isinstance(r, DvlResponse) for r in recs))
        assert not any(isinstance(r, (DvlVelocity, DvlPosition)) for r in quiet)
    finally:
        client.port.close()
