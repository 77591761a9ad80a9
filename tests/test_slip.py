"""Tests of the slip-ratio definitions slipctl.slip [D eqs 1–9]."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from slipctl.params import WheelParams
from slipctl.slip import (
    climb_angle,
    convert_slip_ratio,
    cross_angle,
    longitudinal_velocity,
    shearing_radius,
    slip_ratio,
    travel_velocity,
)


@pytest.mark.parametrize(
    ("v", "omega", "r_s", "expected"),
    [
        (0.8, 1.0, 1.0, 0.2),          # driving: (rω − v)/(rω)
        (0.12, 2.0, 0.1, 0.4),         # driving: (0.2 − 0.12)/0.2
        (1.25, 1.0, 1.0, -0.2),        # skidding: (rω − v)/v = −0.25/1.25
        (0.3, 1.0, 0.2, -1.0 / 3.0),   # skidding: (0.2 − 0.3)/0.3
        (0.5, 0.0, 0.2, -1.0),         # locked wheel dragged along: (0 − v)/v
        (0.0, 1.0, 0.2, 1.0),          # spinning in place: full slip
        (0.0, 0.0, 0.2, 0.0),          # at rest
        (-0.8, -1.0, 1.0, 0.2),        # reversing with 20 % slip (symmetry)
        (-1.25, -1.0, 1.0, -0.2),      # reversing and skidding
        (-0.5, 1.0, 0.2, 1.0),         # turning forward while moving back: saturated
        (0.2, 1.0, 0.2, 0.0),          # pure rolling
    ],
)
def test_slip_ratio_branches_by_hand(v, omega, r_s, expected):
    assert_allclose(slip_ratio(v, omega, r_s), expected, rtol=1e-12, atol=1e-15)


def test_travel_velocity_branches_by_hand():
    # v = r_s ω (1 − s) for s ≥ 0, r_s ω/(1 + s) for s < 0 [D eq 7].
    assert_allclose(travel_velocity(2.0, 0.25, 0.1), 0.15, rtol=1e-12)
    assert_allclose(travel_velocity(2.0, -0.2, 0.1), 0.25, rtol=1e-12)
    assert_allclose(travel_velocity(2.0, 0.0, 0.1), 0.2, rtol=1e-12)


def test_shearing_radius_named_definitions():
    r, h = 0.15735, 0.015
    assert shearing_radius(r, h, 0.0) == r                      # s1 [D eq 1]
    assert_allclose(shearing_radius(r, h, 1.0), r + h)          # s2 [D eq 3]
    assert_allclose(shearing_radius(r, h, 0.5), r + h / 2)      # s4 [D eqs 5–6]
    assert_allclose(WheelParams.ding_wh2(0.015).shearing_radius_m, r + 0.75 * h)


@pytest.mark.parametrize("h_mm,lam3", [(5, 0.05), (10, 0.65), (15, 0.75)])
@pytest.mark.parametrize("s2", [0.05, 0.3, 0.6, 0.95])
def test_s3_from_s2_driving_branch_eq9(h_mm, lam3, s2):
    r, h = 0.15735, h_mm / 1000.0
    wheel = WheelParams.ding_wh2(h)
    assert wheel.shear_coefficient == lam3
    s3 = convert_slip_ratio(s2, r + h, wheel.shearing_radius_m)
    # [D eq 9], first line.
    assert_allclose(s3, s2 - (1 - lam3) * (1 - s2) / (r / h + lam3), rtol=1e-12)


@pytest.mark.parametrize("s2", [-0.9, -0.5, -0.1])
def test_s3_from_s2_skidding_branch_eq9(s2):
    r, h, lam3 = 0.15735, 0.015, 0.75
    s3 = convert_slip_ratio(s2, r + h, r + lam3 * h)
    # [D eq 9], second line (s2 < 0 implies s3 < 0: the smaller radius skids more).
    assert_allclose(s3, s2 - (1 - lam3) * (1 + s2) / (r / h + 1), rtol=1e-12)


@pytest.mark.parametrize(("lam_from", "lam_to"), [(0.0, 0.5), (0.5, 1.0), (0.0, 1.0),
                                                  (0.65, 0.05)])
def test_closed_forms_eq8_where_the_branch_is_kept(lam_from, lam_to):
    r, h = 0.135, 0.010
    rs_from, rs_to = r + lam_from * h, r + lam_to * h
    # Driving on both sides: s = 1 − r'_s/r_s (1 − s') = s' + (λ − λ')/(r/h + λ)(1 − s').
    s = np.array([0.2, 0.5, 0.9])
    got = convert_slip_ratio(s, rs_from, rs_to)
    assert_allclose(got, 1 - rs_from / rs_to * (1 - s), rtol=1e-12)
    assert_allclose(got, s + (lam_to - lam_from) / (r / h + lam_to) * (1 - s), rtol=1e-12)
    # Skidding on both sides: s = r_s/r'_s (1 + s') − 1 = s' + (λ − λ')/(r/h + λ')(1 + s').
    s = np.array([-0.6, -0.3, -0.2])
    got = convert_slip_ratio(s, rs_from, rs_to)
    assert_allclose(got, rs_to / rs_from * (1 + s) - 1, rtol=1e-12)
    assert_allclose(got, s + (lam_to - lam_from) / (r / h + lam_from) * (1 + s), rtol=1e-12)


def test_conversion_picks_the_branch_of_the_result():
    """s2 = 0 means v = (r + h) ω > r_s3 ω: with λ_s3 the wheel skids (s3 < 0) [D Sec. II-B]."""
    r, h, lam3 = 0.15735, 0.015, 0.75
    rs3 = r + lam3 * h
    s3 = convert_slip_ratio(0.0, r + h, rs3)
    assert_allclose(s3, (rs3 - (r + h)) / (r + h), rtol=1e-12)   # [D eq 1], skid branch
    assert s3 < 0.0
    # The driving closed form of [D eq 9] would be wrong here (it assumes s3 ≥ 0).
    assert abs(s3 - (0.0 - (1 - lam3) * 1.0 / (r / h + lam3))) > 1e-4


@settings(max_examples=200, deadline=None)
@given(s=st.floats(-0.99, 1.0), ra=st.floats(0.02, 0.5), rb=st.floats(0.02, 0.5))
def test_conversion_round_trips(s, ra, rb):
    there = convert_slip_ratio(s, ra, rb)
    assert -1.0 <= there <= 1.0
    assert_allclose(convert_slip_ratio(there, rb, ra), s, rtol=1e-9, atol=1e-9)
    # The travel velocity per unit wheel rate is the same under both definitions [D eq 7].
    assert_allclose(travel_velocity(1.0, there, rb), travel_velocity(1.0, s, ra), rtol=1e-9,
                    atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(v=st.floats(0.0, 2.0), omega=st.floats(0.01, 20.0), r_s=st.floats(0.02, 0.5))
def test_slip_ratio_inverts_travel_velocity(v, omega, r_s):
    s = slip_ratio(v, omega, r_s)
    assert -1.0 <= s <= 1.0
    if s > -1.0:
        assert_allclose(travel_velocity(omega, s, r_s), v, rtol=1e-9, atol=1e-12)


def _slope_directions(slope, travel):
    """Travel direction t and axle direction a on a plane of slope α, as 3-vectors.

    x along the contour line, y the horizontal uphill direction, z up; α' measured in the slope
    plane from the contour line toward the fall line.
    """
    contour = np.array([1.0, 0.0, 0.0])
    fall = np.array([0.0, np.cos(slope), np.sin(slope)])
    t = np.cos(travel) * contour + np.sin(travel) * fall
    a = -np.sin(travel) * contour + np.cos(travel) * fall
    return t, a


@settings(max_examples=100, deadline=None)
@given(slope=st.floats(0.0, 1.2), travel=st.floats(-np.pi, np.pi))
def test_climb_and_cross_angles_are_the_elevations_of_travel_and_axle(slope, travel):
    # α_cl = asin(sin α sin α') [D eq 12] is the elevation of the direction of travel in the slope
    # plane, α_cr = asin(sin α cos α') [D eq 13] that of the axle at right angles to it.
    t, a = _slope_directions(slope, travel)
    assert_allclose(climb_angle(slope, travel), np.arcsin(t[2]), atol=1e-12)
    assert_allclose(cross_angle(slope, travel), np.arcsin(a[2]), atol=1e-12)


def test_climb_and_cross_angles_by_hand():
    a = np.radians(20.0)
    assert_allclose(climb_angle(a, np.pi / 2), a, atol=1e-15)      # straight up the slope
    assert_allclose(cross_angle(a, np.pi / 2), 0.0, atol=1e-15)
    assert_allclose(climb_angle(a, 0.0), 0.0, atol=1e-15)          # along the contour line
    assert_allclose(cross_angle(a, 0.0), a, atol=1e-15)


@settings(max_examples=100, deadline=None)
@given(v=st.floats(0.0, 1.0), slope=st.floats(0.0, 1.2), travel=st.floats(-np.pi, np.pi))
def test_longitudinal_velocity_is_the_horizontal_speed_lifted_onto_the_slope(v, slope, travel):
    # Without slip angle the wheel moves along t: its horizontal component is v cos α_cl.
    t, _ = _slope_directions(slope, travel)
    assert_allclose(longitudinal_velocity(v, 0.0, slope, travel), v / np.hypot(t[0], t[1]),
                    rtol=1e-12, atol=1e-15)


def test_longitudinal_velocity_by_hand():
    # v = v_ah cos β / cos α_cl [D eqs 10–14].
    assert_allclose(longitudinal_velocity(0.1, 0.0, np.radians(30.0), np.pi / 2),
                    0.1 / np.cos(np.radians(30.0)), rtol=1e-12)
    assert_allclose(longitudinal_velocity(0.1, np.radians(40.0), np.radians(30.0), 0.0),
                    0.1 * np.cos(np.radians(40.0)), rtol=1e-12)
