"""The paper's slip-compensation law [I eqs 2, 3, 10–16] and the no-control baseline."""

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from slipctl.controllers import Controller, NoControl, SlipCompensationController
from slipctl.params import PaperGains, RoverParams
from slipctl.path import StraightPath
from slipctl.types import SlipState, VehicleState

ROVER = RoverParams.ishigami_testbed()
R_S = ROVER.wheel.shearing_radius_m
PATH = StraightPath((0.0, 0.0), 0.0, 5.0)
G = PaperGains.table1()
L, D = ROVER.half_wheelbase_m, ROVER.half_tread_m


def slip(s=0.0, beta=0.0, beta0=0.0):
    return SlipState(np.broadcast_to(s, 4), np.broadcast_to(beta, 4), beta0)


def test_both_controllers_implement_the_protocol():
    assert isinstance(NoControl(ROVER), Controller)
    assert isinstance(SlipCompensationController(ROVER, G), Controller)


def test_no_control_is_straight_wheels_at_constant_rate():
    cmd, info = NoControl(ROVER).step(VehicleState(0.3, -0.1, 0.2, 0.04, -0.01, 0.0), slip(0.3),
                                      PATH, 1.0)
    assert_allclose(cmd.steer_rad, 0.0)
    assert_allclose(cmd.omega_radps, 0.9)
    assert info.status == "ok" and not info.fallback


def test_zero_errors_zero_slip_gives_straight_wheels_at_vd_over_r():
    c = SlipCompensationController(ROVER, PaperGains.table1())
    cmd, info = c.step(VehicleState(1.0, 0.0, 0.0, 0.045, 0.0, 0.0), slip(G.s_ref), PATH, 0.0)
    assert_allclose(cmd.steer_rad, 0.0, atol=1e-15)
    assert_allclose(cmd.omega_radps, G.v_d_mps / R_S, rtol=1e-14)
    assert info.status == "ok"


def test_wheel_slip_angle_is_steered_out():
    c = SlipCompensationController(ROVER, G)
    cmd, _ = c.step(VehicleState(1.0, 0.0, 0.0, 0.045, 0.0, 0.0),
                    SlipState(np.full(4, G.s_ref), [0.1, 0.0, 0.0, 0.0], 0.0), PATH, 0.0)
    assert_allclose(cmd.steer_rad, [-0.1, 0.0, 0.0, 0.0], atol=1e-15)


def test_slip_regulation_divides_by_one_point_two():
    gains = PaperGains(s_ref=0.1)
    c = SlipCompensationController(ROVER, gains)
    cmd, _ = c.step(VehicleState(1.0, 0.0, 0.0, 0.045, 0.0, 0.0), slip(0.3), PATH, 0.0)
    assert_allclose(cmd.omega_radps, gains.v_d_mps / R_S / 1.2, rtol=1e-14)


def test_lateral_error_turns_the_front_wheels_back_to_the_path():
    # Rover 0.1 m left of the path, aligned, moving at 0.045: u_p = -k1 v0 l_e = -0.045 rad/s.
    c = SlipCompensationController(ROVER, G)
    v0, le = 0.045, 0.1
    cmd, _ = c.step(VehicleState(1.0, le, 0.0, v0, 0.0, 0.0), slip(G.s_ref), PATH, 0.0)
    u_p = -G.k1 * v0 * le
    # Front-left wheel (l, d): Ẋ = -d u_p, Ẏ = l u_p; [I eq 10] with θ_d = θ0 = 0, β = 0.
    d1 = math.atan2(L * u_p, G.v_d_mps - D * u_p)
    d4 = math.atan2(L * u_p, G.v_d_mps + D * u_p)
    assert_allclose(cmd.steer_rad[[0, 3]], [d1, d4], rtol=1e-12)
    assert cmd.steer_rad[0] < 0 and cmd.steer_rad[3] < 0  # steer right, toward the path
    assert_allclose(cmd.steer_rad[[1, 2]], 0.0, atol=1e-15)  # u_β = 0 (β0 = 0, θ_e = 0)
    w1 = math.hypot(G.v_d_mps - D * u_p, L * u_p) / R_S
    assert_allclose(cmd.omega_radps[0], w1, rtol=1e-12)


def test_sideslip_gain_acts_on_the_rear_pair_only():
    c = SlipCompensationController(ROVER, G)
    beta0 = -0.2
    cmd, _ = c.step(VehicleState(1.0, 0.0, 0.0, 0.045, 0.0, 0.0),
                    SlipState(np.full(4, G.s_ref), np.zeros(4), beta0), PATH, 0.0)
    u_b = G.k4 * beta0
    d2 = math.atan2(-L * u_b, G.v_d_mps - D * u_b)  # rear-left (-l, d)
    d3 = math.atan2(-L * u_b, G.v_d_mps + D * u_b)  # rear-right (-l, -d)
    assert_allclose(cmd.steer_rad[[1, 2]], [d2, d3], rtol=1e-12)
    assert_allclose(cmd.steer_rad[[0, 3]], 0.0, atol=1e-15)


def test_heading_error_rate_is_a_backward_difference():
    gains = PaperGains(k1=0.0, k2=0.0, k3=2.0, k4=0.0, k5=0.0, k6=0.0)
    c = SlipCompensationController(ROVER, gains)
    v = 0.045
    c.step(VehicleState(1.0, 0.0, 0.00, v, 0.0, 0.0), slip(gains.s_ref), PATH, 0.0)
    u_p, u_b = c.turn_rates(VehicleState(1.0, 0.0, 0.01, v, 0.0, 0.0), slip(), PATH, 0.5)
    assert_allclose(u_p, -gains.k3 * v * (0.01 / 0.5), rtol=1e-12)
    c.reset()  # after a reset the derivative starts from zero again
    u_p, _ = c.turn_rates(VehicleState(1.0, 0.0, 0.02, v, 0.0, 0.0), slip(), PATH, 1.0)
    assert u_p == 0.0


