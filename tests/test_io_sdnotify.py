"""SdNotifier against a real AF_UNIX datagram socket (a path and the abstract namespace):
the datagrams' content, the watchdog's half-interval pacing and $WATCHDOG_PID, and the
no-op outside systemd."""

from __future__ import annotations

import os
import socket

import pytest

from kpiod.sdnotify import SdNotifier, watchdog_interval_ns


@pytest.fixture
def manager(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify"
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield sock, str(path)
    sock.close()


def test_ready_status_and_stopping_datagrams(manager):
    sock, path = manager
    notifier = SdNotifier({"NOTIFY_SOCKET": path})
    assert notifier.enabled
    assert notifier.ready("tick 1; dvl down")
    assert sock.recv(1000) == b"READY=1\nSTATUS=tick 1; dvl down"
    assert notifier.status("tick 25; dvl up")
    assert sock.recv(1000) == b"STATUS=tick 25; dvl up"
    assert notifier.stopping("stopped at tick 40")
    assert sock.recv(1000) == b"STOPPING=1\nSTATUS=stopped at tick 40"
    assert notifier.sent == 3
    notifier.close()


def test_abstract_namespace_address():
    name = f"kpiod-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    notifier = SdNotifier({"NOTIFY_SOCKET": "@" + name})
    assert notifier.notify("READY=1")
    assert sock.recv(100) == b"READY=1"
    sock.close()
    notifier.close()


def test_watchdog_pings_every_half_interval(manager):
    sock, path = manager
    ms = 1_000_000
    notifier = SdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}, pid=1234)
    assert notifier.watchdog_interval_ns == 1000 * ms
    sent = [t for t in range(0, 3000, 40) if notifier.watchdog(t * ms)]
    assert sent == [0, 1000, 2000]
    assert [sock.recv(100) for _ in sent] == [b"WATCHDOG=1"] * 3


@pytest.mark.parametrize(
    ("environ", "expected"),
    [
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1234"}, 1_000_000_000),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "99"}, None),  # for another process
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_honours_watchdog_pid(environ, expected):
    assert watchdog_interval_ns(environ, 1234) == expected


def test_outside_systemd_every_call_is_a_no_op():
    notifier = SdNotifier({})
    assert not notifier.enabled
    assert not notifier.ready("x") and not notifier.watchdog(0) and notifier.sent == 0


def test_a_vanished_manager_socket_is_counted_not_raised(tmp_path):
    notifier = SdNotifier({"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert not notifier.notify("READY=1")
    assert notifier.errors == 1 and notifier.last_error
