"""The tick orchestrator: `Core` builds every stage from the configuration and runs them in
order, once per tick (docs/architecture.md, "The daemon's pure core"):

    core = Core(config, model_file)          # builds everything; allocates all arrays
    tx, events = core.step(tick, now_ns, rx) # pure: no I/O, no clock, no logging

One tick: lifecycle signals (`rx.signal`, `rx.fault`) → inputs (core/inputs.py: DVL and MAVLink
decoded, trusted or refused, into the estimator) → estimator y[k] → safety (conditions, failsafe
state) → the commands of the ground station (COMMAND_LONG to the daemon's component of the
vehicle, run as the control-socket commands of `DAEMON_COMMANDS` and answered with COMMAND_ACK,
a refusal also with a STATUSTEXT saying what would let it through) and the control-socket
lines (core/ctl.py) → the command (core/command.py: set-point, controller,
limits, actuator, injected delay) → outputs (core/outputs.py) → summaries (core/summaries.py).

The identification flight (`identify`, `ctl identify` and COMMAND_LONG MAV_CMD_USER_3 alike):
only from NOMINAL; it holds the pose of now and excites around it (core/command.py,
kpiod/control/identification.py); goto, missions and live set-points wait for its end.

The one engage path (`engage`), for the control socket and the topside alike: refused while
shutting down, with a latched internal fault, during the start-up sequence, before the first
complete measurement and until the predictors' history is full (τ ticks after their reset);
then the safety state machine decides, and an engage from a disengaged state holds the measured
pose. Every refusal names its reason and, in parentheses, what would let it through.

Internal faults: `rx.fault` (the shell caught an exception out of the previous step, the
recorder or a link, and sent its own release sequence) puts the core in RELEASE, reason
"internal_fault", latched: engage is refused, from the control socket and the topside, until
a control-socket `reset` (docs/daemon.md, "Internal faults").

Start: neutral on ch1–6 for `neutral_ticks`, then release (0) for `release_ticks`, before any
other frame; engaging is refused until then. Shutdown (`rx.signal == "term"`): disengage, the
same neutral-then-release sequence, then `tx.done = True`. The same sequence follows every
disengage.

The core never reads a clock: every period is counted in ticks (`now_ns` is not used for
logic, so a replay with the same ticks and bytes reproduces tx byte for byte).
"""

from __future__ import annotations

import math

from kpiod import RATE_HZ
from kpiod.config import Config, ticks
from kpiod.control.actuator import RcActuator
from kpiod.control.auto_delay import AutoDelayController, build_auto_controller, delay_search
from kpiod.control.cascade import cascade_gains
from kpiod.control.controller import ControllerBuildError, build_controller
from kpiod.control.identification import axes_from_mask
from kpiod.control.thrusters import ThrusterAllocator
from kpiod.core.command import CommandStage
from kpiod.core.contract import CoreBuildError, Rx, Tx
from kpiod.core.ctl import ControlSocket, CtlError
from kpiod.core.inputs import Inputs
from kpiod.core.outputs import Outputs, Overrides
from kpiod.core.summaries import Summary
from kpiod.estimator import Estimator
from kpiod.frames import PSI, X, Y, Z, wrap
from kpiod.protocol.mavlink import DAEMON_COMMANDS, mavlink2
from kpiod.safety import CAUSES, ENGAGED, STATE_CODE, Safety, State
from kpiod.setpoint import SetpointSource

_CAUSE_NAMES = frozenset(reason for reason, _ in CAUSES)


