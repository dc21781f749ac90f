"""CanBus on python-can's virtual bus: (id, data) go out as extended frames, frames from the
bus come back as (id, data), bad frames are counted rather than raised."""

from __future__ import annotations

import itertools

import can
import pytest

from kpiod.io.can_bus import CanBus

_channels = itertools.count()


@pytest.fixture
def buses():
    channel = f"kpiod-test-{next(_channels)}"
    link = CanBus("can", "virtual", channel)
    other = can.Bus(interface="virtual", channel=channel)
    yield link, other
    link.close()
    other.shutdown()


def test_sends_extended_frames(buses):
    link, other = buses
    link.write(0x1403_7F01, bytes([1, 2, 3, 4, 5, 6, 7, 0xC0]))
    msg = other.recv(timeout=1.0)
    assert msg is not None
    assert msg.is_extended_id and msg.arbitration_id == 0x1403_7F01
    assert bytes(msg.data) == bytes([1, 2, 3, 4, 5, 6, 7, 0xC0])
    assert link.status.writes == 1 and link.status.bytes_out == 8


def test_receives_what_the_bus_carries(buses):
    link, other = buses
    other.send(can.Message(arbitration_id=0x55, data=b"\x01\x02", is_extended_id=True))
    other.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    assert link.read_available() == [(0x55, b"\x01\x02"), (0x7FF, b"")]
    assert link.read_available() == []
    assert link.fileno() == -1  # the virtual bus has no descriptor: the loop polls it


@pytest.mark.parametrize(("can_id", "data"), [(1 << 29, b"\x00"), (-1, b"\x00"), (0x10, bytes(9))])
def test_a_frame_that_is_not_can_2b_is_counted_not_raised(buses, can_id, data):
    link, other = buses
    link.write(can_id, data)
    assert link.status.write_errors == 1 and link.status.bytes_dropped == len(data)
    assert other.recv(timeout=0) is None


def test_a_missing_interface_is_an_os_error():
    with pytest.raises(OSError, match="CAN bus socketcan:kpiodnone0"):
        CanBus("can", "socketcan", "kpiodnone0")
