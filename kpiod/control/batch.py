"""Lifted states stepped together through the Koopman model (design §2), batched, one column per row.

Each row is x̄ = [η, ψᵛ]: η = [x, y, z, ψ] (world NED, m, rad — yaw unwrapped) and ψᵛ the lifted
velocity. A model step with the discrepancy d (eq. 13, E = C_cᵀ) is

    η   += Δt·J(ψ)·ν + d_η               J rotates (u, v) by the row's own yaw
    ψᵛ  ← A_v ψᵛ + B_v u + c_v + [d_ν; 0]  then, when re-lifting, ψᵛ ← ψᵛ(ν)

Every block is features × rows (one column per row), so every operand is a contiguous block and
one step is one product G·F over all rows. The yaw enters through the features ν_x·cos ψ,
ν_y·cos ψ, ν_x·sin ψ, ν_y·sin ψ (one product of two whole blocks), on which J(ψ)·ν is linear.
`LiftedBatch` (the chain's links) steps rows one tick at a time with an observer's correction;
`Rollout` rolls rows over many steps, the velocity first and the pose after. Re-lifting uses
`Observables.product_form` (`Relift`). Everything is preallocated; no numpy memory is allocated
per step.
"""

from __future__ import annotations

import numpy as np

Q = 8


class Relift:
    """ψᵛ's non-linear features of the z-scored velocity s on a features × rows block
    (`Observables.product_form`):

        q = t[i] ⊙ t[j]  (t = [s, |s|]; q = [h_1 … h_H, s²]),   φ = exp(min(R·[s, q, 1], 0))

    given the block rows of s, |s|, q, φ and the constant 1. `bind(block)` gives the `run` for
    one block (a factor list that is a contiguous run of rows is a view, not a gather)."""

    def __init__(self, observables, width: int, rows: int, c_s: int, c_abs: int, c_q: int,
                 c_phi: int, c_one: int, operand=lambda block: block):
        index, R = observables.product_form()
        H, M = observables.n_hydro, observables.n_rbf
        factor_rows = np.where(index >= 4, c_abs + index - 4, c_s + index)
        self._halves = factor_rows[:H + 4], factor_rows[H + 4:]
        self._uses_abs = bool(np.any(index >= 4))
        self._rows = (c_s, c_abs, c_q, c_phi, c_phi + M)
        Rt = np.zeros((M, width))  # R·[s, q, 1] laid out on the block
        Rt[:, c_s:c_s + 4] = R[:4].T
        Rt[:, c_q:c_q + H + 4] = R[4:4 + H + 4].T
        Rt[:, c_one] = R[-1]
        self.R = Rt
        self._operand = operand
        self._e = operand(np.zeros((M, rows)))
        self._zero = np.zeros_like(self._e)  # an array operand: cheaper than a scalar's conversion
        self._gathered = operand(np.zeros((2 * (H + 4), rows)))

    def bind(self, block: np.ndarray) -> BoundRelift:
        """The re-lift of this block (features, rows)."""
        c_s, c_abs, c_q, c_phi, c_end = self._rows
        op = self._operand
        first, second = self._halves
        if all(np.array_equal(h, np.arange(h[0], h[0] + len(h))) for h in (first, second)):
            gather = None  # e.g. no hydrodynamic terms: q = s ⊙ s
            f, g = op(block[first[0]:first[0] + len(first)]), op(block[second[0]:second[0] + len(second)])
        else:
            lo = min(c_s, c_abs)
            gather = (op(block[lo:max(c_s, c_abs) + 4]), np.concatenate([first, second]) - lo, self._gathered)
            f, g = self._gathered[:len(first)], self._gathered[len(first):]
        s_abs = op(block[c_abs:c_abs + 4]) if self._uses_abs else None
        return BoundRelift(op(block[c_s:c_s + 4]), s_abs, gather, f, g, op(block[c_q:c_phi]), self.R,
                           op(block), self._e, self._zero, op(block[c_phi:c_end]))


