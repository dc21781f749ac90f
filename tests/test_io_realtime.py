"""Real-time set-up with injected system calls (the test process's scheduling is never
touched): success, and the fall-back to SCHED_OTHER when refused, reported in the event."""

from __future__ import annotations

import errno
import gc

import pytest

from kpiod.io.realtime import configure_realtime, freeze_heap, thaw_heap


def refuse(*_args):
    raise PermissionError(errno.EPERM, "Operation not permitted")


def test_everything_permitted():
    calls = []
    event = configure_realtime(
        50,
        {3},
        True,
        set_fifo=lambda p: calls.append(("fifo", p)),
        set_affinity=lambda cpus: calls.append(("cpus", cpus)),
        mlockall=lambda: calls.append(("mlockall",)),
    )
    assert calls == [("fifo", 50), ("cpus", {3}), ("mlockall",)]
    assert event == {
        "event": "realtime",
        "level": "info",
        "policy": "SCHED_FIFO",
        "priority": 50,
        "cpus": [3],
        "memory_locked": True,
    }


def test_refusals_fall_back_to_sched_other_and_say_so():
    event = configure_realtime(50, {1}, True, set_fifo=refuse, set_affinity=refuse, mlockall=refuse)
    assert event["policy"] == "SCHED_OTHER" and event["priority"] == 0
    assert event["cpus"] is None and event["memory_locked"] is False
    assert event["level"] == "warning"
    assert event["refused"] == [
        "SCHED_FIFO 50: Operation not permitted; running at SCHED_OTHER",
        "CPU affinity [1]: Operation not permitted",
        "mlockall: Operation not permitted",
    ]


def test_priority_zero_leaves_the_scheduler_alone():
    event = configure_realtime(
        0, None, False, set_fifo=refuse, set_affinity=refuse, mlockall=refuse
    )
    assert event["policy"] == "SCHED_OTHER" and "refused" not in event


def test_priority_outside_the_fifo_range_is_a_value_error():
    with pytest.raises(ValueError, match="outside 0..99"):
        configure_realtime(100, None, False)


def test_freeze_heap_disables_the_collector_and_moves_objects_to_the_permanent_generation():
    try:
        freeze_heap()
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    finally:
        thaw_heap()
    assert gc.isenabled() and gc.get_freeze_count() == 0
