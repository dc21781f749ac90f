"""The chain's peak gain: how much of an error the chain passes on, amplified, to its prediction.

Spectral radius says a link's error decays; it does not say how much a link amplifies, on the
way, the error it inherits. Every link of the chain (`control/chain.py`) is driven by the one
before it: with the propagated innovation link i's error obeys (docs/design.md §3)

    eᵢ[k+1] = (A_e − K_e C_h) eᵢ[k] + K_e C_c A_zʰ e_z,ᵢ₋₁[k]        (e_z,₀: the measurement's)

so link i passes on e_z,ᵢ₋₁ through Tᵢ(z) = (zI − A_e + K_e C_h)⁻¹ K_e C_c A_zʰ, and the chain's
prediction error is the measurement's (or the model's: a model error shows in the innovation
as a measurement error would) through the product T_n(z)…T_1(z). A PI link's Tᵢ has a
resonant peak above 1 at a fraction of a hertz (the integral state d, gain ℓ), and n links
raise it to the n-th power. With one discrepancy for the whole chain (`shared_discrepancy`:
links 2…n use link 1's d and correct only their own z) only link 1 is a PI loop: the others
are proportional observers, whose Tᵢ stays at or below 1 on the diagonal.

`chain_peak_gain` computes the frequency response of the measurement-to-prediction error map
of the chain exactly as it runs (link 1 with its velocity innovation filter, links 2…n plain or
sharing d) by the links' recursion at each frequency, and reports its peaks:

- `pose`: the largest singular value of the 4 × 4 pose block (x, y, z, ψ ← x, y, z, ψ);
- `velocity`: per axis u, v, w, r, the gain from that axis's velocity error to its own;

the off-diagonal blocks (a velocity error becoming a position error τ later) are the
kinematics, not amplification. On the re-lifted reduced model at yaw 0 (`control/extended.py`),
the form the links are designed and checked on. Design time only (`kpiod fit`, the tests):
numpy, no scipy, one small solve per link and frequency.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpiod.control.extended import extended_model
from kpiod.control.stability import FILTERED, filtered_loop

Q = 8
FREQUENCIES = 600
"""Grid size: log-spaced from 10⁻⁴ Hz to Nyquist, then refined around the largest point."""


@dataclass(frozen=True)
class ChainPeakGain:
    """Peaks of the chain's error map (measurement error → prediction error τ ahead)."""

    pose: float
    pose_hz: float
    velocity: tuple[float, float, float, float]
    velocity_hz: tuple[float, float, float, float]

    @property
    def worst(self) -> float:
        return max(self.pose, *self.velocity)

    def as_dict(self) -> dict:
        return {"pose": self.pose, "pose_hz": self.pose_hz, "velocity": list(self.velocity),
                "velocity_hz": list(self.velocity_hz), "worst": self.worst}


def _frequencies(dt_s: float) -> np.ndarray:
    return np.geomspace(1e-4, 0.5 / dt_s, FREQUENCIES)


def _responses(model, K: np.ndarray, h: int, n: int, beta: float, shared: bool,
               integral: bool, freqs: np.ndarray) -> np.ndarray:
    """The chain's z-error response to the measurement's z-error, (len(freqs), 8, 8)."""
    ext = extended_model(model, relift=True, integral=integral, propagated_h=h)
    A, C, n_e = ext.A, ext.C, ext.size
    nz = Q  # the reduced model's z = [η, ν]
    Az = A[:nz, :nz]
    drive = K @ np.linalg.matrix_power(Az, h)  # K_e C_c A_zʰ (C_c = [I 0] on z)
    A1, KC1 = filtered_loop(A, K, C, beta)
    n1 = A1.shape[0]
    drive1 = np.zeros((n1, nz))
    if beta:  # the filter sees the drive's u, v, w innovation like its own (stability.filtered_loop)
        S = np.eye(Q)[FILTERED]
        P = S.T @ S
        drive1[:n_e] = K @ (np.eye(Q) - beta * P) @ np.linalg.matrix_power(Az, h)
        drive1[n_e:] = -(1.0 - beta) * S @ np.linalg.matrix_power(Az, h)
    else:
        drive1[:n_e] = drive
    F1 = A1 - KC1
    if shared and integral and n > 1:
        Kz = K[:nz]
        Fz = Az - Kz @ C[:, :nz]
        couple = A[:nz, nz:] - Kz @ C[:, nz:]  # how link 1's d error enters a sharing link
        drive_z = Kz @ np.linalg.matrix_power(Az, h)
    out = np.zeros((len(freqs), nz, nz), dtype=complex)
    eye1, eye = np.eye(n1), np.eye(n_e)
    for j, f in enumerate(freqs):
        z = np.exp(2j * np.pi * f * model.dt_s)
        X1 = np.linalg.solve(z * eye1 - F1, drive1)
        Xz, Xd = X1[:nz], X1[nz:n_e] if integral else None
        for _ in range(n - 1):
            if shared and integral:
                Xz = np.linalg.solve(z * np.eye(nz) - Fz, drive_z @ Xz + couple @ Xd)
            else:
                X = np.linalg.solve(z * eye - (A - K @ C), drive @ Xz)
                Xz = X[:nz]
        out[j] = Xz
    return out


def chain_peak_gain(model, K: np.ndarray, h: int, n: int, *, beta: float = 0.0,
                    shared_discrepancy: bool = False, integral: bool = True) -> ChainPeakGain:
    """Peaks of the n-link chain's measurement-to-prediction error map (design time).

    K: the link gain on the re-lifted reduced model (the design's "K", n_e × 8), shared by every
    link (with `shared_discrepancy` links 2…n use its z rows only); beta: link 1's velocity
    innovation filter."""
    freqs = _frequencies(model.dt_s)
    gains = _responses(model, K, h, n, beta, shared_discrepancy, integral, freqs)
    pose = np.linalg.svd(gains[:, 0:4, 0:4], compute_uv=False)[:, 0]
    vel = np.abs(np.diagonal(gains[:, 4:8, 4:8], axis1=1, axis2=2))
    # refine around the largest grid point of each peak (the grid is ~1.5 % apart)
    j = int(np.argmax(pose))
    pose_peak, pose_hz = float(pose[j]), float(freqs[j])
    fine = np.geomspace(freqs[max(j - 1, 0)], freqs[min(j + 1, len(freqs) - 1)], 21)
    fg = _responses(model, K, h, n, beta, shared_discrepancy, integral, fine)
    fp = np.linalg.svd(fg[:, 0:4, 0:4], compute_uv=False)[:, 0]
    if fp.max() > pose_peak:
        pose_peak, pose_hz = float(fp.max()), float(fine[int(np.argmax(fp))])
    jv = np.argmax(vel, axis=0)
    return ChainPeakGain(pose=pose_peak, pose_hz=pose_hz,
                         velocity=tuple(float(vel[jv[a], a]) for a in range(4)),
                         velocity_hz=tuple(float(freqs[jv[a]]) for a in range(4)))
