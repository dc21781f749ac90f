"""What every transport shares: its counters and health (``LinkStatus``), the retry schedule of a
link that reconnects (``Backoff``), and the interface the loop drives (``Transport``).

A transport never blocks and never raises into the loop: an error is counted, its text kept in
``last_error``, and the link goes down (and, where it can, retries on its own schedule). Times
are monotonic nanoseconds from a clock the transport is given, so tests drive them directly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

NS_PER_S = 1_000_000_000

MonotonicNs = Callable[[], int]
"""A monotonic clock, ns (``time.monotonic_ns`` in the daemon)."""


@dataclasses.dataclass(slots=True)
class LinkStatus:
    """Counters and health of one transport. ``up``: connected / open / bound and usable.
    ``bytes_dropped`` counts outgoing bytes not sent (link down, peer unknown, buffer full);
    ``open_failures`` the connects or opens that failed; ``last_error`` the latest reason."""

    name: str
    up: bool = False
    bytes_in: int = 0
    bytes_out: int = 0
    chunks_in: int = 0
    writes: int = 0
    bytes_dropped: int = 0
    read_errors: int = 0
    write_errors: int = 0
    connects: int = 0
    open_failures: int = 0
    disconnects: int = 0
    last_error: str = ""

    def count_read_error(self, error: BaseException | str) -> None:
        self.read_errors += 1
        self.last_error = str(error)

    def count_write_error(self, error: BaseException | str) -> None:
        self.write_errors += 1
        self.last_error = str(error)

    def count_received(self, chunk: bytes) -> None:
        self.chunks_in += 1
        self.bytes_in += len(chunk)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class Backoff:
    """Exponential retry delays: ``initial_s``, doubled after each failure up to ``max_s``,
    back to ``initial_s`` after ``reset()`` (a connection that delivered data)."""

    def __init__(self, initial_s: float = 0.1, max_s: float = 5.0) -> None:
        if not 0.0 < initial_s <= max_s:
            raise ValueError(f"backoff needs 0 < initial_s ({initial_s}) <= max_s ({max_s})")
        self._initial_ns = int(initial_s * NS_PER_S)
        self._max_ns = int(max_s * NS_PER_S)
        self._delay_ns = self._initial_ns

    def next_attempt_ns(self, failed_at_ns: int) -> int:
        """When to retry after a failure at ``failed_at_ns``; lengthens the next delay."""
        attempt = failed_at_ns + self._delay_ns
        self._delay_ns = min(2 * self._delay_ns, self._max_ns)
        return attempt

    def reset(self) -> None:
        self._delay_ns = self._initial_ns


class Transport(Protocol):
    """What the loop needs of a byte transport."""

    status: LinkStatus

    def fileno(self) -> int:
        """A descriptor that turns readable when ``read_available`` has something; -1 when
        there is none right now (down, or a bus without one): the loop then only polls."""
        ...

    def read_available(self) -> list[bytes]:
        """Everything received since the last call, in arrival order; services reconnects."""
        ...

    def write(self, data: bytes) -> None:
        """Queue ``data`` for sending; never blocks."""
        ...

    def close(self) -> None: ...
