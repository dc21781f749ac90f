"""Closed-loop runs of a scenario: the daemon's core ⇄ in-memory byte links ⇄ simulated Heavy.

Per task: a `SimVehicle` at the task's start pose behind the SITL's autopilot and A50
(`vehicle_link.VehicleLink`: the bytes the SITL's servers would carry, no sockets; the autopilot
armed in STABILIZE), and the daemon's `Core` built from `daemon_config` (the scenario's
controller and delay; everything else the daemon's defaults). Each 25 Hz tick k

    rx[k] = the A50's JSON lines and the autopilot's frames of tick k−1, the operator's lines
    core.step(k, rx[k]) → tx[k]        (estimator, safety, set-point, controller, actuator)
    tx[k].autopilot → the autopilot (RC_CHANNELS_OVERRIDE, heartbeats, interval requests)
    the autopilot's ch1–6 in force → the vehicle's tick → the sensor bytes of rx[k+1]

The operator (`Operator`) speaks the control-socket protocol on `rx.ctl`, as `kpiod ctl`
would: `engage` every tick until the core accepts it (the core refuses during its start-up
sequence, before a complete measurement and until the predictors' history is full), then,
`settle_s` later, `goto` the goal or `mission` with the task's waypoints (each accepted within
`accept_radius_m` and 0.1 rad of heading, held `hold_s`); the test window of `duration_s`
starts at the tick the core accepts that step. Engaging holds the measured pose. The mission
frame is the core's: its origin is where the vehicle started (x, y from dead reckoning), so
set-points are sent less the start position, and the trace adds it back (world frame).

The oracle controller runs inside the core in place of the configured one (`Core(...,
controller=)`); it follows the channels entering the vehicle.

Aborts (the run stops, the test fails): `diverged` — the true position more than
max(3 m, 2 × the task's extent) from the reference, or a true yaw rate above 1.5 rad/s (2.5× the
cascade's limit: control is lost) — and the simulator-level failsafes: `floor` (within 0.3 m of
the floor), `surface` (more than 5 cm above the surface), `sensor_loss` (a measured component
invalid for more than 1 s while engaged), `nonfinite` (a command or state not finite), and the
core's own failsafe leaving control (`core SURFACE: reason`, `core RELEASE: reason`, or the
core disengaged).

Determinism: task i of a scenario runs with sensor seed `seed + i`; the plant, the autopilot,
the core and its encoders are deterministic, so a seed gives the same trace bit for bit on one
platform. `exchange` (a list) receives every tick's (rx, tx): replayed through a fresh `Core`
from the same configuration, the rx give the same tx (tests/test_sim_closed_loop.py).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from kpiod import DT_S
from kpiod.analysis import metrics
from kpiod.config import AutopilotConfig, Config, ControllerConfig
from kpiod.control.actuator import RcActuator
from kpiod.control.auto_delay import AUTO_CONTROLLERS, AutoDelayController
from kpiod.control.cascade import cascade_gains
from kpiod.control.delay_estimator import AxisModel, DelayEstimator, DelaySearch
from kpiod.core import Core, Rx, Tx
from kpiod.safety import State
from kpiod.sim.oracle import OracleController, true_output
from kpiod.sim.scenario import Scenario, ScenarioError, Task
from kpiod.sim.vehicle import SimConfig, SimVehicle
from kpiod.sim.vehicle_link import VehicleLink

DIVERGENCE_MIN_M = 3.0
DIVERGENCE_YAW_RATE_RPS = 1.5
FLOOR_MARGIN_M = 0.3
SURFACE_MARGIN_M = 0.05
SENSOR_LOSS_S = 1.0
PROGRESS_TICKS = 250
TICK_NS = round(DT_S * 1e9)
_ENGAGE = b'{"cmd": "engage"}'

Progress = Callable[[str, float, float, float], None]
"""progress(task name, fraction done, simulated s, wall s)."""


def daemon_config(scenario: Scenario, sim: SimConfig) -> Config:
    """The daemon configuration the core runs a scenario with: the scenario's controller (the
    oracle stands in for the configured one), assumed delay and chain length, a model fitted on
    the simulator accepted, the simulated sensors' surface pressure and water; the rest the
    defaults of the configuration schema. With `assumed_delay_s = "auto"` the search range is
    `delay_search_s`."""
    c = scenario.controller
    delay = {"assumed_delay_s": scenario.assumed_delay_s}
    if scenario.delay_auto:
        if c.kind not in AUTO_CONTROLLERS:
            raise ScenarioError(f'{scenario.source}: $.controller.assumed_delay_s: "auto" runs '
                                f"one of {', '.join(AUTO_CONTROLLERS)}, not {c.kind}")
        delay = {"assumed_delay_s": "auto", "delay_min_s": c.delay_search_s[0],
                 "delay_max_s": c.delay_search_s[1], "delay_initial_s": c.delay_initial_s}
    controller = replace(ControllerConfig(), **delay,
                         n_predictors=c.n_predictors or 0, allow_sim_model=True,
                         **({} if c.kind == "oracle" else {"kind": c.kind}))
    autopilot = replace(AutopilotConfig(), surface_pressure_hpa=sim.sensors.surface_pressure_hpa,
                        water_specific_gravity=sim.sensors.specific_gravity)
    return Config(autopilot=autopilot, controller=controller)


def build_core(scenario: Scenario, vehicle: SimVehicle, model_file,
               origin: tuple[float, float] = (0.0, 0.0)) -> Core:
    """The daemon's core for one simulated vehicle (the oracle needs the vehicle itself, and
    the mission frame's origin in the world)."""
    oracle = (OracleController(vehicle, cascade_gains(Config()), DT_S, origin)
              if scenario.controller.kind == "oracle" else None)
    return Core(daemon_config(scenario, vehicle.config), model_file, controller=oracle)


