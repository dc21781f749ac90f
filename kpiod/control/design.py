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
from kpiod.control.stability import filtered_loop, link_radius, time_constant_s


@dataclass(frozen=True)
class ObserverWeights:
    """Dual-DARE weights: process noise per state group, measurement noise per output group."""

    q_pose: float = 1e-2
    q_velocity: float = 1e-2
    q_discrepancy: float = 1e-3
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


SHIPPED_VELOCITY_INNOVATION_FILTER = 0.6
"""β of the kpio/kpo chains' low-pass on link 1's DVL velocity innovation that `kpiod fit`
designs by default (`control/chain.py`; docs/control.md item 12)."""


@dataclass(frozen=True)
class DiagonalGains:
    """A structured observer gain: κ on each measured component's own row, ℓ on its discrepancy.

    In closed loop on the simulated Heavy (docs/control.md) this beat the DARE gains, whose
    cross-couplings through the lifted model amplify the heave and yaw model errors. κ on the
    velocities is 0.7, paired with the chains' velocity-innovation filter β 0.6
    (`SHIPPED_VELOCITY_INNOVATION_FILTER`; docs/control.md items 8, 11, 12): 52/52 with the delay
    known, and a 10 % error in the assumed delay no longer drives a 20 N rms oscillation.
    """

    k_pose: float = 0.7
    k_velocity: float = 0.7
    l_pose: float = 0.01
    l_velocity: float = 0.01

    def matrix(self, ext: ExtendedModel) -> np.ndarray:
        K = np.zeros((ext.size, 8))
        K[0:4, 0:4] = self.k_pose * np.eye(4)
        K[4:8, 4:8] = self.k_velocity * np.eye(4)
        if ext.integral:
            n_z = ext.size - 8
            K[n_z:n_z + 4, 0:4] = self.l_pose * np.eye(4)
            K[n_z + 4:, 4:8] = self.l_velocity * np.eye(4)
        return K


def dare_gain(ext: ExtendedModel, weights: ObserverWeights) -> np.ndarray:
    """Predictor-form observer gain K (n_e × 8) from the dual discrete algebraic Riccati equation."""
    from scipy.linalg import solve_discrete_are

    Q, R = weights.matrices(ext)
    A, C = ext.A, ext.C
    P = solve_discrete_are(A.T, C.T, Q, R)
    return A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R)


def alpha_search(ext: ExtendedModel, K0: np.ndarray, h: int,
                 alpha_max: tuple[float, float] = (1.0, 1.0),
                 velocity_innovation_filter: float = 0.0) -> tuple[float, float, float]:
    """Scale the DARE gain by (α_z on the state rows, α_d on the discrepancy rows) to minimise
    the companion radius of the link: a coarse log grid, then a local refinement, with α capped
    by `alpha_max` (long chains amplify transients link to link: capping the gain trades link
    speed for a smaller transient). The radius is that of the loop with the chain's velocity
    innovation filter β (`stability.filtered_loop`). Returns (α_z, α_d, radius); α_d is 1 without d."""
    n_z = ext.size - (8 if ext.integral else 0)

    def radius(az: float, ad: float) -> float:
        K = K0.copy()
        K[:n_z] *= az
        K[n_z:] *= ad
        return link_radius(*filtered_loop(ext.A, K, ext.C, velocity_innovation_filter), h)

    points = 13 if h <= 13 else 6  # long links: each companion eigensolve is (h+1)·n_e wide
    grid_z = np.geomspace(1e-3, 1.0, points) * alpha_max[0]
    grid_d = np.geomspace(1e-4, 1.0, points) * alpha_max[1] if ext.integral else np.ones(1)
    best = min((radius(az, ad), az, ad) for az in grid_z for ad in grid_d)
    step = (grid_z[1] / grid_z[0]) ** 0.5
    for _ in range(4):  # local refinement around the best grid point
        _, az0, ad0 = best
        cand = [(radius(az0 * fz, ad0 * fd), az0 * fz, ad0 * fd)
                for fz in (1 / step, 1.0, step) for fd in ((1 / step, 1.0, step) if ext.integral else (1.0,))
                if az0 * fz <= alpha_max[0] and ad0 * fd <= alpha_max[1]]
        best = min([best, *cand])
        step = step ** 0.5
    return float(best[1]), float(best[2]), float(best[0])


def design_link(model, name: str, h: int, *, relift: bool,
                weights: ObserverWeights = ObserverWeights(),
                alpha_max: tuple[float, float] = (1.0, 1.0),
                structure: str = "dare", diagonal: DiagonalGains = DiagonalGains(),
                propagated: bool = False, velocity_innovation_filter: float = 0.0) -> tuple[dict, dict]:
    """Design one link for controller `name` ("kpio", "kpo" or "kpio-exact", the latter h = 0).

    structure "dare": K₀ from the dual DARE with `weights`; "diagonal": K₀ = `diagonal`'s matrix.
    For h = 0 K₀ is used as is; for h > 0 it is scaled by the α search. propagated: the link of
    a propagated-innovation chain with references rolled h steps (its C sees d through G_h,
    `extended_model`), checked at h = 0. velocity_innovation_filter: the chain's β (kpio and kpo;
    `ChainPredictor`), judged with the link (`stability.filtered_loop`) and stored in the meta.
    Returns (arrays, meta): arrays "K" (on the model the predictor runs, for the check) and
    "K_full" (embedded in the predictor's full state); meta with α, radius, time constant.
    """
    integral = name != "kpo"
    if name == "kpio-exact" and velocity_innovation_filter:
        raise ValueError("the velocity innovation filter is an option of the kpio/kpo chains, not kpio-exact")
    beta = velocity_innovation_filter
    ext = extended_model(model, relift=relift, integral=integral,
                         propagated_h=h if propagated else None)
    check_h = 0 if propagated else h  # a propagated link compares at its own time
    if structure == "dare":
        K0 = dare_gain(ext, weights)
    elif structure == "diagonal":
        K0 = diagonal.matrix(ext)
    else:
        raise ValueError(f"gain structure must be 'dare' or 'diagonal', got {structure!r}")
    n_z = ext.size - (8 if integral else 0)
    if check_h == 0:
        alpha_z, alpha_d, radius = 1.0, 1.0, link_radius(*filtered_loop(ext.A, K0, ext.C, beta), 0)
    else:
        alpha_z, alpha_d, radius = alpha_search(ext, K0, check_h, alpha_max, beta)
    K = K0.copy()
    K[:n_z] *= alpha_z
    K[n_z:] *= alpha_d
    meta = {"h": h, "propagated": propagated, "alpha_z": alpha_z, "alpha_d": alpha_d, "radius": radius,
            "time_constant_s": time_constant_s(radius, model.dt_s), "relift": relift,
            "form": ext.form, "structure": structure,
            "weights": asdict(weights) if structure == "dare" else asdict(diagonal)}
    if name != "kpio-exact":
        meta["velocity_innovation_filter"] = beta
    return {"K": K, "K_full": embed_gain(K, ext, model.observables.size)}, meta
