"""The recording writer: the loop queues encoded frames, one writer thread appends them.

The loop thread calls ``put(frame)`` (never blocks: a frame that finds the bounded queue full is
dropped and counted) and ``end_tick(tick, mono_ns)`` once per tick, which hands the tick's frames
to the writer thread as one batch on a ``queue.SimpleQueue`` — the loop and the thread share no
lock, so the loop never waits for the thread (nor for the GIL convoy a shared lock would make).
The thread drains every batch waiting with one ``os.write`` on an ``O_APPEND`` descriptor and
then rests ``write_interval_s`` (20 ms, half a 25 Hz tick), so a loop that runs ticks back to
back (a replay, a lockstep simulation) has its frames written in large chunks and the thread
takes the GIL about 50 times a second, not once per tick. It ``fsync``s about once per
``fsync_interval_s``, rotates to a new segment (each with its own header, so each replays alone)
when ``rotate_bytes`` would be exceeded, and writes a ``dropout`` record (lost count, first and
last tick) after the queue overflowed. The writer thread is the only code that touches the disk.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import threading
import time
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


@dataclasses.dataclass(slots=True)
class _Batch:
    """What the loop hands the writer thread: frames, the drops booked with them, and for
    ``flush`` / ``close`` the event to set once written / whether to stop."""

    frames: list[bytes]
    dropout: _Dropout | None = None
    done: threading.Event | None = None
    closing: bool = False


class RecordingWriter:
    """Appends frames to ``path`` (a file, or a directory to create a file named by
    ``recording_name`` in). ``rotate_bytes=None`` never rotates; ``fsync_interval_s=None``
    fsyncs only at rotation and close; after each write the thread rests ``write_interval_s``
    (``flush`` and ``close`` wait at most that long for it). ``write``, ``fsync`` and
    ``monotonic`` (s) are injectable for tests. The constructor returns once the first
    segment's header is written, and raises the error if it could not be."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        header: RecordingHeader,
        *,
        queue_frames: int = 1024,
        rotate_bytes: int | None = None,
        fsync_interval_s: float | None = 1.0,
        write_interval_s: float = 0.02,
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
        self._write_interval_s = write_interval_s
        self._write = write
        self._fsync = fsync
        self._monotonic = monotonic
        self._batches: queue.SimpleQueue[_Batch] = queue.SimpleQueue()
        self._stats = WriterStats()
        self.segment_paths: list[Path] = []
        # loop thread only
        self._frames: list[bytes] = []
        self._closed = False
        self._tick_drops = 0
        self._dropout: _Dropout | None = None
        self._last_tick = -1
        self._last_mono_ns = header.mono_ns
        # written by the writer thread only, read by the loop: frames handed over minus this is
        # what the queue holds
        self._taken = 0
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
        return self.put_tick([frame]) == 1

    def put_tick(self, frames: list[bytes]) -> int:
        """Queue a tick's encoded frames in order; those that find the queue full (or the writer
        closed) are dropped and counted. Returns how many were queued."""
        stats = self._stats
        depth = stats.frames_queued - self._taken
        room = 0 if self._closed else max(0, self._capacity - depth)
        accepted = frames if len(frames) <= room else frames[:room]
        self._tick_drops += len(frames) - len(accepted)
        if accepted:
            self._frames += accepted
            stats.frames_queued += len(accepted)
            if depth + len(accepted) > stats.queue_high_water:
                stats.queue_high_water = depth + len(accepted)
        return len(accepted)

    def end_tick(self, tick: int, mono_ns: int) -> None:
        """Mark the end of loop tick ``tick`` (stamped ``mono_ns``): the writer thread writes
        everything queued so far."""
        self._fold_drops(tick, mono_ns)
        self._hand_over()
        self._last_tick = tick
        self._last_mono_ns = mono_ns

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until everything queued so far is written (not fsynced); False on timeout."""
        done = threading.Event()
        self._hand_over(done=done)
        return done.wait(timeout)

    def close(self, timeout: float | None = None) -> bool:
        """Write what is queued (and a last dropout record), fsync, close the file and join
        the writer thread. Drops since the last ``end_tick`` are booked on the next tick.
        False if the thread did not finish within ``timeout``."""
        if not self._closed:
            self._fold_drops(self._last_tick + 1, self._last_mono_ns)
            self._hand_over(closing=True)
            self._closed = True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _hand_over(self, done: threading.Event | None = None, closing: bool = False) -> None:
        if self._closed or self._stopped:
            if done is not None:
                done.set()
            return
        self._batches.put(_Batch(self._frames, self._dropout, done, closing))
        self._frames, self._dropout = [], None

    def _fold_drops(self, tick: int, mono_ns: int) -> None:
        """Book the frames dropped during ``tick`` into the pending dropout."""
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
            self._stopped = True
            while not self._batches.empty():  # nobody will write these: wake their waiters
                batch = self._batches.get_nowait()
                if batch.done is not None:
                    batch.done.set()

    def _serve(self) -> None:
        """Write every batch waiting at once (one write), fsync when due, until closed."""
        while True:
            try:
                batches = [self._batches.get(timeout=self._seconds_to_fsync())]
            except queue.Empty:
                self._fsync_if_due(force=False)
                continue
            while not self._batches.empty():
                batches.append(self._batches.get_nowait())
            frames: list[bytes] = []
            dropout: _Dropout | None = None
            for batch in batches:
                frames += batch.frames
                dropout = _merge(dropout, batch.dropout)
            self._taken += len(frames)
            if dropout is not None:
                frames.append(self._dropout_frame(dropout))
            self._append_frames(frames)
            closing = any(batch.closing for batch in batches)
            self._fsync_if_due(force=closing)
            for batch in batches:
                if batch.done is not None:
                    batch.done.set()
            if closing:
                return
            time.sleep(self._write_interval_s)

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
        """Write frames in as few writes as rotation allows (one, unless this batch rotates);
        a failed write is counted."""
        if self._rotate_bytes is None or \
                self._segment_bytes + sum(map(len, frames)) <= self._rotate_bytes:
            self._write_chunk(frames)
            return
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


def _merge(first: _Dropout | None, second: _Dropout | None) -> _Dropout | None:
    """One dropout record for two consecutive episodes handed over in one write."""
    if first is None or second is None:
        return first or second
    return _Dropout(first.lost + second.lost, first.first_tick, second.last_tick, second.mono_ns)
