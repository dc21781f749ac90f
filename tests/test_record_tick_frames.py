"""A tick's records at once: `FrameEncoder.tick` makes the documented frame of every payload, in
order, numbered per channel; `RecordingWriter.put_tick` queues a tick unencoded, whole or not at
all, and its writer thread writes exactly those bytes, skipping the numbers of what it lost."""

import struct
import zlib

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kpiod.record.format import FRAME_HEAD, MAGIC, MAX_BODY_BYTES, Channel, FrameEncoder, RecordingHeader
from kpiod.record.reader import RecordingReader
from kpiod.record.writer import RecordingWriter

HEADER = RecordingHeader(wall_ns=1, mono_ns=0, config_text="", model_bytes=b"m", host="test")
CHANNELS = (Channel.TICK, Channel.RX_DVL, Channel.RX_AUTOPILOT, Channel.STATE, Channel.EVENT,
            Channel.TIMING)


def tick_payloads(k: int) -> tuple:
    """A tick's payloads per channel of ``CHANNELS``: tick k has k % 3 autopilot chunks."""
    return (
        ({"late": k % 2 == 1, "signal": None},),
        [],
        [bytes([k, i]) * 20 for i in range(k % 3)],
        (struct.pack("<3d", k, k / 3, -0.0),),
        [],
        ({"late_ns": 5 * k, "compute_ns": 7 * k},),
    )


def documented_frame(mono_ns, tick, channel, seq, payload) -> bytes:
    """docs/recording.md, "Byte layout", written out: sync, u32 LE length, u32 LE CRC-32 of the
    body, body = msgpack [mono_ns, tick, channel, sequence, payload] (bin, float 64)."""
    body = msgpack.packb([mono_ns, tick, channel, seq, payload], use_bin_type=True,
                         use_single_float=False)
    return struct.pack("<2sII", b"\xa5\x5a", len(body), zlib.crc32(body)) + body


scalars = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20)
           | st.binary(max_size=300))
payloads = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                        | st.dictionaries(st.text(max_size=8) | st.integers(0, 99), inner, max_size=4),
                        max_leaves=12)
ticks = st.dictionaries(st.integers(0, 255), st.lists(payloads, max_size=4), max_size=6)


@settings(max_examples=100, deadline=None)
@given(mono_ns=st.integers(0, 2**63 - 1), tick=st.integers(0, 2**40), groups=ticks,
       first=st.dictionaries(st.integers(0, 255), st.integers(0, 2**40), max_size=6))
def test_tick_is_the_documented_frame_of_every_payload_in_order(mono_ns, tick, groups, first):
    channels, entries = tuple(groups), tuple(groups.values())
    seq = dict(first)
    data = FrameEncoder().tick(mono_ns, tick, channels, entries, seq)
    expected, frames, after = [], [], dict(first)
    for channel, items in groups.items():
        for payload in items:
            n = after.get(channel, 0)
            expected.append(documented_frame(mono_ns, tick, channel, n, payload))
            frames.append(FrameEncoder().frame(mono_ns, tick, channel, n, payload))
            after[channel] = n + 1
    assert data == b"".join(expected) == b"".join(frames)
    assert seq == after


def test_tick_packs_numpy_payloads_as_their_values():
    values = np.array([0.1, -2.5, np.nan])
    data = FrameEncoder().tick(9, 1, (Channel.CONTROLLER,), ((values, np.float32(0.5)),), {})
    assert data == (documented_frame(9, 1, Channel.CONTROLLER, 0, values.tolist())
                    + documented_frame(9, 1, Channel.CONTROLLER, 1, 0.5))


def test_tick_refuses_a_body_over_the_limit():
    with pytest.raises(ValueError, match="exceeds"):
        FrameEncoder().tick(0, 0, (Channel.RX_DVL,), ((bytes(MAX_BODY_BYTES),),), {})


def records_of(path) -> bytes:
    """The bytes of a file after its magic and header record."""
    data = path.read_bytes()
    assert data.startswith(MAGIC)
    _, length, _ = FRAME_HEAD.unpack_from(data, len(MAGIC))
    return data[len(MAGIC) + FRAME_HEAD.size + length:]


