"""Sensors sample along each step's motion; the imprint camera sees the track laid down earlier."""

import dataclasses
import math

import numpy as np
import pytest

from sim.actuators import ActuatorConfig
from sim.equilibrium import ForceBalanceSlipModel
from sim.faults import FaultSchedule, SoilChange
from sim.imprint import ImprintCameraSensor
from sim.motion import StepMotion, heading_factor, integrate_pose
from sim.sensors import (
    ImuConfig,
    PoseFixConfig,
    SensorSuite,
    SensorSuiteConfig,
    SteeringEncoderConfig,
)
from sim.simulator import Simulator
from sim.slip_model import ScriptedSlipConfig, ScriptedSlipModel
from sim.terrain import PlaneTerrain
from sim.truth import TruthSample
from slipctl.attitude import horizontal_velocity
from slipctl.kinematics import wheel_velocities
from slipctl.messages import STEERING_ENCODERS
from slipctl.params import RoverParams, SoilParams
from slipctl.types import WheelCommand

ROVER = RoverParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_testbed()
QUIET_IMU = ImuConfig(gyro_noise_std_radps=0.0, gyro_bias_turn_on_std_radps=0.0,
                      gyro_bias_walk_radps_per_sqrt_s=0.0, accel_noise_std_mps2=0.0,
                      accel_bias_turn_on_std_mps2=0.0, accel_bias_walk_mps2_per_sqrt_s=0.0)
QUIET_FIX = PoseFixConfig(enabled=True, rate_hz=100.0, position_noise_std_m=0.0,
                          yaw_noise_std_rad=0.0)


def truth(t, **kw):
    base = dict(t_s=t, x_m=0.0, y_m=0.0, z_m=0.0, yaw_rad=0.0, roll_rad=0.0, pitch_rad=0.0,
                vx_mps=0.0, vy_mps=0.0, yaw_rate_radps=0.0, ax_mps2=0.0, ay_mps2=0.0,
                gravity_body_mps2=np.array([0.0, 0.0, -9.81]), steer_rad=np.zeros(4),
                omega_radps=np.zeros(4), slip_ratio=np.zeros(4), slip_angle_rad=np.zeros(4),
                vehicle_slip_angle_rad=0.0, load_N=np.zeros(4), drawbar_pull_N=np.zeros(4),
                lateral_force_N=np.zeros(4), torque_Nm=np.zeros(4), sinkage_m=np.zeros(4))
    base.update(kw)
    return TruthSample(**base)


def test_motion_is_consistent_by_finite_differences():
    # A step of 0.5 s on a tilted rover (roll 8°, pitch −3°) whose twist changes and turns.
    a = truth(1.0, x_m=0.2, y_m=-0.1, yaw_rad=0.3, roll_rad=math.radians(8.0),
              pitch_rad=math.radians(-3.0), vx_mps=0.04, vy_mps=-0.01, yaw_rate_radps=0.05)
    x1, y1, yaw1 = integrate_pose(a.x_m, a.y_m, a.yaw_rad, a.roll_rad, a.pitch_rad,
                                  (0.04, -0.01, 0.05), (0.03, 0.004, -0.2), 0.5)
    b = dataclasses.replace(a, t_s=1.5, x_m=x1, y_m=y1, yaw_rad=yaw1, vx_mps=0.03, vy_mps=0.004,
                            yaw_rate_radps=-0.2)
    m = StepMotion(a, b)
    t = np.linspace(1.01, 1.49, 25)
    h = 1e-6
    vx, vy, w = m.twist(t)
    ax, ay = m.acceleration(t)
    vxp, vyp, _ = m.twist(t + h)
    vxm, vym, _ = m.twist(t - h)
    # a = v̇ + ω × v, v̇ by central differences of the twist.
    np.testing.assert_allclose(ax, (vxp - vxm) / (2 * h) - w * vy, rtol=0, atol=1e-7)
    np.testing.assert_allclose(ay, (vyp - vym) / (2 * h) + w * vx, rtol=0, atol=1e-7)
    # The pose's rate is the horizontal velocity of the twist at the pose's heading, and the
    # heading turns at ω cos φ / cos θ.
    p, pp, pm = m.pose_at(t), m.pose_at(t + h), m.pose_at(t - h)
    ux, uy = horizontal_velocity(vx, vy, p[:, 2], a.roll_rad, a.pitch_rad)
    np.testing.assert_allclose((pp[:, 0] - pm[:, 0]) / (2 * h), ux, rtol=0, atol=1e-8)
    np.testing.assert_allclose((pp[:, 1] - pm[:, 1]) / (2 * h), uy, rtol=0, atol=1e-8)
    np.testing.assert_allclose((pp[:, 2] - pm[:, 2]) / (2 * h),
                               w * heading_factor(a.roll_rad, a.pitch_rad), rtol=0, atol=1e-8)
    # The ends are the two truths.
    np.testing.assert_allclose(m.twist(np.array([1.0, 1.5])), [[0.04, 0.03], [-0.01, 0.004],
                                                               [0.05, -0.2]], atol=1e-15)


