"""The chain's velocity innovation filter (β): off is today's chain, on it is what the equations say,
it is reset with the predictor, and the link check judges the loop with the filter's state."""

from __future__ import annotations

import argparse
import copy
import math
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kpiod import DT_S
from kpiod.commands import fit
from kpiod.config import PACKAGED_MODEL
from kpiod.control.cascade import CascadeGains
from kpiod.control.chain import ChainPredictor
from kpiod.control.controller import ControllerBuildError, build_controller
from kpiod.control.design import DiagonalGains, design_link
from kpiod.control.extended import extended_model
from kpiod.control.stability import UnstableLinkError, check_link, filtered_loop, link_radius
from kpiod.model.modelfile import load_model

KEY = "kpio/propagated/h5"


@pytest.fixture(scope="module")
def model_file():
    return load_model(PACKAGED_MODEL, DT_S)


def without_filter(model_file):
    """A copy of the model file whose designs carry no β at all (files made before the option)."""
    out = replace(model_file, extra_meta=copy.deepcopy(model_file.extra_meta))
    for meta in out.extra_meta["designs"].values():
        meta.pop("velocity_innovation_filter", None)
    return out


def with_filter(model_file, beta: float):
    """A copy of the model file whose chain designs carry β in their meta."""
    out = replace(model_file, extra_meta=copy.deepcopy(model_file.extra_meta))
    for key, meta in out.extra_meta["designs"].items():
        if key.startswith(("kpio/", "kpo/")):
            meta["velocity_innovation_filter"] = beta
    return out


