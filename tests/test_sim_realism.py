"""The realistic plant: slip dynamics, motor and servo limits, the soil field, its configs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from experiments.config import expand
from experiments.scenario import build_realism
from sim.actuators import ActuatorConfig, Actuators, backlash
from sim.equilibrium import EquilibriumConfig, ForceBalanceSlipModel
from sim.simulator import Simulator
from sim.slip_dynamics import DynamicSlipModel, WheelSoilConfig
from sim.slip_model import SlipContext
from sim.terrain import PatchedTerrain, PlaneTerrain, SoilFieldConfig, SoilPatch, SoilStrengthField
from slipctl.errors import ConfigError
from slipctl.force_balance import (
    ExactForces,
    balance_residual,
    exact_forces,
    forces_per_soil,
    plane_gravity_body,
    steady_slip,
)
from slipctl.kinematics import (
    rover_wheel_offsets,
    to_wheel_frame,
    wheel_slips,
    wheel_velocities,
)
from slipctl.loads import static_wheel_loads
from slipctl.params import RoverParams, SoilParams
from slipctl.terramechanics import ContactModel, forces_at_load
from slipctl.types import WheelCommand

ROVER = RoverParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_testbed()
R_S = ROVER.wheel.shearing_radius_m
STRAIGHT = WheelCommand(np.zeros(4), np.full(4, 0.9))


def sim_with(model, slope_deg=0.0, terrain=None, actuators=None, field=None):
    terrain = terrain or PlaneTerrain(slope_rad=math.radians(slope_deg))
    return Simulator(ROVER, terrain, SOIL, model, dt_s=0.1, actuators=actuators, soil_field=field)


def drive(sim, n, cmd=STRAIGHT):
    return [sim.step(cmd) for _ in range(n)]


# --- slip dynamics ------------------------------------------------------------------------


def test_zero_relaxation_is_the_quasi_static_plant_exactly():
    eq = EquilibriumConfig(variability_std=0.05)
    a = sim_with(ForceBalanceSlipModel(exact_forces, eq, np.random.default_rng(3)), 8.0)
    b = sim_with(DynamicSlipModel(ExactForces(), eq, WheelSoilConfig(),
                                  np.random.default_rng(3)), 8.0)
    steer = WheelCommand(np.array([0.2, 0.1, 0.1, 0.2]), np.full(4, 0.9))
    for cmd in [STRAIGHT] * 15 + [steer] * 15:
        ta, tb = a.step(cmd), b.step(cmd)
        assert_allclose([tb.x_m, tb.y_m, tb.yaw_rad], [ta.x_m, ta.y_m, ta.yaw_rad], rtol=0,
                        atol=1e-12)
        assert_allclose(tb.slip_ratio, ta.slip_ratio, rtol=0, atol=1e-12)


def test_relaxed_slips_start_from_rest_as_the_lag_law_says():
    # Flat ground, wheels at 0.9 rad/s from the first step (no motor lag), from unloaded
    # contacts: the massless balance puts the relaxed slip at the steady slip s_eq at once, so
    # the kinematic slip of the first step must be s_eq (1 + a)/a, a = r_s ω Δt / σ (the rim
    # travels farther than the ground).
    sigma = 0.014
    ws = WheelSoilConfig(relaxation_long_m=sigma, relaxation_lat_m=sigma, start_held=False)
    tight = EquilibriumConfig(tol_rel=1e-9, traction_lost_rel=1e-3)
    sim = sim_with(DynamicSlipModel(ExactForces(), tight, ws))
    first, second, *_, last = drive(sim, 30)
    s_eq = float(steady_slip(ROVER, SOIL, 0.0, 0.0, 0.0, 0.9,
                             config=tight.solver_config()).slip_ratio[0])
    a = R_S * 0.9 * 0.1 / sigma
    assert_allclose(first.slip_ratio, s_eq * (1 + a) / a, rtol=1e-6)
    assert_allclose(second.slip_ratio, s_eq, rtol=1e-6)  # the relaxed slip has arrived
    assert_allclose(last.slip_ratio, s_eq, rtol=1e-6)
    # Started held (the default), the contacts already carry the balance of the rover at rest,
    # which on flat ground is the rolling balance s_eq: no spin-up transient at all.
    held = sim_with(DynamicSlipModel(ExactForces(), tight, dataclasses.replace(ws, start_held=True)))
    for t in drive(held, 3):
        assert_allclose(t.slip_ratio, s_eq, rtol=1e-5)


def test_each_lag_relaxes_over_its_own_length_and_the_longer_of_rim_and_ground_travel():
    # One implicit-Euler step of the three lags, by hand, for wheels that drive (the rim
    # outruns the ground), skid (the ground outruns the rim) and stand still while dragged:
    # s̃' = (s̃ + a_x s)/(1 + a_x), t̃' = (t̃ + a_y tan β)/(1 + a_y), s_z' = (s_z + a_z s̃')/(1 + a_z),
    # a = Δx/σ with Δx = max(r_s|ω|, |v_long|) Δt and σ_x, σ_y, σ_z all different.
    ws = WheelSoilConfig(relaxation_long_m=0.01, relaxation_lat_m=0.03, sinkage_relaxation_m=0.02)
    model = DynamicSlipModel(ExactForces(), EquilibriumConfig(), ws)
    off = rover_wheel_offsets(ROVER)
    model._offsets = off
    s0, t0, sz0 = (np.array([0.1, 0.2, -0.1, 0.0]), np.array([0.05, -0.02, 0.0, 0.1]),
                   np.array([0.05, 0.1, 0.0, 0.2]))
    model._s, model._t, model._sz = s0.copy(), t0.copy(), sz0.copy()
    steer, omega = np.array([0.1, 0.0, -0.2, 0.3]), np.array([0.2, 0.9, 0.0, 1.5])
    ctx = SlipContext(ROVER, steer, omega, np.array([0.0, 0.0, -ROVER.gravity_mps2]),
                      np.full(4, 33.0), (SOIL,) * 4, 0.1)
    tw = (0.04, 0.005, 0.03)
    s, beta, mods = model._slip_function(ctx, omega)(np.array([tw]))
    s_kin, b_kin, _ = wheel_slips(*tw, steer, omega, off, R_S)
    v_long, _ = to_wheel_frame(*wheel_velocities(*tw, off), steer)
    dx = np.maximum(R_S * np.abs(omega), np.abs(v_long)) * 0.1
    assert np.abs(v_long[0]) > R_S * omega[0] and omega[2] == 0.0  # a skidding, a locked wheel
    ax, ay, az = dx / 0.01, dx / 0.03, dx / 0.02
    s_want = (s0 + ax * s_kin) / (1 + ax)
    assert_allclose(s[0], s_want, rtol=1e-12)
    assert_allclose(np.tan(beta[0]), (t0 + ay * np.tan(b_kin)) / (1 + ay), rtol=1e-12)
    assert_allclose(mods["sinkage_slip"][0], (sz0 + az * s_want) / (1 + az), rtol=1e-12)


def test_relaxation_reaches_the_steady_force_balance_on_a_slope():
    ws = WheelSoilConfig.testbed()
    sim = sim_with(DynamicSlipModel(ExactForces(ws.contact), EquilibriumConfig(), ws), 10.0)
    truths = drive(sim, 120)
    t = truths[-1]
    # The steady slips of the same contact model, solved cold on the rover's current heading.
    sol = steady_slip(ROVER, SOIL, math.radians(10.0), -math.pi / 2 - t.yaw_rad, 0.0, 0.9,
                      forces=ExactForces(ws.contact))
    assert_allclose(t.slip_ratio, sol.slip_ratio, atol=2e-3)
    assert_allclose(t.slip_angle_rad, sol.slip_angle_rad, atol=math.radians(0.3))


# Across the slope (falling to the right), straight up it, and diagonally up it.
PARKED = [(10.0, -90.0), (10.0, 180.0), (12.0, -135.0)]


@pytest.mark.parametrize("slope_deg, downhill_deg", PARKED)
def test_a_rover_parked_on_a_slope_is_held_by_the_shear_under_its_wheels(slope_deg,
                                                                         downhill_deg):
    ws = WheelSoilConfig.testbed()
    forces = ExactForces(ws.contact)
    terrain = PlaneTerrain(slope_rad=math.radians(slope_deg),
                           downhill_rad=math.radians(downhill_deg))
    sim = sim_with(DynamicSlipModel(forces, EquilibriumConfig(), ws), terrain=terrain)
    parked = sim.step(WheelCommand.stop())
    assert (parked.vx_mps, parked.vy_mps, parked.yaw_rate_radps) == (0.0, 0.0, 0.0)
    # The relaxed slips it stands on must balance gravity: wheel forces of those slips, at
    # the static sinkage (sinkage slip 0), summed by the balance equations of the plant.
    sol = sim._previous
    s, beta = sol.force_slip_ratio, sol.force_slip_angle_rad
    load = parked.load_N[None, :]
    _, g_body = sim._frame()

    def fw(s_, b_):
        f = forces(load, s_[None, :], b_[None, :], ROVER.wheel, SOIL, None,
                   sinkage_slip=np.zeros((1, 4)))
        return f.drawbar_pull_N[0], f.lateral_N[0]

    res = balance_residual(0.0, 0.0, 0.0, parked.steer_rad, np.zeros(4), g_body[0], g_body[1],
                           ROVER, fw, slips=(s, beta))
    weight = ROVER.mass_kg * ROVER.gravity_mps2
    downhill_pull = weight * math.sin(math.radians(slope_deg))
    assert np.max(np.abs(res)) < 1e-6 * weight
    # ... and no larger than the slips of driving on at 0.9 rad/s there: holding takes no more
    # than climbing on (same gravity and resistance, no speed).
    drive_on = steady_slip(ROVER, SOIL, math.radians(slope_deg), math.radians(downhill_deg),
                           0.0, 0.9, forces=forces)
    assert np.all(np.abs(s) <= np.abs(drive_on.slip_ratio) + 0.02)
    assert np.all(np.abs(beta) <= np.abs(drive_on.slip_angle_rad) + math.radians(2.0))
    assert downhill_pull > 0.1 * weight  # the hold is not trivial


@pytest.mark.parametrize("downhill_deg", [-90.0, -135.0, 160.0])
def test_the_parked_slips_are_the_shear_of_one_rigid_creep_of_the_body(downhill_deg):
    # Toed wheels on a 10° slope: the held slips are s̃ = −u_long/σ_x, tan β̃ = u_lat/σ_y of the
    # wheel-frame displacements u of one small rigid displacement (d_x, d_y, d_ψ) of the body,
    # and they balance gravity.
    ws = WheelSoilConfig.testbed()
    model = DynamicSlipModel(ExactForces(ws.contact), EquilibriumConfig(), ws)
    off = rover_wheel_offsets(ROVER)
    model._offsets = off
    steer = np.array([0.25, -0.1, 0.15, -0.3])
    g = plane_gravity_body(math.radians(10.0), math.radians(downhill_deg), ROVER.gravity_mps2)
    load = static_wheel_loads(ROVER, g)
    ctx = SlipContext(ROVER, steer, np.zeros(4), g, load, (SOIL,) * 4, 0.1)
    forces = forces_per_soil(ExactForces(ws.contact), ROVER.wheel, (SOIL,) * 4)
    s, t = model._parked_shear(ctx, forces)
    # The shear of each unit displacement, stacked: 8 equations, 3 unknowns.
    cols = []
    for d in np.eye(3):
        ul, ut = to_wheel_frame(*wheel_velocities(d[0], d[1], d[2], off), steer)
        cols.append(np.concatenate([-ul / ws.relaxation_long_m, ut / ws.relaxation_lat_m]))
    a = np.stack(cols, axis=-1)
    st = np.concatenate([s, t])
    d, *_ = np.linalg.lstsq(a, st, rcond=None)
    assert np.max(np.abs(st)) > 1e-3
    assert_allclose(a @ d, st, atol=1e-9)
    assert abs(d[2]) * ROVER.half_wheelbase_m > 1e-3 * ws.relaxation_lat_m  # it turns too

    def fw(s_, b_):
        f = forces(load[None, :], s_[None, :], b_[None, :], None, sinkage_slip=np.zeros((1, 4)))
        return f.drawbar_pull_N[0], f.lateral_N[0]

    res = balance_residual(0.0, 0.0, 0.0, steer, np.zeros(4), g[0], g[1], ROVER, fw,
                           slips=(s, np.arctan(t)))
    assert np.max(np.abs(res)) < 1e-6 * ROVER.mass_kg * ROVER.gravity_mps2


@pytest.mark.parametrize("slope_deg, downhill_deg", PARKED)
def test_a_start_from_rest_on_a_slope_builds_up_without_a_lurch(slope_deg, downhill_deg):
    # Parked on its shear, the rover starts as the motors spin up: its body velocity rises
    # towards the steady drive without sliding downhill or rolling back on the way. (With
    # unloaded contacts it could not stand and the first steps jumped: a roll-back of
    # 0.15 m/s up the slope, a downhill slide of 4x the steady one across it.)
    ws = WheelSoilConfig.testbed()
    terrain = PlaneTerrain(slope_rad=math.radians(slope_deg),
                           downhill_rad=math.radians(downhill_deg))
    sim = sim_with(DynamicSlipModel(ExactForces(ws.contact), EquilibriumConfig(), ws),
                   terrain=terrain)
    truths = drive(sim, 30)
    steady = truths[-1]
    for t in truths[:8]:
        assert not t.traction_lost
        # (20 %: the steady drive itself slows by 7 % over the 3 s as the sinkage builds.)
        assert -1e-4 < t.vx_mps <= 1.2 * steady.vx_mps
        assert abs(t.vy_mps) <= 1.2 * abs(steady.vy_mps) + 1e-4



@pytest.mark.parametrize("seconds", [0.1, 5.0])
def test_a_start_after_standing_still_with_toed_wheels_has_a_balance(seconds):
    # Standing still first (a gyro calibration) and then driving off with the wheels steered
    # straight from a toe of 1-2 degrees: the first driving step must find the balance. The
    # solve after a standstill used to start from the twist at rest, where the slip angles are
    # undefined, and lost traction in half such starts (the body held, then a lurch).
    ws = WheelSoilConfig.testbed()
    act = dataclasses.replace(ActuatorConfig.testbed(), steer_offset_std_rad=0.0)
    sim = sim_with(DynamicSlipModel(ExactForces(ws.contact), EquilibriumConfig(), ws), 10.0,
                   actuators=act)
    toe = np.radians([-1.6, -0.1, 1.3, -0.6])
    drive(sim, round(seconds / 0.1), WheelCommand(toe, np.zeros(4)))
    truths = drive(sim, 30, WheelCommand(np.zeros(4), np.full(4, 0.9)))
    steady = truths[-1]
    for t in truths[:8]:
        assert not t.traction_lost
        assert 1e-3 < t.vx_mps <= 1.2 * steady.vx_mps
        assert abs(t.vy_mps) <= 1.2 * abs(steady.vy_mps) + 1e-4

def test_a_steering_step_costs_a_lateral_slide_that_grows_with_the_relaxation_length():
    def slide(sigma):
        ws = WheelSoilConfig(relaxation_long_m=sigma, relaxation_lat_m=sigma)
        sim = sim_with(DynamicSlipModel(ExactForces(), EquilibriumConfig(), ws), 10.0)
        drive(sim, 60)
        y0 = sim.truth.y_m
        drive(sim, 40, WheelCommand(np.full(4, 0.3), np.full(4, 0.9)))
        return sim.truth.y_m - y0

    y = [slide(s) for s in (0.0, 0.01, 0.03)]
    assert y[0] > y[1] > y[2]  # steering uphill gains less the longer the forces take


def test_a_wheel_entering_new_soil_starts_at_its_static_sinkage():
    soft = dataclasses.replace(SOIL, n1=1.16)
    terrain = PatchedTerrain(base=PlaneTerrain(slope_rad=0.0),
                             patches=(SoilPatch(soil=soft, x_range_m=(0.6, 5.0),
                                                y_range_m=(-1.0, 1.0)),))
    sz = 0.014
    ws = WheelSoilConfig(sinkage_relaxation_m=sz)
    sim = sim_with(DynamicSlipModel(ExactForces(), EquilibriumConfig(), ws), terrain=terrain)
    truths = drive(sim, 200)
    front_x = np.array([t.x_m for t in truths]) + ROVER.half_wheelbase_m
    # A step's soil is the one under the wheels where the step starts (the previous sample).
    on = np.flatnonzero(front_x > 0.6) + 1
    z = np.array([t.sinkage_m[0] for t in truths])
    steady = float(forces_at_load(truths[-1].load_N[0], truths[-1].slip_ratio[0], 0.0,
                                  ROVER.wheel, soft).sinkage_m)
    assert z[on[0]] < z[on[0] + 15] < steady + 1e-5  # digs in after entering
    assert_allclose(z[-1], steady, rtol=2e-3)
    # The first step on the patch: the sinkage slip has relaxed from 0 by one step of the lag,
    # s_z = a s / (1 + a) with a = r_s ω Δt / σ_z (the rim outruns the ground while driving).
    k = on[0]
    a = R_S * 0.9 * 0.1 / sz
    s_k = truths[k].slip_ratio[0]
    fresh = forces_at_load(truths[k].load_N[0], s_k, 0.0, ROVER.wheel, soft,
                           sinkage_slip=a * s_k / (1 + a))
    assert_allclose(z[k], float(fresh.sinkage_m), rtol=1e-3)
    assert float(fresh.sinkage_m) < 0.9 * steady  # far from where it would be without the reset
    # Before the patch the sinkage had reached the old soil's steady value.
    assert_allclose(z[k - 1], float(forces_at_load(truths[k - 1].load_N[0],
                                                   truths[k - 1].slip_ratio[0], 0.0,
                                                   ROVER.wheel, SOIL).sinkage_m), rtol=2e-3)


# --- motors and servos ----------------------------------------------------------------------


def test_a_torque_limited_motor_does_not_reach_its_rate_and_sits_on_its_torque_line():
    # Flat ground: every wheel needs the torque of the zero-drawbar-pull slip, T_eq, whatever its
    # rate. A motor with T_stall = 1.2 N·m and ω0 = 2 rad/s delivers 1.2 (1 − ω/2): enough at
    # 0.9 rad/s, not at 1.8, where the wheels must settle at 1.2 (1 − ω/2) = T_eq.
    act = ActuatorConfig(motor_stall_torque_Nm=1.2, motor_no_load_radps=2.0)
    sim = sim_with(DynamicSlipModel(ExactForces(), EquilibriumConfig(), WheelSoilConfig()),
                   slope_deg=0.0, actuators=act)
    t_eq = float(steady_slip(ROVER, SOIL, 0.0, 0.0, 0.0, 0.9).forces.torque_Nm[0])
    t = drive(sim, 30, WheelCommand(np.zeros(4), np.full(4, 1.8)))[-1]
    assert_allclose(t.omega_radps, 2.0 * (1 - t_eq / 1.2), rtol=2e-3)  # not the 1.8 asked for
    assert_allclose(t.torque_Nm, 1.2 * (1 - t.omega_radps / 2.0), rtol=2e-3)  # on the line
    t2 = drive(sim, 30, STRAIGHT)[-1]
    assert_allclose(t2.omega_radps, 0.9, rtol=1e-12)  # a rate the motor can hold is reached
    assert_allclose(t2.torque_Nm, t_eq, rtol=1e-3)


@pytest.mark.parametrize("direction", [1.0, -1.0], ids=["forwards", "backwards"])
def test_a_weak_motor_settles_far_below_half_its_command_on_its_torque_line(direction):
    # Flat ground, every wheel needs T_eq at any rate: asked for 1.8 rad/s by a motor of
    # T_stall = 1.15 T_eq and ω0 = 2 rad/s, it turns at ω0 (1 − 1/1.15) = 0.26 rad/s, far
    # below half the command: the search brackets the rate from rest up. Backwards (−1.8
    # rad/s) the wheel needs −T_eq and settles at −0.26 rad/s with a torque of
    # −T_stall (1 − |ω|/ω0) (a torque limit that saw only positive torques let it reach the
    # full command).
    t_eq = float(steady_slip(ROVER, SOIL, 0.0, 0.0, 0.0, 0.9).forces.torque_Nm[0])
    stall = 1.15 * t_eq
    act = ActuatorConfig(motor_stall_torque_Nm=stall, motor_no_load_radps=2.0)
    sim = sim_with(DynamicSlipModel(ExactForces(), EquilibriumConfig(), WheelSoilConfig()),
                   slope_deg=0.0, actuators=act)
    t = drive(sim, 30, WheelCommand(np.zeros(4), np.full(4, 1.8 * direction)))[-1]
    # Within ω0 times the search's torque tolerance (10⁻³ T_stall).
    assert_allclose(t.omega_radps, direction * 2.0 * (1 - 1 / 1.15), rtol=0, atol=5e-3)
    assert_allclose(t.torque_Nm, direction * stall * (1 - np.abs(t.omega_radps) / 2.0),
                    rtol=3e-3)
    assert np.sign(t.vx_mps) == direction


def test_motor_no_load_speed_caps_the_rate():
    act = Actuators(ROVER, ActuatorConfig(motor_stall_torque_Nm=1.0, motor_no_load_radps=2.0))
    _, w = act.update(WheelCommand(np.zeros(4), np.full(4, 2.5)), 0.1)
    assert_allclose(w, 2.0)
    d, b = act.torque_limits(np.array([0.0, 1.0, 2.0, 3.0]))
    assert_allclose(d, [1.0, 0.5, 0.0, 0.0])
    assert np.all(b == np.inf)  # braking is not limited (docs/design.md §8.6)


def test_a_braking_wheel_holds_its_rate_beyond_the_stall_torque():
    # Straight down a 20° slope at 0.3 rad/s with T_stall = 0.08 N·m: gravity pushes, every
    # wheel brakes with more than T_stall and still turns at its rate (braking is not limited).
    act = ActuatorConfig(motor_stall_torque_Nm=0.08, motor_no_load_radps=3.0)
    terrain = PlaneTerrain(slope_rad=math.radians(20.0), downhill_rad=0.0)
    sim = sim_with(DynamicSlipModel(ExactForces(), EquilibriumConfig(), WheelSoilConfig()),
                   terrain=terrain, actuators=act)
    t = drive(sim, 30, WheelCommand(np.zeros(4), np.full(4, 0.3)))[-1]
    assert np.all(t.torque_Nm < -0.08)
    assert_allclose(t.omega_radps, 0.3, rtol=1e-12)
    assert np.all(Actuators(ROVER, act).torque_limits(t.omega_radps)[1] == np.inf)


def test_backlash_by_hand():
    # Width 0.1 rad: the output follows the drive 0.05 behind, and sits still while the drive
    # reverses through the play.
    out = np.zeros(1)
    seq = []
    for p in (0.0, 0.2, 0.3, 0.26, 0.22, 0.18, 0.1, 0.2):
        out = backlash(out, np.array([p]), 0.1)
        seq.append(float(out[0]))
    assert_allclose(seq, [0.0, 0.15, 0.25, 0.25, 0.25, 0.23, 0.15, 0.15], atol=1e-12)


def test_steering_servo_lag_rate_limit_and_backlash_together():
    cfg = ActuatorConfig(steer_lag_s=0.2, steer_backlash_rad=math.radians(2.0))
    act = Actuators(ROVER, cfg)
    cmd = WheelCommand(np.full(4, 0.5), np.zeros(4))
    p = 0.0
    for _ in range(3):
        steer, _ = act.update(cmd, 0.1)
        lagged = p + (0.5 - p) * (1 - math.exp(-0.1 / 0.2))
        p = p + min(lagged - p, ROVER.steer_rate_limit_radps * 0.1)  # the rate limit binds
        assert_allclose(act.servo_rad, p, rtol=1e-12)
        assert_allclose(steer, p - math.radians(1.0), rtol=1e-12)  # half the play behind


def test_steering_zero_errors_are_drawn_once_from_the_seed_and_added_to_the_angle():
    cfg = ActuatorConfig(steer_offset_std_rad=math.radians(1.0))
    a = Actuators(ROVER, cfg, rng=np.random.default_rng(4))
    b = Actuators(ROVER, cfg, rng=np.random.default_rng(4))
    assert_allclose(a.offset_rad, math.radians(1.0) * np.random.default_rng(4).standard_normal(4))
    assert_allclose(a.offset_rad, b.offset_rad, rtol=0)
    steer, _ = a.update(WheelCommand(np.full(4, 0.2), np.zeros(4)), 1.0)  # long enough to settle
    assert_allclose(steer, 0.2 + a.offset_rad, rtol=1e-12)
    with pytest.raises(ValueError, match="rng"):
        Actuators(ROVER, cfg)


# --- the soil field --------------------------------------------------------------------------


def _field(seed, **kw):
    cfg = SoilFieldConfig(std=0.2, correlation_length_m=0.2, extent_m=(0.0, 12.0, 0.0, 12.0),
                          **kw)
    return SoilStrengthField(cfg, np.random.default_rng(seed))


def test_soil_field_is_reproducible_from_its_seed():
    a, b, c = _field(5), _field(5), _field(6)
    pts = [(0.3, 0.7), (3.3, 1.1), (7.9, 6.05)]
    assert [a.strength_at(*p) for p in pts] == [b.strength_at(*p) for p in pts]
    assert [a.strength_at(*p) for p in pts] != [c.strength_at(*p) for p in pts]


def test_soil_field_has_the_stated_std_and_correlation_length():
    f = _field(11)
    eps = f.log_strength
    h = f.cell_m
    assert_allclose(eps.std(), 0.2, rtol=1e-9)
    for lag_m, expect in ((0.1, math.exp(-0.25)), (0.2, math.exp(-1.0)), (0.4, math.exp(-4.0))):
        k = round(lag_m / h)
        rx = np.mean(eps[:, :-k] * eps[:, k:]) / eps.var()
        ry = np.mean(eps[:-k, :] * eps[k:, :]) / eps.var()
        # 60 × 60 correlation areas: a sampling error of ~0.02.
        assert abs(rx - expect) < 0.05 and abs(ry - expect) < 0.05, (lag_m, rx, ry)


def test_the_soil_field_scales_the_shear_strength_under_each_wheel():
    f = _field(2)
    ws = WheelSoilConfig(combined_slip=True)
    sim = sim_with(DynamicSlipModel(ExactForces(ws.contact), EquilibriumConfig(), ws), 10.0,
                   field=f)
    t = drive(sim, 20)[-1]
    r = np.array([[math.cos(t.yaw_rad), -math.sin(t.yaw_rad)],
                  [math.sin(t.yaw_rad), math.cos(t.yaw_rad)]])
    k = [f.strength_at(*(np.array([t.x_m, t.y_m]) + r @ p)) for p in rover_wheel_offsets(ROVER)]
    assert np.ptp(k) > 0.01
    # The truth's torque is the model's at the strength under the wheel (the strength of the
    # step's start position; the rover moves 4 mm in a step, far less than the field's 0.2 m).
    s, beta, _ = wheel_slips(t.vx_mps, t.vy_mps, t.yaw_rate_radps, t.steer_rad, t.omega_radps,
                             rover_wheel_offsets(ROVER), R_S)
    exact = forces_at_load(t.load_N, s, beta, ROVER.wheel, SOIL, strength=k,
                           contact=ContactModel(combined_slip=True))
    assert_allclose(t.torque_Nm, exact.torque_Nm, rtol=0.02)


# --- configs ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("key", "value", "named"), [
    ("sim.wheel_soil.relaxation_lat_m", -0.01, "relaxation_lat_m"),
    ("sim.wheel_soil.sinkage_relaxation_m", -1.0, "sinkage_relaxation_m"),
    ("sim.actuators.steer_lag_s", -0.1, "steer_lag_s"),
    ("sim.actuators.steer_backlash_deg", -1.0, "steer_backlash_rad"),
    ("sim.actuators.motor_stall_torque_Nm", -2.0, "motor_stall_torque_Nm"),
    ("sim.actuators.steer_offset_std_deg", -0.5, "steer_offset_std_rad"),
    ("sim.actuators.wheel_lag_s", -1.0, "wheel_lag_s"),
    ("terrain.soil_field.correlation_length_m", 0.0, "correlation_length_m"),
    ("terrain.soil_field.std", -0.1, "std"),
])
def test_bad_realism_parameters_are_rejected_naming_key_and_range(key, value, named):
    (spec,) = expand({}, [f"{key}={value}"])
    with pytest.raises(ConfigError, match=rf"'{key.rsplit('.', 1)[0]}'.*{named}.*must be in"):
        build_realism(spec.config)


def test_a_batch_rejects_a_bad_realism_key_before_running_anything():
    from experiments.batch import validate_specs

    specs = expand({"grid": {"seed": [1, 2]}}, ["sim.wheel_soil.relaxation_long_m=-0.5"])
    with pytest.raises(ConfigError, match=r"sim.wheel_soil.*relaxation_long_m = -0.5 is out of "
                                          r"range: must be in \[0, 1\]"):
        validate_specs(specs)


def test_combined_slip_must_be_a_bool():
    (spec,) = expand({}, ["sim.wheel_soil.combined_slip=1"])
    with pytest.raises(ConfigError, match="combined_slip"):
        build_realism(spec.config)


def test_the_plant_switch_sets_the_realism_and_keys_override_it():
    (real,) = expand({})
    (quasi,) = expand({"sim": {"plant": "quasi_static"}})
    (mixed,) = expand({"sim": {"plant": "quasi_static", "wheel_soil": {"relaxation_lat_m": 0.02}}})
    r, q, m = (build_realism(s.config) for s in (real, quasi, mixed))
    assert r.wheel_soil == WheelSoilConfig.testbed() and r.actuators == ActuatorConfig.testbed()
    assert r.soil_field.std > 0
    assert q.wheel_soil == WheelSoilConfig() and q.actuators == ActuatorConfig()
    assert q.soil_field.std == 0
    assert m.wheel_soil == WheelSoilConfig(relaxation_lat_m=0.02) and m.actuators == q.actuators


# --- the paper's gains on this plant -----------------------------------------------------------


def _offset_run(gains, seconds=15.0, y0=0.03):
    """The law with true slip on the realistic plant (10° side slope), started 3 cm uphill of the
    path; returns the lateral errors [m] of each step."""
    from sim.simulator import InitialPose
    from slipctl.controllers import SlipCompensationController
    from slipctl.force_balance import TabulatedForces
    from slipctl.path import StraightPath

    ws = WheelSoilConfig.testbed()
    forces = TabulatedForces(ws.contact, sensitivities=True, load_scale_N=ROVER.weight_N / 4)
    act = dataclasses.replace(ActuatorConfig.testbed(), steer_offset_std_rad=0.0)
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=math.radians(10.0)), SOIL,
                    DynamicSlipModel(forces, EquilibriumConfig(), ws), dt_s=0.1,
                    initial=InitialPose(y_m=y0), actuators=act)
    ctrl = SlipCompensationController(ROVER, gains)
    path = StraightPath((0.0, 0.0), 0.0, 1.07)
    le = []
    for k in range(round(seconds / 0.1)):
        if k % 5 == 0:
            cmd, _ = ctrl.step(sim.vehicle_state, sim.slip_state, path, sim.t_s)
        t = sim.step(cmd)
        le.append(path.project(t.x_m, t.y_m).l_e_m)
    return np.array(le)


def test_the_gains_pull_an_offset_back_and_without_them_it_stays():
    from slipctl.params import PaperGains

    table1 = PaperGains.table1()
    with_gains = _offset_run(table1)
    zero = _offset_run(dataclasses.replace(table1, k1=0.0, k2=0.0, k3=0.0, k4=0.0, k5=0.0,
                                           k6=0.0))
    # Feedforward alone keeps the rover on a line parallel to the path: the offset stays.
    assert abs(zero[-1]) > 0.6 * 0.03
    # The Table I gains take it down to about half within 15 s (k1 acts on l_e).
    assert abs(with_gains[-1]) < 0.6 * abs(zero[-1])
    no_k1 = _offset_run(dataclasses.replace(table1, k1=0.0))
    assert abs(no_k1[-1]) > 1.5 * abs(with_gains[-1])


def test_every_trial_of_the_torque_limited_search_starts_from_the_steps_own_solution():
    # Near saturation the force balance has more than one root. The search over the held
    # wheels' rates solves the balance at rest and at each trial rate; chained warm starts (each
    # trial from the last) carried the twist onto another root — on a 10° slope a jump from
    # (0.03 m/s, 0, 0.03 rad/s) to yaw rates of ±0.2–0.7 rad/s within one 0.1 s step. Each trial
    # must start from the warm start the step's first solve left.
    act = ActuatorConfig(motor_stall_torque_Nm=1.2, motor_no_load_radps=2.0)
    model = DynamicSlipModel(ExactForces(), EquilibriumConfig(), WheelSoilConfig())
    sim = sim_with(model, slope_deg=10.0, actuators=act)
    drive(sim, 5)
    solver, steps = model.solver, []
    inner_solve, inner_step = solver.solve, model.solve

    def recording(problem, forces, **kw):
        steps[-1].append(solver.warm_start())
        return inner_solve(problem, forces, **kw)

    def step(ctx):
        steps.append([])
        return inner_step(ctx)

    solver.solve, model.solve = recording, step
    t = drive(sim, 3, WheelCommand(np.zeros(4), np.full(4, 1.8)))[-1]
    assert np.all(t.omega_radps < 1.75)  # the motors were held: the search ran
    for starts in steps:
        # The first solve starts from the last step; the search's bracket and trials follow.
        assert len(starts) >= 3
        anchor = starts[1]
        assert anchor.last is not starts[0].last  # the step's own solution
        for s in starts[2:]:
            assert s.last is anchor.last and s.jacobian is anchor.jacobian


def test_soil_field_log_strength_has_zero_mean_over_its_extent():
    # The raw smoothed noise has a nonzero sample mean; the field is shifted to mean 0 so that
    # the median strength exp(ε) is 1, not a seed-dependent offset.
    for seed in (0, 1, 2):
        eps = _field(seed).log_strength
        assert abs(float(eps.mean())) < 1e-12
        assert_allclose(eps.std(), 0.2, rtol=1e-9)


def test_soil_field_strength_at_a_non_finite_position_is_one():
    f = _field(3)
    assert f.strength_at(math.nan, 1.0) == 1.0
    assert f.strength_at(1.0, math.inf) == 1.0
    # Inside the grid at a node, the strength is exp(ε) of that node.
    h = f.cell_m
    assert_allclose(f.strength_at(3 * h, 2 * h), math.exp(f.log_strength[2, 3]), rtol=1e-12)


def test_soil_field_grid_starts_at_the_extent_and_spans_it_after_the_padding_is_cut():
    # ℓ = 0.2 m, h = ℓ/4 = 0.05 m: 12 m is 240 cells, so 241 nodes per axis from (0, 0).
    f = _field(4)
    assert f.cell_m == 0.05 and f.origin_xy_m == (0.0, 0.0)
    assert f.log_strength.shape == (241, 241)
