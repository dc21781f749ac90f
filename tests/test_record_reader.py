"""The reader: torn tails at every offset, one flipped byte costs one frame, unknown channels,
segments."""

import dataclasses
import zlib

import pytest

from kpiod.record.format import (
    FRAME_HEAD,
    SYNC,
    Channel,
    RecordingError,
    RecordingHeader,
    encode_frame,
    encode_header,
    segment_path,
)
from kpiod.record.reader import RecordingReader, open_segments, segment_paths

HEADER = RecordingHeader(
    wall_ns=1_700_000_000_000_000_000,
    mono_ns=5_000,
    config_text="a = 1\n",
    model_bytes=b"m",
    host="h",
)

# Payloads that contain the sync word, so a resync has false candidates to reject.
FRAMES = [
    (5_000 + 40_000_000 * k, k, channel, k, payload)
    for k, (channel, payload) in enumerate(
        [
            (Channel.RX_DVL, b'{"type":"velocity"}' + SYNC * 3),
            (Channel.STATE, [0.1, -2.5, 1e300, 5e-324]),
            (Channel.RX_AUTOPILOT, SYNC + bytes(range(40)) + SYNC + b"\xff\xff\xff\x7f"),
            (Channel.EVENT, {"kind": "failsafe", "from": "ok", "to": "neutral"}),
            (Channel.TX_AUTOPILOT, b"\xfd\x09" + SYNC * 5),
        ]
    )
]


def encoded_file(frames=FRAMES):
    head = encode_header(HEADER)
    bodies = [encode_frame(*f) for f in frames]
    starts = []
    offset = len(head)
    for body in bodies:
        starts.append(offset)
        offset += len(body)
    return head + b"".join(bodies), starts


def read_all(path):
    with RecordingReader(path) as reader:
        frames = [(f.mono_ns, f.tick, f.channel, f.seq, f.payload) for f in reader]
        return frames, reader.stats


def test_frames_round_trip_with_offsets(tmp_path):
    data, starts = encoded_file()
    path = tmp_path / "r.kprec"
    path.write_bytes(data)
    with RecordingReader(path) as reader:
        frames = list(reader)
        stats = reader.stats
    assert [(f.mono_ns, f.tick, f.channel, f.seq, f.payload) for f in frames] == FRAMES
    assert [f.offset for f in frames] == starts
    assert (stats.frames, stats.bad_frames, stats.torn_tail) == (5, 0, False)
    assert stats.good_bytes == stats.file_bytes == len(data)


def test_iterating_again_starts_over(tmp_path):
    data, _ = encoded_file()
    path = tmp_path / "r.kprec"
    path.write_bytes(data)
    with RecordingReader(path) as reader:
        assert len(list(reader)) == len(list(reader)) == 5
        assert reader.stats.frames == 5


def test_torn_tail_at_every_offset_of_the_last_frame_keeps_all_complete_frames(tmp_path):
    data, starts = encoded_file()
    last = starts[-1]
    path = tmp_path / "torn.kprec"
    for cut in range(last + 1, len(data)):
        path.write_bytes(data[:cut])
        frames, stats = read_all(path)
        assert frames == FRAMES[:-1], cut
        assert stats.torn_tail, cut
        assert stats.good_bytes == last, cut
        assert (stats.bad_frames, stats.file_bytes) == (0, cut), cut


def test_cut_on_a_frame_boundary_is_not_a_torn_tail(tmp_path):
    data, starts = encoded_file()
    path = tmp_path / "cut.kprec"
    path.write_bytes(data[: starts[-1]])
    frames, stats = read_all(path)
    assert frames == FRAMES[:-1]
    assert not stats.torn_tail and stats.good_bytes == starts[-1]


def _regions(start, end):
    """Byte offsets of a frame by part: sync, length, crc, body."""
    return {
        "sync": range(start, start + 2),
        "length": range(start + 2, start + 6),
        "crc": range(start + 6, start + FRAME_HEAD.size),
        "body": range(start + FRAME_HEAD.size, end),
    }


