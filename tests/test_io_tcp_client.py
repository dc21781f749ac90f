"""TcpClient against a real listening socket on loopback: connect, data both ways, reconnect
after the server closes, exponential backoff, the data watchdog, writes while down. Time is
a fake monotonic clock; the only waits are on socket readiness (with a timeout)."""

from __future__ import annotations

import select
import socket

import pytest

from kpiod.io.status import Backoff
from kpiod.io.tcp_client import TcpClient

S = 1_000_000_000


class FakeClock:
    def __init__(self) -> None:
        self.now_ns = 0

    def __call__(self) -> int:
        return self.now_ns


@pytest.fixture
def server():
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 0))
    listener.listen(4)
    listener.settimeout(2.0)
    yield listener
    listener.close()


def wait_readable(fd: int) -> None:
    assert select.select([fd], [], [], 2.0)[0], "no data within 2 s"


def connect(client: TcpClient, server: socket.socket) -> socket.socket:
    client.read_available()  # starts the non-blocking connect (loopback completes it at once)
    peer, _ = server.accept()
    peer.settimeout(2.0)
    client.read_available()
    assert client.state == "up"
    return peer


def test_connects_and_carries_bytes_both_ways(server):
    clock = FakeClock()
    client = TcpClient("dvl", "127.0.0.1", server.getsockname()[1], clock=clock)
    assert client.fileno() == -1
    peer = connect(client, server)
    assert client.status.up and client.status.connects == 1
    peer.sendall(b'{"type":"velocity"}\r\n')
    wait_readable(client.fileno())
    assert b"".join(client.read_available()) == b'{"type":"velocity"}\r\n'
    client.write(b'{"command":"get_config"}\n')
    assert peer.recv(100) == b'{"command":"get_config"}\n'
    assert client.status.bytes_in == 21 and client.status.bytes_out == 25
    client.close()
    peer.close()


def test_reconnects_after_the_server_closes_with_backoff(server):
    clock = FakeClock()
    backoff = Backoff(initial_s=0.1, max_s=1.0)
    client = TcpClient("dvl", "127.0.0.1", server.getsockname()[1], clock=clock, backoff=backoff)
    peer = connect(client, server)
    peer.close()
    wait_readable(client.fileno())
    assert client.read_available() == []
    assert client.state == "down" and not client.status.up
    assert client.status.disconnects == 1 and client.status.last_error == "closed by peer"
    clock.now_ns += S // 20  # 50 ms: the 100 ms backoff has not elapsed
    client.read_available()
    assert client.state == "down"
    clock.now_ns += S // 10
    peer = connect(client, server)
    assert client.status.connects == 2
    peer.sendall(b"x")
    wait_readable(client.fileno())
    assert client.read_available() == [b"x"]
    client.close()
    peer.close()


def test_refused_connects_back_off_exponentially():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nothing listens there now
    clock = FakeClock()
    client = TcpClient(
        "dvl", "127.0.0.1", port, clock=clock, backoff=Backoff(initial_s=0.1, max_s=0.4)
    )
    attempts_at = []
    for step_ms in range(0, 2000, 10):
        clock.now_ns = step_ms * 1_000_000
        before = client.status.open_failures
        client.read_available()
        if client.status.open_failures > before:
            attempts_at.append(step_ms)
    assert attempts_at[:6] == [0, 100, 300, 700, 1100, 1500]
    assert client.state == "down" and "refused" in client.status.last_error.lower()


def test_data_watchdog_drops_a_silent_connection(server):
    clock = FakeClock()
    client = TcpClient(
        "dvl", "127.0.0.1", server.getsockname()[1], clock=clock, silence_timeout_s=3.0
    )
    peer = connect(client, server)
    clock.now_ns += 3 * S
    client.read_available()
    assert client.state == "up"
    clock.now_ns += S // 10
    client.read_available()
    assert client.state == "down"
    assert client.status.last_error == "no data for 3 s"
    assert peer.recv(10) == b""  # the client really closed its end
    peer.close()


def test_writes_while_down_are_dropped_and_counted():
    clock = FakeClock()
    client = TcpClient("dvl", "127.0.0.1", 9, clock=clock)
    client.write(b"12345")
    assert client.status.bytes_dropped == 5 and client.status.writes == 0


def test_a_host_name_is_refused_because_resolving_would_block():
    with pytest.raises(ValueError, match="not a numeric IP address"):
        TcpClient("dvl", "waterlinked-dvl", 16171)
