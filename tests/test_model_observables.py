"""Observables ψᵛ(ν): values, batch = single, Jacobian, fitting rule, persistence."""

import json

import numpy as np
import pytest

from kpiod.model.observables import HYDRO_TERMS, Observables, kmeans_pp

ALL_HYDRO = tuple(HYDRO_TERMS)


def velocity_samples(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal([0.1, 0.0, 0.05, 0.0], [0.4, 0.3, 0.2, 1.2], (n, 4))


@pytest.fixture(scope="module")
def observables():
    return Observables.fit(velocity_samples(), n_rbf=8, hydro=ALL_HYDRO, seed=3)


def test_lift_starts_with_the_raw_velocities(observables):
    nu = np.array([0.3, -0.2, 0.1, 0.5])
    out = observables.lift(nu, np.empty(observables.size))
    assert observables.size == 4 + 7 + 8
    assert np.array_equal(out[:4], nu)


def test_hydrodynamic_terms_and_rbfs_follow_their_formulas(observables):
    nu = np.array([0.3, -0.2, 0.1, -0.5])
    out = observables.lift(nu, np.empty(observables.size))
    s = (nu - observables.mean) / observables.std
    u, v, w, r = s
    expected_hydro = [abs(u) * u, abs(v) * v, abs(w) * w, abs(r) * r, u * v, u * r, v * r]
    np.testing.assert_allclose(out[4:11], expected_hydro, rtol=1e-14)
    d2 = np.sum((s - observables.centres) ** 2, axis=1)
    np.testing.assert_allclose(out[11:], np.exp(-d2 / (2 * observables.sigma**2)), rtol=1e-12)


def test_lift_batch_equals_row_by_row_lift_across_chunks(observables):
    nu = velocity_samples(n=700, seed=5)  # more rows than one scratch chunk
    batch = observables.lift_batch(nu, np.empty((700, observables.size)))
    rows = np.array([observables.lift(x, np.empty(observables.size)) for x in nu])
    np.testing.assert_allclose(batch, rows, rtol=0, atol=1e-15)


def test_jacobian_matches_central_finite_differences(observables):
    rng = np.random.default_rng(1)
    jac = np.empty((observables.size, 4))
    for nu in rng.normal(0.0, 0.5, (5, 4)):
        observables.jacobian(nu, jac)
        fd = np.empty_like(jac)
        h = 1e-6
        for i in range(4):
            step = np.zeros(4)
            step[i] = h
            plus = observables.lift(nu + step, np.empty(observables.size))
            minus = observables.lift(nu - step, np.empty(observables.size))
            fd[:, i] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-7)


def test_fit_is_deterministic_for_a_seed_and_width_is_the_median_centre_spacing():
    samples = velocity_samples()
    a = Observables.fit(samples, n_rbf=6, hydro=(), width_scale=0.5, seed=11)
    b = Observables.fit(samples, n_rbf=6, hydro=(), width_scale=0.5, seed=11)
    assert np.array_equal(a.centres, b.centres) and a.sigma == b.sigma
    i, j = np.triu_indices(6, k=1)
    spacing = np.median(np.linalg.norm(a.centres[i] - a.centres[j], axis=1))
    assert a.sigma == pytest.approx(0.5 * spacing, rel=1e-15)
    np.testing.assert_allclose(a.mean, samples.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(a.std, samples.std(axis=0), rtol=1e-12)


def test_kmeans_finds_well_separated_clusters():
    rng = np.random.default_rng(2)
    truth = np.array([[5.0, 0, 0, 0], [-5.0, 0, 0, 0], [0, 5.0, 0, 0], [0, 0, 0, -5.0]])
    points = np.vstack([c + 0.1 * rng.standard_normal((500, 4)) for c in truth])
    centres = kmeans_pp(points, 4, seed=0)
    nearest = np.min(np.linalg.norm(centres[:, None, :] - truth[None], axis=2), axis=0)
    assert np.all(nearest < 0.05)


def test_meta_round_trip_through_json_reproduces_the_lift_exactly(observables):
    again = Observables.from_meta(json.loads(json.dumps(observables.to_meta())))
    nu = velocity_samples(n=50, seed=9)
    a = observables.lift_batch(nu, np.empty((50, observables.size)))
    b = again.lift_batch(nu, np.empty((50, again.size)))
    assert np.array_equal(a, b)
    assert again.hydro == observables.hydro and again.seed == 3


def test_identity_lift_without_rbfs_or_hydro_terms():
    obs = Observables.fit(velocity_samples(), n_rbf=0)
    nu = np.array([0.3, -0.2, 0.1, 0.5])
    assert obs.size == 4 and obs.sigma is None
    assert np.array_equal(obs.lift(nu, np.empty(4)), nu)


def test_an_axis_never_excited_keeps_unit_std():
    samples = velocity_samples()
    samples[:, 2] = 0.0
    obs = Observables.fit(samples, n_rbf=4, hydro=("|w|w",))
    assert obs.std[2] == 1.0
    assert np.all(np.isfinite(obs.lift(np.array([0.1, 0.1, 0.2, 0.1]), np.empty(obs.size))))


def test_bad_input_is_refused_with_a_clear_error():
    samples = velocity_samples()
    with pytest.raises(ValueError, match="unknown hydrodynamic"):
        Observables.fit(samples, n_rbf=2, hydro=("|q|q",))
    samples[10, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        Observables.fit(samples, n_rbf=2)
    with pytest.raises(ValueError, match=r"\(n, 4\)"):
        Observables.fit(np.zeros((10, 3)), n_rbf=2)
    with pytest.raises(ValueError, match="incomplete"):
        Observables.from_meta({"mean": [0, 0, 0, 0]})
