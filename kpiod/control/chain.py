"""The sequential PI observer-predictor chain of the paper (eqs. 12–24), all links at once.

For i = 1 … n, h = τ/n (ticks), link i's state w_i = [z_i, d_i] estimates x_e[k + i·h] (eq. 21)
and is fed u[k − (n−i)h] (docs/design.md §3): z_i the lifted state x̄ = [η, ψᵛ] (docs/design.md
§2), d_i the discrepancy added to the measured components (E = C_cᵀ). Eq. 20, with the model's
constant term c_e and a gain that turns with the link's heading:

    w₁[k+1] = A_e(ψ₁) w₁[k] + B_e u[k − (n−1)h] + c_e − K_e1(ψ₁) ε₁[k]
    wᵢ[k+1] = A_e(ψᵢ) wᵢ[k] + B_e u[k − (n−i)h] + c_e − K_ei(ψᵢ) εᵢ[k]

A_e(ψ), B_e, c_e, C_e as in eq. 13 (`control/lifted.py`); KPO is the chain without d
(`integral=False`, eq. 12 with L = 0). The gain is yaw-equivariant, K_e(ψ) = T(ψ) K_e R(ψ)ᵀ: the
horizontal innovation is turned into the link's heading frame and the world-frame horizontal rows
of the correction (η_xy, d_xy) back out of it, so one stability check covers every heading. Every
yaw difference is wrapped; yaw itself is not.

The innovation is the propagated one (docs/decisions/0006-propagated-innovation.md; eq. 20's
delayed comparison C_e wᵢ[k−h] − C_e wᵢ₋₁[k] diverged in closed loop and was removed,
docs/decisions/0018-delayed-form-removed.md):

    εᵢ[k] = C_e wᵢ[k] − ŷᵢ[k],   ŷᵢ = C_e of wᵢ₋₁[k] rolled h model steps over the commands
                                   that act in between, with link i's own d (w₀ = x_e[k]: y)

so each link's error obeys eᵢ[k+1] = (A_e − K_e C_h) eᵢ[k] + K_e C_e A_e^h eᵢ₋₁[k]: an undelayed
observer (checked at h = 0 with C_h, `control/extended.py`), at the price of h model steps per
tick. With h = 0 (τ = 0: the plain PI observer `kpio-exact` runs) nothing is rolled: ŷᵢ is
C_e wᵢ₋₁[k] itself.

Link 1 is corrected only by the measured components fresh this tick (the innovation mask).
Optional low-pass of its velocity innovation (`velocity_innovation_filter` β,
docs/decisions/0013-velocity-innovation-filter.md): on the ticks a DVL velocity is fresh, its
u, v, w components ε are replaced by f ← β f + (1 − β) ε; β = 0 is the plain chain; the check
with f as a state is `stability.filtered_loop`.

Optional one discrepancy for the whole chain (`shared_discrepancy`,
docs/decisions/0230-chain-shared-discrepancy.md): after each step links 2…n take link 1's d,
dᵢ ← d₁, so only link 1 is a PI observer and links 2…n correct their own z only (what their gain
does to their d is overwritten). Each link's error then no longer passes through n integral
loops, whose resonant peaks multiply link by link (`control/peak_gain.py`); the check is link 1's
loop and the proportional loop A_z − K_z C_c of the others (`controller.build_controller`).

Optional re-lifting: after each step ψᵛ ← ψᵛ(ν) (checked on the re-lifted, reduced model,
`control/extended.py`). The links and the references step in the product form of
`control/batch.py` when re-lifting (what the loop runs), in the plain form of
`control/lifted.py` otherwise or with `plain=True`. All arrays are preallocated; `advance`
allocates no numpy memory.
"""

from __future__ import annotations

import numpy as np

from kpiod.control.batch import link_states, rollout
from kpiod.control.ring import RingBuffer
from kpiod.control.stability import FILTERED
from kpiod.frames import PSI, U, X, Y, wrap_array

Q = 8


