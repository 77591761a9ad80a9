"""The tabulated force map with combined slip and with the strength / sinkage sensitivities."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from slipctl.errors import ConfigError
from slipctl.force_balance import shared_force_map
from slipctl.force_map import ERROR_BOUND, SENSITIVITY_ERROR_BOUND, ForceMap
from slipctl.params import RoverParams, SoilParams
from slipctl.terramechanics import ContactModel, forces_at_load

ROVER = RoverParams.ishigami_testbed()
WHEEL = ROVER.wheel
SOIL = SoilParams.ding_simulant_testbed()
CONTACT = ContactModel(combined_slip=True, bulldozing=True)
LOAD = ROVER.weight_N / 4.0
ATTR = {"drawbar_pull": "drawbar_pull_N", "lateral": "lateral_N", "torque": "torque_Nm",
        "sinkage_m": "sinkage_m", "theta1_rad": "theta1_rad"}


@pytest.fixture(scope="module")
def fm():
    # The map the realistic plant uses (built once per process).
    return shared_force_map(WHEEL, SOIL, CONTACT, True, LOAD)


def _points(n, seed):
    rng = np.random.default_rng(seed)
    load = rng.uniform(0.15, 2.9, n) * LOAD
    s = rng.uniform(-0.5, 0.9, n)
    beta = np.radians(rng.uniform(-60.0, 60.0, n))
    return rng, load, s, beta


def _errors(got, exact, load):
    scale = {"drawbar_pull": load, "lateral": load, "torque": load * WHEEL.radius_m,
             "sinkage_m": 1.0, "theta1_rad": 1.0}
    return {k: np.abs(getattr(got, a) - getattr(exact, a)) / scale[k] for k, a in ATTR.items()}


def test_combined_map_is_within_the_stated_error(fm):
    _, load, s, beta = _points(2500, 7)
    err = _errors(fm.evaluate(load, s, beta), forces_at_load(load, s, beta, WHEEL, SOIL,
                                                             contact=CONTACT), load)
    far = np.abs(s) >= 0.05
    for key, e in err.items():
        assert e.max() <= ERROR_BOUND["all"][key], (key, e.max())
        assert e[far].max() <= ERROR_BOUND["far"][key], (key, e[far].max())


def test_drawbar_pull_and_torque_of_the_map_depend_on_the_slip_angle(fm):
    f = fm.evaluate(LOAD, 0.3, np.radians([0.0, 20.0, 40.0]))
    assert np.all(np.diff(f.drawbar_pull_N) < 0) and np.all(np.diff(f.torque_Nm) < 0)


def test_strength_and_sinkage_slip_within_the_stated_error(fm):
    rng, load, s, beta = _points(2500, 8)
    k = rng.uniform(0.7, 1.3, s.size)
    sz = s * rng.uniform(0.0, 1.0, s.size)
    exact = forces_at_load(load, s, beta, WHEEL, SOIL, contact=CONTACT, strength=k,
                           sinkage_slip=sz)
    err = _errors(fm.evaluate(load, s, beta, strength=k, sinkage_slip=sz), exact, load)
    for key, e in err.items():
        assert e.max() <= SENSITIVITY_ERROR_BOUND[key], (key, e.max())
    # The corrections matter: without them the error is many times larger.
    plain = _errors(fm.evaluate(load, s, beta), exact, load)
    assert plain["drawbar_pull"].max() > 5 * err["drawbar_pull"].max()


def test_modifiers_need_the_sensitivity_tables():
    small = ForceMap(WHEEL, SOIL, contact=CONTACT, loads_N=np.geomspace(10.0, 60.0, 5),
                     slips=np.linspace(-0.2, 0.6, 9), slip_angles_rad=np.radians([-30, -10, 0,
                                                                                  10, 30]))
    with pytest.raises(ConfigError, match="sensitivities=True"):
        small.evaluate(30.0, 0.2, 0.1, strength=0.9)


def test_combined_casadi_function_matches_the_numeric_map(fm):
    f = fm.casadi_function()
    out = f(LOAD, 0.2, 0.15)
    num = fm.evaluate(LOAD, 0.2, 0.15)
    for i, k in enumerate(("drawbar_pull_N", "lateral_N", "torque_Nm", "sinkage_m",
                           "theta1_rad")):
        assert_allclose(float(out[i]), getattr(num, k), rtol=1e-12)
    # Differentiable in the slip angle (DP depends on it with combined slip).
    x = ca.MX.sym("x", 3)
    dp_db = ca.Function("j", [x], [ca.jacobian(f(x[0], x[1], x[2])[0], x)])([LOAD, 0.2, 0.15])
    assert float(dp_db[2]) < 0.0


def test_save_and_load_keep_contact_and_sensitivities(tmp_path):
    grids = dict(loads_N=np.geomspace(10.0, 60.0, 5), slips=np.linspace(-0.2, 0.6, 9),
                 slip_angles_rad=np.radians([-30.0, -10.0, 0.0, 10.0, 30.0]))
    fm = ForceMap(WHEEL, SOIL, contact=CONTACT, sensitivities=True, **grids)
    path = tmp_path / "m.npz"
    fm.save(path)
    back = ForceMap.from_file(path, WHEEL, SOIL, contact=CONTACT, sensitivities=True)
    a = back.evaluate(30.0, 0.2, 0.1, strength=0.9, sinkage_slip=0.1)
    b = fm.evaluate(30.0, 0.2, 0.1, strength=0.9, sinkage_slip=0.1)
    assert_allclose(a.drawbar_pull_N, b.drawbar_pull_N, rtol=1e-14)
    with pytest.raises(ConfigError, match="contact options"):
        ForceMap.from_file(path, WHEEL, SOIL)
