"""`kpiod fit`'s observer-gain options: checked before any work, carried into the stored designs."""

from __future__ import annotations

import argparse

import pytest

from kpiod import DT_S
from kpiod.commands import fit
from kpiod.config import PACKAGED_MODEL
from kpiod.control.design import DiagonalGains, design_link
from kpiod.model.modelfile import load_model


def parse(*argv: str):
    parser = argparse.ArgumentParser()
    fit.add_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize("option", ["--k-velocity", "--k-pose"])
@pytest.mark.parametrize("value", ["0", "1.5", "-0.2"])
def test_an_observer_gain_outside_0_1_exits_2_before_fitting(option, value, capsys):
    assert fit.run(parse("--generate", "-o", "unused.npz", option, value)) == 2
    assert option in capsys.readouterr().err


def test_the_defaults_are_the_shipped_diagonal_gains():
    args = parse("--generate", "-o", "unused.npz")
    assert (args.k_pose, args.k_velocity) == (DiagonalGains.k_pose, DiagonalGains.k_velocity)


def test_a_chosen_velocity_gain_is_the_one_stored_in_the_design():
    model = load_model(PACKAGED_MODEL, DT_S).model
    gains, meta = design_link(model, "kpio", 5, relift=True, structure="diagonal",
                              diagonal=DiagonalGains(k_velocity=0.5))
    assert meta["weights"]["k_velocity"] == 0.5
    assert gains["K"][4, 4] == 0.5


@pytest.mark.parametrize("values", [("0", "0.003"), ("0.001", "1.0"), ("-0.1", "0.003")])
def test_a_chain_discrepancy_gain_outside_0_1_exits_2_before_fitting(values, capsys):
    assert fit.run(parse("--generate", "-o", "unused.npz", "--chain-discrepancy-gains", *values)) == 2
    assert "--chain-discrepancy-gains" in capsys.readouterr().err


def test_redesign_keeps_the_model_and_the_other_designs_and_gives_kpio_its_chain_gains(tmp_path):
    shipped = load_model(PACKAGED_MODEL, DT_S)
    out = tmp_path / "redesigned.npz"
    assert fit.run(parse("--redesign", str(PACKAGED_MODEL), "-o", str(out),
                         "--chain-discrepancy-gains", "0.002", "0.004")) == 0
    redesigned = load_model(out, DT_S)
    for name in ("A_v", "B_v", "c_v"):
        assert (getattr(redesigned.model, name) == getattr(shipped.model, name)).all()
    assert redesigned.model.metadata == shipped.model.metadata
    for key in ("kpio-exact/h0", "kpo/propagated/h5"):
        assert (redesigned.extra_arrays[key + "/K"] == shipped.extra_arrays[key + "/K"]).all()
    meta = redesigned.extra_meta["designs"]["kpio/propagated/h5"]
    assert meta["shared_discrepancy"] is True
    assert (meta["weights"]["l_pose"], meta["weights"]["l_velocity"]) == (0.002, 0.004)


def test_redesign_of_a_file_that_is_not_a_model_exits_2(tmp_path, capsys):
    bad = tmp_path / "not-a-model.npz"
    bad.write_bytes(b"nothing")
    assert fit.run(parse("--redesign", str(bad), "-o", str(tmp_path / "out.npz"))) == 2
    assert "not-a-model.npz" in capsys.readouterr().err
