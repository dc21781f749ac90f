"""UdpLink on loopback in pymavlink's two modes: udpout sends first and takes the replies,
udpin learns its peer from the last datagram and drops writes until it has one; datagrams
arrive whole and unparsed (garbage included); bad addresses are value errors."""

from __future__ import annotations

import os
import select
import socket

import pytest

from kpiod.io.udp_link import UdpLink


def wait_readable(fd: int) -> None:
    assert select.select([fd], [], [], 2.0)[0], "no datagram within 2 s"


@pytest.fixture
def peer():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    yield sock
    sock.close()


def test_udpout_sends_to_its_destination_and_receives_the_replies(peer):
    link = UdpLink("autopilot", "udpout", "127.0.0.1", peer.getsockname()[1])
    assert link.status.up and link.peer == peer.getsockname()
    link.write(b"\xfd\x09heartbeat")
    data, sender = peer.recvfrom(100)
    assert data == b"\xfd\x09heartbeat"
    garbage = os.urandom(300)
    peer.sendto(garbage, sender)
    peer.sendto(b"second", sender)
    wait_readable(link.fileno())
    assert link.read_available() == [garbage, b"second"]  # one chunk per datagram, in order
    assert link.status.chunks_in == 2 and link.status.bytes_out == 11
    link.close()


def test_udpin_replies_to_the_last_sender_and_drops_writes_before_any(peer):
    link = UdpLink("autopilot", "udpin", "127.0.0.1", 0)
    assert not link.status.up
    link.write(b"nobody to send to")
    assert link.status.bytes_dropped == 17 and link.status.writes == 0
    peer.sendto(b"hello", link.local_address)
    wait_readable(link.fileno())
    assert link.read_available() == [b"hello"]
    assert link.status.up and link.peer == peer.getsockname()
    link.write(b"reply")
    assert peer.recv(100) == b"reply"
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(2.0)
    other.sendto(b"i am new", link.local_address)
    wait_readable(link.fileno())
    assert link.read_available() == [b"i am new"]
    link.write(b"to the new peer")
    assert other.recv(100) == b"to the new peer"
    other.close()
    link.close()


def test_nothing_waiting_reads_as_an_empty_list():
    link = UdpLink("autopilot", "udpin", "127.0.0.1", 0)
    assert link.read_available() == []
    link.close()


def test_binding_a_port_in_use_is_an_os_error(peer):
    with pytest.raises(OSError):
        UdpLink("autopilot", "udpin", "127.0.0.1", peer.getsockname()[1])


@pytest.mark.parametrize(
    ("mode", "host", "port", "message"),
    [
        ("udpout", "blueos.local", 14550, "not a numeric IP address"),
        ("udpout", "127.0.0.1", 0, "needs the peer's port"),
        ("udpbcast", "127.0.0.1", 14550, "is not 'udpout' or 'udpin'"),
        ("udpin", "0.0.0.0", 70000, "outside 0..65535"),
    ],
)
def test_bad_endpoints_are_value_errors(mode, host, port, message):
    with pytest.raises(ValueError, match=message):
        UdpLink("autopilot", mode, host, port)
