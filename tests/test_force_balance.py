"""The shared force balance: one set of equations on NumPy and CasADi, and its solver."""

import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from slipctl.force_balance import (
    BalanceProblem,
    ForceBalanceSolver,
    balance_residual,
    exact_forces,
    forces_per_soil,
    plane_gravity_body,
    steady_slip,
)
from slipctl.kinematics import rover_wheel_offsets, wheel_slips
from slipctl.loads import static_wheel_loads
from slipctl.params import RoverParams, SoilParams
from slipctl.terramechanics import WheelForces, forces_at_load

ROVER = RoverParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_testbed()
WEIGHT = ROVER.mass_kg * ROVER.gravity_mps2


def smooth_np(load):
    """A smooth stand-in force model (tanh traction, tanh cornering), NumPy."""
    def f(s, beta):
        return load * (0.6 * np.tanh(6.0 * s) - 0.1), -0.7 * load * np.tanh(3.0 * np.tan(beta))
    return f


def smooth_ca(load):
    def f(s, beta):
        return load * (0.6 * ca.tanh(6.0 * s) - 0.1), -0.7 * load * ca.tanh(3.0 * ca.tan(beta))
    return f


def test_the_residual_is_the_same_on_numpy_and_casadi():
    rng = np.random.default_rng(0)
    g = plane_gravity_body(math.radians(10.0), -math.pi / 2, ROVER.gravity_mps2)
    load = static_wheel_loads(ROVER, g)
    x = ca.SX.sym("x", 3)
    steer, omega = ca.SX.sym("d", 4), ca.SX.sym("w", 4)
    res = ca.vertcat(*balance_residual(x[0], x[1], x[2], steer, omega, g[0], g[1], ROVER,
                                       smooth_ca(ca.DM(load))))
    fn = ca.Function("r", [x, steer, omega], [res])
    for _ in range(20):
        tw = rng.normal([0.04, -0.005, 0.0], [0.01, 0.005, 0.05])
        d, w = rng.uniform(-0.5, 0.5, 4), rng.uniform(0.5, 1.2, 4)
        num = balance_residual(tw[:1], tw[1:2], tw[2:], d, w, g[0], g[1], ROVER, smooth_np(load))
        assert_allclose(np.array(fn(tw, d, w)).ravel(), np.concatenate(num), rtol=1e-12,
                        atol=1e-12)


def test_the_residual_is_newtons_second_law_written_out():
    # One twist, forces by hand: sum the rotated wheel forces and the moments about the CG.
    g = np.array([0.3, -1.7, -9.6])
    tw = (0.04, -0.006, 0.02)
    d, w = np.array([0.1, -0.2, 0.05, 0.3]), np.array([0.9, 0.8, 1.0, 0.9])
    load = np.array([30.0, 32.0, 35.0, 33.0])
    res = balance_residual(*tw, d, w, g[0], g[1], ROVER, smooth_np(load))
    s, beta, _ = wheel_slips(*tw, d, w, rover_wheel_offsets(ROVER), ROVER.wheel.shearing_radius_m)
    dp, lat = smooth_np(load)(s, beta)
    fx = fy = mz = 0.0
    for i, (px, py) in enumerate(rover_wheel_offsets(ROVER)):
        wx = math.cos(d[i]) * dp[i] - math.sin(d[i]) * lat[i]
        wy = math.sin(d[i]) * dp[i] + math.cos(d[i]) * lat[i]
        fx, fy, mz = fx + wx, fy + wy, mz + px * wy - py * wx
    assert_allclose(res, [fx + ROVER.mass_kg * g[0], fy + ROVER.mass_kg * g[1],
                          mz / ROVER.half_wheelbase_m], rtol=1e-12)


