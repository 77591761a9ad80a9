"""Four-wheel kinematics [I eqs 1, 4, 7–8, 15] and the slip-compensated inverse kinematics."""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from slipctl import kinematics as kin

L, D = 0.22, 0.15
OFF = kin.wheel_offsets(L, D)
speeds = st.floats(-0.3, 0.3)
rates = st.floats(-1.0, 1.0)
angles = st.floats(-1.5, 1.5)


def test_wheel_offsets_follow_the_paper_numbering():
    # 1 front-left, 2 rear-left, 3 rear-right, 4 front-right [I eqs 7-8].
    assert_allclose(OFF, [[L, D], [-L, D], [-L, -D], [L, -D]])


def test_wheel_velocities_hand_case():
    # v = (0.05, 0), ω = 0.1: wheel 1 at (0.22, 0.15) moves at (0.05 - 0.1*0.15, 0.1*0.22).
    vx, vy = kin.wheel_velocities(0.05, 0.0, 0.1, OFF)
    assert_allclose(vx, [0.035, 0.035, 0.065, 0.065], atol=1e-15)
    assert_allclose(vy, [0.022, -0.022, -0.022, 0.022], atol=1e-15)


@given(speeds, speeds, rates)
def test_least_squares_twist_recovers_a_rigid_motion(vx, vy, w):
    bx, by = kin.wheel_velocities(vx, vy, w, OFF)
    tx, ty, tw, res = kin.twist_from_wheel_velocities(bx, by, OFF)
    assert_allclose([tx, ty, tw], [vx, vy, w], atol=1e-12)
    assert res < 1e-12


def test_least_squares_twist_matches_lstsq_for_fighting_wheels():
    rng = np.random.default_rng(3)
    bx, by = rng.normal(size=4), rng.normal(size=4)
    a = kin.twist_matrix(OFF)
    sol, *_ = np.linalg.lstsq(a, np.concatenate([bx, by]), rcond=None)
    tx, ty, tw, res = kin.twist_from_wheel_velocities(bx, by, OFF)
    assert_allclose([tx, ty, tw], sol, atol=1e-12)
    assert_allclose(res, np.linalg.norm(a @ sol - np.concatenate([bx, by])), atol=1e-12)
    assert res > 0.1


def test_twist_is_vectorised_over_leading_axes():
    vx = np.array([[0.1, 0.2], [0.0, -0.1]])
    bx, by = kin.wheel_velocities(vx, 0.0 * vx, 0.5 + 0.0 * vx, OFF)
    assert bx.shape == (2, 2, 4)
    tx, _, tw, _ = kin.twist_from_wheel_velocities(bx, by, OFF)
    assert_allclose(tx, vx, atol=1e-12)
    assert_allclose(tw, 0.5, atol=1e-12)


def test_wheel_frame_rotation_hand_case_and_inverse():
    # A wheel steered 90° left sees the body's forward motion as sliding to its right.
    lo, la = kin.to_wheel_frame(np.array([1.0]), np.array([0.0]), np.array([math.pi / 2]))
    assert_allclose([lo[0], la[0]], [0.0, -1.0], atol=1e-15)
    rng = np.random.default_rng(0)
    bx, by, d = rng.normal(size=(3, 4))
    assert_allclose(kin.from_wheel_frame(*kin.to_wheel_frame(bx, by, d), d), (bx, by), atol=1e-14)


@pytest.mark.parametrize(("v_long", "v_lat", "deg"), [
    (1.0, 1.0, 45.0), (1.0, -1.0, -45.0), (-1.0, 1.0, -45.0), (0.0, 1.0, 90.0), (2.0, 0.0, 0.0)])
def test_slip_angle_is_atan_of_the_velocity_ratio(v_long, v_lat, deg):
    # β = atan(v_y / v_x) [I eqs 1, 4], also for backward motion.
    assert_allclose(math.degrees(kin.slip_angle(v_long, v_lat)), deg, atol=1e-12)


