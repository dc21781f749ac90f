"""The C frame checksum given to pymavlink: the same CRC-16/MCRF4XX as pymavlink's own Python
loop, so every frame packs and checks to the same bytes."""

import random

from kpiod.protocol.mavlink import MavlinkCodec, mavlink2, mcrf4xx


def test_mcrf4xx_equals_pymavlinks_python_checksum_for_any_bytes_and_start():
    rng = random.Random(5)
    for size in (0, 1, 2, 9, 50, 280):
        for _ in range(50):
            data = bytes(rng.randrange(256) for _ in range(size))
            start = rng.randrange(1 << 16)
            reference = mavlink2._x25crc_slow()
            reference.crc = start
            reference.accumulate(data)
            assert mcrf4xx(data, start) == reference.crc


def test_mcrf4xx_check_value():
    assert mcrf4xx(b"123456789") == 0x6F91  # the catalogue's check value of CRC-16/MCRF4XX


def test_pymavlink_uses_it_and_frames_still_round_trip():
    assert mavlink2.x25crc(b"123456789").crc == 0x6F91
    sender, receiver = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
    frame = sender.rc_channels_override(1, 1, [1500] * 6 + [65535] * 12)
    slow = mavlink2._x25crc_slow(frame[1:-2])
    slow.accumulate(bytes([mavlink2.MAVLink_rc_channels_override_message.crc_extra]))
    assert frame[-2:] == slow.crc.to_bytes(2, "little")
    [msg] = receiver.parse(frame)
    assert msg.get_type() == "RC_CHANNELS_OVERRIDE" and msg.chan3_raw == 1500
    assert receiver.parse(frame[:-1] + bytes([frame[-1] ^ 1])) == []
    assert receiver.stats.bad_frames >= 1
