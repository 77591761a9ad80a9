"""Every controller answers the same input with the same status (docs/design.md §14)."""

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from slipctl.controllers import (
    Controller,
    NMPCController,
    NMPCOptions,
    NoControl,
    SafetySupervisor,
    SlipCompensationController,
    SupervisorLimits,
    _inputs,
)
from slipctl.errors import ConfigError, ShapeError
from slipctl.params import PaperGains, RoverParams
from slipctl.path import ArcPath, PolylinePath, StraightPath
from slipctl.types import STATUSES, STOP_STATUSES, SlipState, VehicleState, WheelCommand

ROVER = RoverParams.ishigami_testbed()
PATH = StraightPath((0.0, 0.0), 0.0, 1.07)
ON_PATH = VehicleState(0.5, 0.0, 0.0, 0.045, 0.0, 0.0)
SLIP = SlipState(np.full(4, 0.15), np.full(4, -0.05), -0.1)


def make(kind):
    if kind == "none":
        return NoControl(ROVER)
    if kind == "paper":
        return SlipCompensationController(ROVER, PaperGains.table1())
    if kind == "nmpc":
        return NMPCController(ROVER, NMPCOptions(horizon=10))
    if kind == "supervised none":
        return SafetySupervisor(NoControl(ROVER), SupervisorLimits())
    if kind == "supervised nmpc":
        return SafetySupervisor(NMPCController(ROVER, NMPCOptions(horizon=10)))
    return SafetySupervisor(SlipCompensationController(ROVER), SupervisorLimits())


KINDS = ["none", "paper", "nmpc", "supervised none", "supervised paper", "supervised nmpc"]


def assert_stop(cmd):
    assert_allclose(cmd.omega_radps, 0.0)
    assert cmd.is_finite()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(("state", "slip", "path", "t"), [
    (None, SLIP, PATH, 0.0),
    ("x=0.5", SLIP, PATH, 0.0),
    (VehicleState(math.nan, 0.0, 0.0), SLIP, PATH, 0.0),
    (VehicleState(0.5, 0.0, 0.0, vx_mps=math.inf), SLIP, PATH, 0.0),
    (VehicleState(0.5, 0.0, 0.0, vx_mps=1e6), SLIP, PATH, 0.0),   # beyond any rover's speed
    (ON_PATH, SLIP, None, 0.0),
    (ON_PATH, SLIP, PATH, math.nan),
    (ON_PATH, SLIP, PATH, None),
])
def test_unusable_state_time_or_path_is_a_stop_with_invalid_input(kind, state, slip, path, t):
    cmd, info = make(kind).step(state, slip, path, t)
    assert info.status == "invalid_input" and info.fallback
    assert info.message
    assert_stop(cmd)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("t", [10**400, -10**400], ids=["huge", "minus_huge"])
def test_a_time_too_large_for_a_float_is_invalid_input_and_nothing_latches(kind, t):
    # A finite integer whose float conversion overflows: not a finite number (§14.2).
    c = make(kind)
    cmd, info = c.step(ON_PATH, SLIP, PATH, t)
    assert info.status == "invalid_input" and info.fallback
    assert "time is not a finite number" in info.message
    assert_stop(cmd)
    assert not getattr(c, "latched", False)
    cmd, info = c.step(ON_PATH, SLIP, PATH, 0.5)
    assert info.status not in STOP_STATUSES and np.all(cmd.omega_radps > 0)


def test_a_state_too_large_for_a_float_is_infinite_and_invalid_input():
    state = VehicleState(10**400, 0.0, 0.0, vy_mps=-10**400, steer_rad=[0, 10**400, 0, 0],
                         roll_rad=10**400)
    assert (state.x_m, state.vy_mps, state.roll_rad) == (math.inf, -math.inf, math.inf)
    assert_allclose(state.steer_rad, [0.0, math.inf, 0.0, 0.0])
    assert SlipState([10**400] * 4, np.zeros(4), -10**400).vehicle_slip_angle_rad == -math.inf
    for kind in KINDS:
        cmd, info = make(kind).step(state, SLIP, PATH, 0.0)
        assert info.status == "invalid_input" and info.message == "non-finite vehicle state"
        assert_stop(cmd)


