"""`assumed_delay_s = "auto"`: kpio-exact changes its delay in the loop exactly as one built for
the new delay would predict (kpio's moving chain: tests/test_control_moving_chain.py); kpio-exact
and kpio follow the online estimate in closed loop on the simulator (lock to the tick, follow a
step of the delay, never command beyond the limits) and allocate no numpy data per tick."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kpiod import DT_S
from kpiod.config import Config
from kpiod.control.actuator import RcActuator
from kpiod.control.auto_delay import SEARCHING, AutoDelayController, build_auto_controller
from kpiod.control.batch import rollout
from kpiod.control.cascade import cascade_gains
from kpiod.control.controller import ControllerBuildError, build_controller
from kpiod.control.delay_estimator import DelaySearch
from kpiod.control.exact import ExactPredictor
from kpiod.control.latency import LatencyCompensation
from kpiod.control.ring import RingBuffer
from kpiod.model.modelfile import load_model
from kpiod.sim.closed_loop import run_task
from kpiod.sim.scenario import parse_scenario

REPO = Path(__file__).resolve().parent.parent
MODEL_FILE = load_model(REPO / "kpiod" / "data" / "default_model.npz", DT_S)
MODEL = MODEL_FILE.model
GAIN = MODEL_FILE.extra_arrays["kpio-exact/h0/K_full"]
LIMITS = np.array([129.0, 129.0, 160.0, 34.5])  # [safety] force_max_n, yaw_moment_max_nm

AUTO = """
name = "auto"
seed = {seed}
[plant]
delay_s = {delay}
{plant}
[controller]
kind = "kpio-exact"
assumed_delay_s = "auto"
[[task]]
name = "step"
start = [0.0, 0.0, 3.0, 0.0]
goal = [1.0, 0.5, 3.5, 0.0]
settle_s = 0.5
duration_s = {duration}
"""


def auto_run(delay, duration, plant="", seed=3, kind="kpio-exact"):
    scenario = parse_scenario(AUTO.format(delay=delay, duration=duration, plant=plant,
                                          seed=seed).replace('"kpio-exact"', f'"{kind}"'))
    return run_task(scenario, 0, MODEL_FILE)


@pytest.mark.parametrize("plain", [False, True])
@pytest.mark.parametrize("first", [0, 1, 7, 29, 30])
def test_a_rollout_started_later_runs_as_the_shorter_rollout_of_its_last_commands(plain, first):
    rng = np.random.default_rng(first)
    long, short = rollout(MODEL, 30, 1, "model", plain=plain), rollout(MODEL, 30 - first, 1,
                                                                        "model", plain=plain)
    long.start_at(first)
    for _ in range(3):
        u, eta = rng.uniform(-60, 60, (30, 1, 4)), rng.normal(size=(1, 4))
        nu, d = 0.2 * rng.normal(size=(1, 4)), 0.01 * rng.normal(size=(1, 8))
        long.commands[:], short.commands[:] = u, u[first:]
        for r in (long, short):
            r.eta0[:], r.nu0[:] = eta, nu
        a, b = long.run(d, np.zeros((1, 8))), short.run(d, np.zeros((1, 8)))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="cannot start at step 31"):
        long.start_at(31)


def test_a_lagged_read_shifted_newer_reads_the_entries_of_the_shorter_lags():
    ring = RingBuffer(10, (1,))
    out = np.zeros((3, 1))
    read = ring.reader(np.array([6, 5, 4]), out)
    for k in range(25):
        ring.push([float(k)])
        read.read(newer=2)
        assert out[:, 0].tolist() == [ring.ago(4)[0], ring.ago(3)[0], ring.ago(2)[0]]


@pytest.mark.parametrize("tau", [1, 2, 17, 50])
def test_kpio_exact_set_to_a_shorter_delay_predicts_as_one_built_for_that_delay(tau):
    rng = np.random.default_rng(tau)
    longest = ExactPredictor(MODEL, GAIN, 60, max_tau_ticks=60)
    longest.set_delay(tau)
    built = ExactPredictor(MODEL, GAIN, tau)
    lat_longest, lat_built = LatencyCompensation(MODEL, 60), LatencyCompensation(MODEL, tau)
    lat_longest.set_delay(tau)
    y = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for p in (longest, built, lat_longest, lat_built):
        p.reset(y)
    for _ in range(150):
        y = y + 0.01 * rng.normal(size=8)
        valid = rng.random(8) < 0.5
        age = int(rng.integers(0, 12))
        seen = lat_longest.observe(y, bool(valid[4]), age).copy()
        np.testing.assert_allclose(seen, lat_built.observe(y, bool(valid[4]), age), atol=1e-12)
        longest.observe(seen, valid)
        built.observe(seen, valid)
        np.testing.assert_allclose(longest.prediction, built.prediction, rtol=0, atol=1e-9)
        u = rng.uniform(-40, 40, 4)
        for p in (longest, built, lat_longest, lat_built):
            p.advance(u)


def test_a_delay_beyond_the_history_or_a_chain_built_for_one_delay_is_refused():
    gains = cascade_gains(Config())
    exact = build_controller("kpio-exact", MODEL_FILE, gains, 2.0, dt_s=DT_S, max_delay_s=3.0)
    assert exact.max_tau_ticks == 75
    with pytest.raises(ValueError, match="outside"):
        exact.set_delay(76)
    with pytest.raises(ControllerBuildError, match="pid has no delay"):
        build_controller("pid", MODEL_FILE, gains, 2.0, dt_s=DT_S, max_delay_s=3.0)
    with pytest.raises(ControllerBuildError, match='"auto" runs one of'):
        build_auto_controller(MODEL_FILE, gains, DelaySearch(), RcActuator().force_max, DT_S,
                              2.0, kind="pid")
    chain = build_controller("kpio", MODEL_FILE, gains, 2.0, dt_s=DT_S)
    with pytest.raises(ControllerBuildError, match="cannot change its delay"):
        chain.set_delay(40)
    search = DelaySearch(min_s=0.2, max_s=4.0)
    auto = build_auto_controller(MODEL_FILE, gains, search, RcActuator().force_max, DT_S, 4.0,
                                 kind="kpio-exact")
    with pytest.raises(ControllerBuildError, match="search reaches"):
        AutoDelayController(exact, auto.estimator, 50)


@pytest.mark.parametrize("kind, delay", [("kpio-exact", 0.4), ("kpio-exact", 1.0),
                                         ("kpio-exact", 2.0), ("kpio-exact", 3.0),
                                         ("kpio-exact", 4.0), ("kpio", 0.4), ("kpio", 4.0)])
def test_the_controller_runs_the_initial_delay_until_the_estimate_then_the_estimate(kind, delay):
    result = auto_run(delay, 12.0, kind=kind)
    d, tr = result.delay, result.trace
    true = round(delay / DT_S)
    assert d["lock_s"] is not None and d["lock_s"] <= 30.0, d  # from the set-point step
    assert abs(d["final_ticks"] - true) <= 1 and d["confident"], d
    est, running = tr.delay_estimate[:tr.ticks], tr.delay_running[:tr.ticks]
    decided = np.flatnonzero(est >= 0)
    assert np.all(running[:decided[0]] == 50)  # delay_initial_s 2 s
    # the switch is taken at the end of the tick that decides (after commit): the next tick's
    # prediction runs the estimate
    assert np.array_equal(running[decided[0]:], est[decided[0]:])
    assert result.failsafe is None and not result.diverged
    assert np.all(np.abs(tr.requested[:tr.ticks]) <= LIMITS)


def test_kpio_decides_on_the_smooth_commands_of_a_heave_step():
    """Table 2's T2 (z 3 → 5 m) at τ = 1 s: kpio's commands change smoothly; with kpio-exact's
    8 s memory its estimator never reached the margin (decision 0044), with the chain's 16 s it
    locks."""
    text = AUTO.replace('"kpio-exact"', '"kpio"').replace("goal = [1.0, 0.5, 3.5, 0.0]",
                                                          "goal = [0.0, 0.0, 5.0, 0.0]")
    result = run_task(parse_scenario(text.format(delay=1.0, duration=25.0, plant="", seed=2)),
                      0, MODEL_FILE)
    d, tr = result.delay, result.trace
    assert d["lock_s"] is not None and d["lock_s"] <= 15.0 and d["final_ticks"] == 25, d
    assert result.failsafe is None and np.all(np.abs(tr.requested[:tr.ticks]) <= LIMITS)


@pytest.mark.parametrize("kind", ["kpio-exact", "kpio"])
def test_after_a_step_of_the_delay_the_controller_follows_within_30_s_inside_the_limits(kind):
    # 33 s after the step: kpio's estimator, with its 16 s memory, relocks in 17 s here
    result = auto_run(2.0, 45.0, "delay_step_at_s = 12.0\ndelay_step_to_s = 3.0", kind=kind)
    d, tr = result.delay, result.trace
    assert d["relock_s"] is not None and d["relock_s"] <= 30.0, d
    assert d["final_ticks"] == 75 and d["controller_switches"] >= 1  # 2 s is the initial delay
    assert tr.delay_running[tr.ticks - 1] == 75
    assert result.failsafe is None and not result.diverged
    assert np.all(np.abs(tr.requested[:tr.ticks]) <= LIMITS)
    assert np.all(np.abs(tr.applied[:tr.ticks]) <= RcActuator().force_max + 1e-9)


@pytest.mark.parametrize("kind", ["kpio-exact", "kpio"])
def test_status_says_searching_until_the_first_estimate_and_reset_starts_over(kind):
    gains = cascade_gains(Config())
    auto = build_auto_controller(MODEL_FILE, gains, DelaySearch(min_s=0.4, max_s=3.0),
                                 RcActuator().force_max, DT_S, 3.0, kind=kind)
    status = auto.status()
    assert status["state"] == SEARCHING and status["estimate_s"] is None
    assert status["running_s"] == pytest.approx(3.0) and status["range_s"] == pytest.approx(
        [0.4, 3.0])
    assert not status["confident"] and auto.tau_ticks == 75
    auto.controller.set_delay(40)
    auto.reset(np.zeros(8))
    assert auto.tau_ticks == 75 and auto.switches == 0


@pytest.mark.parametrize("kind", ["kpio-exact", "kpio"])
def test_the_auto_controller_allocates_no_numpy_data_per_tick(kind):
    from kpiod.commands.bench import numpy_bytes_per_step

    auto = build_auto_controller(MODEL_FILE, cascade_gains(Config()), DelaySearch(),
                                 RcActuator().force_max, DT_S, 5.0, kind=kind)
    auto.reset(np.zeros(8))
    per_step, net = numpy_bytes_per_step(auto, steps=500)
    assert per_step == 0.0 and net <= 0, (per_step, net)
