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


class Rollout:
    """`steps` model steps of `rows` lifted states at once, the velocity first, the pose after.

    The pose never feeds back into the velocity recursion (design §2), so the step splits:

        ψᵛ_{j+1} = A_v ψᵛ_j + B_v u_j + c_v + [d_ν; 0]       (`run`, step by step; re-lifted
                                                              or linear, the subclasses)
        η_T = η_0 + Σ_j (Δt·J(ψ_j)·ν_j + d_η),   ψ_j = ψ_0 + Σ_{l<j} (Δt·r_l + d_ψ)   (`pose`)

    The trajectory lives in one block F (steps + 1, features, rows): F[j] is step j, one column
    per row, so every operand of the recursion is a contiguous block (no broadcasting, no
    buffered strided ufuncs; for one row the blocks are taken as vectors, numpy's matrix-vector
    product being about twice as fast as an (n, 1) one). The caller writes `commands`
    (steps, rows, 4): u_j of each row.
    Used by kpio-exact (one row, τ − 1 steps) and by the chain's propagated references (n rows,
    h steps)."""

    def __init__(self, model, steps: int, rows: int, width: int, c_d: int, c_u: int):
        self.dt = dt = float(model.dt_s)
        self.T = T = steps
        self.rows = rows
        self.F = np.zeros((T + 1, width, rows))
        self.commands = np.zeros((T, rows, 4))
        self._F_d = self.F[0:T, c_d:c_d + 4]
        self._F_u = self.F[0:T, c_u:c_u + 4]
        self._commands_t = self.commands.transpose(0, 2, 1)
        # the pose sums as one product P = L·Y per component c ∈ (x, y, z, ψ):
        #   Y[c] = [Δt-rates ν_c,0 … ν_c,T−1 (zero for x, y: they are rotated), η_0,c, d_c],
        #   P[c, j] = η_0,c + Δt·Σ_{l<j} ν_c,l + j·d_c   (so P[ψ, j] = ψ_j, P[z, T] = z_T)
        self._Y = np.zeros((4, T + 2, rows))
        L = np.zeros((T + 1, T + 2))
        L[:, 0:T] = dt * np.tri(T + 1, T, -1)
        L[:, T] = 1.0
        L[:, T + 1] = np.arange(T + 1)
        self._L = L
        self._P = np.zeros((4, T + 1, rows))
        self._psi = self._P[3, 0:T].reshape(-1)  # ψ_j of every step and row, flat
        self._heading = np.zeros(T * rows, dtype=np.complex128)
        self._xy_rate = np.zeros(T * rows, dtype=np.complex128)  # (u_j + i·v_j), then rotated
        self._xy_rate_f = self._xy_rate.view(float).reshape(T, rows, 2)
        self._xy_sum = np.zeros(rows, dtype=np.complex128)
        self._dt_ones = np.full(T, dt, dtype=np.complex128)

    def _operand(self, block: np.ndarray) -> np.ndarray:
        """A (features, rows) block as the recursion's operand: a vector for one row."""
        return block[:, 0] if self.rows == 1 else block

    def _place_inputs(self, d: np.ndarray | None) -> None:
        """The commands and d_ν (rows, 8 or None) into every step's block."""
        np.copyto(self._F_u, self._commands_t)
        if d is not None:
            np.copyto(self._F_d, d[:, 4:8].T)

    def pose(self, eta0: np.ndarray, d: np.ndarray | None, out: np.ndarray) -> np.ndarray:
        """out (rows, 8) = [η_T, ν_T] from η_0 (rows, 4) and the rolled velocities (`run`)."""
        T, F, Y = self.T, self.F, self._Y
        np.copyto(out[:, 4:8], F[T, 0:4].T)
        if T == 0:
            np.copyto(out[:, 0:4], eta0)
            return out
        np.copyto(Y[2:4, 0:T], F[0:T, 2:4].transpose(1, 0, 2))  # w_j, r_j
        np.copyto(Y[:, T], eta0.T)
        if d is not None:
            np.copyto(Y[:, T + 1], d[:, 0:4].T)
        np.matmul(self._L, Y, out=self._P)
        np.cos(self._psi, out=self._heading.real)
        np.sin(self._psi, out=self._heading.imag)
        np.copyto(self._xy_rate_f, F[0:T, 0:2].transpose(0, 2, 1))
        np.multiply(self._xy_rate, self._heading, out=self._xy_rate)  # J(ψ_j)·(u_j, v_j)
        np.matmul(self._dt_ones, self._xy_rate.reshape(T, self.rows), out=self._xy_sum)
        np.copyto(out[:, 0:4], self._P[:, T].T)  # [x_0 + T·d_x, y_0 + T·d_y, z_T, ψ_T]
        out_xy = out[:, 0:2].view(np.complex128)[:, 0]
        np.add(out_xy, self._xy_sum, out=out_xy)
        return out