def build(scenario: Scenario, vehicle: SimVehicle, model_file):
    """The controller the core runs for the scenario (its notes, its predictor)."""
    return build_core(scenario, vehicle, model_file).controller


class Operator:
    """The control-socket lines of a task (module docstring): `lines(k)` before tick k,
    `replies(k, tx.ctl)` after it. `engaged_at` and `step_tick` are the ticks the core accepted
    the engage and the step."""

    def __init__(self, scenario: Scenario, index: int, origin: tuple[float, float]) -> None:
        self.source = f"{scenario.source}: task[{index}]"
        task = scenario.tasks[index]
        self.settle_ticks = round(task.settle_s / DT_S)
        self.engaged_at: int | None = None
        self.step_tick: int | None = None
        self._step = _step_line(task, origin)
        self._sent: list[bytes] = []

    def lines(self, k: int) -> list[bytes]:
        if self.engaged_at is None:
            self._sent = [_ENGAGE, self._step] if self.settle_ticks == 0 else [_ENGAGE]
        elif self.step_tick is None and k - self.engaged_at >= self.settle_ticks:
            self._sent = [self._step]
        else:
            self._sent = []
        return self._sent

    def replies(self, k: int, replies: list[bytes]) -> None:
        for line, reply in zip(self._sent, replies, strict=True):
            answer = json.loads(reply)
            if line is _ENGAGE:
                if answer["ok"]:
                    self.engaged_at = k
            elif self.engaged_at is not None:
                if not answer["ok"]:
                    raise ScenarioError(f"{self.source}: the daemon's core refuses the "
                                        f"set-point: {answer['error']}")
                self.step_tick = k


def _step_line(task: Task, origin: tuple[float, float]) -> bytes:
    """`goto` the goal or `mission` with the waypoints, in the core's mission frame."""
    x0, y0 = origin
    if task.goal is not None:
        x, y, z, yaw = task.goal
        return json.dumps({"cmd": "goto", "x": x - x0, "y": y - y0, "z": z,
                           "yaw": yaw}).encode()
    text = [f"accept_radius_m = {task.accept_radius_m!r}"]
    for x, y, z, yaw in task.waypoints:
        text += ["[[waypoints]]", f"x_m = {float(x - x0)!r}", f"y_m = {float(y - y0)!r}",
                 f"z_m = {float(z)!r}", f"yaw_rad = {float(yaw)!r}",
                 f"hold_s = {float(task.hold_s)!r}"]
    return json.dumps({"cmd": "mission", "text": "\n".join(text) + "\n"}).encode()


