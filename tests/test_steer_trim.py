"""Steering zero errors: controllers command the angle they want less the wheel's zero error
(docs/design.md §7.4), estimators that know the errors report them.

The expected commands are the controller's own commands on the same inputs without a zero
error, shifted by hand: a wheel whose servo points it o_i beyond every command must be told
δ_i − o_i to point at δ_i.
"""

import copy
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from experiments.config import expand
from experiments.episode import build_run, run_episode
from experiments.truth import TruthEstimator
from sim.actuators import ActuatorConfig
from slipctl.controllers import NMPCController, NMPCOptions, SlipCompensationController
from slipctl.controllers._inputs import MAX_STEER_TRIM_RAD, steer_trim
from slipctl.errors import ShapeError
from slipctl.params import RoverParams
from slipctl.path import StraightPath
from slipctl.types import SlipState, VehicleState

ROVER = RoverParams.ishigami_testbed()
PATH = StraightPath((0.0, 0.0), 0.0, 3.0)
SLIP = SlipState([0.18, 0.17, 0.19, 0.18], [-0.12, -0.11, -0.12, -0.13], -0.2)
ZERO = np.array([0.010, -0.020, 0.030, -0.005])  # rad, each well inside the trim bound


def _state(zero=None, steer=None):
    return VehicleState(0.3, -0.02, 0.02, 0.045, -0.005, 0.0, steer_rad=steer, steer_zero_rad=zero)


def test_the_law_commands_its_angles_less_the_zero_errors_and_keeps_its_wheel_rates():
    plain, _ = SlipCompensationController(ROVER).step(_state(), SLIP, PATH, 0.0)
    trimmed, info = SlipCompensationController(ROVER).step(_state(ZERO), SLIP, PATH, 0.0)
    assert info.status == "ok"
    assert_allclose(trimmed.steer_rad, plain.steer_rad - ZERO, atol=1e-12)
    assert_allclose(trimmed.omega_radps, plain.omega_radps, atol=1e-12)


def test_a_wheel_at_the_steering_limit_is_not_told_to_go_beyond_it():
    # A large sideslip puts the wanted angles at the limit (±90°): whatever the zero error,
    # the command stays within the limit, and a wheel whose zero error points it outward is
    # told less than the limit.
    lim = ROVER.steer_limit_rad
    slip = SlipState(np.zeros(4), np.full(4, -1.57), 0.0)
    plain, _ = SlipCompensationController(ROVER).step(_state(), slip, PATH, 0.0)
    at_limit = np.isclose(np.abs(plain.steer_rad), lim)
    assert at_limit.any()
    zero = np.sign(plain.steer_rad) * 0.02
    trimmed, _ = SlipCompensationController(ROVER).step(_state(zero), slip, PATH, 0.0)
    assert np.all(np.abs(trimmed.steer_rad) <= lim)
    assert_allclose(np.abs(trimmed.steer_rad[at_limit]), lim - 0.02, atol=1e-12)


