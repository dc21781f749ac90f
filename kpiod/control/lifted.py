"""The predictors' model steps written as the paper's equations: the plain form.

A lifted state x̄ = [η, ψᵛ] (N = 4 + nv; `model/koopman.py`) steps by

    x̄[k+1] = A(ψ) x̄[k] + B u[k] + c,      A(ψ) = [[I₄, Δt·J(ψ)·S], [0, A_v]],  B = [0; B_v],  c = [0; c_v]

and an observer's extended state w = [z, d] (z an estimate of x̄, d of the discrepancy) by
eq. 13 with the model's own constant term:

    w[k+1] = A_e(ψ) w[k] + B_e u[k] + c_e − K_e(ψ) ε[k],
    A_e(ψ) = [[A(ψ), E], [0, I]],   B_e = [B; 0],   c_e = [c; 0],   C_e = [C_c 0],   E = C_cᵀ

(E = C_cᵀ: d adds to every measured component, η and ν). KPO has no d (`integral=False`).
Re-lifting (`relift`): after each step ψᵛ ← ψᵛ(ν) of the new ν. Every array holds one state per
row; A_e(ψ) is stacked, one matrix per row, its J(ψ) refreshed from that row's yaw.

`ExtendedStates` are the chain's links (`control/chain.py`), `Rollout` rolls states several steps
(the chain's propagated references, `kpio-exact`, the DVL latency). `control/batch.py` holds the
product forms of the re-lifted ones, which the loop runs; they are tested against these.
Preallocated; no step allocates numpy memory.
"""

from __future__ import annotations

import numpy as np

Q = 8
"""Measured outputs y = C_c x̄ = [η, ν]."""
RELIFTS = (None, "state", "model")


def _yaw_rotation(A: np.ndarray, dt: float, cos: np.ndarray, sin: np.ndarray) -> None:
    """Δt·J(ψ) from each row's cos ψ, sin ψ into rows 0–1, columns 4–5 of the stacked A (rows, ·, ·)."""
    np.multiply(cos, dt, out=A[:, 0, 4])  # x += Δt·(cos ψ·u − sin ψ·v)
    np.multiply(sin, -dt, out=A[:, 0, 5])
    np.multiply(sin, dt, out=A[:, 1, 4])  # y += Δt·(sin ψ·u + cos ψ·v)
    np.multiply(cos, dt, out=A[:, 1, 5])


class ExtendedStates:
    """`rows` extended states w = [z, d] (rows, n_e), n_e = N + 8 (N without the integral state).

    Per step the caller refreshes the heading (`heading()`: e^{iψ} of each row, used by the step's
    J(ψ) and by the caller's gain rotation), writes `commands` (rows, 4; or fills them by
    `commands_reader`) and `correction` (rows, n_c: K_e(ψ)·ε at the entries `correction_index`
    of w), then calls `step()`.
    """

    def __init__(self, model, rows: int, *, integral: bool, relift: bool):
        self.model = model
        self.rows = rows
        self.relift = relift
        self.N = N = model.N
        self.n_e = n_e = N + (Q if integral else 0)
        self.correction_index = np.arange(n_e)
        """The entries of w a correction reaches: all of them."""
        self.w = np.zeros((rows, n_e))
        self.eta, self.nu, self.psi = self.w[:, 0:4], self.w[:, 4:8], self.w[:, 4:N]
        self.d = self.w[:, N:] if integral else None
        self.commands = np.zeros((rows, 4))
        self.correction = np.zeros((rows, n_e))
        A_e = np.eye(n_e)
        A_e[:N, :N] = model.A_full(0.0, np.zeros((N, N)))
        if integral:
            A_e[:Q, N:] = np.eye(Q)  # E = C_cᵀ
        self.A_e = np.repeat(A_e[np.newaxis], rows, axis=0)
        """A_e(ψ) of each row (rows, n_e, n_e), J(ψ) as of the last `heading()`."""
        self.B_e_T = np.zeros((4, n_e))
        self.B_e_T[:, :N] = model.B_full.T
        self.c_e = np.zeros((rows, n_e))
        """c_e = [c; 0], one row per state (a broadcast add would buffer: numpy memory per step)."""
        self.c_e[:, :N] = model.c_full
        self.rot = np.zeros(rows, dtype=np.complex128)
        """e^{iψ} of each row's yaw, refreshed by `heading()`."""
        self._cos, self._sin = self.rot.real, self.rot.imag
        self._next = np.zeros((rows, n_e))
        self._bu = np.zeros((rows, n_e))
        self._nu = np.zeros((rows, 4))

    def start(self, eta: np.ndarray, nu: np.ndarray) -> None:
        """Every row at x̄ = [η, ψᵛ(ν)] (η, ν (4,)), d = 0."""
        self.w[...] = 0.0
        self.eta[...] = eta
        self._nu[...] = nu
        self.model.observables.lift_batch(self._nu, self.psi)

    def set_row(self, row: int, eta: np.ndarray, nu: np.ndarray) -> None:
        """Row `row` at x̄ = [η, ψᵛ(ν)] (η, ν (4,)), its d kept."""
        self.eta[row] = eta
        self.model.observables.lift(nu, self.psi[row])

    def commands_reader(self, ring, lags: np.ndarray):
        """A lagged read of `ring` (a `RingBuffer` of commands) filling row i of `commands` with
        the entry lags[i] pushes ago."""
        return ring.reader(lags, self.commands)

    def heading(self) -> np.ndarray:
        """Refresh J(ψ) in A_e and `rot` = e^{iψ} from each row's yaw; return `rot` (rows,)."""
        np.cos(self.eta[:, 3], out=self._cos)
        np.sin(self.eta[:, 3], out=self._sin)
        _yaw_rotation(self.A_e, self.model.dt_s, self._cos, self._sin)
        return self.rot

    def step(self) -> None:
        """w ← A_e(ψ) w + B_e u + c_e − correction (eq. 13), then ψᵛ ← ψᵛ(ν) when re-lifting."""
        w_next = self._next
        np.matmul(self.A_e, self.w[:, :, np.newaxis], out=w_next[:, :, np.newaxis])
        np.matmul(self.commands, self.B_e_T, out=self._bu)
        np.add(w_next, self._bu, out=w_next)
        np.add(w_next, self.c_e, out=w_next)
        np.subtract(w_next, self.correction, out=w_next)
        np.copyto(self.w, w_next)
        if self.relift:
            np.copyto(self._nu, self.nu)
            self.model.observables.lift_batch(self._nu, self.psi)

    def outputs(self, out: np.ndarray) -> np.ndarray:
        """C_e w = [η, ν] of every row (rows, 8) into out."""
        np.copyto(out, self.w[:, :Q])
        return out


