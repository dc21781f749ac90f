"""The product forms of the re-lifted model steps: the fast path the loop runs.

`control/lifted.py` writes the predictors' model steps as the equations; this module computes the
re-lifted ones — what the shipped controllers run every tick — in fewer numpy calls, behind the
same interfaces (`ReliftedLinks` for `ExtendedStates`, `ReliftedRollout` for `Rollout`), and
`tests/test_control_batch_forms.py` checks them against the plain forms. Why they exist: a numpy
call costs ~1 µs here whatever its size, and the plain forms make four times as many per step
(docs/decisions/0030-predictor-fast-forms.md has the measurement). Three devices:

- Every state lives in a features × rows block F (one column per row) laid out so that one
  model step of every row is one product G·F: G holds A_v, B_v, c_v, E, the correction's −I and
  the z-scoring of ν, and writes the next state rows of F.
- The yaw enters through the features ν_x·cos ψ, ν_y·cos ψ, ν_x·sin ψ, ν_y·sin ψ (one product of
  two whole blocks), on which J(ψ)·ν is linear. A rollout's pose never feeds back into its
  velocity, so the horizontal position is summed over the whole trajectory after the velocity
  recursion.
- The re-lift in product form (`Observables.product_form`): the hydrodynamic terms and the
  squares are one product of two gathered factor blocks, the RBF exponents one product with R.

Per-step calls pass their outputs positionally (a keyword costs ~0.15 µs a call) on views made
once; a one-row block is taken as a vector (numpy's matrix-vector product is about twice as
fast as an (n, 1) one). Nothing is allocated per step.
"""

from __future__ import annotations

import numpy as np

from kpiod.control.lifted import ExtendedStates, Rollout

Q = 8


def link_states(model, rows: int, *, integral: bool, relift: bool, plain: bool = False):
    """The chain's link states: `ReliftedLinks` when re-lifting (the loop's form), else (or with
    `plain`) `lifted.ExtendedStates`."""
    if relift and not plain:
        return ReliftedLinks(model, rows, integral=integral)
    return ExtendedStates(model, rows, integral=integral, relift=relift)


def rollout(model, steps: int, rows: int, relift: str | None, *, plain: bool = False):
    """A rollout (`lifted.Rollout`'s interface): `ReliftedRollout` when re-lifting, else (or
    with `plain`) `lifted.Rollout`."""
    if relift is not None and not plain:
        return ReliftedRollout(model, steps, rows, relift)
    return Rollout(model, steps, rows, relift)


def _operand(block: np.ndarray) -> np.ndarray:
    """A (…, rows) block as an operand: without its rows axis when there is one row."""
    return block[..., 0] if block.shape[-1] == 1 else block


class _Blocks:
    """Consecutive named row blocks of F: `_Blocks(eta=4, nu=4)` has slices .eta, .nu, size 8."""

    def __init__(self, **sizes: int):
        start = 0
        for name, size in sizes.items():
            setattr(self, name, slice(start, start + size))
            start += size
        self.size = start