def test_a_casadi_slip_angle_is_differentiable_at_rest_and_the_same_angle_elsewhere():
    # atan2's derivative is 0/0 at (0, 0); asked for, the angle of a velocity below a still
    # speed is 0 with a zero derivative in a graph, and NumPy's value everywhere else.
    v = ca.SX.sym("v", 2)
    b = kin.slip_angle(v[0], v[1], 1e-6)
    f = ca.Function("b", [v], [b, ca.jacobian(b, v)])
    val, jac = (np.array(o).ravel() for o in f([0.0, 0.0]))
    assert val[0] == 0.0 and np.all(np.isfinite(jac)) and np.all(jac == 0.0)
    assert kin.slip_angle(0.0, 0.0) == 0.0  # NumPy: atan2's own convention
    assert kin.slip_angle(1e-7, 5e-7, 1e-6) == 0.0 and kin.slip_angle(1e-7, 5e-7) > 1.3
    # Without a still speed the graph is atan2's own (its derivative at rest is NaN).
    b0 = kin.slip_angle(v[0], v[1])
    assert not np.all(np.isfinite(np.array(ca.Function("j", [v], [ca.jacobian(b0, v)])([0, 0]))))
    for vl, vt in [(1e-3, 2e-4), (-0.02, 0.01), (1e-7, 3e-6), (2e-6, -1e-7)]:
        val, jac = (np.array(o).ravel() for o in f([vl, vt]))
        assert_allclose(val[0], kin.slip_angle(vl, vt), rtol=1e-14)
        r2 = vl * vl + vt * vt  # d atan(v_t/v_l) = (v_l dv_t − v_t dv_l) / |v|², either sign
        assert_allclose(jac, [-vt / r2, vl / r2], rtol=1e-9)


def test_wheel_slips_of_a_straight_slipping_drive():
    r_s, omega = 0.0525, 0.9
    vx = r_s * omega * (1 - 0.2)
    s, beta, beta0 = kin.wheel_slips(vx, 0.0, 0.0, np.zeros(4), np.full(4, omega), OFF, r_s)
    assert_allclose(s, 0.2, atol=1e-12)
    assert_allclose(beta, 0.0, atol=1e-15)
    assert beta0 == 0.0


def test_wheel_slips_of_a_sideslipping_body():
    # Body moves forward 0.04 and sideways -0.01 with straight wheels: β_i = β0 = atan(-1/4).
    s, beta, beta0 = kin.wheel_slips(0.04, -0.01, 0.0, np.zeros(4), np.full(4, 1.0), OFF, 0.05)
    assert_allclose(beta, math.atan(-0.25), atol=1e-12)
    assert_allclose(beta0, math.atan(-0.25), atol=1e-12)
    assert_allclose(s, (0.05 - 0.04) / 0.05, atol=1e-12)


@given(st.floats(0.05, 2.0), st.floats(-0.6, 0.8), angles, angles)
def test_wheel_velocities_from_slips_inverts_wheel_slips(omega, s, beta, steer):
    r_s = 0.0525
    bx, by = kin.wheel_velocities_from_slips(np.full(4, omega), np.full(4, s), np.full(4, beta),
                                             np.full(4, steer), r_s)
    lo, la = kin.to_wheel_frame(bx, by, np.full(4, steer))
    assert_allclose(kin.slip_angle(lo, la), beta, atol=1e-9)
    from slipctl.slip import slip_ratio

    assert_allclose(slip_ratio(lo, omega, r_s), s, atol=1e-9)


