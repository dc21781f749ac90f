"""Regenerate docs/robustness.md and docs/robustness/*.png: the robustness matrix (`make robustness`).

    .venv/bin/python tools/robustness.py [--size full|reduced] [--jobs 2] [--model FILE]
                                         [--tasks T1,T2,T3,T4] [--duration-s 120]

Every controller (kpio, kpio-exact, kpo, kpio-exact and kpio with the "auto" delay, the oracle) on the
four Table-2 tasks of scenarios/robustness.toml (120 s each), one thing varied at a time from the
nominal plant (true delay 2 s, still water, nominal mass, 16 V):

- the delay the controller assumes, ±30 % of the true 2 s in 5 % steps (the oracle assumes none;
  "auto" starts its estimate there, `delay_initial_s`);
- the true delay, known exactly: τ = 0.4, 1, 2, 3, 4 s ("auto" starts at 2 s and finds it);
- a water current of 0.1–0.3 m/s from each of four directions (world +x, −x, +y, −y);
- the mass (and inertia) scale 0.8–1.3; the battery 13–16.8 V;
- the delay stepping 2 → 3 s at 40 s (scenarios/robustness_delay_step.toml) and jittering
  ±0.2 s per command with 5 % loss (scenarios/robustness_jitter.toml);
- and, outside the matrix's totals, the 52 tests of scenarios/paper_52.toml with kpio assuming
  0.7–1.3 × the true 2 s and with kpio's "auto" starting there, beside the oracle (issue 12:
  ≥ 51/52, each within 1.10 × the oracle).

Per cell: the tasks solved (success on the true state, `kpiod/sim/metrics.py`), NRMSE over the
oracle's on the same task and plant (mean over the solved tasks), the steady error (the largest
|mean error| over the last 5 s of x, y, z, on the true state and on the vehicle's estimate) and
the hold command's rms about its mean over the last 60 s, per axis. `--size reduced` runs every
other delay and fewer current, mass and battery points (docs/robustness.md says what ran and the
full run's estimated time). Jobs (one per task) run in a process pool with a progress line per
task; nothing here tunes the plant or the metrics. One command makes every figure.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import multiprocessing
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from kpiod import DT_S  # noqa: E402
from kpiod.config import PACKAGED_MODEL  # noqa: E402
from kpiod.model.modelfile import load_model  # noqa: E402
from kpiod.sim.closed_loop import run_task  # noqa: E402
from kpiod.sim.scenario import load_scenario  # noqa: E402

DOCS = REPO / "docs"
FIGS = DOCS / "robustness"
SCENARIOS = REPO / "scenarios"
BASE = "robustness.toml"
HOLD_S = 60.0
STEADY_S = 5.0
NOMINAL_DELAY_S = 2.0


@dataclass(frozen=True)
class Column:
    """A controller of the matrix: its kind and what its scenario's [controller] gets on top."""

    label: str
    kind: str
    controller: tuple = ()  # (ControllerSpec field, value) pairs

    @property
    def auto(self) -> bool:
        """The delay follows the online estimate (`assumed_delay_s = "auto"`, docs/delay.md)."""
        return dict(self.controller).get("assumed_delay_s") == "auto"

    def controller_overrides(self, controller: tuple, plant: tuple) -> tuple:
        """A row's [controller] overrides as this column takes them: none for the oracle (it
        assumes no delay); for "auto", "auto" stays and a wrong assumed delay (the plant's
        delay unchanged) is where the estimate starts (`delay_initial_s`)."""
        if self.kind == "oracle":
            return ()
        if self.auto:
            if any(k == "delay_s" for k, _ in plant):
                return ()  # the true delay changed: auto starts at its default and finds it
            return tuple(("delay_initial_s", v) for k, v in controller if k == "assumed_delay_s")
        return controller


COLUMNS = (Column("kpio", "kpio"), Column("kpio-exact", "kpio-exact"), Column("kpo", "kpo"),
           Column("kpio-exact, auto", "kpio-exact", (("assumed_delay_s", "auto"),)),
           Column("kpio, auto", "kpio", (("assumed_delay_s", "auto"),)),
           Column("oracle", "oracle"))


