"""Make the replay regression captures in tests/data/: the real shell against the SITL.

    .venv/bin/python tools/make_captures.py [--out tests/data] [--only NAME ...]
    .venv/bin/python tools/make_captures.py --expected [--out tests/data] [--only NAME ...]
    .venv/bin/python tools/make_captures.py --forever DIR   (the SIGKILL test's child)

The captures are the regression tests' fixed inputs: make them once, and again only when the
inputs no longer fit (a new scenario, or the core asking its peers for something the recorded
ones never sent). `--expected` (`make expected`) rewrites each capture's companion
`NAME.expected.msgpack` — what the current core produces on the capture's inputs
(`kpiod.analysis.expected`) — when the core's output changes on purpose; making a capture
writes its companion too.

Each capture runs the daemon's shell (`kpiod.loop.load`, `Shell`, the recorder) in this process
against a `kpiod.sim.sitl.Sitl` over real loopback sockets — MAVLink over UDP through the SITL's
router, the A50 JSON over TCP, the control socket — in lockstep: the shell's scheduler waits on
a simulated clock, and each wait steps the SITL by one tick (so a capture takes a few seconds
and the vehicle sees the daemon's commands one tick later, as over a real link). The SITL's
topside station sends the ground station's heartbeats, the engage command and the set-point.

Captures (25 Hz; the vehicle boots armed in STABILIZE at 3 m, with a 2 s input delay except
in `teleop`):

- `nominal.kprec`: kpo (the shipped model, τ = 2 s), engaged at 4 s, a set-point step of
  (+1 m, +0.5 m, +0.5 m, +0.3 rad) at 5 s, flown to 22 s, then SIGTERM-style shutdown;
- `dvl_dropout.kprec`: the same flight with the DVL silent from 9 s for 4 s (DEGRADED, HOLD);
- `heartbeat_loss.kprec`: the autopilot's heartbeats stop at 9 s for 4 s (RELEASE);
- `malformed_dvl.kprec`: garbage bytes, a torn JSON line and invalid reports in the DVL stream;
- `teleop.kprec`: never engaged; the topside joystick (MANUAL_CONTROL to the autopilot) flies
  holds on each axis and a combined one, neutral in between — training data for
  `kpiod.analysis.training`.

`--forever DIR` ticks the nominal set-up without end, recording to DIR/rec/, and prints
"ticking" once 150 ticks are on disk, engaged (the SIGKILL test then kills the process).
"""

from __future__ import annotations

import argparse
import io
import os
import select
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from kpiod import DT_S
from kpiod.analysis.expected import companion_path, write_expected
from kpiod.analysis.replay import expected_outputs
from kpiod.io.journal import make_logger
from kpiod.loop import Scheduler, Shell, load, open_recorder
from kpiod.sim.sitl import Sitl, SitlOptions
from kpiod.sim.vehicle import SimConfig

PERIOD_NS = round(DT_S * 1e9)
START_DEPTH_M = 3.0
ENGAGE_S = 4.0
SETPOINT_S = 5.0
STEP = (1.0, 0.5, 0.5, 0.3)
"""The set-point, relative to the start pose: x, y (m, mission frame), z (m, down), yaw (rad)."""

NOMINAL = [{"fault": "topside_engage", "at_s": ENGAGE_S},
           {"fault": "topside_setpoint", "x": STEP[0], "y": STEP[1], "z": START_DEPTH_M + STEP[2],
            "yaw": STEP[3], "at_s": SETPOINT_S}]
