"""MAVLink2 signing in the shell: key files (permissions, raw and hex forms) and signed frames
that pymavlink verifies with the key and rejects with another, with the core's header and
payload unchanged."""

from __future__ import annotations

import pytest

from kpiod.io.signing import (
    SIGNING_EPOCH_NS,
    FrameSigner,
    SigningKeyError,
    load_signing_key,
    signing_timestamp,
)
from kpiod.protocol.mavlink import MavlinkCodec, mavlink2, override_motion_channels

KEY = bytes(range(32))
WALL_NS = 1_750_000_000 * 1_000_000_000


def write_key(path, data: bytes, mode: int):
    path.write_bytes(data)
    path.chmod(mode)
    return path


@pytest.mark.parametrize("mode", [0o644, 0o604, 0o606, 0o601])
def test_a_key_accessible_to_others_is_refused(tmp_path, mode):
    path = write_key(tmp_path / "key", KEY, mode)
    with pytest.raises(SigningKeyError, match="accessible to other users"):
        load_signing_key(path)


@pytest.mark.parametrize("mode", [0o600, 0o640, 0o400])
def test_raw_and_hex_keys_load(tmp_path, mode):
    assert load_signing_key(write_key(tmp_path / "raw", KEY, mode)) == KEY
    hex_text = (KEY.hex() + "\n").encode()
    assert load_signing_key(write_key(tmp_path / "hex", hex_text, mode)) == KEY


def test_a_key_of_the_wrong_size_or_missing_is_refused(tmp_path):
    with pytest.raises(SigningKeyError, match="expected 32 raw bytes or 64 hex digits"):
        load_signing_key(write_key(tmp_path / "short", b"secret", 0o600))
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_signing_key(tmp_path / "absent")


def test_signed_frames_verify_with_the_key_and_keep_the_cores_bytes():
    codec = MavlinkCodec(255, 191)
    frames = [
        codec.heartbeat(),
        codec.rc_channels_override(
            1, 1, override_motion_channels([1500, 1500, 1620, 1500, 1380, 1500])
        ),
        codec.manual_control(100, -200, 500, 0),
    ]
    signer = FrameSigner(KEY, link_id=7, wall_ns=lambda: WALL_NS)
    verifier = mavlink2.MAVLink(None)
    verifier.signing.secret_key = KEY
    for seq, frame in enumerate(frames):
        signed = signer.sign(frame)
        assert signed is not None and len(signed) == len(frame) + 13
        assert signed[2] == mavlink2.MAVLINK_IFLAG_SIGNED
        assert signed[3:10] == frame[3:10] and signed[10:-15] == frame[10:-2]
        msg = verifier.decode(bytearray(signed))
        assert msg.get_signed() and msg.get_link_id() == 7 and msg.get_seq() == seq
        assert msg.get_srcSystem() == 255 and msg.get_srcComponent() == 191
    assert verifier.signing.goodsig_count == 3 and signer.signed == 3
    stranger = mavlink2.MAVLink(None)
    stranger.signing.secret_key = bytes(32)
    with pytest.raises(mavlink2.MAVError, match="Invalid signature"):
        stranger.decode(bytearray(signer.sign(frames[0])))


def test_timestamps_follow_the_wall_clock_and_never_go_back():
    wall = [WALL_NS]
    signer = FrameSigner(KEY, wall_ns=lambda: wall[0])
    frame = MavlinkCodec(255, 191).heartbeat()
    first = int.from_bytes(signer.sign(frame)[-12:-6], "little")
    assert first == signing_timestamp(WALL_NS) == (WALL_NS - SIGNING_EPOCH_NS) // 10_000
    wall[0] -= 10**9  # the wall clock steps back (NTP): the timestamp still increases
    second = int.from_bytes(signer.sign(frame)[-12:-6], "little")
    assert second == first + 1


@pytest.mark.parametrize(
    "frame",
    [b"", b"\xfe\x09" + bytes(15), b"\xfd\x09\x00\x00\x00" + bytes(20), bytes(range(40))],
)
def test_garbage_is_refused_and_counted_never_raised(frame):
    signer = FrameSigner(KEY)
    assert signer.sign(frame) is None
    assert signer.refused == 1 and signer.last_error
