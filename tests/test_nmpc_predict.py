"""Slip prediction of the NMPC: the smooth force model and the predicted steady slips."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from slipctl.controllers import NMPCController, NMPCOptions
from slipctl.controllers.nmpc import NX, predict_steady_slip
from slipctl.errors import ConfigError
from slipctl.force_balance import ExactForces, steady_slip
from slipctl.kinematics import rover_wheel_offsets, wheel_slips
from slipctl.params import RoverParams, SoilParams
from slipctl.path import StraightPath
from slipctl.smooth_forces import smooth_force_model
from slipctl.terramechanics import ContactModel, forces_at_load
from slipctl.types import SlipState, VehicleState

ROVER = RoverParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_testbed()


@pytest.fixture(scope="module")
def model():  # noqa: ANN201
    return smooth_force_model(ROVER.wheel, SOIL)


def test_smooth_forces_match_the_exact_model(model) -> None:  # noqa: ANN001
    """Its stated error holds on fresh points, and the stated error is small."""
    rng = np.random.default_rng(7)
    w = rng.uniform(10.0, 70.0, 500)
    s = rng.uniform(-0.4, 0.85, 500)
    b = rng.uniform(-1.0, 1.0, 500)
    exact = forces_at_load(w, s, b, ROVER.wheel, SOIL)
    dp, lat = model.forces(w, s, b)
    assert np.max(np.abs(dp - exact.drawbar_pull_N) / w) <= 1.5 * model.max_error["drawbar_pull"]
    assert np.max(np.abs(lat - exact.lateral_N) / w) <= 1.5 * model.max_error["lateral"]
    assert model.max_error["drawbar_pull"] < 0.01 and model.max_error["lateral"] < 0.015


def test_smooth_forces_evaluate_in_sx_with_gradients(model) -> None:  # noqa: ANN001
    w, s, b = ca.SX.sym("w"), ca.SX.sym("s"), ca.SX.sym("b")
    dp, lat = model.forces(w, s, b)
    f = ca.Function("f", [w, s, b], [dp, lat, ca.jacobian(ca.vertcat(dp, lat),
                                                           ca.vertcat(s, b))])
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = (rng.uniform(10, 70), rng.uniform(-0.4, 0.85), rng.uniform(-0.9, 0.9))
        d, y, jac = (np.array(v) for v in f(*x))
        nd, ny = model.forces(*x)
        np.testing.assert_allclose([d.item(), y.item()], [nd, ny], rtol=1e-10)
        assert jac[0, 0] != 0.0 and jac[1, 1] != 0.0  # DP rises with s, F_y responds to β
    # Beyond the fitted slip range the gradient is small but not zero (no clamping).
    jac = np.array(f(30.0, 0.99, 0.0)[2])
    assert jac[0, 0] != 0.0
    # Finite differences of the NumPy form agree with the SX Jacobian.
    x0, h = (30.0, 0.2, 0.1), 1e-6
    fd = (model.forces(30.0, 0.2 + h, 0.1)[0] - model.forces(30.0, 0.2 - h, 0.1)[0]) / (2 * h)
    np.testing.assert_allclose(float(np.array(f(*x0)[2])[0, 0]), fd, rtol=1e-5)


@pytest.mark.parametrize("slope_deg, downhill_body_deg, steer, omega", [
    (0.0, 0.0, 0.0, 0.9),          # flat ground, straight
    (10.0, -90.0, 0.0, 0.9),       # the paper's side slope, no control
    (10.0, -90.0, -0.2, 0.9),      # steered toward... downhill side by 0.2 rad
    (7.5, -90.0, 0.25, 1.2),       # steered uphill
    (10.0, 180.0, 0.0, 0.9),       # climbing straight up
])
def test_predicted_slip_matches_the_simulator_steady_state(slope_deg: float,
                                                           downhill_body_deg: float,
                                                           steer: float, omega: float) -> None:
    ref = steady_slip(ROVER, SOIL, math.radians(slope_deg), math.radians(downhill_body_deg),
                      steer, omega)
    s, beta, twist = predict_steady_slip(ROVER, SOIL, math.radians(slope_deg),
                                         math.radians(downhill_body_deg), steer, omega)
    assert not ref.traction_lost
    np.testing.assert_allclose(s, ref.slip_ratio, atol=0.02)
    np.testing.assert_allclose(beta, ref.slip_angle_rad, atol=math.radians(1.0))
    np.testing.assert_allclose(twist[:2], [ref.vx_mps, ref.vy_mps], atol=0.02 * ref.vx_mps)


def test_predict_mode_steps_and_its_twist_balances() -> None:
    c = NMPCController(ROVER, NMPCOptions(slip_mode="predict", solver="ipopt", horizon=6,
                                          slope_deg=10.0, downhill_deg=-90.0,
                                          time_budget_s=5.0))
    path = StraightPath((0.0, 0.0), 0.0, 3.0)
    slip = SlipState(np.full(4, 0.2), np.full(4, -0.1), -0.1)
    cmd, info = c.step(VehicleState(0.2, -0.01, 0.0, 0.04, -0.004), slip, path, 1.0)
    assert info.status == "ok", info.message
    # The first stage's twist is the steady balance for its steering and wheel rates.
    u0, x0 = c.last_solution["u"][0], c.last_solution["x"][0]
    s, beta, twist = predict_steady_slip(ROVER, SOIL, math.radians(10.0), math.radians(-90.0),
                                         x0[3:7], u0[4:8], twist_guess=u0[9:12])
    np.testing.assert_allclose(u0[9:12], twist, atol=1e-6)


def test_predict_mode_starts_from_rest() -> None:
    # A rover at rest: a twist of zero has no slip angles, and the solver used to stop at its
    # first iteration on their NaN derivatives, handing every first step to the fallback law.
    c = NMPCController(ROVER, NMPCOptions(slip_mode="predict", solver="ipopt", horizon=6,
                                          slope_deg=10.0, downhill_deg=-90.0,
                                          time_budget_s=5.0))
    path = StraightPath((0.0, 0.0), 0.0, 3.0)
    cmd, info = c.step(VehicleState(0.0, 0.0, 0.0, steer_rad=np.zeros(4)), SlipState.zero(),
                       path, 0.0)
    assert info.status == "ok" and not info.fallback, info.message
    assert np.all(cmd.omega_radps > 0.5)


COMBINED = ContactModel(combined_slip=True, bulldozing=True)


@pytest.fixture(scope="module")
def combined_model():  # noqa: ANN201
    return smooth_force_model(ROVER.wheel, SOIL, contact=COMBINED)


def test_smooth_forces_of_combined_slip_match_the_exact_model(combined_model) -> None:  # noqa: ANN001
    rng = np.random.default_rng(8)
    w = rng.uniform(10.0, 70.0, 500)
    s = rng.uniform(-0.4, 0.85, 500)
    b = rng.uniform(-1.0, 1.0, 500)
    exact = forces_at_load(w, s, b, ROVER.wheel, SOIL, contact=COMBINED)
    dp, lat = combined_model.forces(w, s, b)
    m = combined_model.max_error
    assert np.max(np.abs(dp - exact.drawbar_pull_N) / w) <= 1.5 * m["drawbar_pull"]
    assert np.max(np.abs(lat - exact.lateral_N) / w) <= 1.5 * m["lateral"]
    assert m["drawbar_pull"] < 0.01 and m["lateral"] < 0.015


def test_under_combined_slip_the_drawbar_pull_falls_with_the_slip_angle(model,  # noqa: ANN001
                                                                        combined_model) -> None:  # noqa: ANN001
    # At slip 0.3 and 30 N: the exact combined contact loses drawbar pull as |β| grows, and so
    # does its smooth form (even in β); the contact of [D] alone keeps it, exactly.
    betas = np.radians([0.0, 15.0, 30.0, -30.0])
    exact = forces_at_load(30.0, 0.3, betas, ROVER.wheel, SOIL, contact=COMBINED).drawbar_pull_N
    smooth = combined_model.forces(30.0, 0.3, betas)[0]
    assert exact[0] > exact[1] > exact[2] and smooth[0] > smooth[1] > smooth[2]
    assert smooth[2] == pytest.approx(smooth[3], rel=1e-12)
    np.testing.assert_allclose(smooth, exact, atol=0.01 * 30.0)
    plain = model.forces(30.0, 0.3, betas)[0]
    assert np.all(plain == plain[0])


@pytest.mark.parametrize("slope_deg, steer_deg", [(10.0, 10.0), (15.0, 20.0), (20.0, 10.0)])
def test_predicted_slip_with_combined_slip_matches_the_plants_steady_state(
        slope_deg: float, steer_deg: float) -> None:
    # All wheels steered uphill against the sideslip, at the plant's contact: the predicted
    # steady slips are the exact force balance's (on 20° the slip climbs from 0.29 to 0.45 for
    # 10° of steering while the rover still slides 27° downhill).
    steer, omega = np.full(4, math.radians(steer_deg)), np.full(4, 0.9)
    ref = steady_slip(ROVER, SOIL, math.radians(slope_deg), math.radians(-90.0), steer, omega,
                      forces=ExactForces(COMBINED))
    s, beta, twist = predict_steady_slip(ROVER, SOIL, math.radians(slope_deg),
                                         math.radians(-90.0), steer, omega, contact=COMBINED)
    assert not ref.traction_lost
    np.testing.assert_allclose(s, ref.slip_ratio, atol=0.01)
    np.testing.assert_allclose(beta, ref.slip_angle_rad, atol=math.radians(0.5))


def test_fatrop_is_refused_for_the_predict_problem() -> None:
    """FATROP did not return from some solves of the predict problem; a controller that can hang
    in its loop is refused when it is configured, with the way out."""
    with pytest.raises(ConfigError, match=r"NMPCOptions\.solver = 'fatrop'.*'predict'.*'ipopt'"):
        NMPCOptions(solver="fatrop", slip_mode="predict")
    NMPCOptions(solver="ipopt", slip_mode="predict")
    NMPCOptions(solver="fatrop", slip_mode="hold")


def test_the_contact_options_are_checked() -> None:
    for name in ("combined_slip", "bulldozing"):
        with pytest.raises(ConfigError, match=name):
            NMPCOptions(**{name: 1})


def test_the_contact_reaches_the_predict_model_from_a_config() -> None:
    from experiments.config import expand
    from experiments.scenario import build_nmpc_options

    (spec,) = expand({"controller": {"kind": "nmpc", "nmpc": {
        "slip_mode": "predict", "solver": "ipopt", "horizon": 4, "combined_slip": True}}})
    o = build_nmpc_options(spec.config)
    assert o.combined_slip and not o.bulldozing
    c = NMPCController(ROVER, o)
    assert c._pb.force_model.contact == ContactModel(combined_slip=True)


def _predict_controller(**weights: float) -> NMPCController:
    from slipctl.controllers import NMPCWeights

    return NMPCController(ROVER, NMPCOptions(slip_mode="predict", solver="ipopt", horizon=6,
                                             slope_deg=10.0, downhill_deg=-90.0,
                                             weights=NMPCWeights(**weights), time_budget_s=60.0))


def test_the_terminal_weight_is_the_kinematic_lqr_in_both_slip_modes() -> None:
    """P is the LQR of the kinematic model at zero slip driving straight at v_ref (§10.3): not
    zero in predict mode, and the same as in hold mode for the same weights."""
    for integrator in ("euler", "rk4"):
        hold = NMPCController(ROVER, NMPCOptions(slip_mode="hold", solver="ipopt", horizon=6,
                                                 integrator=integrator))
        predict = NMPCController(ROVER, NMPCOptions(slip_mode="predict", solver="ipopt",
                                                    horizon=6, integrator=integrator))
        p_hold, p_predict = hold._terminal_p, predict._terminal_p
        assert np.all(np.diag(p_hold) > 0.0)
        np.testing.assert_allclose(p_predict, p_hold, rtol=1e-12, atol=0.0)
        np.testing.assert_allclose(p_predict, p_predict.T, rtol=1e-9)
        assert np.all(np.linalg.eigvalsh(p_predict) > 0.0)


def test_the_terminal_weight_changes_the_predict_solution() -> None:
    path = StraightPath((0.0, 0.0), 0.0, 3.0)
    slip = SlipState(np.full(4, 0.2), np.full(4, -0.1), -0.1)
    state = VehicleState(0.2, -0.03, 0.08, 0.04, -0.004)
    costs, commands = [], []
    for terminal in (0.0, 1.0, 100.0):
        c = _predict_controller(terminal=terminal)
        cmd, info = c.step(state, slip, path, 1.0)
        assert info.status == "ok", info.message
        # e_N' P e_N of the plan: (l_e, θ_e, δ) at the horizon's end against the steering
        # that cancels the held slip angles (§10.3); P is the same for the three.
        e = c.last_solution["x"][-1][1:7] - np.concatenate([[0.0, 0.0], -slip.slip_angle_rad])
        costs.append(float(e @ c._terminal_p @ e))
        commands.append(np.concatenate([cmd.steer_rad, cmd.omega_radps]))
    # A heavier terminal weight plans an end state of lower terminal cost, and another command.
    assert costs[0] > costs[1] > costs[2], costs
    assert not np.allclose(commands[0], commands[2], atol=1e-4)


def _predict_at_10deg(**kw: object) -> NMPCController:
    """The predict structure of the tests above (built once per process)."""
    return NMPCController(ROVER, NMPCOptions(slip_mode="predict", solver="ipopt", horizon=6,
                                             slope_deg=10.0, downhill_deg=-90.0,
                                             time_budget_s=5.0, **kw))  # type: ignore[arg-type]


def test_predicted_slip_above_the_soft_bound_is_paid_by_the_slack() -> None:
    """With a slip limit below the slope's steady slip the plan keeps its slip and pays for the
    excess: each stage's slack σ_k is the excess of its largest predicted slip over s_max."""
    c = _predict_at_10deg(slip_max=0.05)
    path = StraightPath((0.0, 0.0), 0.0, 3.0)
    slip = SlipState(np.full(4, 0.2), np.full(4, -0.1), -0.1)
    _, info = c.step(VehicleState(0.2, -0.01, 0.0, 0.04, -0.004), slip, path, 1.0)
    assert info.status == "ok", info.message
    x, u = c.last_solution["x"], c.last_solution["u"]
    offsets, r_s = rover_wheel_offsets(ROVER), ROVER.wheel.shearing_radius_m
    excess = []
    for k in range(6):
        s, _, _ = wheel_slips(u[k][9], u[k][10], u[k][11], x[k][3:7], u[k][4:8], offsets, r_s)
        excess.append(float(np.max(np.asarray(s, float))) - 0.05)
    sigma = u[:, 8]
    assert np.all(np.array(excess) > 0.02)
    np.testing.assert_allclose(sigma, excess, atol=1e-4)


