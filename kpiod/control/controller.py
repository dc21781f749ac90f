"""One `Controller` interface over the named controllers of docs/design.md §3.

    kpio        the paper's chain of PI observer-predictors (eq. 20, propagated innovation) + cascade (eq. 25)
    kpo         the same chain without the integral state d
    pid         the cascade on the measured state, no prediction (the paper's baseline)
    kpio-exact  a PI observer at time k + the exact τ-step re-lifted rollout + cascade

Per tick (docs/architecture.md):

    u_req = controller.step(y, valid, ref, engaged)   # prediction ŷ[k+τ], then the cascade
    ... the actuator maps u_req to what the vehicle can do ...
    controller.commit(u_applied, saturated)           # predictors propagate the applied command

While disengaged the predictors keep running (fed the applied command, e.g. neutral or the
pilot's) and `step` requests neutral; engaging is bumpless (the cascade continues from the
applied command). Gains are designed offline by `kpiod fit` (`control/design.py`), stored in the
model file with the chain's velocity innovation filter β (design meta "velocity_innovation_filter",
0 when absent), and re-checked here — the plain link, and link 1 with the filter's state
(`stability.filtered_loop`): a link that fails the stability check, or is slower than
`max_link_time_constant_s`, refuses the build with the radius in the error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kpiod.config import ControllerConfig
from kpiod.control.cascade import Cascade, CascadeGains
from kpiod.control.chain import ChainPredictor
from kpiod.control.exact import ExactPredictor
from kpiod.control.extended import extended_model
from kpiod.control.latency import LatencyCompensation
from kpiod.control.measured import MeasuredState
from kpiod.control.moving_chain import MovingChain
from kpiod.control.stability import LinkCheck, check_link, filtered_loop

MAX_LINK_TIME_CONSTANT_S = ControllerConfig().max_link_time_constant_s
"""The configuration's default `controller.max_link_time_constant_s` (s)."""

CONTROLLERS = ("kpio", "kpo", "pid", "kpio-exact")


class ControllerBuildError(ValueError):
    """A controller cannot be built as asked (no design for the delay, unstable link, …)."""


@dataclass
class Controller:
    """A predictor (or the measured state) feeding the cascade."""

    name: str
    predictor: object
    cascade: Cascade
    tau_ticks: int
    n: int
    checks: list[LinkCheck] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    latency: LatencyCompensation | None = None
    """Rolls a fresh DVL velocity forward by its age before the predictor sees it (model-based
    controllers; `control/latency.py`)."""

    def __post_init__(self):
        self.command = np.zeros(4)
        """The last requested command u_req (N, N·m), written in place."""

    @property
    def prediction(self) -> np.ndarray:
        """ŷ[k+τ] (8,) used by the cascade at the last step."""
        return self.predictor.prediction

    def reset(self, y, u0=None) -> None:
        """Restart the predictors at the measured state y, history at rest."""
        self.predictor.reset(np.asarray(y, dtype=float), u0)
        self.cascade.reset(u0)
        if self.latency is not None:
            self.latency.reset(y, u0)

    def engage(self, applied=None) -> None:
        """Bumpless engage: the cascade continues from the command currently applied."""
        self.cascade.reset(applied)

    @property
    def max_tau_ticks(self) -> int:
        """The longest delay `set_delay` accepts (the delay it was built for, unless built with
        `max_delay_s`)."""
        return getattr(self.predictor, "max_tau", self.tau_ticks)

    def set_delay(self, tau_ticks: int) -> None:
        """Built with `max_delay_s`: predict `tau_ticks` ahead from the next tick on, over the
        same history (kpio-exact: the observer's state kept; kpio, kpo: link 1 kept, the others
        restarted, `control/moving_chain.py`; the cascade's state kept)."""
        if not hasattr(self.predictor, "set_delay"):
            raise ControllerBuildError(f"{self.name} cannot change its delay (built for one "
                                       f"delay: build it with max_delay_s)")
        self.predictor.set_delay(tau_ticks)
        if self.latency is not None:
            self.latency.set_delay(tau_ticks)
        self.tau_ticks = tau_ticks
        self.n = getattr(self.predictor, "n", self.n)  # a moving chain: the links it runs

    def step(self, y, valid, ref, engaged: bool = True, velocity_age: int = 0) -> np.ndarray:
        """y (8,), valid: the components fresh this tick (the estimator's innovation mask),
        ref (4,), velocity_age: the age (ticks) of a fresh DVL velocity (`Estimator.velocity_age`)."""
        if self.latency is not None:
            y = self.latency.observe(y, bool(valid[4]), velocity_age)
        self.predictor.observe(y, valid)
        if engaged:
            self.cascade.step(ref, self.predictor.prediction, out=self.command)
        else:
            self.command[:] = 0.0
        return self.command

    def commit(self, u_applied, saturated) -> None:
        self.predictor.advance(u_applied)
        self.cascade.commit(u_applied, saturated)
        if self.latency is not None:
            self.latency.advance(u_applied)