def test_numpy_and_casadi_evaluations_agree():
    vx, vy, w = ca.SX.sym("vx"), ca.SX.sym("vy"), ca.SX.sym("w")
    steer, omega, beta = ca.SX.sym("d", 4), ca.SX.sym("om", 4), ca.SX.sym("b", 4)
    thd, th0, u = ca.SX.sym("thd"), ca.SX.sym("th0"), ca.SX.sym("u", 4)
    r_s = 0.0525
    s, b, b0 = kin.wheel_slips(vx, vy, w, steer, omega, OFF, r_s)
    bx, by = kin.wheel_velocities(vx, vy, w, OFF)
    tx, ty, tw, res = kin.twist_from_wheel_velocities(bx + 0.01 * steer, by, OFF)
    delta = kin.paper_steering(0.045, thd, th0, u, beta, OFF)
    rate = kin.paper_wheel_rate(0.045, thd, th0, u, beta, OFF, r_s)
    f = ca.Function("f", [vx, vy, w, steer, omega, beta, thd, th0, u],
                    [s, b, b0, tx, ty, tw, res, delta, rate])
    rng = np.random.default_rng(42)
    for _ in range(25):
        a = (rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.05), rng.uniform(-0.3, 0.3),
             rng.uniform(-1.2, 1.2, 4), rng.uniform(0.0, 2.0, 4), rng.uniform(-0.5, 0.5, 4),
             rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-0.2, 0.2, 4))
        sym = [np.array(o).ravel() for o in f(*a)]
        ns, nb, nb0 = kin.wheel_slips(a[0], a[1], a[2], a[3], a[4], OFF, r_s)
        nbx, nby = kin.wheel_velocities(a[0], a[1], a[2], OFF)
        ntw = kin.twist_from_wheel_velocities(nbx + 0.01 * a[3], nby, OFF)
        nd = kin.paper_steering(0.045, a[6], a[7], a[8], a[5], OFF)
        nr = kin.paper_wheel_rate(0.045, a[6], a[7], a[8], a[5], OFF, r_s)
        num = [ns, nb, nb0, *ntw, nd, nr]
        for x_sym, x_num in zip(sym, num, strict=True):
            assert_allclose(x_sym, np.ravel(x_num), rtol=1e-12, atol=1e-12)


def test_paper_steering_zero_errors_straight():
    delta = kin.paper_steering(0.045, 0.0, 0.0, np.zeros(4), np.zeros(4), OFF)
    assert_allclose(delta, 0.0, atol=1e-15)


def test_paper_steering_subtracts_the_wheel_slip_angle():
    # [I eq 10]: β_i = 0.1 rad turns that wheel to δ_i = -0.1 rad.
    delta = kin.paper_steering(0.045, 0.0, 0.0, np.zeros(4), np.array([0.1, 0, 0, 0]), OFF)
    assert_allclose(delta, [-0.1, 0, 0, 0], atol=1e-15)


@given(st.floats(-3.1, 3.1), st.floats(-0.3, 0.3))
def test_sign_corrected_steering_reproduces_the_commanded_rigid_twist(theta, turn):
    # With β_i = 0 and θ0 = θ_d the wheels must move as a rigid body that travels at v_d along
    # θ_d while turning at θ̇_d (docs/design.md §7: the printed minus signs of [I eq 10] fail this).
    vd = 0.045
    xd, yd = kin.desired_wheel_velocities(vd, theta, theta, np.full(4, turn), OFF)
    c, s = math.cos(theta), math.sin(theta)
    bx, by = kin.wheel_velocities(vd, 0.0, turn, OFF)  # body frame, heading θ
    assert_allclose(xd, c * bx - s * by, atol=1e-14)
    assert_allclose(yd, s * bx + c * by, atol=1e-14)
    delta = kin.paper_steering(vd, theta, theta, np.full(4, turn), np.zeros(4), OFF)
    # Each wheel points along its own velocity.
    assert_allclose(np.cos(theta + delta - np.arctan2(yd, xd)), 1.0, atol=1e-12)


def test_paper_wheel_rate_is_speed_over_radius():
    rate = kin.paper_wheel_rate(0.045, 0.0, 0.0, np.zeros(4), np.zeros(4), OFF, 0.0525)
    assert_allclose(rate, 0.045 / 0.0525, rtol=1e-14)
    # [I eq 12]: a wheel slip angle scales the rate by cos β.
    rate = kin.paper_wheel_rate(0.045, 0.0, 0.0, np.zeros(4), np.full(4, 0.3), OFF, 0.0525)
    assert_allclose(rate, 0.045 * math.cos(0.3) / 0.0525, rtol=1e-14)