def test_the_force_model_sees_slip_angles_clipped_to_85_degrees():
    # A body sliding straight sideways over wheels at rest: β = ±90° kinematically, and given
    # slips beyond the limit; the force model is asked at ±85° (MAX_SLIP_ANGLE_RAD) in both cases.
    seen = []

    def record(s, beta):
        seen.append(np.array(beta, dtype=float))
        return 0.0 * s, 0.0 * s

    g = np.array([0.0, 0.0, -ROVER.gravity_mps2])
    zero = np.zeros(4)
    balance_residual(0.0, 0.05, 0.0, zero, zero, g[0], g[1], ROVER, record)
    balance_residual(0.0, 0.0, 0.0, zero, zero, g[0], g[1], ROVER, record,
                     slips=(zero, np.array([1.5, -1.5, 0.3, -0.3])))
    assert_allclose(np.abs(seen[0]), math.radians(85.0), rtol=1e-12)
    assert_allclose(seen[1], [math.radians(85.0), -math.radians(85.0), 0.3, -0.3], rtol=1e-12)


def test_the_solver_and_a_casadi_rootfinder_agree_on_the_same_equations():
    # Independent method: CasADi's Newton rootfinder on the symbolic residual.
    g = plane_gravity_body(math.radians(8.0), -math.pi / 2, ROVER.gravity_mps2)
    load = static_wheel_loads(ROVER, g)
    d, w = np.array([0.2, 0.15, 0.15, 0.2]), np.full(4, 0.9)
    x = ca.SX.sym("x", 3)
    res = ca.vertcat(*balance_residual(x[0], x[1], x[2], ca.DM(d), ca.DM(w), g[0], g[1], ROVER,
                                       smooth_ca(ca.DM(load))))
    root = ca.rootfinder("root", "newton", ca.Function("r", [x], [res]), {"abstol": 1e-12})
    ref = np.array(root([0.04, 0.0, 0.0])).ravel()

    def forces(load_, s, beta, guess):
        dp, lat = smooth_np(load_)(s, beta)
        z = np.zeros_like(dp)
        return WheelForces(load_, dp, z, lat, z, z)

    sol = ForceBalanceSolver().solve(BalanceProblem(ROVER, d, w, load, g), forces)
    assert not sol.traction_lost
    assert_allclose([sol.vx_mps, sol.vy_mps, sol.yaw_rate_radps], ref, atol=2e-6)


def test_steady_slip_on_flat_ground_is_the_zero_drawbar_pull_slip():
    sol = steady_slip(ROVER, SOIL, 0.0, 0.0, 0.0, 0.9)
    s_eq = brentq(lambda s: float(forces_at_load(WEIGHT / 4, s, 0.0, ROVER.wheel, SOIL)
                                  .drawbar_pull_N), 0.0, 0.9, xtol=1e-10)
    assert_allclose(sol.slip_ratio, s_eq, atol=1e-4)
    assert_allclose([sol.vy_mps, sol.yaw_rate_radps], 0.0, atol=1e-9)
    assert_allclose(sol.vx_mps, ROVER.wheel.shearing_radius_m * 0.9 * (1 - s_eq), rtol=1e-3)


@pytest.mark.parametrize("steer", [0.0, 0.25])
def test_steady_slip_on_a_side_slope_balances_gravity(steer):
    slope, down = math.radians(10.0), -math.pi / 2
    sol = steady_slip(ROVER, SOIL, slope, down, steer, 0.9)
    assert not sol.traction_lost
    g = plane_gravity_body(slope, down, ROVER.gravity_mps2)
    load = static_wheel_loads(ROVER, g)

    def exact(s, beta):
        f = forces_at_load(load, s, beta, ROVER.wheel, SOIL)
        return f.drawbar_pull_N, f.lateral_N

    d = np.full(4, steer)
    res = balance_residual(sol.vx_mps, sol.vy_mps, sol.yaw_rate_radps, d, np.full(4, 0.9), g[0],
                           g[1], ROVER, exact)
    assert np.linalg.norm(res) < 1.05e-4 * WEIGHT
    # Each wheel slides downhill (to its right) of where it points: negative slip angles; with
    # straight wheels the body itself moves downhill (v_y < 0).
    assert np.all(sol.slip_angle_rad < 0)
    assert (sol.vy_mps < 0) == (steer == 0.0)


