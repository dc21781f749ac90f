"""The batched rollout (velocity recursion, then the pose sum) equals the model's own steps (the
allocation checks of every predictor form are in test_control_speed_batch.py)."""

from __future__ import annotations

import numpy as np
import pytest
from test_control_support import random_model

from kpiod.control.batch import LinearRollout, ReliftedRollout


@pytest.mark.parametrize("relift", [True, False])
def test_a_rollout_of_several_rows_equals_repeated_model_steps(relift):
    m, steps, rows = random_model(), 7, 3
    rng = np.random.default_rng(1)
    eta0 = rng.normal(0, 1, (rows, 4))
    eta0[:, 3] += 3.0  # headings near ±π, unwrapped
    nu0 = rng.normal(0, 0.3, (rows, 4))
    psi0 = m.observables.lift_batch(nu0, np.zeros((rows, m.observables.size)))
    if not relift:
        psi0 += rng.normal(0, 0.01, psi0.shape)  # a non-relifted state need not be ψᵛ(ν)
    U = rng.normal(0, 5, (steps, rows, 4))
    roll = LinearRollout(m, steps, rows) if not relift else ReliftedRollout(m, steps, rows,
                                                                          lift_with_d=False)
    roll.commands[...] = U.transpose(0, 2, 1)
    if relift:
        roll.nu0[...] = nu0.T  # the re-lifted rollout starts from ψᵛ(ν_0)
    else:
        roll.psi0[...] = psi0.T
    roll.eta0[...] = eta0.T
    roll.run(None)
    got = roll.pose(None, np.zeros((rows, 8)))
    for i in range(rows):
        x = np.concatenate([eta0[i], psi0[i]])
        for j in range(steps):
            m.step(x, U[j, i], out=x, relift=relift)
        np.testing.assert_allclose(got[i], x[:8], rtol=1e-12, atol=1e-12)