class BoundRelift:
    """One block's re-lift (`Relift.bind`): `run()` fills |s|, q and φ from s."""

    __slots__ = ("_s", "_s_abs", "_gather", "_f", "_g", "_q", "_R", "_block", "_e", "_zero", "_phi")

    def __init__(self, s, s_abs, gather, f, g, q, R, block, e, zero, phi):
        self._s, self._s_abs, self._gather, self._f, self._g, self._q = s, s_abs, gather, f, g, q
        self._R, self._block, self._e, self._zero, self._phi = R, block, e, zero, phi

    def run(self) -> None:
        if self._s_abs is not None:
            np.absolute(self._s, out=self._s_abs)
        if self._gather is not None:
            t, index, gathered = self._gather
            t.take(index, axis=0, out=gathered, mode="clip")
        np.multiply(self._f, self._g, out=self._q)
        e = self._e
        np.dot(self._R, self._block, out=e)
        np.minimum(e, self._zero, out=e)  # round-off guard: ‖s − c‖² ≥ 0
        np.exp(e, out=self._phi)


class LiftedBatch:
    """`rows` lifted states of `model` with an observer's correction, one column per row.

    The block F holds, row-wise,

        state   [η | velocity state | d | ψ, ψ | ν_x, ν_y, ν_x, ν_y]   (the product G·F writes these)
        inputs  [c | (re-lift features) | u | 1]                         c: the correction
        yaw     P = [ν_x cos ψ, ν_y cos ψ, ν_x sin ψ, ν_y sin ψ]         (refreshed by `step`)

    so that η' = η + d_η + Δt·[J(ψ)(ν_x, ν_y), w, r] − c_η and d' = d − c_d are rows of G, and
    the velocity state as the subclass says (the repeated rows are the same rows of G: every
    operand of the step is a whole contiguous block). The caller writes `commands` (4, rows)
    and `correction` (n_c, rows: the entries `correction_index` of w = [η, ψᵛ, d], world frame)
    before `step`; `heading()` refreshes cos ψ, sin ψ and `rot` = e^{iψ} (rows,).
    """

    def __init__(self, model, rows: int, velocity: int, corrected: list[int], extra: int):
        """velocity: rows of the velocity state; corrected: the entries of w in it that the
        correction reaches; extra: rows of the re-lift's features."""
        self.model = model
        self.dt = dt = float(model.dt_s)
        self.N = N = 4 + model.observables.size
        self.c_d = c_d = 4 + velocity
        c_yaw = c_d + Q
        self.c_pair = c_pair = c_yaw + 2
        S = c_pair + 4
        # the correction's horizontal pairs first (turned to the world frame by the caller)
        self.correction_index = np.array([0, 1, N, N + 1, 2, 3, *corrected, *range(N + 2, N + Q)],
                                         dtype=np.intp)
        c_k = S
        self.c_extra = c_extra = c_k + len(self.correction_index)
        self.c_u = c_u = c_extra + extra
        self.c_one = c_one = c_u + 4
        c_P = c_one + 1
        self.F = F = np.zeros((c_P + 4, rows))
        F[c_one] = 1.0
        self.eta = F[0:4]
        self.nu = F[4:8]
        self.d = F[c_d:c_d + Q]
        """Discrepancy (8, rows) added to the measured components every step."""
        self.commands = F[c_u:c_u + 4]
        """u of each row for the next step (4, rows), written by the caller."""
        self.correction = F[c_k:c_extra]
        """Subtracted from w after the step (n_c, rows), written by the caller."""
        self.rot = np.zeros(rows, dtype=np.complex128)
        """e^{iψ} of each row's yaw, refreshed by `heading()`."""
        self._yaw2 = F[c_yaw:c_yaw + 2]
        self._trig = np.zeros((4, rows))  # [cos ψ, cos ψ, sin ψ, sin ψ]
        self._rot_parts = self.rot.view(float).reshape(rows, 2).T, self._trig[0::2]  # (cos, sin) rows
        self._pairs = F[c_pair:c_pair + 4]
        self._P = F[c_P:c_P + 4]
        self._next = np.zeros((S, rows))
        self._state = F[0:S]
        self._outputs_t = F[0:8].T
        self._G = G = np.zeros((S, F.shape[0]))
        G[0:4, 0:4] = np.eye(4)
        G[0:4, c_d:c_d + 4] += np.eye(4)  # d_η
        G[2, 6] = G[3, 7] = dt  # z += Δt·w, ψ += Δt·r
        G[0, c_P], G[0, c_P + 3] = dt, -dt  # x += Δt·(ν_x cos ψ − ν_y sin ψ)
        G[1, c_P + 2], G[1, c_P + 1] = dt, dt  # y += Δt·(ν_x sin ψ + ν_y cos ψ)
        G[c_d:c_d + Q, c_d:c_d + Q] = np.eye(Q)
        for r, w in enumerate(self.correction_index, start=c_k):
            G[w if w < N else c_d + w - N, r] -= 1.0  # η, ψᵛ entry j into velocity row j, d

    def _finish(self) -> None:
        """The repeated state rows: ψ twice, (ν_x, ν_y) twice — the same rows of G."""
        G, c = self._G, self.c_pair
        G[c - 2:c] = G[3]
        G[c:c + 2] = G[c + 2:c + 4] = G[4:6]

    def heading(self) -> np.ndarray:
        """Refresh cos ψ, sin ψ of each row's yaw; return `rot` = e^{iψ} (rows,)."""
        np.cos(self._yaw2, out=self._trig[0:2])
        np.sin(self._yaw2, out=self._trig[2:4])
        np.copyto(*self._rot_parts)
        return self.rot

    def step(self) -> None:
        """One model step of every row with the correction, with the heading as last refreshed."""
        np.multiply(self._pairs, self._trig, out=self._P)
        np.dot(self._G, self.F, out=self._next)
        np.copyto(self._state, self._next)

    def start(self, eta: np.ndarray, nu: np.ndarray) -> None:
        """Every row at η (4,), ψᵛ(ν) (ν (4,)), d = 0."""
        eta, nu = np.asarray(eta, dtype=float), np.asarray(nu, dtype=float)
        self.eta[...] = eta[:, np.newaxis]
        self.d[...] = 0.0
        self._yaw2[...] = eta[3]
        self._pairs[...] = np.tile(nu[0:2], 2)[:, np.newaxis]

    def outputs(self, out: np.ndarray) -> np.ndarray:
        """C_c x̄ of every row: [η, ν] (rows, 8) into out."""
        np.copyto(out, self._outputs_t)
        return out