class Core:
    """Builds every stage from the configuration and a loaded model file (`ModelFile`, or None
    for the `pid` controller); see the module docstring. With `autopilot.signing_key_file` set,
    `signing_key` (32 bytes) and `signing_start` (the MAVLink2 signing timestamp of tick 0,
    10 µs units since 2015) must be given: inbound frames are verified with them.
    `kept_surface_hpa` is a surface pressure kept from an earlier run (the shell's state file;
    docs/decisions/0340): reused when this run starts under water.

    `controller` replaces the one the configuration names by an object with the same per-tick
    interface (`kpiod.control.controller.Controller`); only the simulator's oracle uses it."""

    def __init__(self, config: Config, model_file, *, signing_key: bytes | None = None,
                 signing_start: int = 0, controller=None,
                 kept_surface_hpa: float | None = None) -> None:
        self.config = config
        rate = RATE_HZ
        self.dt = 1.0 / rate
        thrusters = None
        if config.autopilot.output == "can":
            if ticks(config.delay.delay_s, rate):
                raise CoreBuildError("delay.delay_s > 0 is not available with autopilot.output "
                                     "= 'can' (the injected delay holds sticks, not thruster "
                                     "outputs); use 'rc_override' to inject a delay")
            thrusters = ThrusterAllocator(roll_pitch_kp=config.can.roll_pitch_kp_nm_per_rad)
        self.controller = controller if controller is not None else self._build_controller(
            model_file)
        self.notes = list(self.controller.notes)
        self.auto_delay = (self.controller if isinstance(self.controller, AutoDelayController)
                           else None)
        """The controller when `assumed_delay_s = "auto"` (its delay follows the estimate)."""
        self.estimator = Estimator(config, kept_surface_hpa)
        self.safety = Safety(config)
        self.setpoint = SetpointSource(config.safety, rate, config.mission)
        self.inputs = Inputs(config, self.estimator, self.goto, self.dt,
                             signing_key=signing_key, signing_start=signing_start)
        self.command = CommandStage(config, self.controller, self.estimator, self.safety,
                                    self.setpoint, self.inputs, thrusters)
        self.ctl = ControlSocket(self)
        self.outputs = Outputs(config, self.dt)
        self._summary = Summary()
        self.summary = self._summary.values
        """This tick's summary, float64 (little-endian, as recorded), named by
        `SUMMARY_FIELDS`."""
        self.summary_parts = self._summary.parts
        """`SUMMARY_PARTS` name → the view of `summary` holding its fields."""
        self.tick = 0
        """The tick being (or last) stepped."""
        self.commands = 0
        """COMMAND_LONGs answered."""
        self._last_tick: int | None = None
        self._stopping = False
        self._done = False
        self.fault: dict | None = None
        """The latched internal fault until `reset`: {"tick" (the one it was latched, after
        the faulted tick), "error"} from `Rx.fault`."""
        self.fault_injection: BaseException | None = None
        """Tests only (tests/test_loop_failsafe.py): an exception the next `step` raises, once,
        between its command and output stages — the core's state advanced, nothing sent."""

    def _build_controller(self, model_file):
        config = self.config
        if model_file is not None:
            model = model_file.model
            if abs(model.dt_s - self.dt) > 1e-9:
                raise CoreBuildError(f"the model's Δt = {model.dt_s} s differs from the loop's "
                                     f"{self.dt} s ({RATE_HZ:g} Hz)")
            if model.metadata.get("training_source") == "sim" and \
                    not config.controller.allow_sim_model:
                raise CoreBuildError("the model was fitted on simulated data (training_source = "
                                     "'sim'); refit on the vehicle, or set "
                                     "controller.allow_sim_model = true for a simulator")
        c = config.controller
        try:
            if c.assumed_delay_s == "auto" and c.kind != "pid":
                return build_auto_controller(
                    model_file, cascade_gains(config),
                    delay_search(c.kind, c.delay_min_s, c.delay_max_s),
                    RcActuator(config.autopilot.mode).force_max, self.dt, c.delay_initial_s,
                    kind=c.kind, max_link_time_constant_s=c.max_link_time_constant_s)
            return build_controller(
                c.kind, model_file, cascade_gains(config),
                0.0 if c.assumed_delay_s == "auto" else c.assumed_delay_s,
                n=c.n_predictors or None, dt_s=self.dt,
                max_link_time_constant_s=c.max_link_time_constant_s)
        except (ControllerBuildError, ValueError, KeyError) as err:
            raise CoreBuildError(f"controller {c.kind!r}: {err}") from err

    # --- what the other stages read -------------------------------------------------------------
    @property
    def u_req(self):
        """The command asked for this tick (controller or failsafe; N, N·m)."""
        return self.command.u_req

    @property
    def u_cmd(self):
        """u_req after the safety limits, given to the actuator (N, N·m)."""
        return self.command.u_cmd

    @property
    def u_applied(self):
        """The command applied this tick (N, N·m): the actuator's, or the pilot's as the
        autopilot reports it."""
        return self.command.u_applied

    @property
    def counters(self) -> dict[str, int]:
        """Inputs refused or taken, by kind (the `status` counters)."""
        c = self.inputs.counters
        return {"strangers": c["strangers"], "competing_pilot": c["competing_pilot"],
                "pilot_centred": c["pilot_centred"],
                "ctl_errors": self.ctl.errors, "commands": self.commands,
                "setpoints": c["setpoints"], "signature_refused": c["signature_refused"]}

    def status(self) -> dict:
        """The state a `kpiod ctl status` shows (plain JSON types)."""
        return self.ctl.status()

    # --- the tick -------------------------------------------------------------------------------
    def step(self, tick: int, now_ns: int, rx: Rx) -> tuple[Tx, list[dict]]:
        tx, events = Tx(), []
        if self._done:
            tx.done = True
            return tx, events
        self.tick = tick
        missed = 0 if self._last_tick is None else tick - self._last_tick - 1
        self._last_tick = tick
        if rx.signal == "term" and not self._stopping:
            self._stopping = True
            events.append({"event": "shutdown", "tick": tick})
            self.safety.disengage(tick, "shutdown", events)
            self.outputs.overrides.restart()
        if rx.fault is not None:
            self.fault = {"tick": tick, "error": rx.fault[:200]}
            self.safety.release(tick, "internal_fault", events)
        self.inputs.feed(tick, rx, events)
        est, command = self.estimator, self.command
        est.update(tick)
        if command.predictor_reset_tick is None and est.all_valid:
            command.reset_predictors(tick)
        if missed > 0:
            command.advance_missed(missed)

        transition = self.safety.update(tick, self.inputs.conditions(tick, rx.late), events)
        if transition is not None and transition["to"] == State.HOLD.value:
            self.setpoint.hold(est.y[0:4])
        for command_id, source, from_topside, params in self.inputs.requests:
            self._command_request(tick, command_id, source, from_topside, params, tx, events)
        self.inputs.requests.clear()
        for line in rx.ctl:
            tx.ctl.append(self.ctl.reply(tick, line, events))

        command.step(tick, events)
        if self.safety.state in ENGAGED:
            self.outputs.overrides.command()
        else:
            self.outputs.overrides.stop()
        if self.fault_injection is not None:
            error, self.fault_injection = self.fault_injection, None
            raise error
        self._send(tick, tx, events)
        if self._stopping and self.outputs.overrides.phase == Overrides.SILENT:
            self._done = tx.done = True
            events.append({"event": "done", "tick": tick})
        self._summary.fill(tick, STATE_CODE[self.safety.state], self.safety.engaged,
                           self.inputs.armed, rx.late, est.y, est.valid, self.setpoint.ref,
                           command.u_req, command.u_applied, command.sticks_out, command.u_cmd,
                           self.controller.prediction)
        if self.auto_delay is not None:
            self.auto_delay.summary(self._summary.delay)
        else:
            self._summary.fixed_delay(self.controller.tau_ticks * self.dt)
        return tx, events

    def _send(self, tick: int, tx: Tx, events: list) -> None:
        inputs, est = self.inputs, self.estimator

        def errors() -> int:
            return (est.rejected + sum(inputs.dvl_decoder.stats.errors.values())
                    + inputs.bad_frames)

        self.outputs.send(tick, tx, events, sticks_out=self.command.sticks_out,
                          motor_outputs=self.command.outputs, armed=inputs.armed,
                          stopping=self._stopping, state_code=STATE_CODE[self.safety.state],
                          engaged=self.safety.engaged, errors=errors,
                          tracking_errors=self._tracking_errors,
                          pilot_stream=inputs.pilot_stream_fresh(tick),
                          delay=None if self.auto_delay is None else self.auto_delay.telemetry)

    def _tracking_errors(self) -> tuple[float, float, float, float]:
        """Reference − estimate of x, y, z (m) and ψ (rad, wrapped) while engaged (as `kpiod
        web` shows it); NaN while not engaged or where the component is not measured."""
        est, ref, engaged = self.estimator, self.setpoint.ref, self.safety.engaged
        return tuple(
            ((wrap(float(ref[i] - est.y[i])) if i == PSI else float(ref[i] - est.y[i]))
             if engaged and est.valid[i] else math.nan) for i in (X, Y, Z, PSI))

    # --- engaging and set-points, for the control socket and the topside -----------------------
    def engage(self, tick: int, events: list) -> str | None:
        """Engage unless something refuses it; returns the refusal: its reason and, in
        parentheses, what would let it through."""
        if self._stopping:
            return "shutting down (start the daemon again)"
        if self.fault is not None:
            return (f"internal fault at tick {self.fault['tick']} latched "
                    "(kpiod ctl reset clears it)")
        if not self.outputs.started:
            s = self.config.safety
            return (f"starting (wait for the start-up neutral and release, "
                    f"{(s.neutral_ticks + s.release_ticks) * self.dt:g} s)")
        reset_tick = self.command.predictor_reset_tick
        if reset_tick is None:
            return ("settling: no complete measurement yet (every value of status 'valid' "
                    "true: DVL bottom lock, ATTITUDE, depth)")
        if tick - reset_tick < self.controller.tau_ticks:
            return (f"settling: predictor history not yet full (wait "
                    f"{self.controller.tau_ticks * self.dt:g} s of complete measurements)")
        was = self.safety.state
        reason = self.safety.request_engage(tick, events)
        if reason is None and was not in ENGAGED:
            self.setpoint.hold(self.estimator.y[0:4])
            self.controller.engage(self.command.u_applied)
        if reason in _CAUSE_NAMES:
            return f"{reason} ({self.safety.what_clears(reason)})"
        return reason

    def identify(self, tick: int, duration_s: float, axes: list[bool], events: list) -> str | None:
        """Start an identification flight holding the pose of now (the control socket's and
        the topside's one path); returns the reason of a refusal, with what would let it
        through."""
        if self.safety.state != State.NOMINAL:
            return (f"needs NOMINAL, the state is {self.safety.state.value}"
                    + (" (kpiod ctl engage first)" if not self.safety.engaged else ""))
        identification, est = self.command.identification, self.estimator
        if identification.active:
            return "an identification is running (kpiod ctl hold ends it)"
        problem = identification.refusal(duration_s, axes, est.y, est.valid)
        if problem:
            return problem
        self.setpoint.hold(est.y[0:4])
        identification.start(tick, duration_s, axes, est.y, events)
        return None

    def goto(self, x: float, y: float, z: float, yaw: float | None) -> str | None:
        """Step the set-point to (x, y, z m, yaw rad; mission frame; yaw None: keep the
        target's); returns the reason of a refusal and what would let it through."""
        if not self.safety.engaged:
            return "not engaged (engage first)"
        if self.command.identification.active:
            return "an identification is running (kpiod ctl hold ends it)"
        if self.safety.state == State.HOLD:
            return f"in HOLD ({self.safety.reason}: wait until it clears)"
        if self.safety.state == State.SURFACE:
            return "in SURFACE (disengage, then engage again)"
        return self.setpoint.goto(x, y, z, self.setpoint.target[3] if yaw is None else yaw)

    def clear_fault(self, tick: int, events: list) -> dict | None:
        """The control socket's `reset`: clear a latched internal fault (returned; None if
        there was none); RELEASE goes to IDLE, so engage works again."""
        cleared, self.fault = self.fault, None
        if cleared is not None:
            events.append({"event": "fault_reset", "tick": tick, "fault_tick": cleared["tick"]})
            if self.safety.state == State.RELEASE:
                self.safety.disengage(tick, "reset", events)
        return cleared

    def _command_request(self, tick: int, command: int, source: tuple[int, int],
                         from_topside: bool, params: tuple[float, float], tx: Tx,
                         events: list) -> None:
        """A COMMAND_LONG to the daemon: from the ground station, the control-socket command
        `DAEMON_COMMANDS` names; answered with a COMMAND_ACK to the sender — ACCEPTED,
        TEMPORARILY_REJECTED (with a STATUSTEXT: why, and what would let it through), DENIED
        for anyone but the ground station, UNSUPPORTED for another command id
        (docs/decisions/0341)."""
        self.commands += 1
        name = DAEMON_COMMANDS.get(command)
        problem = None
        if name is None:
            result = mavlink2.MAV_RESULT_UNSUPPORTED
        elif not from_topside:
            top = self.config.topside
            result = mavlink2.MAV_RESULT_DENIED
            problem = (f"{name} refused: commands only from the ground station, sysid "
                       f"{top.system_id}"
                       + (f" compid {top.component_id}" if top.component_id else "")
                       + " (topside.system_id)")
        else:
            try:
                if name == "identify":
                    self._identify_command(tick, params, events)
                else:
                    self.ctl.command(tick, name, {}, events, source="mavlink")
                result = mavlink2.MAV_RESULT_ACCEPTED
            except CtlError as err:
                result, problem = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, str(err)
                if not problem.startswith(f"{name} refused"):
                    problem = f"{name} refused: {problem}"
        events.append({"event": "command", "tick": tick, "cmd": name or command,
                       "ok": result == mavlink2.MAV_RESULT_ACCEPTED, "sysid": source[0],
                       "compid": source[1], **({"error": problem} if problem else {})})
        tx.autopilot.append(self.outputs.command_ack(command, result, source))
        if problem is not None:
            self.outputs.refusal(tick, f"kpiod {problem}", tx)

    def _identify_command(self, tick: int, params: tuple[float, float], events: list) -> None:
        """MAV_CMD_USER_3: param1 the duration (s), param2 the axis mask (1 surge, 2 sway,
        4 heave, 8 yaw; 0 or out of range: all); CtlError with the refusal."""
        duration_s, mask = params
        mask = int(mask) if math.isfinite(mask) and 0 <= mask < 16 else 0
        reason = self.identify(tick, float(duration_s), axes_from_mask(mask), events)
        if reason is not None:
            events.append({"event": "identify_refused", "tick": tick, "reason": reason,
                           "source": "mavlink"})
            raise CtlError(f"identify refused: {reason}")