def scene(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y, valid, u_applied) at tick k: a turning, swaying vehicle, a DVL report every 5th tick."""
    t = 0.04 * k
    y = np.array([0.2 * t, 0.1 * math.sin(t), 2.0 + 0.05 * t, math.remainder(1.0 + 0.2 * t, 2 * math.pi),
                  0.2 + 0.05 * math.sin(2 * t), 0.05 * math.cos(6 * t), 0.02, 0.2])
    valid = np.ones(8, dtype=bool)
    valid[4:8] = k % 5 == 0
    u = np.array([10.0 * math.sin(0.3 * t), 8.0 * math.cos(6 * t), -3.0, 1.0])
    return y, valid, u


def predictions(controller, ticks: int = 200) -> np.ndarray:
    y0, _, u0 = scene(0)
    controller.reset(y0, u0)
    out = np.zeros((ticks, 8))
    for k in range(ticks):
        y, valid, u = scene(k)
        controller.predictor.observe(y, valid)
        out[k] = controller.prediction
        controller.predictor.advance(u)
    return out


def build(model_file, **kw):
    return build_controller("kpio", model_file, CascadeGains(), 2.0, **kw)


# --- off is today's chain; on is the filter ------------------------------------------------------

def test_beta_zero_in_the_meta_gives_bit_identical_predictions_to_a_meta_without_it(model_file):
    plain = predictions(build(without_filter(model_file), n=10))
    off = predictions(build(with_filter(model_file, 0.0), n=10))
    assert np.array_equal(plain, off)


def test_build_controller_runs_the_chain_with_the_stored_beta_and_says_so(model_file):
    controller = build(with_filter(model_file, 0.8))
    assert controller.predictor.velocity_innovation_filter == 0.8
    assert any("filter β = 0.8" in note for note in controller.notes)
    assert not np.array_equal(predictions(controller), predictions(build(with_filter(model_file, 0.0))))


def test_kpio_exact_ignores_the_chains_filter(model_file):
    exact = build_controller("kpio-exact", with_filter(model_file, 0.8), CascadeGains(), 2.0)
    assert exact.predictor.observer.velocity_innovation_filter == 0.0


def chain_pair(model_file, beta: float):
    K = model_file.extra_arrays[KEY + "/K_full"]
    return [ChainPredictor(model_file.model, K, 5, 1, relift=True,
                           velocity_innovation_filter=b) for b in (0.0, beta)]


def test_a_fresh_velocity_moves_the_discrepancy_by_1_minus_beta_of_the_unfiltered_innovation(model_file):
    beta = 0.8
    plain, filtered = chain_pair(model_file, beta)
    y0 = np.array([0.0, 0.0, 2.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    y = y0 + np.array([0.02, -0.01, 0.01, 0.01, 0.2, -0.1, 0.05, 0.03])  # the vehicle moved
    for chain in (plain, filtered):
        chain.reset(y0)
        chain.observe(y, np.ones(8, dtype=bool))
        chain.advance(np.zeros(4))
    d0, d = plain.d[0], filtered.d[0]
    assert np.all(np.abs(d0[4:7]) > 1e-5)  # the unfiltered innovation does move d
    np.testing.assert_allclose(d[4:7], (1 - beta) * d0[4:7], rtol=1e-12)
    np.testing.assert_array_equal(d[[0, 1, 2, 3, 7]], d0[[0, 1, 2, 3, 7]])  # pose and r unfiltered


def test_link_ones_filter_holds_still_while_no_velocity_is_fresh(model_file):
    plain, filtered = chain_pair(model_file, 0.8)
    no_velocity = np.array([True] * 4 + [False] * 4)
    out = []
    for chain in (plain, filtered):
        y0, _, u0 = scene(0)
        chain.reset(y0, u0)
        for k in range(100):
            y, _, u = scene(k)
            chain.observe(y, no_velocity)
            chain.advance(u)
        out.append(chain.prediction.copy())
    np.testing.assert_array_equal(out[0], out[1])


def test_the_filter_state_is_reset_with_the_predictor(model_file):
    controller = build(with_filter(model_file, 0.8))
    first = predictions(controller)
    second = predictions(controller)  # same scene again after reset()
    assert np.array_equal(first, second)
    assert np.array_equal(first, predictions(build(with_filter(model_file, 0.8))))


def test_a_filtered_chain_tick_allocates_no_numpy_memory(model_file):
    controller = build(with_filter(model_file, 0.8))
    predictions(controller, 50)
    ticks = [scene(k) for k in range(50, 150)]
    numpy_only = [tracemalloc.DomainFilter(True, np.lib.tracemalloc_domain)]
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot().filter_traces(numpy_only)
        for y, valid, u in ticks:
            controller.predictor.observe(y, valid)
            controller.predictor.advance(u)
        after = tracemalloc.take_snapshot().filter_traces(numpy_only)
    finally:
        tracemalloc.stop()
    assert [s for s in after.compare_to(before, "lineno") if s.count_diff > 0] == []


@pytest.mark.parametrize("beta", [-0.1, 1.0, 1.5])
def test_a_beta_outside_0_1_is_refused_by_the_chain(model_file, beta):
    with pytest.raises(ValueError, match="velocity_innovation_filter"):
        chain_pair(model_file, beta)


# --- the check with the filter's state -----------------------------------------------------------

def simulated_error(A, K, C, beta: float, e0: np.ndarray, ticks: int) -> np.ndarray:
    """e[k] of the link run as the chain runs it: ε = C e[k], u, v, w of ε low-passed."""
    e = e0.copy()
    f = np.zeros(3)
    for _ in range(ticks):
        eps = C @ e
        f = beta * f + (1 - beta) * eps[4:7]
        eps[4:7] = f
        e = A @ e - K @ eps
    return e


def test_the_augmented_loop_is_the_recursion_the_filtered_link_runs():
    rng = np.random.default_rng(1)
    n = 10
    A = np.eye(n) + 0.05 * rng.standard_normal((n, n))
    K = 0.3 * rng.standard_normal((n, 8))
    C = rng.standard_normal((8, n))
    e0 = rng.standard_normal(n)
    A_x, KC_x = filtered_loop(A, K, C, 0.7)
    x = np.concatenate([e0, np.zeros(3)])
    for _ in range(20):
        x = (A_x - KC_x) @ x
    np.testing.assert_allclose(x[:n], simulated_error(A, K, C, 0.7, e0, 20), rtol=1e-10, atol=1e-12)


def test_beta_zero_gives_the_plain_link_matrices(model_file):
    ext = extended_model(model_file.model, relift=True, integral=True, propagated_h=5)
    K = model_file.extra_arrays[KEY + "/K"]
    A, KC = filtered_loop(ext.A, K, ext.C, 0.0)
    assert A is ext.A and np.array_equal(KC, K @ ext.C)


def test_the_filter_can_destabilise_a_link_the_plain_check_accepts():
    """An open-loop unstable mode a seen through u: the filter's pole multiplies it (det = aβ)."""
    a, beta = 1.05, 0.97
    A = np.array([[a]])
    C = np.zeros((8, 1))
    C[4, 0] = 1.0
    K = C.T.copy()  # deadbeat on the plain link: A − KC = 0.05
    assert check_link(A, K @ C, DT_S, 10.0, "plain").radius == pytest.approx(a - 1.0)
    assert link_radius(*filtered_loop(A, K, C, beta)) > 1.0
    with pytest.raises(UnstableLinkError, match="unstable"):
        check_link(*filtered_loop(A, K, C, beta), DT_S, 10.0, "filtered")
    assert check_link(*filtered_loop(A, K, C, 0.5), DT_S, 10.0, "mild filter").radius < 1.0