class ChainPredictor:
    """n links of the KPIO (integral=True) or KPO (integral=False) chain over a delay of τ ticks.

    Use per tick: `observe(y, valid)` with the tick's measurement, read `prediction` (ŷ[k+τ],
    computed from data up to k−1), then `advance(u_applied)` with the command actually applied
    at tick k. gain: K_e (n_e, 8) shared by every link, or one per link (n, n_e, 8).
    shared_discrepancy: links 2…n use link 1's d (KPIO with n > 1 only). plain: step
    in the plain forms of `control/lifted.py` even when re-lifting (the reference the fast forms
    are tested against).
    """

    def __init__(self, model, gain: np.ndarray, tau_ticks: int, n: int, *,
                 integral: bool = True, relift: bool = False,
                 velocity_innovation_filter: float = 0.0, shared_discrepancy: bool = False,
                 plain: bool = False):
        if tau_ticks < 0 or n < 1 or (tau_ticks % n) != 0:
            raise ValueError(f"the chain needs τ/n whole: τ = {tau_ticks} ticks, n = {n}")
        if not 0.0 <= velocity_innovation_filter < 1.0:
            raise ValueError(f"velocity_innovation_filter β must be in [0, 1), "
                             f"got {velocity_innovation_filter}")
        self.velocity_innovation_filter = float(velocity_innovation_filter)
        self.model = model
        self.tau = tau_ticks
        self.n = n
        self.h = h = tau_ticks // n
        self.integral = integral
        self.shared_discrepancy = bool(shared_discrepancy and integral and n > 1)
        self.relift = relift
        self.N = model.N
        self.n_e = self.N + (Q if integral else 0)
        gain = np.asarray(gain, dtype=float)
        shared = gain.ndim == 2
        if shared:
            gain = np.broadcast_to(gain, (n, *gain.shape))
        if gain.shape != (n, self.n_e, Q):
            raise ValueError(f"chain gain must be ({n}, {self.n_e}, {Q}) or ({self.n_e}, {Q}), "
                             f"got {gain.shape}")
        self.K = np.ascontiguousarray(gain)
        self.links = links = link_states(model, n, integral=integral, relift=relift, plain=plain)
        self.eta, self.d = links.eta, links.d
        self._d_first, self._d_rest = (links.d[0], links.d[1:]) if self.shared_discrepancy else (None, None)
        entries = links.correction_index
        self.K_e = np.ascontiguousarray(self.K[:, entries])
        """K_e,i restricted to the entries of w the links' step takes (n, n_c, 8)."""
        self._K_e_shared_T = np.ascontiguousarray(self.K_e[0].T) if shared else None
        """K_eᵀ (8, n_c) when every link has the same gain: one product (n, 8)·K_eᵀ for all."""
        # the measurement and the links' outputs C_e wᵢ[k] = [η, ν], stacked: row 0 is y
        self._y_and_links = np.zeros((n + 1, Q))
        self._y = self._y_and_links[0]
        self.y_links = self._y_and_links[1:]
        self._previous_links = self._y_and_links[:-1]  # C_e wᵢ₋₁[k], C_e w₀ = y
        self.prediction = self.y_links[n - 1]
        """ŷ[k+τ] = C_c z_n[k] (a view, updated in place)."""
        self.commands = RingBuffer(tau_ticks + 1, (4,))
        self._newer = 0
        """Every command read this many pushes newer than the lags built for τ (a `MovingChain`
        running a shorter delay than it was built for)."""
        self._link_commands = links.commands_reader(self.commands, np.arange(n - 1, -1, -1) * h)
        self.references = None
        if h:
            self.references = ref = rollout(model, h, n, "state" if relift else None, plain=plain)
            lags = (n - np.arange(n))[np.newaxis, :] * h - np.arange(h)[:, np.newaxis]
            self._reference_commands = self.commands.reader(lags, self.references.commands)
            self._reference_y = np.zeros((n, Q))
            starts = ((ref.eta0, links.eta), (ref.nu0, links.nu) if relift else (ref.psi0, links.psi))
            self._reference_starts = [(start[1:], state[:-1]) for start, state in starts]
            self._reference_eta0 = ref.eta0[0]
            self._reference_start0 = ref.nu0[0] if relift else ref.psi0[0]
        # scratch: the innovations ε (n, 8) and the corrections K_e(ψ) ε (n, n_c)
        self._mask = np.ones(Q)
        self._eps = eps = np.zeros((n, Q))
        self._eps_xy = eps[:, X:Y + 1].view(np.complex128)[:, 0]  # horizontal pairs as x + iy
        self._eps_yaw, self._eps_link1, self._eps_velocity1 = eps[:, PSI], eps[0], eps[0, FILTERED]
        self._eps_column = eps[:, :, np.newaxis]
        self._velocity_filter = np.zeros(FILTERED.stop - FILTERED.start)  # f: link 1's u, v, w
        correction = links.correction
        self._correction_column = correction[:, :, np.newaxis]
        self._correction_pairs = [correction[:, j:j + 2].view(np.complex128)[:, 0]
                                  for j in np.flatnonzero(np.isin(entries, (X, self.N + X)))]
        """The world-frame horizontal pairs of the correction: η_xy, and d_xy with the integral."""
        self._rot_conj = np.zeros(n, dtype=np.complex128)

    # --- life cycle -------------------------------------------------------------------------
    def reset(self, y, u0=None) -> None:
        """Start every link at the measured state y (8,), d = 0, history as if at rest."""
        y = np.asarray(y, dtype=float)
        self.links.start(y[0:4], y[4:8])
        self.links.outputs(self.y_links)
        self.commands.fill(0.0 if u0 is None else u0)
        self._y[:] = y
        self._velocity_filter.fill(0.0)

    def observe(self, y, valid) -> None:
        """The tick's measurement y (8,) and which components are fresh and valid (bool, 8)."""
        np.copyto(self._y, y)
        np.copyto(self._mask, valid)

    # --- the update k → k+1 (eq. 20, the propagated innovation) ----------------------------------
    def advance(self, u_applied) -> None:
        """wᵢ[k+1] = A_e(ψᵢ) wᵢ[k] + B_e u[k − (n−i)h] + c_e − K_ei(ψᵢ) εᵢ[k] for every link,
        u[k] = `u_applied`, the command actually applied at tick k."""
        self.commands.push(u_applied)
        self._link_commands.read(self._newer)  # u[k − (n−i)h] into the links' commands
        self._step_links()

    def _step_links(self) -> None:
        """The links' step from their commands: the innovation, the gain, eq. 20."""
        self._innovation()
        rot = self.links.heading()  # e^{iψᵢ}
        self._gain(rot)  # K_ei(ψᵢ) εᵢ into the links' correction
        self.links.step()
        if self._d_rest is not None:  # links 2…n take link 1's discrepancy
            np.copyto(self._d_rest, self._d_first)
        self.links.outputs(self.y_links)

    def _innovation(self) -> None:
        """εᵢ[k] (n, 8), the yaw difference wrapped, link 1's masked to the fresh components."""
        eps = self._eps
        if self.references is not None:  # C_e wᵢ[k] − ŷᵢ
            self._propagate_references()
            np.subtract(self.y_links, self._reference_y, out=eps)
        else:  # h = 0: ŷᵢ = C_e wᵢ₋₁[k] (C_e w₀ = y)
            np.subtract(self.y_links, self._previous_links, out=eps)
        wrap_array(self._eps_yaw, out=self._eps_yaw)
        np.multiply(self._eps_link1, self._mask, out=self._eps_link1)
        if self.velocity_innovation_filter and self._mask[U]:  # a fresh DVL velocity
            self._filter_velocity_innovation(self._eps_velocity1)

    def _gain(self, rot: np.ndarray) -> None:
        """K_ei(ψᵢ) εᵢ = T(ψᵢ) K_ei R(ψᵢ)ᵀ εᵢ into the links' correction. Horizontal pairs as
        x + iy: turning by ψ is the product with e^{iψ}."""
        np.conjugate(rot, out=self._rot_conj)
        np.multiply(self._eps_xy, self._rot_conj, out=self._eps_xy)  # R(ψ)ᵀ: world → link
        if self._K_e_shared_T is not None:
            self._eps.dot(self._K_e_shared_T, out=self.links.correction)
        else:
            np.matmul(self.K_e, self._eps_column, out=self._correction_column)
        for pair in self._correction_pairs:
            np.multiply(pair, rot, out=pair)  # T(ψ): link → world

    def _propagate_references(self) -> None:
        """ŷᵢ: link i−1's current state (the measurement for link 1) rolled h model steps over
        the commands u[k − (n−i+1)h + j], j = 0 … h−1, with link i's own d."""
        y = self._y
        np.copyto(self._reference_eta0, y[0:4])
        if self.relift:  # re-lifting starts at ψᵛ(ν)
            np.copyto(self._reference_start0, y[4:8])
        else:
            self.model.observables.lift(y[4:8], self._reference_start0)
        for start, state in self._reference_starts:
            np.copyto(start, state)
        self._reference_commands.read(self._newer)
        self.references.run(self.d, self._reference_y)

    def _filter_velocity_innovation(self, eps: np.ndarray) -> None:
        """Link 1's u, v, w innovation ε: f ← β f + (1 − β) ε = ε + β (f − ε), then ε ← f."""
        f = self._velocity_filter
        np.subtract(f, eps, out=f)
        np.multiply(f, self.velocity_innovation_filter, out=f)
        np.add(f, eps, out=f)
        np.copyto(eps, f)