#: Wheel i of a rover mirrored front to back: 1 front-left <-> 2 rear-left, 3 <-> 4.
FORE_AFT = [1, 0, 3, 2]


@pytest.mark.parametrize("down_deg", [-90.0, -60.0, 0.0])
def test_a_reversing_rover_is_the_forward_one_mirrored_front_to_back(down_deg):
    # The test bed is symmetric front to back and its wheels have no preferred direction, so
    # driving backwards with the slope falling at angle d from body x is driving forwards with
    # it falling at 180° − d, seen in the mirror x → −x: v_x and the yaw rate change sign,
    # v_y does not; each wheel takes the place of its mirror image (FORE_AFT), with the same
    # slip ratio, the opposite slip angle (atan(v_lat / v_long) with v_long reversed), the
    # opposite drawbar pull and torque, and the same lateral force.
    slope, d = math.radians(10.0), math.radians(down_deg)
    fwd = steady_slip(ROVER, SOIL, slope, math.pi - d, 0.0, 0.9)
    rev = steady_slip(ROVER, SOIL, slope, d, 0.0, -0.9)
    assert not (fwd.traction_lost or rev.traction_lost)
    assert_allclose([rev.vx_mps, rev.vy_mps, rev.yaw_rate_radps],
                    [-fwd.vx_mps, fwd.vy_mps, -fwd.yaw_rate_radps], atol=2e-6)
    assert_allclose(rev.slip_ratio, fwd.slip_ratio[FORE_AFT], atol=1e-4)
    assert_allclose(rev.slip_angle_rad, -fwd.slip_angle_rad[FORE_AFT], atol=1e-4)
    f, r = fwd.forces, rev.forces
    assert_allclose(r.torque_Nm, -f.torque_Nm[FORE_AFT], atol=1e-3 * np.max(np.abs(f.torque_Nm)))
    assert_allclose(r.drawbar_pull_N, -f.drawbar_pull_N[FORE_AFT], atol=1e-3 * WEIGHT)
    assert_allclose(r.lateral_N, f.lateral_N[FORE_AFT], atol=1e-3 * WEIGHT)
    # Backing up the slope (d = 0: it falls ahead of the body, so it rises behind it): the
    # motors drive backwards (negative torque) and the wheels slip, the rover slower than
    # their rims; on the side slope it drifts downhill (v_y < 0), as the forward rover does.
    rim = ROVER.wheel.shearing_radius_m * 0.9
    if down_deg == 0.0:
        assert np.all(r.torque_Nm < 0.0) and -rim < rev.vx_mps < 0.0
        assert np.all(rev.slip_ratio > 0.0)
    else:
        assert rev.vy_mps < 0.0


def test_steady_slip_needs_no_warm_start_the_simulator_reaches_the_same_state():
    from sim.equilibrium import ForceBalanceSlipModel
    from sim.simulator import Simulator
    from sim.terrain import PlaneTerrain
    from slipctl.types import WheelCommand

    sim = Simulator(ROVER, PlaneTerrain(slope_rad=math.radians(7.5)), SOIL,
                    ForceBalanceSlipModel(), dt_s=0.1)
    cmd = WheelCommand(np.zeros(4), np.full(4, 0.9))
    for _ in range(40):
        truth = sim.step(cmd)
    # The body's heading has turned a little by now; ask for the slip at its current heading.
    down = -math.pi / 2 - truth.yaw_rad
    sol = steady_slip(ROVER, SOIL, math.radians(7.5), down, 0.0, 0.9)
    assert_allclose(sol.slip_ratio, truth.slip_ratio, atol=2e-3)
    assert_allclose(sol.slip_angle_rad, truth.slip_angle_rad, atol=math.radians(0.2))


