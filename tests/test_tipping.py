"""The tipping margin: zero exactly where the static loads say the rover tips, from the attitude
the simulator reports."""

import math

import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim.attitude import body_axes, gravity_in_body, roll_pitch
from slipctl.loads import (
    attitude_tip_margin_rad,
    gravity_direction_from_attitude,
    static_wheel_loads_checked,
    tip_margin_rad,
    tipping_angles_rad,
)
from slipctl.params import RoverParams, WheelParams

ROVER = RoverParams.ishigami_testbed()

rovers = st.builds(
    lambda l, d, h: RoverParams(half_wheelbase_m=l, half_tread_m=d, mass_kg=10.0, cg_height_m=h,
                                wheel=WheelParams.ishigami_testbed()),
    st.floats(0.05, 1.0), st.floats(0.05, 1.0), st.floats(0.0, 1.0))
unit = st.floats(-1.0, 1.0)


def test_test_bed_tipping_angles_by_hand():
    side, ends = tipping_angles_rad(ROVER)
    assert_allclose(side, math.atan(0.15 / 0.12), rtol=1e-15)
    assert_allclose(ends, math.atan(0.22 / 0.12), rtol=1e-15)


def test_level_ground_margin_is_the_smaller_tipping_angle():
    assert_allclose(tip_margin_rad(ROVER, np.array([0.0, 0.0, -9.81])), math.atan(0.15 / 0.12))


@given(rover=rovers, gx=unit, gy=unit, gz=unit)
def test_margin_sign_is_the_static_tipping_flag(rover, gx, gy, gz):
    g = np.array([gx, gy, gz])
    assume(np.linalg.norm(g) > 1e-3)
    margin = tip_margin_rad(rover, g)
    assume(abs(margin) > 1e-9)  # off the boundary, where rounding decides
    _, tipped = static_wheel_loads_checked(rover, 9.81 * g / np.linalg.norm(g))
    assert (margin < 0.0) == tipped


@given(yaw=st.floats(-math.pi, math.pi), dzdx=st.floats(-2.0, 2.0), dzdy=st.floats(-2.0, 2.0))
def test_attitude_gives_the_simulators_gravity(yaw, dzdx, dzdy):
    r = body_axes(yaw, dzdx, dzdy)
    roll, pitch = roll_pitch(r)
    assert_allclose(gravity_direction_from_attitude(roll, pitch), gravity_in_body(r, 1.0),
                    atol=1e-12)


def test_side_slope_margin_by_hand():
    # Crossing a 40° side slope along its contour: roll 40°, pitch 0; margin 51.34° − 40°.
    slope = math.radians(40.0)
    r = body_axes(0.0, 0.0, math.tan(slope))  # heading +x, the ground rises toward +y (left)
    roll, pitch = roll_pitch(r)
    assert_allclose((roll, pitch), (slope, 0.0), atol=1e-12)
    assert_allclose(attitude_tip_margin_rad(ROVER, roll, pitch), math.atan(0.15 / 0.12) - slope,
                    rtol=1e-12)


def test_unknown_attitude_gives_nan():
    assert math.isnan(attitude_tip_margin_rad(ROVER, None, 0.0))
    assert math.isnan(attitude_tip_margin_rad(ROVER, 0.1, math.inf))
    assert math.isnan(tip_margin_rad(ROVER, np.array([0.0, math.nan, -1.0])))