def with_design(model_file, diagonal: DiagonalGains):
    """A copy of the model file whose kpio h = 5 link is `diagonal`'s, each link its own d."""
    gains, meta = design_link(model_file.model, "kpio", 5, relift=True, structure="diagonal",
                              diagonal=diagonal)
    out = replace(model_file, extra_arrays=dict(model_file.extra_arrays),
                  extra_meta=copy.deepcopy(model_file.extra_meta))
    out.extra_arrays[KEY + "/K"], out.extra_arrays[KEY + "/K_full"] = gains["K"], gains["K_full"]
    out.extra_meta["designs"][KEY] = meta
    return out


@pytest.mark.parametrize(("beta", "refusal"), [(0.985, "too slow"), (0.995, "unstable")])
def test_build_controller_refuses_a_filter_the_plain_check_of_the_link_accepts(model_file, beta,
                                                                              refusal):
    """A kpio link with the discrepancy gains ℓ 0.01 shipped before the peak-gain bound (plain
    radius 0.9931; β 0.6 and 0.9 leave it there): the filter's lag turns an oscillatory pair slow
    (β 0.985: radius 0.9976, 17 s against a 10 s limit) and then unstable (β ≥ 0.99: 1.0001 and
    up)."""
    link = with_design(model_file, DiagonalGains(l_pose=0.01, l_velocity=0.01))
    assert build(with_filter(link, 0.0)).checks[0].radius < 0.995
    with pytest.raises(ControllerBuildError, match=refusal):
        build(with_filter(link, beta), max_link_time_constant_s=10.0)


def test_the_unfiltered_links_are_checked_too(model_file):
    """Links 2…n run the plain loop: on the ℓ 0.01 link, velocity gains 3.5× make it unstable
    (radius 1.30) while link 1's filtered loop (β 0.6) stays at 0.993 — the build is refused."""
    bold = with_filter(with_design(model_file, DiagonalGains(l_pose=0.01, l_velocity=0.01)), 0.6)
    bold = replace(bold, extra_arrays=dict(bold.extra_arrays))
    K = bold.extra_arrays[KEY + "/K"].copy()
    K[:, 4:7] *= 3.5
    bold.extra_arrays[KEY + "/K"] = K
    with pytest.raises(ControllerBuildError, match=r"innovation\): link radius 1\.3"):
        build(bold)


# --- design and fit ------------------------------------------------------------------------------

def test_design_link_judges_and_stores_beta(model_file):
    plain_gains, plain = design_link(model_file.model, "kpio", 5, relift=True, structure="diagonal")
    gains, meta = design_link(model_file.model, "kpio", 5, relift=True, structure="diagonal",
                              velocity_innovation_filter=0.99)
    assert (plain["velocity_innovation_filter"], meta["velocity_innovation_filter"]) == (0.0, 0.99)
    assert np.array_equal(gains["K"], plain_gains["K"])
    assert meta["radius"] > plain["radius"]  # the filter's slow pole shows in the stored radius
    with pytest.raises(ValueError, match="kpio-exact"):
        design_link(model_file.model, "kpio-exact", 0, relift=True, structure="diagonal",
                    diagonal=DiagonalGains(), velocity_innovation_filter=0.5)


def parse(*argv: str):
    parser = argparse.ArgumentParser()
    fit.add_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize("value", ["1", "1.5", "-0.2"])
def test_fit_refuses_a_filter_outside_0_1_before_fitting(value, capsys):
    assert fit.run(parse("--generate", "-o", "unused.npz", "--velocity-innovation-filter", value)) == 2
    assert "--velocity-innovation-filter" in capsys.readouterr().err


def test_fit_designs_the_shipped_filter_by_default():
    assert parse("--generate", "-o", "unused.npz").velocity_innovation_filter == 0.6


@pytest.mark.slow
def test_fit_stores_beta_in_the_chain_designs_and_the_built_kpio_runs_it(tmp_path):
    out = tmp_path / "model.npz"
    data = str(Path(__file__).parent / "data" / "teleop.kprec")
    # 20 s of training data: the quality gate would refuse the model; its designs are the point
    assert fit.run(parse(data, "--split-s", "20", "--holdout", "1", "-o", str(out),
                         "--velocity-innovation-filter", "0.6", "--force")) == 0
    model_file = load_model(out)
    designs = model_file.extra_meta["designs"]
    chains = [meta for key, meta in designs.items() if key != "kpio-exact/h0"]
    assert {meta["velocity_innovation_filter"] for meta in chains} == {0.6}
    assert "velocity_innovation_filter" not in designs["kpio-exact/h0"]
    assert build(model_file).predictor.velocity_innovation_filter == 0.6
