"""`controller.assumed_delay_s = "auto"`: the controller's delay follows the online estimate.

The estimator (`control/delay_estimator.py`) runs beside the controller on every tick, fed what
the controller is fed, engaged or not: the measurement, the innovation mask and the DVL
velocity's age (`DelayEstimator.observe`, in `step`), then the command applied
(`DelayEstimator.advance`, in `commit`). The controller is built for the longest delay of the
search range (`build_controller(max_delay_s=…)`), and `Controller.set_delay(d)` makes it predict
d ticks ahead from the next tick on, from designs made at start-up, without one controller per
delay:

    kpio, kpo    a `MovingChain` (`control/moving_chain.py`): ⌈d/h⌉ links of the stored
                 design's h ticks, the last one shorter with the design for its length; the
                 links after it idle. At a switch link 1 and d are kept, links 2 … n restart
                 at their propagated references over the new delay's commands.
    kpio-exact   the observer fed u[k−d], the rollout over the last d − 1 commands: its gain
                 (the h = 0 observer) does not depend on τ, and the rollout of a shorter delay
                 is the last steps of the longest one (`ReliftedRollout.start_at`).

The delay the controller runs (`running_ticks`):

    searching   no estimate yet: the initial delay (`initial_ticks`, the conservative design)
    following   the estimate τ̂ (confident, or a challenger being weighed: the estimate stands
                until the estimator decides otherwise — its hysteresis and dwell)
    fault       τ̂ on a bound of the range (`DelayEstimator.fault`): the bound, reported

(an estimate of 0 ticks runs 1 tick: every predictor built for a delay predicts at least one
tick ahead). The switch is taken at the end of a tick (after `commit`), so a tick's prediction
and its commit see one delay. Bumpless: the history is the command actually applied (kept for
the longest delay, so it holds every candidate's commands), the predictors' estimates carry
over as above and the cascade's states are kept; the observer's discrepancy d is kept or
cleared by `keep_d` (docs/decisions/0043-auto-delay.md). A switch changes the prediction only:
the command still goes through the cascade's rate and force limits and the daemon's command
limiter, so it never exceeds them. `switch` holds (from, to) ticks on the tick a switch was
taken, for the caller's event. Nothing is allocated per tick.
"""

from __future__ import annotations

import math

from kpiod.control.controller import (
    MAX_LINK_TIME_CONSTANT_S,
    Controller,
    ControllerBuildError,
    build_controller,
)
from kpiod.control.delay_estimator import AxisModel, DelayEstimator, DelaySearch

SEARCHING, FOLLOWING, FAULT = "searching", "following", "fault"
AUTO_CONTROLLERS = ("kpio", "kpo", "kpio-exact")
"""The controllers whose delay can follow the estimate."""
ESTIMATOR_MEMORY_S = {"kpio": 16.0, "kpo": 16.0, "kpio-exact": DelaySearch().memory_s}
"""The estimator's memory (s) with each controller: a chain's commands change more smoothly than
kpio-exact's, so each second brings less evidence between the candidates, and over 8 s it did
not reach the decision's margin on half of the Table-2 tasks (docs/decisions/
0044-kpio-follows-auto.md)."""


ESTIMATOR_MARGIN_LL = {"kpio": 14.0, "kpo": 14.0, "kpio-exact": DelaySearch().margin_ll}
"""The log-likelihood lead (over 16 s with a chain) a challenger needs before the estimate moves
to it: with 20 one of the 52 tests at τ = 4 s (x+4) locked only after 43 s; 14 decided every
replayed run within 8.7 s with no wrong decision (docs/decisions/0046-chain-margin.md)."""


def delay_search(kind: str, min_s: float, max_s: float) -> DelaySearch:
    """The estimator's settings for "auto" with controller `kind` over [min_s, max_s] s."""
    return DelaySearch(min_s=min_s, max_s=max_s, memory_s=ESTIMATOR_MEMORY_S[kind],
                       margin_ll=ESTIMATOR_MARGIN_LL[kind])