@dataclass(frozen=True)
class Group:
    """One row group: a parameter swept from the nominal plant."""

    key: str
    title: str
    unit: str
    values: tuple
    reduced: tuple
    scenario: str = BASE
    tasks: tuple | None = None
    """Task indices of its own scenario (None: the matrix's Table-2 tasks, `--tasks`)."""
    columns: tuple | None = None
    """Column labels it runs (None: every column)."""

    @property
    def in_matrix(self) -> bool:
        """Counted in the whole matrix's totals (the Table-2 tasks; not the 52 tests)."""
        return self.tasks is None

    def overrides(self, value) -> dict:
        """Plant and controller overrides for one value: {"plant": {...}, "controller": {...}}."""
        if self.key.startswith("assumed_delay"):
            return {"controller": {"assumed_delay_s": round(value * NOMINAL_DELAY_S, 4)}}
        if self.key == "delay":
            return {"plant": {"delay_s": value}, "controller": {"assumed_delay_s": value}}
        if self.key.startswith("current"):
            axis, sign = {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1)}[self.key[7:]]
            current = [0.0, 0.0, 0.0]
            current[axis] = sign * value
            return {"plant": {"current_mps": tuple(current)}}
        if self.key == "mass":
            return {"plant": {"mass_scale": value}}
        if self.key == "battery":
            return {"plant": {"battery_v": value}}
        return {}  # delay step, jitter: the scenario file says it


GROUPS = (
    Group("assumed_delay", "Assumed delay (true 2 s)", "× true",
          tuple(round(0.70 + 0.05 * i, 2) for i in range(13)),
          (0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3)),
    Group("delay", "True delay, known exactly", "s", (0.4, 1.0, 2.0, 3.0, 4.0),
          (0.4, 1.0, 2.0, 3.0, 4.0)),
    *(Group(f"current{d}", f"Water current from {d}", "m/s", (0.0, 0.1, 0.2, 0.3), (0.0, 0.3))
      for d in ("+x", "-x", "+y", "-y")),
    Group("mass", "Mass and inertia scale", "×", (0.8, 0.9, 1.0, 1.1, 1.2, 1.3), (0.8, 1.0, 1.3)),
    Group("battery", "Battery", "V", (13.0, 14.0, 15.0, 16.0, 16.8), (13.0, 16.0, 16.8)),
    Group("delay_step", "Delay step 2 → 3 s at 40 s (controllers assume 2 s)", "", ("step",),
          ("step",), "robustness_delay_step.toml"),
    Group("jitter", "Delay jitter ±0.2 s, 5 % loss (controllers assume 2 s)", "", ("jitter",),
          ("jitter",), "robustness_jitter.toml"),
    Group("assumed_delay_52", "The 52 tests, assumed delay (true 2 s)", "× true",
          (0.7, 0.85, 1.0, 1.15, 1.3), (0.7, 1.3), "paper_52.toml", tuple(range(52)),
          ("kpio", "kpio, auto", "oracle")),
)


@dataclass(frozen=True)
class Job:
    scenario: str
    column: Column
    task: int
    plant: tuple = ()
    controller: tuple = ()
    duration_s: float | None = None
    keep_hold: bool = False

    @property
    def key(self) -> tuple:
        # the oracle assumes no delay: every assumed delay shares its run
        controller = self.column.controller_overrides(self.controller, self.plant)
        return (self.scenario, self.column.label, self.task, self.plant, controller, self.duration_s)


_MODEL = None


def _init(model_path: str) -> None:
    global _MODEL
    _MODEL = load_model(model_path, DT_S)


@functools.cache
def _scenario_file(name: str):
    return load_scenario(SCENARIOS / name)