CAPTURES: dict[str, tuple[float, list[dict]]] = {  # name: (flight s, fault actions)
    "nominal": (22.0, NOMINAL),
    "dvl_dropout": (22.0, [*NOMINAL, {"fault": "dvl_silence", "duration_s": 4.0, "at_s": 9.0}]),
    "heartbeat_loss": (22.0, [*NOMINAL,
                              {"fault": "heartbeat_loss", "duration_s": 4.0, "at_s": 9.0}]),
    "malformed_dvl": (22.0, [*NOMINAL,
                             {"fault": "dvl_garbage", "bytes": 200, "at_s": 7.0},
                             {"fault": "dvl_torn", "at_s": 9.0},
                             {"fault": "dvl_garbage", "bytes": 3000, "at_s": 11.0},
                             {"fault": "dvl_invalid", "duration_s": 1.0, "at_s": 13.0},
                             {"fault": "dvl_torn", "at_s": 15.5}]),
    "teleop": (22.0, [{"fault": "topside_joystick", "x": x, "y": y, "z": z, "r": r, "at_s": at}
                      for at, x, y, z, r in ((2.0, 600, 0, 500, 0), (5.0, 0, 0, 500, 0),
                                             (6.0, 0, -500, 500, 0), (9.0, 0, 0, 500, 0),
                                             (10.0, 0, 0, 700, 0), (12.0, 0, 0, 500, 0),
                                             (13.0, 0, 0, 500, 400), (16.0, 0, 0, 500, 0),
                                             (17.0, -500, 300, 350, -300),
                                             (20.0, 0, 0, 500, 0))]),
}
"""name → (seconds of flight before the shutdown, SITL fault actions)."""
NO_DELAY = {"teleop"}
"""Captures of a vehicle without input delay (training data, as the paper's §VI-B)."""

CONFIG = """schema_version = 1
[controller]
kind = "{controller}"
assumed_delay_s = {assumed_delay_s!r}
allow_sim_model = true
[autopilot]
endpoint = "udpout:127.0.0.1:{mavlink}"
surface_pressure_hpa = {surface_hpa!r}
[dvl]
host = "127.0.0.1"
port = {a50}
[ctl]
socket_path = "{state}/ctl.sock"
[record]
directory = "{state}/rec"
"""


class SimulatedClock:
    """Simulated CLOCK_MONOTONIC (ns) for the shell's scheduler: each wait for a deadline steps
    the SITL one tick and jumps to the deadline, so no tick is ever late and a capture is the
    same on every run. ``measured`` adds the real time since that jump: the shell times the
    step with it, so the recorded compute time is real. It starts at the real clock, next to
    the recording's anchor."""

    def __init__(self, sitl: Sitl) -> None:
        self.sitl = sitl
        self.shell_fds: list[int] = []
        self.now_ns = self._real_ns = time.monotonic_ns()

    def __call__(self) -> int:
        return self.now_ns

    def measured(self) -> int:
        return self.now_ns + time.monotonic_ns() - self._real_ns

    def wait_until(self, deadline_ns: int) -> None:
        """Deliver what the daemon sent last tick, step the vehicle, and let the daemon's
        sockets take what the SITL sent (loopback delivers within the send call)."""
        self.sitl.poll(0.0)
        self.sitl.step()
        select.select(self.shell_fds, [], [], 0.0)
        self.now_ns, self._real_ns = max(self.now_ns, deadline_ns), time.monotonic_ns()


def _shell(state: Path, sitl: Sitl, controller: str, extra: str = "",
           assumed_delay_s: float = 2.0, autopilot: str = ""):
    """The daemon's shell, recorder and core on ``CONFIG`` (``extra``: TOML tables appended;
    ``assumed_delay_s``: the controller's delay; ``autopilot``: lines added to [autopilot]).
    With ``autopilot.signing_key_file`` the shell signs what it sends."""
    ports = sitl.ports()
    config = state / "kpiod.toml"
    text = CONFIG.format(controller=controller, assumed_delay_s=assumed_delay_s,
                         mavlink=ports["mavlink"], a50=ports["a50"], state=state,
                         surface_hpa=sitl.vehicle.config.sensors.surface_pressure_hpa)
    config.write_text(text.replace("[autopilot]\n", "[autopilot]\n" + autopilot) + extra)
    startup = load(config, state, environ={})
    clock = SimulatedClock(sitl)
    links = startup.links.open(clock=clock)
    clock.shell_fds = [fd for link in links.sources().values() if (fd := link.fileno()) >= 0]
    recorder = open_recorder(startup, state)
    shell = Shell(startup.core, startup.rx_type, links, log=make_logger(io.StringIO()),
                  clock=clock.measured, scheduler=Scheduler(PERIOD_NS, clock, clock.wait_until),
                  recorder=recorder, release=startup.release, signer=startup.signer)
    return shell, recorder, startup.core