def test_the_trim_is_bounded_and_ignores_what_is_not_finite():
    big = np.array([0.5, -0.5, np.nan, np.inf])
    assert_allclose(steer_trim(_state(big)), [MAX_STEER_TRIM_RAD, -MAX_STEER_TRIM_RAD, 0.0, 0.0])
    assert_allclose(steer_trim(_state()), np.zeros(4))
    assert MAX_STEER_TRIM_RAD == pytest.approx(math.radians(5.0))
    plain, _ = SlipCompensationController(ROVER).step(_state(), SLIP, PATH, 0.0)
    cmd, info = SlipCompensationController(ROVER).step(_state(big), SLIP, PATH, 0.0)
    assert info.status == "ok"
    assert_allclose(cmd.steer_rad - plain.steer_rad,
                    [-MAX_STEER_TRIM_RAD, MAX_STEER_TRIM_RAD, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("held", ["path_end", "invalid_input"])
def test_a_stop_holds_the_trimmed_angles_that_were_sent(held):
    # The servos were last told δ_i − o_i; a stop that holds the steering tells them that
    # again (not δ_i, which would turn each wheel by its zero error as it stops).
    plain, _ = SlipCompensationController(ROVER).step(_state(), SLIP, PATH, 0.0)
    c = SlipCompensationController(ROVER)
    sent, _ = c.step(_state(ZERO), SLIP, PATH, 0.0)
    assert_allclose(sent.steer_rad, plain.steer_rad - ZERO, atol=1e-12)
    x = PATH.length_m + 0.1 if held == "path_end" else math.nan
    stop, info = c.step(VehicleState(x, -0.02, 0.02, 0.045, -0.005, 0.0, steer_zero_rad=ZERO),
                        SLIP, PATH, 0.5)
    assert info.status == held
    assert_allclose(stop.omega_radps, 0.0)
    assert_allclose(stop.steer_rad, plain.steer_rad - ZERO, atol=1e-12)


def test_a_zero_error_of_the_wrong_shape_is_refused_by_the_state():
    with pytest.raises(ShapeError, match="steer_zero_rad"):
        VehicleState(0.0, 0.0, 0.0, steer_zero_rad=[0.1, 0.2])


@pytest.fixture(scope="module")
def nmpc_pair():
    opts = NMPCOptions(solver="ipopt", time_budget_s=60.0)
    return NMPCController(ROVER, opts), NMPCController(ROVER, opts)


def test_the_nmpc_commands_its_plan_less_the_zero_errors(nmpc_pair):
    a, b = nmpc_pair
    a.reset()
    b.reset()
    steer = np.array([0.1, -0.05, -0.05, 0.1])  # measured: the plan starts where the wheels are
    plain, _ = a.step(_state(None, steer), SLIP, PATH, 0.0)
    trimmed, info = b.step(_state(ZERO, steer), SLIP, PATH, 0.0)
    assert not info.fallback, info.message
    assert_allclose(trimmed.steer_rad, plain.steer_rad - ZERO, atol=1e-9)
    assert_allclose(trimmed.omega_radps, plain.omega_radps, atol=1e-9)


def test_without_measured_steering_the_nmpc_starts_where_the_wheels_point(nmpc_pair):
    # No steering encoders: the wheels point at the last command plus their zero errors, so
    # that is the plan's initial steering (x0[3:7] of the parameter vector).
    c, _ = nmpc_pair
    c.reset()
    first, _ = c.step(_state(ZERO), SLIP, PATH, 0.0)
    c.step(_state(ZERO), SLIP, PATH, 0.5)
    assert_allclose(c.solver_inputs()["p"][3:7], first.steer_rad + ZERO, atol=1e-12)


# --- the estimators and the closed loop -------------------------------------------------------


def _config(**over):
    cfg = {"controller": {"kind": "paper"}, "estimator": {"kind": "truth"},
           "terrain": {"slope_deg": 10.0}, "seed": 4, "duration_s": 60.0,
           "sim": {"actuators": {"steer_offset_std_deg": 2.0}}}
    for key, value in over.items():
        cfg[key] = value
    return expand(cfg)[0].config


def test_the_truth_reports_the_servos_zero_errors():
    parts = build_run(_config())
    sim = parts.simulator
    state, _ = TruthEstimator(sim).step([], None, 0.0)
    assert np.all(np.abs(sim.steer_zero_rad) > 0.0)
    assert_allclose(state.steer_zero_rad, sim.steer_zero_rad)



def test_the_truth_hands_on_every_true_value_unchanged():
    from types import SimpleNamespace

    truth = SimpleNamespace(x_m=1.0, y_m=-2.0, yaw_rad=0.3, vx_mps=0.04, vy_mps=-0.005,
                            yaw_rate_radps=0.02, steer_rad=np.array([0.1, -0.1, 0.05, -0.05]),
                            roll_rad=0.17, pitch_rad=-0.08,
                            slip_ratio=np.array([0.1, 0.2, 0.3, 0.4]),
                            slip_angle_rad=np.array([-0.01, -0.02, -0.03, -0.04]),
                            vehicle_slip_angle_rad=-0.12)
    sim = SimpleNamespace(truth=truth, steer_zero_rad=np.array([0.01, 0.0, -0.01, 0.02]))
    state, slip = TruthEstimator(sim).step([], None, 0.0)
    assert (state.x_m, state.y_m, state.yaw_rad) == (1.0, -2.0, 0.3)
    assert (state.vx_mps, state.vy_mps, state.yaw_rate_radps) == (0.04, -0.005, 0.02)
    assert (state.roll_rad, state.pitch_rad) == (0.17, -0.08)
    assert_allclose(state.steer_rad, truth.steer_rad)
    assert_allclose(state.steer_zero_rad, sim.steer_zero_rad)
    assert_allclose(slip.slip_ratio, truth.slip_ratio)
    assert_allclose(slip.slip_angle_rad, truth.slip_angle_rad)
    assert slip.vehicle_slip_angle_rad == -0.12

def test_the_ekf_learns_the_zero_errors_from_its_steering_encoders():
    cfg = _config(estimator={"kind": "ekf", "calibration_s": 5.0}, duration_s=15.0)
    ts = run_episode(cfg).timeseries
    true = np.array([ts[f"steer_zero{w}_rad"][-1] for w in (1, 2, 3, 4)])
    est = np.array([ts[f"est_steer_zero{w}_rad"][-1] for w in (1, 2, 3, 4)])
    # Zero errors of 2° std (the filter's prior std is 2° too), seen through servos with 1° of
    # play: where a wheel rests within its play depends on how it got there, so the zero error
    # is known to about half the play, not better. Without learning the error would be |o_i|.
    play = ActuatorConfig.testbed().steer_backlash_rad
    assert play == pytest.approx(math.radians(1.0))
    err = np.abs(est - true)
    assert np.max(err) < 0.5 * play + math.radians(0.1), np.degrees([true, est])
    large = np.abs(true) > math.radians(1.0)
    assert large.any() and np.all(err[large] < 0.3 * np.abs(true[large]))


def test_trimmed_steering_keeps_the_law_on_its_path(monkeypatch):
    # The same run twice, the second with the zero errors withheld from the law: the wheels
    # then point o_i away from where the law wants them and fight each other.
    cfg = _config()
    trimmed = run_episode(copy.deepcopy(cfg)).metrics
    real_step = TruthEstimator.step

    def without_zero(self, messages, command, t_s):
        state, slip = real_step(self, messages, command, t_s)
        return VehicleState(state.x_m, state.y_m, state.yaw_rad, state.vx_mps, state.vy_mps,
                            state.yaw_rate_radps, steer_rad=state.steer_rad), slip

    monkeypatch.setattr(TruthEstimator, "step", without_zero)
    untrimmed = run_episode(copy.deepcopy(cfg)).metrics
    keys = ("end_reason", "path_completed", "rms_distance_m", "rms_orientation_deg")
    seen = {k: (trimmed[k], untrimmed[k]) for k in keys}
    # Untrimmed, this seed's wheels fight until the rover digs in part-way; trimmed, it
    # completes the path with a fraction of the orientation error.
    assert trimmed["end_reason"] == "completed" and untrimmed["end_reason"] != "completed", seen
    assert trimmed["rms_orientation_deg"] < 0.5 * untrimmed["rms_orientation_deg"], seen


def test_trimmed_steering_never_leaves_the_steering_limit():
    """A wheel at the limit whose zero error points it inward would need more than the limit:
    it is told the limit."""
    from slipctl.controllers._inputs import trimmed_steering

    lim = ROVER.steer_limit_rad
    state = _state(np.array([-0.02, 0.02, 0.03, 0.0]))
    out = trimmed_steering(np.array([lim, -lim, 0.1, lim - 0.01]), state, lim)
    assert_allclose(out, [lim, -lim, 0.07, lim - 0.01], atol=1e-15)
