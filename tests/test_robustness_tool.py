"""The robustness matrix's tool (tools/robustness.py, `make robustness`): every cell is a scenario
the simulator accepts, shared runs run once, the hold spectrum keeps the command's power, and one
cell runs end to end into the page's figures."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import load_tool

from kpiod import DT_S
from kpiod.config import PACKAGED_MODEL

tool = load_tool("robustness")


def test_every_cell_is_a_scenario_the_simulator_accepts():
    cells = tool.plan("full", (0, 1, 2, 3), None, tool.COLUMNS)
    for _, _, job in cells:
        scenario = tool._scenario(job)
        assert scenario.controller.kind == job.column.kind
    delays = {tool._scenario(job).assumed_delay_s for g, _, job in cells if g.key == "assumed_delay"
              and job.column.kind != "oracle"}
    assert min(delays) == pytest.approx(1.4) and max(delays) == pytest.approx(2.6) and len(delays) == 13


def test_the_nominal_plant_and_the_oracles_assumed_delays_run_once():
    cells = tool.plan("full", (0,), None, tool.COLUMNS)
    unique = {job.key for _, _, job in cells}
    oracle_assumed = {job.key for g, _, job in cells
                      if g.key == "assumed_delay" and job.column.kind == "oracle"}
    assert len(oracle_assumed) == 1  # the oracle assumes no delay
    nominal = [job for g, v, job in cells if (g.key, v) in (("delay", 2.0), ("mass", 1.0),
                                                            ("battery", 16.0), ("current+x", 0.0))]
    assert len({job.key for job in nominal}) < len(nominal)
    assert len(unique) < len(cells)


def test_the_reduced_matrix_is_a_subset_of_the_full_one():
    full = {job.key for _, _, job in tool.plan("full", (0, 2), None, tool.COLUMNS)}
    reduced = {job.key for _, _, job in tool.plan("reduced", (0, 2), None, tool.COLUMNS)}
    assert reduced < full


def test_the_hold_spectrum_keeps_the_commands_power():
    """Parseval: a 0.48 Hz sinusoid of amplitude 3 N (rms 2.12 N) integrates to its variance."""
    t = np.arange(round(60.0 / DT_S)) * DT_S
    u = np.zeros((len(t), 4))
    u[:, 1] = 3.0 * np.sin(2 * math.pi * 0.48 * t) + 5.0
    f, p = tool.hold_spectrum(u)
    power = float(np.sum(p[:, 1]) * (f[1] - f[0]))
    assert power == pytest.approx(4.5, rel=0.05)
    assert f[int(np.argmax(p[:, 1]))] == pytest.approx(0.48, abs=0.05)


@pytest.mark.slow
def test_one_cell_runs_into_the_page_and_its_figures(tmp_path, monkeypatch):
    monkeypatch.setattr(tool, "DOCS", tmp_path)
    monkeypatch.setattr(tool, "FIGS", tmp_path / "robustness")
    groups = tuple(g for g in tool.GROUPS if g.key in ("delay", "mass"))
    columns = (tool.COLUMNS[0], tool.COLUMNS[3])
    cells = [c for c in tool.plan("reduced", (0,), 20.0, columns, groups)
             if c[1] in (2.0, 1.0, 1.3)]
    tool._init(str(PACKAGED_MODEL))
    done = {}
    for _, _, job in cells:
        if job.key not in done:
            done[job.key] = tool.run_job(job)[1]
    args = SimpleNamespace(size="reduced", jobs=1, duration_s=20.0)
    text = tool.page(args, cells, done, 1.0, 1.0, len(done), columns, (0,), groups)
    assert "## The hold at nominal" in text and "| kpio |" in text
    assert (tmp_path / "robustness" / "hold-spectrum.png").stat().st_size > 0
    assert (tmp_path / "robustness" / "mass.png").stat().st_size > 0


def test_every_png_in_docs_robustness_is_shown_by_the_page():
    import re

    from conftest import REPO

    page = (REPO / "docs" / "robustness.md").read_text(encoding="utf-8")
    shown = set(re.findall(r"\(robustness/([\w.-]+?\.png)\)", page))
    present = {p.name for p in (REPO / "docs" / "robustness").glob("*.png")}
    assert shown == present and "hold-spectrum.png" in shown
