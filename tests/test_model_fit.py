"""fit_model / fit_dmdc end to end on data with quadratic damping; data hash; model file."""

import numpy as np
import pytest

from kpiod.model.edmd import Run
from kpiod.model.fit import data_hash, fit_dmdc, fit_model, synthetic_runs
from kpiod.model.modelfile import load_model, save_model
from kpiod.model.observables import HYDRO_TERMS

DT = 1.0 / 25.0


@pytest.fixture(scope="module")
def runs():
    return synthetic_runs(n_runs=5, n_samples=1000, seed=3, dt_s=DT)


@pytest.fixture(scope="module")
def fitted(runs):
    return fit_model(
        runs[:4], runs[4:], n_rbf=8, hydro=tuple(HYDRO_TERMS), ridge=1e-6, width_scale=1.0,
        seed=0, dt_s=DT, horizon_ticks=50, stride=50,
    )


def test_lifted_model_with_relifting_beats_the_linear_dmdc_baseline(runs, fitted):
    _, report = fitted
    _, baseline = fit_dmdc(runs[:4], runs[4:], ridge=1e-6, dt_s=DT, stride=50)
    ours = report.validation["open_loop"]["relift"]
    theirs = baseline.validation["open_loop"]["linear"]
    # yaw is left out: its time constant (~0.1 s) is near Δt, so no one-step lift is exact there
    for dof in ("u", "v", "w"):
        assert ours[dof] < 0.5 * theirs[dof]
    assert report.validation["horizon"]["relift"]["x"] < baseline.validation["horizon"]["linear"]["x"]


def test_dmdc_uses_the_identity_lift(runs):
    model, report = fit_dmdc(runs[:2], [], ridge=0.0, dt_s=DT)
    assert model.observables.size == 4 and model.N == 8
    assert report.validation == {} and report.edmd.rho < 1.0


def test_metadata_records_provenance_and_validation(runs, fitted):
    model, report = fitted
    usable = sum(int(r.usable.sum()) for r in runs[:4])
    assert model.metadata["data_hash"] == data_hash(runs[:4]) == report.data_hash
    assert model.metadata["n_samples"] == usable
    assert model.metadata["ridge"] == 1e-6
    assert model.metadata["validation"]["open_loop"]["relift"]["u"] > 0.0
    assert model.metadata["fit"]["rho"] < 1.0
    assert model.metadata["params"]["hydro"] == list(HYDRO_TERMS)


def test_fitted_model_survives_the_model_file(fitted, tmp_path):
    model, _ = fitted
    save_model(tmp_path / "m.npz", model)
    loaded = load_model(tmp_path / "m.npz", dt_s=DT).model
    U = np.random.default_rng(0).uniform(-20, 20, (50, 4))
    y0 = np.array([0.0, 0.0, 1.0, 0.2, 0.1, 0.0, 0.0, 0.0])
    assert np.array_equal(loaded.rollout(y0, U, True), model.rollout(y0, U, True))
    assert loaded.metadata == model.metadata


def test_data_hash_identifies_the_training_arrays(runs):
    assert data_hash(runs[:2]) == data_hash([Run(r.nu.copy(), r.u, r.valid, r.pose) for r in runs[:2]])
    changed = runs[1].nu.copy()
    changed[10, 2] += 1e-12
    assert data_hash([runs[0], Run(changed, runs[1].u, runs[1].valid, runs[1].pose)]) != data_hash(
        runs[:2]
    )
    flags = ~runs[0].valid
    assert data_hash([Run(runs[0].nu, runs[0].u, flags, runs[0].pose)]) != data_hash(runs[:1])
    assert data_hash(runs[:2]) != data_hash(runs[1::-1])


def test_no_training_runs_is_a_clear_error():
    with pytest.raises(ValueError, match="no training runs"):
        fit_model([], [], n_rbf=2, hydro=(), ridge=0.0, width_scale=1.0, seed=0, dt_s=DT)
