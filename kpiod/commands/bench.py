"""`kpiod bench [--json]` — controller step time, allocation and EDMD fit time, measured.

Step time p50/p99/max (µs) of `Controller.step` + `commit` (over `STEP_ROUNDS` rounds that time
every case in turn, so that a burst of load on a shared machine falls on all cases alike) for
each controller, and for the chains (propagated innovation, docs/design.md §3) at
n ∈ {1, 2, 5, 10, 25, 50} with τ = 50 ticks, at the paper's sizes (N = 10: 2 RBFs, q = 8,
m = 4); numpy bytes allocated per step (tracemalloc's numpy domain); and the EDMD fit time on
88,000 samples. `shipped_step_us` times what the daemon runs — each controller built by
`build_controller` from the packaged model (kpio and kpo: n = 10, h = 5), and
`kpio-auto` and `kpio-exact-auto`, `assumed_delay_s = "auto"` (control/auto_delay.py: the
estimator and the controller kept for 5 s, running 2 s; kpio's moving chain steps its 25 links);
`delay_estimator_step_us` times `DelayEstimator.observe` + `advance` (control/delay_estimator.py:
121 candidate delays, 0.2–5 s, the per-axis model identified from the packaged model), timed in
the same interleaved rounds. Timings are wall-clock on a shared machine: compare within a run.
"""

from __future__ import annotations

import json
import math
import time
import tracemalloc

import numpy as np

from kpiod import DT_S

TAU = 50
N_VALUES = (1, 2, 5, 10, 25, 50)
STEPS = 2000
STEP_ROUNDS = 5
"""Timed rounds of every case, interleaved; the percentiles are over all rounds' steps."""
ALL_VALID = np.ones(8, dtype=bool)
BETWEEN_REPORTS = np.array([True, True, True, True, False, False, False, True])
"""The innovation mask between two DVL velocity reports (the daemon's: velocities held, not fresh)."""
DVL_EVERY_TICKS, DVL_AGE_TICKS = 5, 3  # a report every 0.2 s, 0.1 s old + ½ tick (control/latency.py)


def add_arguments(p) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--steps", type=int, default=STEPS, help="timed steps per case")


def paper_sized_model():
    """A KoopmanModel with the paper's sizes: ψᵛ = [u, v, w, r, φ₁, φ₂] (N = 10)."""
    from kpiod.model.koopman import KoopmanModel
    from kpiod.model.observables import Observables

    rng = np.random.default_rng(0)
    obs = Observables(np.zeros(4), np.full(4, 0.4), rng.normal(size=(2, 4)), 1.5)
    A_v = 0.9 * np.eye(6) + 0.01 * rng.normal(size=(6, 6))
    B_v = 0.002 * rng.normal(size=(6, 4))
    return KoopmanModel(DT_S, obs, A_v, B_v, np.zeros(6))


def controllers(model, tau=TAU):
    """(label, n, Controller) for every benchmarked case; gains are small stable constants
    (timing does not depend on their values)."""
    from kpiod.control.cascade import Cascade, CascadeGains
    from kpiod.control.chain import ChainPredictor
    from kpiod.control.controller import Controller
    from kpiod.control.exact import ExactPredictor
    from kpiod.control.measured import MeasuredState

    N = 4 + model.observables.size
    cases = []
    for name, integral in (("kpio", True), ("kpo", False)):
        n_e = N + (8 if integral else 0)
        K = np.zeros((n_e, 8))
        K[:8, :8] = 0.01 * np.eye(8)
        for n in N_VALUES:
            pred = ChainPredictor(model, K, tau, n, integral=integral, relift=True)
            cases.append((name, n, Controller(name, pred, Cascade(CascadeGains(), DT_S), tau, n)))
    K = np.zeros((N + 8, 8))
    K[:8, :8] = 0.3 * np.eye(8)
    cases.append(("kpio-exact", 1, Controller("kpio-exact", ExactPredictor(model, K, tau),
                                              Cascade(CascadeGains(), DT_S), tau, 1)))
    cases.append(("pid", 1, Controller("pid", MeasuredState(), Cascade(CascadeGains(), DT_S), tau, 1)))
    return cases


def shipped_controllers(tau_s: float = TAU * DT_S):
    """(label, Controller) for what the daemon runs: the packaged model, its stored designs."""
    from kpiod.config import PACKAGED_MODEL
    from kpiod.control.actuator import RcActuator
    from kpiod.control.auto_delay import build_auto_controller
    from kpiod.control.cascade import CascadeGains
    from kpiod.control.controller import build_controller
    from kpiod.control.delay_estimator import DelaySearch
    from kpiod.model.modelfile import load_model

    model_file = load_model(PACKAGED_MODEL)
    auto = [(f"{kind}-auto", build_auto_controller(model_file, CascadeGains(), DelaySearch(),
                                                   RcActuator().force_max, DT_S, tau_s,
                                                   kind=kind))
            for kind in ("kpio", "kpio-exact")]
    return [*((name, build_controller(name, model_file, CascadeGains(), tau_s))
              for name in ("kpio", "kpo", "kpio-exact")), *auto]