class LinearBatch(LiftedBatch):
    """No re-lifting: the velocity state is ψᵛ itself, ψᵛ' = A_v ψᵛ + B_v u + c_v + [d_ν; 0] − c_ψ."""

    def __init__(self, model, rows: int):
        nv = model.observables.size
        super().__init__(model, rows, nv, list(range(4, 4 + nv)), 0)
        G, F = self._G, self.F
        d = self.c_d
        G[4:4 + nv, 4:4 + nv] = model.A_v
        G[4:8, d + 4:d + 8] += np.eye(4)  # d_ν
        G[4:4 + nv, self.c_u:self.c_u + 4] = model.B_v
        G[4:4 + nv, self.c_one] = model.c_v
        self.psi = F[4:4 + nv]
        self._finish()
        self._lift = np.zeros(nv)

    def start(self, eta, nu) -> None:
        super().start(eta, nu)
        self.psi[...] = self.model.observables.lift(np.asarray(nu, dtype=float), out=self._lift)[:, None]


class ReliftedBatch(LiftedBatch):
    """Re-lifting after each step: the velocity state is [ν, s] (s = (ν − mean)/std), with the
    lift's features |s|, q, φ among the inputs (`Relift`). ν' = A_v[:4]·[ν, h, φ] + B_v[:4] u +
    c_v[:4] + d_ν − c_ν and its z-score s' are the product; |s'|, q', φ' follow."""

    def __init__(self, model, rows: int):
        obs = model.observables
        H, M = obs.n_hydro, obs.n_rbf
        super().__init__(model, rows, 8, [4, 5, 6, 7], 4 + H + 4 + M)
        G, F = self._G, self.F
        d = self.c_d
        c_abs = self.c_extra
        c_q, c_phi = c_abs + 4, c_abs + 8 + H
        A4 = model.A_v[:4]
        G[4:8, 4:8] = A4[:, 0:4]
        G[4:8, c_q:c_q + H] = A4[:, 4:4 + H]
        G[4:8, c_phi:c_phi + M] = A4[:, 4 + H:]
        G[4:8, d + 4:d + 8] += np.eye(4)  # d_ν
        G[4:8, self.c_u:self.c_u + 4] = model.B_v[:4]
        G[4:8, self.c_one] = model.c_v[:4]
        G[8:12] = G[4:8] / obs.std[:, np.newaxis]
        G[8:12, self.c_one] -= obs.mean / obs.std
        self._finish()
        self._observables = obs
        self._s = F[8:12]
        self._relift = Relift(obs, F.shape[0], rows, 8, c_abs, c_q, c_phi, self.c_one).bind(F).run

    def step(self) -> None:
        super().step()
        self._relift()

    def start(self, eta, nu) -> None:
        super().start(eta, nu)
        obs = self._observables
        nu = np.asarray(nu, dtype=float)
        self.nu[...] = nu[:, np.newaxis]
        self._s[...] = ((nu - obs.mean) / obs.std)[:, np.newaxis]
        self._relift()


