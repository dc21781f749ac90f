"""The predictors' fast forms compute what their plain forms compute.

Every predictor form (kpio and kpo, n from 1 to 50, re-lifted or not, per-link gains, one
discrepancy for the whole chain, kpio-exact at τ = 50 and τ = 0, the moving chain of "auto"
across four switches of its delay; on the shipped model with its stored gains and velocity
innovation filter, and on the bench's paper-sized model) is run over 300 ticks of one scene next
to `PlainChain` / `PlainMovingChain` / `PlainExact` below: eq. 20 and the exact rollout
written link by link and step by step with `KoopmanModel.step` and `Observables.lift`, in the
order the docstrings of kpiod/control/chain.py, moving_chain.py, exact.py and batch.py give,
with no batching, ring buffers or product forms. ŷ[k+τ] must agree per output component
within RTOL of that component's largest magnitude in the case.

RTOL = 1e-10. Both forms are the same arithmetic in another order, so they differ by round-off
carried through 300 ticks: measured ≤ 6.4e-14 (the delayed form, since removed, at n = 10; ≤
1.3e-14 for every other form, the moving chains included), and a 1e-15 relative perturbation of
the measurements moves the fast form's predictions by ≤ 4.9e-14. RTOL is 1500× the worst
measured difference; a wrong term or a misplaced command moves predictions by 1e-4 and more. The
scene: yaw turning through ±π (measured wrapped), varying commands, DVL dropouts.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from kpiod.commands.bench import paper_sized_model
from kpiod.control.cascade import CascadeGains
from kpiod.control.chain import ChainPredictor
from kpiod.control.controller import build_controller
from kpiod.control.exact import ExactPredictor
from kpiod.control.moving_chain import MovingChain
from kpiod.model.modelfile import load_model

SHIPPED = Path(__file__).parents[1] / "kpiod" / "data" / "default_model.npz"
TICKS = 300
RTOL = 1e-10


def scene(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y, valid, u_applied) at tick k: a turning, surging vehicle, DVL out now and then."""
    t = 0.04 * k
    yaw = 2.8 + 0.25 * t
    y = np.array([0.3 * t, 0.1 * math.sin(t), 2.0 + 0.05 * t, math.remainder(yaw, 2 * math.pi),
                  0.3 + 0.1 * math.sin(0.7 * t), 0.05 * math.cos(t), 0.02, 0.25])
    valid = np.ones(8, dtype=bool)
    if k % 53 in range(40, 46):
        valid[4:8] = False
    u = np.array([20.0 * math.sin(0.3 * t), 8.0 * math.cos(0.5 * t), -3.0, 2.0 * math.sin(t)])
    return y, valid, u


def predictions(predictor, switches: dict[int, int] | None = None) -> np.ndarray:
    """ŷ[k+τ] over the scene; with `switches` (tick → delay in ticks) the delay is moved after
    that tick's advance."""
    y0, _, u0 = scene(0)
    predictor.reset(y0, u0)
    out = np.zeros((TICKS, 8))
    for k in range(TICKS):
        y, valid, u = scene(k)
        predictor.observe(y, valid)
        out[k] = predictor.prediction
        predictor.advance(u)
        if switches and k in switches:
            predictor.set_delay(switches[k])
    return out


# --- the plain forms ---------------------------------------------------------------------------
Q = 8


def rotation(psi: float) -> np.ndarray:
    """R(ψ): body/link-frame horizontal pair → world."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def wrap(angle: float) -> float:
    """(−π, π]."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