def test_slip_regulation_hand_case():
    # [I eq 16] with s_ref = 0.1 and s = 0.3: ω_d / (1 - (0.1 - 0.3)) = ω_d / 1.2.
    assert_allclose(kin.slip_regulated_rate(1.2, 0.3, 0.1), 1.0, rtol=1e-15)
    assert_allclose(kin.slip_regulated_rate(1.0, 0.1, 0.1), 1.0, rtol=1e-15)


def test_slip_limited_speed_hand_cases():
    # Below the limit the reference speed; at mean slip 0.7 and s_max 0.4: (1 - 0.7)/(1 - 0.4).
    assert kin.slip_limited_speed(0.04, [0.1, 0.2, 0.3, 0.2], 0.4) == 0.04
    assert_allclose(kin.slip_limited_speed(0.04, [0.6, 0.8, 0.7, 0.7], 0.4), 0.02, rtol=1e-14)
    # Non-finite slips are left out of the mean; none finite, or no limit: the reference speed.
    assert_allclose(kin.slip_limited_speed(0.04, [0.7, math.nan, 0.7, math.inf], 0.4), 0.02,
                    rtol=1e-14)
    assert kin.slip_limited_speed(0.04, [math.nan] * 4, 0.4) == 0.04
    assert kin.slip_limited_speed(0.04, [0.9] * 4, 1.0) == 0.04
    # A skidding (negative) mean counts as no slip.
    assert kin.slip_limited_speed(0.04, [-0.5] * 4, 0.4) == 0.04


def test_slip_limited_wheel_rate_hand_cases():
    offsets = kin.wheel_offsets(0.22, 0.15)
    # Straight: every wheel at v_ref, which at slip 0.4 needs r_s ω = v_ref / 0.6.
    assert_allclose(kin.slip_limited_wheel_rate(0.045, 0.0, offsets, 0.0525, 0.4),
                    0.045 / (0.0525 * 0.6), rtol=1e-14)
    # A left turn of radius 0.4 m (κ = 2.5): the right wheels, 0.15 m outside, move at
    # v_ref |(1 + 0.375, ±0.55)|; a right turn is the mirror image.
    outer = math.hypot(1.375, 0.55)
    for kappa in (2.5, -2.5):
        assert_allclose(kin.slip_limited_wheel_rate(0.045, kappa, offsets, 0.0525, 0.4),
                        0.045 * outer / (0.0525 * 0.6), rtol=1e-14)
    assert kin.slip_limited_wheel_rate(0.045, 1.0, offsets, 0.0525, 1.0) == math.inf


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), st.floats(0.05, 0.9))
def test_slip_limited_speed_caps_the_wheel_speed_at_the_slip_limit(slip, s_max):
    v_ref = 0.05
    v = kin.slip_limited_speed(v_ref, slip, s_max)
    assert 0.0 < v <= v_ref
    mean = min(max(float(np.mean(slip)), 0.0), 0.95)
    # The rim speed that drives at v with the mean slip, v / (1 - s), never exceeds the one
    # that drives at v_ref with the limit's slip; above the limit it is that one.
    rim = v / (1.0 - mean)
    assert rim <= v_ref / (1.0 - s_max) * (1 + 1e-12)
    if mean > s_max:
        assert_allclose(rim, v_ref / (1.0 - s_max), rtol=1e-12)
    else:
        assert v == v_ref


def test_wrap_angle():
    assert_allclose(kin.wrap_angle(np.array([math.pi, -math.pi, 3 * math.pi, 0.5, -4.0])),
                    [math.pi, math.pi, math.pi, 0.5, -4.0 + 2 * math.pi], atol=1e-12)
