"""The configuration schema: errors name the key path, the shipped files agree with the schema."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import get_type_hints

import pytest

from kpiod.config import (
    Config,
    ConfigError,
    config_text_and_hash,
    dump_config,
    load_config,
    parse_config,
    parse_mission,
    reference_markdown,
)
from kpiod.control.cascade import CascadeGains, cascade_gains
from kpiod.schema import FILE_MAX_BYTES

ROOT = Path(__file__).resolve().parent.parent
HEAD = "schema_version = 1\n"


def error_of(text: str) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config(text)
    return str(info.value)


def test_the_shipped_example_loads_and_equals_the_defaults():
    assert load_config(ROOT / "etc" / "kpiod.toml") == Config()


def _keys(cls, prefix=""):
    hints = get_type_hints(cls)
    keys = set()
    for f in dataclasses.fields(cls):
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hints[f.name]):
            keys |= _keys(hints[f.name], path + ".")
        else:
            keys.add(path)
    return keys


def test_the_shipped_example_spells_out_every_key():
    import tomllib

    data = tomllib.loads((ROOT / "etc" / "kpiod.toml").read_text())

    def flatten(table, prefix=""):
        out = set()
        for key, value in table.items():
            if isinstance(value, dict):
                out |= flatten(value, f"{prefix}{key}.")
            else:
                out.add(f"{prefix}{key}")
        return out

    assert flatten(data) == _keys(Config)


def test_the_reference_doc_holds_the_generated_tables():
    doc = (ROOT / "docs" / "configuration.md").read_text()
    assert reference_markdown() in doc


def test_a_string_where_a_float_belongs_names_the_key_and_the_type():
    assert error_of(HEAD + "[dvl]\nwatchdog_s = '0.6'\n") == (
        "$.dvl.watchdog_s: expected float, got str '0.6'")


def test_an_unknown_key_is_refused_with_its_section_and_the_closest_key():
    message = error_of(HEAD + "[loop]\nlate = 5\n")
    assert message.startswith("$.loop: unknown key(s) ['late'] (did you mean 'late_max'?); "
                              "known: ['late_window_s', 'late_max']")


def test_an_unknown_section_is_refused():
    assert error_of(HEAD + "[lop]\nlate_max = 5\n").startswith(
        "$: unknown key(s) ['lop'] (did you mean 'loop'?)")


def test_the_removed_loop_rate_is_refused_naming_the_removal_unless_it_is_25_hz():
    assert error_of(HEAD + "[loop]\nrate_hz = 50.0\n").startswith(
        "$.loop.rate_hz: removed: the loop runs at 25 Hz only (Δt = 0.04 s")
    assert "0210-loop-rate-fixed-at-25-hz.md" in error_of(HEAD + "[loop]\nrate_hz = '25'\n")
    for written in ("25.0", "25"):  # what files and recordings before the removal hold
        assert parse_config(HEAD + f"[loop]\nrate_hz = {written}\n") == Config()
    assert "\nrate_hz" not in dump_config(Config())


def test_a_value_out_of_range_names_the_range_and_unit():
    assert error_of(HEAD + "[dvl]\nwatchdog_s = 20\n") == (
        "$.dvl.watchdog_s: 20.0 outside [0.05, 10] s")


def test_an_element_out_of_range_names_its_index():
    assert error_of(HEAD + "[dvl]\nlever_arm_m = [0.0, 5.0, 0.0]\n") == (
        "$.dvl.lever_arm_m[1]: 5.0 outside [-2, 2] m")


def test_an_int_is_accepted_for_a_float():
    assert parse_config(HEAD + "[dvl]\nwatchdog_s = 1\n").dvl.watchdog_s == 1.0


def test_a_bool_is_never_a_number():
    assert error_of(HEAD + "[loop]\nlate_max = true\n") == (
        "$.loop.late_max: expected int, got bool True")
    assert error_of(HEAD + "[dvl]\nuse_dead_reckoning = 1\n") == (
        "$.dvl.use_dead_reckoning: expected bool, got int 1")


def test_a_choice_outside_the_list_names_the_choices():
    assert error_of(HEAD + "[autopilot]\nmode = 'guided'\n") == (
        "$.autopilot.mode: expected one of 'stabilize', 'manual', got str 'guided'")


def test_a_vector_of_the_wrong_length_is_refused():
    assert error_of(HEAD + "[dvl]\nlever_arm_m = [1.0, 2.0]\n") == (
        "$.dvl.lever_arm_m: expected array of 3 float, got 2 values")


def test_a_malformed_endpoint_is_refused():
    assert "$.autopilot.endpoint: expected an endpoint" in error_of(
        HEAD + "[autopilot]\nendpoint = 'localhost'\n")
    ok = parse_config(HEAD + "[autopilot]\nendpoint = 'tcp:127.0.0.1:5777'\n")
    assert ok.autopilot.endpoint == "tcp:127.0.0.1:5777"


def test_schema_version_is_required_and_checked():
    assert error_of("[loop]\nlate_max = 5\n").startswith("$: missing key 'schema_version'")
    assert error_of("schema_version = 2\n").startswith("$.schema_version: int 2 is not supported")


def test_invalid_toml_is_a_config_error():
    assert error_of("schema_version = = 1\n").startswith("$: not valid TOML")


def test_toml_nested_3000_deep_is_a_config_error_not_a_recursion_error():
    assert error_of(HEAD + "a = " + "[" * 3000 + "]" * 3000 + "\n") == (
        "$: not valid TOML: nested too deeply")


def test_an_integer_over_4300_digits_is_a_config_error():
    assert error_of(HEAD + "[dvl]\nwatchdog_s = " + "9" * 4400 + "\n").startswith(
        "$: not valid TOML: Exceeds the limit (4300 digits)")


@pytest.mark.parametrize(("text", "error"), [
    ("schema_version = 0x" + "1" * 4400, r"\$\.schema_version: int 0x111.*\.\.\. is not supported"),
    ("schema_version = 1\n[dvl]\nport = 0o" + "7" * 5000, r"\$\.dvl\.port: 0x[0-9a-f]+\.\.\. outside"),
    ("schema_version = 1\n[mission]\nrepeat = 0b" + "1" * 15000,
     r"\$\.mission\.repeat: expected bool, got int 0x"),
])
def test_a_non_decimal_integer_beyond_the_digit_limit_is_a_config_error(text, error):
    """tools/fuzz.py: TOML's 0x, 0o and 0b integers have no digit limit; their error message
    (repr, decimal) raised ValueError."""
    with pytest.raises(ConfigError, match=error):
        parse_config(text)


def test_an_integer_too_large_for_a_float_is_a_config_error():
    assert error_of(HEAD + "[dvl]\nwatchdog_s = " + "9" * 400 + "\n").startswith(
        "$.dvl.watchdog_s: expected a finite float, got inf")


def test_a_mission_of_more_than_256_waypoints_is_refused():
    with pytest.raises(ConfigError, match=r"mission\.waypoints: 257 entries, at most 256"):
        parse_mission("waypoints = [" + ",".join(["{z_m = 1.0}"] * 257) + "]\n")
    assert len(parse_mission("waypoints = [" + ",".join(["{z_m = 1.0}"] * 256) + "]\n")
               .waypoints) == 256


def test_config_and_mission_files_over_the_size_limit_are_refused_unread(tmp_path):
    padding = "#" * FILE_MAX_BYTES + "\n"  # valid TOML: one long comment
    (tmp_path / "big.toml").write_text(HEAD + padding)
    with pytest.raises(ConfigError, match=rf"big\.toml: larger than {FILE_MAX_BYTES} bytes"):
        load_config(tmp_path / "big.toml")
    (tmp_path / "mission.toml").write_text("[[waypoints]]\nz_m = 1.0\n" + padding)
    (tmp_path / "kpiod.toml").write_text(HEAD + "[mission]\nfile = 'mission.toml'\n")
    with pytest.raises(ConfigError, match=rf"mission\.toml: larger than {FILE_MAX_BYTES} bytes"):
        load_config(tmp_path / "kpiod.toml")


def test_load_config_names_the_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(HEAD + "[dvl]\nwatchdog_s = 'x'\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: \$\.dvl\.watchdog_s: expected float"):
        load_config(path)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_an_inverted_geofence_is_refused():
    assert error_of(HEAD + "[safety]\ngeofence_x_m = [5.0, -5.0]\n").startswith(
        "$.safety.geofence_x_m: lower bound 5.0 must be below upper -5.0")


def test_a_waypoint_outside_the_geofence_is_refused():
    text = HEAD + "[[mission.waypoints]]\nx_m = 80.0\nz_m = 1.0\n"
    assert error_of(text).startswith("$.mission.waypoints[0]: x = 80.0 m outside the geofence")


def test_n_predictors_must_divide_the_delay():
    fixed = HEAD + "[controller]\nassumed_delay_s = 2.0\n"
    assert error_of(fixed + "n_predictors = 7\n").startswith(
        "$.controller.n_predictors: 7 does not divide τ = 50 ticks")
    assert parse_config(fixed + "n_predictors = 10\n").controller.n_predictors == 10


def test_a_mission_file_is_inlined_relative_to_the_config(tmp_path):
    (tmp_path / "square.toml").write_text(
        "accept_radius_m = 0.5\n[[waypoints]]\nx_m = 1.0\nz_m = 2.0\nhold_s = 3\n")
    (tmp_path / "kpiod.toml").write_text(HEAD + "[mission]\nfile = 'square.toml'\n")
    config = load_config(tmp_path / "kpiod.toml")
    assert config.mission.accept_radius_m == 0.5
    assert config.mission.waypoints[0].x_m == 1.0 and config.mission.waypoints[0].hold_s == 3.0
    # the effective text is self-contained: it parses without the mission file
    assert parse_config(dump_config(config)) == config


def test_a_bad_mission_file_names_the_file_and_key(tmp_path):
    (tmp_path / "m.toml").write_text("[[waypoints]]\nx_m = 'north'\n")
    (tmp_path / "kpiod.toml").write_text(HEAD + "[mission]\nfile = 'm.toml'\n")
    with pytest.raises(ConfigError, match=r"m\.toml: mission\.waypoints\[0\]\.x_m: expected float"):
        load_config(tmp_path / "kpiod.toml")


def test_parse_mission_refuses_unknown_keys():
    with pytest.raises(ConfigError, match=r"mission\.waypoints\[0\]: unknown key\(s\) \['x'\]"):
        parse_mission("[[waypoints]]\nx = 1.0\n")


def test_the_effective_text_round_trips_and_hashes_stably():
    config = parse_config(HEAD + "[controller]\nkind = 'pid'\n[[mission.waypoints]]\nx_m = 1.5\n")
    text, digest = config_text_and_hash(config)
    assert parse_config(text) == config
    assert config_text_and_hash(parse_config(text)) == (text, digest)
    assert len(digest) == 64


@pytest.mark.parametrize("escaped", [r"\U0001F600", r"a\u007fb", r"\u0000\t\\\"é"])
def test_a_string_beyond_the_basic_plane_or_with_del_dumps_to_toml_that_reads_back(escaped):
    """tools/fuzz.py: the dump wrote JSON's surrogate pairs (not TOML) and a raw DEL (TOML wants
    it escaped), so the recording header's configuration did not read back."""
    config = parse_config(HEAD + f'[ctl]\nowner = "{escaped}"\n')
    assert parse_config(dump_config(config)) == config


def test_the_cascade_defaults_are_the_schema_defaults():
    assert cascade_gains(Config()) == CascadeGains()


def test_the_cascade_gains_take_the_safety_limits():
    config = parse_config(HEAD + "[safety]\nspeed_max_mps = [0.3, 0.2, 0.1]\n"
                          "yaw_rate_max_rps = 0.4\nforce_max_n = [50.0, 60.0, 70.0]\n")
    gains = cascade_gains(config)
    assert gains.speed_max == (0.3, 0.2, 0.1, 0.4)
    assert gains.command_max == (50.0, 60.0, 70.0, 34.5)
    assert gains.kp_vel == config.controller.cascade.kp_vel
