"""Combined slip, side-wall bulldozing, soil strength and sinkage slip in the wheel–soil model.

Each option is checked against the model it extends in the limit where it must reduce to it,
and against a scalar adaptive-quadrature reference written out here from the equations of
docs/design.md §5.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.integrate import quad

from slipctl.params import SoilParams, WheelParams
from slipctl.terramechanics import (
    ContactModel,
    forces_at_load,
    stresses,
    wheel_forces,
)
from tests.test_terramechanics import _reference

WHEEL = WheelParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_testbed()
WH2, SOIL2 = WheelParams.ding_wh2(0.015), SoilParams.ding_simulant_wh2()
COMBINED = ContactModel(combined_slip=True)
BULL = ContactModel(bulldozing=True)


def _combined_reference(theta1, s, beta, wheel, soil):
    """(W, DP, T, F_y) with one Janosi law on the resultant normalised displacement, by quad."""
    r, b, h = wheel.radius_m, wheel.width_m, wheel.lug_height_m
    rs = r + wheel.shear_coefficient * h
    n_exp = soil.n0 + soil.n1 * max(s, 0.0)
    tm = (soil.c1 + soil.c2 * s) * theta1
    t1p = math.acos(r * math.cos(theta1) / (r + h))
    rho = 1 - s if s >= 0 else 1 / (1 + s)
    k = (soil.k_c / b + soil.k_phi) * r**n_exp

    def sigma(t):
        ang = t if t >= tm else theta1 - t / tm * (theta1 - tm)
        return k * max(math.cos(ang) - math.cos(theta1), 0.0) ** n_exp

    def taus(t):
        u = rs * ((t1p - t) - rho * (math.sin(t1p) - math.sin(t))) / soil.shear_modulus_m
        v = rs * rho * (theta1 - t) * math.tan(beta) / soil.lateral_shear_modulus
        jn = math.hypot(u, v)
        tmax = soil.cohesion_Pa + sigma(t) * math.tan(soil.friction_angle_rad)
        if jn == 0.0:
            return 0.0, 0.0
        mag = tmax * (1 - math.exp(-jn))
        return mag * u / jn, mag * v / jn

    def integ(f):
        return quad(f, 0.0, theta1, points=[tm], epsabs=0.0, epsrel=1e-11, limit=200)[0]

    w = b * integ(lambda t: r * sigma(t) * math.cos(t) + rs * taus(t)[0] * math.sin(t))
    dp = b * integ(lambda t: rs * taus(t)[0] * math.cos(t) - r * sigma(t) * math.sin(t))
    torque = rs**2 * b * integ(lambda t: taus(t)[0])
    fy = -b * rs * integ(lambda t: taus(t)[1])
    return w, dp, torque, fy


@pytest.mark.parametrize(("theta1_deg", "s"), [(30.0, 0.17), (20.0, 0.6), (25.0, -0.3),
                                               (15.0, 0.0)])
def test_combined_slip_reduces_to_the_current_model_at_zero_slip_angle(theta1_deg, s):
    t1 = math.radians(theta1_deg)
    ref = _reference(t1, s, 0.0, WHEEL, SOIL)  # the model before combined slip, by quad
    f = wheel_forces(t1, s, WHEEL, SOIL, 0.0, contact=COMBINED)
    for g, r_ in zip((f.load_N, f.drawbar_pull_N, f.torque_Nm), ref[:3], strict=False):
        assert abs(float(g) - r_) <= 1e-3 * max(abs(r_), 1e-2 * abs(ref[0]))
    # And at a load: identical to the independent model (θ1 solved, same forces).
    a = forces_at_load(30.0, s, 0.0, WHEEL, SOIL, contact=COMBINED)
    b = forces_at_load(30.0, s, 0.0, WHEEL, SOIL)
    for k in ("drawbar_pull_N", "torque_Nm", "theta1_rad", "lateral_N"):
        assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("theta1_deg", "s", "beta_deg"),
                         [(30.0, 0.17, -12.0), (22.0, 0.5, 25.0), (28.0, -0.2, 8.0)])
def test_combined_slip_quadrature_matches_a_written_out_reference(theta1_deg, s, beta_deg):
    t1, beta = math.radians(theta1_deg), math.radians(beta_deg)
    ref = _combined_reference(t1, s, beta, WHEEL, SOIL)
    f = wheel_forces(t1, s, WHEEL, SOIL, beta, contact=COMBINED)
    for g, r_ in zip((f.load_N, f.drawbar_pull_N, f.torque_Nm, f.lateral_N), ref, strict=True):
        assert abs(float(g) - r_) <= 2e-3 * max(abs(r_), 1e-2 * abs(ref[0]))


def test_lateral_force_falls_as_the_longitudinal_slip_grows():
    slips = np.linspace(0.05, 0.8, 16)
    beta = math.radians(15.0)
    comb = forces_at_load(33.0, slips, beta, WHEEL, SOIL, contact=COMBINED)
    ind = forces_at_load(33.0, slips, beta, WHEEL, SOIL)
    ratio = comb.lateral_N / ind.lateral_N
    assert np.all(np.diff(ratio) < 0) and ratio[0] < 1.0 and ratio[-1] < 0.8 * ratio[0]
    assert np.all(np.diff(-comb.lateral_N) < 0)  # |F_y| itself falls


def test_drawbar_pull_and_torque_fall_as_the_slip_angle_grows():
    betas = np.radians(np.linspace(0.0, 50.0, 11))
    f = forces_at_load(33.0, 0.3, betas, WHEEL, SOIL, contact=COMBINED)
    assert np.all(np.diff(f.drawbar_pull_N) < 0) and np.all(np.diff(f.torque_Nm) < 0)
    g = forces_at_load(33.0, 0.3, betas, WHEEL, SOIL)
    assert_allclose(g.drawbar_pull_N, g.drawbar_pull_N[0], rtol=1e-9)  # independent: no effect


def test_without_longitudinal_shear_the_lateral_force_is_the_independent_one():
    # K_x → ∞: no longitudinal displacement is mobilised, so the resultant is the lateral one.
    stiff = dataclasses.replace(SOIL, shear_modulus_m=1e6, lateral_shear_modulus_m=0.008)
    t1 = np.radians([20.0, 30.0])
    b = np.radians([5.0, 30.0])
    a = wheel_forces(t1, 0.2, WHEEL, stiff, b, contact=COMBINED).lateral_N
    c = wheel_forces(t1, 0.2, WHEEL, stiff, b).lateral_N
    assert_allclose(a, c, rtol=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.05, 0.7), st.floats(-0.9, 0.9), st.floats(-1.3, 1.3), st.floats(0.0, 1.0))
def test_combined_shear_stays_inside_the_friction_circle(t1, s, beta, frac):
    th = frac * t1
    sig, tau, tau_y = stresses(th, t1, s, WHEEL, SOIL, beta, contact=COMBINED)
    tmax = SOIL.cohesion_Pa + float(sig) * math.tan(SOIL.friction_angle_rad)
    assert math.hypot(float(tau), float(tau_y)) <= tmax * (1 + 1e-12)


def test_bulldozing_by_hand_at_full_mobilisation():
    # A large slip angle mobilises the side wall fully: the printed R_b integral (Ishigami 2007).
    soil = dataclasses.replace(SOIL, lateral_shear_modulus_m=1e-7)  # mobilised at once
    t1, beta = math.radians(30.0), math.radians(20.0)
    with_b = wheel_forces(t1, 0.2, WHEEL, soil, beta, contact=BULL).lateral_N
    without = wheel_forces(t1, 0.2, WHEEL, soil, beta).lateral_N
    phi, c, gamma, r = soil.friction_angle_rad, soil.cohesion_Pa, soil.unit_weight_N_m3, WHEEL.radius_m
    xc = math.pi / 4 - phi / 2
    d1 = 1 / math.tan(xc) + math.tan(xc + phi)
    d2 = 1 / math.tan(xc) + (1 / math.tan(xc)) ** 2 / (1 / math.tan(phi))

    def rb(t):
        h = r * (math.cos(t) - math.cos(t1))
        return d1 * (c * h + d2 * gamma * h * h / 2) * (r - h * math.cos(t))

    tm = (soil.c1 + soil.c2 * 0.2) * t1
    fs = quad(rb, 0.0, t1, points=[tm])[0]
    assert_allclose(float(without - with_b), fs, rtol=1e-3)  # opposes a slide to the left
    assert fs > 0


def test_bulldozing_vanishes_at_zero_slip_angle_and_grows_with_it():
    betas = np.radians([-10.0, -2.0, 0.0, 2.0, 10.0])
    extra = (forces_at_load(33.0, 0.2, betas, WHEEL, SOIL, contact=BULL).lateral_N
             - forces_at_load(33.0, 0.2, betas, WHEEL, SOIL).lateral_N)
    assert extra[2] == 0.0
    assert extra[0] > extra[1] > 0 > extra[3] > extra[4]


def test_strength_scales_the_shear_stress():
    t1 = math.radians(30.0)
    a = wheel_forces(t1, 0.3, WHEEL, SOIL, 0.2, strength=0.8)
    b = wheel_forces(t1, 0.3, WHEEL, SOIL, 0.2)
    assert_allclose(a.torque_Nm, 0.8 * b.torque_Nm, rtol=1e-12)  # T = r_s² b ∫ τ dθ
    assert_allclose(a.lateral_N, 0.8 * b.lateral_N, rtol=1e-12)
    c = forces_at_load(33.0, 0.3, 0.0, WHEEL, SOIL, strength=[0.7, 1.0, 1.3])
    assert np.all(np.diff(c.drawbar_pull_N) > 0)  # stronger soil, more traction


def test_sinkage_slip_sets_only_the_exponent():
    # N = n0 + n1 max(s_z, 0): with s_z = 0 the stresses are those of a soil with n1 = 0.
    flat = dataclasses.replace(SOIL2, n1=0.0)
    a = forces_at_load(80.0, 0.3, 0.1, WH2, SOIL2, sinkage_slip=0.0)
    b = forces_at_load(80.0, 0.3, 0.1, WH2, flat)
    for k in ("drawbar_pull_N", "torque_Nm", "lateral_N", "theta1_rad"):
        assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-10)
    c = forces_at_load(80.0, 0.3, 0.1, WH2, SOIL2, sinkage_slip=0.3)
    d = forces_at_load(80.0, 0.3, 0.1, WH2, SOIL2)
    assert_allclose(c.drawbar_pull_N, d.drawbar_pull_N, rtol=1e-12)
    assert float(a.sinkage_m) < float(d.sinkage_m)  # the slip-sinkage has not developed yet
