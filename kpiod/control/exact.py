"""`kpio-exact`: a PI observer at the current time, then the exact τ-step re-lifted rollout.

Goes beyond the paper (design §3). The observer compares with the measurement of its own time,

    w[k+1] = A_e w[k] + B_e u[k−τ] − K_e (C_e w[k] − y[k])

so only ρ(A_e − K_e C_e) < 1 matters (the h = 0 link of `control/chain.py`, which it reuses). The
prediction of x̄[k+τ] rolls the model (design §2) from ŵ[k+1] over the commands already sent,
u[k−τ+1] … u[k−1], re-lifting after each step and adding the discrepancy d every step
(E = C_cᵀ). In a synthetic test this predicted x[k+τ] 3–4× more accurately than the
delayed-innovation chain under model error (notes/koopman.md §3).

The rollout is the model step of `KoopmanModel.step` split in two (the pose never feeds back):

    ψᵛ_{j+1} = A_v ψᵛ_j + B_v u_j + c_v + [d_ν; 0]     (re-lifted: ψᵛ(ν) of the new ν, via
                                                        `Observables.product_form`)
    η_T = η_0 + Σ_j (Δt·J(ψ_j)·ν_j + d_η),   ψ_j = ψ_0 + Σ_{l<j} (Δt·r_l + d_ψ)

The velocity recursion runs row by row through one preallocated block (row j = step j's
features), the pose is then summed over the whole trajectory in a few array operations.
"""

from __future__ import annotations

import numpy as np

from kpiod.control.chain import ChainPredictor
from kpiod.control.ring import RingBuffer


class ExactPredictor:
    """PI observer at time k + exact rollout to k + τ. Same per-tick use as ChainPredictor."""

    def __init__(self, model, gain: np.ndarray, tau_ticks: int, *, integral: bool = True,
                 relift: bool = True):
        self.model = model
        self.tau = tau_ticks
        self.relift = relift
        self.observer = ChainPredictor(model, gain, 0, 1, integral=integral, relift=relift)
        self.commands = RingBuffer(max(tau_ticks, 1), (4,))
        self.prediction = np.zeros(8)
        """ŷ[k+τ] from the measurement of tick k (updated in place by `observe`)."""
        self.steps = T = max(tau_ticks - 1, 0)
        self._rollout = (_ReliftedRollout if relift else _LinearRollout)(model, T)
        self._lags = np.arange(T - 1, -1, -1, dtype=np.intp)  # row j: u[k−τ+1+j] = ago(T−1−j)

    def reset(self, y, u0=None) -> None:
        self.observer.reset(y, u0)
        self.commands.fill(0.0 if u0 is None else u0)
        self.prediction[:] = y

    def observe(self, y, valid) -> None:
        obs = self.observer
        obs.observe(y, valid)
        if self.tau == 0:  # no delay: the estimate of x[k] is the prediction
            self.prediction[:] = obs.y_links[0]
            return
        obs.advance(self.commands.ago(self.tau - 1))  # u[k−τ] drives x[k] → x[k+1]
        roll = self._rollout
        self.commands.gather(self._lags, out=roll.commands)
        d = obs.d[0] if obs.integral else None
        roll.run(obs.psi[0], d)
        roll.pose(obs.eta[0], d, self.prediction)

    def advance(self, u_applied) -> None:
        self.commands.push(u_applied)
        if self.tau == 0:
            self.observer.advance(u_applied)


class _Rollout:
    """T steps of the velocity recursion in a block F (T + 1 rows), then the pose sum."""

    def __init__(self, model, T: int, width: int):
        self.dt = float(model.dt_s)
        self.T = T
        self.F = np.zeros((T + 1, width + width % 2))  # even width: ν_xy viewable as complex
        self.nu = self.F[:, 0:4]  # ν_j (with d) of every row
        self._yaw_rate = np.zeros(T)
        self._yaw_sum = np.zeros(T)
        self._heading = np.zeros((T, 1), dtype=np.complex128)
        self._xy_rate = np.zeros((T, 1), dtype=np.complex128)
        self._xy_sum = np.zeros(1, dtype=np.complex128)
        self._w_sum = np.zeros(())
        self._nu_xy = self.F[:T, 0:2].view(np.complex128)
        self._cos, self._sin = self._heading.real[:, 0], self._heading.imag[:, 0]

    def pose(self, eta0: np.ndarray, d: np.ndarray | None, out: np.ndarray) -> None:
        """out = [η_T, ν_T] from η_0 (4,) and the rolled ν_0 … ν_T (η sum of the docstring)."""
        T, dt = self.T, self.dt
        x, y, z, yaw = eta0.tolist()
        dx, dy, dz, dyaw = (0.0,) * 4 if d is None else d[0:4].tolist()
        out[4:8] = self.nu[T]
        if T == 0:
            out[0:4] = eta0
            return
        np.multiply(self.nu[:T, 3], dt, out=self._yaw_rate)
        self._yaw_rate += dyaw
        np.cumsum(self._yaw_rate, out=self._yaw_sum)
        self._sin[0] = yaw  # ψ_j = ψ_0 + Σ_{l<j}(Δt·r_l + d_ψ), staged in the sine's slot
        np.add(self._yaw_sum[:-1], yaw, out=self._sin[1:])
        np.cos(self._sin, out=self._cos)
        np.sin(self._sin, out=self._sin)
        np.multiply(self._nu_xy, self._heading, out=self._xy_rate)  # J(ψ_j)·(u_j, v_j) as x + iy
        np.sum(self._xy_rate, axis=0, out=self._xy_sum)
        np.sum(self.nu[:T, 2], out=self._w_sum)
        xy = complex(self._xy_sum[0])
        out[0] = x + dt * xy.real + T * dx
        out[1] = y + dt * xy.imag + T * dy
        out[2] = z + dt * float(self._w_sum) + T * dz
        out[3] = yaw + float(self._yaw_sum[-1])


