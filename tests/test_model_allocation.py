"""The model calls allocate no numpy memory after warm-up.

tracemalloc, numpy domain only (np.lib.tracemalloc_domain): no net growth over many calls.
numpy serves small buffers from a cache that tracemalloc does not see, so the lift is built
with 1024 RBFs: any temporary a per-sample call could make is then ≥ 8 kB, and the peak of
traced memory during the calls must stay below 6 kB (Python scalars and views). For
`lift_batch` the temporaries would be ≥ 2 MB; its bound, 128 kB, leaves room for numpy's
ufunc iterator buffer (64 kB, not array data) that broadcasting over a chunk uses.
"""

import tracemalloc

import numpy as np
import pytest

from kpiod.model.koopman import KoopmanModel
from kpiod.model.observables import HYDRO_TERMS, Observables

NUMPY_DOMAIN = tracemalloc.DomainFilter(True, np.lib.tracemalloc_domain)
PER_SAMPLE_LIMIT_BYTES = 6 * 1024
BATCH_LIMIT_BYTES = 128 * 1024


def traced_allocation(call, repeats):
    """(net numpy-domain growth, peak transient growth) in bytes over `repeats` calls."""
    tracemalloc.start()
    try:
        for _ in range(50):  # warm up under tracing (the interpreter specialises code early)
            call()
        before = tracemalloc.take_snapshot().filter_traces([NUMPY_DOMAIN])
        tracemalloc.reset_peak()
        base, _ = tracemalloc.get_traced_memory()
        for _ in range(repeats):
            call()
        _, peak = tracemalloc.get_traced_memory()
        after = tracemalloc.take_snapshot().filter_traces([NUMPY_DOMAIN])
    finally:
        tracemalloc.stop()
    growth = sum(stat.size_diff for stat in after.compare_to(before, "filename"))
    return growth, peak - base


@pytest.fixture(scope="module")
def model():
    rng = np.random.default_rng(0)
    centres = rng.standard_normal((1024, 4))
    obs = Observables(np.zeros(4), np.full(4, 0.4), centres, 2.5, tuple(HYDRO_TERMS))
    nv = obs.size
    A_v = 0.9 * np.eye(nv) + 0.001 * rng.standard_normal((nv, nv))
    return KoopmanModel(1 / 25, obs, A_v, 0.01 * rng.standard_normal((nv, 4)), np.zeros(nv))


def assert_allocation_free(call, transient_limit=PER_SAMPLE_LIMIT_BYTES, repeats=20):
    growth, transient = traced_allocation(call, repeats)
    assert growth == 0
    assert transient < transient_limit


def test_lift_allocates_nothing(model):
    obs, nu = model.observables, np.array([0.2, -0.1, 0.05, 0.3])
    out = np.empty(obs.size)
    assert_allocation_free(lambda: obs.lift(nu, out))


def test_lift_batch_allocates_nothing(model):
    obs = model.observables
    nu = np.random.default_rng(1).normal(0.0, 0.3, (300, 4))  # two chunks
    out = np.empty((300, obs.size))
    assert_allocation_free(lambda: obs.lift_batch(nu, out), BATCH_LIMIT_BYTES, repeats=3)


def test_jacobian_allocates_nothing(model):
    obs, nu = model.observables, np.array([0.2, -0.1, 0.05, 0.3])
    out = np.empty((obs.size, 4))
    assert_allocation_free(lambda: obs.jacobian(nu, out))


@pytest.mark.parametrize("relift", [False, True])
def test_step_allocates_nothing(model, relift):
    x = model.lift(np.array([1.0, 2.0, 3.0, 0.4, 0.2, -0.1, 0.05, 0.3]), np.empty(model.N))
    u = np.array([10.0, -5.0, 3.0, 1.0])
    out = np.empty(model.N)
    assert_allocation_free(lambda: model.step(x, u, out, relift))


def test_model_lift_and_A_full_allocate_nothing(model):
    y = np.array([1.0, 2.0, 3.0, 0.4, 0.2, -0.1, 0.05, 0.3])
    x, A = np.empty(model.N), np.empty((model.N, model.N))
    assert_allocation_free(lambda: model.lift(y, x))
    assert_allocation_free(lambda: model.A_full(0.7, A))
