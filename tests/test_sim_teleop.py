"""Teleop data generator: columns, bounds, determinism, the gap rule, conversion to Runs."""

import numpy as np
import pytest

from kpiod.sim.teleop import COLUMNS, StickPattern, TeleopConfig, _resample, generate, load, save, to_runs


@pytest.fixture(scope="module")
def small():
    cfg = TeleopConfig(runs=2, samples=500, seed=3)
    return cfg, generate(cfg)


def test_teleop_columns_lengths_and_validity(small):
    cfg, data = small
    assert set(COLUMNS) <= set(data)
    assert all(len(data[c]) == cfg.runs * cfg.samples for c in COLUMNS)
    assert data["valid"].mean() > 0.85
    assert np.all(np.abs(data["u"][~data["valid"]]) == 0.0)
    assert np.all((data["z"] > 1.0) & (data["z"] < 9.0))
    moving = [np.mean(data[f"stick_{a}"] != 0.0) for a in ("surge", "sway", "heave", "yaw")]
    assert min(moving) > 0.3


def test_teleop_force_matches_the_sticks_sign(small):
    _, data = small
    for stick, cmd in (("stick_surge", "cmd_x"), ("stick_sway", "cmd_y"), ("stick_yaw", "cmd_n")):
        big = np.abs(data[stick]) > 0.3
        assert np.all(np.sign(data[cmd][big]) == np.sign(data[stick][big]))
    up = data["stick_heave"] > 0.3
    assert np.all(data["cmd_z"][up] < 0.0)  # heave +1 is up: Z negative


def test_teleop_is_deterministic_for_a_seed(small, tmp_path):
    cfg, data = small
    again = generate(cfg)
    assert all(np.array_equal(data[c], again[c]) for c in COLUMNS)
    save(tmp_path / "t.npz", data, cfg)
    loaded = load(tmp_path / "t.npz")
    assert all(np.array_equal(data[c], loaded[c]) for c in COLUMNS)
    runs = to_runs(loaded)
    assert len(runs) == cfg.runs and runs[0].nu.shape == (cfg.samples, 4)
    assert runs[1].pose.shape == (cfg.samples, 4)


def test_resampling_is_invalid_across_long_gaps_and_invalid_reports():
    t_samples = np.array([0.0, 0.2, 0.4, 0.9, 1.0, 1.2])
    values = np.arange(6.0)[:, None]
    valid = np.array([True, True, True, True, False, True])
    ticks = np.array([0.1, 0.3, 0.6, 0.95, 1.1, 1.3])
    out, ok = _resample(ticks, t_samples, values, valid, 0.3)
    assert ok.tolist() == [True, True, False, False, False, False]
    assert out[:2, 0] == pytest.approx([0.5, 1.5])


def test_stick_holds_are_log_uniform_between_the_smallest_and_the_envelope():
    cfg = TeleopConfig()
    pattern = StickPattern(cfg, np.random.default_rng(3))
    sticks, out = [], np.zeros(4)
    for _ in range(25 * 3000):  # ~860 holds of 1–6 s; at the start depth: no heave bias
        sticks.append(pattern.next(cfg.start_depth_m, 30.0, out)[0])
    mags = np.abs(np.unique(np.round(sticks, 12)))
    mags = mags[mags > 0.0]
    assert mags.min() >= cfg.min_stick and mags.max() <= cfg.max_stick[0]
    # log-uniform: the geometric midpoint splits the holds in half (uniform would put 18 % below)
    mid = np.sqrt(cfg.min_stick * cfg.max_stick[0])
    assert 0.4 < np.mean(mags < mid) < 0.6


def test_a_non_positive_smallest_stick_is_refused():
    with pytest.raises(ValueError, match="min_stick"):
        TeleopConfig(min_stick=0.0)
