"""The `kpiod` command line: one subcommand per job, each in the module that owns the job.

Exit codes: 0 success, 1 a comparison failed (replay), 2 bad input (config, model, scenario,
arguments), other values for faults.
"""

from __future__ import annotations

import argparse
import importlib
import sys

import kpiod

# subcommand → (module, one-line help); each module defines `add_arguments(parser)` and `run(args)`
COMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("kpiod.commands.bench", "measure controller step time, allocation and fit time"),
    "run": ("kpiod.commands.run", "run the daemon (exit 0 clean stop, 2 bad config or model)"),
    "demo": ("kpiod.commands.demo",
             "fly the simulated vehicle with the daemon end to end and score it (docs/design.md §9)"),
    "ctl": ("kpiod.commands.ctl",
            "send one command to the running daemon (0 ok, 1 refused, 2 bad arguments, 3 no daemon)"),
    "check-config": ("kpiod.commands.check_config",
                     "every start-up check of `run`, opening nothing (0 valid, a summary; 2 run's error)"),
    "probe": ("kpiod.commands.probe",
              "decode what the DVL or the autopilot sends; check that ArduSub accepts our RC overrides"),
    "sim": ("kpiod.commands.sim",
            "closed-loop simulation of a scenario file, with docs/design.md §9 metrics"),
    "sitl": ("kpiod.commands.sitl",
             "run the simulated vehicle behind the real protocols (A50 TCP/serial, ArduSub MAVLink/UDP)"),
    "replay": ("kpiod.commands.replay",
               "replay a recording through a fresh core (0 identical, 1 differs, 2 bad file)"),
    "record-info": ("kpiod.commands.record_info", "what a recording holds: channels, rates, gaps, events"),
    "export": ("kpiod.commands.export", "a recording's summaries as CSV"),
    "plot": ("kpiod.commands.plot",
             "a recording as PNGs: track, tracking error, commands, state timeline (needs matplotlib)"),
    "measure-delay": ("kpiod.commands.measure_delay",
                      "the input delay from a recording, with a 95 % interval (0 ok, 1 at a bound "
                      "of the range, 2 bad file)"),
    "web": ("kpiod.commands.web",
            "a status page for the running daemon over its control socket (commands need a token)"),
    "fit": ("kpiod.commands.fit", "fit the Koopman model from teleop data, print Table 1, design gains"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kpiod", description=kpiod.__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"kpiod {kpiod.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        # argparse %-formats help strings (not descriptions): a literal % is written %%
        p = sub.add_parser(name, help=help_text.replace("%", "%%"), description=help_text)
        importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    module = importlib.import_module(COMMANDS[args.command][0])
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