def _sitl(faults: list[dict], seed: int, delay_s: float, signing_key: bytes | None = None) -> Sitl:
    """The SITL of every capture (``signing_key``: its autopilot and topside sign)."""
    sim = replace(SimConfig(), seed=seed, delay_s=delay_s,
                  initial_eta6=(0.0, 0.0, START_DEPTH_M, 0.0, 0.0, 0.0))
    sitl = Sitl(SitlOptions(sim=sim, arm=True, topside=True, signing_key=signing_key))
    for action in faults:
        sitl.schedule(action)
    return sitl


def capture(out: Path, flight_s: float, faults: list[dict], *, controller: str = "kpo",
            seed: int = 0, delay_s: float = SimConfig().delay_s,
            assumed_delay_s: float | str = 2.0, on_tick=None) -> Path:
    """Fly the SITL (input delay ``delay_s``) with the real shell for ``flight_s`` s, the
    controller assuming ``assumed_delay_s``, stop it as SIGTERM does, and move the recording
    to ``out``. ``on_tick(k, core)`` is called after each flown tick k (a test's look at the
    core)."""
    sitl = _sitl(faults, seed, delay_s)
    with tempfile.TemporaryDirectory(prefix="kpiod-capture-") as directory:
        shell, recorder, core = _shell(Path(directory), sitl, controller,
                                       assumed_delay_s=assumed_delay_s)
        try:
            shell.scheduler.start()
            for k in range(round(flight_s / DT_S)):
                shell.step()
                if on_tick is not None:
                    on_tick(k, core)
            shell.request_stop()
            while not shell.step():
                pass
        finally:
            shell.close()
            sitl.close()
        os.replace(recorder.path, out)
    return out


def record(name: str, out_dir: Path) -> Path:
    """Make the capture ``name`` of `CAPTURES` as ``out_dir/name.kprec``."""
    flight_s, faults = CAPTURES[name]
    return capture(out_dir / f"{name}.kprec", flight_s, faults,
                   delay_s=0.0 if name in NO_DELAY else SimConfig().delay_s)


def tick_forever(state: Path) -> None:
    """The nominal set-up without end, its state and recording (``rec/*.kprec``) in ``state``;
    "ticking" on stdout once 150 ticks (engaged, flying to the set-point) are on disk."""
    shell, recorder, _ = _shell(state, _sitl(NOMINAL, 0, SimConfig().delay_s), "kpo")
    shell.scheduler.start()
    for _ in range(150):
        shell.step()
    recorder.flush(timeout=5.0)
    print("ticking", flush=True)
    while True:
        shell.step()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parents[1] / "tests" / "data"))
    parser.add_argument("--only", nargs="*", choices=sorted(CAPTURES), default=sorted(CAPTURES))
    parser.add_argument("--forever", metavar="DIR", help="tick without end, recording in DIR/rec")
    parser.add_argument("--expected", action="store_true",
                        help="only rewrite the captures' expected outputs (NAME.expected.msgpack)")
    args = parser.parse_args(argv)
    if args.forever:
        tick_forever(Path(args.forever))
        return 0
    for name in args.only:
        path = Path(args.out) / f"{name}.kprec"
        if not args.expected:
            record(name, Path(args.out))
            print(f"{path}: {path.stat().st_size} bytes", file=sys.stderr)
        companion = companion_path(path)
        size = write_expected(expected_outputs(path), companion)
        print(f"{companion}: {size} bytes", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
