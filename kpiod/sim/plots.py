"""Figures shared by `kpiod sim --plot` and `kpiod demo` (matplotlib, imported only here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_error_plot(path: Path, t: np.ndarray, e: np.ndarray, title: str, xlabel: str) -> Path:
    """Pose errors against time, as the paper's Figs 3–11: x, y, z (m) above, ψ (rad) below.
    e: (T, 4) reference − true pose (yaw wrapped); t: (T,) s."""
    plt = pyplot()
    fig, (ax_lin, ax_yaw) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for i, name in enumerate(("x", "y", "z")):
        ax_lin.plot(t, e[:, i], label=f"e_{name}")
    ax_lin.set_ylabel("error (m)")
    ax_lin.legend(loc="upper right")
    ax_yaw.plot(t, e[:, 3], color="tab:red", label="e_ψ")
    ax_yaw.set_ylabel("error (rad)")
    ax_yaw.set_xlabel(xlabel)
    ax_yaw.legend(loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
