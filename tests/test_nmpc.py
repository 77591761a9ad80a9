"""The NMPC controller: its model against the kinematics, its solvers, fallbacks and parameters."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from slipctl.controllers import NMPCController, NMPCOptions, NMPCWeights, SlipCompensationController
from slipctl.controllers.nmpc import NX, NXC, build_count
from slipctl.errors import ConfigError
from slipctl.kinematics import (
    rover_wheel_offsets,
    twist_from_wheel_velocities,
    wheel_slips,
    wheel_velocities_from_slips,
)
from slipctl.params import RoverParams, WheelParams
from slipctl.path import ArcPath, StraightPath
from slipctl.types import SlipState, VehicleState

ROVER = RoverParams.ishigami_testbed()
PATH = StraightPath((0.0, 0.0), 0.0, 3.0)
SLIP = SlipState(slip_ratio=[0.18, 0.17, 0.19, 0.18], slip_angle_rad=[-0.12, -0.11, -0.12, -0.13],
                 vehicle_slip_angle_rad=-0.2)
STATE = VehicleState(x_m=0.3, y_m=-0.02, yaw_rad=0.02, vx_mps=0.045, vy_mps=-0.005)
#: A time budget no solve reaches on a loaded machine: the tests do not depend on timing.
NO_BUDGET = 60.0


@pytest.fixture(scope="module")
def ipopt() -> NMPCController:
    return NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET))


@pytest.fixture(scope="module")
def fatrop() -> NMPCController:
    return NMPCController(ROVER, NMPCOptions(solver="fatrop", time_budget_s=NO_BUDGET))


@pytest.fixture(scope="module")
def rti() -> NMPCController:
    return NMPCController(ROVER, NMPCOptions(solver="sqp-rti", qp_solver="hpipm",
                                             time_budget_s=NO_BUDGET))


# --- the model ------------------------------------------------------------------------------


def test_predicted_twist_matches_the_kinematics_for_held_slip(ipopt: NMPCController) -> None:
    rng = np.random.default_rng(3)
    out = ipopt._pb.outputs
    offsets = rover_wheel_offsets(ROVER)
    r_s = ROVER.wheel.shearing_radius_m
    for _ in range(20):
        delta = rng.uniform(-1.2, 1.2, 4)
        omega = rng.uniform(0.2, 2.5, 4)
        s = rng.uniform(-0.4, 0.8, 4)
        beta = rng.uniform(-0.6, 0.6, 4)
        x = np.concatenate([[0.0, 0.01, 0.05], delta, np.zeros(8)])
        u = np.concatenate([np.zeros(4), omega])
        twist, res, beta0, _ = out(x, u, 0.0, s, beta)
        vbx, vby = wheel_velocities_from_slips(omega, s, beta, delta, r_s)
        vx, vy, w, resid = twist_from_wheel_velocities(vbx, vby, offsets)
        assert_allclose(np.array(twist).ravel(), [vx, vy, w], rtol=1e-12, atol=1e-14)
        assert_allclose(float(np.linalg.norm(np.array(res))), resid, rtol=1e-10, atol=1e-14)
        # Round trip: the slips of the predicted twist are the held ones where the wheels do
        # not fight (the residual is zero only for rigid motions; check the body slip angle).
        assert_allclose(float(beta0), math.atan2(vy, vx), atol=1e-12)


def test_rigid_translation_by_hand(ipopt: NMPCController) -> None:
    """All wheels steered to δ at one rate without slip: pure translation along δ at r_s ω."""
    r_s = ROVER.wheel.shearing_radius_m
    d, w = 0.3, 1.2
    x = np.concatenate([[0.0, 0.0, 0.0], np.full(4, d), np.zeros(8)])
    u = np.concatenate([np.zeros(4), np.full(4, w)])
    twist, res, beta0, p_dot = ipopt._pb.outputs(x, u, 0.0, np.zeros(4), np.zeros(4))
    assert_allclose(np.array(twist).ravel(), [r_s * w * math.cos(d), r_s * w * math.sin(d), 0.0],
                    atol=1e-14)
    assert float(np.linalg.norm(np.array(res))) < 1e-14
    assert_allclose(float(beta0), d, atol=1e-12)
    assert_allclose(float(p_dot), r_s * w * math.cos(d), atol=1e-14)
    # One Euler step of the error dynamics: l_e grows by v_y dt, θ_e stays, δ follows its rate.
    dt = ipopt.options.dt_s
    u2 = np.concatenate([[0.1, 0.0, 0.0, -0.1], np.full(4, w)])
    xn = np.array(ipopt._pb.F(x, u2, 0.0, np.zeros(4), np.zeros(4))).ravel()
    assert_allclose(xn[1], r_s * w * math.sin(d) * dt, atol=1e-14)
    assert_allclose(xn[2], 0.0, atol=1e-14)
    assert_allclose(xn[3:7], [d + 0.1 * dt, d, d, d - 0.1 * dt], atol=1e-14)
    assert_allclose(xn[NXC:], u2, atol=1e-14)  # the previous input is carried as a state


def test_curvature_turns_the_heading_error(ipopt: NMPCController) -> None:
    """On a left arc of curvature κ a rover driving straight falls behind: θ̇_e = −κ ṗ."""
    r_s = ROVER.wheel.shearing_radius_m
    w, kappa = 1.0, 2.0
    x = np.concatenate([[0.0, 0.0, 0.0], np.zeros(4), np.zeros(8)])
    u = np.concatenate([np.zeros(4), np.full(4, w)])
    xn = np.array(ipopt._pb.F(x, u, kappa, np.zeros(4), np.zeros(4))).ravel()
    dt = ipopt.options.dt_s
    assert_allclose(xn[0], r_s * w * dt, atol=1e-14)
    assert_allclose(xn[2], -kappa * r_s * w * dt, atol=1e-14)


# --- solving ----------------------------------------------------------------------------------


def test_solvers_agree_on_the_first_command(ipopt: NMPCController,
                                             fatrop: NMPCController) -> None:
    ipopt.reset()
    fatrop.reset()
    c1, i1 = ipopt.step(STATE, SLIP, PATH, 1.0)
    c2, i2 = fatrop.step(STATE, SLIP, PATH, 1.0)
    assert (i1.status, i2.status) == ("ok", "ok")
    assert not (i1.fallback or i2.fallback)
    assert_allclose(c1.steer_rad, c2.steer_rad, atol=1e-5)
    assert_allclose(c1.omega_radps, c2.omega_radps, atol=1e-5)


def test_rti_iterations_converge_to_the_full_solution(ipopt: NMPCController,
                                                      rti: NMPCController) -> None:
    """Real-time iterations repeated on one problem (each from the last iterate) reach IPOPT's
    optimum: the Gauss-Newton QP steps are steps of the same NLP."""
    ipopt.reset()
    ipopt.step(STATE, SLIP, PATH, 1.0)
    ref = ipopt.last_solution
    bounds = rti._bounds()
    lbx, ubx = bounds.lbx, bounds.ubx
    pb = rti._pb
    args = {"x0": np.zeros(pb.n_w) + 0.01, "p": ref["p"], "lbx": lbx, "ubx": ubx,
            "lbg": 0.0, "ubg": 0.0}
    first = None
    for _ in range(10):
        sol = pb.solver(**args)
        w = np.array(sol["x"]).ravel()
        if first is None:
            first = np.abs(w - ref["w"]).max()
        args.update(x0=sol["x"], lam_x0=sol["lam_x"], lam_g0=sol["lam_g"])
    assert np.abs(w - ref["w"]).max() < 1e-5 < first


def test_limits_hold_on_a_hard_case(fatrop: NMPCController) -> None:
    """Far off the path and turned away: steering within ±90°, rates within the rover's."""
    fatrop.reset()
    st = VehicleState(x_m=0.2, y_m=0.4, yaw_rad=1.2, vx_mps=0.04)
    prev = np.zeros(4)
    for k in range(6):
        cmd, info = fatrop.step(st, SLIP, PATH, 0.5 * k)
        assert np.all(np.abs(cmd.steer_rad) <= ROVER.steer_limit_rad + 1e-9)
        assert np.all(cmd.omega_radps >= -1e-9)
        assert np.all(cmd.omega_radps <= ROVER.omega_limit_radps + 1e-9)
        if not info.fallback:
            step = np.abs(cmd.steer_rad - prev)
            assert np.all(step <= ROVER.steer_rate_limit_radps * fatrop.options.dt_s + 1e-6)
        prev = cmd.steer_rad
        st = dataclasses.replace(st, steer_rad=cmd.steer_rad)