def _scenario(job: Job):
    s = _scenario_file(job.scenario).with_controller(job.column.kind)
    plant, controller = dict(job.plant), dict(job.column.controller)
    controller.update(job.column.controller_overrides(job.controller, job.plant))
    s = replace(s, plant=replace(s.plant, **plant), controller=replace(s.controller, **controller))
    if job.duration_s is not None:
        s = replace(s, tasks=tuple(replace(t, duration_s=job.duration_s) for t in s.tasks))
    return s


def run_job(job: Job) -> tuple[Job, dict]:
    scenario = _scenario(job)
    model = None if job.column.kind == "oracle" else _MODEL
    result = run_task(scenario, job.task, model)
    trace, k = result.trace, result.trace.ticks
    m = result.metrics
    out = {"task": result.task.name, "success": result.success, "failsafe": result.failsafe,
           "diverged": result.diverged, "wall_s": result.wall_s, "nrmse": None, "sse": None,
           "steady_true_m": None, "steady_estimate_m": None, "hold_rms": None}
    if m is not None:
        goal = np.asarray(result.task.goal[:3])
        last = slice(k - round(STEADY_S / DT_S), k)
        hold = slice(max(k - round(HOLD_S / DT_S), result.step_tick + (k - result.step_tick) // 2), k)
        u = trace.applied[hold]
        out.update(nrmse=m.nrmse, sse=m.sse,
                   steady_true_m=float(np.max(np.abs(trace.truth[last, :3].mean(0) - goal))),
                   steady_estimate_m=float(np.max(np.abs(trace.measured[last, :3].mean(0) - goal))),
                   hold_rms=np.sqrt(np.mean((u - u.mean(0)) ** 2, axis=0)).tolist())
        if job.keep_hold:
            out["hold_command"] = u.tolist()
    return job, out


def plan(size: str, tasks: tuple[int, ...], duration_s: float | None, columns,
         groups=GROUPS) -> list[tuple]:
    """(group, value, job) for every cell of the matrix, the nominal hold's spectra kept."""
    cells = []
    for group in groups:
        base = _scenario_file(group.scenario)
        for value in (group.values if size == "full" else group.reduced):
            o = group.overrides(value)
            # what the scenario already has is no override: the nominal plant runs once
            plant = tuple(sorted((k, v) for k, v in o.get("plant", {}).items()
                                 if getattr(base.plant, k) != v))
            controller = tuple(sorted((k, v) for k, v in o.get("controller", {}).items()
                                      if getattr(base.controller, k) != v))
            for column in columns:
                if group.columns is not None and column.label not in group.columns:
                    continue
                for task in (tasks if group.tasks is None else group.tasks):
                    keep = group.key == "delay" and value == NOMINAL_DELAY_S and task == tasks[0]
                    cells.append((group, value, Job(group.scenario, column, task, plant, controller,
                                                    duration_s, keep)))
    return cells


def run_all(model_path: Path, n_jobs: int, cells,
            cache: Path | None = None) -> tuple[dict, float, float, int]:
    """Run every distinct job once; with `cache` (JSON lines), reuse the jobs already there and
    append each one finished (an interrupted matrix resumes where it stopped)."""
    unique = {}
    for _, _, job in cells:
        unique.setdefault(job.key, job)
        if job.keep_hold:
            unique[job.key] = job
    done, t0, task_wall = {}, time.perf_counter(), 0.0
    if cache is not None and cache.exists():
        for line in cache.read_text(encoding="utf-8").splitlines():
            entry = json.loads(line)
            done.update((job.key, entry["out"]) for job in unique.values()
                        if repr(job.key) == entry["key"])
    todo = [job for job in unique.values() if job.key not in done]
    if len(todo) < len(unique):
        print(f"robustness: {len(unique) - len(todo)} of {len(unique)} tasks from {cache}",
              file=sys.stderr, flush=True)
    with multiprocessing.Pool(n_jobs, initializer=_init, initargs=(str(model_path),)) as pool:
        for n, (job, out) in enumerate(pool.imap_unordered(run_job, todo, chunksize=1), start=1):
            done[job.key] = out
            task_wall += out["wall_s"]
            if cache is not None:
                with cache.open("a", encoding="utf-8") as f:
                    f.write(json.dumps({"key": repr(job.key), "out": out}) + "\n")
            elapsed = time.perf_counter() - t0
            eta = elapsed / n * (len(todo) - n)
            what = ", ".join(f"{k} {v}" for k, v in (*job.plant, *job.controller)) or "nominal"
            print(f"robustness: {n}/{len(todo)} {job.scenario.removesuffix('.toml')} {what} "
                  f"{job.column.label} {out['task']}: {'ok' if out['success'] else 'failed'} "
                  f"({out['wall_s']:.1f} s; {elapsed / 60:.1f} min, ~{eta / 60:.0f} min left)",
                  file=sys.stderr, flush=True)
    return done, time.perf_counter() - t0, task_wall, len(todo)


# --- the tables ------------------------------------------------------------------------------


@dataclass
class Cell:
    solved: int = 0
    tasks: int = 0
    ratios: list = field(default_factory=list)
    steady_true: list = field(default_factory=list)
    steady_estimate: list = field(default_factory=list)
    hold: list = field(default_factory=list)

    def ratio(self) -> float | None:
        return float(np.mean(self.ratios)) if self.ratios else None

    def ratio_max(self) -> float | None:
        return float(np.max(self.ratios)) if self.ratios else None

    def worst(self, values) -> float | None:
        return max(values) if values else None

    def hold_mean(self) -> np.ndarray | None:
        return np.mean(self.hold, axis=0) if self.hold else None


def cells_of(cells, done, columns) -> dict:
    """{(group key, value): {column label: Cell}}: NRMSE over the oracle's on the same task."""
    oracle = {}
    for group, value, job in cells:
        if job.column.kind == "oracle":
            oracle[(group.key, value, job.task)] = done[job.key]
    table = defaultdict(lambda: {c.label: Cell() for c in columns})
    for group, value, job in cells:
        out, cell = done[job.key], table[(group.key, value)][job.column.label]
        cell.tasks += 1
        cell.solved += bool(out["success"])
        ref = oracle.get((group.key, value, job.task))
        if out["success"] and ref is not None and ref["success"] and ref["nrmse"]:
            cell.ratios.append(out["nrmse"] / ref["nrmse"])
        if out["steady_true_m"] is not None:
            cell.steady_true.append(out["steady_true_m"])
            cell.steady_estimate.append(out["steady_estimate_m"])
            cell.hold.append(out["hold_rms"])
    return table


def _f(value, spec: str) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def _value_label(group: Group, value) -> str:
    if group.key.startswith("assumed_delay"):
        return f"{value:.2f} ({value * NOMINAL_DELAY_S:.2f} s)"
    return f"{value:g} {group.unit}".strip() if not isinstance(value, str) else value


def group_table(group: Group, values, table, columns) -> list[str]:
    columns = [c for c in columns if group.columns is None or c.label in group.columns]
    head = "| " + group.unit + " | " if group.unit else "|  | "
    lines = [head + " | ".join(c.label for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for value in values:
        row = [_value_label(group, value)]
        for c in columns:
            cell = table[(group.key, value)][c.label]
            hold = cell.hold_mean()
            row.append(f"{cell.solved}/{cell.tasks}, {_f(cell.ratio(), '.3f')} "
                       f"(≤ {_f(cell.ratio_max(), '.3f')}), "
                       f"{_f(cell.worst(cell.steady_true), '.3f')} / "
                       f"{_f(cell.worst(cell.steady_estimate), '.3f')} m, "
                       f"{_f(None if hold is None else hold[1], '.2f')} / "
                       f"{_f(None if hold is None else hold[2], '.2f')} N")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def overall(cells, table, columns, groups_values) -> tuple[list[str], list]:
    """Totals over the whole matrix per controller, and the ranking (most tasks solved, then
    the mean NRMSE over the oracle's)."""
    rows = []
    for c in columns:
        solved = tasks = 0
        ratios, steady_true, steady_est, hold = [], [], [], []
        for group, values in groups_values:
            for value in values:
                cell = table[(group.key, value)][c.label]
                solved += cell.solved
                tasks += cell.tasks
                ratios += cell.ratios
                steady_true += cell.steady_true
                steady_est += cell.steady_estimate
                hold += cell.hold
        h = np.median(hold, axis=0) if hold else None
        rows.append((c.label, solved, tasks, float(np.mean(ratios)) if ratios else None,
                     float(np.median(steady_true)) if steady_true else None,
                     float(np.median(steady_est)) if steady_est else None, h))
    lines = ["| controller | tasks solved | NRMSE / oracle (mean) | steady error, median (true / "
             "estimate, m) | hold command rms, median (surge, sway, heave, yaw; N, N·m) |",
             "|---|---|---|---|---|"]
    for label, solved, tasks, ratio, st, se, h in rows:
        lines.append(f"| {label} | {solved}/{tasks} | {_f(ratio, '.3f')} | {_f(st, '.3f')} / "
                     f"{_f(se, '.3f')} | " + ("—" if h is None else ", ".join(f"{v:.2f}" for v in h))
                     + " |")
    ranked = sorted((r for r in rows if r[0] != "oracle"),
                    key=lambda r: (-r[1], r[3] if r[3] is not None else math.inf))
    return lines, ranked


def ranking(ranked: list) -> str:
    """'**a** and **b** (182/188 each), then c (151/188), …': the first tie in bold."""
    groups: list[list] = []
    for row in ranked:
        if groups and groups[-1][0][1] == row[1]:
            groups[-1].append(row)
        else:
            groups.append([row])

    def text(group: list, bold: bool) -> str:
        names = [f"**{r[0]}**" if bold else r[0] for r in group]
        each = " each" if len(group) > 1 else ""
        return f"{' and '.join(names)} ({group[0][1]}/{group[0][2]}{each})"

    return ", then ".join(text(g, i == 0) for i, g in enumerate(groups))


# --- the figures -----------------------------------------------------------------------------


def figures(table, groups_values, columns, spectra) -> list[str]:
    from kpiod.sim.plots import pyplot

    plt = pyplot()
    FIGS.mkdir(parents=True, exist_ok=True)
    written = []
    for group, values in groups_values:
        if len(values) < 2:
            continue
        x = list(values)
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
        for c in columns:
            cells = [table[(group.key, v)][c.label] for v in values]
            axes[0].plot(x, [cl.solved for cl in cells], "o-", label=c.label)
            axes[1].plot(x, [np.nan if cl.ratio() is None else cl.ratio() for cl in cells], "o-",
                         label=c.label)
            axes[2].plot(x, [np.nan if cl.hold_mean() is None else cl.hold_mean()[1] for cl in cells],
                         "o-", label=c.label)
        axes[0].set_ylabel("tasks solved")
        axes[0].set_ylim(-0.2, max(cl.tasks for cl in table[(group.key, values[0])].values()) + 0.2)
        axes[1].set_ylabel("NRMSE / oracle's (solved tasks)")
        axes[2].set_ylabel("hold command rms, sway (N)")
        axes[2].set_yscale("log")
        for ax in axes:
            ax.set_xlabel(f"{group.title.split(' (')[0].lower()} ({group.unit})")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="best", fontsize="small")
        fig.suptitle(f"Robustness: {group.title}")
        fig.tight_layout()
        path = FIGS / f"{group.key.replace('+', 'plus').replace('-', 'minus')}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    if spectra:
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
        for label, u in spectra.items():
            f, p = hold_spectrum(np.asarray(u))
            for ax, axis in zip(axes, (1, 2), strict=True):
                ax.loglog(f[1:], np.sqrt(p[1:, axis]), label=label, lw=1)
        for ax, name in zip(axes, ("sway", "heave"), strict=True):
            ax.set_xlabel("frequency (Hz)")
            ax.set_title(f"{name} command in the hold")
            ax.grid(alpha=0.3, which="both")
        axes[0].set_ylabel("amplitude spectral density (N/√Hz)")
        axes[0].legend(loc="lower left", fontsize="small")
        fig.suptitle("Hold at nominal (τ = 2 s, the first task, last 60 s): the command's spectrum")
        fig.tight_layout()
        path = FIGS / "hold-spectrum.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return [str(p.relative_to(DOCS)) for p in written]


def hold_spectrum(u: np.ndarray, segment_s: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density of each column of u (T, 4) about its mean: Welch's
    average of Hann-windowed half-overlapping segments (N²/Hz per axis)."""
    n = min(round(segment_s / DT_S), len(u))
    u = u - u.mean(axis=0)
    window = np.hanning(n)[:, None]
    scale = 1.0 / (np.sum(window ** 2) / DT_S)
    starts = range(0, len(u) - n + 1, n // 2)
    p = np.mean([np.abs(np.fft.rfft(u[s:s + n] * window, axis=0)) ** 2 for s in starts], axis=0)
    p *= scale
    p[1:-1] *= 2.0
    return np.fft.rfftfreq(n, DT_S), p


def hold_peaks(spectra) -> list[str]:
    lines = ["| controller | sway rms (N) | sway peak (Hz) | heave rms (N) | heave peak (Hz) |",
             "|---|---|---|---|---|"]
    for label, u in spectra.items():
        u = np.asarray(u)
        f, p = hold_spectrum(u)
        rms = np.sqrt(np.mean((u - u.mean(0)) ** 2, axis=0))
        lines.append(f"| {label} | {rms[1]:.2f} | {f[1 + np.argmax(p[1:, 1])]:.2f} | {rms[2]:.2f} | "
                     f"{f[1 + np.argmax(p[1:, 2])]:.2f} |")
    return lines


# --- the page --------------------------------------------------------------------------------


def page(args, cells, done, wall_s, task_wall, ran_now, columns, tasks, groups) -> str:
    table = cells_of(cells, done, columns)
    groups_values = [(g, g.values if args.size == "full" else g.reduced) for g in groups]
    spectra = {}
    for _, _, job in cells:
        out = done[job.key]
        if job.keep_hold and "hold_command" in out:
            spectra[job.column.label] = out["hold_command"]
    figs = figures(table, groups_values, columns, spectra)
    overall_lines, ranked = overall(cells, table, columns,
                                    [(g, v) for g, v in groups_values if g.in_matrix])
    full_cells = plan("full", (0, 1, 2, 3), None, columns)
    full_unique = len({job.key for _, _, job in full_cells})
    ran = len({job.key for _, _, job in cells})
    # one process's time per task, over every task of the page (a cached one keeps its own)
    per_task = float(np.mean([done[job.key]["wall_s"] for _, _, job in cells]))
    names = ", ".join(load_scenario(SCENARIOS / BASE).tasks[i].name for i in tasks)
    lines = [
        "# Robustness matrix (generated by `tools/robustness.py`; do not edit)", "",
        f"`make robustness` (`tools/robustness.py --size {args.size} --jobs {args.jobs}`): "
        f"{ran} closed-loop tasks ({names} of `scenarios/{BASE}` and its variants, "
        f"{args.duration_s or 120:g} s each, and the 52 tests of `scenarios/paper_52.toml`, 120 s "
        f"each; {per_task:.1f} s of one process per task; "
        f"{ran_now} run now in {wall_s / 60:.1f} min on {args.jobs} processes"
        + (f", the other {ran - ran_now} from the cache of earlier runs of this code (`--cache`)"
           if ran_now < ran else "")
        + f"). The full matrix (`--size full`, all four tasks) is {full_unique} tasks: about "
        f"{full_unique * per_task / max(args.jobs, 1) / 60:.0f} min on {args.jobs} processes at "
        "this rate.", "",
        "Model file: the packaged `kpiod/data/default_model.npz`; the cascade is the shipped one, "
        "tuned without delay. One thing varies at a time from the nominal plant (true delay 2 s, "
        "still water, mass 1, 16 V). Each cell: **tasks solved** (success on the true state), "
        "**NRMSE / oracle** (mean over the solved tasks of the task's NRMSE over the oracle's on the "
        "same task and plant), **steady error** (the largest |mean error| over the last 5 s among "
        "x, y, z: on the true state / on the vehicle's estimate, worst task), **hold command rms** "
        "(sway / heave, about its mean over the last 60 s, mean over the tasks). The error on the "
        "true state includes the DVL dead-reckoning drift, which no controller sees; the one on the "
        "estimate is what the controller leaves. The oracle is the cascade on the true state τ ahead "
        "(exact only for a fixed delay: after the delay step and under jitter it is an "
        "approximation, not a limit).", "",
        "## The whole matrix", "",
        "The Table-2 tasks of every row group but the 52 tests (their own section, last):", "",
        *overall_lines, "",
        f"Most tasks solved over the whole matrix: {ranking(ranked)}. Why the shipped default is "
        "what it is: docs/decisions/0232-default-by-robustness.md and "
        "0045-auto-by-default.md.", "",
        ]
    if spectra:
        lines += ["## The hold at nominal", "",
                  f"τ = 2 s known, task {names.split(', ')[0]}, the command over the last 60 s (the "
                  "hold after the step): its rms and the frequency of its largest spectral peak.", "",
                  *hold_peaks(spectra), "",
                  "![robustness/hold-spectrum.png](robustness/hold-spectrum.png)", ""]
    for group, values in groups_values:
        lines += [f"## {group.title}", "",
                  "Per controller: solved, NRMSE / oracle mean (≤ the largest), steady error true / "
                  "estimate, hold rms sway / heave.", ""]
        lines += group_table(group, values, table, columns) + [""]
        stem = f"robustness/{group.key.replace('+', 'plus').replace('-', 'minus')}.png"
        if stem in figs:
            lines += [f"![{stem}]({stem})", ""]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=("full", "reduced"), default="full")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--model", type=Path, default=PACKAGED_MODEL)
    parser.add_argument("--tasks", default="T1,T2,T3,T4", help="Table-2 tasks to run, comma-separated")
    parser.add_argument("--duration-s", type=float, default=None, help="override each task's 120 s")
    parser.add_argument("--cache", type=Path, default=None,
                        help="JSON-lines file of finished jobs: reused, and appended to")
    parser.add_argument("--groups", default=",".join(g.key for g in GROUPS),
                        help="row groups to run, comma-separated (default: all)")
    args = parser.parse_args()
    keys = args.groups.split(",")
    groups = tuple(g for g in GROUPS if g.key in keys)
    if len(groups) != len(keys):
        print(f"robustness: --groups must name groups of {', '.join(g.key for g in GROUPS)}",
              file=sys.stderr)
        return 2
    names = [t.name for t in load_scenario(SCENARIOS / BASE).tasks]
    try:
        tasks = tuple(names.index(t.strip()) for t in args.tasks.split(","))
    except ValueError:
        print(f"robustness: --tasks must name tasks of {BASE}: {', '.join(names)}", file=sys.stderr)
        return 2
    cells = plan(args.size, tasks, args.duration_s, COLUMNS, groups)
    done, wall_s, task_wall, ran_now = run_all(args.model, args.jobs, cells, args.cache)
    text = page(args, cells, done, wall_s, task_wall, ran_now, COLUMNS, tasks, groups)
    (DOCS / "robustness.md").write_text(text, encoding="utf-8")
    FIGS.mkdir(parents=True, exist_ok=True)
    (FIGS / "results.json").write_text(json.dumps(
        [{"group": g.key, "value": v, "controller": j.column.label, "task": j.task,
          **{k: x for k, x in done[j.key].items() if k != "hold_command"}} for g, v, j in cells],
        indent=1), encoding="utf-8")
    print(f"wrote {DOCS / 'robustness.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