class ProductLift:
    """ψᵛ's non-linear entries in product form (`Observables.product_form`), the hydrodynamic
    terms re-ordered |·|-terms first:

        f = [s_a …, s],  g = [s_b …, s]     the factors (P = H + 4 rows each)
        f[:n_abs] ← |f[:n_abs]|             (the |s_a| of the terms |s_a|·s_a)
        q = f ⊙ g = [h, s²],   φ = exp(R·[s, q, 1])

    s the z-scored ν. Row i of f (of g) is component `factors[i]` (`factors[P + i]`) of s; row i
    of h is the model's hydrodynamic term `hydro_order[i]`. `R_rows(width, s, q, one)` lays R out
    on a block whose s, q and constant 1 sit at those rows.

    The lift's round-off guard exp(min(·, 0)) is left out: the expanded ‖s − c‖² can only come
    out negative when s is within round-off of a centre, where φ then exceeds 1 by O(ε)."""

    def __init__(self, observables):
        index, self._R = observables.product_form()
        self.H = H = observables.n_hydro
        self.M = observables.n_rbf
        self.P = P = H + 4
        first, second = index[:P], index[P:]
        absolute = first >= 4  # product_form's t = [s, |s|]
        self.hydro_order = np.concatenate([np.flatnonzero(absolute[:H]), np.flatnonzero(~absolute[:H])])
        self._pairs = np.concatenate([self.hydro_order, np.arange(H, P)])
        self.factors = np.concatenate([np.where(absolute, first - 4, first)[self._pairs],
                                       second[self._pairs]])
        self.n_abs = int(np.count_nonzero(absolute))
        self.gather_free = bool(np.array_equal(self.factors, np.tile(np.arange(4), 2)))
        """f = g = s (no hydrodynamic terms): the factors are s itself."""

    def R_rows(self, s: int, q: int, one: int) -> tuple[slice, np.ndarray]:
        """(the rows of a block R reads, R laid out on them (M, len)) for s at rows s … s + 4,
        q at q … q + P and the constant 1 at row `one`."""
        lo, hi = min(s, q, one), max(s + 4, q + self.P, one + 1)
        R = np.zeros((self.M, hi - lo))
        R[:, s - lo:s - lo + 4] = self._R[:4].T
        R[:, q - lo:q - lo + self.P] = self._R[4:4 + self.P][self._pairs].T
        R[:, one - lo] = self._R[-1]
        return slice(lo, hi), R


class Relift:
    """The product-form re-lift of the states of one features × rows block: fills |f_abs|, q and
    φ from the factors. The factors are either gathered from the block's s rows (`gather`, one
    take per run, none when they are s itself) or already written by the owner's product."""

    def __init__(self, lift: ProductLift, block: np.ndarray, *, s: int, f: int | None, q: int,
                 phi: int, one: int):
        op, P, rows = _operand, lift.P, block.shape[-1]
        self._index = lift.factors
        self._take = self._factors = None
        if f is not None:  # written by the owner's product
            factors = op(block[f:f + 2 * P])
            self._f, self._g = factors[:P], factors[P:]
        elif lift.gather_free:  # f = g = s
            self._f = self._g = op(block[s:s + 4])
        else:  # gathered from s
            self._factors = op(np.zeros((2 * P, rows)))
            self._f, self._g = self._factors[:P], self._factors[P:]
            self._take = op(block[s:s + 4]).take
        f_abs = self._f[:lift.n_abs] if lift.n_abs else None
        rows_read, R = lift.R_rows(s, q, one)
        e = op(np.zeros((lift.M, rows)))  # R's operand may span φ: exp from a copy
        self._views = (f_abs, self._f, self._g, op(block[q:q + P]), R.dot, op(block[rows_read]), e,
                       op(block[phi:phi + lift.M]))

    def run(self, absolute=np.absolute, multiply=np.multiply, exp=np.exp) -> None:
        """(The ufuncs as defaults: local names, called up to 50 times a tick.)"""
        f_abs, f, g, q, R_dot, R_operand, e, phi = self._views
        if self._take is not None:
            self._take(self._index, 0, self._factors, "clip")
        if f_abs is not None:
            absolute(f_abs, f_abs)
        multiply(f, g, q)
        R_dot(R_operand, e)
        exp(e, phi)


