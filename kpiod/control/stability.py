"""The exact stability check of a predictor link (design §3, notes/koopman.md §3).

A link's error obeys e[k+1] = A_e e[k] − K C_e e[k−h] (paper eq. 24). In discrete time it is
stable exactly when the companion matrix of that recursion, acting on [e[k], …, e[k−h]] (size
(h+1)·n_e), has spectral radius < 1. Schur stability of A_e − K C_e (the h = 0 case) does not
imply it. A radius just below 1 is stable and useless, so the check also reports the slowest
time constant −Δt/ln ρ and refuses links slower than a margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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
