"""Tests of the tabulated force map slipctl.force_map against the exact model."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from slipctl.errors import ConfigError
from slipctl.force_map import ERROR_BOUND, ForceMap
from slipctl.params import SoilParams, WheelParams
from slipctl.terramechanics import forces_at_load, slip_for_forces

CASES = {
    "wh2": (WheelParams.ding_wh2(0.015), SoilParams.ding_simulant_wh2()),
    "wh1": (WheelParams.ding_wh1(0.010), SoilParams.ding_simulant_wh1()),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    wheel, soil = CASES[request.param]
    return wheel, soil, ForceMap(wheel, soil)


def test_grid_nodes_are_reproduced(case):
    wheel, soil, fm = case
    ll, ss = np.meshgrid(fm.loads_N[::3], fm.slips[::4], indexing="ij")
    beta = fm.slip_angles_rad[7]
    exact = forces_at_load(ll, ss, beta, wheel, soil)
    got = fm.evaluate(ll, ss, beta)
    for name in ("drawbar_pull_N", "torque_Nm", "lateral_N", "sinkage_m", "theta1_rad"):
        assert_allclose(getattr(got, name), getattr(exact, name), rtol=1e-7, atol=1e-9,
                        err_msg=name)


def test_off_grid_error_within_stated_bound(case):
    wheel, soil, fm = case
    rng = np.random.default_rng(99)
    n = 3000
    load = rng.uniform(5.0, 250.0, n)
    s = rng.uniform(-0.5, 0.9, n)
    beta = np.radians(rng.uniform(-60.0, 60.0, n))
    exact = forces_at_load(load, s, beta, wheel, soil)
    got = fm.evaluate(load, s, beta)
    scale = {"drawbar_pull": load, "lateral": load, "torque": load * wheel.radius_m,
             "sinkage_m": 1.0, "theta1_rad": 1.0}
    attr = {"drawbar_pull": "drawbar_pull_N", "lateral": "lateral_N", "torque": "torque_Nm",
            "sinkage_m": "sinkage_m", "theta1_rad": "theta1_rad"}
    far = np.abs(s) >= 0.05
    for key, a in attr.items():
        err = np.abs(getattr(got, a) - getattr(exact, a)) / scale[key]
        assert err.max() <= ERROR_BOUND["all"][key], (key, err.max())
        assert err[far].max() <= ERROR_BOUND["far"][key], (key, err[far].max())


def test_casadi_function_matches_numeric_and_differentiates(case):
    wheel, soil, fm = case
    f = fm.casadi_function()
    assert isinstance(f, ca.Function)
    assert f.name_out() == ["drawbar_pull_N", "lateral_N", "torque_Nm", "sinkage_m",
                            "theta1_rad"]
    out = f(80.0, 0.2, 0.1)
    num = fm.evaluate(80.0, 0.2, 0.1)
    assert_allclose(float(out[0]), num.drawbar_pull_N, rtol=1e-12)
    assert_allclose(float(out[1]), num.lateral_N, rtol=1e-12)
    assert_allclose(float(out[2]), num.torque_Nm, rtol=1e-12)
    # AD Jacobian against central differences of the same function.
    x = ca.MX.sym("x", 3)
    y = ca.vertcat(*f(x[0], x[1], x[2])[:3])
    jac = ca.Function("j", [x], [ca.jacobian(y, x)])
    p = np.array([80.0, 0.2, 0.1])
    j_ad = np.asarray(jac(p))
    j_fd = np.zeros((3, 3))
    for k, h in enumerate((1e-3, 1e-6, 1e-6)):
        e = np.zeros(3)
        e[k] = h
        hi = np.array([float(v) for v in f(*(p + e))[:3]])
        lo = np.array([float(v) for v in f(*(p - e))[:3]])
        j_fd[:, k] = (hi - lo) / (2 * h)
    assert_allclose(j_ad, j_fd, rtol=1e-5, atol=1e-6)
    # Four wheels at once.
    f4 = f.map(4)
    res = f4(np.full((1, 4), 80.0), np.array([[0.0, 0.1, 0.2, 0.3]]), np.zeros((1, 4)))
    assert_allclose(np.asarray(res[0]).ravel(),
                    fm.evaluate(80.0, [0.0, 0.1, 0.2, 0.3]).drawbar_pull_N, rtol=1e-12)
    # Physical trends carried over: DP rises with slip, F_y resists the slip angle.
    assert np.all(np.diff(np.asarray(res[0]).ravel()) > 0.0)
    assert float(f(80.0, 0.2, 0.3)[1]) < 0.0 < float(f(80.0, 0.2, -0.3)[1])


def test_out_of_box_inputs_are_clamped_and_lifted_wheel_is_zero(case):
    _, _, fm = case
    z = fm.evaluate([0.0, -3.0], 0.2, 0.1)
    for a in (z.drawbar_pull_N, z.torque_Nm, z.lateral_N, z.sinkage_m, z.theta1_rad):
        assert np.all(a == 0.0)
    lo = fm.loads_N[0]
    half = fm.evaluate(0.5 * lo, 0.2, 0.1)
    full = fm.evaluate(lo, 0.2, 0.1)
    assert_allclose(half.drawbar_pull_N, 0.5 * full.drawbar_pull_N, rtol=1e-12)
    top = fm.evaluate(1e4, 5.0, 3.0)
    edge = fm.evaluate(fm.loads_N[-1], fm.slips[-1], fm.slip_angles_rad[-1])
    assert_allclose(top.torque_Nm, edge.torque_Nm, rtol=1e-12)
    assert_allclose(top.lateral_N, edge.lateral_N, rtol=1e-12)


def test_save_load_and_cache(tmp_path):
    wheel, soil = CASES["wh2"]
    small = dict(loads_N=np.geomspace(10.0, 150.0, 6), slips=np.linspace(-0.2, 0.6, 9),
                 slip_angles_rad=np.radians(np.linspace(-30.0, 30.0, 7)))
    fm = ForceMap(wheel, soil, **small)
    path = tmp_path / "map.npz"
    fm.save(path)
    back = ForceMap.from_file(path, wheel, soil)
    for a, b in ((back.evaluate(60.0, 0.13, 0.05), fm.evaluate(60.0, 0.13, 0.05)),):
        assert_allclose(a.drawbar_pull_N, b.drawbar_pull_N, rtol=1e-14)
        assert_allclose(a.lateral_N, b.lateral_N, rtol=1e-14)
    other = SoilParams.ding_simulant_wh1()
    with pytest.raises(ConfigError, match="was built for other wheel or soil parameters"):
        ForceMap.from_file(path, wheel, other)
    cache = tmp_path / "cache.npz"
    first = ForceMap.cached(cache, wheel, soil, **small)
    assert cache.exists()
    second = ForceMap.cached(cache, wheel, soil, **small)
    assert_allclose(second.evaluate(60.0, 0.1).torque_Nm, first.evaluate(60.0, 0.1).torque_Nm,
                    rtol=1e-14)
    # Other grids: rebuilt, not the stale file.
    third = ForceMap.cached(cache, wheel, soil, loads_N=np.geomspace(10.0, 150.0, 8),
                            slips=small["slips"], slip_angles_rad=small["slip_angles_rad"])
    assert third.loads_N.size == 8


def test_invalid_grids_raise():
    wheel, soil = CASES["wh2"]
    with pytest.raises(ConfigError, match="ForceMap.slips must be at least 4 finite"):
        ForceMap(wheel, soil, slips=[0.0, 0.2, 0.1, 0.3])
    with pytest.raises(ConfigError, match=r"ForceMap.loads_N must be > 0"):
        ForceMap(wheel, soil, loads_N=[0.0, 10.0, 20.0, 40.0])
    with pytest.raises(ConfigError, match=r"slip_angles_rad must lie inside"):
        ForceMap(wheel, soil, slip_angles_rad=[-math.pi / 2, 0.0, 0.5, 1.0])


def test_inverse_slip_map(case):
    wheel, soil, fm = case
    rng = np.random.default_rng(123)
    n = 2000
    load = rng.uniform(5.0, 250.0, n)
    s = rng.uniform(-0.5, 0.9, n)
    dp = forces_at_load(load, s, 0.0, wheel, soil).drawbar_pull_N
    s_map, ok = fm.slip_for_drawbar_pull(load, dp)
    assert ok.mean() > 0.9  # the rest lie past the DP peak (falling branch)
    dp_back = forces_at_load(load[ok], s_map[ok], 0.0, wheel, soil).drawbar_pull_N
    err = np.abs(dp_back - dp[ok]) / load[ok]
    assert err.max() <= ERROR_BOUND["inverse_drawbar_pull"], err.max()
    s_exact, _, ok_exact = slip_for_forces(load, dp, wheel, soil)
    low = ok & ok_exact & (s_exact < 0.3)
    assert np.max(np.abs(s_map[low] - s_exact[low])) < 0.02
    # Beyond the peak or bad input: not ok, finite slip.
    s_hi, ok_hi = fm.slip_for_drawbar_pull(80.0, 500.0)
    assert ok_hi is False and np.isfinite(s_hi)
    assert fm.slip_for_drawbar_pull(-1.0, 5.0) == (0.0, False)
    assert fm.slip_for_drawbar_pull(80.0, float("nan")) == (0.0, False)
