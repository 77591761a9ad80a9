"""The simulator loop with the scripted slip model."""

import math

import numpy as np
from numpy.testing import assert_allclose

from sim.simulator import InitialPose, Simulator
from sim.slip_model import ScriptedSlipConfig, ScriptedSlipModel
from sim.terrain import PlaneTerrain
from slipctl.params import RoverParams, SoilParams
from slipctl.types import WheelCommand

ROVER = RoverParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_wh2()


def make(slope_deg=0.0, seed=0, **cfg):
    model = ScriptedSlipModel(ScriptedSlipConfig(**cfg), np.random.default_rng(seed))
    return Simulator(ROVER, PlaneTerrain(slope_rad=math.radians(slope_deg)), SOIL, model, dt_s=0.1)


def drive(sim, steps, steer=0.0, omega=0.9):
    cmd = WheelCommand(np.full(4, steer), np.full(4, omega))
    return [sim.step(cmd) for _ in range(steps)]


def test_flat_ground_straight_drive_has_the_scripted_slip():
    sim = make(0.0, noise_std=0.0, slip_flat=0.15)
    truth = drive(sim, 50)[-1]
    assert_allclose(truth.y_m, 0.0, atol=1e-12)
    assert_allclose(truth.yaw_rad, 0.0, atol=1e-12)
    assert_allclose(truth.slip_ratio, 0.15, atol=1e-12)
    r_s = ROVER.wheel.shearing_radius_m
    # From rest the first step's twist rises smoothly (mean half speed), then full speed.
    assert_allclose(truth.x_m, 49.5 * 0.1 * r_s * 0.9 * 0.85, rtol=1e-12)


def test_side_slope_drift_grows_with_slope():
    y = [drive(make(s, noise_std=0.0), 200)[-1].y_m for s in (5.0, 10.0, 15.0)]
    assert y[0] < 0 and y[1] < y[0] and y[2] < y[1]


def test_steering_rate_limit_is_respected():
    sim = make(0.0)
    truths = drive(sim, 5, steer=1.0)
    steps = np.diff([0.0] + [t.steer_rad[0] for t in truths])
    assert np.all(steps <= ROVER.steer_rate_limit_radps * 0.1 + 1e-12)
    assert truths[-1].steer_rad[0] <= 0.75 + 1e-12


def test_stuck_wheel_does_not_turn():
    sim = make(0.0)
    t = sim.step(WheelCommand(np.zeros(4), np.full(4, 0.9)), stuck=np.array([True, 0, 0, 0], bool))
    assert t.omega_radps[0] == 0.0 and t.omega_radps[1] == 0.9


def test_same_seed_same_run_other_seed_other_run():
    a = [t.y_m for t in drive(make(10.0, seed=3), 80)]
    b = [t.y_m for t in drive(make(10.0, seed=3), 80)]
    c = [t.y_m for t in drive(make(10.0, seed=4), 80)]
    assert a == b
    assert a != c


def test_initial_pose_and_tilted_gravity():
    model = ScriptedSlipModel(ScriptedSlipConfig(), np.random.default_rng(0))
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=math.radians(10.0)), SOIL, model,
                    initial=InitialPose(x_m=1.0, y_m=2.0, yaw_rad=0.0))
    t = sim.truth
    assert (t.x_m, t.y_m) == (1.0, 2.0)
    # Downhill to the right (-y) of a rover heading +x: left side up, gravity pulls to -y.
    assert_allclose(t.roll_rad, math.radians(10.0), atol=1e-12)
    assert_allclose(t.gravity_body_mps2, [0.0, -9.81 * math.sin(math.radians(10)),
                                          -9.81 * math.cos(math.radians(10))], atol=1e-12)


def test_first_order_actuator_lags():
    from sim.actuators import ActuatorConfig, Actuators

    act = Actuators(ROVER, ActuatorConfig(wheel_lag_s=1.0, steer_lag_s=0.5))
    steer, omega = act.update(WheelCommand(np.full(4, 0.1), np.full(4, 0.9)), 0.1)
    assert_allclose(omega, 0.9 * (1 - math.exp(-0.1 / 1.0)), rtol=1e-12)
    assert_allclose(steer, 0.1 * (1 - math.exp(-0.1 / 0.5)), rtol=1e-12)  # under the rate limit
    # A NaN command moves nothing toward NaN: it counts as 0.
    steer2, omega2 = act.update(WheelCommand(np.full(4, np.nan), np.full(4, np.nan)), 0.1)
    assert np.all(np.isfinite(steer2)) and np.all(omega2 < omega)