@pytest.mark.parametrize(("name", "value", "match"), [
    ("omega_max_radps", 10.0, r"NMPCOptions.omega_max_radps = 10 is out of range: must be in "
                              r"\(0, 3\], at most the rover's omega_limit_radps"),
    ("steer_rate_limit_radps", 2.0, r"NMPCOptions.steer_rate_limit_radps = 2 is out of range: "
                                    r"must be in \(0, 1.5\], at most the rover's "
                                    r"steer_rate_limit_radps"),
])
def test_limits_above_the_rovers_are_refused(name: str, value: float, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        NMPCController(ROVER, NMPCOptions(horizon=5, **{name: value}))


def test_limits_up_to_the_rovers_are_kept() -> None:
    c = NMPCController(ROVER, NMPCOptions(horizon=5, solver="ipopt", omega_max_radps=3.0,
                                          steer_rate_limit_radps=1.0, time_budget_s=NO_BUDGET))
    # The first stage's input bounds: |δ̇| ≤ 1 rad/s, 0 ≤ ω ≤ 3 rad/s.
    assert_allclose(c._bounds().ubx[NX:NX + 8], [1.0] * 4 + [3.0] * 4)
    # Options replaced after construction still cannot widen the rover's limits.
    c.options = dataclasses.replace(c.options, omega_max_radps=10.0, steer_rate_limit_radps=9.0)
    assert c._omega_max() == ROVER.omega_limit_radps
    assert_allclose(c._bounds().ubx[NX:NX + 8], [ROVER.steer_rate_limit_radps] * 4 + [3.0] * 4)


def test_options_the_problem_does_not_use_do_not_rebuild_it() -> None:
    """The cache key holds only what the built problem uses (a structure no other test builds:
    three stages of 0.31 s)."""
    def build(**kw: object) -> tuple[NMPCController, bool]:
        n = build_count()
        c = NMPCController(kw.pop("rover", ROVER),  # type: ignore[arg-type]
                           NMPCOptions(horizon=3, dt_s=0.31, **kw))  # type: ignore[arg-type]
        return c, build_count() > n

    fatrop, _ = build(solver="fatrop")
    # Unused: the QP solver of an interior-point solver; the wheel and the rover's mass, CG
    # height and limits in hold mode (it uses the wheel offsets and the shearing radius only).
    heavy = dataclasses.replace(ROVER, mass_kg=20.0, cg_height_m=0.2, omega_limit_radps=4.0)
    for kw in ({"qp_solver": "hpipm"}, {"wheel": WheelParams.ding_wh2()}, {"rover": heavy}):
        c, rebuilt = build(solver="fatrop", **kw)
        assert not rebuilt and c._pb is fatrop._pb, kw
    # Used: the iteration limit and tolerance of an interior-point solver.
    assert build(solver="fatrop", max_iter=7)[1]
    assert build(solver="fatrop", tol=1e-3)[1]
    # The real-time iteration runs one iteration whatever max_iter and tol say; its QP solver
    # is used.
    rti, _ = build(solver="sqp-rti", qp_solver="qrqp")
    c, rebuilt = build(solver="sqp-rti", qp_solver="qrqp", max_iter=7, tol=1e-3)
    assert not rebuilt and c._pb is rti._pb
    assert build(solver="sqp-rti", qp_solver="hpipm")[1]
    # The predict model uses the wheel.
    predict, _ = build(solver="ipopt", slip_mode="predict")
    c, rebuilt = build(solver="ipopt", slip_mode="predict", qp_solver="hpipm")
    assert not rebuilt and c._pb is predict._pb
    assert build(solver="ipopt", slip_mode="predict", wheel=WheelParams.ding_wh2())[1]


def test_steering_starts_from_the_measured_angles(fatrop: NMPCController) -> None:
    fatrop.reset()
    measured = np.array([0.5, -0.4, 0.3, -0.2])
    st = dataclasses.replace(STATE, steer_rad=measured)
    cmd, info = fatrop.step(st, SLIP, PATH, 1.0)
    assert info.status == "ok"
    x0 = fatrop.last_solution["x"][0]
    assert_allclose(x0[3:7], measured)
    # The first move is rate-limited from the measured angles, not from zero.
    assert np.all(np.abs(cmd.steer_rad - measured)
                  <= ROVER.steer_rate_limit_radps * fatrop.options.dt_s + 1e-6)


def test_weight_change_takes_effect_without_a_rebuild(fatrop: NMPCController) -> None:
    fatrop.reset()
    n_built = build_count()
    pb = fatrop._pb
    c1, _ = fatrop.step(STATE, SLIP, PATH, 1.0)
    old = fatrop.options.weights
    try:
        fatrop.with_weights(dataclasses.replace(old, speed=old.speed * 20.0, lateral=0.0))
        fatrop.reset()
        c2, i2 = fatrop.step(STATE, SLIP, PATH, 1.0)
    finally:
        fatrop.with_weights(old)
    assert i2.status == "ok"
    assert build_count() == n_built and fatrop._pb is pb
    assert not np.allclose(c1.omega_radps, c2.omega_radps, atol=1e-3)
    # Same structure, another controller: the same built problem.
    other = NMPCController(ROVER, NMPCOptions(solver="fatrop", weights=NMPCWeights(speed=1.0)))
    assert other._pb is pb and build_count() == n_built



def test_the_terminal_cost_is_computed_when_the_weights_change_not_inside_step(
        fatrop: NMPCController, monkeypatch: pytest.MonkeyPatch) -> None:
    # The terminal cost's LQR (python-control, imported on first use: 0.6-1.3 s) belongs to
    # construction and to with_weights; a step with unchanged weights must not compute it.
    calls = []
    pb = fatrop._pb
    inner = type(pb).terminal_weight

    def counting(self, weights, v_ref):  # noqa: ANN001, ANN202
        calls.append(tuple(weights))
        return inner(self, weights, v_ref)

    monkeypatch.setattr(type(pb), "terminal_weight", counting)
    c = NMPCController(ROVER, NMPCOptions(solver="fatrop", weights=NMPCWeights(lateral=123.0)))
    assert len(calls) == 1
    c.step(STATE, SLIP, PATH, 1.0)
    c.step(STATE, SLIP, PATH, 1.5)
    assert len(calls) == 1
    c.with_weights(NMPCWeights(lateral=7.0))
    assert len(calls) == 2
    c.step(STATE, SLIP, PATH, 2.0)
    assert len(calls) == 2
    # ... and what step uses is the LQR of the weights in force.
    assert_allclose(c._terminal_p, inner(pb, NMPCWeights(lateral=7.0).vector(),
                                         c.options.fallback_gains.v_d_mps))

def test_a_failed_terminal_weight_is_refused_at_construction_and_kept_inside_a_step(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import control

    c = NMPCController(ROVER, NMPCOptions(horizon=5, solver="ipopt", time_budget_s=NO_BUDGET))
    p0 = c._terminal_p.copy()
    weights = c.options.weights

    def fail(*args: object, **kwargs: object) -> None:
        raise ValueError("not stabilisable")

    monkeypatch.setattr(control, "dlqr", fail)
    with pytest.raises(ConfigError, match=r"NMPCOptions.weights: no LQR terminal weight for "
                                          r"NMPCWeights.lateral = 20000, heading = 400, .*"
                                          r"dlqr failed \(ValueError: not stabilisable\)"):
        NMPCController(ROVER, NMPCOptions(horizon=5, solver="ipopt"))
    with pytest.raises(ConfigError, match="NMPCOptions.weights: no LQR terminal weight"):
        c.with_weights(dataclasses.replace(weights, lateral=1e3))
    assert c.options.weights == weights and np.array_equal(c._terminal_p, p0)
    # Inside a step nothing raises: the terminal weight in use is kept, and the step says so.
    c.options = dataclasses.replace(c.options, weights=dataclasses.replace(weights, lateral=1e3))
    for k in range(2):
        cmd, info = c.step(STATE, SLIP, PATH, 1.0 + 0.5 * k)
        assert info.status == "degraded" and not info.fallback and cmd.is_finite()
        assert info.message.startswith("terminal weight of the earlier weights kept")
        assert "not stabilisable" in info.message
        assert c.last_stats["terminal_note"] == info.message
        assert np.array_equal(c._terminal_p, p0)
    monkeypatch.undo()
    c.with_weights(dataclasses.replace(weights, lateral=2e3))
    _, info = c.step(STATE, SLIP, PATH, 2.0)
    assert info.status == "ok" and c.last_stats["terminal_note"] == ""
    assert not np.allclose(c._terminal_p, p0)


def test_high_slip_slows_the_tracked_speed_instead_of_spinning_the_wheels() -> None:
    # On the path, held slip 0.7 on every wheel: tracking v_ref needs r_s ω = v_ref / 0.3; above
    # the slip limit the NMPC tracks v_ref (1 - s)/(1 - s_max) instead, at a rim speed of
    # v_ref / (1 - s_max).
    slip = SlipState(slip_ratio=np.full(4, 0.7), slip_angle_rad=np.zeros(4),
                     vehicle_slip_angle_rad=0.0)
    state = VehicleState(x_m=0.3, y_m=0.0, yaw_rad=0.0, vx_mps=0.015, vy_mps=0.0)
    fast = NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET,
                                             slow_on_slip=False, wheel_rate_cap=False))
    slow = NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET,
                                             wheel_rate_cap=False))
    r_s = ROVER.wheel.shearing_radius_m
    v_ref = slow.options.fallback_gains.v_d_mps
    for _ in range(8):  # a few steps, so the wheel-rate change cost has let the rates settle
        c_fast, i_fast = fast.step(state, slip, PATH, 1.0)
        c_slow, i_slow = slow.step(state, slip, PATH, 1.0)
    assert i_fast.status == i_slow.status == "ok"
    lo, _ = slow._pb.p_layout["v_ref"]
    assert slow.last_solution["p"][lo] == pytest.approx(v_ref * 0.3 / 0.6, rel=1e-12)
    assert fast.last_solution["p"][lo] == v_ref
    assert r_s * c_slow.omega_radps == pytest.approx(np.full(4, v_ref / 0.6), rel=0.02)
    assert r_s * c_fast.omega_radps == pytest.approx(np.full(4, v_ref / 0.3), rel=0.02)