@pytest.mark.parametrize("kind", KINDS)
def test_end_of_path_is_a_stop_with_path_end(kind):
    c = make(kind)
    cmd, info = c.step(VehicleState(1.069, 0.0, 0.0, 0.045, 0.0, 0.0), SLIP, PATH, 0.0)
    assert info.status not in STOP_STATUSES and np.all(cmd.omega_radps > 0)
    cmd, info = c.step(VehicleState(1.07, 0.0, 0.0, 0.045, 0.0, 0.0), SLIP, PATH, 0.5)
    assert info.status == "path_end" and not info.fallback
    assert_stop(cmd)


SLIP_UNUSABLE = [
    SlipState(np.zeros(4), np.full(4, 3.0), 0.0),                       # the 3 rad
    SlipState(np.zeros(4), np.zeros(4), -2.0),                          # β0 outside ±π/2
    SlipState(np.full(4, -1.5), np.zeros(4), 0.0),                      # s outside [-1, 1]
    SlipState(np.full(4, math.nan), np.zeros(4), 0.0),
    SlipState(np.zeros(4), np.zeros(4), 0.0, valid=False, reason="camera blind"),
    None,
]


@pytest.mark.parametrize("kind", ["paper", "supervised paper"])
@pytest.mark.parametrize("bad", SLIP_UNUSABLE)
def test_unusable_slip_runs_the_law_on_zero_slip_as_degraded(kind, bad):
    cmd, info = make(kind).step(ON_PATH, bad, PATH, 0.0)
    assert info.status == "degraded" and not info.fallback
    assert "zero slip assumed" in info.message
    # Zero slip, on the path: straight wheels at v_d / r_s / (1 − s_ref), never reversed.
    ref, _ = SlipCompensationController(ROVER).step(ON_PATH, SlipState.zero(), PATH, 0.0)
    assert_allclose(cmd.steer_rad, ref.steer_rad, atol=1e-15)
    assert_allclose(cmd.omega_radps, ref.omega_radps, rtol=1e-12)
    assert np.all(cmd.omega_radps > 0)


@pytest.mark.parametrize("kind", ["nmpc", "supervised nmpc"])
@pytest.mark.parametrize("bad", SLIP_UNUSABLE)
def test_unusable_slip_hands_the_nmpc_step_to_the_paper_law(kind, bad):
    c = make(kind)
    cmd, info = c.step(ON_PATH, bad, PATH, 0.0)
    assert info.status == "fallback" and info.fallback
    assert "zero slip" in info.message
    ref, _ = SlipCompensationController(ROVER).step(ON_PATH, SlipState.zero(), PATH, 0.0)
    assert_allclose(cmd.omega_radps, ref.omega_radps, rtol=1e-12)


@pytest.mark.parametrize("kind", ["none", "supervised none"])
def test_no_control_does_not_use_the_slip(kind):
    _, info = make(kind).step(ON_PATH, SlipState(np.zeros(4), np.full(4, 3.0), 0.0), PATH, 0.0)
    assert info.status == "ok"


@pytest.mark.parametrize("kind", KINDS)
def test_statuses_are_known_and_stops_stop(kind):
    c = make(kind)
    states = [ON_PATH, VehicleState(2.0, 0.0, 0.0), None, VehicleState(0.2, 0.5, 1.0, 0.04)]
    slips = [SLIP, None, SlipState(np.full(4, 0.6), np.zeros(4), 0.0)]
    t = 0.0
    for s in states:
        for sl in slips:
            cmd, info = c.step(s, sl, PATH, t)
            t += 0.5
            assert info.status in STATUSES
            assert isinstance(info.fallback, bool) and info.solve_time_s >= 0.0
            if info.status in STOP_STATUSES:
                assert_stop(cmd)


def test_interface_types_reject_what_is_not_a_number():
    with pytest.raises(ShapeError, match="SlipState.valid must be True or False"):
        SlipState(np.zeros(4), np.zeros(4), 0.0, valid="no")
    with pytest.raises(ShapeError, match="SlipState.reason"):
        SlipState(np.zeros(4), np.zeros(4), 0.0, reason=None)
    with pytest.raises(ShapeError, match="WheelCommand.steer_rad must be 4 numbers"):
        WheelCommand(None, np.zeros(4))
    with pytest.raises(ShapeError, match="VehicleState.x_m must be a number"):
        VehicleState(True, 0.0, 0.0)
    with pytest.raises(ShapeError, match="shape"):
        WheelCommand(np.zeros(3), np.zeros(4))


