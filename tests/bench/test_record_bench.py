"""Recording speed (measured, never asserted): `.venv/bin/pytest tests/bench -m bench`."""

import pytest

from kpiod.record.format import Channel, RecordingHeader, encode_frame
from kpiod.record.writer import RecordingWriter

pytestmark = pytest.mark.bench

STATE = {"y": [0.1 * i for i in range(8)], "valid": [True] * 8, "age_ticks": [0] * 8}
DVL_LINE = b'{"time":12.3,"vx":0.01,"vy":-0.02,"vz":0.0,"fom":0.002,"altitude":2.1,' * 4
TICK = [
    (Channel.RX_DVL, DVL_LINE),
    (Channel.RX_AUTOPILOT, bytes(180)),
    (Channel.TX_AUTOPILOT, bytes(60)),
    (Channel.STATE, STATE),
    (Channel.COMMAND, [1.0, -2.0, 3.0, 0.5]),
    (Channel.CONTROLLER, [0.25] * 32),
    (Channel.TIMING, {"late_ns": 120_000, "compute_ns": 900_000}),
    (Channel.EVENT, {"kind": "failsafe", "from": "ok", "to": "neutral"}),
]


def test_bench_encode_frame_state_map(benchmark):
    benchmark(encode_frame, 10**12, 1000, Channel.STATE, 1000, STATE)


def test_bench_encode_frame_raw_dvl_bytes(benchmark):
    benchmark(encode_frame, 10**12, 1000, Channel.RX_DVL, 1000, DVL_LINE)


def test_bench_writer_throughput_1000_ticks_of_8_frames(benchmark, tmp_path):
    header = RecordingHeader(
        wall_ns=1, mono_ns=0, config_text="", model_bytes=bytes(50_000), host="bench"
    )
    frames = [encode_frame(0, 0, channel, 0, payload) for channel, payload in TICK]
    writer = RecordingWriter(tmp_path / "bench.kprec", header, queue_frames=10_000)

    def thousand_ticks():
        for tick in range(1000):
            for frame in frames:
                writer.put(frame)
            writer.end_tick(tick, tick)
        writer.flush()

    benchmark.pedantic(thousand_ticks, rounds=10, iterations=1)
    writer.close()
    stats = writer.stats
    assert stats.frames_dropped == 0
    benchmark.extra_info["bytes_per_tick"] = sum(map(len, frames))
    benchmark.extra_info["fsyncs"] = stats.fsyncs
