"""The exact stability check of a predictor link (design §3, notes/koopman.md §3).

A link's error obeys e[k+1] = A_e e[k] − K C_e e[k−h] (paper eq. 24). In discrete time it is
stable exactly when the companion matrix of that recursion, acting on [e[k], …, e[k−h]] (size
(h+1)·n_e), has spectral radius < 1. Schur stability of A_e − K C_e (the h = 0 case) does not
imply it. A radius just below 1 is stable and useless, so the check also reports the slowest
time constant −Δt/ln ρ and refuses links slower than a margin. A chain with the velocity
innovation filter is checked on the loop with the filter's state (`filtered_loop`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FILTERED = slice(4, 7)
"""The innovation components a chain's velocity innovation filter acts on: u, v, w (the DVL's)."""


def filtered_loop(A: np.ndarray, K: np.ndarray, C: np.ndarray, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """The link's loop with the velocity innovation filter as a state: (A_x, KC_x) for the check.

    The link's innovation ε[k] = C e[k−h] (eq. 24; h = 0 and C = C_h for a propagated link) has
    its u, v, w components (selector S, 3 × 8, P = SᵀS) replaced by the filter's output
    f[k+1] = β f[k] + (1 − β) S ε[k], so ε̃[k] = (I − βP) ε[k] + β Sᵀ f[k] and, with x = [e, f],

        e[k+1] = A e[k] − βKSᵀ f[k] − K(I − βP) C e[k−h]
        f[k+1] = β f[k] + (1 − β) S C e[k−h]
        x[k+1] = A_x x[k] − KC_x x[k−h],   A_x = [[A, −βKSᵀ], [0, βI]],
                                           KC_x = [[K(I − βP)C, 0], [−(1 − β)SC, 0]]

    — eq. 24's form again, so `check_link` applies unchanged. Like the plain check it takes a
    correction every tick (the chain filters link 1 on the ticks a DVL velocity is fresh).
    β = 0 returns (A, KC) of the plain link exactly."""
    if beta == 0.0:
        return A, K @ C
    if not 0.0 < beta < 1.0:
        raise ValueError(f"velocity innovation filter β must be in [0, 1), got {beta}")
    n, m = A.shape[0], K.shape[1]
    S = np.eye(m)[FILTERED]
    nf = S.shape[0]
    A_x = np.zeros((n + nf, n + nf))
    A_x[:n, :n] = A
    A_x[:n, n:] = -beta * K @ S.T
    A_x[n:, n:] = beta * np.eye(nf)
    KC_x = np.zeros_like(A_x)
    KC_x[:n, :n] = K @ (np.eye(m) - beta * S.T @ S) @ C
    KC_x[n:, :n] = -(1.0 - beta) * S @ C
    return A_x, KC_x


class UnstableLinkError(ValueError):
    """A predictor link fails the companion-matrix check (its radius is in the message)."""


def companion_matrix(A: np.ndarray, KC: np.ndarray, h: int) -> np.ndarray:
    """M_h for e[k+1] = A e[k] − KC e[k−h]; h = 0 gives A − KC."""
    n = A.shape[0]
    if h == 0:
        return A - KC
    M = np.zeros((n * (h + 1), n * (h + 1)))
    M[:n, :n] = A
    M[:n, -n:] -= KC
    M[n:, :-n] = np.eye(n * h)
    return M


def link_radius(A: np.ndarray, KC: np.ndarray, h: int) -> float:
    """Spectral radius of the link's companion matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(companion_matrix(A, KC, h)))))


@dataclass(frozen=True)
class LinkCheck:
    radius: float
    time_constant_s: float
    h: int

    def as_dict(self) -> dict:
        return {"radius": self.radius, "time_constant_s": self.time_constant_s, "h": self.h}


def time_constant_s(radius: float, dt_s: float) -> float:
    """Slowest error time constant of a link with this radius (s); inf when not stable."""
    if radius >= 1.0:
        return math.inf
    if radius <= 0.0:
        return 0.0
    return -dt_s / math.log(radius)


def check_link(A, KC, h: int, dt_s: float, max_time_constant_s: float, what: str) -> LinkCheck:
    """Check one link; raise UnstableLinkError stating the radius when it fails."""
    rho = link_radius(A, KC, h)
    tc = time_constant_s(rho, dt_s)
    if rho >= 1.0:
        raise UnstableLinkError(f"{what}: link companion radius {rho:.6f} >= 1 (h = {h} ticks): unstable")
    if tc > max_time_constant_s:
        raise UnstableLinkError(
            f"{what}: link companion radius {rho:.6f} (h = {h} ticks) gives a slowest time constant of "
            f"{tc:.1f} s > {max_time_constant_s:.1f} s allowed: stable but too slow to be useful")
    return LinkCheck(radius=rho, time_constant_s=tc, h=h)
