"""Tests of the wheel–soil model slipctl.terramechanics [D eqs 16–22]."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.integrate import quad

from slipctl.params import SoilParams, WheelParams
from slipctl.terramechanics import (
    entry_angle_for_load,
    forces_at_load,
    slip_for_forces,
    stresses,
    wheel_forces,
    wheel_forces_quad,
)

WH2 = WheelParams.ding_wh2(0.015)
SOIL2 = SoilParams.ding_simulant_wh2()
SOIL1 = SoilParams.ding_simulant_wh1()


def _reference(theta1: float, s: float, beta: float, wheel: WheelParams, soil: SoilParams):
    """(W, DP, T, F_y) of [D eqs 16–22] and docs/design.md §5 by adaptive scipy quadrature.

    Written independently from the equations, scalar by scalar.
    """
    r, b, h = wheel.radius_m, wheel.width_m, wheel.lug_height_m
    rs = r + wheel.shear_coefficient * h
    n_exp = soil.n0 + soil.n1 * max(s, 0.0)
    t2 = soil.c3 * theta1
    tm = (soil.c1 + soil.c2 * s) * theta1
    z = r * (1 - math.cos(theta1))
    t1p = math.acos((r - z) / (r + h))
    rho = 1 - s if s >= 0 else 1 / (1 + s)
    k = (soil.k_c / b + soil.k_phi) * r**n_exp

    def sigma(t):
        if t >= tm:
            return k * max(math.cos(t) - math.cos(theta1), 0.0) ** n_exp
        ang = theta1 - (t - t2) / (tm - t2) * (theta1 - tm)
        return k * max(math.cos(ang) - math.cos(theta1), 0.0) ** n_exp

    def tau(t):
        j = rs * ((t1p - t) - rho * (math.sin(t1p) - math.sin(t)))
        tmax = soil.cohesion_Pa + sigma(t) * math.tan(soil.friction_angle_rad)
        return math.copysign(tmax * (1 - math.exp(-abs(j) / soil.shear_modulus_m)), j)

    def tau_y(t):
        jy = rs * rho * (theta1 - t) * math.tan(beta)
        tmax = soil.cohesion_Pa + sigma(t) * math.tan(soil.friction_angle_rad)
        return math.copysign(tmax * (1 - math.exp(-abs(jy) / soil.lateral_shear_modulus)), jy)

    def integ(f):
        return quad(f, t2, theta1, points=[tm], epsabs=0.0, epsrel=1e-11, limit=200)[0]

    w = b * integ(lambda t: r * sigma(t) * math.cos(t) + rs * tau(t) * math.sin(t))
    dp = b * integ(lambda t: rs * tau(t) * math.cos(t) - r * sigma(t) * math.sin(t))
    torque = rs**2 * b * integ(tau)
    fy = -b * rs * integ(tau_y)
    return w, dp, torque, fy


def test_design_sanity_figure():
    """docs/design.md §5: Wh2 h = 15 mm, λ_s = 0.75, W = 80 N, s = 0.2."""
    assert WH2.shear_coefficient == 0.75
    f = forces_at_load(80.0, 0.2, 0.0, WH2, SOIL2)
    assert_allclose(math.degrees(float(f.theta1_rad)), 19.7, rtol=0.01)
    assert_allclose(float(f.sinkage_m), 9.2e-3, rtol=0.01)
    assert_allclose(float(f.drawbar_pull_N), 26.6, rtol=0.01)
    assert_allclose(float(f.torque_Nm), 6.66, rtol=0.01)
    assert_allclose(float(f.load_N), 80.0, rtol=1e-9)


@pytest.mark.parametrize(
    ("theta1_deg", "s", "beta_deg"),
    [(19.7, 0.2, 0.0), (10.0, 0.0, 5.0), (30.0, 0.6, -20.0), (15.0, -0.3, 10.0),
     (25.0, 0.9, 45.0), (5.0, -0.6, 0.0)],
)
def test_quadrature_matches_adaptive_quad(theta1_deg, s, beta_deg):
    t1, beta = math.radians(theta1_deg), math.radians(beta_deg)
    ref = _reference(t1, s, beta, WH2, SOIL2)
    f = wheel_forces(t1, s, WH2, SOIL2, beta)
    got = (f.load_N, f.drawbar_pull_N, f.torque_Nm, f.lateral_N)
    for g, r_, name in zip(got, ref, ("W", "DP", "T", "Fy"), strict=True):
        # 0.1 % of the value, or of the load scale for quantities that pass through zero.
        assert abs(float(g) - r_) <= 1e-3 * max(abs(r_), 1e-2 * abs(ref[0])), (name, g, r_)


def test_broadcasting_and_zero_entry_angle():
    t1 = np.linspace(0.0, 0.5, 6)[:, None]
    s = np.array([-0.4, 0.0, 0.3])
    f = wheel_forces(t1, s, WH2, SOIL2, slip_angle_rad=0.2)
    for a in (f.load_N, f.drawbar_pull_N, f.torque_Nm, f.lateral_N, f.sinkage_m, f.theta1_rad):
        assert a.shape == (6, 3)
        assert np.all(np.isfinite(a))
    assert_allclose(f.load_N[0], 0.0, atol=1e-12)
    assert_allclose(f.torque_Nm[0], 0.0, atol=1e-12)
    # Element-wise equal to scalar calls.
    one = wheel_forces(float(t1[3, 0]), float(s[2]), WH2, SOIL2, 0.2)
    assert_allclose(f.drawbar_pull_N[3, 2], one.drawbar_pull_N, rtol=1e-12)


@pytest.mark.parametrize("wheel,soil", [(WheelParams.ding_wh1(0.005), SOIL1),
                                        (WheelParams.ding_wh1(0.015), SOIL1),
                                        (WheelParams.ding_wh2(0.010), SOIL2),
                                        (WheelParams(radius_m=0.05, width_m=0.064), SOIL2)])
def test_load_is_monotone_in_entry_angle(wheel, soil):
    t1 = np.linspace(1e-3, 0.5 * math.pi, 400)[:, None]
    s = np.array([-0.8, -0.3, 0.0, 0.2, 0.5, 0.9, 1.0])
    w = wheel_forces(t1, s, wheel, soil).load_N
    assert np.all(np.diff(w, axis=0) > 0.0)


@settings(max_examples=40, deadline=None)
@given(load=st.floats(1.0, 400.0), s=st.floats(-0.9, 1.0))
def test_entry_angle_for_load_round_trip(load, s):
    t1 = entry_angle_for_load(load, s, WH2, SOIL2)
    assert_allclose(wheel_forces(t1, s, WH2, SOIL2).load_N, load, rtol=1e-9)


def test_forces_at_load_matches_wheel_forces_and_warm_start():
    load = np.array([40.0, 80.0, 120.0, 0.0, -5.0])
    s = np.array([0.05, 0.2, 0.5, 0.2, 0.2])
    beta = np.array([0.1, -0.2, 0.0, 0.3, 0.0])
    f = forces_at_load(load, s, beta, WH2, SOIL2)
    t1 = entry_angle_for_load(load, s, WH2, SOIL2)
    g = wheel_forces(t1, s, WH2, SOIL2, beta)
    for name in ("load_N", "drawbar_pull_N", "torque_Nm", "lateral_N", "sinkage_m"):
        assert_allclose(getattr(f, name), getattr(g, name), rtol=1e-7, atol=1e-9, err_msg=name)
    # Lifted wheels: everything zero.
    for name in ("load_N", "drawbar_pull_N", "torque_Nm", "lateral_N", "sinkage_m",
                 "theta1_rad"):
        assert np.all(getattr(f, name)[3:] == 0.0), name
    warm = forces_at_load(load * 1.01, s, beta, WH2, SOIL2, theta1_guess_rad=f.theta1_rad)
    cold = forces_at_load(load * 1.01, s, beta, WH2, SOIL2)
    assert_allclose(warm.drawbar_pull_N, cold.drawbar_pull_N, rtol=1e-7, atol=1e-9)
    assert_allclose(warm.load_N[:3], load[:3] * 1.01, rtol=1e-8)
    truth = wheel_forces(warm.theta1_rad, s, WH2, SOIL2, beta)
    assert_allclose(truth.load_N[:3], load[:3] * 1.01, rtol=1e-8)


def test_buried_wheel_saturates_without_nan():
    f = forces_at_load(1e7, 0.3, 0.0, WH2, SOIL2)
    assert_allclose(f.theta1_rad, 0.5 * math.pi)
    assert float(f.load_N) < 1e7
    assert np.isfinite(float(f.drawbar_pull_N))


@pytest.mark.parametrize("maker,soil", [(WheelParams.ding_wh1, SOIL1),
                                        (WheelParams.ding_wh2, SOIL2)])
@pytest.mark.parametrize("h", [0.005, 0.010, 0.015])
def test_drawbar_pull_and_torque_rise_with_slip(maker, soil, h):
    s = np.linspace(0.0, 0.4, 41)
    f = forces_at_load(80.0, s, 0.0, maker(h), soil)
    assert np.all(np.diff(f.drawbar_pull_N) > 0.0)
    assert np.all(np.diff(f.torque_Nm) > 0.0)


def test_lateral_force_resists_sideslip():
    beta = np.radians([-30.0, -5.0, 0.0, 5.0, 30.0])
    f = forces_at_load(80.0, 0.2, beta, WH2, SOIL2)
    assert f.lateral_N[2] == 0.0
    assert np.all(f.lateral_N[3:] < 0.0) and np.all(f.lateral_N[:2] > 0.0)
    assert_allclose(f.lateral_N[::-1], -f.lateral_N, rtol=1e-12)
    assert abs(f.lateral_N[4]) > abs(f.lateral_N[3])
    # The slip angle leaves W, DP and T unchanged (no combined-slip reduction).
    assert_allclose(f.drawbar_pull_N, f.drawbar_pull_N[2], rtol=1e-9)


def test_skidding_wheel_brakes():
    """s < 0 [D eq 1]: the wheel is pushed along, the soil shear turns against its motion."""
    s = np.linspace(-0.6, 0.0, 13)
    f = forces_at_load(80.0, s, 0.0, WH2, SOIL2)
    assert np.all(np.isfinite(f.drawbar_pull_N)) and np.all(np.isfinite(f.torque_Nm))
    assert np.all(np.diff(f.drawbar_pull_N) > 0.0)
    assert np.all(np.diff(f.torque_Nm) > 0.0)
    assert f.drawbar_pull_N[0] < 0.0 and f.torque_Nm[0] < 0.0


def test_forces_at_load_large_random_batch_solves_every_element():
    """Each element of a mixed batch is solved on its own (no coupling through the bracket)."""
    rng = np.random.default_rng(7)
    n = 3000
    load = rng.uniform(0.5, 400.0, n)
    s = rng.uniform(-0.9, 1.0, n)
    beta = rng.uniform(-1.0, 1.0, n)
    f = forces_at_load(load, s, beta, WH2, SOIL2)
    g = wheel_forces(f.theta1_rad, s, WH2, SOIL2, beta)
    assert_allclose(g.load_N, load, rtol=1e-8)
    assert_allclose(f.load_N, load, rtol=1e-8)
    for name in ("drawbar_pull_N", "torque_Nm", "lateral_N"):
        err = np.abs(getattr(f, name) - getattr(g, name))
        assert np.all(err <= 1e-7 * load), name


def test_slip_for_forces_round_trip():
    rng = np.random.default_rng(11)
    n = 300
    load = rng.uniform(20.0, 200.0, n)
    s = rng.uniform(-0.5, 0.25, n)  # the rising branch of DP(s) for these loads
    beta = np.radians(rng.uniform(-50.0, 50.0, n))
    f = forces_at_load(load, s, beta, WH2, SOIL2)
    s_got, b_got, ok = slip_for_forces(load, f.drawbar_pull_N, WH2, SOIL2, f.lateral_N)
    assert np.all(ok)
    assert_allclose(s_got, s, atol=1e-7)
    assert_allclose(b_got, beta, atol=1e-7)


def test_slip_for_forces_scalar_zero_lateral_and_failures():
    s, b, ok = slip_for_forces(80.0, 26.551, WH2, SOIL2)
    assert isinstance(s, float) and ok is True and b == 0.0
    assert_allclose(s, 0.2, atol=1e-4)  # docs/design.md §5: DP ≈ 26.6 N at s = 0.2
    dp_max = float(np.max(forces_at_load(80.0, np.linspace(0, 1, 101), 0.0, WH2, SOIL2)
                          .drawbar_pull_N))
    s_hi, b_hi, ok_hi = slip_for_forces(80.0, 1.2 * dp_max, WH2, SOIL2, -1e3)
    assert ok_hi is False and np.isfinite(s_hi) and -0.9 <= s_hi <= 1.0
    assert_allclose(b_hi, math.radians(60.0))  # the bound nearest the demand
    for bad in ((-1.0, 5.0), (0.0, 5.0), (math.nan, 5.0), (80.0, math.inf)):
        assert slip_for_forces(*bad, WH2, SOIL2) == (0.0, 0.0, False)


def test_stress_profile_by_hand():
    t1, s = math.radians(20.0), 0.2
    tm = (SOIL2.c1 + SOIL2.c2 * s) * t1          # θm = 0.44 θ1 [D eq 19]
    n_exp = SOIL2.n0 + SOIL2.n1 * s              # [D eq 16]
    k = (SOIL2.k_c / WH2.width_m + SOIL2.k_phi) * WH2.radius_m**n_exp
    sig_m = k * (math.cos(tm) - math.cos(t1)) ** n_exp
    th = np.array([t1, tm, tm - 1e-9, 0.0, -0.01, t1 + 0.01])
    sig, tau, tau_y = stresses(th, t1, s, WH2, SOIL2, 0.0)
    assert_allclose(sig[:4], [0.0, sig_m, sig_m, 0.0], rtol=1e-6, atol=1e-9)
    assert np.all(sig[4:] == 0.0) and np.all(tau[4:] == 0.0)
    assert np.all(tau_y == 0.0)
    # Lower panel: θ = θm/2 maps onto θ1 − (θ1 − θm)/2 [D eq 20].
    mid = stresses(0.5 * tm, t1, s, WH2, SOIL2)[0]
    assert_allclose(mid, k * (math.cos(0.5 * (t1 + tm)) - math.cos(t1)) ** n_exp, rtol=1e-12)
    # Shear at the exit (θ = 0) [D eq 21] with θ1' from R_j = r + h [D eq 17].
    r, rs = WH2.radius_m, WH2.shearing_radius_m
    t1p = math.acos(r * math.cos(t1) / (r + WH2.lug_height_m))
    j = rs * (t1p - (1 - s) * math.sin(t1p))
    assert_allclose(tau[3], SOIL2.cohesion_Pa * (1 - math.exp(-j / SOIL2.shear_modulus_m)),
                    rtol=1e-12)


def test_skidding_shear_turns_negative_near_exit():
    t1 = math.radians(20.0)
    th = np.linspace(0.0, t1, 50)
    tau_skid = stresses(th, t1, -0.4, WH2, SOIL2)[1]
    tau_drive = stresses(th, t1, 0.3, WH2, SOIL2)[1]
    assert tau_skid[0] < 0.0 and np.all(tau_drive[:-1] > 0.0)


def test_quad_reference_agrees():
    for t1, s, b in ((0.344, 0.2, 0.1), (0.3, -0.3, -0.4), (0.5, 0.8, 0.0)):
        ref = wheel_forces_quad(t1, s, WH2, SOIL2, b)
        ind = _reference(t1, s, b, WH2, SOIL2)
        assert_allclose(ref, ind, rtol=1e-8, atol=1e-9)
        f = wheel_forces(t1, s, WH2, SOIL2, b)
        got = [float(f.load_N), float(f.drawbar_pull_N), float(f.torque_Nm), float(f.lateral_N)]
        assert_allclose(got, ref, rtol=1e-4, atol=1e-9)