class Rollout:
    """`steps` model steps of `rows` lifted states x̄ (rows, N) with a discrepancy d per row added
    every step (E = C_cᵀ; d absent: zero), after `relift`:

        None      x̄' = A(ψ) x̄ + B u + c + E d                  (ψᵛ rolled linearly)
        "state"   x̄' = ψ(A(ψ) x̄ + B u + c + E d)               (re-lift of the state's ν: the
                                                               chain's propagated references)
        "model"   x̄' = ψ(A(ψ) x̄ + B u + c) + E d               (re-lift of the model's ν, then d:
                                                               kpio-exact, the DVL latency)

    ψ(·) replacing ψᵛ by ψᵛ(ν). The caller writes the start — `eta0` (rows, 4) and `psi0`
    (rows, nv; ψᵛ, not re-lifting) or `nu0` (rows, 4; re-lifting starts at ψᵛ(ν₀)) — and
    `commands` (steps, rows, 4), u_j of each row; `run` writes [η, ν] after the last step.
    After `start_at(first)` a run takes only the last steps − first commands (kpio-exact's
    rollout of a delay shorter than the one it was built for)."""

    def __init__(self, model, steps: int, rows: int, relift: str | None):
        if relift not in RELIFTS:
            raise ValueError(f"relift must be one of {RELIFTS}, got {relift!r}")
        self.model = model
        self.steps = steps
        self.relift = relift
        N = model.N
        self.x = np.zeros((rows, N))
        self.eta0 = self.x[:, 0:4]
        self.psi0 = self.x[:, 4:N]
        self.nu0 = self.x[:, 4:8]
        self.commands = np.zeros((steps, rows, 4))
        self.A = np.repeat(model.A_full(0.0, np.zeros((N, N)))[np.newaxis], rows, axis=0)
        """A(ψ) of each row (rows, N, N) at the current step."""
        self._B_T = np.ascontiguousarray(model.B_full.T)
        self._c = np.repeat(model.c_full[np.newaxis], rows, axis=0)  # c of every row
        self._cos, self._sin = np.zeros(rows), np.zeros(rows)
        self._next = np.zeros((rows, N))
        self._bu = np.zeros((rows, N))
        self._nu = np.zeros((rows, 4))
        self.first = 0
        """The first of `commands` a run takes (`start_at`)."""

    def start_at(self, first: int) -> None:
        """Runs take the commands from step `first` on (0 ≤ first ≤ steps)."""
        if not 0 <= first <= self.steps:
            raise ValueError(f"a rollout of {self.steps} steps cannot start at step {first}")
        self.first = first

    def run(self, d: np.ndarray | None, out: np.ndarray) -> np.ndarray:
        """Roll the start over `commands` with d (rows, 8, or None); [η, ν] of each row (rows, 8)
        into out. The start is overwritten by the rolled state."""
        x, x_next, model = self.x, self._next, self.model
        if self.relift is not None:
            self._relift(x)
        for u in self.commands[self.first:]:
            np.cos(x[:, 3], out=self._cos)
            np.sin(x[:, 3], out=self._sin)
            _yaw_rotation(self.A, model.dt_s, self._cos, self._sin)
            np.matmul(self.A, x[:, :, np.newaxis], out=x_next[:, :, np.newaxis])
            np.matmul(u, self._B_T, out=self._bu)
            np.add(x_next, self._bu, out=x_next)
            np.add(x_next, self._c, out=x_next)
            if self.relift == "model":
                self._relift(x_next)
            if d is not None:
                np.add(x_next[:, :Q], d, out=x_next[:, :Q])
            if self.relift == "state":
                self._relift(x_next)
            np.copyto(x, x_next)
        np.copyto(out, x[:, :Q])
        return out

    def _relift(self, x: np.ndarray) -> None:
        np.copyto(self._nu, x[:, 4:8])
        self.model.observables.lift_batch(self._nu, x[:, 4:])