def test_per_soil_forces_split_the_columns():
    soft = SoilParams.ding_simulant_wh2()
    fn = forces_per_soil(exact_forces, ROVER.wheel, (SOIL, soft, SOIL, soft))
    load = np.full((2, 4), 33.0)
    s = np.full((2, 4), 0.2)
    f = fn(load, s, np.zeros((2, 4)), None)
    a = forces_at_load(33.0, 0.2, 0.0, ROVER.wheel, SOIL)
    b = forces_at_load(33.0, 0.2, 0.0, ROVER.wheel, soft)
    assert_allclose(f.drawbar_pull_N[:, [0, 2]], float(a.drawbar_pull_N), rtol=1e-9)
    assert_allclose(f.drawbar_pull_N[:, [1, 3]], float(b.drawbar_pull_N), rtol=1e-9)


def test_a_restored_warm_start_repeats_a_solve_bit_for_bit():
    # Solve on 9°, keep the warm start, solve P1 on 10° (the predictor uses the kept Jacobian and
    # gravity), then an unrelated P2 (two wheels at rest), restore, and solve P1 again: the
    # second solve of P1 must be the first one exactly, so every part of the warm start (twist,
    # Jacobian, entry angles, gravity) must come back.
    g0 = plane_gravity_body(math.radians(9.0), -math.pi / 2, ROVER.gravity_mps2)
    g = plane_gravity_body(math.radians(10.0), math.radians(-85.0), ROVER.gravity_mps2)
    loads = static_wheel_loads(ROVER, g)
    steer = np.radians([20.0, 2.0, 2.0, 24.0])
    p1 = BalanceProblem(ROVER, steer, np.array([1.5, 1.1, 1.4, 1.5]), loads, g)
    p2 = BalanceProblem(ROVER, steer, np.array([1.5, 1.1, 0.0, 0.0]), loads, g)
    forces = forces_per_soil(exact_forces, ROVER.wheel, (SOIL,) * 4)
    solver = ForceBalanceSolver()
    solver.solve(BalanceProblem(ROVER, steer, np.full(4, 1.0), static_wheel_loads(ROVER, g0), g0),
                 forces)
    anchor = solver.warm_start()
    a = solver.solve(p1, forces)
    assert a.iterations > 0 and not a.traction_lost
    solver.restore_warm_start(anchor)
    solver.solve(p2, forces)
    assert solver.warm_start().last is not anchor.last
    solver.restore_warm_start(anchor)
    b = solver.solve(p1, forces)
    assert (b.vx_mps, b.vy_mps, b.yaw_rate_radps) == (a.vx_mps, a.vy_mps, a.yaw_rate_radps)
    assert b.iterations == a.iterations


def test_the_first_solve_after_a_standstill_is_a_first_solve():
    # All wheels stopped gives the twist at rest; the next solve, wheels turning, must not
    # warm-start from it (slip angles are undefined at zero twist, so its finite differences
    # are meaningless): it must be exactly the solve of a fresh solver, iterations and all.
    g = plane_gravity_body(math.radians(10.0), math.radians(-90.0), ROVER.gravity_mps2)
    loads = static_wheel_loads(ROVER, g)
    steer = np.radians([-1.1, -0.1, 1.0, -0.6])
    forces = forces_per_soil(exact_forces, ROVER.wheel, (SOIL,) * 4)
    drive = BalanceProblem(ROVER, steer, np.full(4, 0.6), loads, g)
    solver = ForceBalanceSolver()
    rest = solver.solve(BalanceProblem(ROVER, steer, np.zeros(4), loads, g), forces)
    assert (rest.vx_mps, rest.vy_mps, rest.yaw_rate_radps) == (0.0, 0.0, 0.0)
    after = solver.solve(drive, forces)
    fresh = ForceBalanceSolver().solve(drive, forces)
    assert not fresh.traction_lost and fresh.vx_mps > 0.0
    assert (after.vx_mps, after.vy_mps, after.yaw_rate_radps) == (
        fresh.vx_mps, fresh.vy_mps, fresh.yaw_rate_radps)
    assert after.iterations == fresh.iterations
