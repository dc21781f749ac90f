"""The A50 sample files under tests/data, and the loader the protocol tests share."""

from __future__ import annotations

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