class DelayEstimatorCase:
    """The delay estimator behind the controller interface `drive` uses: `step` observes,
    `commit` advances with a slowly varying command (so that its excitation is not zero)."""

    def __init__(self) -> None:
        from kpiod.config import PACKAGED_MODEL
        from kpiod.control.actuator import RcActuator
        from kpiod.control.delay_estimator import AxisModel, DelayEstimator
        from kpiod.model.modelfile import load_model

        scale = RcActuator().force_max
        model = AxisModel.identify(load_model(PACKAGED_MODEL).model, scale)
        self.estimator = DelayEstimator(model, scale, DT_S)
        self.u = np.zeros(4)
        self._k = 0

    def step(self, y, valid, ref, engaged=True, velocity_age=0):
        self.estimator.observe(y, valid, velocity_age)
        self._k += 1
        self.u[:] = 20.0 * math.sin(0.01 * self._k)
        return self.u

    def commit(self, u, saturated) -> None:
        self.estimator.advance(u)


def drive(controller, steps: int, record=None) -> None:
    """Run the controller's step + commit on a slowly varying measurement, with a fresh DVL
    velocity of age `DVL_AGE_TICKS` every `DVL_EVERY_TICKS` (as the daemon sees the A50)."""
    y = np.zeros(8)
    ref = np.array([1.0, 0.5, 2.0, 0.3])
    sat = np.zeros(4, dtype=bool)
    for k in range(steps):
        y[0] = 0.001 * k
        y[4] = 0.01
        t0 = time.perf_counter_ns()
        fresh = k % DVL_EVERY_TICKS == 0
        u = controller.step(y, ALL_VALID if fresh else BETWEEN_REPORTS, ref, True,
                            DVL_AGE_TICKS if fresh else 0)
        controller.commit(u, sat)
        if record is not None:
            record[k] = time.perf_counter_ns() - t0


def numpy_bytes_per_step(controller, steps: int = 10_000) -> tuple[float, int]:
    """(numpy bytes allocated and kept per step, net numpy bytes) over `steps` after warm-up.

    tracemalloc's numpy domain sees numpy data buffers; buffers numpy serves from its small-block
    cache are invisible to it, so the allocation-free code paths are also checked by the model
    and control tests with arrays large enough to bypass that cache."""
    drive(controller, 200)
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    drive(controller, steps)
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    flt = [tracemalloc.DomainFilter(True, np.lib.tracemalloc_domain)]
    stats = snap1.filter_traces(flt).compare_to(snap0.filter_traces(flt), "filename")
    allocated = sum(max(s.size_diff, 0) for s in stats)
    net = sum(s.size_diff for s in stats)
    return allocated / steps, net


def percentiles(ns: np.ndarray) -> dict:
    us = ns / 1000.0
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
            "max": float(us.max())}


def run(args) -> int:
    from kpiod.model.fit import bench_fit_88k

    model = paper_sized_model()
    result = {"step_us": {}, "shipped_step_us": {}, "delay_estimator_step_us": {},
              "numpy_bytes_per_step": {}}
    times = np.zeros(args.steps, dtype=np.int64)
    cases = [(("step_us", name, str(n)), ctl) for name, n, ctl in controllers(model)]
    cases += [(("shipped_step_us", name, None), ctl) for name, ctl in shipped_controllers()]
    cases.append((("delay_estimator_step_us", "bank", None), DelayEstimatorCase()))
    for key, ctl in cases:
        drive(ctl, 200)
        if key[0] == "step_us" and (key[1] not in ("kpio", "kpo") or key[2] == "10") or \
                key[0] == "delay_estimator_step_us" or key[1].endswith("-auto"):
            label = "delay_estimator" if key[0] == "delay_estimator_step_us" else key[1]
            result["numpy_bytes_per_step"][label] = numpy_bytes_per_step(ctl, 2000)[0]
    pooled = {key: [] for key, _ in cases}
    for _ in range(STEP_ROUNDS):  # interleaved: a burst of load on the machine hits every case
        for key, ctl in cases:
            drive(ctl, args.steps, times)
            pooled[key].append(times.copy())
    for (table, name, n), rounds in pooled.items():
        figures = percentiles(np.concatenate(rounds))
        if n is None:
            result[table][name] = figures
        else:
            result[table].setdefault(name, {})[n] = figures
    result["fit_s_88k"] = bench_fit_88k()
    if args.json:
        print(json.dumps(result))
    else:
        for name, by_n in result["step_us"].items():
            for n, p in by_n.items():
                print(f"{name:<11} n={n:<3} p50 {p['p50']:8.1f} µs  p99 {p['p99']:8.1f}  max {p['max']:8.1f}")
        for name, p in result["shipped_step_us"].items():
            print(f"{name:<11} shipped p50 {p['p50']:8.1f} µs  p99 {p['p99']:8.1f}  max {p['max']:8.1f}")
        p = result["delay_estimator_step_us"]["bank"]
        print(f"delay estimator p50 {p['p50']:8.1f} µs  p99 {p['p99']:8.1f}  max {p['max']:8.1f}")
        print("numpy bytes per step:", result["numpy_bytes_per_step"])
        print(f"EDMD fit, 88,000 samples: {result['fit_s_88k']:.3f} s")
    return 0