@dataclass
class Trace:
    """Per-tick record of a run (tick k = time k·Δt from the start of the run)."""

    truth: np.ndarray  # (T, 8) true [x, y, z, ψ unwrapped, u, v, w, r]
    measured: np.ndarray  # (T, 8) y[k] in the mission frame
    valid: np.ndarray  # (T, 8) bool
    ref: np.ndarray  # (T, 4) set-point
    prediction: np.ndarray  # (T, 8) ŷ[k+τ] the cascade used
    requested: np.ndarray  # (T, 4) u_req (N, N·m)
    applied: np.ndarray  # (T, 4) u_applied (N, N·m)
    saturated: np.ndarray  # (T, 4) bool
    engaged: np.ndarray  # (T,) bool
    delay_estimate: np.ndarray  # (T,) int: the online estimate τ̂ (ticks), −1 for none (or off)
    delay_confident: np.ndarray  # (T,) bool
    delay_running: np.ndarray  # (T,) int: the delay the controller ran (ticks)
    ticks: int = 0
    """Ticks actually run (less than the arrays' length after an abort)."""

    @classmethod
    def allocate(cls, n: int) -> Trace:
        f, b = lambda w: np.zeros((n, w)), lambda w: np.zeros((n, w), dtype=bool)
        return cls(f(8), f(8), b(8), f(4), f(8), f(4), f(4), b(4), np.zeros(n, dtype=bool),
                   np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=bool),
                   np.zeros(n, dtype=np.int64))

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.ticks) * DT_S


@dataclass
class TaskResult:
    """A finished task: its trace, metrics and what stopped it (if anything)."""

    task: Task
    controller: str
    trace: Trace
    step_tick: int | None
    """The tick at which the set-point stepped (None: the controller never engaged)."""
    metrics: metrics.SetpointMetrics | metrics.TrajectoryMetrics | None
    failsafe: str | None
    diverged: bool
    prediction_rmse: dict | None
    max_abs_command: tuple[float, float, float, float]
    wall_s: float
    notes: list[str] = field(default_factory=list)
    estimate_metrics: metrics.SetpointMetrics | None = None
    """The same metrics on the vehicle's own estimate y[k] instead of the true state: what a pool
    test with only the DVL (the paper's) can measure; dead-reckoning drift is invisible to it."""
    delay: dict | None = None
    """With `estimate_delay` or `assumed_delay_s = "auto"`: the online estimator's result
    (`delay_tracking`; "auto" adds the controller's switches)."""

    @property
    def success(self) -> bool:
        return self.metrics is not None and self.metrics.success

    @property
    def sim_s(self) -> float:
        return self.trace.ticks * DT_S

    @property
    def window(self) -> slice:
        """The test window: from the step to the end of the run."""
        return slice(self.step_tick if self.step_tick is not None else self.trace.ticks,
                     self.trace.ticks)


def _sim_config(scenario: Scenario, task: Task, seed: int) -> SimConfig:
    p = scenario.plant
    x, y, z, yaw = task.start
    return SimConfig(delay_s=p.delay_s, delay_step_at_s=p.delay_step_at_s,
                     delay_step_to_s=p.delay_step_to_s, delay_jitter_s=p.delay_jitter_s,
                     command_loss=p.command_loss, current_mps=p.current_mps,
                     mass_scale=p.mass_scale, battery_v=p.battery_v, mode="stabilize", seed=seed,
                     seafloor_depth_m=p.seafloor_depth_m, initial_eta6=(x, y, z, 0.0, 0.0, yaw))