def test_the_wheel_rate_cap_bounds_the_wheels_that_held_slip_would_spin() -> None:
    # Held slip 0.7, speed tracking unslowed: without the cap the NMPC asks for
    # r_s ω = v_ref / 0.3 (2.9 rad/s); with it each wheel stays at the rate that reaches v_ref
    # at the slip limit, v_ref / (r_s (1 - 0.4)) = 1.43 rad/s, rounded down to 0.01.
    slip = SlipState(slip_ratio=np.full(4, 0.7), slip_angle_rad=np.zeros(4),
                     vehicle_slip_angle_rad=0.0)
    state = VehicleState(x_m=0.3, y_m=0.0, yaw_rad=0.0, vx_mps=0.015, vy_mps=0.0)
    capped = NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET,
                                               slow_on_slip=False))
    free = NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET,
                                             slow_on_slip=False, wheel_rate_cap=False))
    r_s = ROVER.wheel.shearing_radius_m
    v_ref = capped.options.fallback_gains.v_d_mps
    cap = math.floor(100.0 * v_ref / (r_s * 0.6)) / 100.0
    for _ in range(8):
        c_cap, i_cap = capped.step(state, slip, PATH, 1.0)
        c_free, _ = free.step(state, slip, PATH, 1.0)
    assert i_cap.status == "ok"
    assert np.all(c_cap.omega_radps <= cap + 1e-6)
    assert c_cap.omega_radps == pytest.approx(np.full(4, cap), abs=0.01)
    assert np.all(c_free.omega_radps > 2.0 * cap * 0.95)
    # On an arc the outer wheels may turn faster: the cap follows the preview's curvature.
    arc = ArcPath.from_start((0.0, 0.0), 0.0, 0.4, 2.0)
    capped.reset()
    for _ in range(8):
        c_arc, _ = capped.step(VehicleState(x_m=0.0, y_m=0.0, yaw_rad=0.0, vx_mps=0.015),
                               slip, arc, 1.0)
    assert c_arc.omega_radps.max() > cap + 0.1
    # Without a slip limit there is nothing to cap.
    unlimited = NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET,
                                                  slow_on_slip=False, slip_max=1.0))
    for _ in range(8):
        c_unl, i_unl = unlimited.step(state, slip, PATH, 1.0)
    assert i_unl.status == "ok" and np.all(c_unl.omega_radps > 2.0 * cap * 0.95)


