"""The A50 sample files under tests/data, and the loader the protocol tests share."""

from __future__ import annotations

import math
from dataclasses import fields, is_dataclass
from pathlib import Path

from kpiod.protocol.a50_serial import crc8

DATA = Path(__file__).parent / "data"


def load_samples(filename: str) -> dict[str, bytes]:
    """name → sample line (no terminator) from a file of "# @name" lines each followed by a sample."""
    samples: dict[str, bytes] = {}
    name = None
    for line in (DATA / filename).read_bytes().splitlines():
        if line.startswith(b"# @"):
            name = line[3:].decode()
        elif not line.startswith(b"#") and name is not None:
            samples[name] = line
            name = None
    return samples


def same_record(a: object, b: object) -> bool:
    """Field-by-field equality of records in which NaN equals NaN (an absent altitude)."""
    if is_dataclass(a) and type(a) is type(b):
        return all(same_record(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(map(same_record, a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


def test_same_record_treats_nan_as_equal_and_anything_else_strictly():
    assert same_record((1.0, math.nan), (1.0, math.nan))
    assert not same_record((1.0, math.nan), (1.0, 0.0))
    assert not same_record((1.0,), (1.0, 2.0))


def test_json_samples_are_all_present():
    assert set(load_samples("a50_samples.txt")) == {
        "velocity",
        "position_local",
        "response_get_config",
        "response_reset",
    }


def test_serial_sample_checksums_are_right_except_the_known_bad_wrs():
    samples = load_samples("a50_serial_samples.txt")
    wrong = set()
    for name, line in samples.items():
        if b"*" in line:
            body, checksum = line.rsplit(b"*", 1)
            if crc8(body) != int(checksum, 16):
                wrong.add(name)
    assert wrong == {"wrs_doc_bad_crc"}
    assert len(samples) == 15
