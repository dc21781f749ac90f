"""`controller.assumed_delay_s = "auto"`: read as a word or a number, with its search range and
the rules between keys; and the same in a scenario file."""

from __future__ import annotations

import pytest

from kpiod.config import ConfigError, dump_config, parse_config
from kpiod.sim.scenario import ScenarioError, parse_scenario

HEAD = "schema_version = 1\n[controller]\n"
EXACT = HEAD + 'kind = "kpio-exact"\n'


def error_of(text: str) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config((HEAD if "kind =" in text else EXACT) + text)
    return str(info.value)


def test_auto_is_read_with_its_range_and_dumps_back():
    config = parse_config(EXACT + 'assumed_delay_s = "auto"\ndelay_min_s = 0.4\ndelay_max_s = 4\n'
                          "delay_initial_s = 1.0\n")
    c = config.controller
    assert (c.assumed_delay_s, c.delay_min_s, c.delay_max_s, c.delay_initial_s) == (
        "auto", 0.4, 4.0, 1.0)
    assert parse_config(dump_config(config)) == config
    assert parse_config(HEAD + "assumed_delay_s = 3\n").controller.assumed_delay_s == 3.0


@pytest.mark.parametrize("kind", ["kpio", "kpo", "kpio-exact"])
def test_auto_is_read_with_every_predictor(kind):
    c = parse_config(HEAD + f'kind = "{kind}"\nassumed_delay_s = "auto"\n').controller
    assert (c.kind, c.assumed_delay_s) == (kind, "auto")


def test_pid_takes_the_default_auto_and_ignores_it():
    c = parse_config(HEAD + 'kind = "pid"\n').controller
    assert (c.kind, c.assumed_delay_s) == ("pid", "auto")


@pytest.mark.parametrize("text, message", [
    ('assumed_delay_s = "fast"', "$.controller.assumed_delay_s: expected float or one of 'auto', "
                                 "got str 'fast'"),
    ("assumed_delay_s = true", "$.controller.assumed_delay_s: expected float or one of 'auto'"),
    ("assumed_delay_s = 11", "$.controller.assumed_delay_s: 11.0 outside [0, 10] s"),
    ('assumed_delay_s = "auto"\ndelay_min_s = 0\ndelay_initial_s = 0.02',
     "$.controller.delay_initial_s: 0.02 s is less than one tick"),
    ('assumed_delay_s = "auto"\nn_predictors = 5', "$.controller.n_predictors: has no meaning"),
    ('assumed_delay_s = "auto"\ndelay_min_s = 2.0\ndelay_max_s = 2.16',
     "$.controller.delay_max_s: the search range [2.0, 2.16] s holds fewer than 6 ticks"),
    ('assumed_delay_s = "auto"\ndelay_min_s = 3.0\ndelay_max_s = 1.0',
     "$.controller.delay_max_s: the search range [3.0, 1.0] s"),
    ('assumed_delay_s = "auto"\ndelay_max_s = 1.6', "$.controller.delay_initial_s: 2.0 s outside "
                                                  "the search range [0.2, 1.6] s"),
])
def test_a_bad_auto_delay_is_refused_naming_the_key(text, message):
    assert message in error_of(text)


SCENARIO = """
name = "s"
seed = 0
[controller]
kind = "kpio-exact"
{controller}
[[task]]
name = "T"
start = [0.0, 0.0, 3.0, 0.0]
goal = [1.0, 0.0, 3.0, 0.0]
duration_s = 5.0
"""


def test_a_scenario_takes_auto_and_starts_at_its_initial_delay():
    s = parse_scenario(SCENARIO.format(controller='assumed_delay_s = "auto"\n'
                                                  "delay_search_s = [0.4, 3.0]"))
    assert s.delay_auto and s.assumed_delay_s == 2.0
    with pytest.raises(ScenarioError, match="delay_initial_s: 3.2 s outside"):
        parse_scenario(SCENARIO.format(controller='assumed_delay_s = "auto"\n'
                                                  "delay_search_s = [0.4, 3.0]\n"
                                                  "delay_initial_s = 3.2"))
    fixed = parse_scenario(SCENARIO.format(controller=""))
    assert not fixed.delay_auto and fixed.with_auto_delay().delay_auto
    with pytest.raises(ScenarioError, match="n_predictors: has no meaning"):
        parse_scenario(SCENARIO.format(controller='assumed_delay_s = "auto"\nn_predictors = 2'))
    with pytest.raises(ScenarioError, match=r"delay_search_s\[1\]: 3.01 s is not a whole"):
        parse_scenario(SCENARIO.format(controller='assumed_delay_s = "auto"\n'
                                                  "delay_search_s = [0.4, 3.01]"))


def test_the_default_core_runs_kpio_following_the_delay_and_pid_ignores_it():
    """Decision 0045: "auto" with kpio by default; pid takes the same default and builds."""
    from kpiod import DT_S
    from kpiod.config import PACKAGED_MODEL
    from kpiod.control.auto_delay import AutoDelayController
    from kpiod.core import Core
    from kpiod.model.modelfile import load_model

    core = Core(parse_config(HEAD + "allow_sim_model = true\n"), load_model(PACKAGED_MODEL, DT_S))
    assert isinstance(core.controller, AutoDelayController) and core.controller.name == "kpio"
    pid = Core(parse_config(HEAD + 'kind = "pid"\n'), None).controller
    assert pid.name == "pid" and not isinstance(pid, AutoDelayController)