class AutoDelayController:
    """A `Controller` (same per-tick interface) whose delay follows a `DelayEstimator`.

    controller: kpio, kpo or kpio-exact built with `max_delay_s` ≥ the estimator's longest
    candidate;
    initial_ticks: the delay run until the first estimate (within the estimator's range);
    keep_d: carry the observer's discrepancy over a switch (else it restarts at 0)."""

    def __init__(self, controller: Controller, estimator: DelayEstimator, initial_ticks: int, *,
                 keep_d: bool = True) -> None:
        if controller.max_tau_ticks < estimator.max_ticks:
            raise ControllerBuildError(
                f"{controller.name} keeps {controller.max_tau_ticks} ticks of history, the "
                f"delay search reaches {estimator.max_ticks}")
        if not estimator.min_ticks <= initial_ticks <= estimator.max_ticks:
            raise ControllerBuildError(
                f"initial delay {initial_ticks} ticks outside the search range "
                f"[{estimator.min_ticks}, {estimator.max_ticks}]")
        self.controller, self.estimator = controller, estimator
        self.initial_ticks = int(initial_ticks)
        self.keep_d = keep_d
        self.name = controller.name
        self.notes = [*controller.notes,
                      f"delay auto: searched over [{estimator.min_ticks}, {estimator.max_ticks}] "
                      f"ticks, {self.initial_ticks} until the first estimate"]
        self.switch: tuple[int, int] | None = None
        """(from, to) delay in ticks on the tick a switch was taken, else None."""
        self.switches = 0
        """Switches of the running delay since the last reset."""
        controller.set_delay(self.initial_ticks)

    # --- the Controller interface ---------------------------------------------------------
    @property
    def tau_ticks(self) -> int:
        """The delay the controller runs now (ticks)."""
        return self.controller.tau_ticks

    @property
    def max_tau_ticks(self) -> int:
        """The longest delay searched: the history kept (and advanced over skipped ticks)."""
        return self.estimator.max_ticks

    @property
    def n(self) -> int:
        return self.controller.n

    @property
    def command(self):
        return self.controller.command

    @property
    def prediction(self):
        return self.controller.prediction

    @property
    def cascade(self):
        return self.controller.cascade

    def reset(self, y, u0=None) -> None:
        """Restart the predictors and the estimator (everything it learnt is forgotten: a
        reset follows a fault or a change of the command path) at the initial delay."""
        self.estimator.reset(y, u0)
        self.controller.set_delay(self.initial_ticks)
        self.controller.reset(y, u0)
        self.switch, self.switches = None, 0

    def engage(self, applied=None) -> None:
        self.controller.engage(applied)

    def step(self, y, valid, ref, engaged: bool = True, velocity_age: int = 0):
        self.switch = None
        self.estimator.observe(y, valid, velocity_age)
        return self.controller.step(y, valid, ref, engaged, velocity_age)

    def commit(self, u_applied, saturated) -> None:
        self.controller.commit(u_applied, saturated)
        self.estimator.advance(u_applied)
        target = self.running_target()
        if target != self.controller.tau_ticks:
            self.switch = (self.controller.tau_ticks, target)
            self.switches += 1
            self.controller.set_delay(target)
            if not self.keep_d and self.controller.predictor.d is not None:
                self.controller.predictor.d[...] = 0.0

    # --- the delay --------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        est = self.estimator
        if est.estimate_ticks is None:
            return SEARCHING
        return FAULT if est.fault is not None else FOLLOWING

    def running_target(self) -> int:
        """The delay the controller should run (ticks): the module docstring's table."""
        estimate = self.estimator.estimate_ticks
        return self.initial_ticks if estimate is None else max(estimate, 1)

    def switch_event(self) -> dict:
        """The fields of the daemon's `delay_switch` event for this tick's switch (s)."""
        est, dt = self.estimator, self.estimator.dt_s
        before, after = self.switch or (self.controller.tau_ticks, self.controller.tau_ticks)
        return {"from_s": before * dt, "to_s": after * dt, "state": self.mode,
                "confidence": est.confidence, "fault": est.fault}

    def telemetry(self) -> tuple[tuple[str, float], ...]:
        """NAMED_VALUE_FLOAT name and value: KP_TAU the estimate (s, NaN before the first),
        KP_TAUC its confidence ([0, 1]), KP_TAUOK confident (0/1)."""
        est = self.estimator
        return (("KP_TAU", math.nan if est.estimate_s is None else est.estimate_s),
                ("KP_TAUC", est.confidence), ("KP_TAUOK", float(est.confident)))

    def summary(self, out) -> None:
        """The recording's τ (the delay run), τ̂ (NaN before the first) and confidence, s, into
        out (3,)."""
        est = self.estimator
        out[0] = self.controller.tau_ticks * est.dt_s
        out[1] = math.nan if est.estimate_s is None else est.estimate_s
        out[2] = est.confidence

    def status(self) -> dict:
        """`ctl status`'s "delay" (plain JSON types; seconds, log-likelihood units)."""
        est, dt = self.estimator, self.estimator.dt_s
        return {"mode": "auto", "state": self.mode,
                "running_s": self.controller.tau_ticks * dt,
                "estimate_s": est.estimate_s, "confident": est.confident,
                "confidence": est.confidence, "fault": est.fault,
                "leader_s": est.leader * dt, "lead_ll": _finite(est.lead_ll),
                "excitation": est.excitation, "switches": self.switches,
                "range_s": [est.min_ticks * dt, est.max_ticks * dt]}


def build_auto_controller(model_file, cascade_gains, search: DelaySearch, command_scale,
                          dt_s: float, initial_s: float, *, kind: str = "kpio",
                          max_link_time_constant_s: float = MAX_LINK_TIME_CONSTANT_S,
                          keep_d: bool = True) -> AutoDelayController:
    """`kind` (kpio, kpo or kpio-exact) for every delay of `search` and its estimator
    (`AxisModel.identify` on the model file's model, ~0.15 s). command_scale (4,): the
    actuator's largest force per axis."""
    if model_file is None:
        raise ControllerBuildError("a delay estimated online needs a model file")
    if kind not in AUTO_CONTROLLERS:
        raise ControllerBuildError(f'"auto" runs one of {AUTO_CONTROLLERS}, not {kind!r}')
    controller = build_controller(kind, model_file, cascade_gains, initial_s, dt_s=dt_s,
                                  max_link_time_constant_s=max_link_time_constant_s,
                                  max_delay_s=search.max_s)
    try:
        estimator = DelayEstimator(AxisModel.identify(model_file.model, command_scale),
                                   command_scale, dt_s, search)
    except ValueError as err:
        raise ControllerBuildError(str(err)) from err
    return AutoDelayController(controller, estimator, controller.tau_ticks, keep_d=keep_d)


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