def delay_estimator(scenario: Scenario, model_file, actuator: RcActuator) -> DelayEstimator:
    """The online delay estimator the scenario asks for (`control/delay_estimator.py`)."""
    if model_file is None:
        raise ScenarioError(f"{scenario.source}: controller.estimate_delay needs a model file")
    low, high = scenario.controller.delay_search_s
    scale = actuator.force_max
    return DelayEstimator(AxisModel.identify(model_file.model, scale), scale, DT_S,
                          DelaySearch(min_s=low, max_s=high))


def delay_tracking(trace: Trace, sim: SimConfig, step_tick: int | None, switches: int) -> dict:
    """The estimate against the truth: `lock_s` from the first set-point change (until a step
    of the delay, if any), `relock_s` from the delay step to the end; seconds, None = never."""
    k = trace.ticks
    estimate = trace.delay_estimate[:k]
    true = sim.delay_ticks
    step_at = None if sim.delay_step_at_s is None else round(sim.delay_step_at_s / DT_S)
    stepped = round(sim.delay_step_to_s / DT_S) if step_at is not None else None
    end = min(step_at, k) if step_at is not None else k
    lock = (None if step_tick is None or step_tick >= end
            else metrics.delay_lock_s(estimate[:end], true, step_tick, DT_S))
    relock = (None if step_at is None or step_at >= k
              else metrics.delay_lock_s(estimate, stepped, step_at, DT_S))
    final = int(estimate[-1]) if k else -1
    return {"true_ticks": true, "final_ticks": None if final < 0 else final,
            "confident": bool(trace.delay_confident[k - 1]) if k else False,
            "lock_s": lock, "step_at_s": sim.delay_step_at_s, "step_true_ticks": stepped,
            "relock_s": relock, "switches": switches}


def _extent_m(task: Task) -> float:
    points = [task.start] + ([task.goal] if task.goal is not None else list(task.waypoints))
    s = np.asarray(points, dtype=float)[:, :3]
    return float(np.max(np.linalg.norm(s[:, None, :] - s[None, :, :], axis=2)))