def test_slip_below_the_limit_keeps_the_reference_speed(fatrop: NMPCController) -> None:
    # SLIP's wheels slip 0.17-0.19 < 0.4: the option changes nothing, bit for bit.
    other = NMPCController(ROVER, NMPCOptions(solver="fatrop", time_budget_s=NO_BUDGET,
                                              slow_on_slip=False))
    fatrop.reset()
    c1, _ = fatrop.step(STATE, SLIP, PATH, 1.0)
    c2, _ = other.step(STATE, SLIP, PATH, 1.0)
    assert np.array_equal(c1.omega_radps, c2.omega_radps)
    assert np.array_equal(c1.steer_rad, c2.steer_rad)


# --- fallbacks ---------------------------------------------------------------------------------


def _law_command(state: VehicleState, slip: SlipState):  # noqa: ANN202
    law = SlipCompensationController(ROVER)
    return law.step(state, slip, PATH, 1.0)[0]


def test_solver_failure_gives_the_paper_law() -> None:
    c = NMPCController(ROVER, NMPCOptions(solver="ipopt", max_iter=1))
    cmd, info = c.step(STATE, SLIP, PATH, 1.0)
    assert info.fallback and info.status == "solver_failed"
    assert "Maximum_Iterations_Exceeded" in info.message
    law = _law_command(STATE, SLIP)
    assert_allclose(cmd.steer_rad, law.steer_rad)
    assert_allclose(cmd.omega_radps, law.omega_radps)


def test_a_plan_stopped_at_the_iteration_limit_is_used_when_nearly_feasible() -> None:
    """With ``suboptimal_tol`` a solve that stops at ``max_iter`` gives its own plan, reported as
    ``degraded`` with the violation, where by default (0) the step falls back to the law; a
    tolerance below that violation falls back too."""
    opts = NMPCOptions(solver="fatrop", max_iter=1, time_budget_s=NO_BUDGET)
    _, info = NMPCController(ROVER, opts).step(STATE, SLIP, PATH, 1.0)
    assert info.fallback and info.status == "solver_failed"
    c = NMPCController(ROVER, dataclasses.replace(opts, suboptimal_tol=1e-2))
    cmd, info = c.step(STATE, SLIP, PATH, 1.0)
    assert not info.fallback and info.status == "degraded"
    assert "iteration limit 1 reached" in info.message
    viol = float(info.message.rsplit("violated by ", 1)[1])
    assert 0.0 < viol <= 1e-2
    sol = c.last_solution
    bounds = c._pb.bounds(ROVER.steer_limit_rad, ROVER.steer_rate_limit_radps,
                          c._omega_max())
    assert c._pb.violation(sol["w"], sol["p"], bounds) == pytest.approx(viol, rel=0.06)
    # The command is the plan's, not the law's.
    assert np.max(np.abs(cmd.steer_rad - _law_command(STATE, SLIP).steer_rad)) > 1e-3
    strict = NMPCController(ROVER, dataclasses.replace(opts, suboptimal_tol=0.5 * viol))
    _, info = strict.step(STATE, SLIP, PATH, 1.0)
    assert info.fallback and info.status == "solver_failed"
    with pytest.raises(ConfigError, match="suboptimal_tol"):
        NMPCOptions(suboptimal_tol=-1e-3)


def test_the_violation_of_a_plan_is_its_largest_defect_or_bound_excess(
        fatrop: NMPCController) -> None:
    """``violation`` is ~0 at a converged solution; moving one stage's lateral offset by 1 cm
    opens the dynamics defects on either side of it by that much, and a variable bound moved
    0.05 past the solution's value is violated by that much."""
    fatrop.reset()
    _, info = fatrop.step(STATE, SLIP, PATH, 1.0)
    assert not info.fallback
    sol, pb = fatrop.last_solution, fatrop._pb
    bounds = pb.bounds(ROVER.steer_limit_rad, ROVER.steer_rate_limit_radps, fatrop._omega_max())
    w = np.array(sol["w"], dtype=float)
    assert pb.violation(w, sol["p"], bounds) < 1e-4
    k = 3 * pb.stride + 1  # stage 3's lateral offset l_e [m]
    moved = w.copy()
    moved[k] += 0.01
    assert pb.violation(moved, sol["p"], bounds) == pytest.approx(0.01, rel=0.05)
    lbx = bounds.lbx.copy()
    j = 5 * pb.stride + 4  # stage 5's second steering angle [rad]
    lbx[j] = w[j] + 0.05
    tighter = dataclasses.replace(bounds, lbx=lbx)
    assert pb.violation(w, sol["p"], tighter) == pytest.approx(0.05, rel=1e-9)


def test_after_a_stop_the_next_plan_starts_from_the_stop(fatrop: NMPCController) -> None:
    """A stop for an unusable state sends ω = 0 and holds the steering: the next solve's first
    stage carries that input (no steering rate, wheels at rest) as the previous one, and
    starts cold, not from the plan before the stop."""
    fatrop.reset()
    _, info = fatrop.step(STATE, SLIP, PATH, 1.0)
    assert not info.fallback and np.all(fatrop._u_prev[4:8] > 0.1)
    bad = dataclasses.replace(STATE, x_m=math.nan)
    cmd, info = fatrop.step(bad, SLIP, PATH, 1.5)
    assert info.status == "invalid_input" and np.all(cmd.omega_radps == 0.0)
    assert fatrop._w_prev is None
    _, info = fatrop.step(STATE, SLIP, PATH, 2.0)
    assert not info.fallback
    nxc = 7  # p, l_e, θ_e and the four steering angles; then the previous input (δ̇, ω)
    assert_allclose(fatrop.last_solution["w"][nxc:nxc + 8], 0.0, atol=1e-12)


