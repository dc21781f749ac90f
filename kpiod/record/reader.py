"""Reading `.kprec` recordings: header, frames, torn tails and corrupt frames.

The reader maps the file and walks its frames. A frame that runs past the end of the file is a
torn tail (the writer was killed mid-append): iteration ends cleanly and ``good_bytes`` is where
the last complete frame ended. A frame whose sync, length, CRC or body shape is wrong is skipped:
the reader scans forward to the next position where a complete, CRC-valid frame starts and
counts one ``bad_frame`` for the skipped span, so one flipped byte costs exactly one frame.
Unknown channels pass through. An unknown major ``format`` is refused.
"""

from __future__ import annotations

import mmap
import os
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from kpiod.record.format import (
    FRAME_HEAD,
    MAGIC,
    MAX_BODY_BYTES,
    SYNC,
    Channel,
    RecordingError,
    RecordingHeader,
    segment_index,
    segment_path,
    unpack_body,
)


class Frame(NamedTuple):
    """One record: loop stamp ``mono_ns`` (CLOCK_MONOTONIC ns), ``tick``, ``channel`` id,
    per-channel ``seq``, decoded ``payload`` and the byte ``offset`` of its sync in the file
    (a named tuple: immutable, and cheap to make once per frame)."""

    mono_ns: int
    tick: int
    channel: int
    seq: int
    payload: Any
    offset: int


@dataclass(slots=True)
class ReaderStats:
    """What one pass over the file found. ``good_bytes`` is the end offset of the last complete
    frame (the header counts); ``torn_tail`` is True when the file ends inside a frame."""

    frames: int = 0
    bad_frames: int = 0
    good_bytes: int = 0
    torn_tail: bool = False
    file_bytes: int = 0


_HEAD = FRAME_HEAD.size
_unpack_head = FRAME_HEAD.unpack_from
_crc32 = zlib.crc32
_new_frame = tuple.__new__  # a Frame from its six values without the named tuple's Python __new__


class RecordingReader:
    """A recording file (one segment). Iterating yields its data frames (not the header) and
    updates ``stats``; each iteration starts again from the first frame after the header."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        with open(self.path, "rb") as file:
            size = os.fstat(file.fileno()).st_size
            if size < len(MAGIC):
                raise RecordingError(f"{self.path}: {size} bytes, too short for a kpiod recording")
            self._map = mmap.mmap(file.fileno(), size, access=mmap.ACCESS_READ)
        self._view = memoryview(self._map)
        self.stats = ReaderStats(file_bytes=size)
        try:
            self.header, self._data_start = self._read_header()
        except RecordingError:
            self.close()
            raise

    def _read_header(self) -> tuple[RecordingHeader, int]:
        if self._view[: len(MAGIC)] != MAGIC:
            raise RecordingError(f"{self.path}: not a kpiod recording (bad magic)")
        decoded = self._decode_at(len(MAGIC))
        if not isinstance(decoded, tuple):
            raise RecordingError(f"{self.path}: header record is {decoded}")
        frame, end = decoded
        if frame.channel != Channel.HEADER:
            raise RecordingError(f"{self.path}: first record is on channel {frame.channel}")
        try:
            header = RecordingHeader.from_payload(frame.payload)
        except RecordingError as error:
            raise type(error)(f"{self.path}: {error}") from None
        self.stats.good_bytes = end
        return header, end

    def _decode_at(self, pos: int) -> tuple[Frame, int] | str:
        """The frame starting at ``pos`` and its end offset, or why there is none there:
        "truncated" (runs past the end of the file) or "corrupt"."""
        view = self._view
        size = len(view)
        if size - pos < _HEAD:
            whole_sync = view[pos : pos + 2] == SYNC[: size - pos]
            return "truncated" if whole_sync else "corrupt"
        sync, length, crc = _unpack_head(view, pos)
        if sync != SYNC or length > MAX_BODY_BYTES:
            return "corrupt"
        end = pos + _HEAD + length
        if end > size:
            return "truncated"
        body = view[pos + _HEAD : end]
        if _crc32(body) != crc:
            return "corrupt"
        try:
            fields = unpack_body(body)
        except (ValueError, TypeError):
            return "corrupt"
        if type(fields) is not list or len(fields) != 5:
            return "corrupt"
        mono_ns, tick, channel, seq, payload = fields
        if not (type(mono_ns) is int and type(tick) is int and type(channel) is int
                and type(seq) is int):
            return "corrupt"
        return _new_frame(Frame, (mono_ns, tick, channel, seq, payload, pos)), end

    def _next_frame(self, pos: int) -> tuple[Frame, int] | None:
        """The first complete, valid frame starting after ``pos``."""
        start = pos + 1
        while (start := self._map.find(SYNC, start)) != -1:
            decoded = self._decode_at(start)
            if isinstance(decoded, tuple):
                return decoded
            start += 1
        return None

    def __iter__(self) -> Iterator[Frame]:
        self.stats = stats = ReaderStats(file_bytes=len(self._view), good_bytes=self._data_start)
        pos = self._data_start
        size = len(self._view)
        while pos < size:
            decoded = self._decode_at(pos)
            if not isinstance(decoded, tuple):
                found = self._next_frame(pos)
                if found is None:
                    if decoded == "truncated":
                        stats.torn_tail = True
                    else:
                        stats.bad_frames += 1
                    return
                stats.bad_frames += 1
                decoded = found
            frame, pos = decoded
            stats.frames += 1
            stats.good_bytes = pos
            yield frame

    def close(self) -> None:
        self._view.release()
        self._map.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def segment_paths(path: str | os.PathLike[str]) -> list[Path]:
    """The existing segment files of the recording ``path`` belongs to (any of its segments
    may be named), ordered by segment index."""
    first, _ = segment_index(Path(path))
    candidates = [first, *first.parent.glob(f"{first.stem}.*{first.suffix}")]
    indexed = {}
    for candidate in candidates:
        base, index = segment_index(candidate)
        if base == first and candidate == segment_path(first, index) and candidate.is_file():
            indexed[index] = candidate
    if not indexed:
        raise FileNotFoundError(f"no recording segments for {path}")
    return [indexed[i] for i in sorted(indexed)]


def open_segments(path: str | os.PathLike[str]) -> list[RecordingReader]:
    """Readers for every segment of a rotated recording, in order. Each segment's header must
    carry its own index and the first segment's clock anchor and config."""
    readers: list[RecordingReader] = []
    try:
        for segment in segment_paths(path):
            reader = RecordingReader(segment)
            readers.append(reader)
            _, index = segment_index(segment)
            first = readers[0].header
            if reader.header.segment != index:
                raise RecordingError(
                    f"{segment}: header says segment {reader.header.segment}, name says {index}"
                )
            same = (first.wall_ns, first.mono_ns, first.config_sha256)
            if (reader.header.wall_ns, reader.header.mono_ns, reader.header.config_sha256) != same:
                raise RecordingError(f"{segment}: belongs to another recording than {readers[0].path}")
    except (RecordingError, OSError):
        for reader in readers:
            reader.close()
        raise
    return readers
