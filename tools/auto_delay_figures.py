"""The figures of docs/delay.md, "controller.assumed_delay_s = "auto"": kpio and kpio-exact
following the online estimate on the simulator, against the oracle and kpio / kpio-exact told the
true delay.

    .venv/bin/python tools/auto_delay_figures.py [--jobs 2] [--only table2|step|paper52]
                                                 [--delays 1,4] [--modes kpio-auto,kpio,oracle]
                                                 [--rows FILE.jsonl]

Modes (the controller and its delay): `kpio-auto` kpio with "auto", `auto` kpio-exact with "auto"
(search 0.2–5 s, starting at 2 s), `kpio` and `exact` (kpio-exact) at the true τ, `oracle`.

- `table2`: the four Table-2 tasks of scenarios/paper_table2.toml (200 s, seed 1 + task) at a
  true delay τ ∈ {0.4, 1, 2, 3, 4} s: success, NRMSE / the oracle's, the lock (s from the
  set-point step until τ̂ is within ±1 tick of τ for good), the controller's switches, the hold
  command's rms about its mean per axis (the last 60 s, and no earlier than half-way from the
  set-point step to the end: tools/robustness.py's), the largest |command|;
- `step`: τ 2 → 3 s at 8 s (moving) or 40 s (holding) of a 120 s Table-2 run, each "auto" mode:
  the relock, failsafes, the largest |command| against the limits;
- `paper52`: the 52 tests of scenarios/paper_52.toml (120 s) at τ ∈ {1, 2, 3, 4} s: successes,
  the largest NRMSE / the oracle's, and each failure's mechanism, read off the true error over
  the last 5 s: oscillation (an axis's peak to peak > 0.1 m or rad), drift (the vehicle's own
  estimate within 0.05 of the goal where the truth is not: dead-reckoning), bias (a steady
  offset the estimate sees too).

`--delays` restricts the true delays of `table2` and `paper52`, `--modes` the modes; `--rows`
keeps every finished run as a JSON line and, run again, skips the runs already there (every
run of every mode is ≈ 1,100 runs: hours). Prints markdown tables (stdout); progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TABLE2_DELAYS = (0.4, 1.0, 2.0, 3.0, 4.0)
PAPER52_DELAYS = (1.0, 2.0, 3.0, 4.0)
MODES = ("kpio-auto", "auto", "kpio", "exact", "oracle")
KINDS = {"kpio-auto": ("kpio", True), "auto": ("kpio-exact", True), "kpio": ("kpio", False),
         "exact": ("kpio-exact", False), "oracle": ("oracle", False)}
"""Each mode's controller and whether its delay is "auto"."""
AUTO_MODES = ("kpio-auto", "auto")
HOLD_S = 60.0  # tools/robustness.py's hold window
LIMITS = (129.0, 129.0, 160.0, 34.5)  # [safety] force_max_n, yaw_moment_max_nm (defaults)


def scenario(file: str, mode: str, tau: float, duration_s: float | None = None, **plant):
    from kpiod.sim.scenario import load_scenario

    base = load_scenario(REPO / "scenarios" / file)
    kind, auto = KINDS[mode]
    controller = replace(base.controller, kind=kind, assumed_delay_s="auto" if auto else tau)
    tasks = base.tasks if duration_s is None else tuple(replace(t, duration_s=duration_s)
                                                        for t in base.tasks)
    return replace(base, plant=replace(base.plant, delay_s=tau, **plant), controller=controller,
                   tasks=tasks)


def mechanism(result) -> str | None:
    """Why a finished test failed (module docstring), None when it succeeded."""
    if result.success:
        return None
    if result.failsafe or result.diverged or result.metrics is None:
        return result.failsafe or ("diverged" if result.diverged else "aborted")
    tr, n = result.trace, result.trace.ticks
    window = slice(n - 125, n)
    goal = np.asarray(result.task.goal)
    truth = tr.truth[window, :4] - goal
    estimate = tr.measured[window, :4] - goal
    worst = int(np.argmax(np.abs(truth).max(axis=0)))
    axis = "xyzψ"[worst]
    if np.ptp(truth[:, worst]) > 0.1:
        return f"oscillation ({axis}, {np.ptp(truth[:, worst]):.2f} peak to peak)"
    if abs(estimate[:, worst].mean()) < 0.05:
        return f"drift ({axis}: truth {truth[:, worst].mean():+.3f}, estimate " \
               f"{estimate[:, worst].mean():+.3f})"
    return f"bias ({axis} {truth[:, worst].mean():+.3f})"