def test_the_fallback_can_be_the_axle_mean_law() -> None:
    # SLIP's slip angles differ between the left and the right wheel of each axle, so the two
    # laws steer differently; the fallback is the one the options name.
    c = NMPCController(ROVER, NMPCOptions(solver="ipopt", max_iter=1,
                                          fallback_slip_angles="axle_mean"))
    cmd, info = c.step(STATE, SLIP, PATH, 1.0)
    assert info.fallback
    axle = SlipCompensationController(ROVER, slip_angles="axle_mean").step(STATE, SLIP, PATH,
                                                                           1.0)[0]
    assert_allclose(cmd.steer_rad, axle.steer_rad)
    assert np.max(np.abs(cmd.steer_rad - _law_command(STATE, SLIP).steer_rad)) > 1e-3
    with pytest.raises(ConfigError, match="fallback_slip_angles"):
        NMPCOptions(fallback_slip_angles="per_axle")


def test_fatrop_keeps_its_iteration_limit_and_tolerance_after_the_build() -> None:
    """FATROP ran every step on its own defaults once the build's throw-away solve had other
    finite bounds than the steps: an iteration limit of 1 did not make it fail, and a loose
    tolerance did not end it sooner."""
    c = NMPCController(ROVER, NMPCOptions(solver="fatrop", max_iter=1, time_budget_s=NO_BUDGET))
    _, info = c.step(STATE, SLIP, PATH, 1.0)
    assert info.fallback and info.status == "solver_failed"
    assert c.last_stats["iter_count"] <= 2 and not c.last_stats["success"]
    iterations = {}
    for tol in (1e-8, 1e-2):
        c = NMPCController(ROVER, NMPCOptions(solver="fatrop", tol=tol, time_budget_s=NO_BUDGET))
        _, info = c.step(STATE, SLIP, PATH, 1.0)
        assert not info.fallback
        iterations[tol] = c.last_stats["iter_count"]
    assert iterations[1e-2] < iterations[1e-8]


def test_the_default_tolerance_gives_the_tight_tolerance_commands(fatrop: NMPCController) -> None:
    """The default tolerance saves iterations, not accuracy: the first command is the one of a
    tolerance of 1e-8 to within 1e-5 rad of steering and 1e-5 rad/s of wheel rate."""
    tight = NMPCController(ROVER, dataclasses.replace(fatrop.options, tol=1e-8))
    fatrop.reset()
    c1, i1 = fatrop.step(STATE, SLIP, PATH, 1.0)
    loose_iterations = fatrop.last_stats["iter_count"]
    c2, i2 = tight.step(STATE, SLIP, PATH, 1.0)
    assert not (i1.fallback or i2.fallback)
    assert loose_iterations < tight.last_stats["iter_count"]
    assert_allclose(c1.steer_rad, c2.steer_rad, atol=1e-5, rtol=0)
    assert_allclose(c1.omega_radps, c2.omega_radps, atol=1e-5, rtol=0)


def test_blown_time_budget_gives_the_paper_law(fatrop: NMPCController) -> None:
    c = NMPCController(ROVER, dataclasses.replace(fatrop.options, time_budget_s=1e-9))
    cmd, info = c.step(STATE, SLIP, PATH, 1.0)
    assert info.fallback and info.status == "time_budget_exceeded"
    assert_allclose(cmd.steer_rad, _law_command(STATE, SLIP).steer_rad)


@pytest.mark.parametrize("where", ["state", "slip", "time"])
def test_nan_input_gives_a_fallback_command(fatrop: NMPCController, capfd: pytest.CaptureFixture,
                                            where: str) -> None:
    fatrop.reset()
    state, slip, t = STATE, SLIP, 1.0
    if where == "state":
        state = dataclasses.replace(STATE, y_m=math.nan)
    elif where == "slip":
        slip = dataclasses.replace(SLIP, slip_ratio=[0.1, math.nan, 0.1, 0.1])
    else:
        t = math.nan
    cmd, info = fatrop.step(state, slip, PATH, t)
    # A state or time it cannot use stops the rover; without a usable slip the paper's law
    # drives on zero slip (docs/design.md §14).
    assert info.fallback and info.status == ("fallback" if where == "slip" else "invalid_input")
    assert cmd.is_finite()
    if where != "slip":
        assert_allclose(cmd.omega_radps, 0.0)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_slip_doubted_on_some_wheels_holds_zero_there(fatrop: NMPCController) -> None:
    """An estimate invalid only because two wheels are in doubt: the NMPC still solves (no
    fallback, status degraded), holding zero slip on those wheels and the estimate on the
    others — the same command as for that substituted estimate given as valid."""
    doubted = dataclasses.replace(SLIP, valid=False, reason="wheel slip unknown: 2, 3",
                                  wheel_valid=[True, False, False, True])
    fatrop.reset()
    cmd, info = fatrop.step(STATE, doubted, PATH, 1.0)
    assert not info.fallback and info.status == "degraded", info.message
    assert "2, 3" in info.message
    keep = np.array([1.0, 0.0, 0.0, 1.0])
    substituted = SlipState(np.asarray(SLIP.slip_ratio) * keep,
                            np.asarray(SLIP.slip_angle_rad) * keep,
                            SLIP.vehicle_slip_angle_rad)
    fatrop.reset()
    ref, ref_info = fatrop.step(STATE, substituted, PATH, 1.0)
    assert ref_info.status == "ok"
    assert_allclose(cmd.steer_rad, ref.steer_rad, atol=1e-9)
    assert_allclose(cmd.omega_radps, ref.omega_radps, atol=1e-9)
    # The doubted wheels' own values are not used: the command differs from the full estimate.
    fatrop.reset()
    full, _ = fatrop.step(STATE, SLIP, PATH, 1.0)
    assert not np.allclose(full.steer_rad, cmd.steer_rad, atol=1e-4)


def test_slip_invalid_as_a_whole_gives_the_paper_law(fatrop: NMPCController) -> None:
    fatrop.reset()
    for wheel_valid in (None, [True] * 4):
        bad = dataclasses.replace(SLIP, valid=False, reason="filter restored",
                                  wheel_valid=wheel_valid)
        cmd, info = fatrop.step(STATE, bad, PATH, 1.0)
        assert info.fallback and info.status == "fallback"
        assert_allclose(cmd.steer_rad, _law_command(STATE, SlipState.zero()).steer_rad)


