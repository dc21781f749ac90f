"""A rollout with the discrepancy d (d_ν every step into the velocity, d_η every step into the pose)
equals the model's own steps with d added, for one row (the vector path kpio-exact takes) and
several rows (the chain's propagated references), re-lifted either way and linear; no steps
(kpio-exact at τ = 1) returns the start."""

from __future__ import annotations

import numpy as np
import pytest
from test_control_support import random_model

from kpiod.control.batch import LinearRollout, ReliftedRollout

# a model whose |·| terms are not first: the rollout re-orders them internally
HYDRO = ("uv", "|u|u", "vr", "|r|r", "ur", "|v|v")


def reference(m, eta0, psi0, U, d, relift: str | None) -> np.ndarray:
    """[η_T, ν_T] by m.step, d added after each step; relift None, "state" (ψᵛ(ν + d_ν)) or
    "model" (ψᵛ of the model's ν, d_ν added to ν only)."""
    obs, nv = m.observables, m.observables.size
    x = np.concatenate([eta0, psi0])
    for u in U:
        m.step(x, u, out=x, relift=False)
        model_nu = x[4:8].copy()
        x[0:8] += d
        if relift == "state":
            obs.lift(x[4:8].copy(), out=x[4:4 + nv])
        elif relift == "model":
            x[8:4 + nv] = obs.lift(model_nu, np.zeros(nv))[4:]
    return x[0:8]


@pytest.mark.parametrize("rows", [1, 3])
@pytest.mark.parametrize("steps", [0, 6])
@pytest.mark.parametrize("form", ["relift state", "relift model", "linear"])
def test_a_rollout_with_discrepancy_equals_repeated_model_steps(rows, steps, form):
    m = random_model(seed=11, n_rbf=5, width=1.2, hydro=HYDRO, coupling=0.02)
    rng = np.random.default_rng(rows + 10 * steps)
    eta0 = rng.normal(0, 1, (rows, 4))
    eta0[:, 3] += 3.0  # headings near ±π, unwrapped
    nu0 = rng.normal(0, 0.3, (rows, 4))
    psi0 = m.observables.lift_batch(nu0, np.zeros((rows, m.observables.size)))
    U = rng.normal(0, 5, (steps, rows, 4))
    d = rng.normal(0, 0.02, (8, rows))
    if form == "linear":
        psi0 += rng.normal(0, 0.01, psi0.shape)  # a non-relifted state need not be ψᵛ(ν)
        roll = LinearRollout(m, steps, rows)
        roll.psi0[...] = psi0.T
    else:
        roll = ReliftedRollout(m, steps, rows, lift_with_d=form == "relift state")
        roll.nu0[...] = nu0.T
    roll.eta0[...] = eta0.T
    roll.commands[...] = U.transpose(0, 2, 1)
    roll.run(d[4:8])
    got = roll.pose(d[0:4], np.zeros((rows, 8)))
    relift = {"relift state": "state", "relift model": "model", "linear": None}[form]
    for i in range(rows):
        expected = reference(m, eta0[i], psi0[i], U[:, i], d[:, i], relift)
        np.testing.assert_allclose(got[i], expected, rtol=1e-12, atol=1e-12)