def _turning_sim(dt_s):
    sensors = SensorSuite(SensorSuiteConfig(imu=QUIET_IMU, pose_fix=QUIET_FIX),
                          np.random.default_rng(0))
    model = ScriptedSlipModel(ScriptedSlipConfig(noise_std=0.0), np.random.default_rng(0))
    return Simulator(ROVER, PlaneTerrain(slope_rad=math.radians(10.0)), SOIL, model, dt_s=dt_s,
                     sensors=sensors)


def test_samples_inside_a_long_step_lie_on_the_integrated_trajectory():
    # Steps of 0.5 s with a steering change every step: a 100 Hz gyro integrated over the run
    # gives the heading change, and 100 Hz pose fixes move smoothly from step to step (no
    # samples held at the end of step value).
    sim = _turning_sim(0.5)
    msgs, truths = list(sim.measurements), [sim.truth]
    for k in range(8):
        steer = np.radians([20.0, -20.0, -20.0, 20.0]) * (1 if k % 2 else 0.3)
        truths.append(sim.step(WheelCommand(steer, np.full(4, 1.0))))
        msgs += sim.measurements
    gyro = np.array([m.value for m in msgs if m.sensor == "gyro"])
    fixes = np.array([m.value for m in msgs if m.sensor == "pose_fix"])
    assert gyro.shape[0] == fixes.shape[0] == 8 * 50 + 1  # from t = 0 on, every 10 ms
    # Heading change of step k: the trapezoid rule over its 51 gyro samples (its start is the
    # last sample of step k − 1), times the heading rate factor of the step's start attitude.
    heading = sum(np.trapezoid(gyro[50 * k:50 * k + 51, 2], dx=0.01)
                  * heading_factor(truths[k].roll_rad, truths[k].pitch_rad) for k in range(8))
    unwrapped = np.unwrap([t.yaw_rad for t in truths])
    assert abs(unwrapped[-1] - unwrapped[0]) > 0.1  # it did turn
    np.testing.assert_allclose(heading, unwrapped[-1] - unwrapped[0], rtol=0, atol=2e-5)
    # The fix at each step's end is that step's truth; between them the path has no kinks
    # (second differences at 100 Hz stay small against the step-to-step displacement).
    ends = fixes[::50]
    np.testing.assert_allclose(ends[:, :2], [[t.x_m, t.y_m] for t in truths], atol=1e-12)
    d2 = np.abs(np.diff(fixes[:, :2], 2, axis=0)).max()
    d1 = np.abs(np.diff(fixes[:, :2], 1, axis=0)).max()
    assert d2 < 0.05 * d1


def test_the_wheels_start_at_their_steering_zero_errors():
    # The servos start at 0 and are told 0: each wheel points at its zero error from the start
    # and never moves, so the truth and noise-free steering encoders read that angle at t = 0
    # and at every sample of the first step (no sweep from 0 across it).
    sensors = SensorSuite(SensorSuiteConfig(steering_encoders=SteeringEncoderConfig(
        noise_std_rad=0.0)), np.random.default_rng(0))
    model = ScriptedSlipModel(ScriptedSlipConfig(noise_std=0.0), np.random.default_rng(0))
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=0.0), SOIL, model, dt_s=0.1,
                    actuators=ActuatorConfig.testbed(), sensors=sensors,
                    actuator_rng=np.random.default_rng(7))
    zero = sim.steer_zero_rad
    assert np.all(np.abs(zero) > 0.0)
    np.testing.assert_array_equal(sim.truth.steer_rad, zero)
    first = [m for m in sim.measurements if m.sensor == STEERING_ENCODERS]
    assert [m.t_s for m in first] == [0.0]
    sim.step(WheelCommand(np.zeros(4), np.full(4, 0.5)))
    np.testing.assert_array_equal(sim.truth.steer_rad, zero)
    step = [m for m in sim.measurements if m.sensor == STEERING_ENCODERS]
    assert len(step) == 5  # 50 Hz over 0.1 s
    for m in first + step:
        np.testing.assert_allclose(m.value, zero, rtol=0, atol=1e-15)