def test_fallback_is_the_law_stepped_at_every_step(fatrop: NMPCController) -> None:
    """At a fallback the NMPC returns the command of a law that was stepped at every step: its
    θ̇_e memory follows the steps the NMPC solved, so it differs from a law stepped only then."""
    fatrop.reset()
    law = SlipCompensationController(ROVER)
    invalid = dataclasses.replace(SLIP, valid=False, reason="filter restored")
    fallbacks = (3, 4, 7)
    for k in range(8):
        # A heading error that changes from step to step: θ̇_e is not zero.
        state = dataclasses.replace(STATE, x_m=0.3 + 0.02 * k, yaw_rad=0.02 + 0.01 * k * k)
        slip, t = (invalid if k in fallbacks else SLIP), 1.0 + 0.5 * k
        cmd, info = fatrop.step(state, slip, PATH, t)
        ref, _ = law.step(state, slip, PATH, t)
        if k not in fallbacks:
            assert info.status == "ok", info.message
            continue
        assert info.fallback and info.status == "fallback"
        assert np.array_equal(cmd.steer_rad, ref.steer_rad), k
        assert np.array_equal(cmd.omega_radps, ref.omega_radps), k
        once, _ = SlipCompensationController(ROVER).step(state, slip, PATH, t)
        assert not np.allclose(once.steer_rad, ref.steer_rad, atol=1e-6), k


class _FlakyPath:
    """A straight path whose ``point_at`` raises while ``fail`` is set (a map tile not loaded)."""

    def __init__(self) -> None:
        self.path, self.fail = PATH, False

    @property
    def length_m(self) -> float:
        return self.path.length_m

    def project(self, x_m: float, y_m: float):  # noqa: ANN201
        return self.path.project(x_m, y_m)

    def point_at(self, progress_m: float):  # noqa: ANN201
        if self.fail:
            raise RuntimeError("map tile not loaded")
        return self.path.point_at(progress_m)


def test_an_exception_in_the_step_gives_the_law_stepped_once_per_step() -> None:
    """The step fails after the law was owed it: the law still runs once at that time."""
    c = NMPCController(ROVER, NMPCOptions(horizon=10, time_budget_s=NO_BUDGET))
    law = SlipCompensationController(ROVER)
    path = _FlakyPath()
    for k in range(6):
        state = dataclasses.replace(STATE, x_m=0.3 + 0.02 * k, yaw_rad=0.02 + 0.01 * k * k)
        path.fail = k in (4, 5)
        cmd, info = c.step(state, SLIP, path, 1.0 + 0.5 * k)
        ref, _ = law.step(state, SLIP, PATH, 1.0 + 0.5 * k)
        if not path.fail:
            assert info.status == "ok", info.message
            continue
        assert info.status == "fallback" and info.fallback
        assert "RuntimeError: map tile not loaded" in info.message
        assert np.array_equal(cmd.steer_rad, ref.steer_rad), k
        assert np.array_equal(cmd.omega_radps, ref.omega_radps), k
        # Like every fallback, it breaks the warm start and becomes the last command.
        assert c._w_prev is None and c._lam_x is None and c._lam_g is None
        assert np.array_equal(c._last_steer, cmd.steer_rad)
    path.fail = False
    state = dataclasses.replace(STATE, x_m=0.42, yaw_rad=0.38)
    _, info = c.step(state, SLIP, path, 4.0)
    assert info.status == "ok", info.message


def test_steps_never_print(fatrop: NMPCController, rti: NMPCController,
                           capfd: pytest.CaptureFixture) -> None:
    for c in (fatrop, rti):
        c.reset()
        for k in range(3):
            c.step(STATE, SLIP, PATH, 1.0 + 0.5 * k)
    assert capfd.readouterr() == ("", "")


def test_nmpc_follows_an_arc_with_held_slip(fatrop: NMPCController) -> None:
    """A closed loop on the model itself (held slip = true slip): the rover converges to a left
    arc from an offset start, without fallbacks."""
    fatrop.reset()
    arc = ArcPath.from_start((0.0, 0.0), 0.0, 1.5, 2.0)
    offsets = rover_wheel_offsets(ROVER)
    r_s = ROVER.wheel.shearing_radius_m
    x, y, yaw, steer = 0.0, 0.03, 0.0, np.zeros(4)
    s_true, b_true = np.full(4, 0.15), np.full(4, -0.05)
    errs = []
    for k in range(40):
        st = VehicleState(x_m=x, y_m=y, yaw_rad=yaw, vx_mps=0.04, steer_rad=steer)
        cmd, info = fatrop.step(st, SlipState(s_true, b_true, 0.0), arc, 0.5 * k)
        assert not info.fallback, info.message
        steer = cmd.steer_rad
        vbx, vby = wheel_velocities_from_slips(cmd.omega_radps, s_true, b_true, steer, r_s)
        vx, vy, w, _ = twist_from_wheel_velocities(vbx, vby, offsets)
        for _ in range(5):
            x += 0.1 * (vx * math.cos(yaw) - vy * math.sin(yaw))
            y += 0.1 * (vx * math.sin(yaw) + vy * math.cos(yaw))
            yaw += 0.1 * w
        errs.append(abs(arc.project(x, y).l_e_m))
        # the slips of the simulated twist are the held ones (consistency of the model)
        s_chk, _, _ = wheel_slips(vx, vy, w, steer, cmd.omega_radps, offsets, r_s)
        assert np.all(np.isfinite(s_chk))
    assert errs[0] < 0.03 and max(errs[-10:]) < 0.005


def test_state_carries_the_previous_input() -> None:
    assert NX == NXC + 8


# --- the step's parameters, guesses and statuses ------------------------------------------------


def test_a_cold_start_guesses_straight_driving_at_the_reference_speed(
        fatrop: NMPCController) -> None:
    """Without a previous solution every stage starts at the current state, progress
    v_ref dt k, and wheel rates that reach v_ref at the estimate's mean slip."""
    fatrop.reset()
    x0 = np.concatenate([[0.0, 0.01, 0.02], np.full(4, 0.1), np.zeros(8)])
    v_ref, n, stride = 0.04, fatrop.options.horizon, fatrop._pb.stride
    w0, prog = fatrop._initial_guess(x0, v_ref, SLIP)
    assert_allclose(prog, v_ref * 0.5 * np.arange(n + 1), rtol=1e-12)
    omega = v_ref / (ROVER.wheel.shearing_radius_m * (1.0 - 0.18))
    assert_allclose(w0[NX + 4:NX + 8], omega, rtol=1e-12)
    assert_allclose(w0[0:NX], x0)
    assert_allclose(w0[n * stride:n * stride + 3], [v_ref * 0.5 * n, 0.01, 0.02], rtol=1e-12)