class _LinearRollout(_Rollout):
    """No re-lifting: row j = [ψᵛ_j, d_ν, u_j, 1] and ψᵛ_{j+1} = row j · G, one product a step."""

    def __init__(self, model, T: int):
        nv = model.observables.size
        super().__init__(model, T, nv + 9)
        cols = self.F.shape[1]
        self._d = self.F[:, nv:nv + 4]
        self.commands = self.F[:T, nv + 4:nv + 8]
        self.F[:, nv + 8] = 1.0
        G = np.zeros((cols, nv))
        G[:nv] = model.A_v.T
        G[nv:nv + 4, 0:4] = np.eye(4)
        G[nv + 4:nv + 8] = model.B_v.T
        G[nv + 8] = model.c_v
        self._G = G
        self._steps = [(self.F[j], self.F[j + 1, :nv]) for j in range(T)]
        self._psi0 = self.F[0, :nv]

    def run(self, psi0: np.ndarray, d: np.ndarray | None) -> None:
        np.copyto(self._psi0, psi0)
        self._d[...] = 0.0 if d is None else d[4:8]
        G, dot = self._G, np.dot
        for row, psi_next in self._steps:
            dot(row, G, out=psi_next)


class _ReliftedRollout(_Rollout):
    """Re-lifting after each step: only ν carries over, so a row holds the lift's features,

        row j = [ν_j, s_j, |s_j|, q_j = (h_j, s_j²), φ_j, d_ν, u_j, 1]      (s = ν_s before d)

    and one step is: [ν_{j+1}, s_{j+1}] = row j · G (G: C_v(A_v ψᵛ + B_v u + c_v) + d_ν and its
    z-score), then |s|, q = t[i] ⊙ t[j] and φ = exp(min([s, q, 1] · R, 0)) on row j + 1."""

    def __init__(self, model, T: int):
        obs = model.observables
        H, M = obs.n_hydro, obs.n_rbf
        index, R = obs.product_form()
        c_s, c_abs, c_q, c_phi = 4, 8, 12, 16 + H
        c_d = c_phi + M
        c_u, c_one = c_d + 4, c_d + 8
        super().__init__(model, T, c_one + 1)
        cols = self.F.shape[1]
        F = self.F
        self._d = F[:, c_d:c_d + 4]
        self.commands = F[:T, c_u:c_u + 4]
        F[:, c_one] = 1.0
        # [ν', s'] = row · G: ν' = A_v[:4] [ν, h, φ] + B_v[:4] u + c_v[:4] + d_ν
        A4, B4, c4 = model.A_v[:4], model.B_v[:4], model.c_v[:4]
        G = np.zeros((cols, 8))
        G[0:4, 0:4] = A4[:, 0:4].T
        G[c_q:c_q + H, 0:4] = A4[:, 4:4 + H].T
        G[c_phi:c_phi + M, 0:4] = A4[:, 4 + H:].T
        G[c_u:c_u + 4, 0:4] = B4.T
        G[c_one, 0:4] = c4
        G[:, 4:8] = G[:, 0:4] / obs.std  # s' = (ν' − d_ν − mean) / std
        G[c_one, 4:8] = (c4 - obs.mean) / obs.std
        G[c_d:c_d + 4, 0:4] = np.eye(4)
        self._G = G
        Rrow = np.zeros((cols, M))  # [s, q, 1] · R laid out on the row
        Rrow[c_s:c_s + 4] = R[:4]
        Rrow[c_q:c_q + H + 4] = R[4:4 + H + 4]
        Rrow[c_one] = R[-1]
        self._R = Rrow
        self._index = index
        self._gathered = np.zeros(len(index))
        self._g, self._f = self._gathered[:H + 4], self._gathered[H + 4:]
        self._e = np.zeros(M)
        self._zero = np.zeros(M)
        self._steps = [(F[j], F[j + 1], F[j + 1, 0:8], F[j + 1, c_s:c_abs], F[j + 1, c_abs:c_q],
                        F[j + 1, c_s:c_q], F[j + 1, c_q:c_phi], F[j + 1, c_phi:c_d])
                       for j in range(T)]
        self._nu0, self._h0, self._phi0 = F[0, 0:4], F[0, c_q:c_q + H], F[0, c_phi:c_d]
        self._H = H

    def run(self, psi0: np.ndarray, d: np.ndarray | None) -> None:
        H = self._H
        np.copyto(self._nu0, psi0[0:4])
        np.copyto(self._h0, psi0[4:4 + H])
        np.copyto(self._phi0, psi0[4 + H:])
        self._d[...] = 0.0 if d is None else d[4:8]
        G, R, index, gathered, g, f, e, zero = (self._G, self._R, self._index, self._gathered,
                                                self._g, self._f, self._e, self._zero)
        dot, absolute, multiply, minimum, exp = np.dot, np.abs, np.multiply, np.minimum, np.exp
        for row, nxt, nu_s, s, s_abs, t, q, phi in self._steps:
            dot(row, G, out=nu_s)
            absolute(s, out=s_abs)
            t.take(index, out=gathered, mode="clip")
            multiply(g, f, out=q)
            dot(nxt, R, out=e)
            minimum(e, zero, out=e)  # round-off guard: ‖s − c‖² ≥ 0
            exp(e, out=phi)