class ReliftedLinks:
    """`lifted.ExtendedStates` re-lifted (the chain's links), in product form: one column of the
    block F per link,

        state   [η | ν | s | d | ψ, ψ | ν_x, ν_y, ν_x, ν_y]      rows of the product G·F
        inputs  [correction | q, φ | u | 1]                       written by `step`, the re-lift
        yaw     [ν_x cos ψ, ν_y cos ψ, ν_x sin ψ, ν_y sin ψ]      refreshed by `step`

    s = (ν − mean)/std feeds the re-lift; ψ and ν_xy are repeated so that the yaw features are
    one product of two whole blocks. G is eq. 13 on these rows: η' = η + d_η + Δt·[J(ψ)(ν_x, ν_y),
    w, r] − c_η, ν' = A_v[:4]·[ν, h, φ] + B_v[:4] u + c_v[:4] + d_ν − c_ν, s' its z-score,
    d' = d − c_d. The correction reaches η, ν and d: re-lifting overwrites the rest of ψᵛ."""

    def __init__(self, model, rows: int, *, integral: bool):
        obs, dt = model.observables, float(model.dt_s)
        lift = ProductLift(obs)
        self.rows = rows
        self.N = N = model.N
        self.n_e = N + (Q if integral else 0)
        pairs = [0, 1, N, N + 1] if integral else [0, 1]  # η_xy, d_xy: adjacent (x + iy views)
        rest = [2, 3, 4, 5, 6, 7, *(range(N + 2, N + Q) if integral else ())]
        self.correction_index = np.array(pairs + rest, dtype=np.intp)
        """The entries of w = [η, ψᵛ, d] a correction reaches (world frame)."""
        L = self._blocks = _Blocks(eta=4, nu=4, s=4, d=Q, yaw=2, uv=4,
                                   correction=len(self.correction_index), q=lift.P, phi=lift.M,
                                   u=4, one=1, rotated=4)
        self.F = F = np.zeros((L.size, rows))
        F[L.one] = 1.0
        state = slice(0, L.uv.stop)
        G = np.zeros((state.stop, L.size))
        eta, nu, d, rot = L.eta.start, L.nu.start, L.d.start, L.rotated.start
        G[L.eta, L.eta] = np.eye(4)
        G[L.eta, d:d + 4] = np.eye(4)  # + d_η
        G[eta + 2, nu + 2] = G[eta + 3, nu + 3] = dt  # z += Δt·w, ψ += Δt·r
        G[eta, rot], G[eta, rot + 3] = dt, -dt  # x += Δt·(ν_x cos ψ − ν_y sin ψ)
        G[eta + 1, rot + 2], G[eta + 1, rot + 1] = dt, dt  # y += Δt·(ν_x sin ψ + ν_y cos ψ)
        A4 = model.A_v[:4]
        G[L.nu, L.nu] = A4[:, 0:4]
        G[L.nu, L.q.start:L.q.start + lift.H] = A4[:, 4 + lift.hydro_order]
        G[L.nu, L.phi] = A4[:, 4 + lift.H:]
        G[L.nu, d + 4:d + 8] = np.eye(4)  # + d_ν
        G[L.nu, L.u] = model.B_v[:4]
        G[L.nu, L.one.start] = model.c_v[:4]
        G[L.d, L.d] = np.eye(Q)
        for column, entry in enumerate(self.correction_index, start=L.correction.start):
            G[entry if entry < 8 else d + entry - N, column] = -1.0  # − correction: η, ν, d
        G[L.s] = G[L.nu] / obs.std[:, np.newaxis]  # s' = (ν' − mean) / std
        G[L.s, L.one.start] -= obs.mean / obs.std
        G[L.yaw] = G[eta + 3]
        G[L.uv] = np.vstack([G[nu:nu + 2]] * 2)
        self._G = G
        self.eta, self.nu = F[L.eta].T, F[L.nu].T
        self.d = F[L.d].T if integral else None
        self.rot = np.zeros(rows, dtype=np.complex128)
        """e^{iψ} of each row's yaw, refreshed by `heading()`."""
        self._mean, self._std = obs.mean, obs.std
        trig = np.zeros((4, rows))  # [cos ψ, cos ψ, sin ψ, sin ψ]
        op = _operand
        self._trig = op(trig)
        self._yaw, self._cos2, self._sin2 = op(F[L.yaw]), op(trig[0:2]), op(trig[2:4])
        self._rot_parts = self.rot.view(float).reshape(rows, 2).T, trig[0::2]  # (cos, sin) rows
        self._uv, self._rotated = op(F[L.uv]), op(F[L.rotated])
        self._F, self._next, self._state = op(F), op(np.zeros((state.stop, rows))), op(F[state])
        self._commands_rows = F[L.u]
        self.commands = self._commands_rows.T
        """u of each row for the next step (rows, 4), written by the caller."""
        self.correction = np.zeros((rows, len(self.correction_index)))
        """K_e(ψ)·ε at `correction_index` of each row (rows, n_c), written by the caller."""
        self._correction_t = (F[L.correction], self.correction.T)
        self._outputs_t = F[0:Q].T
        self._relift = Relift(lift, F, s=L.s.start, f=None, q=L.q.start, phi=L.phi.start,
                              one=L.one.start)

    def start(self, eta: np.ndarray, nu: np.ndarray) -> None:
        """Every row at x̄ = [η, ψᵛ(ν)] (η, ν (4,)), d = 0."""
        F, L = self.F, self._blocks
        F[L.eta] = np.asarray(eta, dtype=float)[:, np.newaxis]
        F[L.nu] = np.asarray(nu, dtype=float)[:, np.newaxis]
        F[L.s] = ((np.asarray(nu, dtype=float) - self._mean) / self._std)[:, np.newaxis]
        F[L.d] = 0.0
        F[L.yaw] = F[L.eta.start + 3]
        F[L.uv] = np.tile(F[L.nu.start:L.nu.start + 2], (2, 1))
        self._relift.run()

    def set_row(self, row: int, eta: np.ndarray, nu: np.ndarray) -> None:
        """Row `row` at x̄ = [η, ψᵛ(ν)] (η, ν (4,)), its d kept; no allocation."""
        F, L = self.F, self._blocks
        np.copyto(F[L.eta, row], eta)
        np.copyto(F[L.nu, row], nu)
        s = F[L.s, row]
        np.subtract(nu, self._mean, out=s)
        np.divide(s, self._std, out=s)
        F[L.yaw, row] = eta[3]
        np.copyto(F[L.uv.start:L.uv.start + 2, row], nu[0:2])
        np.copyto(F[L.uv.start + 2:L.uv.stop, row], nu[0:2])
        self._relift.run()

    def commands_reader(self, ring, lags: np.ndarray):
        """`lifted.ExtendedStates.commands_reader`, straight into F's command rows."""
        return ring.reader(lags, self._commands_rows, entry_axis=0)

    def heading(self) -> np.ndarray:
        """Refresh cos ψ, sin ψ of each row's yaw; return `rot` = e^{iψ} (rows,)."""
        np.cos(self._yaw, self._cos2)
        np.sin(self._yaw, self._sin2)
        np.copyto(*self._rot_parts)
        return self.rot

    def step(self) -> None:
        """`lifted.ExtendedStates.step` with the heading as last refreshed."""
        np.copyto(*self._correction_t)
        np.multiply(self._uv, self._trig, self._rotated)
        self._G.dot(self._F, self._next)
        np.copyto(self._state, self._next)
        self._relift.run()

    def outputs(self, out: np.ndarray) -> np.ndarray:
        """C_e w = [η, ν] of every row (rows, 8) into out."""
        np.copyto(out, self._outputs_t)
        return out