class Rollout:
    """`steps` model steps of `rows` lifted states at once, the velocity first, the pose after.

    The pose never feeds back into the velocity recursion (design §2), so the step splits:

        ψᵛ_{j+1} = A_v ψᵛ_j + B_v u_j + c_v + [d_ν; 0]       (`run`, step by step; re-lifted
                                                              or linear, the subclasses)
        η_T = η_0 + Σ_j (Δt·J(ψ_j)·ν_j + d_η),   ψ_j = ψ_0 + Σ_{l<j} (Δt·r_l + d_ψ)   (`pose`)

    The trajectory lives in one block F (steps + 1, features, rows): F[j] is step j, one column
    per row (for one row the blocks are taken as vectors, numpy's matrix-vector product being
    about twice as fast as an (n, 1) one). The caller writes the start (`eta0` (4, rows) and the
    subclass's velocity start) and `commands` (steps, 4, rows): u_j of each row.
    Used by kpio-exact (one row, τ − 1 steps) and by the chain's propagated references (n rows,
    h steps)."""

    def __init__(self, model, steps: int, rows: int, width: int, c_d: int, c_u: int):
        self.dt = dt = float(model.dt_s)
        self.T = T = steps
        self.rows = rows
        self.F = np.zeros((T + 1, width, rows))
        self.commands = np.zeros((T, 4, rows))
        self._F_d = self.F[0:T, c_d:c_d + 4]
        self._F_u = self.F[0:T, c_u:c_u + 4]
        # the pose sums as one product P = L·Y per component c ∈ (x, y, z, ψ):
        #   Y[c] = [Δt-rates ν_c,0 … ν_c,T−1 (zero for x, y: they are rotated), η_0,c, d_c],
        #   P[c, j] = η_0,c + Δt·Σ_{l<j} ν_c,l + j·d_c   (so P[ψ, j] = ψ_j, P[z, T] = z_T)
        self._Y = np.zeros((4, T + 2, rows))
        self.eta0 = self._Y[:, T]
        """η_0 of each row (4, rows), written by the caller."""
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

    def _place_inputs(self, d_nu: np.ndarray | None) -> None:
        """The commands and d_ν (4, rows, or None) into every step's block."""
        np.copyto(self._F_u, self.commands)
        if d_nu is not None:
            np.copyto(self._F_d, d_nu)

    def pose(self, d_eta: np.ndarray | None, out: np.ndarray) -> np.ndarray:
        """out (rows, 8) = [η_T, ν_T] from `eta0`, d_η (4, rows, or None) and the rolled
        velocities (`run`)."""
        T, F, Y = self.T, self.F, self._Y
        np.copyto(out[:, 4:8], F[T, 0:4].T)
        if T == 0:
            np.copyto(out[:, 0:4], self.eta0.T)
            return out
        np.copyto(Y[2:4, 0:T], F[0:T, 2:4].transpose(1, 0, 2))  # w_j, r_j
        if d_eta is not None:
            np.copyto(Y[:, T + 1], d_eta)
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
    """No re-lifting: step j's block is [ψᵛ_j, d_ν, u_j, 1] and ψᵛ_{j+1} = G·F[j]. The caller
    writes `psi0` (size, rows)."""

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
        self.psi0 = self.F[0, 0:nv]

    def run(self, d_nu: np.ndarray | None) -> None:
        """The velocity recursion from `psi0` with d_ν (4, rows, or None: zero)."""
        self._place_inputs(d_nu)
        G, dot = self._G, np.dot
        for block, psi_next in self._steps:
            dot(G, block, out=psi_next)


