"""Table 2 and the 52 tests for two model files side by side, in one run.

    .venv/bin/python tools/compare_models.py BASELINE.npz [--model FILE] [--controllers kpio,kpio-exact]
                                             [--jobs 2]

How a change to a model file's designs is judged against the one it replaces: every controller
named runs scenarios/paper_table2.toml (200 s per task) and scenarios/paper_52.toml (120 s) with
the baseline and with the model file (default: the packaged one), in one process pool, and the
table prints success, NRMSE, SSE, RT and OS (means over the successful tests, as
docs/results.md), and the hold command's rms about its mean over the last 60 s of each Table-2
task (sway, heave). E.g. the designs of the last commit against the packaged file:
`git show HEAD~1:kpiod/data/default_model.npz > /tmp/old.npz`.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from kpiod import DT_S  # noqa: E402
from kpiod.config import PACKAGED_MODEL  # noqa: E402
from kpiod.model.modelfile import load_model  # noqa: E402
from kpiod.sim.closed_loop import run_task  # noqa: E402
from kpiod.sim.scenario import load_scenario  # noqa: E402

SCENARIOS = {"table2": "paper_table2.toml", "52": "paper_52.toml"}
HOLD_S = 60.0
_MODELS: dict = {}


def _run(job: tuple) -> tuple:
    label, path, kind, group, task = job
    if path not in _MODELS:
        _MODELS[path] = load_model(path, DT_S)
    scenario = load_scenario(REPO / "scenarios" / SCENARIOS[group]).with_controller(kind)
    result = run_task(scenario, task, _MODELS[path])
    m, k = result.metrics, result.trace.ticks
    hold = result.trace.applied[k - round(HOLD_S / DT_S):k]
    out = {"success": result.success, "hold": np.sqrt(np.mean((hold - hold.mean(0)) ** 2, axis=0))}
    if m is not None:
        out.update(nrmse=m.nrmse, sse=m.sse, rt=m.rise_time_s, os=m.overshoot_pct)
    return (label, kind, group), out


def _mean(rows: list[dict], key: str) -> float:
    values = [r[key] for r in rows if r["success"] and r.get(key) is not None]
    return float(np.mean(values)) if values else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("baseline", type=Path)
    parser.add_argument("--model", type=Path, default=PACKAGED_MODEL)
    parser.add_argument("--controllers", default="kpio,kpio-exact")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    models = (("baseline", str(args.baseline)), ("model", str(args.model)))
    jobs = [(label, path, kind, group, task)
            for label, path in models for kind in args.controllers.split(",")
            for group, n in (("table2", 4), ("52", 52)) for task in range(n)]
    rows: dict = {}
    t0 = time.perf_counter()
    with multiprocessing.Pool(args.jobs) as pool:
        for i, (key, out) in enumerate(pool.imap_unordered(_run, jobs, chunksize=1), start=1):
            rows.setdefault(key, []).append(out)
            if i % 20 == 0 or i == len(jobs):
                print(f"compare_models: {i}/{len(jobs)} tasks, {time.perf_counter() - t0:.0f} s",
                      file=sys.stderr, flush=True)
    print(f"baseline {args.baseline}, model {args.model}; {len(jobs)} tasks in "
          f"{(time.perf_counter() - t0) / 60:.1f} min")
    print("| controller | model file | scenario | success | NRMSE | SSE | RT (s) | OS (%) | "
          "hold sway / heave (N rms) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for kind in args.controllers.split(","):
        for group in ("table2", "52"):
            for label, _ in models:
                r = rows[(label, kind, group)]
                hold = np.mean([x["hold"] for x in r], axis=0)
                print(f"| {kind} | {label} | {group} | {sum(x['success'] for x in r)}/{len(r)} | "
                      f"{_mean(r, 'nrmse'):.4f} | {_mean(r, 'sse'):.5f} | {_mean(r, 'rt'):.2f} | "
                      f"{_mean(r, 'os'):.2f} | {hold[1]:.2f} / {hold[2]:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
