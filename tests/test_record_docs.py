"""docs/recording.md's stand-alone decoder reads what the writer wrote, damage included."""

import re
import struct
import subprocess
import sys
from pathlib import Path

from kpiod.record.format import Channel, RecordingHeader, encode_frame, encode_header

DOC = Path(__file__).resolve().parents[1] / "docs" / "recording.md"


def test_documented_snippet_decodes_a_damaged_recording_without_kpiod(tmp_path):
    snippet = re.search(r"```python\n(.*?)```", DOC.read_text(), re.S)[1]
    assert "import kpiod" not in snippet and "from kpiod" not in snippet
    script = tmp_path / "decode.py"
    script.write_text(snippet)
    header = RecordingHeader(wall_ns=1, mono_ns=2, config_text="c", model_bytes=b"m", host="h",
                             summary_fields={Channel.STATE: ("tick", "third")})
    frames = [encode_frame(2 + k, k, Channel.STATE, k, struct.pack("<2d", k, k / 3))
              for k in range(4)]
    damaged = frames[1][:-1] + bytes([frames[1][-1] ^ 0x40])
    path = tmp_path / "r.kprec"
    path.write_bytes(encode_header(header) + frames[0] + damaged + b"".join(frames[2:]) + b"\xa5Z\x01")
    lines = subprocess.run(
        [sys.executable, str(script), str(path)], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    assert lines[0].startswith("2 0 0 0 ['channels', 'config_sha256', 'config_text'")
    assert lines[1:] == [f"{2 + k} {k} 30 {k} {{'tick': {float(k)!r}, 'third': {k / 3!r}}}"
                         for k in (0, 2, 3)]
