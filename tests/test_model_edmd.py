"""EDMD fit: exact recovery, ridge optimality, pair selection, spectrum diagnostics."""

import numpy as np
import pytest

from kpiod.model.edmd import Run, clip_spectrum, fit_edmd, slow_modes, snapshot_pairs
from kpiod.model.observables import Observables

IDENTITY = Observables(np.zeros(4), np.ones(4), np.empty((0, 4)), None)


def random_linear_system(rng, rho=0.95):
    """(A, B, c) of ν[k+1] = A ν[k] + B u[k] + c with spectral radius rho."""
    A = rng.standard_normal((4, 4))
    A *= rho / np.max(np.abs(np.linalg.eigvals(A)))
    return A, 0.05 * rng.standard_normal((4, 4)), 0.1 * rng.standard_normal(4)


def simulate(system, rng, T, noise=0.0, nu0=None):
    A, B, c = system
    u = rng.uniform(-1.0, 1.0, (T, 4))
    nu = np.empty((T, 4))
    nu[0] = rng.standard_normal(4) if nu0 is None else nu0
    for k in range(T - 1):
        nu[k + 1] = A @ nu[k] + B @ u[k] + c
    nu += noise * rng.standard_normal(nu.shape)
    return Run(nu, u, np.ones(T, dtype=bool))


def test_identity_observables_recover_a_known_linear_system_exactly():
    rng = np.random.default_rng(0)
    system = random_linear_system(rng)
    runs = [simulate(system, rng, 300) for _ in range(3)]
    identity = Observables.fit(np.vstack([r.nu for r in runs]), n_rbf=0, hydro=())
    assert identity.size == 4
    fit = fit_edmd(runs, identity, ridge=0.0)
    for estimate, truth in zip((fit.A_v, fit.B_v, fit.c_v), system, strict=True):
        np.testing.assert_allclose(estimate, truth, rtol=0, atol=1e-9)
    assert fit.n_pairs == 3 * 299
    assert fit.rho == pytest.approx(0.95, abs=1e-9)
    assert not fit.clip_applied


def test_ridge_solution_satisfies_the_optimality_condition():
    rng = np.random.default_rng(1)
    runs = [simulate(random_linear_system(rng), rng, 400, noise=0.05) for _ in range(2)]
    obs = Observables.fit(np.vstack([r.nu for r in runs]), n_rbf=5, hydro=("|u|u", "uv"))
    lam = 1e-2
    fit = fit_edmd(runs, obs, ridge=lam)
    psi0, u0, psi1 = snapshot_pairs(runs, obs)
    V = np.hstack([psi0, u0, np.ones((len(psi0), 1))])
    M = np.hstack([fit.A_v, fit.B_v, fit.c_v[:, None]])
    P = len(V)
    M_reg = M.copy()
    M_reg[:, -1] = 0.0  # the affine column is not regularised
    # ∂/∂M of ‖Z1 − V Mᵀ‖² + λP‖M_reg‖²
    gradient = -2.0 * (psi1 - V @ M.T).T @ V + 2.0 * lam * P * M_reg
    scale = np.linalg.norm(2.0 * psi1.T @ V)
    assert np.linalg.norm(gradient) / scale < 1e-9
    # and the ridge actually acted: the unregularised fit is different
    plain = fit_edmd(runs, obs, ridge=0.0)
    assert np.max(np.abs(plain.A_v - fit.A_v)) > 1e-4


def test_pairs_never_straddle_runs_gaps_or_invalid_samples():
    rng = np.random.default_rng(2)
    system = random_linear_system(rng)
    first = simulate(system, rng, 200)
    second = simulate(system, rng, 200, nu0=np.array([20.0, -20.0, 20.0, -20.0]))  # far away
    # a gap: garbage in invalid samples, and a NaN sample marked valid
    gappy = simulate(system, rng, 200)
    gappy.nu[50:53] = 1e3
    gappy.valid[50:53] = False
    gappy.nu[120] = np.nan
    runs = [first, second, gappy]
    fit = fit_edmd(runs, IDENTITY, ridge=0.0)
    for estimate, truth in zip((fit.A_v, fit.B_v, fit.c_v), system, strict=True):
        np.testing.assert_allclose(estimate, truth, rtol=0, atol=1e-9)
    assert fit.n_pairs == 199 + 199 + (199 - 4 - 2)

    # the same data glued into one run without the gap flags gives a biased model
    glued_nu = np.vstack([first.nu, second.nu, np.nan_to_num(gappy.nu)])
    glued = Run(glued_nu, np.vstack([r.u for r in runs]), np.ones(600, dtype=bool))
    biased = fit_edmd([glued], IDENTITY, ridge=0.0)
    assert np.max(np.abs(biased.A_v - system[0])) > 1e-2


