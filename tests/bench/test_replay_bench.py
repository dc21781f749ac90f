"""Replay throughput and the tick's cost with recording on and off (measured, never asserted):
`.venv/bin/pytest tests/bench/test_replay_bench.py -m bench -s`.

Throughput: `replay` of tests/data/nominal.kprec (560 ticks), bit for bit (kpo, the recorded
controller) and what-if under each controller at the shipped model size. Tick cost: the real
`kpiod.loop.Shell.step` ticking a Core built from that capture's header over its recorded
inputs (an ``rx_type`` that hands out the recorded ``Rx``; no links, a fake clock), with no
recorder and with a `RecordingWriter` — the difference is the shell's encoding and queueing.
"""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np
import pytest

from kpiod.io.journal import make_logger
from kpiod.io.links import Links
from kpiod.loop import Scheduler, Shell
from kpiod.record.reader import open_segments
from kpiod.record.replay import RecordedTicks, build_core, replay
from kpiod.record.writer import RecordingWriter

pytestmark = pytest.mark.bench

NOMINAL = Path(__file__).parents[1] / "data" / "nominal.kprec"
PERIOD_NS = 40_000_000


@pytest.mark.parametrize("controller", [None, "pid", "kpo", "kpio", "kpio-exact"])
def test_bench_replay_throughput(benchmark, controller):
    rates = []

    def one_replay():
        result = replay(NOMINAL, controller=controller)
        rates.append(result.ticks_per_s)
        return result

    benchmark.pedantic(one_replay, rounds=5, iterations=1)
    benchmark.extra_info["ticks_per_s"] = rates
    print(f"\nreplay {controller or 'bit-for-bit (kpo)'}: best {max(rates):.0f}, median "
          f"{float(np.median(rates)):.0f} ticks/s over {len(rates)} rounds")


def shell_step_ns(recording: bool, tmp_path: Path) -> np.ndarray:
    """Duration of every ``Shell.step`` over the capture's ticks, ns."""
    readers = open_segments(NOMINAL)
    header = readers[0].header
    inputs = [tick.rx for tick in RecordedTicks(readers)]
    for reader in readers:
        reader.close()
    feed = iter(inputs)
    now = [0]
    scheduler = Scheduler(PERIOD_NS, lambda: now[0],
                          lambda deadline: now.__setitem__(0, max(now[0], deadline)))
    recorder = RecordingWriter(tmp_path / f"bench-{recording}.kprec", header) if recording else None
    shell = Shell(build_core(header), lambda **_: next(feed), Links(),
                  log=make_logger(io.StringIO()), clock=lambda: now[0], scheduler=scheduler,
                  recorder=recorder)
    shell.scheduler.start(0)
    durations = []
    for _ in inputs:
        started = time.perf_counter_ns()
        shell.step()
        durations.append(time.perf_counter_ns() - started)
    shell.close()
    return np.array(durations[50:])  # after the start-up and the first allocations


def test_bench_tick_cost_with_and_without_recording(benchmark, tmp_path):
    def both():
        return shell_step_ns(False, tmp_path / "off"), shell_step_ns(True, tmp_path / "on")

    (tmp_path / "off").mkdir()
    (tmp_path / "on").mkdir()
    off, on = benchmark.pedantic(both, rounds=1, iterations=1)
    for name, values in (("recording off", off), ("recording on", on)):
        p50, p99 = np.percentile(values, [50, 99]) / 1e3
        benchmark.extra_info[name] = {"p50_us": p50, "p99_us": p99}
        print(f"\nShell.step, {name}: p50 {p50:.0f} µs, p99 {p99:.0f} µs, max "
              f"{values.max() / 1e3:.0f} µs")
