"""Scenario files: the closed-loop tests `kpiod sim` runs (TOML, read with tomllib).

    name = "paper-table2"          # required, non-empty
    seed = 1                       # required, integer ≥ 0 (task i runs with seed + i)
    [plant]                        # all optional: the simulated vehicle
    delay_s = 2.0                  # true input delay, s, ≥ 0, whole 1/25 s ticks
    delay_step_at_s = 60.0         # (ours) commands sent from this time of the run on …
    delay_step_to_s = 3.0          # (ours) … get this delay (both or neither; whole ticks)
    delay_jitter_s = 0.2           # (ours) each command's delay ± uniform(this), s, in [0, 1]
    command_loss = 0.02            # (ours) probability a command is lost (previous one stays)
    current_mps = [0.0, 0.0, 0.0]  # constant water current, world NED, m/s, each |·| ≤ 2
    mass_scale = 1.0               # payload: scales mass and inertia, in [0.5, 2]
    battery_v = 16.0               # thruster supply, V, in [10, 20]
    seafloor_depth_m = 10.0        # (ours) depth of the flat floor, m, in (0, 300]
    [controller]                   # all optional: --controller overrides kind
    kind = "kpio"                  # kpio | kpo | pid | kpio-exact | oracle
    assumed_delay_s = 2.0          # the delay the predictor assumes (default: plant.delay_s),
                                   # or "auto" (ours: the predictor follows the online estimate
                                   # over delay_search_s, docs/delay.md)
    n_predictors = 10              # links in the chain, τ/n whole (default: the fastest design)
    estimate_delay = true          # (ours) run the online delay estimator alongside (monitor)
    delay_search_s = [0.2, 5.0]    # (ours) the range it (and "auto") searches, s (as shown)
    delay_initial_s = 2.0          # (ours) "auto": the delay run until the first estimate, s
    [[task]]                       # one or more
    name = "T1"                    # required, unique
    start = [0.0, 0.0, 3.0, 0.0]   # x, y, z (down), yaw — m, m, m, rad (world NED)
    goal = [1.0, 0.0, 3.0, 0.0]    # a set-point (absolute, same frame) …
    waypoints = [[…], …]           # … or a trajectory: one or more [x, y, z, yaw]
    accept_radius_m = 0.2          # waypoints only: distance that accepts a waypoint, > 0
    hold_s = 5.0                   # waypoints only: time held at each accepted waypoint, ≥ 0
    duration_s = 200.0             # length of the test from the step (or the mission start), > 0
    settle_s = 1.0                 # (ours) time held at `start` after engaging, before the step

Keys marked (ours) go beyond the format in the brief; everything else is as written there.
Positions must lie in the water column (0 ≤ z < seafloor); yaw in [−2π, 2π]. The file is read
by the configuration's strict walker (kpiod/schema.py): any unknown key (named with the closest
known one), wrong type or impossible value raises `ScenarioError` naming the file and the key
path (`$.task[2].goal`), so a typo never falls back to a default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, get_args

from kpiod import DT_S
from kpiod.schema import REQUIRED, SchemaError, build, key, parse_toml, read_text

ControllerKind = Literal["kpio", "kpo", "pid", "kpio-exact", "oracle"]
CONTROLLER_KINDS = get_args(ControllerKind)
DEFAULT_SETTLE_S = 1.0
DEFAULT_ACCEPT_RADIUS_M = 0.2
FLOOR_MAX_M = 300.0
Pose = tuple[float, float, float, float]
POSE_RANGES = ((-1000.0, 1000.0), (-1000.0, 1000.0), (0.0, FLOOR_MAX_M),
               (-2 * math.pi, 2 * math.pi))
"""x, y (m), z (m, down; below the floor is checked against plant.seafloor_depth_m), yaw (rad)."""


class ScenarioError(SchemaError):
    """A scenario file that cannot be run; the message names the file and the key path."""


@dataclass(frozen=True)
class PlantSpec:
    """The simulated vehicle of a scenario (SI units, world NED)."""

    delay_s: float = key(2.0, "True input delay (whole ticks).", "s", 0.0, 10.0)
    current_mps: tuple[float, float, float] = key((0.0, 0.0, 0.0), "Constant water current, "
                                                  "world NED.", "m/s", -2.0, 2.0)
    mass_scale: float = key(1.0, "Payload: scales mass and inertia.", "", 0.5, 2.0)
    battery_v: float = key(16.0, "Thruster supply.", "V", 10.0, 20.0)
    seafloor_depth_m: float = key(10.0, "Depth of the flat floor.", "m", 0.0, FLOOR_MAX_M,
                                  lo_open=True)
    delay_step_at_s: float | None = key(None, "Commands sent from this time of the run on …",
                                        "s", 0.0, 86400.0)
    delay_step_to_s: float | None = key(None, "… get this delay (both or neither; whole "
                                        "ticks).", "s", 0.0, 10.0)
    delay_jitter_s: float = key(0.0, "Each command's delay ± uniform(this).", "s", 0.0, 1.0)
    command_loss: float = key(0.0, "Probability a command is lost (the previous one stays).",
                              "", 0.0, 0.5)


@dataclass(frozen=True)
class ControllerSpec:
    """Which controller runs, and the delay its predictor assumes (None: the plant's)."""

    kind: ControllerKind = key("kpio", "The controller (--controller overrides it).")
    assumed_delay_s: float | Literal["auto"] | None = key(
        None, "The delay the predictor assumes (default: plant.delay_s), or \"auto\": the "
        "predictor (kpio, kpo, kpio-exact) follows the online estimate over delay_search_s "
        "(`Scenario.delay_auto`).", "s", 0.0, 10.0)
    n_predictors: int | None = key(None, "Links in the chain, τ/n whole (default: the fastest "
                                   "design).", "", 1, None)
    estimate_delay: bool = key(False, "Run the online delay estimator alongside (monitor).")
    delay_search_s: tuple[float, float] = key((0.2, 5.0), "The range the estimator (and "
                                              "\"auto\") searches.", "s", 0.0, 10.0)
    delay_initial_s: float = key(2.0, "\"auto\": the delay run until the first estimate.", "s",
                                 0.0, 10.0)


@dataclass(frozen=True)
class Task:
    """One test: a set-point (`goal`) or a trajectory (`waypoints`), from `start`."""

    name: str = key(REQUIRED, "Unique name.", pattern=r"(?s).", form="a non-empty string")
    start: Pose = key(REQUIRED, "Pose at the start.", ranges=POSE_RANGES)
    duration_s: float = key(REQUIRED, "Length of the test from the step (or the mission "
                            "start).", "s", 0.0, 86400.0, lo_open=True)
    goal: Pose | None = key(None, "A set-point (absolute) …", ranges=POSE_RANGES)
    waypoints: tuple[Pose, ...] | None = key(None, "… or a trajectory.", ranges=POSE_RANGES,
                                             min_items=1)
    accept_radius_m: float = key(DEFAULT_ACCEPT_RADIUS_M, "Distance that accepts a waypoint.",
                                 "m", 0.0, 100.0, lo_open=True)
    hold_s: float = key(0.0, "Time held at each accepted waypoint.", "s", 0.0, 86400.0)
    settle_s: float = key(DEFAULT_SETTLE_S, "Time held at `start` after engaging, before the "
                          "step.", "s", 0.0, 600.0)

    @property
    def is_trajectory(self) -> bool:
        return self.waypoints is not None


@dataclass(frozen=True)
class _ScenarioFile:
    """The file's top level (`[[task]]` tables become `Scenario.tasks`)."""

    name: str = key(REQUIRED, "The scenario's name.", pattern=r"(?s).",
                    form="a non-empty string")
    seed: int = key(REQUIRED, "Task i runs with seed + i.", "", 0, None)
    task: tuple[Task, ...] = key(REQUIRED, "One or more tests.", min_items=1)
    plant: PlantSpec = key(PlantSpec(), "The simulated vehicle.")
    controller: ControllerSpec = key(ControllerSpec(), "The controller.")


@dataclass(frozen=True)
class Scenario:
    name: str
    seed: int
    plant: PlantSpec
    controller: ControllerSpec
    tasks: tuple[Task, ...]
    source: str = "<string>"

    @property
    def delay_auto(self) -> bool:
        """The controller's delay follows the online estimate (`control/auto_delay.py`)."""
        return self.controller.assumed_delay_s == "auto"

    @property
    def assumed_delay_s(self) -> float:
        """The delay the predictor assumes; with "auto", the one it starts at."""
        a = self.controller.assumed_delay_s
        if a == "auto":
            return self.controller.delay_initial_s
        return self.plant.delay_s if a is None else a

    def with_auto_delay(self) -> Scenario:
        """The same scenario with the controller's delay following the estimate (what
        --auto-delay does)."""
        return replace(self, controller=replace(self.controller, assumed_delay_s="auto"))

    def with_delay_estimation(self) -> Scenario:
        """The same scenario with the delay estimator running (what --estimate-delay does)."""
        return replace(self, controller=replace(self.controller, estimate_delay=True))

    def with_controller(self, kind: str) -> Scenario:
        """The same scenario run by another controller (what --controller does)."""
        if kind not in CONTROLLER_KINDS:
            raise ScenarioError(f"{self.source}: $.controller.kind: {kind!r} is not one of "
                                f"{', '.join(CONTROLLER_KINDS)}")
        return replace(self, controller=replace(self.controller, kind=kind))


# --- rules between keys (each key's type and range is the walker's, kpiod/schema.py) -------------


def _whole_ticks(path: str, seconds: float) -> None:
    ticks = seconds / DT_S
    if abs(ticks - round(ticks)) > 1e-6:
        raise SchemaError(f"{path}: {seconds} s is not a whole number of {DT_S} s ticks")


def _check_plant(plant: PlantSpec) -> None:
    _whole_ticks("$.plant.delay_s", plant.delay_s)
    if (plant.delay_step_at_s is None) != (plant.delay_step_to_s is None):
        missing = "delay_step_to_s" if plant.delay_step_to_s is None else "delay_step_at_s"
        raise SchemaError(f"$.plant.{missing}: a delay step needs both delay_step_at_s and "
                          "delay_step_to_s")
    for name in ("delay_step_at_s", "delay_step_to_s"):
        if getattr(plant, name) is not None:
            _whole_ticks(f"$.plant.{name}", getattr(plant, name))


def _check_controller(spec: ControllerSpec, plant: PlantSpec) -> None:
    lo, hi = spec.delay_search_s
    if lo >= hi:
        raise SchemaError(f"$.controller.delay_search_s: {[lo, hi]} is not an increasing range")
    if spec.assumed_delay_s == "auto":
        for i, bound in enumerate(spec.delay_search_s):
            _whole_ticks(f"$.controller.delay_search_s[{i}]", bound)
        _whole_ticks("$.controller.delay_initial_s", spec.delay_initial_s)
        if not lo <= spec.delay_initial_s <= hi:
            raise SchemaError(f"$.controller.delay_initial_s: {spec.delay_initial_s} s outside "
                              f"delay_search_s {[lo, hi]}")
        if spec.n_predictors is not None:
            raise SchemaError('$.controller.n_predictors: has no meaning with assumed_delay_s = '
                              '"auto"')
        return
    tau_s = plant.delay_s if spec.assumed_delay_s is None else spec.assumed_delay_s
    _whole_ticks("$.controller.assumed_delay_s", tau_s)
    tau = round(tau_s / DT_S)
    if spec.n_predictors is not None and tau % spec.n_predictors:
        raise SchemaError(f"$.controller.n_predictors: {spec.n_predictors} does not divide τ = "
                          f"{tau} ticks (τ/n must be whole)")


def _check_task(task: Task, raw: dict, path: str, floor_m: float) -> None:
    if (task.goal is None) == (task.waypoints is None):
        raise SchemaError(f"{path}: give exactly one of `goal` (a set-point) or `waypoints` "
                          "(a trajectory)")
    if task.goal is not None:
        for name in ("accept_radius_m", "hold_s"):
            if name in raw:
                raise SchemaError(f"{path}.{name}: only meaningful with `waypoints`")
    poses = [("start", task.start), ("goal", task.goal)]
    poses += [(f"waypoints[{i}]", wp) for i, wp in enumerate(task.waypoints or ())]
    for name, pose in poses:
        if pose is not None and pose[2] >= floor_m:
            raise SchemaError(f"{path}.{name}: depth {pose[2]} m is at or below the floor "
                              f"({floor_m} m)")


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """A scenario from TOML text; `source` names it in errors."""
    try:
        data = parse_toml(text, "$")
        file = build(_ScenarioFile, data, "$")
        _check_plant(file.plant)
        _check_controller(file.controller, file.plant)
        for i, task in enumerate(file.task):
            _check_task(task, data["task"][i], f"$.task[{i}]", file.plant.seafloor_depth_m)
        names = [t.name for t in file.task]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise SchemaError(f"$.task[{i}].name: duplicate task name {n!r}")
    except SchemaError as err:
        raise ScenarioError(f"{source}: {err}") from None
    return Scenario(file.name, file.seed, file.plant, file.controller, file.task, source)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario file; ScenarioError (naming the file) if it cannot be read or is wrong."""
    path = Path(path)
    try:
        text = read_text(path)
    except (OSError, UnicodeDecodeError, SchemaError) as exc:
        raise ScenarioError(f"{path}: cannot read the scenario file: {exc}") from exc
    return parse_scenario(text, str(path))
