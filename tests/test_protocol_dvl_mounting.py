"""DVL mounting: yaw offset rotation and lever-arm compensation to the centre of gravity."""

from __future__ import annotations

import math

import pytest

from kpiod.protocol.dvl_mounting import DvlMounting


def test_default_mounting_passes_velocity_through():
    assert DvlMounting().body_velocity(0.3, -0.2, 0.1, 0.5, -0.4, 0.7) == (0.3, -0.2, 0.1)


def test_backwards_facing_dvl_flips_surge_and_sway():
    u, v, w = DvlMounting(yaw_offset_rad=math.pi).body_velocity(0.3, -0.2, 0.1, 0.0, 0.0, 0.0)
    assert (u, v, w) == pytest.approx((-0.3, 0.2, 0.1), abs=1e-15)


def test_dvl_turned_to_starboard_reports_its_x_as_body_y():
    u, v, w = DvlMounting(yaw_offset_rad=math.pi / 2).body_velocity(1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert (u, v, w) == pytest.approx((0.0, 1.0, 0.0), abs=1e-15)


def test_yawing_in_place_with_a_forward_lever_arm_is_zero_body_velocity():
    arm = (0.2, 0.0, 0.1)
    r = 0.5  # rad/s yaw rate; the DVL 0.2 m ahead moves sideways at r·0.2
    mounting = DvlMounting(lever_arm_m=arm)
    assert mounting.body_velocity(0.0, r * 0.2, 0.0, 0.0, 0.0, r) == pytest.approx((0.0, 0.0, 0.0))


def test_lever_arm_term_is_the_cross_product():
    p, q, r = 0.1, -0.2, 0.3
    arm = (0.2, -0.1, 0.15)
    omega_cross_r = (q * arm[2] - r * arm[1], r * arm[0] - p * arm[2], p * arm[1] - q * arm[0])
    got = DvlMounting(lever_arm_m=arm).body_velocity(0.0, 0.0, 0.0, p, q, r)
    assert got == pytest.approx(tuple(-c for c in omega_cross_r))


@pytest.mark.parametrize(
    "kwargs",
    [{"yaw_offset_rad": math.nan}, {"lever_arm_m": (0.0, math.inf, 0.0)}, {"lever_arm_m": (0.0, 0.0)}],
)
def test_a_bad_mounting_is_a_clear_error(kwargs):
    with pytest.raises(ValueError, match="DVL mounting"):
        DvlMounting(**kwargs)