@pytest.mark.parametrize("part", ["sync", "length", "crc", "body"])
@pytest.mark.parametrize("flip", [0x01, 0x80, 0xFF])
def test_one_flipped_byte_in_a_middle_frame_costs_exactly_that_frame(tmp_path, part, flip):
    data, starts = encoded_file()
    middle = 2
    path = tmp_path / "flip.kprec"
    expected = FRAMES[:middle] + FRAMES[middle + 1 :]
    for offset in _regions(starts[middle], starts[middle + 1])[part]:
        corrupt = bytearray(data)
        corrupt[offset] ^= flip
        path.write_bytes(bytes(corrupt))
        frames, stats = read_all(path)
        assert frames == expected, (part, offset)
        assert stats.bad_frames == 1, (part, offset)
        assert not stats.torn_tail and stats.good_bytes == len(data), (part, offset)


def test_two_corrupt_frames_count_two_and_the_reader_resyncs_after_each(tmp_path):
    data, starts = encoded_file()
    corrupt = bytearray(data)
    corrupt[starts[1] + 12] ^= 0x10
    corrupt[starts[3]] = 0x00
    path = tmp_path / "two.kprec"
    path.write_bytes(bytes(corrupt))
    frames, stats = read_all(path)
    assert frames == [FRAMES[0], FRAMES[2], FRAMES[4]]
    assert stats.bad_frames == 2


def test_corrupt_last_frame_is_a_bad_frame_not_a_torn_tail(tmp_path):
    data, starts = encoded_file()
    corrupt = bytearray(data)
    corrupt[-1] ^= 0x01
    path = tmp_path / "end.kprec"
    path.write_bytes(bytes(corrupt))
    frames, stats = read_all(path)
    assert frames == FRAMES[:-1]
    assert (stats.bad_frames, stats.torn_tail, stats.good_bytes) == (1, False, starts[-1])


def test_garbage_between_frames_costs_no_frame_and_counts_once(tmp_path):
    data, starts = encoded_file()
    spliced = data[: starts[2]] + b"\x00garbage" + SYNC + b"\x01\x00" + data[starts[2] :]
    path = tmp_path / "junk.kprec"
    path.write_bytes(spliced)
    frames, stats = read_all(path)
    assert frames == FRAMES
    assert stats.bad_frames == 1


def test_body_that_is_not_a_frame_tuple_is_a_bad_frame(tmp_path):
    body = b"\x93\x01\x02\x03"  # msgpack [1, 2, 3]: valid CRC, wrong shape
    bogus = FRAME_HEAD.pack(SYNC, len(body), zlib.crc32(body)) + body
    data, starts = encoded_file()
    path = tmp_path / "shape.kprec"
    path.write_bytes(data[: starts[1]] + bogus + data[starts[1] :])
    frames, stats = read_all(path)
    assert frames == FRAMES and stats.bad_frames == 1


def test_unknown_channels_pass_through(tmp_path):
    frames = [(1, 1, 99, 0, {"future": True}), (2, 2, 200, 7, b"raw")]
    data, _ = encoded_file(frames)
    path = tmp_path / "new.kprec"
    path.write_bytes(data)
    read, stats = read_all(path)
    assert read == frames and stats.bad_frames == 0


def _write_segments(tmp_path, count, header=HEADER):
    first = tmp_path / "run.kprec"
    for index in range(count):
        segment_header = dataclasses.replace(header, segment=index)
        frame = encode_frame(index, index, Channel.STATE, index, [float(index)])
        segment_path(first, index).write_bytes(encode_header(segment_header) + frame)
    return first


def test_segments_are_ordered_by_index_from_any_segment(tmp_path):
    first = _write_segments(tmp_path, 12)
    (tmp_path / "run.notes.kprec").write_bytes(b"not a segment")
    (tmp_path / "other.0001.kprec").write_bytes(b"another recording")
    expected = [segment_path(first, i) for i in range(12)]
    assert segment_paths(first) == expected
    assert segment_paths(segment_path(first, 7)) == expected
    readers = open_segments(segment_path(first, 3))
    try:
        assert [r.header.segment for r in readers] == list(range(12))
        assert [f.payload for r in readers for f in r] == [[float(i)] for i in range(12)]
    finally:
        for reader in readers:
            reader.close()


def test_segment_of_another_recording_is_refused(tmp_path):
    first = _write_segments(tmp_path, 2)
    stranger = dataclasses.replace(HEADER, mono_ns=1, segment=2)
    segment_path(first, 2).write_bytes(encode_header(stranger))
    with pytest.raises(RecordingError, match="another recording"):
        open_segments(first)


def test_missing_recording_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        segment_paths(tmp_path / "absent.kprec")
