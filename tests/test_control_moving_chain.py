"""The moving chain of "auto" (kpiod/control/moving_chain.py): on the link grid it predicts as
the chain built for its delay; off it, it runs ⌈τ/h⌉ links, the last one shorter; its delay
moves within [1, τ_max] after a tick's advance, restarting links 2 … n at their references; it
allocates no numpy data per tick nor at a switch. (Its agreement with the plain form across
switches is in tests/test_control_speed_reference.py.)"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from test_control_speed_reference import SHIPPED, paper_moving, predictions, scene

from kpiod.control.cascade import CascadeGains
from kpiod.control.controller import ControllerBuildError, build_controller, moving_link_ticks
from kpiod.model.modelfile import load_model

MODEL_FILE = load_model(SHIPPED)


def moving(name: str = "kpio", tau_s: float = 2.0, max_delay_s: float = 5.0):
    return build_controller(name, MODEL_FILE, CascadeGains(), tau_s,
                            max_delay_s=max_delay_s).predictor


@pytest.mark.parametrize("name", ["kpio", "kpo"])
@pytest.mark.parametrize("tau_s", [0.2, 1.0, 2.0, 4.0, 5.0])
def test_on_the_link_grid_the_moving_chain_predicts_as_the_chain_built_for_the_delay(name, tau_s):
    fixed = build_controller(name, MODEL_FILE, CascadeGains(), tau_s).predictor
    got, want = predictions(moving(name, tau_s)), predictions(fixed)
    assert fixed.h == 5 and np.ptp(want[:, 0]) > 0.1
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("tau, links, last", [(1, 1, 1), (4, 1, 4), (5, 1, 5), (6, 2, 1),
                                              (53, 11, 3), (101, 21, 1), (125, 25, 5)])
def test_a_delay_runs_whole_links_and_a_shorter_last_one(tau, links, last):
    chain = moving()
    chain.set_delay(tau)
    assert (chain.n, chain.last_h, chain.n_max, chain.tau) == (links, last, 25, tau)
    y0, valid, u0 = scene(0)
    chain.reset(y0, u0)
    chain.observe(y0, valid)
    assert np.shares_memory(chain.prediction, chain.y_links[links - 1])  # link n predicts


def test_the_last_link_runs_the_design_for_its_own_length():
    """(The shipped designs for h = 1 … 5 have one gain; these differ.)"""
    chain = paper_moving(shared=True)
    chain.set_delay(53)
    entries = chain.links.correction_index
    np.testing.assert_array_equal(chain.K_e[10], chain.gains[3][entries])
    np.testing.assert_array_equal(chain.K_e[9], chain.gains[5][entries])
    chain.set_delay(55)
    np.testing.assert_array_equal(chain.K_e[10], chain.gains[5][entries])


def test_after_a_switch_links_2_to_n_see_no_innovation():
    """Bumpless: each restarted link sits on its reference, so the next tick corrects only
    link 1 (what the measurement brings)."""
    chain = moving()
    y0, valid, u0 = scene(0)
    chain.reset(y0, u0)
    for k in range(200):
        y, valid, u = scene(k)
        chain.observe(y, valid)
        chain.advance(u)
    chain.set_delay(63)
    y, valid, u = scene(200)
    chain.observe(y, valid)
    chain.advance(u)
    scale = np.abs(chain._eps[0]).max()
    assert scale > 1e-6
    assert np.abs(chain._eps[1:chain.n]).max() <= 1e-9 * max(scale, 1.0)


def test_a_delay_outside_one_tick_to_the_longest_is_refused():
    chain = moving(max_delay_s=3.0)
    assert chain.max_tau == 75
    for tau in (0, 76):
        with pytest.raises(ValueError, match="outside"):
            chain.set_delay(tau)
    with pytest.raises(ControllerBuildError, match="outside"):
        moving(tau_s=4.0, max_delay_s=3.0)
    with pytest.raises(ControllerBuildError, match="no fixed n"):
        build_controller("kpio", MODEL_FILE, CascadeGains(), 2.0, n=10, max_delay_s=5.0)


def test_the_link_length_is_the_preferred_one_with_every_shorter_design_stored():
    designs = MODEL_FILE.extra_meta["designs"]
    assert moving_link_ticks("kpio/propagated", designs) == 5
    fewer = {k: v for k, v in designs.items() if not k.endswith("/h4")}
    assert moving_link_ticks("kpio/propagated", fewer) == 3
    with pytest.raises(ControllerBuildError, match="no stable stored design for h = 1"):
        moving_link_ticks("kpio/propagated", {k: v for k, v in designs.items()
                                              if not k.endswith("/h1")})


@pytest.mark.parametrize("name", ["kpio", "kpo"])
def test_moving_the_delay_allocates_no_numpy_data(name):
    chain = moving(name)
    y0, valid, u0 = scene(0)
    chain.reset(y0, u0)
    delays = [53, 3, 77, 125, 50]

    def ticks(first: int, count: int) -> None:
        for k in range(first, first + count):
            y, valid, u = scene(k)
            chain.observe(y, valid)
            chain.advance(u)
            if k % 20 == 0:
                chain.set_delay(delays[(k // 20) % len(delays)])

    ticks(0, 100)  # warm up
    numpy_only = [tracemalloc.DomainFilter(True, np.lib.tracemalloc_domain)]
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot().filter_traces(numpy_only)
        ticks(100, 200)
        after = tracemalloc.take_snapshot().filter_traces(numpy_only)
    finally:
        tracemalloc.stop()
    kept = sum(max(stat.size_diff, 0) for stat in after.compare_to(before, "filename"))
    assert kept == 0, f"{kept} B of numpy data kept over 200 ticks and 10 switches"
