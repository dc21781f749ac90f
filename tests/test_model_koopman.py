"""KoopmanModel: lifted dynamics, re-lifting, rollout against an independent simulation."""

import math

import numpy as np
import pytest

from kpiod.model.koopman import KoopmanModel
from kpiod.model.observables import Observables

DT = 1.0 / 25.0
IDENTITY = Observables(np.zeros(4), np.ones(4), np.empty((0, 4)), None)


def linear_model(seed=0):
    rng = np.random.default_rng(seed)
    A_v = rng.standard_normal((4, 4))
    A_v *= 0.97 / np.max(np.abs(np.linalg.eigvals(A_v)))
    return KoopmanModel(
        DT, IDENTITY, A_v, 0.01 * rng.standard_normal((4, 4)), 0.01 * rng.standard_normal(4)
    )


@pytest.fixture(scope="module")
def rbf_model():
    rng = np.random.default_rng(5)
    obs = Observables.fit(rng.normal(0.0, 0.3, (2000, 4)), n_rbf=6, hydro=("|u|u", "ur"))
    nv = obs.size
    A_v = 0.9 * np.eye(nv) + 0.02 * rng.standard_normal((nv, nv))
    return KoopmanModel(DT, obs, A_v, 0.01 * rng.standard_normal((nv, 4)), np.zeros(nv))


def test_rollout_of_an_exact_linear_model_equals_the_true_trajectory():
    model = linear_model()
    rng = np.random.default_rng(1)
    U = rng.uniform(-5.0, 5.0, (400, 4))
    y0 = np.array([1.0, -2.0, 3.0, 0.5, 0.2, -0.1, 0.05, 0.3])
    # the true system, written out: η += Δt·J(ψ)ν, ν ← A ν + B u + c
    eta, nu = y0[:4].copy(), y0[4:].copy()
    truth = [y0.copy()]
    for u in U:
        c, s = math.cos(eta[3]), math.sin(eta[3])
        eta = eta + DT * np.array([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1], nu[2], nu[3]])
        nu = model.A_v @ nu + model.B_v @ u + model.c_v
        truth.append(np.concatenate([eta, nu]))
    for relift in (False, True):  # with identity observables re-lifting changes nothing
        np.testing.assert_allclose(model.rollout(y0, U, relift), truth, rtol=0, atol=1e-12)


def test_relifted_rollout_equals_repeated_relifted_steps(rbf_model):
    rng = np.random.default_rng(2)
    U = rng.uniform(-3.0, 3.0, (60, 4))
    y0 = np.array([0.0, 0.0, 2.0, -3.0, 0.1, 0.05, -0.02, 0.2])
    Y = rbf_model.rollout(y0, U, relift=True)
    x = rbf_model.lift(y0, np.empty(rbf_model.N))
    for k, u in enumerate(U):
        x = rbf_model.step(x, u, np.empty(rbf_model.N), relift=True)
        assert np.array_equal(Y[k + 1], rbf_model.C_c @ x)
        assert np.array_equal(x[4:], rbf_model.observables.lift(x[4:8], np.empty(rbf_model.nv)))
    assert not np.allclose(Y, rbf_model.rollout(y0, U, relift=False))


def test_step_without_relift_is_the_lifted_linear_map(rbf_model):
    rng = np.random.default_rng(3)
    A = np.empty((rbf_model.N, rbf_model.N))
    for yaw in (0.0, 1.0, -2.5, 7.0):
        x = rng.standard_normal(rbf_model.N)
        x[3] = yaw
        u = rng.standard_normal(4)
        expected = rbf_model.A_full(yaw, A) @ x + rbf_model.B_full @ u + rbf_model.c_full
        np.testing.assert_allclose(rbf_model.step(x, u, np.empty(rbf_model.N)), expected,
                                   rtol=0, atol=1e-13)


def test_step_may_write_into_its_own_state(rbf_model):
    x = rbf_model.lift(np.array([1.0, 2.0, 3.0, 0.4, 0.2, -0.1, 0.05, 0.3]), np.empty(rbf_model.N))
    u = np.array([1.0, -2.0, 0.5, 0.1])
    separate = rbf_model.step(x, u, np.empty(rbf_model.N), relift=True)
    rbf_model.step(x, u, x, relift=True)
    assert np.array_equal(x, separate)


def test_lift_and_output_map_recover_the_measurement(rbf_model):
    y = np.array([1.0, 2.0, 3.0, 0.4, 0.2, -0.1, 0.05, 0.3])
    x = rbf_model.lift(y, np.empty(rbf_model.N))
    assert np.array_equal(rbf_model.C_c @ x, y)
    assert rbf_model.C_c.shape == (8, rbf_model.N) and rbf_model.N == 4 + 4 + 2 + 6
    assert rbf_model.B_full.shape == (rbf_model.N, 4) and rbf_model.c_full.shape == (rbf_model.N,)


def test_yaw_is_not_wrapped_inside_the_state():
    model = KoopmanModel(DT, IDENTITY, np.eye(4), np.zeros((4, 4)), np.zeros(4))
    y0 = np.array([0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 1.0])  # 1 rad/s, held
    Y = model.rollout(y0, np.zeros((250, 4)))
    assert Y[-1, 3] == pytest.approx(3.0 + 250 * DT * 1.0)  # 13 rad, never folded to (−π, π]


def test_bad_construction_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="A_v must have shape"):
        KoopmanModel(DT, IDENTITY, np.eye(5), np.zeros((4, 4)), np.zeros(4))
    with pytest.raises(ValueError, match="dt_s"):
        KoopmanModel(0.0, IDENTITY, np.eye(4), np.zeros((4, 4)), np.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        KoopmanModel(DT, IDENTITY, np.full((4, 4), np.nan), np.zeros((4, 4)), np.zeros(4))