def test_put_tick_writes_the_bytes_the_encoder_makes_numbered_over_the_recording(tmp_path):
    writer = RecordingWriter(tmp_path / "r.kprec", HEADER)
    for k in range(6):
        assert writer.put_tick(1000 + k, k, CHANNELS, tick_payloads(k))
        writer.end_tick(k, 1000 + k)
    assert writer.close(timeout=10)
    seq: dict[int, int] = {}
    expected = b"".join(FrameEncoder().tick(1000 + k, k, CHANNELS, tick_payloads(k), seq)
                        for k in range(6))
    assert records_of(writer.path) == expected
    stats = writer.stats
    frames = sum(map(len, (p for k in range(6) for p in tick_payloads(k))))
    assert stats.frames_queued == stats.frames_written == frames == 24
    assert stats.queue_high_water <= frames and stats.frames_dropped == 0


def test_a_tick_that_does_not_fit_is_dropped_whole_and_its_numbers_skipped(tmp_path):
    writer = RecordingWriter(tmp_path / "r.kprec", HEADER, queue_frames=4)
    accepted = []
    for k in (0, 2, 4):  # 3, 5 and 4 frames; the queue holds 4
        accepted.append(writer.put_tick(k, k, CHANNELS, tick_payloads(k)))
        writer.end_tick(k, k)
        assert writer.flush(timeout=10)
    assert writer.close(timeout=10)
    assert accepted == [True, False, True]
    stats = writer.stats
    assert (stats.frames_queued, stats.frames_dropped, stats.dropout_records) == (7, 5, 1)
    with RecordingReader(writer.path) as reader:
        read = [(f.tick, f.channel, f.seq) for f in reader if f.channel != Channel.DROPOUT]
        assert reader.stats.bad_frames == 0
    with RecordingReader(writer.path) as reader:
        dropouts = [(f.tick, f.seq, f.payload) for f in reader if f.channel == Channel.DROPOUT]
    assert read == [(0, Channel.TICK, 0), (0, Channel.STATE, 0), (0, Channel.TIMING, 0),
                    (4, Channel.TICK, 2), (4, Channel.RX_AUTOPILOT, 2), (4, Channel.STATE, 2),
                    (4, Channel.TIMING, 2)]  # tick 2 had numbers 1 and rx.autopilot 0, 1
    assert dropouts == [(2, 0, {"lost": 5, "first_tick": 2, "last_tick": 2})]


def test_a_tick_with_a_payload_msgpack_cannot_encode_is_lost_counted_and_the_recording_goes_on(
        tmp_path):
    writer = RecordingWriter(tmp_path / "r.kprec", HEADER)
    bad = (({"late": False, "signal": object()},), [], [b"ap"], (b"s",), [], ({},))
    for k, payloads in enumerate([tick_payloads(0), bad, tick_payloads(1)]):
        assert writer.put_tick(k, k, CHANNELS, payloads)
        writer.end_tick(k, k)
    assert writer.close(timeout=10)
    stats = writer.stats
    assert (stats.encode_errors, stats.frames_lost_encode, stats.frames_written) == (1, 4, 7)
    assert "tick 1" in stats.last_error and "cannot record a object" in stats.last_error
    with RecordingReader(writer.path) as reader:
        read = [(f.tick, f.channel, f.seq) for f in reader]
    assert read == [(0, Channel.TICK, 0), (0, Channel.STATE, 0), (0, Channel.TIMING, 0),
                    (2, Channel.TICK, 2), (2, Channel.RX_AUTOPILOT, 1), (2, Channel.STATE, 2),
                    (2, Channel.TIMING, 2)]  # tick 1's frames are the gaps


def test_put_tick_refuses_payloads_that_do_not_match_the_channels(tmp_path):
    with RecordingWriter(tmp_path / "r.kprec", HEADER) as writer, \
            pytest.raises(ValueError, match="5 payload entries for 6 channels"):
        writer.put_tick(0, 0, CHANNELS, tick_payloads(0)[:5])


def test_put_tick_after_close_queues_nothing_and_counts_the_drop(tmp_path):
    writer = RecordingWriter(tmp_path / "r.kprec", HEADER)
    writer.close()
    assert writer.put_tick(0, 0, CHANNELS, tick_payloads(1)) is False
    writer.end_tick(0, 0)
    assert writer.stats.frames_dropped == 4 and writer.stats.frames_queued == 0
