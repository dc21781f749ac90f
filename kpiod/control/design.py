"""Offline gain design for the predictor links (design §3): DARE, then the α search.

For the extended model a predictor really runs (`control/extended.py`: the re-lifted reduced
model when it re-lifts), the dual DARE gives K₀ with ρ(A_e − K₀C_e) < 1. That alone does not
make a delayed link stable, so K = α·K₀ with α chosen by a 1-D search minimising the radius of
the link's companion matrix (`control/stability.py`). For a mode a ≈ 1 the best scalar gain is
κ* = a^(h+1)·h^h/(h+1)^(h+1) with radius a·h/(h+1): larger h needs smaller gains.

The design is made at yaw 0; the chain applies it yaw-equivariantly. Needs scipy: offline only
(`kpiod fit`); the daemon only re-checks the stored gains.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kpiod.control.extended import ExtendedModel, embed_gain, extended_model
from kpiod.control.stability import link_radius, time_constant_s


@dataclass(frozen=True)
class ObserverWeights:
    """Dual-DARE weights: process noise per state group, measurement noise per output group."""

    q_pose: float = 1e-4
    q_velocity: float = 1e-2
    q_discrepancy: float = 1e-6
    r_pose: float = 1e-2
    r_velocity: float = 1e-2

    def matrices(self, ext: ExtendedModel) -> tuple[np.ndarray, np.ndarray]:
        n = ext.size
        q = np.full(n, self.q_velocity)
        q[0:4] = self.q_pose
        if ext.integral:
            q[n - 8:] = self.q_discrepancy
        r = np.array([self.r_pose] * 4 + [self.r_velocity] * 4)
        return np.diag(q), np.diag(r)


def dare_gain(ext: ExtendedModel, weights: ObserverWeights) -> np.ndarray:
    """Predictor-form observer gain K (n_e × 8) from the dual discrete algebraic Riccati equation."""
    from scipy.linalg import solve_discrete_are

    Q, R = weights.matrices(ext)
    A, C = ext.A, ext.C
    P = solve_discrete_are(A.T, C.T, Q, R)
    return A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R)


def alpha_search(ext: ExtendedModel, K0: np.ndarray, h: int,
                 alphas=None) -> tuple[float, float]:
    """The α in (0, 1] minimising the companion radius of the link with gain α·K₀ (grid then
    golden-section refinement). Returns (α, radius)."""
    KC = K0 @ ext.C
    grid = np.geomspace(1e-3, 1.0, 16) if alphas is None else np.asarray(alphas)
    radii = [link_radius(ext.A, a * KC, h) for a in grid]
    i = int(np.argmin(radii))
    lo = grid[max(i - 1, 0)]
    hi = grid[min(i + 1, len(grid) - 1)]
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - phi * (b - a), a + phi * (b - a)
    fc, fd = link_radius(ext.A, c * KC, h), link_radius(ext.A, d * KC, h)
    for _ in range(12):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - phi * (b - a)
            fc = link_radius(ext.A, c * KC, h)
        else:
            a, c, fc = c, d, fd
            d = a + phi * (b - a)
            fd = link_radius(ext.A, d * KC, h)
    best = min([(radii[i], float(grid[i])), (fc, float(c)), (fd, float(d))])
    return best[1], best[0]


def design_link(model, name: str, h: int, *, relift: bool,
                weights: ObserverWeights = ObserverWeights()) -> tuple[dict, dict]:
    """Design one link for controller `name` ("kpio", "kpo" or "kpio-exact", the latter h = 0).

    Returns (arrays, meta): arrays "K" (on the model the predictor runs, for the check) and
    "K_full" (embedded in the predictor's full state); meta with α, radius, time constant.
    """
    integral = name != "kpo"
    ext = extended_model(model, relift=relift, integral=integral)
    K0 = dare_gain(ext, weights)
    if h == 0:
        alpha, radius = 1.0, link_radius(ext.A, K0 @ ext.C, 0)
    else:
        alpha, radius = alpha_search(ext, K0, h)
    K = alpha * K0
    meta = {"h": h, "alpha": alpha, "radius": radius,
            "time_constant_s": time_constant_s(radius, model.dt_s), "relift": relift,
            "form": ext.form, "weights": asdict(weights)}
    return {"K": K, "K_full": embed_gain(K, ext, model.observables.size)}, meta
