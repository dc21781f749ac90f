"""The chain's peak gain (control/peak_gain.py) and one discrepancy for the whole chain
(control/chain.py `shared_discrepancy`): the frequency response is the chain's error system
written out, a chain of PI links multiplies its links' peaks and one discrepancy stops it, the
shipped kpio design keeps within the bound up to τ = 4 s, and the shared chain still converges
and removes a constant disturbance."""

from __future__ import annotations

import numpy as np
import pytest
from test_control_predictors import TAU, delayed_plant, linear_model, prediction_errors

from kpiod import DT_S
from kpiod.config import PACKAGED_MODEL
from kpiod.control.cascade import CascadeGains
from kpiod.control.chain import ChainPredictor
from kpiod.control.controller import build_controller
from kpiod.control.design import (
    CHAIN_PEAK_BOUND,
    CHAIN_PEAK_DELAY_TICKS,
    SHIPPED_CHAIN_DISCREPANCY,
    DiagonalGains,
    chain_discrepancy_gains,
    design_link,
)
from kpiod.control.extended import extended_model
from kpiod.control.peak_gain import _responses, chain_peak_gain
from kpiod.control.stability import FILTERED, filtered_loop
from kpiod.model.modelfile import load_model

KEY = "kpio/propagated/h5"


@pytest.fixture(scope="module")
def model_file():
    return load_model(PACKAGED_MODEL, DT_S)


def link_gain(model, l_pose: float, l_velocity: float, h: int = 5) -> np.ndarray:
    ext = extended_model(model, relift=True, integral=True, propagated_h=h)
    return DiagonalGains(l_pose=l_pose, l_velocity=l_velocity).matrix(ext)


def assembled_response(model, K, h: int, n: int, beta: float, shared: bool, f: float) -> np.ndarray:
    """The chain's z-error response at frequency f from its whole error system written out as one
    state-space model x[k+1] = M x[k] + N e₀[k] (link 1 with its filter's state), prediction C_n x."""
    ext = extended_model(model, relift=True, integral=True, propagated_h=h)
    A, C, n_e = ext.A, ext.C, ext.size
    Az, Ah = A[:8, :8], np.linalg.matrix_power(A[:8, :8], h)
    A1, KC1 = filtered_loop(A, K, C, beta)
    n1 = A1.shape[0]
    S = np.eye(8)[FILTERED]
    size_rest = 8 if shared else n_e
    size = n1 + (n - 1) * size_rest
    M, N = np.zeros((size, size)), np.zeros((size, 8))
    M[:n1, :n1] = A1 - KC1
    N[:n_e] = K @ (np.eye(8) - beta * S.T @ S) @ Ah
    N[n_e:n1] = -(1 - beta) * S @ Ah
    prev = slice(0, 8)  # link i−1's z error
    for i in range(1, n):
        rows = slice(n1 + (i - 1) * size_rest, n1 + i * size_rest)
        if shared:
            Kz = K[:8]
            M[rows, rows] = Az - Kz @ C[:, :8]
            M[rows, 8:n_e] = A[:8, 8:] - Kz @ C[:, 8:]  # link 1's d error
            M[rows, prev] = Kz @ Ah
        else:
            M[rows, rows] = A - K @ C
            M[rows, prev] = K @ Ah
        prev = slice(rows.start, rows.start + 8)
    z = np.exp(2j * np.pi * f * DT_S)
    X = np.linalg.solve(z * np.eye(size) - M, N)
    return X[prev]


@pytest.mark.parametrize("shared", [False, True])
def test_the_links_recursion_is_the_chains_error_system_written_out(model_file, shared):
    model = model_file.model
    K = link_gain(model, 0.01, 0.01)
    freqs = np.array([0.003, 0.08, 0.33, 1.9])
    recursion = _responses(model, K, 5, 3, 0.6, shared, True, freqs)
    for f, got in zip(freqs, recursion, strict=True):
        np.testing.assert_allclose(got, assembled_response(model, K, 5, 3, 0.6, shared, f),
                                   rtol=1e-9, atol=1e-12)