def test_a_warm_start_is_the_last_plan_shifted_by_one_stage(fatrop: NMPCController) -> None:
    """The guess is the last solution one stage on: its first state is the current one, its
    progress counts from the new first stage, and the last input and state are repeated."""
    fatrop.reset()
    _, info = fatrop.step(STATE, SLIP, PATH, 1.0)
    assert info.status == "ok"
    wp, n, stride = fatrop._w_prev.copy(), fatrop.options.horizon, fatrop._pb.stride
    x0 = np.concatenate([[0.0, -0.01, 0.03], np.full(4, -0.05), np.ones(8)])
    w0, prog = fatrop._initial_guess(x0, 0.04, SLIP)
    assert_allclose(w0[0:NX], x0)
    p_prev = wp[0:n * stride + 1:stride]
    assert_allclose(prog, np.concatenate([p_prev[1:], p_prev[-1:]]) - p_prev[1], atol=1e-15)
    assert prog[1] > 0.0
    # Beyond the progress, stages 1..N-2 are the old 2..N-1; the last input and the last state
    # are repeated.
    g, old = w0[:n * stride].reshape(n, stride), wp[:n * stride].reshape(n, stride)
    assert_allclose(g[1:n - 1, 1:], old[2:n, 1:])
    assert_allclose(g[n - 1, 1:NX], wp[n * stride + 1:])
    assert_allclose(g[n - 1, NX:], old[n - 1, NX:])
    assert_allclose(w0[n * stride + 1:], wp[n * stride + 1:])


def test_the_curvature_preview_ends_with_the_path(fatrop: NMPCController) -> None:
    """Stage k's curvature is the path's at the predicted progress s + v_ref dt k of a cold
    start, and zero from the path's end on."""
    arc = ArcPath.from_start((0.0, 0.0), 0.0, 1.5, 0.6)
    end = arc.point_at(0.3)
    state = VehicleState(x_m=end.x_m, y_m=end.y_m, yaw_rad=end.theta_d_rad, vx_mps=0.04)
    fatrop.reset()
    _, info = fatrop.step(state, SLIP, arc, 1.0)
    assert info.status == "ok"
    lo, _ = fatrop._pb.p_layout["stage"]
    n = fatrop.options.horizon
    kappa = fatrop.last_solution["p"][lo:lo + 15 * n:15]
    s_now = arc.project(state.x_m, state.y_m).progress_m
    ahead = s_now + fatrop.options.fallback_gains.v_d_mps * 0.5 * np.arange(n)
    assert_allclose(kappa, np.where(ahead < 0.6, 1.0 / 1.5, 0.0), rtol=1e-9)
    assert 0 < np.count_nonzero(kappa) < n


class _ScriptedSolver:
    """Stands for the built solver: returns ``w`` with the status given."""

    def __init__(self, w: np.ndarray, status: str, success: bool, iterations: int) -> None:
        self.w, self.status, self.success, self.iterations = w, status, success, iterations

    def __call__(self, **args: object) -> dict:
        import casadi as ca

        return {"x": ca.DM(self.w), "lam_x": ca.DM.zeros(len(self.w)),
                "lam_g": ca.DM.zeros(1)}

    def stats(self) -> dict:
        return {"return_status": self.status, "success": self.success,
                "iter_count": self.iterations}