class PlainChain:
    """Eq. 20, one link at a time. Link i's state w = [z, d]: z = [η, ψᵛ] (N), d (8, zero for
    KPO). Per tick k, with ε_i the innovation:

        ε_i = C w_i[k] − C r_i, r_i = w_{i−1}[k] (y[k] lifted for i = 1) rolled h model steps
              over u[k − (n−i+1)h + j], j = 0 … h−1, with w_i's own d (the propagated form)
        ε_1 masked by the fresh components; its u, v, w low-passed (β) on a fresh DVL velocity
        c_i = T(ψ_i) K_i R(ψ_i)ᵀ ε_i                           (horizontal pairs rotated)
        w_i ← step(z_i, u[k − (n−i)h]) + [d_η; d_ν; 0] − c_i, d_i ← d_i − c_d, then ψᵛ ← ψᵛ(ν)
              when re-lifting (only η, ν and d are corrected then)
        with one discrepancy (KPIO, n > 1): then d_i ← d_1 for i = 2 … n
    """

    def __init__(self, model, gain, tau: int, n: int, integral: bool, relift: bool,
                 beta: float = 0.0, shared: bool = False):
        self.model, self.tau, self.n = model, tau, n
        self.horizons = [tau // n] * n
        """h_i of each link: link i estimates x[k + H_i], H_i = h_1 + … + h_i."""
        self.depth = tau + 1
        self.integral, self.relift, self.beta = integral, relift, beta
        self.shared = shared and integral and n > 1
        self.N = model.N
        gain = np.asarray(gain, dtype=float)
        self.K = np.broadcast_to(gain, (n, *gain.shape[-2:])) if gain.ndim == 2 else gain

    def reached(self, i: int) -> int:
        """H_i for the 0-based link i (H_{−1} = 0)."""
        return sum(self.horizons[:i + 1])

    def lift(self, y8: np.ndarray) -> np.ndarray:
        return self.model.lift(y8, np.zeros(self.N))

    def reset(self, y, u0) -> None:
        start = np.concatenate([self.lift(np.asarray(y, dtype=float)), np.zeros(Q)])
        self.w = [start.copy() for _ in range(self.n)]
        self.commands = deque([np.asarray(u0, dtype=float)] * self.depth, maxlen=self.depth)
        self.f = np.zeros(3)

    def observe(self, y, valid) -> None:
        self.y, self.valid = np.asarray(y, dtype=float), np.asarray(valid, dtype=float)

    @property
    def prediction(self) -> np.ndarray:
        return self.w[-1][:Q]

    def model_step(self, z: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """z[k+1] = A(ψ) z + B u + c, plus d on the measured components (re-lifted: from the
        new ν, d included)."""
        nxt = self.model.step(z, u, np.zeros(self.N))
        nxt[:Q] += d
        if self.relift:
            self.model.observables.lift(nxt[4:8], nxt[4:])
        return nxt

    def reference(self, i: int, older: int = 0) -> np.ndarray:
        """C r_i: link i−1's state (the lifted measurement for i = 0) rolled h_i steps over
        u[k − τ + H_{i−1} + j] (`older`: each command that many pushes older)."""
        z = self.lift(self.y) if i == 0 else self.w[i - 1][:self.N].copy()
        if i > 0 and self.relift:
            z = self.lift(z[:Q])
        d = self.w[i][self.N:]
        for j in range(self.horizons[i]):
            z = self.model_step(z, self.commands[self.tau - self.reached(i - 1) - j + older], d)
        return z[:Q]

    def advance(self, u) -> None:
        self.commands.appendleft(np.asarray(u, dtype=float))
        outputs = [w[:Q].copy() for w in self.w]
        new = []
        for i, w in enumerate(self.w):
            eps = outputs[i] - self.reference(i)
            eps[3] = wrap(eps[3])
            if i == 0:
                eps = eps * self.valid
                if self.beta and self.valid[4]:
                    self.f = self.beta * self.f + (1.0 - self.beta) * eps[4:7]
                    eps[4:7] = self.f
            R = rotation(w[3])
            eps[0:2] = R.T @ eps[0:2]
            c = np.zeros(self.N + Q)
            c[:len(self.K[i])] = self.K[i] @ eps
            c[0:2] = R @ c[0:2]
            c[self.N:self.N + 2] = R @ c[self.N:self.N + 2]
            z = self.model.step(w[:self.N], self.commands[self.tau - self.reached(i)],
                                np.zeros(self.N))
            z[:Q] += w[self.N:]
            if self.relift:
                z[:Q] -= c[:Q]
                self.model.observables.lift(z[4:8], z[4:])
            else:
                z -= c[:self.N]
            new.append(np.concatenate([z, w[self.N:] - c[self.N:]]))
        if self.shared:
            for w in new[1:]:
                w[self.N:] = new[0][self.N:]
        self.w = new


class PlainMovingChain(PlainChain):
    """`PlainChain` over the history of `max_tau`, whose delay moves (`set_delay`, after an
    advance): n = ⌈τ/h⌉ links, h ticks each but the last (τ − (n−1)h ticks), each link with the
    design for its own length; then, in order, links 2 … n restart at their references over
    the commands they are fed from the next tick on (each one push older now), with their d."""

    def __init__(self, model, gains: dict, h: int, tau: int, max_tau: int, integral: bool,
                 relift: bool, beta: float = 0.0, shared: bool = False):
        self.gains, self.link_ticks = gains, h
        super().__init__(model, gains[h], tau, 1, integral, relift, beta)
        self.shared_option, self.depth = shared, max_tau + 1
        self.moved_to(tau)

    def moved_to(self, tau: int) -> None:
        h = self.link_ticks
        n = -(-tau // h)
        self.tau, self.n = tau, n
        self.horizons = [h] * (n - 1) + [tau - (n - 1) * h]
        self.K = np.stack([np.asarray(self.gains[r], dtype=float) for r in self.horizons])
        self.shared = self.shared_option and self.integral and n > 1

    def reset(self, y, u0) -> None:
        super().reset(y, u0)
        self.w = [self.w[0].copy() for _ in range(-(-(self.depth - 1) // self.link_ticks))]

    @property
    def prediction(self) -> np.ndarray:
        return self.w[self.n - 1][:Q]

    def set_delay(self, tau: int) -> None:
        before = self.n
        self.moved_to(tau)
        for i in range(1, self.n):
            if self.shared:  # the reference takes link i's d: link 1's
                self.w[i][self.N:] = self.w[0][self.N:]
            elif i >= before:  # not running till now: the d of the link before
                self.w[i][self.N:] = self.w[i - 1][self.N:]
            self.w[i][:self.N] = self.lift(self.reference(i, older=-1))

    def advance(self, u) -> None:
        running, rest = self.w[:self.n], self.w[self.n:]
        self.w = running
        super().advance(u)
        self.w = self.w + rest


class PlainExact:
    """kpio-exact: the h = 0 observer (ε = C w[k] − y[k]) advanced by u[k−τ], then τ − 1 model
    steps from its state over u[k−τ+1] … u[k−1], adding d each step (re-lifted: ψᵛ of the
    model's new ν, then d_ν added to ν)."""

    def __init__(self, model, gain, tau: int, integral: bool, relift: bool):
        self.model, self.tau, self.relift = model, tau, relift
        self.observer = PlainChain(model, gain, 0, 1, integral, relift)

    def reset(self, y, u0) -> None:
        self.observer.reset(y, u0)
        self.commands = deque([np.asarray(u0, dtype=float)] * max(self.tau, 1), maxlen=max(self.tau, 1))
        self.prediction = np.asarray(y, dtype=float).copy()

    def observe(self, y, valid) -> None:
        obs = self.observer
        obs.observe(y, valid)
        if self.tau == 0:
            self.prediction = obs.prediction.copy()
            return
        obs.advance(self.commands[self.tau - 1])
        N = self.model.N
        z, d = obs.w[0][:N].copy(), obs.w[0][N:]
        for j in range(self.tau - 1):
            z = self.model.step(z, self.commands[self.tau - 2 - j], np.zeros(N))
            if self.relift:
                self.model.observables.lift(z[4:8], z[4:])
            z[:Q] += d
        self.prediction = z[:Q]

    def advance(self, u) -> None:
        self.commands.appendleft(np.asarray(u, dtype=float))
        if self.tau == 0:
            self.observer.advance(u)


def plain_twin(fast):
    """The plain form with the fast predictor's model, gains and options."""
    if isinstance(fast, ExactPredictor):
        obs = fast.observer
        return PlainExact(fast.model, obs.K[0], fast.tau, obs.integral, fast.relift)
    return PlainChain(fast.model, fast.K, fast.tau, fast.n, fast.integral, fast.relift,
                      fast.velocity_innovation_filter, fast.shared_discrepancy)


# --- the forms ---------------------------------------------------------------------------------
def shipped_predictor(name: str, n: int | None = None):
    return build_controller(name, load_model(SHIPPED), CascadeGains(), 2.0, n=n).predictor


def paper_gain(integral: bool, value: float = 0.01) -> np.ndarray:
    N = 4 + paper_sized_model().observables.size
    K = np.zeros((N + (8 if integral else 0), 8))
    K[:8, :8] = value * np.eye(8)
    return K


def per_link_gain(n: int) -> np.ndarray:
    return np.stack([paper_gain(True, 0.005 * (i + 1)) for i in range(n)])


CASES = {
    "kpio_propagated_shipped": lambda: shipped_predictor("kpio"),
    "kpo_propagated_shipped": lambda: shipped_predictor("kpo"),
    "kpio_n10_shipped": lambda: shipped_predictor("kpio", 10),
    "kpo_n10_shipped": lambda: shipped_predictor("kpo", 10),
    "kpio_exact_shipped": lambda: shipped_predictor("kpio-exact"),
    "kpio_exact_no_relift": lambda: ExactPredictor(paper_sized_model(), paper_gain(True, 0.3), 50,
                                                   relift=False),
    "kpio_exact_tau0": lambda: ExactPredictor(paper_sized_model(), paper_gain(True, 0.3), 0),
    "kpio_n1_paper": lambda: ChainPredictor(paper_sized_model(), paper_gain(True), 50, 1, relift=True),
    "kpio_n10_paper": lambda: ChainPredictor(paper_sized_model(), paper_gain(True), 50, 10, relift=True),
    "kpio_n50_paper": lambda: ChainPredictor(paper_sized_model(), paper_gain(True), 50, 50, relift=True),
    "kpo_n25_paper": lambda: ChainPredictor(paper_sized_model(), paper_gain(False), 50, 25,
                                            integral=False, relift=True),
    "kpio_per_link_gains_paper": lambda: ChainPredictor(paper_sized_model(), per_link_gain(5), 50, 5,
                                                        relift=True),
    "kpio_n10_one_discrepancy_paper": lambda: ChainPredictor(
        paper_sized_model(), paper_gain(True), 50, 10, relift=True, shared_discrepancy=True),
    "kpio_n5_one_discrepancy_no_relift_paper": lambda: ChainPredictor(
        paper_sized_model(), paper_gain(True), 50, 5, shared_discrepancy=True),
    "kpio_propagated_no_relift_paper": lambda: ChainPredictor(
        paper_sized_model(), paper_gain(True), 50, 5),
    "kpo_propagated_paper": lambda: ChainPredictor(paper_sized_model(), paper_gain(False), 50, 10,
                                                   integral=False, relift=True),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_fast_form_predicts_what_the_plain_form_predicts(name):
    fast = CASES[name]()
    got, want = predictions(fast), predictions(plain_twin(fast))
    assert np.all(np.isfinite(want)) and np.ptp(want[:, 0]) > 0.1, f"{name}: the scene should move it"
    scale = np.maximum(np.abs(want).max(axis=0), 1e-3)
    worst = np.max(np.abs(got - want) / scale)
    assert worst <= RTOL, f"{name}: relative deviation {worst:.3g}"


def test_the_shipped_predictors_filter_the_velocity_innovation():
    """The shipped cases exercise the β filter (stored with the shipped model)."""
    assert CASES["kpio_propagated_shipped"]().velocity_innovation_filter > 0.0


# --- a delay that moves (control/moving_chain.py) ----------------------------------------------
SWITCHES = {60: 53, 120: 3, 180: 77, 240: 125}
"""Tick → the delay (ticks) a moving chain switches to after that tick's advance: off the link
grid, below one link, back up, to the longest."""


def shipped_moving(name: str):
    return build_controller(name, load_model(SHIPPED), CascadeGains(), 2.0,
                            max_delay_s=5.0).predictor


def paper_moving(shared: bool):
    gains = {r: paper_gain(True, 0.004 * (r + 1)) for r in range(1, 6)}
    return MovingChain(paper_sized_model(), gains, 5, 50, 125, shared_discrepancy=shared)


MOVING = {
    "kpio_moving_shipped": lambda: shipped_moving("kpio"),
    "kpo_moving_shipped": lambda: shipped_moving("kpo"),
    "kpio_moving_no_relift_paper": lambda: paper_moving(False),
    "kpio_moving_one_discrepancy_no_relift_paper": lambda: paper_moving(True),
}


@pytest.mark.parametrize("name", sorted(MOVING))
def test_a_moving_chain_predicts_what_its_plain_form_predicts_across_switches(name):
    fast = MOVING[name]()
    plain = PlainMovingChain(fast.model, fast.gains, fast.h, fast.tau, fast.max_tau,
                             fast.integral, fast.relift,
                             fast.velocity_innovation_filter, fast.shared_discrepancy)
    got, want = predictions(fast, SWITCHES), predictions(plain, SWITCHES)
    assert np.all(np.isfinite(want)) and np.ptp(want[:, 0]) > 0.1, f"{name}: the scene should move it"
    scale = np.maximum(np.abs(want).max(axis=0), 1e-3)
    worst = np.max(np.abs(got - want) / scale)
    assert worst <= RTOL, f"{name}: relative deviation {worst:.3g}"