class ReliftedRollout:
    """`lifted.Rollout` re-lifted ("state" or "model"), in product form. The trajectory lives in
    one block F (steps + 1, features, rows): F[j] is step j, one column per row,

        F[j] = [f_j, g_j | η̃_j, ν_j | q_j = (h_j, s_j²), 1, φ_j, d_ν, u_j]

    (f, g the re-lift's factors, `ProductLift`), and one step is [f, g, η̃, ν]_{j+1} = G·F[j]
    followed by the re-lift of F[j + 1]. G: ν' = A_v[:4]·[ν, h, φ] + B_v[:4] u + c_v[:4] + d_ν,
    the factors of its z-score s' (of ν' for "state", of ν' − d_ν for "model": the lift of the
    model's ν), and the pose without the horizontal rates, η̃' = η̃ + Δt·[0, 0, w, r]. The pose
    never feeds back into the velocity, so after the recursion

        ψ_j = ψ̃_j + j·d_ψ,   η_T = η̃_T + T·d_η + [Δt·Σ_j J(ψ_j)·(u_j, v_j); 0, 0].

    `start_at(first)`: later runs start at step `first` (the caller still writes the start
    into `eta0`/`nu0` and every step's command): the rollout of the last T − first commands, as
    a rollout of T − first steps built for them would run (`lifted.Rollout.start_at`).
    """

    def __init__(self, model, steps: int, rows: int, relift: str):
        if relift not in ("state", "model"):
            raise ValueError(f"a re-lifted rollout re-lifts 'state' or 'model', got {relift!r}")
        obs, dt = model.observables, float(model.dt_s)
        lift = ProductLift(obs)
        H, M, P = lift.H, lift.M, lift.P
        L = _Blocks(f=P, g=P, eta=4, nu=4, q=P, one=1, phi=M, d=4, u=4)
        self.dt, self.steps, self.rows = dt, steps, rows
        T = steps
        self.F = F = np.zeros((T + 1, L.size, rows))
        F[:, L.one] = 1.0
        self.commands = np.zeros((T, rows, 4))
        """u_j of each row (steps, rows, 4), written by the caller."""
        self.eta0 = F[0, L.eta].T
        """η_0 of each row (rows, 4), written by the caller."""
        self.nu0 = F[0, L.nu].T
        """ν_0 of each row (rows, 4), written by the caller; the rollout starts at ψᵛ(ν_0)."""
        # ν' and the factors of its z-score; the pose rows
        A4 = model.A_v[:4]
        velocity = np.zeros((4, L.size))
        velocity[:, L.nu] = A4[:, 0:4]
        velocity[:, L.q.start:L.q.start + H] = A4[:, 4 + lift.hydro_order]
        velocity[:, L.phi] = A4[:, 4 + H:]
        velocity[:, L.u] = model.B_v[:4]
        velocity[:, L.one.start] = model.c_v[:4]
        velocity[:, L.d] = np.eye(4) if relift == "state" else 0.0
        z_score = velocity / obs.std[:, np.newaxis]
        z_score[:, L.one.start] = (model.c_v[:4] - obs.mean) / obs.std
        velocity[:, L.d] = np.eye(4)
        G = np.zeros((L.nu.stop, L.size))
        G[L.f.start:L.g.stop] = z_score[lift.factors]
        G[L.eta, L.eta] = np.eye(4)
        G[L.eta.start + 2, L.nu.start + 2] = G[L.eta.start + 3, L.nu.start + 3] = dt
        G[L.nu] = velocity
        self._G_dot = np.ascontiguousarray(G[:, L.eta.start:]).dot  # the factors are outputs only
        op = _operand
        blocks = [Relift(lift, F[j], s=L.g.stop - 4, f=L.f.start, q=L.q.start, phi=L.phi.start,
                         one=L.one.start) for j in range(T + 1)]
        self._steps = [(op(F[j, L.eta.start:]), op(F[j + 1, :L.nu.stop]), blocks[j + 1].run)
                       for j in range(T)]
        self._starts = [(op(F[j, L.nu]), op(F[j, L.f.start:L.g.stop]), blocks[j].run)
                        for j in range(T + 1)]
        self._start_states = [F[j, L.eta.start:L.nu.stop] for j in range(T + 1)]  # [η̃, ν]_j
        self.first = 0
        """The step the runs start at (`start_at`)."""
        self._mean, self._std = (op(np.repeat(v[:, np.newaxis], rows, axis=1)) for v in (obs.mean, obs.std))
        self._s0 = op(np.zeros((4, rows)))
        self._factor_index = lift.factors
        self._commands_t = (F[0:T, L.u], self.commands.transpose(0, 2, 1))
        self._d = np.zeros((rows, Q))  # d of the last run
        self._d_nu_t = (F[0:T, L.d], self._d[:, 4:8].T)
        self._d_eta_t = self._d[:, 0:4].T
        # the pose sum
        self._result = np.zeros((rows, 8))
        self._result_eta = self._result[:, 0:4].T
        self._result_xy = self._result[:, 0:2].view(np.complex128)[:, 0]
        self._last = F[T, L.eta.start:L.nu.stop].T  # [η̃_T, ν_T] (rows, 8)
        self._yaw = op(F[0:T, L.eta.start + 3])  # ψ̃_j (T, rows)
        self._headings = op(np.zeros((T, rows)))  # ψ_j with d_ψ
        self._step_numbers = op(np.repeat(np.arange(T, dtype=float)[:, np.newaxis], rows, axis=1))
        self._T = np.array(float(T))
        self._shift = np.zeros((4, rows))  # T·d_η
        heading = np.zeros((T, rows), dtype=np.complex128)
        self._heading, self._heading_re, self._heading_im = op(heading), op(heading.real), op(heading.imag)
        self._xy_rate = op(np.zeros((T, rows), dtype=np.complex128))  # J(ψ_j)·(u_j, v_j) as u + iv
        nu = L.nu.start
        if rows == 1:  # (u_j, v_j) adjacent in F: a complex view
            self._uv, self._uv_copy = F[0:T, nu:nu + 2, 0].view(np.complex128)[:, 0], None
        else:
            self._uv = np.zeros((T, rows), dtype=np.complex128)
            self._uv_copy = (self._uv.view(float).reshape(T, rows, 2), F[0:T, nu:nu + 2].transpose(0, 2, 1))
        self._dt_ones = np.full(T, dt, dtype=np.complex128)
        self._xy_sum = np.zeros(rows, dtype=np.complex128)
        self._xy_sum_out = self._xy_sum.reshape(()) if rows == 1 else self._xy_sum  # vector·vector: 0-d

    def start_at(self, first: int) -> None:
        """Run the last T − first steps from now on (0 ≤ first ≤ T); not for the loop's ticks
        (it writes every step's weights: a delay switch, not a step)."""
        if not 0 <= first <= self.steps:
            raise ValueError(f"a rollout of {self.steps} steps cannot start at step {first}")
        self.first = first
        numbers = np.arange(self.steps, dtype=float) - first
        self._step_numbers[...] = numbers if self._step_numbers.ndim == 1 else numbers[:, None]
        self._T[...] = float(self.steps - first)
        self._dt_ones[:first] = 0.0  # the steps before `first` do not count in the pose sum
        self._dt_ones[first:] = self.dt
        for state in self._start_states[:first]:
            state[...] = 0.0  # never written again: keep them finite

    def run(self, d: np.ndarray | None, out: np.ndarray) -> np.ndarray:
        """`lifted.Rollout.run`: roll from ψᵛ(ν_0) over `commands` with d (rows, 8, or None);
        [η, ν] after the last step (rows, 8) into out."""
        np.copyto(*self._commands_t)
        if d is not None:
            np.copyto(self._d, d)
            np.copyto(*self._d_nu_t)
        first = self.first
        if first:
            np.copyto(self._start_states[first], self._start_states[0])
        nu0, factors0, relift0 = self._starts[first]
        s0 = self._s0
        np.subtract(nu0, self._mean, s0)  # s_0 = (ν_0 − mean) / std, as the lift
        np.divide(s0, self._std, s0)
        s0.take(self._factor_index, 0, factors0, "clip")
        relift0()
        G_dot, steps = self._G_dot, self._steps
        for j in range(first, self.steps):
            block, state_next, relift = steps[j]
            G_dot(block, state_next)
            relift()
        return self._pose(None if d is None else self._d_eta_t, out)

    def _pose(self, d_eta: np.ndarray | None, out: np.ndarray) -> np.ndarray:
        """out (rows, 8) = [η_T, ν_T] from d_η (4, rows, or None) and the rolled steps."""
        result, headings = self._result, self._yaw
        np.copyto(result, self._last)
        if d_eta is not None:
            headings = self._headings
            np.multiply(self._step_numbers, d_eta[3], headings)
            np.add(headings, self._yaw, headings)
            np.multiply(d_eta, self._T, self._shift)
            np.add(self._result_eta, self._shift, self._result_eta)
        np.cos(headings, self._heading_re)
        np.sin(headings, self._heading_im)
        if self._uv_copy is not None:
            np.copyto(*self._uv_copy)
        np.multiply(self._uv, self._heading, self._xy_rate)  # J(ψ_j)·(u_j, v_j)
        self._dt_ones.dot(self._xy_rate, self._xy_sum_out)
        np.add(self._result_xy, self._xy_sum, self._result_xy)
        np.copyto(out, result)
        return out
