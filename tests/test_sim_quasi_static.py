"""Quasi-static slip truth (force balance of the four wheels) and the simulator around it."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from experiments.config import expand
from experiments.episode import run_episode
from experiments.scenario import build_controller, build_scenario, build_simulator
from sim.equilibrium import EquilibriumConfig, ForceBalanceSlipModel
from sim.simulator import Simulator
from sim.terrain import PlaneTerrain
from slipctl.kinematics import rover_wheel_offsets, wheel_slips
from slipctl.params import RoverParams, SoilParams
from slipctl.terramechanics import forces_at_load
from slipctl.types import WheelCommand

ROVER = RoverParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_testbed()
WEIGHT = ROVER.mass_kg * ROVER.gravity_mps2
# The solver stops at |R| <= tol_rel m g; the entry-angle solve adds ~1e-8 relative on top.
TOL_N = 1.05 * EquilibriumConfig().tol_rel * WEIGHT


def sim_on(slope_deg, downhill_deg=-90.0, soil=SOIL):
    terrain = PlaneTerrain(slope_rad=math.radians(slope_deg), downhill_rad=math.radians(downhill_deg))
    return Simulator(ROVER, terrain, soil, ForceBalanceSlipModel(), dt_s=0.1)


def drive(sim, steps, steer=0.0, omega=0.9):
    cmd = WheelCommand(np.broadcast_to(steer, 4), np.broadcast_to(omega, 4))
    return [sim.step(cmd) for _ in range(steps)]


def independent_residual(truth, gravity_body):
    """Force and moment balance recomputed from the truth's twist, outside the solver.

    A step's twist balances gravity at the pose where the step started: ``gravity_body`` is the
    previous sample's.
    """
    off = rover_wheel_offsets(ROVER)
    s, beta, _ = wheel_slips(truth.vx_mps, truth.vy_mps, truth.yaw_rate_radps, truth.steer_rad,
                             truth.omega_radps, off, ROVER.wheel.shearing_radius_m)
    f = forces_at_load(truth.load_N, s, beta, ROVER.wheel, SOIL)
    c, sn = np.cos(truth.steer_rad), np.sin(truth.steer_rad)
    fx = c * f.drawbar_pull_N - sn * f.lateral_N
    fy = sn * f.drawbar_pull_N + c * f.lateral_N
    g = gravity_body
    return np.array([fx.sum() + ROVER.mass_kg * g[0], fy.sum() + ROVER.mass_kg * g[1],
                     (off[:, 0] * fy - off[:, 1] * fx).sum() / ROVER.half_wheelbase_m])


@pytest.mark.parametrize(("slope", "steer"), [(10.0, 0.0), (10.0, np.array([0.3, 0.2, 0.25, 0.35])),
                                               (5.0, np.array([-0.2, 0.1, 0.1, -0.2]))])
def test_force_balance_holds_at_the_solved_twist(slope, steer):
    before, truth = drive(sim_on(slope), 30, steer=steer)[-2:]
    assert not truth.traction_lost
    assert np.linalg.norm(independent_residual(truth, before.gravity_body_mps2)) < TOL_N


def test_flat_ground_straight_drive_has_the_flat_ground_equilibrium_slip():
    truth = drive(sim_on(0.0), 40)[-1]
    # Equal loads m g / 4 and zero drawbar pull on each wheel: a 1-D root by Brent's method.
    s_eq = brentq(lambda s: float(forces_at_load(WEIGHT / 4, s, 0.0, ROVER.wheel, SOIL)
                                  .drawbar_pull_N), 0.0, 0.9, xtol=1e-10)
    assert_allclose(truth.slip_ratio, s_eq, atol=1e-4)
    assert_allclose([truth.y_m, truth.yaw_rad, truth.vy_mps], 0.0, atol=1e-9)
    assert 0.1 < s_eq < 0.25  # docs/design.md §8: ≈ 0.17 on the test-bed soil
    assert_allclose(truth.load_N, WEIGHT / 4, rtol=1e-12)


def test_no_control_drifts_downhill_more_on_steeper_slopes():
    ends = [drive(sim_on(slope), 200)[-1] for slope in (5.0, 10.0, 15.0)]
    ys = [t.y_m for t in ends]
    assert ys[0] < -0.01 and ys[1] < ys[0] and ys[2] < ys[1]
    betas = [t.vehicle_slip_angle_rad for t in ends]
    assert betas[0] < 0 and betas[2] < betas[1] < betas[0]
    # Downhill wheels carry more load (CG height).
    assert ends[1].load_N[2] > ends[1].load_N[1] and ends[1].load_N[3] > ends[1].load_N[0]


def test_driving_down_the_slope_skids():
    # Heading straight downhill at constant wheel rate: gravity pushes, the wheels brake (s < 0).
    before, truth = drive(sim_on(15.0, downhill_deg=0.0), 40)[-2:]
    assert not truth.traction_lost
    assert np.all(truth.slip_ratio < 0)
    assert np.all(truth.drawbar_pull_N < 0)
    assert np.linalg.norm(independent_residual(truth, before.gravity_body_mps2)) < TOL_N


def test_too_steep_a_climb_loses_traction_without_inventing_motion():
    before, truth = drive(sim_on(30.0, downhill_deg=180.0), 20)[-2:]  # straight uphill, 30°
    assert truth.traction_lost
    assert np.linalg.norm(independent_residual(truth, before.gravity_body_mps2)) > 1e-3 * WEIGHT
    # The least-squares twist closest to rest: no runaway velocity.
    assert abs(truth.vx_mps) < 0.05 and abs(truth.yaw_rate_radps) < 0.2


def test_a_height_map_with_constant_gradient_gives_the_plane_result():
    base = {"terrain": {"slope_deg": 8.0, "downhill_deg": -70.0}, "duration_s": 12.0,
            "sim": {"plant": "quasi_static"}}
    (plane,) = expand(base)
    (hmap,) = expand({**base, "terrain": {**base["terrain"], "kind": "heightmap"}})
    a, b = run_episode(plane.config), run_episode(hmap.config)
    for key in ("x_m", "y_m", "yaw_rad", "slip1", "beta3_rad"):
        assert_allclose(a.timeseries[key], b.timeseries[key], atol=1e-9)


def test_same_seed_same_run():
    cfg = {"duration_s": 6.0, "sensors": {"enabled": True}, "sim": {"plant": "quasi_static"}}
    runs = []
    for seed in (5, 5, 6):
        (spec,) = expand({**cfg, "seed": seed})
        sc = build_scenario(spec.config)
        sim, ctrl = build_simulator(sc, sc.rngs()), build_controller(sc)
        meas = []
        for k in range(60):
            if k % 5 == 0:
                cmd, _ = ctrl.step(sim.vehicle_state, sim.slip_state, sc.path, sim.t_s)
            sim.step(cmd)
            meas += [(m.sensor, m.t_s, *m.value) for m in sim.measurements]
        runs.append((sim.truth.x_m, sim.truth.y_m, meas))
    assert runs[0] == runs[1]
    assert runs[0][:2] != runs[2][:2] and runs[0][2] != runs[2][2]


def test_soil_patch_changes_the_slip_under_the_wheels():
    patch = {"x_range_m": [0.3, 0.9], "y_range_m": [-1.0, 1.0], "soil": {"n1": 1.16}}
    (spec,) = expand({"terrain": {"slope_deg": 0.0, "patches": [patch]},
                      "controller": {"kind": "none"}, "sim": {"plant": "quasi_static"}})
    ts = run_episode(spec.config).timeseries
    on = (ts["x_m"] > 0.3 + 0.23) & (ts["x_m"] < 0.9 - 0.23)  # all four wheels on the patch
    off = ts["x_m"] < 0.3 - 0.23  # no wheel on it yet
    assert on.any() and off.any()
    assert np.min(ts["slip1"][on]) > np.max(ts["slip1"][off][1:]) + 0.03


def test_tabulated_model_follows_the_exact_model():
    base = {"terrain": {"slope_deg": 10.0}, "controller": {"kind": "none"}, "duration_s": 15.0,
            "sim": {"equilibrium": {"variability_std": 0.0}, "plant": "quasi_static",
                    "slip_model": "exact"}}
    (exact,) = expand(base)
    (table,) = expand({**base, "sim": {**base["sim"], "slip_model": "tabulated"}})
    a, b = run_episode(exact.config).timeseries, run_episode(table.config).timeseries
    # The map is within 0.5 % of the load of the exact forces: the drift agrees to a few %.
    assert_allclose(b["y_m"][-1], a["y_m"][-1], rtol=0.03)
    assert_allclose(b["x_m"][-1], a["x_m"][-1], rtol=0.01)
    assert_allclose(b["slip1"][-1], a["slip1"][-1], atol=0.01)


@pytest.mark.parametrize("suffix", [".npy", ".csv"])
def test_a_height_map_file_gives_the_plane_result(tmp_path, suffix):
    from sim.terrain import HeightMapTerrain

    slope, downhill = math.radians(8.0), math.radians(-70.0)
    grid = HeightMapTerrain.from_plane(slope, downhill, (-1.0, 3.0, -2.0, 2.0), 0.1)
    z = np.asarray(grid.heights_m)
    path = tmp_path / f"h{suffix}"
    if suffix == ".npy":
        np.save(path, z)
    else:
        np.savetxt(path, z, delimiter=",")
    base = {"terrain": {"slope_deg": 8.0, "downhill_deg": -70.0}, "duration_s": 8.0,
            "sim": {"plant": "quasi_static"}}
    (plane,) = expand(base)
    (hmap,) = expand({**base, "terrain": {"kind": "heightmap", "heightmap_file": str(path),
                                          "origin_xy_m": [-1.0, -2.0], "cell_m": 0.1}})
    a, b = run_episode(plane.config), run_episode(hmap.config)
    assert_allclose(b.timeseries["y_m"], a.timeseries["y_m"], atol=1e-8)
    assert_allclose(b.timeseries["slip2"], a.timeseries["slip2"], atol=1e-8)


def test_an_unreadable_height_map_file_is_a_config_error(tmp_path):
    from slipctl.errors import ConfigError

    (spec,) = expand({"terrain": {"kind": "heightmap",
                                  "heightmap_file": str(tmp_path / "missing.npy")}})
    with pytest.raises(ConfigError, match="terrain.heightmap_file"):
        build_scenario(spec.config)


def test_the_simulators_solver_settings_are_the_shared_solvers_with_its_defaults():
    # Every setting of the shared force-balance solver can be set from the simulator's config,
    # starts at the solver's own default, and reaches the solver as given.
    from dataclasses import fields

    from slipctl.force_balance import BalanceSolverConfig

    assert EquilibriumConfig().solver_config() == BalanceSolverConfig()
    changed = {f.name: 2 * getattr(BalanceSolverConfig(), f.name)
               for f in fields(BalanceSolverConfig)}
    assert EquilibriumConfig(**changed).solver_config() == BalanceSolverConfig(**changed)