def test_the_predict_mode_is_not_wheel_rate_capped() -> None:
    """The cap is for held slip; the predict model's slip grows with the wheel rate itself: its
    bound stays the rover's limit, whatever the estimate's slip."""
    c = _predict_at_10deg()
    path = StraightPath((0.0, 0.0), 0.0, 3.0)
    slip = SlipState(np.full(4, 0.7), np.zeros(4), 0.0)
    c.step(VehicleState(0.2, 0.0, 0.0, 0.02), slip, path, 1.0)
    np.testing.assert_array_equal(c._last_args["ubx"][NX + 4:NX + 8],
                                  np.full(4, ROVER.omega_limit_radps))


def test_the_stage_headings_follow_the_heading_errors_of_the_shifted_plan() -> None:
    """Stage k's heading is the path's direction at the predicted progress plus the heading
    error the last plan predicted one stage further on; stage 0's is the measured yaw."""
    c = _predict_at_10deg()
    stride = c._pb.stride
    w = np.zeros(c._pb.n_w)
    w[2:7 * stride + 3:stride] = 0.01 * np.arange(7)  # θ_e of stage k: 0.01 k
    c._w_prev = w
    path = StraightPath((0.0, 0.0), 0.3, 3.0)
    state = VehicleState(0.0, 0.0, 0.25, 0.04)
    out = c._predicted_headings(state, 0.3, -0.05, 0.02 * np.arange(7), path, 0.1)
    np.testing.assert_allclose(out[1:], 0.3 + 0.01 * np.arange(2, 7), rtol=1e-12)
    assert out[0] == 0.25
    c._w_prev = None
    out = c._predicted_headings(state, 0.3, -0.05, 0.02 * np.arange(7), path, 0.1)
    np.testing.assert_allclose(out[1:], 0.25, rtol=1e-12)


def test_shifted_multipliers_move_each_stage_block_one_stage_on() -> None:
    """The constraint multipliers of predict mode come in stage blocks — stage 0: gap, initial
    state, balance (3), slip (4); stage k: gap, balance, slip. Shifted, stage 0 takes stage 1's
    gap, balance and slip rows and keeps its initial-state rows, stage k takes stage k+1's, and
    the last stage's block is repeated."""
    c = _predict_at_10deg()
    pb = c._pb
    c._lam_x, c._lam_g = np.zeros(pb.n_w), np.arange(pb.n_g, dtype=float)
    c._shift_duals()
    first, other = 2 * NX + 7, NX + 7
    blocks = [np.arange(first + (k - 1) * other, first + k * other) for k in range(1, 6)]
    expected = np.concatenate([blocks[0][:NX], np.arange(NX, 2 * NX), blocks[0][NX:],
                               *blocks[1:], blocks[-1]])
    assert len(c._lam_g) == pb.n_g
    np.testing.assert_array_equal(c._lam_g, expected)
