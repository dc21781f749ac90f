"""Recording speed (measured, never asserted): `.venv/bin/pytest tests/bench -m bench`."""

import time

import pytest

from kpiod.record.format import Channel, FrameEncoder, RecordingHeader, encode_frame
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


CHANNELS = (Channel.TICK, Channel.RX_DVL, Channel.RX_AUTOPILOT, Channel.RX_TOPSIDE, Channel.RX_CTL,
            Channel.TX_AUTOPILOT, Channel.TX_CAN, Channel.TX_DVL, Channel.TX_CTL, Channel.STATE,
            Channel.COMMAND, Channel.CONTROLLER, Channel.EVENT, Channel.TIMING)
"""The shell's tick layout (`kpiod.loop.Shell._record`)."""


def shell_tick(k: int) -> tuple:
    """Payloads of a tick like those of tests/data/nominal.kprec (9.7 frames a tick there): a
    600-byte DVL report every third tick, three 40-byte autopilot chunks, one 44-byte command,
    the three array summaries (25, 12 and 8 float64), the tick and timing maps."""
    return (
        ({"late": False, "signal": None},),
        [DVL_LINE[:600]] if k % 3 == 0 else [],
        [bytes(40)] * 3,
        [], [],
        [bytes(44)],
        [], [], [],
        (bytes(200),), (bytes(96),), (bytes(64),),
        [],
        ({"late_ns": 120_000, "compute_ns": 210_000},),
    )


def test_bench_encode_a_shell_tick(benchmark):
    """What the writer thread does per tick: `FrameEncoder.tick` of ~10 frames."""
    encoder, payloads, seq = FrameEncoder(), shell_tick(0), {}
    benchmark(encoder.tick, 10**12, 1000, CHANNELS, payloads, seq)


THROUGHPUT_TICKS = 10_000


def test_bench_writer_throughput_10000_shell_ticks_via_put_tick(benchmark, tmp_path):
    """Sustained: the loop hands over 10,000 ticks back to back (``put_tick`` + ``end_tick``),
    then ``flush`` waits until the writer thread has encoded and written them all."""
    header = RecordingHeader(
        wall_ns=1, mono_ns=0, config_text="", model_bytes=bytes(50_000), host="bench"
    )
    ticks = [shell_tick(k) for k in range(THROUGHPUT_TICKS)]
    frames = sum(len(items) for payloads in ticks for items in payloads)
    writer = RecordingWriter(tmp_path / "bench.kprec", header, queue_frames=frames)
    hand_over_s, total_s = [], []

    def ten_thousand_ticks():
        started = time.perf_counter()
        for k, payloads in enumerate(ticks):
            writer.put_tick(k, k, CHANNELS, payloads)
            writer.end_tick(k, k)
        handed = time.perf_counter()
        writer.flush()
        hand_over_s.append(handed - started)
        total_s.append(time.perf_counter() - started)

    benchmark.pedantic(ten_thousand_ticks, rounds=5, iterations=1)
    writer.close()
    assert writer.stats.frames_dropped == 0 and writer.stats.frames_written == 5 * frames
    rate = THROUGHPUT_TICKS / min(total_s)
    benchmark.extra_info["ticks_per_s"] = rate
    print(f"\nput_tick: {1e6 * min(hand_over_s) / THROUGHPUT_TICKS:.2f} µs a tick in the loop; "
          f"encoded and written: best {rate:,.0f} ticks/s ({frames / THROUGHPUT_TICKS:.1f} frames "
          f"a tick), median {THROUGHPUT_TICKS / sorted(total_s)[2]:,.0f}")
