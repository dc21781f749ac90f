"""A tick's frames at once: `FrameEncoder.tick_frames` makes the bytes `frame` makes one by one,
and `RecordingWriter.put_tick` queues them in order, dropping (and counting) what does not fit."""

import pytest

from kpiod.record.format import MAX_BODY_BYTES, Channel, FrameEncoder, RecordingHeader
from kpiod.record.reader import RecordingReader
from kpiod.record.writer import RecordingWriter

HEADER = RecordingHeader(wall_ns=1, mono_ns=0, config_text="", model_bytes=b"m", host="test")
ITEMS = [
    (Channel.TICK, {"late": False, "signal": None}),
    (Channel.RX_AUTOPILOT, b"\xfd\x09"),
    (Channel.RX_AUTOPILOT, b"\x00\x01"),
    (Channel.STATE, {"y_x": 0.1, "valid_x": 1.0}),
    (Channel.TIMING, {"late_ns": 5, "compute_ns": 7}),
]


def test_tick_frames_are_the_bytes_of_frame_per_item_with_sequences_advanced():
    encoder = FrameEncoder()
    seq = {Channel.RX_AUTOPILOT: 41}
    frames = encoder.tick_frames(123, 9, ITEMS, seq)
    expected_seq = [0, 41, 42, 0, 0]
    assert frames == [encoder.frame(123, 9, channel, n, payload)
                      for (channel, payload), n in zip(ITEMS, expected_seq, strict=True)]
    assert seq == {Channel.TICK: 1, Channel.RX_AUTOPILOT: 43, Channel.STATE: 1, Channel.TIMING: 1}


def test_tick_frames_refuses_a_body_over_the_limit():
    with pytest.raises(ValueError, match="exceeds"):
        FrameEncoder().tick_frames(0, 0, [(Channel.RX_DVL, bytes(MAX_BODY_BYTES))], {})


def test_put_tick_queues_in_order_and_counts_what_the_full_queue_drops(tmp_path):
    frames = FrameEncoder().tick_frames(0, 0, ITEMS, {})
    writer = RecordingWriter(tmp_path / "r.kprec", HEADER, queue_frames=3)
    assert writer.put_tick(frames) == 3
    writer.end_tick(0, 0)
    writer.close()
    stats = writer.stats
    assert (stats.frames_queued, stats.frames_dropped, stats.dropout_records) == (3, 2, 1)
    assert stats.queue_high_water == 3
    with RecordingReader(writer.path) as reader:
        read = [(frame.channel, frame.seq) for frame in reader]
    assert read == [(Channel.TICK, 0), (Channel.RX_AUTOPILOT, 0), (Channel.RX_AUTOPILOT, 1),
                    (Channel.DROPOUT, 0)]


def test_put_tick_after_close_queues_nothing(tmp_path):
    writer = RecordingWriter(tmp_path / "r.kprec", HEADER)
    writer.close()
    assert writer.put_tick(FrameEncoder().tick_frames(0, 0, ITEMS, {})) == 0
