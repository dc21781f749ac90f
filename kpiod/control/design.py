"""Offline gain design for the predictor links (docs/design.md §3).

Every link kpiod runs is an undelayed observer (`control/stability.py`): a link of the
propagated chain (kpio, kpo) with its reference rolled h steps, whose innovation sees d through
G_h (`extended_model(propagated_h=h)`), and kpio-exact's observer at time k (h = 0). A link is
designed on the extended model the predictor really runs (`control/extended.py`: the re-lifted
reduced model when it re-lifts) and judged by ρ(A_e − K C) together with the chain's velocity
innovation filter (`stability.filtered_loop`). K is a structured diagonal gain
(`DiagonalGains`, the shipped one: docs/decisions/0005-diagonal-observer-gain.md) or the dual
DARE gain, which gives ρ(A_e − K C) < 1 by construction.

The kpio chain has one discrepancy d for all its links (`shared_discrepancy`, link 1's: docs/
decisions/0230-chain-shared-discrepancy.md), and its discrepancy gains ℓ are bounded by the
chain's peak gain rather than by the radius alone (`control/peak_gain.py`): `chain_discrepancy_gains`
takes the largest ℓ_pose, ℓ_velocity of `DISCREPANCY_GAIN_GRID` whose chain over the longest
delay designed for keeps within `CHAIN_PEAK_BOUND` (docs/decisions/0231-chain-peak-gain-bound.md);
`SHIPPED_CHAIN_DISCREPANCY` is its result on the shipped model.

The design is made at yaw 0; the chain applies it yaw-equivariantly. Needs scipy for the DARE
gain only: offline (`kpiod fit`); the daemon only re-checks the stored gains.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from kpiod.control.extended import ExtendedModel, embed_gain, extended_model
from kpiod.control.peak_gain import chain_peak_gain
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
designs by default (`control/chain.py`; docs/decisions/0013-velocity-innovation-filter.md)."""


@dataclass(frozen=True)
class DiagonalGains:
    """A structured observer gain: κ on each measured component's own row, ℓ on its discrepancy.

    In closed loop on the simulated Heavy this beat the DARE gains, whose cross-couplings through
    the lifted model amplify the heave and yaw model errors (docs/decisions/0005). κ on the
    velocities is 0.7, paired with the chains' velocity-innovation filter β 0.6
    (`SHIPPED_VELOCITY_INNOVATION_FILTER`; docs/decisions/0009, 0012, 0013): 52/52 with the delay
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


CHAIN_PEAK_BOUND = (1.2, 1.05)
"""The kpio chain's peak gains allowed (pose block, each velocity axis) over `CHAIN_PEAK_DELAY_TICKS`
at the preferred link (`controller.PREFERRED_LINK_TICKS`): a velocity error reaches the inner
PID at kp_vel ~120 N per m/s, a pose error through kp_pos 0.35 first, so the velocity's bound is
the tighter (docs/decisions/0231-chain-peak-gain-bound.md has the measurement)."""
CHAIN_PEAK_DELAY_TICKS = 100
"""The longest delay (ticks, 4 s at 25 Hz) the chain's discrepancy gains are bounded for."""
DISCREPANCY_GAIN_GRID = (0.0005, 0.001, 0.002, 0.003, 0.004, 0.006, 0.01)
SHIPPED_CHAIN_DISCREPANCY = (0.001, 0.003)
"""ℓ_pose, ℓ_velocity of the packaged model's kpio chain: `chain_discrepancy_gains` on that model,
which `kpiod fit` applies to every model it fits (tests/test_control_peak_gain.py checks it)."""