def test_steering_is_clipped_to_the_limit():
    # A rover that steers ±0.5 rad; slip angles of -1.0 rad ask for δ = +1.0 on every wheel.
    rover = dataclasses.replace(ROVER, steer_limit_rad=0.5)
    c = SlipCompensationController(rover, G)
    cmd, info = c.step(VehicleState(1.0, 0.0, 0.0, 0.045, 0.0, 0.0),
                       SlipState(np.full(4, 0.1), np.full(4, -1.0), 0.0), PATH, 0.0)
    assert info.status == "ok"
    assert_allclose(cmd.steer_rad, 0.5)


def test_non_finite_state_gives_a_stop_command_not_an_exception():
    c = SlipCompensationController(ROVER, G)
    first, _ = c.step(VehicleState(1.0, 0.05, 0.0, 0.045, 0.0, 0.0), slip(0.1), PATH, 0.0)
    cmd, info = c.step(VehicleState(math.nan, 0.0, 0.0, 0.045, 0.0, 0.0), slip(0.1), PATH, 0.5)
    assert info.status == "invalid_input" and info.fallback
    assert_allclose(cmd.omega_radps, 0.0)
    assert_allclose(cmd.steer_rad, first.steer_rad)  # steering held


def test_invalid_slip_estimate_falls_back_to_zero_slip():
    c = SlipCompensationController(ROVER, G)
    bad = SlipState(np.full(4, np.nan), np.zeros(4), 0.0, valid=False, reason="no image")
    cmd, info = c.step(VehicleState(1.0, 0.0, 0.0, 0.045, 0.0, 0.0), bad, PATH, 0.0)
    assert info.status == "degraded" and "no image" in info.message
    assert np.all(np.isfinite(cmd.omega_radps))
    assert_allclose(cmd.omega_radps, G.v_d_mps / R_S / (1 - G.s_ref), rtol=1e-12)


def test_bad_slip_regulation_name_is_a_config_error():
    from slipctl.errors import ConfigError

    with pytest.raises(ConfigError, match="slip_regulation"):
        SlipCompensationController(ROVER, G, slip_regulation="fast")  # type: ignore[arg-type]


def test_speed_compensating_variant_restores_speed():
    c = SlipCompensationController(ROVER, G, slip_regulation="speed")
    cmd, _ = c.step(VehicleState(1.0, 0.0, 0.0, 0.045, 0.0, 0.0), slip(0.2), PATH, 0.0)
    assert_allclose(cmd.omega_radps, G.v_d_mps / (R_S * 0.8), rtol=1e-12)


# --- slip angles per wheel or per axle --------------------------------------------------------


def test_axle_mean_by_hand():
    from slipctl.controllers.paper import axle_mean

    assert_allclose(axle_mean([0.1, 0.3, -0.1, 0.0]), [0.05, 0.1, 0.1, 0.05], rtol=0, atol=1e-15)


def test_axle_mean_steers_each_wheel_against_its_axles_mean_slip_angle():
    state = VehicleState(0.7, 0.01, 0.02, 0.04, -0.004, 0.0)
    beta = [0.10, 0.30, -0.10, 0.02]
    per = SlipCompensationController(ROVER, G).step(state, SlipState(np.full(4, 0.1), beta, 0.05),
                                                    PATH, 0.0)[0]
    mean = SlipCompensationController(ROVER, G, slip_angles="axle_mean").step(
        state, SlipState(np.full(4, 0.1), beta, 0.05), PATH, 0.0)[0]
    same = SlipCompensationController(ROVER, G).step(
        state, SlipState(np.full(4, 0.1), [0.06, 0.10, 0.10, 0.06], 0.05), PATH, 0.0)[0]
    assert_allclose(mean.steer_rad, same.steer_rad, rtol=0, atol=1e-15)
    assert_allclose(mean.omega_radps, same.omega_radps, rtol=0, atol=1e-15)
    assert not np.allclose(per.steer_rad, mean.steer_rad)


@pytest.mark.parametrize("slip_angles, toe_left", [("per_wheel", 10.0), ("axle_mean", 0.0)])
def test_a_toe_angle_the_body_does_not_show_is_kept_per_wheel_and_removed_per_axle(slip_angles,
                                                                                   toe_left):
    """The body moves as the law wants, but the rear wheels were commanded with a toe of 10°
    between them. A camera measures each wheel's slip angle against its commanded heading, so
    it reports the toe as slip angles of ±5°: per wheel, the law steers each wheel back to where
    it was (an integrator: the toe stays); per axle, the mean is zero and the toe is gone."""
    state = VehicleState(0.7, 0.0, 0.0, 0.04, 0.0, 0.0)
    c = SlipCompensationController(ROVER, G, slip_angles=slip_angles)
    desired = c.step(state, SlipState(np.full(4, 0.1), np.zeros(4), 0.0), PATH, 0.0)[0].steer_rad
    toe = np.radians([0.0, 5.0, -5.0, 0.0])
    commanded = desired + toe
    c.reset()
    cmd = c.step(state, SlipState(np.full(4, 0.1), desired - commanded, 0.0), PATH, 0.0)[0]
    assert math.degrees(cmd.steer_rad[1] - cmd.steer_rad[2]) == pytest.approx(toe_left, abs=1e-9)


def test_an_unknown_slip_angle_source_is_refused_by_name():
    from slipctl.errors import ConfigError

    with pytest.raises(ConfigError, match=r"slip_angles = 'mean': must be one of"):
        SlipCompensationController(ROVER, G, slip_angles="mean")