class ReliftedRollout(Rollout):
    """Re-lifting after each step: only ν carries over, so step j's block holds the lift's
    features (`Relift`),

        F[j] = [ν_j, s_j, |s_j|, q_j = (h_j, s_j²), φ_j, d_ν, u_j, 1]ᵀ

    and one step is [ν_{j+1}, s_{j+1}] = G·F[j] (G: C_v(A_v ψᵛ + B_v u + c_v) + d_ν and its
    z-score), then the re-lift of F[j + 1]. The caller writes `nu0` (4, rows); ψᵛ_0 = ψᵛ(ν_0).
    `lift_with_d`: whether s (the lift's input) includes d_ν (the chain re-lifts its state
    ν + d_ν) or not (kpio-exact lifts the model's ν and adds d_ν to the state after)."""

    def __init__(self, model, steps: int, rows: int, *, lift_with_d: bool):
        obs = model.observables
        H, M = obs.n_hydro, obs.n_rbf
        c_s, c_abs, c_q, c_phi = 4, 8, 12, 16 + H
        c_d = c_phi + M
        c_u, c_one = c_d + 4, c_d + 8
        width = c_one + 1
        super().__init__(model, steps, rows, width, c_d, c_u)
        F = self.F
        F[:, c_one] = 1.0
        # [ν', s'] = G·F[j]: ν' = A_v[:4] [ν, h, φ] + B_v[:4] u + c_v[:4] + d_ν, s' = (ν' − mean) / std
        A4, B4, c4 = model.A_v[:4], model.B_v[:4], model.c_v[:4]
        G = np.zeros((8, width))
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
        op = self._operand
        self._mean, self._std = (op(np.repeat(v[:, np.newaxis], rows, axis=1)) for v in (obs.mean, obs.std))
        relift = Relift(obs, width, rows, c_s, c_abs, c_q, c_phi, c_one, op)
        self._steps = [(op(F[j]), op(F[j + 1, 0:8]), relift.bind(F[j + 1]).run) for j in range(steps)]
        self._start = (op(F[0, 0:4]), op(F[0, c_s:c_abs]), relift.bind(F[0]).run)
        self.nu0 = F[0, 0:4]

    def run(self, d_nu: np.ndarray | None) -> None:
        """The velocity recursion from ψᵛ(`nu0`) with d_ν (4, rows, or None: zero)."""
        nu0, s0, relift0 = self._start
        np.subtract(nu0, self._mean, out=s0)  # s_0 = (ν_0 − mean) / std, as the lift
        np.divide(s0, self._std, out=s0)
        relift0()
        self._place_inputs(d_nu)
        G, dot = self._G, np.dot
        for block, nu_s, relift in self._steps:
            dot(G, block, out=nu_s)
            relift()