def test_a_non_finite_solution_is_a_solver_failure(fatrop: NMPCController,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    pb = fatrop._pb
    monkeypatch.setattr(pb, "solver", _ScriptedSolver(np.full(pb.n_w, math.nan),
                                                      "Solve_Succeeded", True, 3))
    fatrop.reset()
    cmd, info = fatrop.step(STATE, SLIP, PATH, 1.0)
    assert info.fallback and info.status == "solver_failed"
    assert info.message == "non-finite solution (Solve_Succeeded)"
    assert_allclose(cmd.steer_rad, _law_command(STATE, SLIP).steer_rad)


def test_the_real_time_iteration_uses_a_solved_or_one_iteration_plan(
        rti: NMPCController, monkeypatch: pytest.MonkeyPatch) -> None:
    rti.reset()
    _, info = rti.step(STATE, SLIP, PATH, 1.0)
    assert info.status == "ok"
    w = rti.last_solution["w"].copy()
    pb = rti._pb
    for status, expected in (("Solve_Succeeded", "ok"), ("Maximum_Iterations_Exceeded", "ok"),
                             ("Search_Direction_Becomes_Too_Small", "solver_failed")):
        monkeypatch.setattr(pb, "solver", _ScriptedSolver(w, status, False, 1))
        rti.reset()
        cmd, info = rti.step(STATE, SLIP, PATH, 1.0)
        assert info.status == expected, status
        if expected == "ok":
            assert_allclose(cmd.omega_radps, w[NX + 4:NX + 8])


def test_the_time_budget_is_the_solve_time(fatrop: NMPCController,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A clock that moves 0.25 s between its readings: the solve takes 0.25 s, over a budget of
    0.2 s and within one of 0.25 s."""
    import types

    from slipctl.controllers import nmpc

    ticks = iter(0.25 * np.arange(1000))
    monkeypatch.setattr(nmpc, "time", types.SimpleNamespace(perf_counter=lambda: next(ticks)))
    for budget, status in ((0.2, "time_budget_exceeded"), (0.25, "ok"), (0.3, "ok")):
        c = NMPCController(ROVER, dataclasses.replace(fatrop.options, time_budget_s=budget))
        _, info = c.step(STATE, SLIP, PATH, 1.0)
        assert info.status == status, budget
        assert c.last_stats["solve_s"] == 0.25
        if info.fallback:
            assert info.message.startswith("solve took 250.0 ms > budget 200.0 ms")


def test_ipopt_at_its_iteration_limit_is_judged_by_the_violation() -> None:
    """IPOPT counts the iterations it ran: at max_iter = 1 it reports 1, and that plan is used
    when its violation is within ``suboptimal_tol``."""
    c = NMPCController(ROVER, NMPCOptions(solver="ipopt", max_iter=1, suboptimal_tol=0.5,
                                          time_budget_s=NO_BUDGET))
    _, info = c.step(STATE, SLIP, PATH, 1.0)
    assert c.last_stats["iter_count"] == 1 and not c.last_stats["success"]
    assert not info.fallback and info.status == "degraded", info.message
    assert "iteration limit 1 reached" in info.message


def test_the_wheel_rate_cap_is_that_of_the_nominal_speed_when_slip_slows_it() -> None:
    """Slip above the limit slows the tracked speed; the cap stays the rate that reaches the
    reference speed at the slip limit, which the slowed speed at the held slip needs."""
    slip = SlipState(slip_ratio=np.full(4, 0.7), slip_angle_rad=np.zeros(4),
                     vehicle_slip_angle_rad=0.0)
    state = VehicleState(x_m=0.3, y_m=0.0, yaw_rad=0.0, vx_mps=0.015, vy_mps=0.0)
    c = NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET))
    r_s = ROVER.wheel.shearing_radius_m
    v_ref = c.options.fallback_gains.v_d_mps
    cap = math.floor(100.0 * v_ref / (r_s * 0.6)) / 100.0
    for _ in range(8):
        cmd, info = c.step(state, slip, PATH, 1.0)
    assert info.status == "ok"
    ubx = c._last_args["ubx"]
    assert_allclose(ubx[NX + 4:NX + 8], cap)
    assert cmd.omega_radps == pytest.approx(np.full(4, v_ref / (r_s * 0.6)), abs=0.02)


def test_after_a_fallback_the_previous_input_is_the_laws_command(fatrop: NMPCController) -> None:
    """The input-change costs of the next solve start from what was sent: the law's wheel
    rates and no steering rate."""
    fatrop.reset()
    invalid = dataclasses.replace(SLIP, valid=False, reason="filter restored")
    cmd, info = fatrop.step(STATE, invalid, PATH, 1.0)
    assert info.fallback
    _, info = fatrop.step(STATE, SLIP, PATH, 1.5)
    assert info.status == "ok"
    x0 = fatrop.last_solution["p"][0:NX]
    assert_allclose(x0[NXC:], np.concatenate([np.zeros(4), cmd.omega_radps]))
    assert np.all(cmd.omega_radps > 0.5)


def test_measured_steering_beyond_the_limit_starts_the_plan_at_the_limit(
        fatrop: NMPCController) -> None:
    lim = ROVER.steer_limit_rad
    fatrop.reset()
    measured = np.array([lim + 0.2, -lim - 0.1, 0.3, -0.2])
    _, info = fatrop.step(dataclasses.replace(STATE, steer_rad=measured), SLIP, PATH, 1.0)
    assert info.status == "ok", info.message
    assert_allclose(fatrop.last_solution["x"][0][3:7], [lim, -lim, 0.3, -0.2])


def test_the_terminal_reference_steers_against_the_held_slip_angles(
        fatrop: NMPCController) -> None:
    """The terminal cost is on (l_e, θ_e, δ) against (0, 0, −β): the steering that cancels the
    held slip angles (docs/design.md §10.3)."""
    fatrop.reset()
    fatrop.step(STATE, SLIP, PATH, 1.0)
    lo, hi = fatrop._pb.p_layout["terminal_ref"]
    assert_allclose(fatrop.last_solution["p"][lo:hi],
                    np.concatenate([[0.0, 0.0], -np.asarray(SLIP.slip_angle_rad)]))


def test_the_terminal_weight_solves_the_riccati_equation_of_the_stage_weights(
        fatrop: NMPCController) -> None:
    """P solves the discrete algebraic Riccati equation of the linearised (l_e, θ_e, δ) dynamics
    at v_ref with Q = dt diag(lateral, heading, 1e-3 × 4) and
    R = dt diag((steer_rate + steer_rate_change) × 4, omega_change × 4)."""
    w = NMPCWeights(lateral=3.0e3, heading=50.0, steer_rate=0.5, steer_rate_change=1.5,
                    omega_change=4.0)
    pb, dt, v_ref = fatrop._pb, fatrop.options.dt_s, 0.04
    p = pb.terminal_weight(w.vector(), v_ref)
    x_nom = np.zeros(NX)
    u_nom = np.concatenate([np.zeros(4), np.full(4, v_ref / ROVER.wheel.shearing_radius_m)])
    a, b = (np.array(m) for m in pb._lin(x_nom, u_nom))
    a, b = a[1:NXC, 1:NXC], b[1:NXC, :]
    q = dt * np.diag([3.0e3, 50.0, 1e-3, 1e-3, 1e-3, 1e-3])
    r = dt * np.diag([2.0] * 4 + [4.0] * 4)
    gain = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    assert_allclose(q + a.T @ p @ a - a.T @ p @ b @ gain, p, rtol=1e-8, atol=1e-8)


def test_an_unusable_input_restarts_the_fallback_law(fatrop: NMPCController) -> None:
    """A stop for an unusable state breaks the law's memory: the first fallback after it is the
    command of a law that starts there (θ̇_e = 0), not of one carried over the stop."""
    fatrop.reset()
    invalid = dataclasses.replace(SLIP, valid=False, reason="filter restored")
    for k in range(2):
        state = dataclasses.replace(STATE, x_m=0.3 + 0.02 * k, yaw_rad=0.02 + 0.03 * k)
        _, info = fatrop.step(state, SLIP, PATH, 1.0 + 0.5 * k)
        assert info.status == "ok"
    _, info = fatrop.step(dataclasses.replace(STATE, y_m=math.nan), SLIP, PATH, 2.0)
    assert info.status == "invalid_input"
    state = dataclasses.replace(STATE, x_m=0.36, yaw_rad=0.15)
    cmd, info = fatrop.step(state, invalid, PATH, 2.5)
    assert info.status == "fallback"
    fresh, _ = SlipCompensationController(ROVER).step(state, invalid, PATH, 2.5)
    assert np.array_equal(cmd.steer_rad, fresh.steer_rad)


def test_the_reference_speed_option_replaces_the_laws_speed(fatrop: NMPCController) -> None:
    c = NMPCController(ROVER, dataclasses.replace(fatrop.options, v_ref_mps=0.03))
    assert c._pb is fatrop._pb
    _, info = c.step(STATE, SLIP, PATH, 1.0)
    assert info.status == "ok"
    lo, _ = c._pb.p_layout["v_ref"]
    assert c.last_solution["p"][lo] == 0.03
    assert c._terminal_key[-1] == 0.03
    assert_allclose(c._terminal_p, c._pb.terminal_weight(c.options.weights.vector(), 0.03))


def test_ipopt_is_warm_started_with_the_shifted_multipliers_and_fatrop_is_not(
        ipopt: NMPCController, fatrop: NMPCController) -> None:
    ipopt.reset()
    ipopt.step(STATE, SLIP, PATH, 1.0)
    assert "lam_x0" not in ipopt._last_args
    lam_g = ipopt._lam_g.copy()
    ipopt.step(STATE, SLIP, PATH, 1.5)
    pb = ipopt._pb
    assert len(ipopt._last_args["lam_x0"]) == pb.n_w
    # Hold mode: stage 0's rows are its gap and the initial state, stage k's its gap.
    new = ipopt._last_args["lam_g0"]
    assert len(new) == pb.n_g
    assert_allclose(new[:NX], lam_g[2 * NX:3 * NX])
    assert_allclose(new[NX:2 * NX], lam_g[NX:2 * NX])
    fatrop.reset()
    for t in (1.0, 1.5):
        fatrop.step(STATE, SLIP, PATH, t)
        assert "lam_x0" not in fatrop._last_args and "lam_g0" not in fatrop._last_args