def chain_discrepancy_gains(model, base: DiagonalGains = DiagonalGains(), *, h: int = 5,
                            beta: float = SHIPPED_VELOCITY_INNOVATION_FILTER,
                            tau_ticks: int = CHAIN_PEAK_DELAY_TICKS,
                            bound: tuple[float, float] = CHAIN_PEAK_BOUND) -> DiagonalGains:
    """`base` with the largest ℓ_pose and ℓ_velocity of DISCREPANCY_GAIN_GRID whose kpio chain
    (one discrepancy, τ/h links of h ticks, link 1 filtered by β) keeps its pose peak gain within
    bound[0] and every velocity axis's within bound[1] (`peak_gain.chain_peak_gain`). The pose
    block's peak depends on ℓ_pose and the velocity's on ℓ_velocity (they are chosen one at a
    time, the other at the grid's smallest); ValueError when even the smallest exceeds it."""
    smallest = DISCREPANCY_GAIN_GRID[0]

    def peak(l_pose: float, l_velocity: float):
        gains = replace(base, l_pose=l_pose, l_velocity=l_velocity)
        ext = extended_model(model, relift=True, integral=True, propagated_h=h)
        return chain_peak_gain(model, gains.matrix(ext), h, tau_ticks // h, beta=beta,
                               shared_discrepancy=True)

    def largest(within) -> float:
        chosen = None
        for value in DISCREPANCY_GAIN_GRID:
            if not within(value):
                break
            chosen = value
        if chosen is None:
            raise ValueError(f"no discrepancy gain of {DISCREPANCY_GAIN_GRID} keeps the chain "
                             f"within its peak bound {bound}")
        return chosen

    l_pose = largest(lambda v: peak(v, smallest).pose <= bound[0])
    l_velocity = largest(lambda v: max(peak(smallest, v).velocity) <= bound[1])
    return replace(base, l_pose=l_pose, l_velocity=l_velocity)


def dare_gain(ext: ExtendedModel, weights: ObserverWeights) -> np.ndarray:
    """Predictor-form observer gain K (n_e × 8) from the dual discrete algebraic Riccati equation."""
    from scipy.linalg import solve_discrete_are

    Q, R = weights.matrices(ext)
    A, C = ext.A, ext.C
    P = solve_discrete_are(A.T, C.T, Q, R)
    return A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R)


def design_link(model, name: str, h: int, *, relift: bool,
                weights: ObserverWeights = ObserverWeights(),
                structure: str = "dare", diagonal: DiagonalGains = DiagonalGains(),
                velocity_innovation_filter: float = 0.0,
                shared_discrepancy: bool = False) -> tuple[dict, dict]:
    """Design one link for controller `name`: a link of the kpio or kpo chain with its reference
    rolled h ≥ 1 steps, or kpio-exact's observer (h = 0).

    structure "dare": K from the dual DARE with `weights`; "diagonal": K = `diagonal`'s matrix.
    velocity_innovation_filter: the chain's β (kpio and kpo; `ChainPredictor`), judged with the
    link (`stability.filtered_loop`) and stored in the meta. shared_discrepancy (kpio): links
    2…n use link 1's d, so their proportional loop A_z − K_z C_c is judged too; stored in the meta.
    Returns (arrays, meta): arrays "K" (on the model the predictor runs, for the check) and
    "K_full" (embedded in the predictor's full state); meta with the radius and time constant.
    """
    integral = name != "kpo"
    chain = name != "kpio-exact"
    if chain and h < 1:
        raise ValueError(f"a {name} link looks h ≥ 1 ticks ahead, got h = {h}")
    if not chain and h != 0:
        raise ValueError(f"kpio-exact's observer is the h = 0 link, got h = {h}")
    if not chain and velocity_innovation_filter:
        raise ValueError("the velocity innovation filter is an option of the kpio/kpo chains, not kpio-exact")
    if shared_discrepancy and (not chain or not integral):
        raise ValueError("one discrepancy for the chain is an option of the kpio chain")
    beta = velocity_innovation_filter
    ext = extended_model(model, relift=relift, integral=integral,
                         propagated_h=h if chain else None)
    if structure == "dare":
        K = dare_gain(ext, weights)
    elif structure == "diagonal":
        K = diagonal.matrix(ext)
    else:
        raise ValueError(f"gain structure must be 'dare' or 'diagonal', got {structure!r}")
    radius = link_radius(*filtered_loop(ext.A, K, ext.C, beta))
    if shared_discrepancy:
        nz = ext.size - 8
        radius = max(radius, link_radius(ext.A[:nz, :nz], K[:nz] @ ext.C[:, :nz]))
    meta = {"h": h, "propagated": chain, "radius": radius,
            "time_constant_s": time_constant_s(radius, model.dt_s), "relift": relift,
            "form": ext.form, "structure": structure,
            "weights": asdict(weights) if structure == "dare" else asdict(diagonal)}
    if chain:
        meta["velocity_innovation_filter"] = beta
    if shared_discrepancy:
        meta["shared_discrepancy"] = True
    return {"K": K, "K_full": embed_gain(K, ext, model.observables.size)}, meta
