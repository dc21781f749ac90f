"""The sequential PI observer-predictor chain of the paper (eq. 20), batched across links.

For i = 1 … n, h = τ/n (ticks), link i predicts x_e[k + i·h]:

    w₁[k+1] = A_e w₁[k] + B_e u[k − (n−1)h] − K_e1 (C_e w₁[k−h] − y[k])
    wᵢ[k+1] = A_e wᵢ[k] + B_e u[k − (n−i)h] − K_ei C_e (wᵢ[k−h] − wᵢ₋₁[k])

w = [z, d]: z the lifted state x̄ = [η, ψᵛ] (design §2), d the integrated discrepancy added to the
measured components (E = C_cᵀ). KPO is the same chain without d (`integral=False`). The model
step is A(ψ) z + B u + c with J(ψ) taken from the yaw each link holds; the gain is
yaw-equivariant, K(ψ) = T(ψ) K₀ R(ψ)ᵀ: the horizontal innovation components are rotated into
the link's heading frame, and the horizontal rows of the correction back out of it, so one
stability check covers every heading. Every yaw difference is wrapped; yaw itself is not.

Optional re-lifting: after each step ψᵛ ← ψᵛ(ν) (the stability check is then made on the
re-lifted, reduced model, `control/extended.py`).

All links advance together: one batched matmul per term, all arrays preallocated; `advance`
allocates no numpy memory.
"""

from __future__ import annotations

import numpy as np

from kpiod.control.angles import wrap_array
from kpiod.control.ring import RingBuffer

Q = 8