def delay_ticks(tau_s: float, dt_s: float) -> tuple[int, str | None]:
    """τ in whole ticks, with a warning when τ/Δt is not whole (it is rounded)."""
    ticks = tau_s / dt_s
    whole = int(round(ticks))
    if abs(ticks - whole) > 1e-6:
        return whole, (f"assumed delay {tau_s} s is {ticks:.3f} ticks at Δt = {dt_s} s: "
                       f"rounded to {whole} ticks ({whole * dt_s:.3f} s)")
    return whole, None


def design_key(name: str, h: int) -> str:
    """Where a link design lives in the model file: arrays `<key>/K`, meta designs[<key>]."""
    return f"{name}/h{h}"


PREFERRED_LINK_TICKS = 5
"""h* for the automatic n: long chains (n ≥ 25) amplify transients link to link by orders of
magnitude and a single long link (n = 1) is slow; h = 5 ticks (0.2 s) balances
(docs/decisions/0014-automatic-link-count.md)."""


def choose_n(name: str, tau_ticks: int, designs: dict) -> int:
    """The automatic rule: among n with τ/n whole, a stored design for h = τ/n and a stable link,
    take the one whose h is closest to PREFERRED_LINK_TICKS; ties go to the smaller radius."""
    best = None
    for n in range(1, tau_ticks + 1):
        if tau_ticks % n:
            continue
        meta = designs.get(design_key(name, tau_ticks // n))
        if meta is None or not meta["radius"] < 1.0:
            continue
        rank = (abs(tau_ticks // n - PREFERRED_LINK_TICKS), meta["radius"])
        if best is None or rank < best[1]:
            best = (n, rank)
    if best is None:
        raise ControllerBuildError(
            f"{name}: no stored gain design for any h = τ/n with τ = {tau_ticks} ticks; "
            f"stored: {sorted(k for k in designs if k.startswith(name + '/'))}")
    return best[0]


def build_controller(name: str, model_file, cascade_gains: CascadeGains, tau_s: float, *,
                     n: int | None = None, dt_s: float | None = None,
                     max_link_time_constant_s: float = MAX_LINK_TIME_CONSTANT_S,
                     compensate_latency: bool = True,
                     max_delay_s: float | None = None) -> Controller:
    """Build a named controller from a loaded model file (`kpiod.model.modelfile.ModelFile`).

    kpio and kpo run the propagated innovation (`control/chain.py`) with the design stored under
    "<name>/propagated/h<h>"; kpio-exact the h = 0 observer stored under "kpio-exact/h0".
    `compensate_latency`: roll each fresh DVL velocity forward by its age through the model
    (`control/latency.py`; the default). `max_delay_s`: keep the history and the rollouts for
    delays up to this, so that `Controller.set_delay` can change τ in the loop
    (`controller.assumed_delay_s = "auto"`, `control/auto_delay.py`); kpio and kpo then run a
    `MovingChain` (links of the preferred length, the last one shorter; no fixed n)."""
    if name not in CONTROLLERS:
        raise ControllerBuildError(f"unknown controller {name!r}; choose one of {CONTROLLERS}")
    model = model_file.model if model_file is not None else None
    dt = dt_s if dt_s is not None else (model.dt_s if model is not None else None)
    if dt is None:
        raise ControllerBuildError("the loop period is unknown (no model and no dt_s)")
    tau, warning = delay_ticks(tau_s, dt)
    notes = [warning] if warning else []
    max_tau = None if max_delay_s is None else delay_ticks(max_delay_s, dt)[0]
    if max_tau is not None and name == "pid":
        raise ControllerBuildError("pid has no delay to change")
    cascade = Cascade(cascade_gains, dt)
    if name == "pid":
        return Controller(name, MeasuredState(), cascade, tau, 1, notes=notes)
    if model is None:
        raise ControllerBuildError(f"{name} needs a model file")
    designs = model_file.extra_meta.get("designs", {})
    chain = name != "kpio-exact"
    stored = f"{name}/propagated" if chain else name
    integral = name != "kpo"
    moving = chain and max_tau is not None
    if moving:  # links of h = the preferred length, the last one 1 … h (control/moving_chain.py)
        if n is not None:
            raise ControllerBuildError(f"{name}: a delay that moves has no fixed n")
        if not 1 <= tau <= max_tau:
            raise ControllerBuildError(f"{name}: τ = {tau} ticks outside [1, {max_tau}]")
        h = moving_link_ticks(stored, designs)
        lengths = range(1, h + 1)
        n = -(-tau // h)
    elif not chain:
        n, h = 1, 0
        lengths = (0,)
    elif n is None:
        n = choose_n(stored, tau, designs)
        h = tau // n
        lengths = (h,)
    else:
        if n < 1 or tau % n:
            raise ControllerBuildError(f"{name}: n = {n} does not divide τ = {tau} ticks")
        h = tau // n
        lengths = (h,)
    links = {r: _checked_link(name, model, model_file, designs, stored, r, tau, n, chain, integral,
                              dt, max_link_time_constant_s) for r in lengths}
    link = links[h]
    relift, beta, shared = link.relift, link.beta, link.shared and (moving or n > 1)
    if any((other.relift, other.beta, other.shared) != (relift, beta, link.shared)
           for other in links.values()):
        raise ControllerBuildError(f"{name}: the stored designs for h = 1 … {h} differ in "
                                   f"re-lifting, velocity innovation filter or discrepancy")
    checks = [c for other in links.values() for c in other.checks(shared)]
    check = max(checks, key=lambda c: c.radius)
    form = "propagated innovation" if chain else "PI observer at time k"
    if shared:
        form += ", one discrepancy"
    try:
        if moving:
            predictor = MovingChain(model, {r: other.K_full for r, other in links.items()}, h,
                                    tau, max_tau, integral=integral, relift=relift,
                                    velocity_innovation_filter=beta, shared_discrepancy=shared)
            form += f", moving delay 1 … {max_tau} ticks"
        elif chain:
            predictor = ChainPredictor(model, link.K_full, tau, n, integral=integral,
                                       relift=relift, velocity_innovation_filter=beta,
                                       shared_discrepancy=shared)
        else:
            predictor = ExactPredictor(model, link.K_full, tau, integral=True, relift=relift,
                                       max_tau_ticks=max_tau)
    except ValueError as err:
        raise ControllerBuildError(str(err)) from err
    notes.append(f"{name}: n = {n}, h = {h} ticks, {form}, link radius "
                 f"{check.radius:.4f}, slowest time constant {check.time_constant_s:.2f} s, "
                 f"relift = {relift}, velocity innovation filter β = {beta}")
    latency = (LatencyCompensation(model, tau, max_tau_ticks=max_tau) if compensate_latency
               else None)
    return Controller(name, predictor, cascade, tau, n, checks=checks, notes=notes, latency=latency)


def moving_link_ticks(stored: str, designs: dict) -> int:
    """The link length h of a moving chain (`control/moving_chain.py`): PREFERRED_LINK_TICKS,
    or the longest shorter one, with a stable stored design for every length 1 … h."""
    h = 0
    while h < PREFERRED_LINK_TICKS and (designs.get(design_key(stored, h + 1)) or {}).get(
            "radius", 1.0) < 1.0:
        h += 1
    if h == 0:
        raise ControllerBuildError(f"{stored}: no stable stored design for h = 1 tick; a delay "
                                   f"that moves needs one for every link length 1 … h")
    return h


@dataclass
class _Link:
    """A stored link design, loaded and checked (`_checked_link`)."""

    K_full: np.ndarray
    relift: bool
    beta: float
    shared: bool
    plain_check: LinkCheck
    z_check: LinkCheck | None
    filtered_check: LinkCheck | None

    def checks(self, shared: bool) -> list[LinkCheck]:
        return [c for c in (self.plain_check, self.z_check if shared else None,
                            self.filtered_check) if c is not None]


def _checked_link(name: str, model, model_file, designs: dict, stored: str, h: int, tau: int,
                  n: int, chain: bool, integral: bool, dt: float,
                  max_link_time_constant_s: float) -> _Link:
    """The design stored for links of h ticks, checked: the plain link (links 2…n), with one
    discrepancy the proportional loop of their z (d being link 1's), with β > 0 link 1 with
    the filter's state."""
    key = design_key(stored, h)
    meta = designs.get(key)
    if meta is None:
        raise ControllerBuildError(f"{name}: the model file has no gain design for h = {h} ticks "
                                   f"(τ = {tau}, n = {n}); run `kpiod fit`, which designs them")
    K_design = model_file.extra_arrays[key + "/K"]
    relift = bool(meta["relift"])
    ext = extended_model(model, relift=relift, integral=integral,
                         propagated_h=h if chain else None)
    if K_design.shape != (ext.size, 8):
        raise ControllerBuildError(f"{key}: stored gain has shape {K_design.shape}, the model "
                                   f"needs ({ext.size}, 8)")
    beta = float(meta.get("velocity_innovation_filter", 0.0)) if chain else 0.0
    shared = bool(meta.get("shared_discrepancy", False)) and chain and integral
    form = "propagated innovation" if chain else "PI observer at time k"
    if shared:
        form += ", one discrepancy"
    what = f"{name} (n = {n}, h = {h}, {form}"
    try:
        plain = check_link(ext.A, K_design @ ext.C, dt, max_link_time_constant_s, what + ")")
        z_check = filtered = None
        if shared:
            nz = ext.size - 8
            z_check = check_link(ext.A[:nz, :nz], K_design[:nz] @ ext.C[:, :nz], dt,
                                 max_link_time_constant_s, what + ", links 2…n)")
        if beta:
            filtered = check_link(*filtered_loop(ext.A, K_design, ext.C, beta), dt,
                                  max_link_time_constant_s,
                                  what + f", link 1 with velocity innovation filter β = {beta})")
    except ValueError as err:
        raise ControllerBuildError(str(err)) from err
    return _Link(model_file.extra_arrays[key + "/K_full"], relift, beta, shared, plain, z_check,
                 filtered)
