"""Helpers shared by the SITL tests (no tests here): clients that speak the real protocols to a
`Sitl` on loopback and wait on their sockets (with a timeout), never on the wall clock."""

from __future__ import annotations

import select
import socket
from collections.abc import Callable

from kpiod.protocol.a50_json import A50JsonDecoder, encode_command
from kpiod.protocol.dvl_records import DvlResponse
from kpiod.protocol.mavlink import MavlinkCodec, MavlinkMessage, mavlink2
from kpiod.sim.sitl import Sitl, SitlOptions
from kpiod.sim.vehicle import SimConfig

TIMEOUT_S = 2.0
CHUNK_TICKS = 10
MAV_CMD_REQUEST_MESSAGE = mavlink2.MAV_CMD_REQUEST_MESSAGE


def make_sitl(**options) -> Sitl:
    """A SITL without a topside station unless asked, no input delay, seed 0."""
    options.setdefault("topside", False)
    options.setdefault("sim", SimConfig(delay_s=0.0))
    return Sitl(SitlOptions(**options))


def _is_marker(msg: MavlinkMessage) -> bool:
    return msg.get_type() == "COMMAND_ACK" and msg.command == MAV_CMD_REQUEST_MESSAGE


class MavClient:
    """A daemon-like MAVLink peer: a UDP socket that sends to one router port and parses what
    comes back."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 191) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.address = ("127.0.0.1", port)
        self.codec = MavlinkCodec(sysid, compid)
        self.parser = MavlinkCodec(0, 0)
        self.messages: list[MavlinkMessage] = []

    def send(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.address)

    def until(self, done: Callable[[list[MavlinkMessage]], bool]) -> list[MavlinkMessage]:
        """Receive until `done(all messages so far)`; fails after TIMEOUT_S without data."""
        while not done(self.messages):
            ready, _, _ = select.select([self.sock], [], [], TIMEOUT_S)
            assert ready, f"no MAVLink datagram within {TIMEOUT_S} s"
            self.messages += self.parser.parse(self.sock.recv(65535))
        return self.messages

    def of(self, kind: str, sysid: int | None = 1) -> list[MavlinkMessage]:
        return [m for m in self.messages
                if m.get_type() == kind and (sysid is None or m.get_srcSystem() == sysid)]

    def drain(self) -> None:
        """Take every datagram already queued (no waiting), so the socket buffer never fills."""
        while select.select([self.sock], [], [], 0.0)[0]:
            self.messages += self.parser.parse(self.sock.recv(65535))

    def advance(self, sitl: Sitl, ticks: int) -> None:
        """`sitl.advance(ticks)`, draining this socket every few ticks."""
        for done in range(0, ticks, CHUNK_TICKS):
            sitl.advance(min(CHUNK_TICKS, ticks - done))
            self.drain()

    def sync(self, sitl: Sitl) -> None:
        """Receive everything the SITL has sent this client so far: the autopilot answers a
        command at once, on the same socket, after it (the marker's ACK is dropped)."""
        self.drain()
        self.send(self.codec.command_long(1, 1, MAV_CMD_REQUEST_MESSAGE, (0,)))
        sitl.poll(TIMEOUT_S)
        self.until(lambda msgs: any(_is_marker(m) for m in msgs))
        self.messages = [m for m in self.messages if not _is_marker(m)]

    def window(self, sitl: Sitl, ticks: int) -> list[MavlinkMessage]:
        """Exactly what the SITL sends this client during the next `ticks` ticks."""
        self.sync(sitl)
        self.clear()
        self.advance(sitl, ticks)
        self.sync(sitl)
        return self.messages

    def clear(self) -> None:
        self.messages = []

    def close(self) -> None:
        self.sock.close()


class A50Client:
    """A daemon-like A50 TCP client decoding with the daemon's own decoder."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S)
        self.decoder = A50JsonDecoder()
        self.raw = bytearray()
        self.records: list = []
        self.answered = 0  # index after the last response returned by until_response

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def command(self, sitl: Sitl, name: str, **parameters) -> None:
        """Send a command and let the SITL read it (answers go out with the next tick)."""
        self.send(encode_command(name, **parameters))
        sitl.poll(TIMEOUT_S)

    def until(self, done: Callable[[list], bool]) -> list:
        while not done(self.records):
            data = self.sock.recv(65536)
            assert data, "the A50 closed the connection"
            self.raw += data
            self.records += self.decoder.feed(data)
        return self.records

    def until_response(self, name: str) -> DvlResponse:
        """Receive until the next response to `name` after the last one returned."""
        def index(recs: list) -> int | None:
            return next((i for i in range(self.answered, len(recs))
                         if isinstance(recs[i], DvlResponse) and recs[i].response_to == name), None)
        self.until(lambda recs: index(recs) is not None)
        i = index(self.records)
        self.answered = i + 1
        return self.records[i]

    def until_closed(self) -> None:
        """Read until the A50 closes the connection."""
        while data := self.sock.recv(65536):
            self.raw += data

    def close(self) -> None:
        self.sock.close()