def test_controllers_reject_caller_errors_at_construction():
    with pytest.raises(ConfigError, match="NoControl.rover = None must be a RoverParams"):
        NoControl(None)
    with pytest.raises(ConfigError, match="SlipCompensationController.rover"):
        SlipCompensationController("testbed")
    with pytest.raises(ConfigError, match="SlipCompensationController.gains"):
        SlipCompensationController(ROVER, {"k1": 1.0})
    with pytest.raises(ConfigError, match=r"NoControl.omega_radps = 4 is out of range"):
        NoControl(ROVER, 4.0)
    with pytest.raises(ConfigError, match="NMPCController.rover = None must be a RoverParams"):
        NMPCController(None)
    with pytest.raises(ConfigError, match="NMPCController.rover = 'testbed' must be a RoverParams"):
        NMPCController("testbed", NMPCOptions(horizon=5))
    with pytest.raises(ConfigError, match=r"NMPCController.options = \{'horizon': 5\} must be "
                                          "NMPCOptions or None"):
        NMPCController(ROVER, {"horizon": 5})


@pytest.mark.parametrize("make_path", [
    lambda: StraightPath("ab", 0.0, 1.0),
    lambda: StraightPath((0.0, 0.0), None, 1.0),
    lambda: StraightPath((0.0, 0.0), 0.0, "1 m"),
    lambda: ArcPath.from_start((0.0, 0.0), 0.0, "r", 1.0),
    lambda: PolylinePath([("a", "b"), (1.0, 1.0)]),
    lambda: PolylinePath([(0.0, 0.0), (1.0, 1.0)], corner_radius_m=True),
])
def test_paths_reject_what_is_not_a_number(make_path):
    with pytest.raises(ConfigError, match="Path"):
        make_path()


@pytest.mark.parametrize(("state", "t", "why"), [
    (VehicleState(0.5, -2e7, 0.0), 0.0, "position beyond ±1e+07 m"),
    (VehicleState(-2e7, 0.0, 0.0), 0.0, "position beyond ±1e+07 m"),
    (VehicleState(0.5, 0.0, 0.0, vy_mps=-150.0), 0.0, "speed beyond ±100 m/s"),
    (VehicleState(0.5, 0.0, 0.0, vx_mps=-150.0), 0.0, "speed beyond ±100 m/s"),
    (VehicleState(0.5, 0.0, 0.0, yaw_rate_radps=-101.0), 0.0, "yaw rate beyond ±100 rad/s"),
    (VehicleState(0.5, 0.0, 2e6), 0.0, "heading beyond ±1e+06 rad"),
    (ON_PATH, True, "time is not a number (got bool)"),
    (ON_PATH, np.bool_(False), "time is not a number (got bool)"),
])
def test_each_state_and_time_range_is_checked_in_both_directions(state, t, why):
    assert _inputs.state_problem(state, t) == why
    cmd, info = make("paper").step(state, SLIP, PATH, t)
    assert info.status == "invalid_input" and info.message == why
    assert_stop(cmd)


def test_states_at_the_range_limits_are_usable():
    state = VehicleState(1e7, -1e7, -1e6, vx_mps=-100.0, vy_mps=100.0, yaw_rate_radps=-100.0)
    assert _inputs.state_problem(state, 0) == ""
    assert _inputs.state_problem(state, np.float32(2.5)) == ""


class _NoLengthPath:
    def __init__(self, length):
        self.length_m = length

    def project(self, x_m, y_m):
        return PATH.project(x_m, y_m)

    def point_at(self, progress_m):
        return PATH.point_at(progress_m)


class _NanProjection(_NoLengthPath):
    def project(self, x_m, y_m):
        return dataclasses.replace(PATH.project(x_m, y_m), l_e_m=math.nan)


@pytest.mark.parametrize(("path", "why"), [
    (_NoLengthPath(0.0), "path length 0.0 is not a positive finite number"),
    (_NoLengthPath(-1.0), "path length -1.0 is not a positive finite number"),
    (_NanProjection(1.07), "path projection is not finite"),
])
def test_a_path_of_no_length_or_a_projection_not_finite_is_invalid_input(path, why):
    cmd, info = make("paper").step(ON_PATH, SLIP, path, 0.0)
    assert info.status == "invalid_input" and info.message == why
    assert_stop(cmd)


def test_a_stop_holds_the_finite_steering_and_zero_elsewhere():
    held = _inputs.held_steering(np.array([math.inf, math.nan, -math.inf, 0.1]))
    np.testing.assert_array_equal(held, [0.0, 0.0, 0.0, 0.1])


def test_every_controller_implements_the_controller_protocol():
    for kind in ("none", "paper", "supervised paper"):
        assert isinstance(make(kind), Controller)
    assert not isinstance(object(), Controller)