def test_pair_starts_need_both_samples_usable():
    valid = np.array([1, 1, 0, 1, 1, 1, 0, 0, 1], dtype=bool)
    run = Run(np.zeros((9, 4)), np.zeros((9, 4)), valid)
    assert run.pair_starts().tolist() == [0, 3, 4]


def test_spectrum_clip_applies_only_when_rho_reaches_one_and_is_reported():
    rng = np.random.default_rng(3)
    unstable = random_linear_system(rng, rho=1.02)
    runs = [simulate(unstable, rng, 120) for _ in range(3)]
    clipped = fit_edmd(runs, IDENTITY, ridge=0.0, clip_radius=0.99)
    assert clipped.clip_applied
    assert clipped.rho_unclipped == pytest.approx(1.02, abs=1e-8)
    assert clipped.rho == pytest.approx(0.99, abs=1e-9)
    assert np.isrealobj(clipped.A_v)
    untouched = fit_edmd(runs, IDENTITY, ridge=0.0)
    assert not untouched.clip_applied and untouched.rho == pytest.approx(1.02, abs=1e-8)
    stable = fit_edmd([simulate(random_linear_system(rng), rng, 200)], IDENTITY, 0.0, 0.99)
    assert not stable.clip_applied


def test_clip_keeps_eigenvalues_inside_the_radius_and_their_phase():
    A = np.array([[1.05, 0.3], [-0.3, 1.05]])  # a complex pair of modulus ≈ 1.092
    lam = np.linalg.eigvals(clip_spectrum(A, 0.9))
    np.testing.assert_allclose(np.abs(lam), 0.9, rtol=1e-12)
    np.testing.assert_allclose(np.sort(np.angle(lam)), np.sort(np.angle(np.linalg.eigvals(A))))


def test_slow_modes_report_how_much_the_velocities_see_them():
    # a 6-state lift: one slow mode living mostly in the non-velocity coordinates
    W = np.eye(6)
    W[:, 5] = [0.03, 0, 0, 0, 0.6, 0.8]
    A_v = W @ np.diag([0.5, 0.4, 0.3, 0.2, 0.1, 0.995]) @ np.linalg.inv(W)
    modes = slow_modes(A_v)
    assert len(modes) == 1
    assert modes[0].eigenvalue == pytest.approx(0.995)
    assert modes[0].visibility == pytest.approx(0.03 / np.linalg.norm(W[:, 5]), rel=1e-9)


def test_diagnostics_report_condition_number_and_pair_count():
    rng = np.random.default_rng(4)
    run = simulate(random_linear_system(rng), rng, 100)
    fit = fit_edmd([run], IDENTITY, ridge=1e-6)
    V = np.hstack([run.nu[:-1], run.u[:-1], np.ones((99, 1))])
    assert fit.cond_v == pytest.approx(np.linalg.cond(V), rel=1e-9)
    d = fit.diagnostics()
    assert d["n_pairs"] == 99 and d["ridge"] == 1e-6


def test_bad_input_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="shape"):
        Run(np.zeros((10, 4)), np.zeros((9, 4)), np.ones(10, dtype=bool))
    short = Run(np.zeros((5, 4)), np.zeros((5, 4)), np.ones(5, dtype=bool))
    with pytest.raises(ValueError, match="cannot determine"):
        fit_edmd([short], IDENTITY, ridge=0.0)
    with pytest.raises(ValueError, match="ridge"):
        fit_edmd([short], IDENTITY, ridge=-1.0)
