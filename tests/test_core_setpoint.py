"""The set-point source: hold, goto, missions with trajectories, acceptance and hold time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kpiod.config import MissionPlan, SafetyConfig, Waypoint
from kpiod.setpoint import SetpointSource

VALID = np.ones(8, dtype=bool)


def source(**plan) -> SetpointSource:
    return SetpointSource(SafetyConfig(), 25.0, MissionPlan(**plan))


def pose(x=0.0, y=0.0, z=0.0, psi=0.0) -> np.ndarray:
    return np.array([x, y, z, psi, 0.0, 0.0, 0.0, 0.0])


def test_hold_keeps_the_pose():
    s = source()
    s.hold(pose(1.0, 2.0, 3.0, 0.5))
    for k in range(10):
        ref = s.step(k, pose(), VALID, [])
    assert ref.tolist() == [1.0, 2.0, 3.0, 0.5]


def test_goto_steps_when_no_speed_is_set():
    s = source()
    s.hold(pose(0.0, 0.0, 1.0))
    assert s.goto(2.0, -1.0, 3.0, 1.0) is None
    assert s.step(0, pose(), VALID, []).tolist() == [2.0, -1.0, 3.0, 1.0]


def test_goto_moves_at_the_plan_speed_and_turn_rate():
    s = source(speed_mps=0.5, yaw_rate_rps=0.25)
    s.hold(pose(0.0, 0.0, 1.0, 0.0))
    s.goto(3.0, 4.0, 1.0, -1.0)
    for k in range(25):
        ref = s.step(k, pose(), VALID, [])
    assert math.hypot(ref[0], ref[1]) == pytest.approx(0.5)  # 1 s at 0.5 m/s along the leg
    assert ref[0] / ref[1] == pytest.approx(0.75)
    assert ref[3] == pytest.approx(-0.25)
    for k in range(25, 25 * 12):
        ref = s.step(k, pose(), VALID, [])
    assert ref.tolist() == [3.0, 4.0, 1.0, -1.0]


def test_the_reference_turns_the_short_way_across_pi():
    s = source(yaw_rate_rps=0.5)
    s.hold(pose(psi=3.0))
    s.goto(0.0, 0.0, 1.0, -3.0)
    ref = s.step(0, pose(), VALID, [])
    assert ref[3] == pytest.approx(3.0 + 0.02)


def test_a_target_outside_the_limits_is_refused():
    s = source()
    s.hold(pose(z=1.0))
    assert "geofence" in s.goto(0.0, 60.0, 1.0, 0.0)
    assert "depth_max_m" in s.goto(0.0, 0.0, 40.0, 0.0)
    assert "not finite" in s.goto(0.0, 0.0, 1.0, math.nan)
    assert s.kind == "hold"


def test_a_mission_accepts_each_waypoint_and_holds_it():
    plan = MissionPlan(accept_radius_m=0.2, waypoints=(
        Waypoint(1.0, 0.0, 1.0, 0.0, hold_s=0.2), Waypoint(2.0, 0.0, 1.0, 0.0, hold_s=0.0)))
    s = source()
    s.hold(pose(z=1.0))
    assert s.start_mission(plan) is None
    events: list = []
    s.step(0, pose(0.0, 0.0, 1.0), VALID, events)  # far: not accepted
    assert s.index == 0 and events == []
    for k in range(1, 7):  # at the waypoint: accepted at 1, held 5 ticks (0.2 s), then next
        s.step(k, pose(0.95, 0.0, 1.0), VALID, events)
    assert [e["event"] for e in events] == ["waypoint"] and s.index == 1
    assert s.target == (2.0, 0.0, 1.0, 0.0)  # the reference steps there at the next tick
    s.step(7, pose(2.0, 0.0, 1.0), VALID, events)
    s.step(8, pose(2.0, 0.0, 1.0), VALID, events)
    assert [e["event"] for e in events] == ["waypoint", "waypoint", "mission_done"]
    assert s.kind == "goto"


def test_a_waypoint_is_not_accepted_with_the_wrong_heading_or_without_a_pose():
    plan = MissionPlan(waypoints=(Waypoint(1.0, 0.0, 1.0, 1.0),))
    s = source()
    s.start_mission(plan)
    events: list = []
    s.step(0, pose(1.0, 0.0, 1.0, 0.0), VALID, events)
    blind = VALID.copy()
    blind[0] = False
    s.step(1, pose(1.0, 0.0, 1.0, 1.0), blind, events)
    assert events == []


def test_a_repeating_mission_starts_over():
    plan = MissionPlan(repeat=True, waypoints=(Waypoint(1.0, 0.0, 1.0), Waypoint(2.0, 0.0, 1.0)))
    s = source()
    s.start_mission(plan)
    for k, x in enumerate((1.0, 1.0, 2.0, 2.0)):
        s.step(k, pose(x, 0.0, 1.0), VALID, [])
    assert s.index == 0


def test_a_mission_with_a_waypoint_outside_the_limits_is_refused():
    s = source()
    s.hold(pose(z=1.0))
    problem = s.start_mission(MissionPlan(waypoints=(Waypoint(0.0, 0.0, 1.0),
                                                     Waypoint(99.0, 0.0, 1.0))))
    assert problem.startswith("waypoint 1: x = 99.0 m outside the geofence")
    assert s.kind == "hold"
    assert s.start_mission(MissionPlan()) == "the mission has no waypoints"
