"""A kpio/kpo chain whose delay moves in the loop (`controller.assumed_delay_s = "auto"`).

Built once for the longest delay τ_max of the search: n_max = ⌈τ_max/h⌉ links of h ticks
(`controller.moving_link_ticks`: PREFERRED_LINK_TICKS, shorter when a design for a shorter link
is missing), a command history of τ_max. A
delay τ (1 … τ_max ticks) runs the first n = ⌈τ/h⌉ links: links 1 … n−1 of h ticks, as the
chain of `control/chain.py` runs them, and a last link of h_n = τ − (n−1)h ∈ 1 … h ticks with
the stored design for h_n. Link i still estimates x[k + H_i] (H_i = i·h, H_n = τ) and is fed
u[k + H_i − τ]; the last one's propagated reference is link n−1 rolled h_n steps over
u[k − h_n] … u[k − 1] (the tail rollout, the last h_n of its h steps). When τ is a multiple of
h this is the chain `build_controller` builds for τ itself (`tests/test_control_moving_chain.py`).

The links after the n-th keep stepping (their commands and references read the history at
the lags of τ_max, shifted, and mean nothing): the per-tick work and the memory are those of
τ_max, whatever τ runs; nothing is allocated per tick or at a switch.

`set_delay(τ)` (after a tick's `advance`): the lags, the last link's gain and the prediction
(link n's output) move to τ, and links 2 … n restart at their propagated references over the
new delay's commands, in order — link i at link i−1 rolled h_i steps over the commands it is
fed from the next tick on, with its own d — so that none of them sees an innovation on the
next tick (bumpless to first order). Link 1 and the discrepancy d are kept (link 1 estimates
x[k + h] whatever τ ≥ h is; d is the model's discrepancy, a current's among it); without one
discrepancy for the chain, a link that was not running takes the d of the link before it.
"""

from __future__ import annotations

import numpy as np

from kpiod.control.batch import rollout
from kpiod.control.chain import ChainPredictor, Q


class MovingChain(ChainPredictor):
    """`ChainPredictor` for any delay of 1 … `max_tau` ticks (`set_delay`). gains: K_e of the
    stored design for every link length 1 … h (each (n_e, 8)); the rest as ChainPredictor."""

    def __init__(self, model, gains: dict[int, np.ndarray], h: int, tau_ticks: int,
                 max_tau_ticks: int, *, integral: bool = True, relift: bool = False,
                 velocity_innovation_filter: float = 0.0, shared_discrepancy: bool = False,
                 plain: bool = False):
        missing = [r for r in range(1, h + 1) if r not in gains]
        if h < 1 or missing:
            raise ValueError(f"a moving chain of {h}-tick links needs a design for every link "
                             f"length 1 … {h}; missing {missing}")
        if not 1 <= tau_ticks <= max_tau_ticks:
            raise ValueError(f"τ = {tau_ticks} ticks outside [1, {max_tau_ticks}]")
        n_max = -(-max_tau_ticks // h)
        base = np.asarray(gains[h], dtype=float)
        super().__init__(model, np.repeat(base[np.newaxis], n_max, axis=0), n_max * h, n_max,
                         integral=integral, relift=relift,
                         velocity_innovation_filter=velocity_innovation_filter,
                         shared_discrepancy=shared_discrepancy, plain=plain)
        self.n_max, self.max_tau = n_max, max_tau_ticks
        self._built = n_max * h
        self.gains = {r: np.asarray(gains[r], dtype=float) for r in range(1, h + 1)}
        """K_e of each link length (n_e, 8)."""
        entries = self.links.correction_index
        self._gains = {r: np.ascontiguousarray(K[entries]) for r, K in self.gains.items()}
        """K_e of each link length, restricted to the entries of w the links' step takes."""
        self._tail = tail = rollout(model, h, 1, "state" if relift else None, plain=plain)
        self._tail_y = np.zeros((1, Q))
        # step s of the tail (its last h_n are run): u[k − (h − s)], whatever τ is
        self._tail_commands = self.commands.reader((h - np.arange(h))[:, np.newaxis],
                                                   tail.commands)
        self._tail_start = (tail.eta0[0], tail.nu0[0] if relift else tail.psi0[0])
        self._set_delay(tau_ticks)

    # --- the delay ----------------------------------------------------------------------------
    def set_delay(self, tau_ticks: int) -> None:
        """Predict `tau_ticks` (1 … `max_tau`) ahead from the next tick on; links 2 … n restart
        at their references (the module docstring). Call after `advance`."""
        before = self.n
        self._set_delay(tau_ticks)
        if self.d is not None and not self.shared_discrepancy:  # links not running till now
            for i in range(before, self.n):
                np.copyto(self.d[i], self.d[i - 1])
        self._restart_links()

    def _set_delay(self, tau_ticks: int) -> None:
        if not 1 <= tau_ticks <= self.max_tau:
            raise ValueError(f"τ = {tau_ticks} ticks outside [1, {self.max_tau}]")
        h = self.h
        self.tau = tau_ticks
        self.n = n = -(-tau_ticks // h)
        self.last_h = last = tau_ticks - (n - 1) * h
        self._newer = self._built - tau_ticks
        self._last_command = self.links.commands[n - 1]
        self.prediction = self.y_links[n - 1]
        np.copyto(self.K_e, self._gains[h])
        np.copyto(self.K_e[n - 1], self._gains[last])
        self._tail.start_at(h - last)
        self._tail_d = None if self.d is None else self.d[n - 1:n]
        self._last_reference = self._reference_y[n - 1]
        links = self.links
        if n == 1:  # link 1's reference starts at the measurement
            self._tail_source = None
        else:
            self._tail_source = (links.eta[n - 2], links.nu[n - 2] if self.relift
                                 else links.psi[n - 2])

    def _restart_links(self) -> None:
        """Links 2 … n at link i−1 rolled h_i steps over the commands of the next tick's
        reference (lags one less: u[k+1] is not pushed yet), with link i's own d."""
        tail, links, h = self._tail, self.links, self.h
        reached = h
        for i in range(1, self.n):
            length = h if i < self.n - 1 else self.last_h
            reached += length  # H_i, 1-based link i + 1
            tail.start_at(h - length)
            np.copyto(self._tail_start[0], links.eta[i - 1])
            np.copyto(self._tail_start[1], links.nu[i - 1] if self.relift else links.psi[i - 1])
            self._tail_commands.read(reached + 1 - self.tau)
            tail.run(None if self.d is None else self.d[i:i + 1], self._tail_y)
            links.set_row(i, self._tail_y[0, 0:4], self._tail_y[0, 4:8])
        tail.start_at(h - self.last_h)
        links.outputs(self.y_links)

    # --- the tick -------------------------------------------------------------------------------
    def advance(self, u_applied) -> None:
        """`ChainPredictor.advance`; the last running link is fed u[k] itself."""
        self.commands.push(u_applied)
        self._link_commands.read(self._newer)
        np.copyto(self._last_command, u_applied)
        self._step_links()

    def _propagate_references(self) -> None:
        """Links 1 … n−1's references as the chain's; link n's from the tail rollout."""
        super()._propagate_references()
        eta0, start0 = self._tail_start
        if self._tail_source is None:
            y = self._y
            np.copyto(eta0, y[0:4])
            if self.relift:
                np.copyto(start0, y[4:8])
            else:
                self.model.observables.lift(y[4:8], start0)
        else:
            np.copyto(eta0, self._tail_source[0])
            np.copyto(start0, self._tail_source[1])
        self._tail_commands.read()
        self._tail.run(self._tail_d, self._tail_y)
        np.copyto(self._last_reference, self._tail_y[0])