def _run(job):
    from kpiod import DT_S
    from kpiod.config import PACKAGED_MODEL
    from kpiod.model.modelfile import load_model
    from kpiod.sim.closed_loop import run_task

    table, file, mode, tau, duration, plant, index = job
    s = scenario(file, mode, tau, duration, **plant)
    needs_model = mode != "oracle"
    r = run_task(s, index, load_model(PACKAGED_MODEL, DT_S) if needs_model else None)
    print(f"{table} {mode} τ={tau} {s.tasks[index].name} done", file=sys.stderr, flush=True)
    tr, k = r.trace, r.trace.ticks
    hold = slice(max(k - round(HOLD_S / DT_S), r.step_tick + (k - r.step_tick) // 2), k)
    u = tr.applied[hold]
    return {"job": list(job), "table": table, "mode": mode, "tau": tau, "plant": plant,
            "task": s.tasks[index].name,
            "success": r.success, "nrmse": None if r.metrics is None else r.metrics.nrmse,
            "why": mechanism(r), "delay": r.delay, "max_command": r.max_abs_command,
            "max_request": tuple(float(v) for v in np.abs(r.trace.requested[:r.trace.ticks])
                                 .max(axis=0)),
            "hold_rms": np.sqrt(np.mean((u - u.mean(0)) ** 2, axis=0)).tolist(),
            "failsafe": r.failsafe, "diverged": r.diverged}


def jobs(only: str | None, delays=None, modes=MODES):
    out = []
    if only in (None, "table2"):
        for tau in [t for t in TABLE2_DELAYS if delays is None or t in delays]:
            for mode in modes:
                out += [("table2", "paper_table2.toml", mode, tau, None, {}, i) for i in range(4)]
    if only in (None, "step"):
        for mode in [m for m in modes if m in AUTO_MODES]:
            for at in (8.0, 40.0):
                out += [("step", "paper_table2.toml", mode, 2.0, 120.0,
                         {"delay_step_at_s": at, "delay_step_to_s": 3.0}, i) for i in range(4)]
    if only in (None, "paper52"):
        for tau in [t for t in PAPER52_DELAYS if delays is None or t in delays]:
            for mode in modes:
                out += [("paper52", "paper_52.toml", mode, tau, None, {}, i) for i in range(52)]
    return out


def _key(job) -> str:
    return json.dumps(list(job), sort_keys=True)


def _f(v, spec=".2f"):
    return "—" if v is None else format(v, spec)


def _lock(row) -> str:
    return "—" if not row["delay"] else _f(row["delay"]["lock_s"], ".1f")


def print_table2(rows) -> None:
    by = {(r["mode"], r["tau"], r["task"]): r for r in rows if r["table"] == "table2"}
    if not by:
        return
    print("| τ (s) | controller | ok | NRMSE / oracle T1, T2, T3, T4 | lock (s) | switches | "
          "hold rms sway, heave (N), mean over T1–T4 | max \\|u\\| (N) | failures (mechanism) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for tau in sorted({t for (_, t, _) in by}):
        for mode in [m for m in MODES if m != "oracle" and any(k[:2] == (m, tau) for k in by)]:
            tasks = sorted(t for (m, t_, t) in by if m == mode and t_ == tau)
            runs = [by[mode, tau, t] for t in tasks]
            ratios = [_f(r["nrmse"] / by["oracle", tau, t]["nrmse"]
                         if r["nrmse"] and ("oracle", tau, t) in by else None, ".3f")
                      for r, t in zip(runs, tasks, strict=True)]
            switches = [str(r["delay"]["controller_switches"]) if r["delay"] else "—" for r in runs]
            hold = np.mean([r["hold_rms"] for r in runs], axis=0)
            peak = np.max([r["max_command"] for r in runs], axis=0)
            why = "; ".join(f"{r['task']}: {r['why']}" for r in runs if r["why"])
            print(f"| {tau:g} | {mode} | {sum(r['success'] for r in runs)}/{len(runs)} | "
                  f"{', '.join(ratios)} | {' / '.join(_lock(r) for r in runs)} | "
                  f"{', '.join(switches)} | {hold[1]:.2f}, {hold[2]:.2f} | "
                  f"{', '.join(f'{v:.0f}' for v in peak)} | {why or '—'} |")
    print()


def print_step(rows) -> None:
    steps = [r for r in rows if r["table"] == "step"]
    if not steps:
        return
    print("| controller | step at (s) | ok T1–T4 | lock before (s) | relock (s) | τ̂ at the end "
          "(ticks) | switches | failsafe | max \\|u_req\\| X, Y, Z, N (limits 129, 129, 160, 34.5) | "
          "failures |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for mode in [m for m in AUTO_MODES if any(r["mode"] == m for r in steps)]:
        for at in (8.0, 40.0):
            group = sorted((r for r in steps if r["plant"]["delay_step_at_s"] == at
                            and r["mode"] == mode), key=lambda r: r["task"])
            if not group:
                continue
            peak = np.max([r["max_request"] for r in group], axis=0)
            print(f"| {mode} | {at:g} | {sum(r['success'] for r in group)}/{len(group)} | "
                  f"{' / '.join(_f(r['delay']['lock_s'], '.1f') for r in group)} | "
                  f"{' / '.join(_f(r['delay']['relock_s'], '.1f') for r in group)} | "
                  f"{', '.join(str(r['delay']['final_ticks']) for r in group)} | "
                  f"{', '.join(str(r['delay']['controller_switches']) for r in group)} | "
                  f"{', '.join(r['failsafe'] or 'none' for r in group)} | "
                  f"{', '.join(f'{v:.0f}' for v in peak)} | "
                  f"{'; '.join(r['task'] + ': ' + r['why'] for r in group if r['why']) or '—'} |")
    print()


def print_paper52(rows) -> None:
    by = {(r["mode"], r["tau"], r["task"]): r for r in rows if r["table"] == "paper52"}
    if not by:
        return
    print("| τ (s) | controller | ok | NRMSE / oracle: max (test) | over 1.10 | lock (s): max | "
          "failures (mechanism) |")
    print("|---|---|---|---|---|---|---|")
    for tau in sorted({t for (_, t, _) in by}):
        for mode in [m for m in MODES if any(k[:2] == (m, tau) for k in by)]:
            tasks = [t for (m, t_, t) in by if m == mode and t_ == tau]
            runs = [by[mode, tau, t] for t in tasks]
            ratios = [(r["nrmse"] / by["oracle", tau, t]["nrmse"], t)
                      for r, t in zip(runs, tasks, strict=True)
                      if r["nrmse"] and ("oracle", tau, t) in by and by["oracle", tau, t]["nrmse"]]
            worst = max(ratios) if ratios and mode != "oracle" else (None, "")
            over = [t for v, t in ratios if v > 1.10] if mode != "oracle" else []
            locks = [r["delay"]["lock_s"] for r in runs] if mode in AUTO_MODES else []
            lock = ("—" if not locks else _f(max(locks), ".1f") if None not in locks
                    else f"never in {locks.count(None)}")
            why = "; ".join(f"{r['task']}: {r['why']}" for r in runs if r["why"])
            print(f"| {tau:g} | {mode} | {sum(r['success'] for r in runs)}/{len(runs)} | "
                  f"{_f(worst[0], '.3f')}{f' ({worst[1]})' if worst[1] else ''} | "
                  f"{', '.join(over) or 'none'} | {lock} | "
                  f"{why or '—'} |")
    print()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--only", choices=("table2", "step", "paper52"))
    parser.add_argument("--delays", type=lambda t: [float(v) for v in t.split(",")])
    parser.add_argument("--modes", type=lambda t: t.split(","), default=list(MODES))
    parser.add_argument("--rows", type=Path, help="JSON lines of the finished runs (kept, reused)")
    args = parser.parse_args(argv)
    done = {}
    if args.rows is not None and args.rows.exists():
        for line in args.rows.read_text().splitlines():
            row = json.loads(line)
            done[_key(row["job"])] = row
    unknown = set(args.modes) - set(MODES)
    if unknown:
        parser.error(f"unknown modes {sorted(unknown)}; choose from {', '.join(MODES)}")
    planned = jobs(args.only, args.delays, args.modes)
    todo = [j for j in planned if _key(j) not in done]
    rows = [done[_key(j)] for j in planned if _key(j) in done]
    with ProcessPoolExecutor(args.jobs) as pool:
        for row in pool.map(_run, todo, chunksize=1):
            rows.append(row)
            if args.rows is not None:
                with args.rows.open("a") as f:
                    f.write(json.dumps(row) + "\n")
    print_table2(rows)
    print_step(rows)
    print_paper52(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
