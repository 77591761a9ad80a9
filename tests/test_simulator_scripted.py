"""The simulator loop with the scripted slip model."""

import math

import numpy as np
import pytest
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


def test_time_is_the_step_count_times_dt_not_a_running_sum():
    sim = make(0.0)
    drive(sim, 10)
    assert sim.t_s == 1.0 and sim.truth.t_s == 1.0  # ten additions of 0.1 give 0.9999999999999999
    drive(sim, 20)
    assert sim.t_s == 30 * 0.1


def test_truth_acceleration_is_the_centripetal_term_of_the_twist():
    # Turning on a side slope: v has both components, the acceleration at the step's end is
    # a = ω × v = (−ω v_y, ω v_x).
    sim = make(10.0, noise_std=0.0)
    cmd = WheelCommand(np.array([0.3, -0.3, -0.3, 0.3]), np.full(4, 0.9))  # fronts left
    t = [sim.step(cmd) for _ in range(20)][-1]
    assert abs(t.vy_mps) > 1e-4 and abs(t.yaw_rate_radps) > 1e-3
    assert_allclose([t.ax_mps2, t.ay_mps2],
                    [-t.yaw_rate_radps * t.vy_mps, t.yaw_rate_radps * t.vx_mps], rtol=1e-12)


def test_the_soil_under_each_wheel_is_looked_up_at_its_rotated_world_position():
    from sim.terrain import PatchedTerrain, SoilPatch

    soft = SoilParams.ding_simulant(n0=1.1, n1=0.3, shear_modulus_m=0.02)
    seen = []

    class Recording(ScriptedSlipModel):
        def solve(self, ctx):
            seen.append(ctx.soils)
            return super().solve(ctx)

    # Heading +y (yaw π/2): the front-left wheel, body offset (0.22, 0.15), is at world
    # (−0.15, 0.22); the rear-right, (−0.22, −0.15), at (0.15, −0.22).
    patch = SoilPatch(soil=soft, center_xy_m=(-0.15, 0.22), radius_m=0.03)
    terrain = PatchedTerrain(base=PlaneTerrain(slope_rad=0.0), patches=(patch,))
    sim = Simulator(ROVER, terrain, SOIL, Recording(ScriptedSlipConfig(), np.random.default_rng(0)),
                    dt_s=0.1, initial=InitialPose(yaw_rad=math.pi / 2))
    sim.step(WheelCommand(np.zeros(4), np.zeros(4)))
    assert seen[0] == (soft, SOIL, SOIL, SOIL)


def test_imprint_track_distance_is_the_mean_of_the_step_end_speeds():
    # Four steps at ω = 0.9 (v = r_s ω (1 − s)) from rest, then ω = 0.45 (v/2): the wheel has
    # travelled 0.5, 1.5, 2.5, 3.5, 4.25, 4.75 v dt after steps 1 … 6. After step 6 a camera
    # 2 v dt behind it sees the track laid at 2.75 v dt, a quarter of the way from the
    # 2.5 (t = 0.3 s) to the 3.5 (t = 0.4 s) entry: laid at 0.325 s.
    from sim.imprint import ImprintCameraSensor

    v = ROVER.wheel.shearing_radius_m * 0.9 * 0.85
    cam = ImprintCameraSensor(ROVER.wheel, rate_hz=10.0, wheel_index=1,
                              track_offset_m=2.0 * v * 0.1, image_size=(32, 48))
    model = ScriptedSlipModel(ScriptedSlipConfig(noise_std=0.0, slip_flat=0.15),
                              np.random.default_rng(0))
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=0.0), SOIL, model, dt_s=0.1,
                    imprint_camera=cam, imprint_rng=np.random.default_rng(0))
    drive(sim, 4, omega=0.9)
    assert_allclose(sim.truth.x_m, 3.5 * v * 0.1, rtol=1e-12)
    drive(sim, 2, omega=0.45)
    assert_allclose(sim.truth.x_m, 4.75 * v * 0.1, rtol=1e-12)
    [shot] = sim.images
    assert shot.t_s == pytest.approx(0.6, abs=1e-12)
    assert shot.laid_t_s == pytest.approx(0.325, abs=1e-9)


def test_yaw_stays_wrapped_to_plus_minus_pi_through_a_left_turn_across_pi():
    model = ScriptedSlipModel(ScriptedSlipConfig(noise_std=0.0), np.random.default_rng(0))
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=0.0), SOIL, model, dt_s=0.1,
                    initial=InitialPose(yaw_rad=math.pi - 0.01))
    cmd = WheelCommand(np.array([0.3, -0.3, -0.3, 0.3]), np.full(4, 0.9))
    yaws = [sim.step(cmd).yaw_rad for _ in range(30)]
    assert all(-math.pi <= y <= math.pi for y in yaws)
    assert yaws[-1] < 0.0  # turned left past π, now just above −π
