"""`kpiod sim`: run a scenario file's closed-loop tests on the simulated Heavy and score them;
the daemon's own core flies them, over in-memory byte links (`kpiod/sim/closed_loop.py`).

    kpiod sim --scenario FILE [--controller NAME] [--model FILE] [--json] [--plot DIR] [--seed S]
              [--estimate-delay] [--auto-delay]

Prints one line per task (or, with --json, one JSON object: scenario, controller, tasks with
their docs/design.md §9 metrics, prediction RMSE and failsafe, and a summary whose means are over the
successful tasks). `ok` is success on the true state; `est` (`success_on_estimate`) the same
test judged on the vehicle's own estimate, as a DVL-only pool test would measure it
(docs/simulator.md). Progress goes to stderr: every few seconds of wall time, and one line per
finished task. `--plot DIR` writes
per task the errors against time and the trajectory as PNG (matplotlib, imported only then).
`--estimate-delay` (or `[controller] estimate_delay = true`) runs the online delay estimator
alongside the controller, which does not use it (docs/delay.md): each task then reports the
final estimate τ̂, the time from the set-point step until it is within ±1 tick of the true
delay for good (`lock`), and after a step of the true delay the time to get back (`relock`).
`--auto-delay` (or `[controller] assumed_delay_s = "auto"`) makes the controller's delay
(kpio, kpo or kpio-exact) follow that estimate (`control/auto_delay.py`); the report then also
counts the controller's switches.

Exit codes: 0 when every task ran (whether or not it succeeded), 2 for a bad scenario file
(the message names the file and the key), a model file that cannot be used, or a controller
that cannot be built.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from kpiod import DT_S
from kpiod.config import PACKAGED_MODEL
from kpiod.control.controller import ControllerBuildError
from kpiod.model.modelfile import ModelFileError, load_model
from kpiod.sim.closed_loop import TaskResult, run_task, scenario_report
from kpiod.sim.scenario import CONTROLLER_KINDS, ScenarioError, load_scenario

MODEL_FREE = ("pid", "oracle")
PROGRESS_EVERY_S = 5.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", required=True, type=Path, help="scenario TOML file")
    parser.add_argument("--controller", choices=CONTROLLER_KINDS,
                        help="override the scenario's [controller] kind")
    parser.add_argument("--model", type=Path, default=None,
                        help=f"model file (default: the packaged {PACKAGED_MODEL.name})")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write PNG plots into DIR")
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument("--estimate-delay", action="store_true",
                        help="run the online delay estimator alongside and report it")
    parser.add_argument("--auto-delay", action="store_true",
                        help="the controller's delay follows the online estimate "
                             "(assumed_delay_s = \"auto\"; kpio, kpo, kpio-exact)")


class _Progress:
    """Prints `task: 40 % (80 s simulated, 12.3× real time)` to stderr at most every 5 s."""

    def __init__(self) -> None:
        self._last = time.monotonic()

    def __call__(self, task: str, fraction: float, sim_s: float, wall_s: float) -> None:
        now = time.monotonic()
        if now - self._last >= PROGRESS_EVERY_S:
            self._last = now
            print(f"{task}: {100 * min(fraction, 1.0):.0f} % ({sim_s:.0f} s simulated, "
                  f"{sim_s / max(wall_s, 1e-9):.1f}× real time)", file=sys.stderr, flush=True)


def _task_done(result: TaskResult, n: int, total: int) -> None:
    """One line on stderr per finished task: its verdict and how long it took."""
    verdict = "reached" if result.success else (result.failsafe or "not reached")
    print(f"task {result.task.name} ({n}/{total}): {verdict}, {result.sim_s:.0f} s simulated in "
          f"{result.wall_s:.1f} s ({result.sim_s / max(result.wall_s, 1e-9):.1f}× real time)",
          file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        if args.controller:
            scenario = scenario.with_controller(args.controller)
        if args.seed is not None:
            if args.seed < 0:
                raise ScenarioError(f"{args.scenario}: --seed: {args.seed} is below 0")
            scenario = replace(scenario, seed=args.seed)
        if args.estimate_delay:
            scenario = scenario.with_delay_estimation()
        if args.auto_delay:
            scenario = scenario.with_auto_delay()
        model_file = None
        if (scenario.controller.kind not in MODEL_FREE or scenario.controller.estimate_delay
                or scenario.delay_auto):
            model_file = load_model(args.model or PACKAGED_MODEL, DT_S)
        progress = _Progress()
        results = []
        for i in range(len(scenario.tasks)):
            results.append(run_task(scenario, i, model_file, progress))
            _task_done(results[-1], i + 1, len(scenario.tasks))
    except (ScenarioError, ModelFileError, ControllerBuildError, OSError) as exc:
        print(f"kpiod sim: {exc}", file=sys.stderr)
        return 2
    report = scenario_report(scenario, results)
    if args.json:
        print(json.dumps(report))
    else:
        _print_table(report)
    if args.plot:
        args.plot.mkdir(parents=True, exist_ok=True)
        for result in results:
            plot_task(result, args.plot / f"{scenario.name}-{scenario.controller.kind}-"
                                          f"{result.task.name}")
    return 0


def _fmt(value, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def _print_table(report: dict) -> None:
    print(f"scenario {report['scenario']}, controller {report['controller']}")
    print(f"{'task':<12} {'ok':<3} {'est':<3} {'NRMSE':>7} {'SSE':>8} {'RT s':>6} {'OS %':>6}  failsafe")
    for t in report["tasks"]:
        ok, on_estimate = t["success"], t.get("success_on_estimate")
        print(f"{t['name']:<12} {'yes' if ok else 'no':<3}"
              f" {'—' if on_estimate is None else ('yes' if on_estimate else 'no'):<3}"
              f" {_fmt(t['nrmse'] if ok else None, '7.4f')}"
              f" {_fmt(t['sse'] if ok else None, '8.5f')}"
              f" {_fmt(t['rise_time_s'] if ok else None, '6.2f')}"
              f" {_fmt(t['overshoot_pct'] if ok else None, '6.2f')}"
              f"  {t['failsafe'] or ('diverged' if t['diverged'] else '')}")
    delays = [(t["name"], t["delay_estimate"]) for t in report["tasks"] if "delay_estimate" in t]
    for name, d in delays:
        final = "—" if d["final_ticks"] is None else f"{d['final_ticks'] * DT_S:.2f} s"
        relock = "" if d["step_at_s"] is None else (
            f", after the step to {d['step_true_ticks'] * DT_S:.2f} s at {d['step_at_s']:g} s: "
            f"relock {_fmt(d['relock_s'], '.1f')} s")
        print(f"{name:<12} delay {d['true_ticks'] * DT_S:.2f} s, τ̂ {final}"
              f"{' (confident)' if d['confident'] else ''}, lock {_fmt(d['lock_s'], '.1f')} s after "
              f"the step{relock}, {d['switches']} decisions"
              + (f", {d['controller_switches']} switches of the controller's delay"
                 if "controller_switches" in d else ""))
    s = report["summary"]
    print(f"success {100 * s['success_rate']:.0f} %, means over successful tasks: NRMSE "
          f"{_fmt(s['nrmse_mean'], '.4f')}, SSE {_fmt(s['sse_mean'], '.5f')}, RT "
          f"{_fmt(s['rise_time_s_mean'], '.2f')} s, OS {_fmt(s['overshoot_pct_mean'], '.2f')} %; "
          f"sim speed {_fmt(s['sim_speed'], '.1f')}× real time")


def plot_task(result: TaskResult, stem: Path) -> list[Path]:
    """`<stem>-errors.png` (pose errors against time, as the paper's Figs 3–11) and
    `<stem>-trajectory.png` (x–y track and depth); returns the paths written."""
    from kpiod.analysis.metrics import pose_error
    from kpiod.sim.plots import pyplot, save_error_plot

    plt = pyplot()
    tr, w = result.trace, result.window
    t = tr.t[w] - (result.step_tick or 0) * DT_S
    e = pose_error(tr.ref[w], tr.truth[w, :4])
    title = f"{result.task.name} — {result.controller}" + ("" if result.success else " (failed)")
    paths = [save_error_plot(stem.with_name(stem.name + "-errors.png"), t, e, title,
                             "time since the step (s)")]

    fig, (ax_xy, ax_z) = plt.subplots(1, 2, figsize=(9, 4))
    ax_xy.plot(tr.truth[w, 1], tr.truth[w, 0], label="true")
    ax_xy.plot(tr.ref[w, 1], tr.ref[w, 0], "--", label="reference")
    task = result.task
    marks = [task.goal] if task.goal is not None else list(task.waypoints)
    ax_xy.plot([m[1] for m in marks], [m[0] for m in marks], "o", color="tab:orange",
               label="goal" if task.goal is not None else "checkpoints")
    ax_xy.set_xlabel("y east (m)")
    ax_xy.set_ylabel("x north (m)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(loc="best")
    ax_z.plot(t, tr.truth[w, 2], label="true")
    ax_z.plot(t, tr.ref[w, 2], "--", label="reference")
    ax_z.invert_yaxis()
    ax_z.set_xlabel("time since the step (s)")
    ax_z.set_ylabel("depth z (m)")
    ax_z.legend(loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    paths.append(stem.with_name(stem.name + "-trajectory.png"))
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths
