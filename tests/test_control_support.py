"""Helpers shared by the control tests (no tests here): a seeded random Koopman model."""

from __future__ import annotations

import numpy as np

from kpiod.model.koopman import KoopmanModel
from kpiod.model.observables import HYDRO_TERMS, Observables


def random_model(seed: int = 7, n_rbf: int = 6, width: float = 1.3, hydro=tuple(HYDRO_TERMS),
                 coupling: float = 0.01) -> KoopmanModel:
    """A stable-ish lifted model at Δt = 0.04 s: A_v = 0.9 I + `coupling`·noise, small B and c."""
    rng = np.random.default_rng(seed)
    obs = Observables(rng.normal(0, 0.1, 4), rng.uniform(0.2, 0.6, 4), rng.standard_normal((n_rbf, 4)),
                      width, hydro)
    nv = obs.size
    A_v = 0.9 * np.eye(nv) + coupling * rng.standard_normal((nv, nv))
    return KoopmanModel(0.04, obs, A_v, 0.01 * rng.standard_normal((nv, 4)), 0.01 * rng.standard_normal(nv))