class LinearRollout(Rollout):
    """No re-lifting: step j's block is [ψᵛ_j, d_ν, u_j, 1] and ψᵛ_{j+1} = G·F[j]."""

    def __init__(self, model, steps: int, rows: int):
        nv = model.observables.size
        c_d, c_u, c_one = nv, nv + 4, nv + 8
        super().__init__(model, steps, rows, c_one + 1, c_d, c_u)
        self.F[:, c_one] = 1.0
        G = np.zeros((nv, c_one + 1))
        G[:, 0:nv] = model.A_v
        G[0:4, c_d:c_d + 4] = np.eye(4)
        G[:, c_u:c_u + 4] = model.B_v
        G[:, c_one] = model.c_v
        self._G = G
        op = self._operand
        self._steps = [(op(self.F[j]), op(self.F[j + 1, 0:nv])) for j in range(steps)]
        self._psi0 = self.F[0, 0:nv]

    def run(self, psi0: np.ndarray, d: np.ndarray | None) -> None:
        """The velocity recursion from ψᵛ_0 (rows, size) with d (rows, 8, or None: zero)."""
        np.copyto(self._psi0, psi0.T)
        self._place_inputs(d)
        G, dot = self._G, np.dot
        for block, psi_next in self._steps:
            dot(G, block, out=psi_next)


class ReliftedRollout(Rollout):
    """Re-lifting after each step: only ν carries over, so step j's block holds the lift's
    features (`Observables.product_form`),

        F[j] = [ν_j, s_j, |s_j|, q_j = (h_j, s_j²), φ_j, d_ν, u_j, 1]ᵀ

    and one step is [ν_{j+1}, s_{j+1}] = G·F[j] (G: C_v(A_v ψᵛ + B_v u + c_v) + d_ν and its
    z-score), then |s|, q = t[i] ⊙ t[j] and φ = exp(min(R·[s, q, 1], 0)) on F[j + 1].
    `lift_with_d`: whether s (the lift's input) includes d_ν (the chain re-lifts its state
    ν + d_ν) or not (kpio-exact lifts the model's ν and adds d_ν to the state after)."""

    def __init__(self, model, steps: int, rows: int, *, lift_with_d: bool):
        obs = model.observables
        H, M = obs.n_hydro, obs.n_rbf
        index, R = obs.product_form()
        c_s, c_abs, c_q, c_phi = 4, 8, 12, 16 + H
        c_d = c_phi + M
        c_u, c_one = c_d + 4, c_d + 8
        super().__init__(model, steps, rows, c_one + 1, c_d, c_u)
        F = self.F
        F[:, c_one] = 1.0
        # [ν', s'] = G·F[j]: ν' = A_v[:4] [ν, h, φ] + B_v[:4] u + c_v[:4] + d_ν, s' = (ν' − mean) / std
        A4, B4, c4 = model.A_v[:4], model.B_v[:4], model.c_v[:4]
        G = np.zeros((8, c_one + 1))
        G[0:4, 0:4] = A4[:, 0:4]
        G[0:4, c_q:c_q + H] = A4[:, 4:4 + H]
        G[0:4, c_phi:c_phi + M] = A4[:, 4 + H:]
        G[0:4, c_u:c_u + 4] = B4
        G[0:4, c_one] = c4
        G[0:4, c_d:c_d + 4] = np.eye(4) if lift_with_d else 0.0
        G[4:8] = G[0:4] / obs.std[:, np.newaxis]
        G[4:8, c_one] = (c4 - obs.mean) / obs.std
        G[0:4, c_d:c_d + 4] = np.eye(4)
        self._G = G
        Rt = np.zeros((M, c_one + 1))  # R·[s, q, 1] laid out on the block
        Rt[:, c_s:c_s + 4] = R[:4].T
        Rt[:, c_q:c_q + H + 4] = R[4:4 + H + 4].T
        Rt[:, c_one] = R[-1]
        self._R = Rt
        self._index = index
        op = self._operand
        self._gathered = op(np.zeros((len(index), rows)))
        self._g, self._f = self._gathered[:H + 4], self._gathered[H + 4:]
        self._e = op(np.zeros((M, rows)))
        self._zero = np.zeros_like(self._e)  # an array operand: cheaper than a scalar's conversion
        self._steps = [tuple(op(b) for b in (F[j], F[j + 1], F[j + 1, 0:8], F[j + 1, c_s:c_abs],
                                             F[j + 1, c_abs:c_q], F[j + 1, c_s:c_q],
                                             F[j + 1, c_q:c_phi], F[j + 1, c_phi:c_d]))
                       for j in range(steps)]
        self._nu0, self._h0, self._phi0 = F[0, 0:4], F[0, c_q:c_q + H], F[0, c_phi:c_d]
        self._H = H

    def run(self, psi0: np.ndarray, d: np.ndarray | None) -> None:
        """The velocity recursion from ψᵛ_0 (rows, size) with d (rows, 8, or None: zero)."""
        H = self._H
        np.copyto(self._nu0, psi0[:, 0:4].T)
        np.copyto(self._h0, psi0[:, 4:4 + H].T)
        np.copyto(self._phi0, psi0[:, 4 + H:].T)
        self._place_inputs(d)
        G, R, index, gathered, g, f, e, zero = (self._G, self._R, self._index, self._gathered,
                                                self._g, self._f, self._e, self._zero)
        dot, absolute, multiply, minimum, exp = np.dot, np.abs, np.multiply, np.minimum, np.exp
        for block, nxt, nu_s, s, s_abs, t, q, phi in self._steps:
            dot(G, block, out=nu_s)
            absolute(s, out=s_abs)
            t.take(index, axis=0, out=gathered, mode="clip")
            multiply(g, f, out=q)
            dot(R, nxt, out=e)
            minimum(e, zero, out=e)  # round-off guard: ‖s − c‖² ≥ 0
            exp(e, out=phi)
