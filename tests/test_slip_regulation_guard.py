"""[I eq 16] bounded: the slip regulation never divides by zero, reverses a wheel or exceeds the
wheel-rate limit, and the controller says when the bound acted."""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from slipctl import kinematics as kin
from slipctl.controllers import SlipCompensationController
from slipctl.params import PaperGains, RoverParams
from slipctl.path import StraightPath
from slipctl.types import SlipState, VehicleState

ROVER = RoverParams.ishigami_testbed()
PATH = StraightPath((0.0, 0.0), 0.0, 5.0)
G = PaperGains.table1()  # s_ref = 0.1
R_S = 0.05 + 0.5 * 0.005
ON_PATH = VehicleState(1.0, 0.0, 0.0, 0.045, 0.0, 0.0)


@pytest.mark.parametrize(("s", "expected", "bounded"), [
    (0.3, 1.0 / 1.2, False),       # the printed law: 1 − (0.1 − 0.3) = 1.2
    (-0.3, 1.0 / 0.6, False),      # 1 − (0.1 + 0.3) = 0.6
    (-0.4, 1.0 / 0.5, False),      # exactly at the floor 0.5
    (-0.9, 2.0, True),             # s = s_ref − 1: the printed divisor is 0
    (-1.0, 2.0, True),             # printed divisor −0.1: the wheel would reverse at 10×
    (-5.0, 2.0, True),             # outside [−1, 1]: clipped to −1 first
    (3.0, 1.0 / 1.9, True),        # clipped to s = 1: 1 − (0.1 − 1) = 1.9
    (math.nan, 1.0, True),         # unknown slip: no regulation
    (math.inf, 1.0, True),
    (-math.inf, 1.0, True),
])
def test_regulated_rate_hand_cases(s, expected, bounded):
    assert_allclose(kin.slip_regulated_rate(1.0, s, 0.1), expected, rtol=1e-14)
    assert bool(kin.slip_regulation_bounded(s, 0.1)) is bounded


def test_regulated_rate_respects_the_wheel_rate_limit():
    # 2.0 rad/s doubled by the floor is 4.0, above a 3 rad/s limit.
    assert kin.slip_regulated_rate(2.0, -0.9, 0.1, omega_limit_radps=3.0) == 3.0
    assert_allclose(kin.slip_regulated_rate(np.array([1.0, 2.0]), np.array([0.1, 0.6]), 0.1,
                                            omega_limit_radps=3.0), [1.0, 2.0 / 1.5])


@given(st.floats(0.0, 3.0), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(0.0, 0.9))
def test_regulated_rate_is_bounded_for_any_slip(omega, s, s_ref):
    out = float(kin.slip_regulated_rate(omega, s, s_ref, omega_limit_radps=3.0))
    assert math.isfinite(out)
    assert 0.0 <= out <= min(2.0 * omega, 3.0) + 1e-12  # never reverses, at most doubles
    if not kin.slip_regulation_bounded(s, s_ref):
        assert_allclose(out, min(omega / (1.0 - (s_ref - s)), 3.0), rtol=1e-12)


def test_symbolic_regulation_matches_numeric():
    s = ca.SX.sym("s", 4)
    f = ca.Function("f", [s], [kin.slip_regulated_rate(1.0, s, 0.1, omega_limit_radps=1.8)])
    slips = np.array([0.3, -0.3, -0.95, -2.0])
    assert_allclose(np.asarray(f(slips)).ravel(),
                    kin.slip_regulated_rate(1.0, slips, 0.1, omega_limit_radps=1.8), rtol=1e-14)


def test_controller_bounds_a_skidding_wheel_and_says_so():
    # Wheel 2 skids at s = −0.95 (below s_ref − 1 = −0.9). On the path with no errors every
    # wheel's kinematic rate is v_d / r_s; wheel 2 gets the floor's factor 2, the others
    # 1 / (1 − (0.1 − 0.1)) = 1.
    c = SlipCompensationController(ROVER, G)
    cmd, info = c.step(ON_PATH, SlipState([0.1, -0.95, 0.1, 0.1], np.zeros(4), 0.0), PATH, 0.0)
    assert info.status == "degraded" and not info.fallback
    assert "wheel 2" in info.message and "eq 16" in info.message
    assert_allclose(cmd.omega_radps, np.array([1.0, 2.0, 1.0, 1.0]) * G.v_d_mps / R_S,
                    rtol=1e-12)


def test_controller_never_exceeds_the_rate_limit_or_reverses():
    rover = RoverParams.ishigami_testbed()
    c = SlipCompensationController(rover, PaperGains(v_d_mps=0.12, s_ref=0.3))
    # v_d / r_s = 2.29 rad/s, doubled 4.57: clipped to 3 rad/s.
    cmd, info = c.step(ON_PATH, SlipState(np.full(4, -0.99), np.zeros(4), 0.0), PATH, 0.0)
    assert info.status == "degraded"
    assert_allclose(cmd.omega_radps, rover.omega_limit_radps)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_controller_with_non_finite_slip_is_degraded_not_ok(bad):
    c = SlipCompensationController(ROVER, G)
    cmd, info = c.step(ON_PATH, SlipState([0.1, bad, 0.1, 0.1], np.zeros(4), 0.0), PATH, 0.0)
    assert info.status == "degraded" and not info.fallback
    assert "zero slip assumed" in info.message
    assert np.all(np.isfinite(cmd.omega_radps)) and np.all(cmd.omega_radps > 0)
    # Zero slip: ω = (v_d / r_s) / (1 − 0.1) on every wheel.
    assert_allclose(cmd.omega_radps, G.v_d_mps / R_S / 0.9, rtol=1e-12)


def test_ordinary_slip_is_ok():
    c = SlipCompensationController(ROVER, G)
    _, info = c.step(ON_PATH, SlipState([0.2, 0.3, -0.2, 0.0], np.zeros(4), 0.0), PATH, 0.0)
    assert info.status == "ok" and info.message == ""
