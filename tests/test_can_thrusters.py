"""ThrusterAllocator: signs of every unit command, K = M = 0 without the hold, agreement with the
weighted pseudo-inverse, the applied force (exact when achievable, scaled along the request and
flagged when not), the T200 inverse, the roll/pitch hold, bad input, no numpy allocation."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from kpiod.control.thrusters import ThrusterAllocator, weighted_pinv
from kpiod.vehicle import ALLOCATION, T200

DEADBAND_OUTPUT = 28.0 / 400.0  # the 16 V deadband edge as a motor output


def allocate(allocator, u, attitude=None):
    outputs, applied, saturated = np.zeros(8), np.zeros(4), np.zeros(4, dtype=bool)
    allocator.apply(np.asarray(u, dtype=float), attitude, outputs, applied, saturated)
    return outputs, applied, saturated


def tau_of(outputs):
    """[X, Y, Z, K, M, N] the outputs give, from vehicle.py alone (T200 at 16 V, ALLOCATION)."""
    return ALLOCATION @ T200(16.0).thrust(1500.0 + 400.0 * outputs)


# (u, index of the axis in τ = [X, Y, Z, K, M, N], expected sign of T1–T8 outputs)
UNIT_COMMANDS = [
    ((10.0, 0, 0, 0), 0, (-1, -1, +1, +1, +1, +1, -1, -1)),  # forward; verticals cancel M > 0
    ((0, 10.0, 0, 0), 1, (+1, -1, +1, -1, +1, -1, +1, -1)),  # starboard; verticals cancel K < 0
    ((0, 0, -10.0, 0), 2, (0, 0, 0, 0, -1, -1, -1, -1)),  # heave up: Z < 0
    ((0, 0, 0, 3.0), 5, (+1, -1, -1, +1, 0, 0, 0, 0)),  # yaw to starboard
]


@pytest.mark.parametrize(("u", "axis", "signs"), UNIT_COMMANDS)
def test_each_unit_command_gives_force_on_its_axis_only(u, axis, signs):
    outputs, applied, saturated = allocate(ThrusterAllocator(), u)
    assert np.array_equal(np.sign(outputs), signs)
    tau = tau_of(outputs)
    expected = np.zeros(6)
    expected[axis] = sum(u)
    assert tau == pytest.approx(expected, abs=1e-9)
    assert applied == pytest.approx(np.asarray(u), abs=1e-9)
    assert not saturated.any()


def test_without_the_hold_roll_and_pitch_moments_are_zero():
    allocator = ThrusterAllocator()
    rng = np.random.default_rng(3)
    for u in rng.uniform(-1.0, 1.0, (50, 4)) * (40.0, 40.0, 50.0, 8.0):
        outputs, applied, saturated = allocate(allocator, u, attitude=(0.3, -0.2, 0.1, 0.1))
        assert tau_of(outputs)[3:5] == pytest.approx([0.0, 0.0], abs=1e-9)
        assert allocator.moment_applied == pytest.approx([0.0, 0.0], abs=1e-9)
        assert applied == pytest.approx(u, abs=1e-9)
        assert not saturated.any()


def test_forces_equal_the_weighted_pseudo_inverse_of_the_allocation_matrix():
    weights = np.array([1.0, 2.0, 0.5, 1.5, 1.0, 3.0, 1.0, 0.7])
    allocator = ThrusterAllocator(weights=weights, roll_pitch_kp=4.0)
    attitude = (0.05, -0.1, 0.0, 0.0)
    u = np.array([12.0, -7.0, 9.0, 2.0])
    allocate(allocator, u, attitude)
    tau = np.array([u[0], u[1], u[2], -4.0 * 0.05, 4.0 * 0.1, u[3]])
    assert allocator.thrust_n == pytest.approx(weighted_pinv(ALLOCATION, weights) @ tau, abs=1e-9)


def test_a_horizontal_request_beyond_the_thrusters_is_scaled_along_its_direction_and_flagged():
    allocator = ThrusterAllocator()
    u = np.array([300.0, 100.0, 20.0, 0.0])
    outputs, applied, saturated = allocate(allocator, u)
    assert applied[0] / applied[1] == pytest.approx(3.0)  # direction of [X, Y, N] kept
    assert applied[0] < 300.0 and applied[2:] == pytest.approx([20.0, 0.0], abs=1e-9)
    assert saturated.tolist() == [True, True, False, False]  # yaw had no demand
    assert np.max(np.abs(outputs[:4])) == pytest.approx(1.0)
    assert tau_of(outputs)[3:5] == pytest.approx([0.0, 0.0], abs=1e-9)  # verticals still cancel


def test_full_up_heave_uses_the_weak_branch_of_all_four_verticals():
    allocator = ThrusterAllocator()
    outputs, applied, saturated = allocate(allocator, (0.0, 0.0, -400.0, 0.0))
    assert outputs[4:] == pytest.approx([-1.0] * 4)
    assert applied[2] == pytest.approx(-4.0 * allocator.t200.max_reverse_n)
    assert saturated.tolist() == [False, False, True, False]


def test_an_achievable_request_at_the_limit_is_not_flagged():
    allocator = ThrusterAllocator()
    z = 4.0 * allocator.thrust_max_n  # every vertical at +1, exactly achievable
    outputs, applied, saturated = allocate(allocator, (0.0, 0.0, z, 0.0))
    assert applied[2] == pytest.approx(z) and not saturated.any()


def test_the_inverse_t200_curve_jumps_the_deadband_and_round_trips_on_both_branches():
    allocator = ThrusterAllocator()
    assert allocator.output_for_thrust(0.0) == 0.0
    assert allocator.output_for_thrust(1e-6) >= DEADBAND_OUTPUT
    assert allocator.output_for_thrust(-1e-6) <= -DEADBAND_OUTPUT
    assert allocator.thrust_for_output(1.0) == pytest.approx(51.44)
    assert allocator.thrust_for_output(-1.0) == pytest.approx(-39.91)
    for force in np.linspace(-39.9, 51.4, 203):
        output = allocator.output_for_thrust(float(force))
        assert allocator.thrust_for_output(output) == pytest.approx(force, abs=1e-9)


def test_the_roll_pitch_hold_pushes_against_the_tilt_and_the_roll_rate():
    allocator = ThrusterAllocator(roll_pitch_kp=5.0, roll_pitch_kd=2.0)
    u = (10.0, 0.0, 5.0, 0.0)
    _, applied, _ = allocate(allocator, u, attitude=(0.1, -0.05, 0.2, 0.0))
    assert allocator.moment_applied == pytest.approx([-5.0 * 0.1 - 2.0 * 0.2, 5.0 * 0.05])
    assert applied == pytest.approx(u, abs=1e-9)
    allocate(allocator, u, attitude=None)  # attitude not measured: no hold
    assert allocator.moment_applied == pytest.approx([0.0, 0.0], abs=1e-9)


def test_a_non_finite_request_is_a_clear_error():
    with pytest.raises(ValueError, match="non-finite thrust request"):
        allocate(ThrusterAllocator(), (float("nan"), 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="non-finite"):
        allocate(ThrusterAllocator(roll_pitch_kp=1.0), (0.0, 0.0, 0.0, 0.0),
                 attitude=(float("inf"), 0.0, 0.0, 0.0))


@pytest.mark.parametrize("weights", [(1.0,) * 7, (1.0,) * 7 + (0.0,), (1.0,) * 7 + (np.nan,)])
def test_bad_weights_are_refused(weights):
    with pytest.raises(ValueError, match="8 positive numbers"):
        ThrusterAllocator(weights=weights)


def test_apply_allocates_no_numpy_memory_after_warm_up():
    allocator = ThrusterAllocator(roll_pitch_kp=3.0, roll_pitch_kd=1.0)
    outputs, applied, saturated = np.zeros(8), np.zeros(4), np.zeros(4, dtype=bool)
    requests = np.random.default_rng(5).uniform(-200.0, 200.0, (300, 4))
    attitude = np.array([0.05, -0.02, 0.01, 0.0])
    for u in requests[:20]:
        allocator.apply(u, attitude, outputs, applied, saturated)
    numpy_only = [tracemalloc.DomainFilter(True, np.lib.tracemalloc_domain)]
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot().filter_traces(numpy_only)
        for u in requests[20:]:
            allocator.apply(u, attitude, outputs, applied, saturated)
        after = tracemalloc.take_snapshot().filter_traces(numpy_only)
    finally:
        tracemalloc.stop()
    grown = [s for s in after.compare_to(before, "lineno") if s.count_diff > 0]
    assert grown == []


def test_apply_calls_no_numpy_function():
    """numpy's small-buffer cache hides 8-float temporaries from tracemalloc, so this checks
    the structure instead: on plain lists `apply` runs without calling into numpy at all."""
    import sys

    allocator = ThrusterAllocator(roll_pitch_kp=3.0, roll_pitch_kd=1.0)
    outputs, applied, saturated = [0.0] * 8, [0.0] * 4, [False] * 4
    numpy_calls = []

    def profile(frame, event, arg):
        if event == "c_call" and (getattr(arg, "__module__", None) or "").startswith("numpy"):
            numpy_calls.append(arg)
        elif event == "call" and "/numpy/" in frame.f_code.co_filename:
            numpy_calls.append(frame.f_code.co_name)

    sys.setprofile(profile)
    try:
        allocator.apply([300.0, -20.0, 50.0, 4.0], (0.05, -0.02, 0.01, 0.0), outputs, applied,
                        saturated)
    finally:
        sys.setprofile(None)
    assert numpy_calls == []
    assert all(type(v) is float for v in outputs + applied)
    assert saturated == [True, True, False, True]
