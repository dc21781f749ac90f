"""`kpio-exact`: a PI observer at the current time, then the exact τ-step re-lifted rollout.

Goes beyond the paper (docs/design.md §3). The observer is eq. 13 with the measurement of its own time,

    ŵ[k+1] = A_e(ψ) ŵ[k] + B_e u[k−τ] + c_e − K_e(ψ) (C_e ŵ[k] − y[k])

so only ρ(A_e − K_e C_e) < 1 matters (the h = 0 link of `control/chain.py`, which it reuses). The
prediction of x̄[k+τ] rolls the model from ŵ[k+1] over the commands already sent,
u[k−τ+1] … u[k−1], re-lifting after each step (ψᵛ of the model's ν) and adding the discrepancy
d every step (E = C_cᵀ): `lifted.Rollout` with relift "model" (its product form
`batch.ReliftedRollout` in the loop). In a synthetic test this predicted x[k+τ] 3–4× more
accurately than the paper's delayed-innovation chain under model error (docs/design.md §3).
"""

from __future__ import annotations

import numpy as np

from kpiod.control.batch import rollout
from kpiod.control.chain import ChainPredictor
from kpiod.control.ring import RingBuffer


class ExactPredictor:
    """PI observer at time k + exact rollout to k + τ. Same per-tick use (and `plain`) as
    ChainPredictor."""

    def __init__(self, model, gain: np.ndarray, tau_ticks: int, *, integral: bool = True,
                 relift: bool = True, plain: bool = False, max_tau_ticks: int | None = None):
        self.model = model
        self.relift = relift
        self.max_tau = max(tau_ticks, max_tau_ticks or 0)
        """The longest τ `set_delay` accepts: the history and the rollout are built for it."""
        self.observer = ChainPredictor(model, gain, 0, 1, integral=integral, relift=relift,
                                       plain=plain)
        self.d = self.observer.d
        """The observer's discrepancy (1, 8), None without the integral state."""
        self.commands = RingBuffer(max(self.max_tau, 1), (4,))
        self.prediction = np.zeros(8)
        """ŷ[k+τ] from the measurement of tick k (updated in place by `observe`)."""
        self.steps = T = max(self.max_tau - 1, 0)
        self._rollout = rollout(model, T, 1, "model" if relift else None, plain=plain)
        lags = np.arange(T - 1, -1, -1)[:, np.newaxis]  # step j: u[k−τ+1+j] = ago(T−1−j)
        self._commands = self.commands.reader(lags, self._rollout.commands)
        self._prediction_row = self.prediction[np.newaxis, :]
        self.set_delay(tau_ticks)

    def set_delay(self, tau_ticks: int) -> None:
        """Predict `tau_ticks` (0 … `max_tau`) ahead from the next `observe` on: the observer is
        fed u[k−τ], the rollout takes the last τ − 1 of the commands it reads (its last steps).
        The history and the observer's state are kept; the caller decides what they mean."""
        if not 0 <= tau_ticks <= self.max_tau:
            raise ValueError(f"τ = {tau_ticks} ticks outside [0, {self.max_tau}]")
        if hasattr(self, "tau") and (tau_ticks == 0) != (self.tau == 0):
            raise ValueError("kpio-exact cannot switch between no delay and a delay (the "
                             "observer steps at another point of the tick)")
        self.tau = tau_ticks
        self._rollout.start_at(self.steps - max(tau_ticks - 1, 0))

    def reset(self, y, u0=None) -> None:
        self.observer.reset(y, u0)
        self.commands.fill(0.0 if u0 is None else u0)
        self.prediction[:] = y

    def observe(self, y, valid) -> None:
        """ŵ[k+1] from y[k], then ŷ[k+τ]: ŵ[k+1] rolled over u[k−τ+1] … u[k−1]."""
        observer = self.observer
        observer.observe(y, valid)
        if self.tau == 0:  # no delay: the estimate of x[k] is the prediction
            self.prediction[:] = observer.y_links[0]
            return
        observer.advance(self.commands.ago(self.tau - 1))  # u[k−τ] drives x[k] → x[k+1]
        roll, links = self._rollout, observer.links
        self._commands.read()
        np.copyto(roll.eta0, links.eta)
        if self.relift:
            np.copyto(roll.nu0, links.nu)
        else:
            np.copyto(roll.psi0, links.psi)
        roll.run(links.d, self._prediction_row)

    def advance(self, u_applied) -> None:
        self.commands.push(u_applied)
        if self.tau == 0:
            self.observer.advance(u_applied)
