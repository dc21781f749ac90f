"""Rows of lifted states stepped together through the Koopman model (design §2), batched.

Each row is x̄ = [η, ψᵛ]: η = [x, y, z, ψ] (world NED, m, rad — yaw unwrapped) and ψᵛ the lifted
velocity. One `step` advances every row:

    η   += Δt·J(ψ)·ν (+ d_η)            J rotates (u, v) by the row's own yaw
    ψᵛ  ← A_v ψᵛ + B_v u + c_v (+ d_ν)   then, when re-lifting, ψᵛ ← ψᵛ(ν)

Horizontal pairs are handled as complex numbers x + iy (views made once), so a rotation by the
row's yaw is one product with e^{iψ} (`heading`). Everything is preallocated; no numpy memory is
allocated per step. Used by the chain's links and by its propagated references.
"""

from __future__ import annotations

import numpy as np

Q = 8


class LiftedBatch:
    """`rows` lifted states of `model`, with the scratch their batched step needs."""

    def __init__(self, model, rows: int, relift: bool):
        self.model = model
        self.relift = relift
        self.dt = float(model.dt_s)
        nv = model.observables.size
        self.N = 4 + nv
        self.eta = np.zeros((rows, 4))
        self.psi = np.zeros((rows, nv))
        self.rot = np.zeros((rows, 1), dtype=np.complex128)
        """e^{iψ} of each row's yaw, refreshed by `heading()`."""
        self._rot_re, self._rot_im = self.rot.real[:, 0], self.rot.imag[:, 0]
        self._A_vT = np.ascontiguousarray(model.A_v.T)
        self._B_vT = np.ascontiguousarray(model.B_v.T)
        self._c_v = np.asarray(model.c_v, dtype=float).copy()
        self._psi_next = np.zeros((rows, nv))
        self._bu = np.zeros((rows, nv))
        self._nu = np.zeros((rows, 4))
        self._xy_rate = np.zeros((rows, 1), dtype=np.complex128)
        self._wr_step = np.zeros((rows, 2))
        self._eta_xy = self.eta[:, 0:2].view(np.complex128)
        self._eta_zpsi = self.eta[:, 2:4]
        self._eta_yaw = self.eta[:, 3]
        self._psi_uv = self.psi[:, 0:2].view(np.complex128)
        self._psi_wr = self.psi[:, 2:4]
        self._psi_nu = self.psi[:, 0:4]

    def heading(self) -> np.ndarray:
        """Refresh and return e^{iψ} (rows, 1) from each row's yaw."""
        np.cos(self._eta_yaw, out=self._rot_re)
        np.sin(self._eta_yaw, out=self._rot_im)
        return self.rot

    def step(self, U: np.ndarray, d: np.ndarray | None = None,
             correction: np.ndarray | None = None) -> None:
        """One model step of every row under commands U (rows, 4), with the discrepancy d
        (rows, 8) added to the measured components and `correction` (rows, N) subtracted after
        the step (an observer's −K·innovation). Uses `rot` as last refreshed by `heading()`."""
        np.multiply(self._psi_uv, self.rot, out=self._xy_rate)
        np.multiply(self._xy_rate, self.dt, out=self._xy_rate)
        self._eta_xy += self._xy_rate
        np.multiply(self._psi_wr, self.dt, out=self._wr_step)
        self._eta_zpsi += self._wr_step
        np.matmul(self.psi, self._A_vT, out=self._psi_next)
        np.matmul(U, self._B_vT, out=self._bu)
        self._psi_next += self._bu
        self._psi_next += self._c_v
        if d is not None:
            self.eta += d[:, 0:4]
            self._psi_next[:, 0:4] += d[:, 4:8]
        np.copyto(self.psi, self._psi_next)
        if correction is not None:
            self.eta -= correction[:, 0:4]
            self.psi -= correction[:, 4:self.N]
        if self.relift:
            np.copyto(self._nu, self._psi_nu)
            self.model.observables.lift_batch(self._nu, out=self.psi)

    def outputs(self, out: np.ndarray) -> np.ndarray:
        """C_c x̄ of every row: [η, ν] (rows, 8) into out."""
        out[:, 0:4] = self.eta
        out[:, 4:8] = self._psi_nu
        return out