def test_imprint_shows_the_slip_of_when_the_track_was_laid():
    # Driving straight across a 10° slope, the soil turns weaker at 5 s. The camera looks
    # 0.1 m behind the rear-left wheel: images keep showing the old slip until the wheel has
    # moved 0.1 m past the change, a delay of offset / wheel speed.
    weak = dataclasses.replace(SOIL, k_phi=0.5 * SOIL.k_phi, cohesion_Pa=0.5 * SOIL.cohesion_Pa)
    cam = ImprintCameraSensor(ROVER.wheel, rate_hz=2.0, wheel_index=1, track_offset_m=0.1)
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=math.radians(10.0)), SOIL,
                    ForceBalanceSlipModel(), dt_s=0.1, imprint_camera=cam,
                    faults=FaultSchedule(soil_changes=(SoilChange(t_s=5.0, soil=weak),)),
                    imprint_rng=np.random.default_rng(0))
    cmd = WheelCommand(np.zeros(4), np.full(4, 0.9))
    truths, shots = [sim.truth], []
    for _ in range(120):
        truths.append(sim.step(cmd))
        shots += sim.images
    t = np.array([x.t_s for x in truths])
    slip2 = np.array([x.slip_ratio[1] for x in truths])
    bx, by = wheel_velocities(truths[-1].vx_mps, truths[-1].vy_mps, truths[-1].yaw_rate_radps,
                              np.array([[0.22, 0.15], [-0.22, 0.15], [-0.22, -0.15],
                                        [0.22, -0.15]]))
    speed = math.hypot(bx[1], by[1])
    assert abs(slip2[-1] - slip2[45]) > 0.02  # the soil change moved the slip
    assert shots and shots[0].t_s > 0.1 / 0.05  # no track under the camera at first
    for shot in shots:
        assert shot.camera.track_offset_m == 0.1
        # Its truth is the wheel's slip when the track was laid, interpolated in time.
        assert shot.truth.slip == pytest.approx(np.interp(shot.laid_t_s, t, slip2), abs=2e-3)
        if shot.laid_t_s > 6.0:  # steady again: the delay is offset / speed
            assert shot.t_s - shot.laid_t_s == pytest.approx(0.1 / speed, rel=0.03)
    late = [s for s in shots if 5.0 < s.t_s < 5.0 + 0.08 / speed]
    assert late and all(s.truth.slip == pytest.approx(slip2[45], abs=2e-3) for s in late)


def test_a_wheel_sunk_deeper_than_the_renderer_draws_still_gets_images():
    # Flat ground on a soft soil (k_phi and c at 12 % of the test bed's): the imaged wheel
    # sinks past r/2 while it still moves. Its images are rendered at r/2; the step does not
    # raise (docs/design.md §3.6).
    soft = dataclasses.replace(SOIL, k_phi=0.12 * SOIL.k_phi, cohesion_Pa=0.12 * SOIL.cohesion_Pa)
    cam = ImprintCameraSensor(ROVER.wheel, rate_hz=2.0, wheel_index=1, track_offset_m=0.0,
                              image_size=(64, 96))
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=0.0), soft, ForceBalanceSlipModel(), dt_s=0.1,
                    imprint_camera=cam, imprint_rng=np.random.default_rng(0))
    half = 0.5 * ROVER.wheel.radius_m
    deep = []
    for _ in range(80):
        truth = sim.step(WheelCommand(np.zeros(4), np.full(4, 0.9)))
        for shot in sim.images:
            # Looking right at the wheel: the image shows the sinkage of its time, clipped.
            assert shot.truth.sinkage_m == min(float(truth.sinkage_m[1]), half)
            if truth.sinkage_m[1] > half:
                deep.append(shot)
    assert deep and sim.truth.x_m > 0.05  # deeper than r/2 in several images, and moving
