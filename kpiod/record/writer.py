"""The recording writer: the loop queues encoded frames, one writer thread appends them.

The loop thread calls ``put(frame)`` (never blocks: a frame that finds the bounded queue full is
dropped and counted) and ``end_tick(tick, mono_ns)`` once per tick, which wakes the writer
thread; the thread drains the queue with ``os.write`` on an ``O_APPEND`` descriptor (one write
per tick), ``fsync``s about once per ``fsync_interval_s``, rotates to a new segment (each with its
own header, so each replays alone) when ``rotate_bytes`` would be exceeded, and writes a
``dropout`` record (lost count, first and last tick) after the queue overflowed. The writer
thread is the only code that touches the disk.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

from kpiod.record.format import (
    SEGMENT_SUFFIX,
    Channel,
    FrameEncoder,
    RecordingHeader,
    encode_header,
    segment_path,
)


def clock_anchor() -> tuple[int, int]:
    """(wall_ns, mono_ns) read together: the wall clock between two monotonic reads, paired
    with their midpoint, for the header's clock anchor."""
    before = time.monotonic_ns()
    wall = time.time_ns()
    after = time.monotonic_ns()
    return wall, (before + after) // 2


def recording_name(wall_ns: int) -> str:
    """File name of a recording started at ``wall_ns``: ``kpiod-YYYYmmdd-HHMMSS-mmm.kprec`` (UTC)."""
    start = datetime.fromtimestamp(wall_ns // 1_000_000_000, UTC)
    millis = wall_ns // 1_000_000 % 1000
    return f"kpiod-{start:%Y%m%d-%H%M%S}-{millis:03d}{SEGMENT_SUFFIX}"


@dataclasses.dataclass(slots=True)
class WriterStats:
    """Counters of one recording. Frames and bytes include dropout records; ``bytes_written``
    includes segment headers. ``frames_lost_io`` counts frames of writes that failed."""

    frames_queued: int = 0
    frames_dropped: int = 0
    frames_written: int = 0
    bytes_written: int = 0
    dropout_records: int = 0
    fsyncs: int = 0
    segments: int = 0
    write_errors: int = 0
    frames_lost_io: int = 0
    queue_high_water: int = 0
    last_error: str = ""


@dataclasses.dataclass(slots=True)
class _Dropout:
    lost: int
    first_tick: int
    last_tick: int
    mono_ns: int


class RecordingWriter:
    """Appends frames to ``path`` (a file, or a directory to create a file named by
    ``recording_name`` in). ``rotate_bytes=None`` never rotates; ``fsync_interval_s=None``
    fsyncs only at rotation and close. ``write``, ``fsync`` and ``monotonic`` (s) are injectable
    for tests. The constructor returns once the first segment's header is written, and raises
    the error if it could not be."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        header: RecordingHeader,
        *,
        queue_frames: int = 1024,
        rotate_bytes: int | None = None,
        fsync_interval_s: float | None = 1.0,
        write: Callable[[int, memoryview], int] = os.write,
        fsync: Callable[[int], None] = os.fsync,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if queue_frames < 1:
            raise ValueError(f"queue_frames={queue_frames} must be at least 1")
        if rotate_bytes is not None and rotate_bytes < 1:
            raise ValueError(f"rotate_bytes={rotate_bytes} must be positive or None")
        self._requested_path = Path(path)
        self._header = dataclasses.replace(header, segment=0)
        self._capacity = queue_frames
        self._rotate_bytes = rotate_bytes
        self._fsync_interval_s = fsync_interval_s
        self._write = write
        self._fsync = fsync
        self._monotonic = monotonic
        self._queue: deque[bytes] = deque()
        self._cond = threading.Condition()
        self._stats = WriterStats()
        self.segment_paths: list[Path] = []
        # loop thread only
        self._closed = False
        self._tick_drops = 0
        self._last_tick = -1
        self._last_mono_ns = header.mono_ns
        # shared, under self._cond
        self._dropout: _Dropout | None = None
        self._requested = 0
        self._completed = 0
        self._closing = False
        self._stopped = False
        # writer thread only
        self._encoder = FrameEncoder()
        self._dropout_seq = 0
        self._fd = -1
        self._segment_bytes = 0
        self._header_bytes = 0
        self._dirty = False
        self._last_fsync_s = 0.0
        self._open_error: Exception | None = None
        self._opened = threading.Event()
        self._thread = threading.Thread(target=self._run, name="kpiod-recorder", daemon=True)
        self._thread.start()
        self._opened.wait()
        if self._open_error is not None:
            self._thread.join()
            raise self._open_error

    # --- loop thread -------------------------------------------------------------------------

    def put(self, frame: bytes) -> bool:
        """Queue one encoded frame; False (and counted) when the queue is full or closed."""
        if self._closed or len(self._queue) >= self._capacity:
            self._tick_drops += 1
            return False
        self._queue.append(frame)
        self._stats.frames_queued += 1
        return True

    def end_tick(self, tick: int, mono_ns: int) -> None:
        """Mark the end of loop tick ``tick`` (stamped ``mono_ns``): the writer thread writes
        everything queued so far."""
        with self._cond:
            self._fold_drops(tick, mono_ns)
            self._requested += 1
            self._cond.notify()
        self._last_tick = tick
        self._last_mono_ns = mono_ns

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until everything queued so far is written (not fsynced); False on timeout."""
        with self._cond:
            self._requested += 1
            target = self._requested
            self._cond.notify()
            self._cond.wait_for(lambda: self._completed >= target or self._stopped, timeout)
            return self._completed >= target

    def close(self, timeout: float | None = None) -> bool:
        """Write what is queued (and a last dropout record), fsync, close the file and join
        the writer thread. Drops since the last ``end_tick`` are booked on the next tick.
        False if the thread did not finish within ``timeout``."""
        if not self._closed:
            self._closed = True
            with self._cond:
                self._fold_drops(self._last_tick + 1, self._last_mono_ns)
                self._closing = True
                self._cond.notify()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _fold_drops(self, tick: int, mono_ns: int) -> None:
        """Book the frames dropped during ``tick`` into the pending dropout (holding _cond)."""
        if not self._tick_drops:
            return
        self._stats.frames_dropped += self._tick_drops
        if self._dropout is None:
            self._dropout = _Dropout(self._tick_drops, tick, tick, mono_ns)
        else:
            self._dropout.lost += self._tick_drops
            self._dropout.last_tick = tick
            self._dropout.mono_ns = mono_ns
        self._tick_drops = 0

    @property
    def stats(self) -> WriterStats:
        """A snapshot of the counters."""
        return dataclasses.replace(self._stats)

    @property
    def path(self) -> Path:
        """The first segment's file."""
        return self.segment_paths[0]

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- writer thread -----------------------------------------------------------------------

    def _run(self) -> None:
        try:
            first = self._requested_path
            if first.is_dir():
                first = first / recording_name(self._header.wall_ns)
            self._open_segment(first)
        except Exception as error:  # handed to the constructor, which raises it
            self._open_error = error
            self._opened.set()
            return
        self._opened.set()
        try:
            self._serve()
        finally:
            os.close(self._fd)
            with self._cond:
                self._stopped = True
                self._cond.notify_all()

    def _serve(self) -> None:
        """Write a batch per tick boundary (or flush) until closed; fsync when due."""
        while True:
            with self._cond:
                self._cond.wait_for(
                    lambda: self._requested > self._completed or self._closing,
                    self._seconds_to_fsync(),
                )
                target = self._requested
                closing = self._closing
                dropout, self._dropout = self._dropout, None
            frames = [self._queue.popleft() for _ in range(len(self._queue))]
            self._stats.queue_high_water = max(self._stats.queue_high_water, len(frames))
            if dropout is not None:
                frames.append(self._dropout_frame(dropout))
            self._append_frames(frames)
            self._fsync_if_due(force=closing)
            with self._cond:
                self._completed = target
                self._cond.notify_all()
            if closing:
                return

    def _dropout_frame(self, dropout: _Dropout) -> bytes:
        payload = {
            "lost": dropout.lost,
            "first_tick": dropout.first_tick,
            "last_tick": dropout.last_tick,
        }
        frame = self._encoder.frame(
            dropout.mono_ns, dropout.last_tick, Channel.DROPOUT, self._dropout_seq, payload
        )
        self._dropout_seq += 1
        self._stats.dropout_records += 1
        return frame

    def _open_segment(self, path: Path) -> None:
        """Create segment ``len(segment_paths)`` at ``path`` (never overwriting a file), write
        and fsync its header and the directory entry, then make it the current segment."""
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | os.O_CLOEXEC
        fd = os.open(path, flags, 0o644)
        try:
            data = encode_header(dataclasses.replace(self._header, segment=len(self.segment_paths)))
            self._write_all(fd, data)
            self._fsync(fd)
            directory = os.open(path.parent, os.O_RDONLY | os.O_CLOEXEC)
            try:
                os.fsync(directory)
            finally:
                os.close(directory)
        except OSError:
            os.close(fd)
            raise
        self._fd = fd
        self.segment_paths.append(path)
        self._stats.segments += 1
        self._stats.fsyncs += 1
        self._segment_bytes = self._header_bytes = len(data)
        self._dirty = False
        self._last_fsync_s = self._monotonic()

    def _append_frames(self, frames: list[bytes]) -> None:
        """Write frames in as few writes as rotation allows; a failed write is counted."""
        chunk: list[bytes] = []
        chunk_bytes = 0
        for frame in frames:
            size = self._segment_bytes + chunk_bytes
            if (
                self._rotate_bytes is not None
                and size + len(frame) > self._rotate_bytes
                and size > self._header_bytes
            ):
                self._write_chunk(chunk)
                chunk, chunk_bytes = [], 0
                self._rotate()
            chunk.append(frame)
            chunk_bytes += len(frame)
        self._write_chunk(chunk)

    def _write_chunk(self, chunk: list[bytes]) -> None:
        if not chunk:
            return
        data = b"".join(chunk)
        try:
            self._write_all(self._fd, data)
        except OSError as error:
            self._count_error(error)
            self._stats.frames_lost_io += len(chunk)
            self._dirty = True
            return
        self._segment_bytes += len(data)
        self._stats.frames_written += len(chunk)
        self._dirty = True

    def _write_all(self, fd: int, data: bytes) -> None:
        view = memoryview(data)
        while view:
            written = self._write(fd, view)
            if written <= 0:
                raise OSError(f"write returned {written}")
            view = view[written:]
            self._stats.bytes_written += written

    def _count_error(self, error: OSError) -> None:
        self._stats.write_errors += 1
        self._stats.last_error = str(error)

    def _rotate(self) -> None:
        """Close the current segment and continue in the next; if the next cannot be created,
        count the error and keep appending to the current one."""
        try:
            self._fsync_now()
            previous = self._fd
            self._open_segment(segment_path(self.segment_paths[0], len(self.segment_paths)))
        except OSError as error:
            self._count_error(error)
            return
        os.close(previous)

    def _seconds_to_fsync(self) -> float | None:
        if not self._dirty or self._fsync_interval_s is None:
            return None
        return max(0.0, self._last_fsync_s + self._fsync_interval_s - self._monotonic())

    def _fsync_if_due(self, *, force: bool) -> None:
        due = self._seconds_to_fsync() == 0.0
        if self._dirty and (force or due):
            try:
                self._fsync_now()
            except OSError as error:
                self._count_error(error)

    def _fsync_now(self) -> None:
        self._fsync(self._fd)
        self._stats.fsyncs += 1
        self._dirty = False
        self._last_fsync_s = self._monotonic()
