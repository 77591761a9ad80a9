"""Each term of the paper's law [I eqs 2, 3, 11] with a heading error and its rate, by hand.

Every expected number below is worked out in the comments from the printed equations, not taken
from the code: the rover is 0.1 m left of a straight path along +x (θ_d = 0), moving at
|v0| = 0.05 m/s (v_x = 0.04, v_y = 0.03), with θ_e = 0.02 rad at t = 0 and θ_e = 0.05 rad at
t = 0.5 s, so the backward difference gives θ̇_e = (0.05 − 0.02) / 0.5 = 0.06 rad/s; β0 = −0.2.
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from slipctl.controllers import SlipCompensationController
from slipctl.params import PaperGains, RoverParams
from slipctl.path import StraightPath
from slipctl.types import SlipState, VehicleState

ROVER = RoverParams.ishigami_testbed()
PATH = StraightPath((0.0, 0.0), 0.0, 5.0)
L_E, TH_E0, TH_E1, BETA0 = 0.1, 0.02, 0.05, -0.2
VX, VY = 0.04, 0.03  # |v0| = 0.05


def _two_steps(gains, vx=VX):
    """(u_p, u_β) of the first step (t = 0) and of the second (t = 0.5 s)."""
    c = SlipCompensationController(ROVER, gains)
    slip = SlipState(np.zeros(4), np.zeros(4), BETA0)
    first = c.turn_rates(VehicleState(1.0, L_E, TH_E0, vx, VY, 0.0), slip, PATH, 0.0)
    second = c.turn_rates(VehicleState(1.02, L_E, TH_E1, vx, VY, 0.0), slip, PATH, 0.5)
    return first, second


def _only(name, value=2.0):
    kw = {f"k{j}": 0.0 for j in range(1, 7)}
    kw[name] = value
    return PaperGains(**kw)


# Gain k = 2 alone; (u_p, u_β) on the first step and on the second, moving forward (v0 = +0.05).
FORWARD = {
    # u_p = −k1 v0 l_e = −2 · 0.05 · 0.1
    "k1": ((-0.01, 0.0), (-0.01, 0.0)),
    # u_p = −k2 |v0| θ_e = −2 · 0.05 · 0.02, then −2 · 0.05 · 0.05
    "k2": ((-0.002, 0.0), (-0.005, 0.0)),
    # u_p = −k3 |v0| θ̇_e: 0 on the first step, then −2 · 0.05 · 0.06
    "k3": ((0.0, 0.0), (-0.006, 0.0)),
    # u_β = k4 β0 = 2 · (−0.2)
    "k4": ((0.0, -0.4), (0.0, -0.4)),
    # u_β = −k5 |v0| θ_e
    "k5": ((0.0, -0.002), (0.0, -0.005)),
    # u_β = −k6 |v0| θ̇_e
    "k6": ((0.0, 0.0), (0.0, -0.006)),
}


@pytest.mark.parametrize("name", sorted(FORWARD))
def test_each_gain_alone_moving_forward(name):
    first, second = _two_steps(_only(name))
    assert_allclose(first, FORWARD[name][0], rtol=1e-12, atol=1e-15)
    assert_allclose(second, FORWARD[name][1], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("name", sorted(FORWARD))
def test_each_gain_alone_reversing(name):
    # v_x = −0.04: v0 = −0.05. Only the k1 term has v0 without the absolute value, so only it
    # changes sign; every other term is as when moving forward.
    first, second = _two_steps(_only(name), vx=-VX)
    sign = -1.0 if name == "k1" else 1.0
    assert_allclose(first, sign * np.array(FORWARD[name][0]), rtol=1e-12, atol=1e-15)
    assert_allclose(second, sign * np.array(FORWARD[name][1]), rtol=1e-12, atol=1e-15)


def test_every_term_pushes_back_toward_the_path():
    # Left of the path, heading left of it and turning further left: each path-following term
    # asks for a right turn (u_p < 0); sliding right (β0 < 0) asks the rear pair for u_β < 0.
    for name in FORWARD:
        _, (u_p, u_b) = _two_steps(_only(name))
        assert u_p <= 0.0 and u_b <= 0.0
        assert u_p < 0.0 or u_b < 0.0


GAINS = PaperGains(k1=10.0, k2=2.0, k3=0.3, k4=0.1, k5=0.3, k6=0.5, v_d_mps=0.045, s_ref=0.1)
# Second step, all gains together:
# u_p = −10·0.05·0.1 − 2·0.05·0.05 − 0.3·0.05·0.06 = −0.05 − 0.005 − 0.0009 = −0.0559
# u_β = 0.1·(−0.2) − 0.3·0.05·0.05 − 0.5·0.05·0.06 = −0.02 − 0.00075 − 0.0015 = −0.02225
U_P, U_B = -0.0559, -0.02225


def test_all_gains_together_add_up():
    _, (u_p, u_b) = _two_steps(GAINS)
    assert_allclose((u_p, u_b), (U_P, U_B), rtol=1e-12)


def _rigid_wheel_velocity(p_body, yaw, v_d, theta_d, turn_rate):
    """World velocity of a body point p: v_d along θ_d plus ω ẑ × (R(yaw) p) [I eqs 7–8]."""
    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, -s], [s, c]]) @ np.asarray(p_body)
    return np.array([v_d * math.cos(theta_d) - turn_rate * r[1],
                     v_d * math.sin(theta_d) + turn_rate * r[0]])


def test_second_step_command_matches_the_rigid_body_relation():
    # Full step: steering [I eq 10] and wheel rates [I eqs 12–14, 16] from the hand-computed u_p,
    # u_β, each wheel moving as a point of a rigid body (v_d along θ_d, turning at u_p for the
    # front pair and u_β for the rear pair [I eq 11]).
    beta = np.array([0.05, -0.03, 0.02, -0.04])
    s = np.array([0.2, 0.15, 0.25, 0.1])
    slip = SlipState(s, beta, BETA0)
    c = SlipCompensationController(ROVER, GAINS)
    c.step(VehicleState(1.0, L_E, TH_E0, VX, VY, 0.0), slip, PATH, 0.0)
    cmd, info = c.step(VehicleState(1.02, L_E, TH_E1, VX, VY, 0.0), slip, PATH, 0.5)
    assert info.status == "ok"
    l, d = ROVER.half_wheelbase_m, ROVER.half_tread_m
    offsets = [(l, d), (-l, d), (-l, -d), (l, -d)]
    rates = [U_P, U_B, U_B, U_P]
    r_s = 0.05 + 0.5 * 0.005  # r + λ_s h of the test-bed wheel
    for i in range(4):
        v = _rigid_wheel_velocity(offsets[i], TH_E1, GAINS.v_d_mps, 0.0, rates[i])
        # δ = direction of the wheel's velocity − θ_d − β_i (θ_d = 0).
        assert_allclose(cmd.steer_rad[i], math.atan2(v[1], v[0]) - beta[i], rtol=1e-12)
        # ω = |v_i| cos β_i / r_s / (1 − (s_ref − s_i)).
        assert_allclose(cmd.omega_radps[i],
                        math.hypot(*v) * math.cos(beta[i]) / r_s / (1.0 - (0.1 - s[i])),
                        rtol=1e-12)


def test_second_step_steering_hand_numbers():
    # The same case with no wheel slip angles, worked to numbers (cos 0.05 = 0.998750,
    # sin 0.05 = 0.049979). Front-left wheel at (0.22, 0.15) rotated by 0.05 rad:
    # (0.219725 − 0.007497, 0.010995 + 0.149813) = (0.212228, 0.160808). Its velocity:
    # (0.045 + 0.0559·0.160808, −0.0559·0.212228) = (0.053989, −0.011864), direction
    # atan(−0.011864 / 0.053989) = −0.21630 rad, speed 0.055277 m/s.
    # Rear-left wheel at (−0.22, 0.15): rotated (−0.227222, 0.138817); velocity
    # (0.045 + 0.02225·0.138817, 0.02225·0.227222) = (0.048089, 0.005056), direction +0.10475.
    slip = SlipState(np.full(4, 0.1), np.zeros(4), BETA0)
    c = SlipCompensationController(ROVER, GAINS)
    c.step(VehicleState(1.0, L_E, TH_E0, VX, VY, 0.0), slip, PATH, 0.0)
    cmd, _ = c.step(VehicleState(1.02, L_E, TH_E1, VX, VY, 0.0), slip, PATH, 0.5)
    assert_allclose(cmd.steer_rad[0], -0.21630, atol=2e-5)   # front pair steers right
    assert_allclose(cmd.steer_rad[1], 0.10475, atol=2e-5)    # rear pair steers left (uphill)
    # At s = s_ref the wheel rate is |v| / r_s: front-left |v| = 0.055277 m/s.
    assert_allclose(cmd.omega_radps[0], 0.055277 / 0.0525, rtol=2e-5)


def test_a_heading_a_full_turn_away_gives_the_same_turn_rates_and_command():
    # A heading may come unwrapped: θ0 + 2π is the same heading, so θ_e is the same 0.02 and
    # 0.05 rad and the turn rates are those worked out above.
    slip = SlipState(np.full(4, 0.1), np.zeros(4), BETA0)
    c = SlipCompensationController(ROVER, GAINS)
    turned = SlipCompensationController(ROVER, GAINS)
    c.turn_rates(VehicleState(1.0, L_E, TH_E0, VX, VY, 0.0), slip, PATH, 0.0)
    first = turned.turn_rates(VehicleState(1.0, L_E, TH_E0 + 2 * math.pi, VX, VY, 0.0), slip,
                              PATH, 0.0)
    # First step: u_p = −10·0.05·0.1 − 2·0.05·0.02 = −0.052, u_β = −0.02 − 0.3·0.05·0.02.
    assert_allclose(first, (-0.052, -0.0203), rtol=1e-12)
    second = turned.turn_rates(VehicleState(1.02, L_E, TH_E1 + 2 * math.pi, VX, VY, 0.0), slip,
                               PATH, 0.5)
    assert_allclose(second, (U_P, U_B), rtol=1e-12)
    # The full command of the second step, the heading unwrapped by +2π on both steps.
    c, turned = (SlipCompensationController(ROVER, GAINS) for _ in range(2))
    c.step(VehicleState(1.0, L_E, TH_E0, VX, VY, 0.0), slip, PATH, 0.0)
    turned.step(VehicleState(1.0, L_E, TH_E0 + 2 * math.pi, VX, VY, 0.0), slip, PATH, 0.0)
    plain, _ = c.step(VehicleState(1.02, L_E, TH_E1, VX, VY, 0.0), slip, PATH, 0.5)
    cmd, info = turned.step(VehicleState(1.02, L_E, TH_E1 + 2 * math.pi, VX, VY, 0.0), slip,
                            PATH, 0.5)
    assert info.status == "ok"
    assert_allclose(cmd.steer_rad, plain.steer_rad, atol=1e-12)
    assert_allclose(cmd.omega_radps, plain.omega_radps, rtol=1e-12)


@pytest.mark.parametrize(("name", "expected"), [("k3", (-0.004, 0.0)), ("k6", (0.0, -0.004))])
def test_the_heading_error_rate_is_the_short_way_round_across_pi(name, expected):
    # θ_e = π − 0.01 at t = 0, then −π + 0.01 at t = 0.5 s: 0.02 rad turned the short way
    # across ±π, θ̇_e = 0.02 / 0.5 = 0.04 rad/s (not (−2π + 0.02) / 0.5 ≈ −12.5 rad/s), and
    # −2 · 0.05 · 0.04 = −0.004.
    c = SlipCompensationController(ROVER, _only(name))
    slip = SlipState(np.zeros(4), np.zeros(4), BETA0)
    c.turn_rates(VehicleState(1.0, L_E, math.pi - 0.01, VX, VY, 0.0), slip, PATH, 0.0)
    second = c.turn_rates(VehicleState(1.02, L_E, -math.pi + 0.01, VX, VY, 0.0), slip, PATH, 0.5)
    assert_allclose(second, expected, rtol=1e-9, atol=1e-15)
