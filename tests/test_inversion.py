"""Tests of the (W, T) → (s, θ1) inversion estimation.terramechanics [D eqs 23–24]."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimation.terramechanics import Inversion, invert_load_torque
from slipctl.errors import ConfigError, ShapeError
from slipctl.params import SoilParams, WheelParams
from slipctl.terramechanics import ContactModel, forces_at_load, wheel_forces

WH2 = WheelParams.ding_wh2(0.015)
SOIL2 = SoilParams.ding_simulant_wh2()
SIG_W, SIG_T = 2.0, 0.05


def _invert(load, torque, **kw):
    return invert_load_torque(load, torque, WH2, SOIL2, load_std_N=SIG_W, torque_std_Nm=SIG_T,
                              **kw)


def test_noise_free_round_trip():
    load, s = np.meshgrid(np.linspace(40.0, 120.0, 9), np.linspace(0.0, 0.5, 11))
    f = forces_at_load(load, s, 0.0, WH2, SOIL2)
    inv = _invert(load, f.torque_Nm)
    assert inv.slip.shape == load.shape and inv.cov.shape == (*load.shape, 2, 2)
    assert np.all(inv.ok) and np.all(inv.reason == "ok")
    assert np.max(np.abs(inv.slip - s)) < 0.005
    assert np.max(np.abs(np.degrees(inv.theta1_rad - f.theta1_rad))) < 0.1
    assert_allclose(inv.sinkage_m, f.sinkage_m, rtol=1e-6)
    assert_allclose(inv.drawbar_pull_N, f.drawbar_pull_N, rtol=1e-5, atol=1e-6)


def test_round_trip_with_combined_slip_needs_the_slip_angle():
    # Torque and load of wheels slipping sideways under combined slip (the forward model):
    # inverted at their slip angle with the same contact, they give back their slip ratio;
    # inverted as if they rolled straight (the contact of [D]), a lower one.
    combined = ContactModel(combined_slip=True, bulldozing=True)
    s = np.array([0.1, 0.2, 0.3, 0.5, 0.2, 0.3])
    beta = np.radians([-11.0, -11.0, -20.0, -20.0, 25.0, 0.0])
    load = np.array([60.0, 80.0, 100.0, 80.0, 70.0, 90.0])
    f = forces_at_load(load, s, beta, WH2, SOIL2, contact=combined)
    inv = _invert(load, f.torque_Nm, slip_angle_rad=beta, contact=combined)
    assert np.all(inv.ok)
    assert np.max(np.abs(inv.slip - s)) < 0.005
    assert_allclose(inv.theta1_rad, f.theta1_rad, atol=math.radians(0.1))
    plain = _invert(load, f.torque_Nm)
    sideways = np.abs(beta) > math.radians(10.0)
    assert np.all(plain.slip[sideways] < s[sideways] - 0.005)
    assert abs(plain.slip[-1] - s[-1]) < 0.005  # β = 0: the contacts agree
    # The slip angle is checked like the measurements.
    bad = _invert(80.0, 0.5, slip_angle_rad=math.nan, contact=combined)
    assert not bad.ok and bad.reason == "non-finite input"


def test_skidding_round_trip():
    s = np.array([-0.5, -0.2, -0.05])
    f = forces_at_load(80.0, s, 0.0, WH2, SOIL2)
    assert np.all(f.torque_Nm < 0.0)
    inv = _invert(80.0, f.torque_Nm)
    assert np.all(inv.ok)
    assert_allclose(inv.slip, s, atol=1e-6)


def test_scalar_result_types():
    f = forces_at_load(80.0, 0.2, 0.0, WH2, SOIL2)
    inv = _invert(80.0, float(f.torque_Nm))
    assert isinstance(inv.slip, float) and isinstance(inv.ok, bool)
    assert inv.reason == "ok" and inv.cov.shape == (2, 2)
    assert_allclose(inv.slip, 0.2, atol=1e-6)


def _jacobian_central(load: float, s: float, theta1: float) -> np.ndarray:
    """∂(W, T)/∂(s, θ1) by central differences of the forward model (independent of the solver)."""
    hs, ht = 1e-5, 1e-6
    fp = wheel_forces([theta1, theta1, theta1 + ht, theta1 - ht], [s + hs, s - hs, s, s],
                      WH2, SOIL2)
    return np.array([[(fp.load_N[0] - fp.load_N[1]) / (2 * hs),
                      (fp.load_N[2] - fp.load_N[3]) / (2 * ht)],
                     [(fp.torque_Nm[0] - fp.torque_Nm[1]) / (2 * hs),
                      (fp.torque_Nm[2] - fp.torque_Nm[3]) / (2 * ht)]])


@pytest.mark.parametrize(("load", "s"), [(80.0, 0.2), (50.0, 0.35)])
def test_covariance_is_linearised_noise(load, s):
    f = forces_at_load(load, s, 0.0, WH2, SOIL2)
    inv = _invert(load, float(f.torque_Nm))
    jinv = np.linalg.inv(_jacobian_central(load, s, float(f.theta1_rad)))
    expected = jinv @ np.diag([SIG_W**2, SIG_T**2]) @ jinv.T
    assert_allclose(inv.cov, expected, rtol=1e-3)


@pytest.mark.parametrize(("load", "s"), [(80.0, 0.1), (100.0, 0.25)])
def test_empirical_spread_matches_covariance(load, s):
    rng = np.random.default_rng(20261213)
    n = 1000
    f = forces_at_load(load, s, 0.0, WH2, SOIL2)
    w_m = load + SIG_W * rng.standard_normal(n)
    t_m = float(f.torque_Nm) + SIG_T * rng.standard_normal(n)
    inv = _invert(w_m, t_m)
    assert np.all(inv.ok)
    ref = _invert(load, float(f.torque_Nm))
    err = np.stack([inv.slip - s, inv.theta1_rad - float(f.theta1_rad)], axis=-1)
    ratio = np.var(err, axis=0) / np.diag(ref.cov)
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio


def test_variance_grows_where_torque_flattens():
    s = np.array([0.1, 0.3, 0.6, 0.9])
    f = forces_at_load(80.0, s, 0.0, WH2, SOIL2)
    inv = _invert(80.0, f.torque_Nm)
    assert np.all(inv.ok)
    var_s = inv.cov[:, 0, 0]
    assert np.all(np.diff(var_s) > 0.0)
    assert var_s[-1] > 100.0 * var_s[0]


def test_warm_start_from_previous_result_and_pair():
    load = np.array([60.0, 80.0, 110.0, 90.0])
    s = np.array([0.05, 0.2, 0.45, 0.3])
    f = forces_at_load(load, s, 0.0, WH2, SOIL2)
    first = _invert(load, f.torque_Nm)
    g = forces_at_load(load * 1.02, s + 0.01, 0.0, WH2, SOIL2)
    warm = _invert(load * 1.02, g.torque_Nm, initial=first)
    pair = _invert(load * 1.02, g.torque_Nm, initial=(first.slip, first.theta1_rad))
    for r in (warm, pair):
        assert np.all(r.ok)
        assert_allclose(r.slip, s + 0.01, atol=1e-6)
    # A failed earlier wheel (ok False, slip 0, θ1 0) restarts cold and still solves.
    bad = _invert(np.array([60.0, -1.0, 110.0, 90.0]), f.torque_Nm)
    again = _invert(load, f.torque_Nm, initial=bad)
    assert np.all(again.ok)
    assert_allclose(again.slip, s, atol=1e-6)
    # A poor guess still converges.
    far = _invert(load, f.torque_Nm, initial=(0.9, 1.2))
    assert np.all(far.ok)
    assert_allclose(far.slip, s, atol=1e-6)


def test_a_warm_start_that_fails_is_retried_cold():
    # From slip −0.9 and θ1 = 3 rad the solver does not converge to the wheel at slip 0.2; the
    # inversion then solves that wheel again from its own scan and finds it.
    f = forces_at_load(80.0, 0.2, 0.0, WH2, SOIL2)
    inv = _invert(80.0, float(f.torque_Nm), initial=(-0.9, 3.0))
    assert (inv.ok, inv.reason) == (True, "ok")
    assert inv.slip == pytest.approx(0.2, abs=1e-6)
    both = _invert(np.array([80.0, 80.0]), np.full(2, float(f.torque_Nm)),
                   initial=(np.array([0.2, -0.9]), np.array([float(f.theta1_rad), 3.0])))
    assert np.all(both.ok)
    assert_allclose(both.slip, 0.2, atol=1e-6)


@pytest.mark.parametrize("std", [1e154, 1e160])
def test_a_covariance_beyond_the_float_range_fails_the_wheel(std):
    # At slip 0.8 J⁻¹ R J⁻ᵀ with σ_W = σ_T = 1e154 overflows (at 1e160 σ² itself does): the
    # wheel is not ok, for that reason, and its covariance is the failed wheels' +inf, not an
    # ok estimate with an infinite covariance; nothing raises.
    f = forces_at_load(80.0, 0.8, 0.0, WH2, SOIL2)
    big = invert_load_torque(80.0, float(f.torque_Nm), WH2, SOIL2, load_std_N=std,
                             torque_std_Nm=std)
    assert (big.ok, big.reason, big.slip) == (False, "covariance not finite", 0.0)
    assert np.all(np.isinf(big.cov))
    plain = _invert(80.0, float(f.torque_Nm))
    assert plain.ok and np.all(np.isfinite(plain.cov))


def test_bad_inputs_fail_with_reason_not_exception():
    f = forces_at_load(80.0, 0.2, 0.0, WH2, SOIL2)
    t = float(f.torque_Nm)
    load = np.array([80.0, -5.0, np.nan, 80.0, np.inf, 0.0, 80.0])
    torque = np.array([t, t, t, np.nan, t, t, 1e3])
    inv = _invert(load, torque)
    assert inv.reason.tolist() == ["ok", "negative load", "non-finite input", "non-finite input",
                                   "non-finite input", "zero load", "no solution in bounds"]
    assert inv.ok.tolist() == [True, False, False, False, False, False, False]
    bad = ~inv.ok
    for a in (inv.slip, inv.theta1_rad, inv.sinkage_m, inv.drawbar_pull_N):
        assert np.all(np.isfinite(a))
        assert np.all(a[bad] == 0.0)
    assert np.all(np.isinf(inv.cov[bad]))
    one = _invert(-1.0, t)
    assert (one.ok, one.reason, one.slip) == (False, "negative load", 0.0)
    nan_t = _invert(80.0, float("nan"))
    assert (nan_t.ok, nan_t.reason, nan_t.slip) == (False, "non-finite input", 0.0)


def test_torque_beyond_full_slip_has_no_solution():
    t_full = float(forces_at_load(80.0, 1.0, 0.0, WH2, SOIL2).torque_Nm)
    t_skid = float(forces_at_load(80.0, -0.9, 0.0, WH2, SOIL2).torque_Nm)
    inv = _invert([80.0, 80.0], [1.05 * t_full, t_skid - 0.5])
    assert inv.reason.tolist() == ["no solution in bounds"] * 2


def test_invalid_noise_is_a_caller_error():
    with pytest.raises(ConfigError, match=r"load_std_N = 0 is out of range"):
        invert_load_torque(80.0, 5.0, WH2, SOIL2, load_std_N=0.0, torque_std_Nm=0.05)
    with pytest.raises(ConfigError, match=r"torque_std_Nm = nan is not finite"):
        invert_load_torque(80.0, 5.0, WH2, SOIL2, load_std_N=1.0, torque_std_Nm=math.nan)


def test_zero_radius_wheel_is_rejected_at_construction():
    msg = r"WheelParams\.radius_m = 0 is out of range: must be in \(0, inf\)"
    with pytest.raises(ConfigError, match=msg):
        WheelParams(radius_m=0.0, width_m=0.165)


def test_inversion_is_a_frozen_result():
    inv = _invert(80.0, 6.0)
    assert isinstance(inv, Inversion)
    with pytest.raises(AttributeError):
        inv.slip = 1.0  # type: ignore[misc]


def test_warm_start_of_wrong_shape_is_a_caller_error():
    with pytest.raises(ShapeError, match=r"do not broadcast to the measurement shape \(4,\)"):
        _invert(np.full(4, 80.0), np.full(4, 6.0), initial=(np.zeros(3), np.zeros(3)))


@pytest.mark.parametrize("combined", [False, True])
def test_slip_per_log_strength_is_the_slip_error_of_a_ground_of_other_strength(combined):
    # Independent check of κ: the load and torque of a ground whose shear strength is exp(ε)
    # times the model's, inverted on the model, give a slip κ ε too high (to first order).
    contact = ContactModel(combined_slip=combined, bulldozing=combined)
    eps = 1e-3
    slips = np.array([0.1, 0.3, 0.5, 0.7])
    beta = math.radians(-15.0) if combined else 0.0

    def misread(e):
        f = forces_at_load(np.full(4, 80.0), slips, beta, WH2, SOIL2, contact=contact,
                           strength=np.full(4, math.exp(e)))
        return invert_load_torque(f.load_N, f.torque_Nm, WH2, SOIL2, load_std_N=1.0,
                                  torque_std_Nm=0.01, slip_angle_rad=beta, contact=contact,
                                  strength_sensitivity=True)
    plain = forces_at_load(np.full(4, 80.0), slips, beta, WH2, SOIL2, contact=contact)
    inv = invert_load_torque(plain.load_N, plain.torque_Nm, WH2, SOIL2, load_std_N=1.0,
                             torque_std_Nm=0.01, slip_angle_rad=beta, contact=contact,
                             strength_sensitivity=True)
    up, down = misread(eps), misread(-eps)
    assert np.all(inv.ok) and np.all(up.ok) and np.all(down.ok)
    # κ goes through the solver's Jacobian, a forward difference: about 2 % off at slip 0.7,
    # where the torque is nearly flat in the slip (κ ≈ 9), 0.1 % at slip 0.1.
    assert_allclose(inv.slip_per_log_strength, (up.slip - down.slip) / (2 * eps), rtol=0.03)
    # The flatter the torque in the slip, the more one soil error moves the slip read from it.
    assert np.all(np.diff(inv.slip_per_log_strength) > 0.0)


def test_a_failed_inversion_has_no_slip_per_log_strength():
    inv = invert_load_torque(np.array([80.0, -1.0]), np.array([2.0, 2.0]), WH2, SOIL2,
                             load_std_N=1.0, torque_std_Nm=0.01, strength_sensitivity=True)
    assert inv.ok.tolist() == [True, False]
    assert inv.slip_per_log_strength[1] == 0.0 and inv.slip_per_log_strength[0] > 0.0
    # Not asked for, it is not computed.
    plain = invert_load_torque(np.array([80.0]), np.array([2.0]), WH2, SOIL2, load_std_N=1.0,
                               torque_std_Nm=0.01)
    assert plain.ok[0] and plain.slip_per_log_strength[0] == 0.0
