"""A long SITL flight for the issue-4 figures: lateness, compute time, late ticks, RSS.

    .venv/bin/python tools/soak.py [--minutes 10] [--controller kpio-exact] [--out DIR]

The demo's two processes (`kpiod sitl --arm` and `kpiod run`, loopback, real protocols; the
harness of `kpiod.commands.demo`), engaged on the pose it settles at and held for `--minutes`
of daemon ticks, then SIGTERM. Prints the daemon's resident set size (VmRSS of /proc) at the
engage and before the stop, and from its recording (`kpiod record-info --json`): schedule
lateness p50/p99/max and `core.step` compute p50/p99/max; from its `loop_timing` log lines, the
ticks, late ticks and skipped slots over the run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from kpiod import DT_S
from kpiod.commands.demo import (
    ControlClient,
    DaemonProcess,
    SitlProcess,
    daemon_config,
    wait_flight,
    wait_settled,
)


def rss_mb(pid: int) -> float:
    """VmRSS of a process, MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--controller", default="kpio-exact")
    parser.add_argument("--out", type=Path, default=Path("out/soak"))
    args = parser.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    sitl = SitlProcess("--arm", log=out / "sitl.log")
    with tempfile.TemporaryDirectory(prefix="kpiod-soak-") as tmp:
        config = Path(tmp) / "kpiod.toml"
        config.write_text(daemon_config(sitl.ports, controller=args.controller,
                                        record_dir=out / "recordings",
                                        socket_path=Path(tmp) / "ctl.sock"))
        daemon = DaemonProcess(config, Path(tmp), log=out / "daemon.log")
        try:
            started = daemon.wait_event("started", 15.0)
            ctl = ControlClient(started["ctl"])
            start = wait_settled(ctl)
            rss_start = rss_mb(daemon.proc.pid)
            print(f"engaged at tick {start['tick']}, RSS {rss_start:.1f} MB; holding "
                  f"{args.minutes:g} min …", flush=True)
            wait_flight(ctl, start["tick"] + round(args.minutes * 60.0 / DT_S))
            rss_end = rss_mb(daemon.proc.pid)
            ctl.close()
            daemon_exit = daemon.stop()
        finally:
            if daemon.proc.poll() is None:
                daemon.proc.kill()
            sitl.stop()
    info = json.loads(subprocess.run(
        [sys.executable, "-m", "kpiod", "record-info", "--json", started["recording"]],
        check=True, capture_output=True, text=True).stdout)
    windows = [e for e in daemon.events if e.get("event") == "loop_timing"]
    print(json.dumps({
        "controller": args.controller, "minutes": args.minutes, "daemon_exit": daemon_exit,
        "rss_mb": {"engaged": round(rss_start, 1), "end": round(rss_end, 1)},
        "lateness_us": {k: v / 1e3 for k, v in info["timing"]["late_ns"].items()},
        "compute_us": {k: v / 1e3 for k, v in info["timing"]["compute_ns"].items()},
        "ticks": sum(e["ticks"] for e in windows),
        "late_ticks": sum(e["late_ticks"] for e in windows),
        "skipped_slots": sum(e["skipped_slots"] for e in windows)}, indent=1))
    return daemon_exit


if __name__ == "__main__":
    raise SystemExit(main())