def run_task(scenario: Scenario, index: int, model_file=None,
             progress: Progress | None = None,
             exchange: list[tuple[Rx, Tx]] | None = None) -> TaskResult:
    """Run task `index` of the scenario through the daemon's core (module docstring);
    `model_file` from `load_model` (None for pid and oracle); `exchange` receives each tick's
    (rx, tx)."""
    task = scenario.tasks[index]
    wall0 = time.perf_counter()
    link = VehicleLink(SimVehicle(_sim_config(scenario, task, scenario.seed + index)))
    vehicle = link.vehicle
    link.autopilot.arm()
    origin = (float(task.start[0]), float(task.start[1]))
    core = build_core(scenario, vehicle, model_file, origin)
    controller, est, command = core.controller, core.estimator, core.command
    oracle = controller if isinstance(controller, OracleController) else None
    following = isinstance(controller, AutoDelayController)
    estimator = (controller.estimator if following  # the core feeds it
                 else delay_estimator(scenario, model_file, command.actuator)
                 if scenario.controller.estimate_delay else None)
    operator = Operator(scenario, index, origin)
    duration_ticks = round(task.duration_s / DT_S)
    max_ticks = operator.settle_ticks + duration_ticks + round(10.0 / DT_S)  # 10 s: valid data
    trace = Trace.allocate(max_ticks)
    y_true, y, ref, pred = np.zeros(8), np.zeros(8), np.zeros(4), np.zeros(8)
    offset = np.array([origin[0], origin[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    start = np.asarray(task.start, dtype=float)
    invalid_since = None
    failsafe, diverged = None, False
    divergence_m = max(DIVERGENCE_MIN_M, 2.0 * _extent_m(task))
    tau_true = vehicle.delay.ticks
    dvl, frames = b"", []
    observing = False
    k = 0
    with np.errstate(over="ignore", invalid="ignore"):  # `nonfinite` reports a blow-up
        while k < max_ticks:
            rx = Rx(dvl=[dvl] if dvl else [], autopilot=frames, ctl=operator.lines(k))
            tx, _ = core.step(k, k * TICK_NS, rx)
            operator.replies(k, tx.ctl)
            if exchange is not None:
                exchange.append((rx, tx))
            if operator.step_tick is not None and k - operator.step_tick >= duration_ticks:
                break
            true_output(vehicle, y_true)
            np.add(est.y, offset, out=y)
            engaged = core.safety.engaged
            if engaged:
                np.add(core.setpoint.ref, offset[:4], out=ref)
                np.add(controller.prediction, offset, out=pred)
            else:
                ref[:] = start
                pred[:] = y
            if estimator is not None and command.predictor_reset_tick is not None:
                if not observing and not following:
                    observing = True
                    estimator.reset(est.y)
                if not following:
                    estimator.observe(est.y, est.innovation_mask, est.velocity_age)
                    estimator.advance(command.u_applied)
                trace.delay_estimate[k] = (-1 if estimator.estimate_ticks is None
                                           else estimator.estimate_ticks)
                trace.delay_confident[k] = estimator.confident
            _record(trace, k, y_true, y, est.valid, ref, pred, command, engaged)
            failsafe, diverged, invalid_since = _check(
                task, scenario, y_true, ref, command.u_req, est.valid, engaged, k, invalid_since,
                divergence_m)
            failsafe = failsafe or _core_failsafe(core, operator)
            if failsafe or diverged:
                k += 1
                break
            link.receive(tx.autopilot)
            dvl, frames = link.step()
            if oracle is not None:
                oracle.follow(link.channels)
            k += 1
            if progress is not None and k % PROGRESS_TICKS == 0:
                progress(task.name, k / max(operator.settle_ticks + duration_ticks, 1),
                         k * DT_S, time.perf_counter() - wall0)
    trace.ticks = k
    result = _result(scenario, task, controller, trace, operator.step_tick, failsafe, diverged,
                     tau_true, wall0, duration_ticks)
    if estimator is not None:
        result.delay = delay_tracking(trace, vehicle.config, operator.step_tick,
                                      estimator.switches)
        if following:
            result.delay["controller_switches"] = controller.switches
    return result


def _core_failsafe(core: Core, operator: Operator) -> str | None:
    """The core no longer controlling after the engage (SURFACE, RELEASE, disengaged)."""
    state = core.safety.state
    if operator.engaged_at is None or state in (State.NOMINAL, State.DEGRADED, State.HOLD):
        return None
    return f"core {state.value}: {core.safety.reason}"


def _record(trace: Trace, k: int, y_true, y, valid, ref, prediction, command,
            engaged: bool) -> None:
    trace.truth[k] = y_true
    trace.measured[k] = y
    trace.valid[k] = valid
    trace.ref[k] = ref
    trace.prediction[k] = prediction
    trace.requested[k] = command.u_req
    trace.applied[k] = command.u_applied
    trace.saturated[k] = command.saturated
    trace.engaged[k] = engaged
    trace.delay_running[k] = command.controller.tau_ticks


def _check(task: Task, scenario: Scenario, y_true, ref, u_req, valid, engaged: bool, k: int,
           invalid_since: int | None, divergence_m: float):
    """(failsafe or None, diverged, invalid_since) after tick k."""
    if not (np.all(np.isfinite(y_true)) and np.all(np.isfinite(u_req))):
        return "nonfinite", False, invalid_since
    if y_true[2] > scenario.plant.seafloor_depth_m - FLOOR_MARGIN_M:
        return "floor", False, invalid_since
    if y_true[2] < -SURFACE_MARGIN_M:
        return "surface", False, invalid_since
    if engaged and not valid.all():
        invalid_since = k if invalid_since is None else invalid_since
        if (k - invalid_since) * DT_S > SENSOR_LOSS_S:
            return "sensor_loss", False, invalid_since
    else:
        invalid_since = None
    distance = math.dist(y_true[:3], ref[:3])
    yaw_rate = abs(float(y_true[7]))
    diverged = engaged and (distance > divergence_m or yaw_rate > DIVERGENCE_YAW_RATE_RPS)
    return None, diverged, invalid_since


def _result(scenario, task, controller, trace, step_tick, failsafe, diverged, tau_true, wall0,
            duration_ticks) -> TaskResult:
    n = trace.ticks
    completed = step_tick is not None and n - step_tick >= duration_ticks and not (
        failsafe or diverged)
    result_metrics = estimate_metrics = None  # an aborted test has no metrics (a "—" in the tables)
    if completed:
        w = slice(step_tick, n)
        if task.goal is not None:
            result_metrics = metrics.setpoint_metrics(trace.t[w] - step_tick * DT_S,
                                                      trace.truth[w, :4], task.start, task.goal)
            estimate_metrics = metrics.setpoint_metrics(trace.t[w] - step_tick * DT_S,
                                                        trace.measured[w, :4], task.start, task.goal)
        else:
            result_metrics = metrics.trajectory_metrics(
                trace.truth[w, :3], task.start, task.waypoints, task.accept_radius_m)
    engaged = trace.engaged[:n]
    pred = metrics.prediction_rmse(trace.prediction[:n], trace.truth[:n], tau_true, engaged)
    max_cmd = tuple(float(v) for v in np.max(np.abs(trace.applied[:max(n, 1)]), axis=0))
    return TaskResult(task, scenario.controller.kind, trace, step_tick, result_metrics, failsafe,
                      diverged, pred, max_cmd, time.perf_counter() - wall0,
                      list(getattr(controller, "notes", [])), estimate_metrics)


def run_scenario(scenario: Scenario, model_file=None,
                 progress: Progress | None = None) -> list[TaskResult]:
    """Every task of the scenario, in order."""
    return [run_task(scenario, i, model_file, progress) for i in range(len(scenario.tasks))]


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def task_report(result: TaskResult) -> dict:
    """One task as the `kpiod sim --json` object (None where a metric is undefined)."""
    m = result.metrics
    entry = {"name": result.task.name, "success": result.success,
             "nrmse": None, "sse": None, "rise_time_s": None, "overshoot_pct": None,
             "max_abs_command": list(result.max_abs_command), "failsafe": result.failsafe,
             "diverged": result.diverged, "prediction_rmse": result.prediction_rmse,
             "sim_s": result.sim_s,
             "success_on_estimate": (None if result.estimate_metrics is None
                                     else result.estimate_metrics.success)}
    if result.delay is not None:
        entry["delay_estimate"] = result.delay
    if isinstance(m, metrics.SetpointMetrics):
        entry.update(nrmse=m.nrmse, sse=m.sse, rise_time_s=m.rise_time_s,
                     overshoot_pct=m.overshoot_pct)
    elif isinstance(m, metrics.TrajectoryMetrics):
        entry.update(waypoints_reached=m.waypoints_reached, waypoints_total=m.waypoints_total,
                     cross_track_rms_m=m.cross_track_rms_m)
    elif result.task.is_trajectory:
        entry.update(waypoints_reached=None, waypoints_total=len(result.task.waypoints),
                     cross_track_rms_m=None)
    return entry


def scenario_report(scenario: Scenario, results: list[TaskResult]) -> dict:
    """The whole `--json` object: tasks and their summary (means over successful tasks)."""
    tasks = [task_report(r) for r in results]
    ok = [t for t in tasks if t["success"]]
    wall = sum(r.wall_s for r in results)
    return {
        "scenario": scenario.name, "controller": scenario.controller.kind, "tasks": tasks,
        "summary": {
            "success_rate": len(ok) / len(tasks) if tasks else 0.0,
            "nrmse_mean": _mean(t["nrmse"] for t in ok),
            "sse_mean": _mean(t["sse"] for t in ok),
            "rise_time_s_mean": _mean(t["rise_time_s"] for t in ok),
            "overshoot_pct_mean": _mean(t["overshoot_pct"] for t in ok),
            "sim_speed": sum(r.sim_s for r in results) / wall if wall > 0 else None,
        },
    }