class ChainPredictor:
    """n links of the KPIO (integral=True) or KPO (integral=False) chain over a delay of τ ticks.

    Use per tick: `observe(y, valid)` with the tick's measurement, read `prediction` (ŷ[k+τ],
    computed from data up to k−1), then `advance(u_applied)` with the command actually applied
    at tick k.
    """

    def __init__(self, model, gain: np.ndarray, tau_ticks: int, n: int, *,
                 integral: bool = True, relift: bool = False):
        if tau_ticks < 0 or n < 1 or (tau_ticks % n) != 0:
            raise ValueError(f"the chain needs τ/n whole: τ = {tau_ticks} ticks, n = {n}")
        self.model = model
        self.tau = tau_ticks
        self.n = n
        self.h = tau_ticks // n
        self.integral = integral
        self.relift = relift
        obs = model.observables
        self.nv = nv = obs.size
        self.N = 4 + nv
        self.n_e = self.N + (Q if integral else 0)
        gain = np.asarray(gain, dtype=float)
        if gain.ndim == 2:
            gain = np.broadcast_to(gain, (n, *gain.shape))
        if gain.shape != (n, self.n_e, Q):
            raise ValueError(f"chain gain must be ({n}, {self.n_e}, {Q}) or ({self.n_e}, {Q}), "
                             f"got {gain.shape}")
        self.K = np.ascontiguousarray(gain)
        self._A_vT = np.ascontiguousarray(model.A_v.T)
        self._B_vT = np.ascontiguousarray(model.B_v.T)
        self._c_v = np.asarray(model.c_v, dtype=float).copy()
        self.dt = float(model.dt_s)
        # states, one row per link
        self.eta = np.zeros((n, 4))
        self.psi = np.zeros((n, nv))
        self.d = np.zeros((n, Q))
        self.y_links = np.zeros((n, Q))  # C_e wᵢ[k] = [η, ν] of each link
        self.history = RingBuffer(self.h + 1, (n, Q))  # C_e wᵢ over ticks k−h … k
        self.commands = RingBuffer(self.tau - self.h + 1, (4,))
        self._lags = np.array([(n - 1 - i) * self.h for i in range(n)], dtype=np.intp)
        # scratch
        self._y = np.zeros(Q)
        self._mask = np.ones(Q)
        self._innov = np.zeros((n, Q))
        self._innov3 = self._innov[:, :, None]
        self._corr3 = np.zeros((n, self.n_e, 1))
        self._corr = self._corr3[:, :, 0]
        # complex views of the horizontal (x, y) pairs, made once (no per-tick allocation)
        self._rot = np.zeros((n, 1), dtype=np.complex128)  # e^{iψ} of each link's yaw
        self._rot_conj = np.zeros((n, 1), dtype=np.complex128)
        self._rot_re, self._rot_im = self._rot.real[:, 0], self._rot.imag[:, 0]
        self._xy_rate = np.zeros((n, 1), dtype=np.complex128)
        self._wr_step = np.zeros((n, 2))
        self._innov_xy = self._innov[:, 0:2].view(np.complex128)
        self._innov_yaw = self._innov[:, 3]
        self._corr_xy = self._corr[:, 0:2].view(np.complex128)
        self._corr_dxy = self._corr[:, self.N:self.N + 2].view(np.complex128) if integral else None
        self._eta_xy = self.eta[:, 0:2].view(np.complex128)
        self._eta_zpsi = self.eta[:, 2:4]
        self._eta_yaw = self.eta[:, 3]
        self._psi_uv = self.psi[:, 0:2].view(np.complex128)
        self._psi_wr = self.psi[:, 2:4]
        self._u = np.zeros((n, 4))
        self._psi_next = np.zeros((n, nv))
        self._bu = np.zeros((n, nv))
        self._nu = np.zeros((n, 4))
        self._lift1 = np.zeros(nv)
        self.prediction = self.y_links[n - 1]
        """ŷ[k+τ] = C_c z_n[k] (a view, updated in place)."""

    # --- life cycle -------------------------------------------------------------------------
    def reset(self, y, u0=None) -> None:
        """Start every link at the measured state y (8,), d = 0, history as if at rest."""
        self.model.observables.lift(np.asarray(y[4:8], dtype=float), out=self._lift1)
        self.eta[:] = y[0:4]
        self.psi[:] = self._lift1
        self.d[:] = 0.0
        self._refresh_outputs()
        self.history.fill(self.y_links)
        self.commands.fill(0.0 if u0 is None else u0)
        self._y[:] = y

    def observe(self, y, valid) -> None:
        """The tick's measurement y (8,) and which components are fresh and valid (bool, 8)."""
        np.copyto(self._y, y)
        np.copyto(self._mask, valid)

    # --- the update k → k+1 (eq. 20) ----------------------------------------------------------
    def advance(self, u_applied) -> None:
        self.commands.push(u_applied)
        self.commands.gather(self._lags, out=self._u)
        innov, rot = self._innov, self._rot
        past = self.history.ago(self.h)  # C_e wᵢ[k−h]
        np.subtract(past[0], self._y, out=innov[0])
        np.subtract(past[1:], self.y_links[:-1], out=innov[1:])
        wrap_array(self._innov_yaw, out=self._innov_yaw)
        np.multiply(innov[0], self._mask, out=innov[0])
        # horizontal pairs as complex numbers x + iy: a rotation by ψ is a product with e^{iψ}
        np.cos(self._eta_yaw, out=self._rot_re)
        np.sin(self._eta_yaw, out=self._rot_im)
        np.conjugate(rot, out=self._rot_conj)
        np.multiply(self._innov_xy, self._rot_conj, out=self._innov_xy)  # R(ψ)ᵀ: world → link
        np.matmul(self.K, self._innov3, out=self._corr3)  # K₀ · innovation, every link at once
        np.multiply(self._corr_xy, rot, out=self._corr_xy)  # T(ψ): back to world
        if self.integral:
            np.multiply(self._corr_dxy, rot, out=self._corr_dxy)
        # model step: η += Δt·J(ψ)·ν (+ d_η);  ψᵛ ← A_v ψᵛ + B_v u + c_v (+ d_ν)
        np.multiply(self._psi_uv, rot, out=self._xy_rate)
        np.multiply(self._xy_rate, self.dt, out=self._xy_rate)
        self._eta_xy += self._xy_rate
        np.multiply(self._psi_wr, self.dt, out=self._wr_step)
        self._eta_zpsi += self._wr_step
        np.matmul(self.psi, self._A_vT, out=self._psi_next)
        np.matmul(self._u, self._B_vT, out=self._bu)
        self._psi_next += self._bu
        self._psi_next += self._c_v
        corr = self._corr
        if self.integral:
            self.eta += self.d[:, 0:4]
            self._psi_next[:, 0:4] += self.d[:, 4:8]
            self.d -= corr[:, self.N:]
        np.copyto(self.psi, self._psi_next)
        self.eta -= corr[:, 0:4]
        self.psi -= corr[:, 4:self.N]
        if self.relift:
            np.copyto(self._nu, self.psi[:, 0:4])
            self.model.observables.lift_batch(self._nu, out=self.psi)
        self._refresh_outputs()
        self.history.push(self.y_links)

    # --- helpers ------------------------------------------------------------------------------
    def _refresh_outputs(self) -> None:
        self.y_links[:, 0:4] = self.eta
        self.y_links[:, 4:8] = self.psi[:, 0:4]