def test_a_chain_of_pi_links_multiplies_their_peaks_and_one_discrepancy_stops_it(model_file):
    """ℓ 0.01 (the design before the bound): sway's velocity peak 1.06 per link becomes 1.9 over
    ten links and 3.5 over twenty; with one discrepancy 1.5 and 1.75; the pose block likewise."""
    model = model_file.model
    K = link_gain(model, 0.01, 0.01)
    plain = {n: chain_peak_gain(model, K, 5, n, beta=0.6) for n in (10, 20)}
    shared = {n: chain_peak_gain(model, K, 5, n, beta=0.6, shared_discrepancy=True) for n in (10, 20)}
    assert plain[10].velocity[1] > 1.8 and plain[20].velocity[1] > 3.0
    assert plain[20].pose > 2 * plain[10].pose
    for n in (10, 20):
        assert shared[n].velocity[1] < 0.9 * plain[n].velocity[1]
        assert shared[n].pose < 0.8 * plain[n].pose
    assert 0.1 < plain[10].velocity_hz[1] < 1.0  # where the hold's oscillation lives


def test_the_shipped_kpio_chain_keeps_within_the_peak_bound_up_to_4_s(model_file):
    meta = model_file.extra_meta["designs"][KEY]
    assert meta["shared_discrepancy"] is True
    K = model_file.extra_arrays[KEY + "/K"]
    peak = chain_peak_gain(model_file.model, K, 5, CHAIN_PEAK_DELAY_TICKS // 5,
                           beta=meta["velocity_innovation_filter"], shared_discrepancy=True)
    assert peak.pose <= CHAIN_PEAK_BOUND[0]
    assert max(peak.velocity) <= CHAIN_PEAK_BOUND[1]


@pytest.mark.slow
def test_the_shipped_discrepancy_gains_are_the_largest_within_the_bound(model_file):
    gains = chain_discrepancy_gains(model_file.model)
    assert (gains.l_pose, gains.l_velocity) == SHIPPED_CHAIN_DISCREPANCY
    assert model_file.extra_meta["designs"][KEY]["weights"]["l_velocity"] == SHIPPED_CHAIN_DISCREPANCY[1]


def test_no_discrepancy_gain_within_an_impossible_bound_is_refused(model_file):
    with pytest.raises(ValueError, match="peak bound"):
        chain_discrepancy_gains(model_file.model, bound=(0.5, 0.5))


# --- one discrepancy for the chain -----------------------------------------------------------------

def test_with_one_discrepancy_every_link_carries_link_ones(model_file):
    controller = build_controller("kpio", model_file, CascadeGains(), 2.0)
    chain = controller.predictor
    assert chain.shared_discrepancy and "one discrepancy" in controller.notes[-1]
    assert len(controller.checks) == 3  # link 1, links 2…n's proportional loop, link 1 filtered
    y = np.array([1.0, -2.0, 3.0, 0.5, 0.1, 0.0, 0.05, 0.0])
    chain.reset(y)
    valid = np.ones(8, dtype=bool)
    for k in range(60):
        y[4] = 0.1 + 0.02 * np.sin(0.3 * k)
        chain.observe(y, valid)
        chain.advance(np.array([20.0, 0.0, 5.0, 1.0]))
    assert np.any(chain.d[0] != 0.0)
    assert np.array_equal(chain.d, np.broadcast_to(chain.d[0], chain.d.shape))


def test_one_discrepancy_is_refused_where_there_is_none(model_file):
    with pytest.raises(ValueError, match="kpio chain"):
        design_link(model_file.model, "kpo", 5, relift=True, structure="diagonal",
                    shared_discrepancy=True)


def test_a_chain_with_one_discrepancy_converges_and_removes_a_constant_disturbance():
    model = linear_model()
    v = np.array([2e-4, -1e-4, 1e-4, 0.0, 2e-3, -1e-3, 1e-3, 1e-3])
    X, U = delayed_plant(model, 5000, seed=1, disturbance=v)
    gains, meta = design_link(model, "kpio", 5, relift=False, shared_discrepancy=True)
    assert meta["shared_discrepancy"] and meta["radius"] < 1.0
    predictor = ChainPredictor(model, gains["K_full"], TAU, 10, shared_discrepancy=True)
    err = prediction_errors(predictor, X, U)
    assert err[0] > 0.5
    assert np.max(err[-500:]) < 1e-6
