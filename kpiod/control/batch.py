"""Rows of lifted states stepped together through the Koopman model (design §2), batched.

Each row is x̄ = [η, ψᵛ]: η = [x, y, z, ψ] (world NED, m, rad — yaw unwrapped) and ψᵛ the lifted
velocity. One `step` advances every row:

    η   += Δt·J(ψ)·ν + d_η               J rotates (u, v) by the row's own yaw
    ψᵛ  ← A_v ψᵛ + B_v u + c_v + [d_ν; 0]  then, when re-lifting, ψᵛ ← ψᵛ(ν)

(design §2 with the discrepancy of eq. 13). Horizontal pairs are handled as complex numbers
x + iy (views made once), so a rotation by the row's yaw is one product with e^{iψ}
(`heading`). Everything is preallocated; no numpy memory is allocated per step. Used by the
chain's links and by its propagated references.
"""

from __future__ import annotations

import numpy as np

Q = 8


class LiftedBatch:
    """`rows` lifted states of `model`, with the scratch their batched step needs.

    The rows live in one block X = [η | ψᵛ | d | u | 1 | c] (c: the correction, [c_z, c_d]) so
    the linear part of the step is one product,

        X·M = [η + d_η + Δt·(0, 0, w, r) − c_η,  A_v ψᵛ + B_v u + c_v + [d_ν; 0] − c_ψ,
               d − c_d,  Δt·(u, v)],

    after which only the horizontal rate is rotated by the row's yaw. The caller fills
    `commands` and `correction` (zero unless written) before `step`; `d` is kept across steps."""

    def __init__(self, model, rows: int, relift: bool):
        self.model = model
        self.relift = relift
        self.dt = dt = float(model.dt_s)
        nv = model.observables.size
        self.N = N = 4 + nv
        n_w = N + Q  # the state w = [η, ψᵛ, d]
        self.block = np.zeros((rows, n_w + 5 + n_w))
        self.block[:, n_w + 4] = 1.0
        self.eta = self.block[:, 0:4]
        self.psi = self.block[:, 4:N]
        self.d = self.block[:, N:n_w]
        """Discrepancy (rows, 8) added to the measured components every step (E = C_cᵀ)."""
        self.commands = self.block[:, n_w:n_w + 4]
        """u of each row for the next step (rows, 4), written by the caller."""
        self.correction = self.block[:, n_w + 5:]
        """Subtracted from [η, ψᵛ, d] after the step (an observer's −K·innovation), (rows, N + 8)."""
        self.rot = np.zeros(rows, dtype=np.complex128)
        """e^{iψ} of each row's yaw, refreshed by `heading()`."""
        self._rot_re, self._rot_im = self.rot.real, self.rot.imag
        M = np.zeros((self.block.shape[1], n_w + 2))
        M[0:n_w, 0:n_w] = np.eye(n_w)
        M[4:N, 4:N] = model.A_v.T
        M[6, 2] = M[7, 3] = dt  # z += Δt·w, ψ += Δt·r
        M[N:n_w, 0:8] += np.eye(Q)  # d adds to η and ν, and carries over
        M[n_w:n_w + 4, 4:N] = model.B_v.T
        M[n_w + 4, 4:N] = model.c_v
        M[n_w + 5:, 0:n_w] = -np.eye(n_w)
        M[4, n_w] = M[5, n_w + 1] = dt  # Δt·(u, v), rotated by the yaw after the product
        self._M = M
        self._next = np.zeros((rows, n_w + 2))
        self._next_w = self._next[:, 0:n_w]
        self._next_xy = self._next[:, 0:2].view(np.complex128)[:, 0]
        self._xy_rate = self._next[:, n_w:n_w + 2].view(np.complex128)[:, 0]
        self._w = self.block[:, 0:n_w]
        self._eta_yaw = self.eta[:, 3]
        self._psi_nu = self.psi[:, 0:4]
        self._nu = np.zeros((rows, 4))
        self._lift = model.observables.plan(self._nu, self.psi) if relift else None

    def heading(self) -> np.ndarray:
        """Refresh and return e^{iψ} (rows,) from each row's yaw."""
        np.cos(self._eta_yaw, out=self._rot_re)
        np.sin(self._eta_yaw, out=self._rot_im)
        return self.rot

    def step(self) -> None:
        """One model step of every row (then the correction, then the re-lift), with `rot` as
        last refreshed by `heading()`."""
        np.matmul(self.block, self._M, out=self._next)
        np.multiply(self._xy_rate, self.rot, out=self._xy_rate)  # J(ψ): body → world
        self._next_xy += self._xy_rate
        np.copyto(self._w, self._next_w)
        if self.relift:
            np.copyto(self._nu, self._psi_nu)
            self._lift.run()

    def outputs(self, out: np.ndarray) -> np.ndarray:
        """C_c x̄ of every row: [η, ν] (rows, 8) into out."""
        np.copyto(out, self.block[:, 0:8])
        return out
