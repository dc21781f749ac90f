"""SerialPort on a pseudo-terminal (``os.openpty``): bytes both ways, garbage passes through
unparsed, the far end vanishing takes the port down and reopening backs off, a missing
device is retried rather than raised."""

from __future__ import annotations

import os
import select

import pytest

from kpiod.io.serial_port import SerialPort
from kpiod.io.status import Backoff


class FakeClock:
    def __init__(self) -> None:
        self.now_ns = 0

    def __call__(self) -> int:
        return self.now_ns


@pytest.fixture
def pty():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)  # the port opens its own descriptor
    yield master, path
    try:
        os.close(master)
    except OSError:
        pass


def wait_readable(fd: int) -> None:
    assert select.select([fd], [], [], 2.0)[0], "no data within 2 s"


def read_master(master: int, size: int) -> bytes:
    data = b""
    while len(data) < size:
        wait_readable(master)
        data += os.read(master, size - len(data))
    return data


def test_bytes_flow_both_ways_including_garbage(pty):
    master, path = pty
    port = SerialPort("dvl", path, 115200, clock=FakeClock())
    assert port.read_available() == [] and port.state == "up"
    garbage = bytes(range(256)) + b"wrz,0.1,0.2,0.3,y,1.2,0.002,*3f\r\n"
    os.write(master, garbage)
    received = b""
    while len(received) < len(garbage):
        wait_readable(port.fileno())
        received += b"".join(port.read_available())
    assert received == garbage  # raw mode: no line discipline, nothing parsed or dropped
    port.write(b"wcv\r\n")
    assert read_master(master, 5) == b"wcv\r\n"
    assert port.status.bytes_in == len(garbage) and port.status.bytes_out == 5
    port.close()


def test_the_far_end_closing_takes_the_port_down_and_reopen_backs_off(pty):
    master, path = pty
    clock = FakeClock()
    port = SerialPort("dvl", path, clock=clock, backoff=Backoff(initial_s=0.5, max_s=2.0))
    port.read_available()
    assert port.state == "up"
    os.close(master)  # the USB adapter is unplugged: the slave reports EIO / hang-up
    wait_readable(port.fileno())
    assert port.read_available() == []
    assert port.state == "down" and port.status.disconnects == 1
    failures = port.status.open_failures
    clock.now_ns += 400_000_000
    port.read_available()
    assert port.status.open_failures == failures  # 0.4 s < the 0.5 s backoff: no attempt
    clock.now_ns += 200_000_000
    port.read_available()
    assert port.status.open_failures == failures + 1  # the device is gone: counted, not raised
    assert port.state == "down"


def test_a_missing_device_is_retried_not_raised(tmp_path):
    port = SerialPort("autopilot", str(tmp_path / "ttyACM9"), 115200, clock=FakeClock())
    assert port.read_available() == []
    assert port.state == "down" and port.status.open_failures == 1
    assert "open failed" in port.status.last_error
    port.write(b"\xfd\x09")
    assert port.status.bytes_dropped == 2


def test_a_non_standard_baud_rate_is_a_value_error():
    with pytest.raises(ValueError, match="baud rate 12345"):
        SerialPort("dvl", "/dev/null", 12345)
