"""The shell's recording, end to end: the nominal flight recorded now (`tools/make_captures.py`:
the real shell and writer against the SITL, in lockstep) is the committed capture frame for frame,
and every frame on disk is the documented encoding of what it holds."""

import importlib.util
from pathlib import Path

from test_record_tick_frames import documented_frame

from kpiod.record.format import Channel
from kpiod.record.reader import RecordingReader

REPO = Path(__file__).resolve().parents[1]
NOMINAL = REPO / "tests" / "data" / "nominal.kprec"


def make_captures():
    spec = importlib.util.spec_from_file_location("make_captures", REPO / "tools" / "make_captures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def frames(path: Path) -> list[tuple]:
    """(mono_ns since the first record, tick, channel, seq, payload) per record — the clock
    anchor is the run's own, and ``timing.compute_ns`` is measured — after checking each
    record's bytes are the documented encoding of its fields."""
    data = path.read_bytes()
    out = []
    with RecordingReader(path) as reader:
        for frame in reader:
            raw = documented_frame(frame.mono_ns, frame.tick, frame.channel, frame.seq, frame.payload)
            assert data[frame.offset:frame.offset + len(raw)] == raw, f"frame at {frame.offset}"
            payload = frame.payload
            if frame.channel == Channel.TIMING:
                assert set(payload) == {"late_ns", "compute_ns"} and payload["compute_ns"] > 0
                payload = payload["late_ns"]
            out.append((frame.mono_ns, frame.tick, frame.channel, frame.seq, payload))
        assert reader.stats.bad_frames == 0 and not reader.stats.torn_tail
        assert out and reader.stats.good_bytes == len(data)
    first = out[0][0]
    return [(mono - first, *rest) for mono, *rest in out]


def test_the_nominal_flight_records_the_committed_capture_frame_for_frame(tmp_path):
    tool = make_captures()
    flight_s, faults = tool.CAPTURES["nominal"]
    path = tool.capture(tmp_path / "nominal.kprec", flight_s, faults)
    recorded, committed = frames(path), frames(NOMINAL)
    assert len(recorded) == len(committed) > 5000
    assert recorded == committed
