"""Parameter dataclasses: presets carry the papers' values; invalid values name field and range."""

import dataclasses
import math

import pytest
from numpy.testing import assert_allclose

from slipctl.errors import ConfigError
from slipctl.params import PaperGains, RoverParams, SoilParams, WheelParams


def test_presets_hold_the_papers_values():
    wh2 = WheelParams.ding_wh2(lug_height_m=0.010)
    assert (wh2.radius_m, wh2.width_m, wh2.n_lugs, wh2.shear_coefficient) == (0.15735, 0.165, 30, 0.65)
    assert WheelParams.ding_wh2(0.005).shear_coefficient == 0.05
    assert WheelParams.ding_wh2(0.012).shear_coefficient == 0.5  # no fit: λ_s4
    wh1 = WheelParams.ding_wh1(lug_height_m=0.015)
    assert (wh1.radius_m, wh1.n_lugs, wh1.lug_height_m) == (0.135, 24, 0.015)
    assert_allclose(wh2.shearing_radius_m, 0.15735 + 0.65 * 0.010)
    soil = SoilParams.ding_simulant_wh2()
    assert (soil.k_c, soil.k_phi, soil.n0, soil.n1, soil.shear_modulus_m) == (
        15.6e3, 2407.4e3, 0.81, 1.16, 0.011)
    assert_allclose(math.degrees(soil.friction_angle_rad), 31.9)
    assert soil.lateral_shear_modulus == soil.shear_modulus_m
    rover = RoverParams.ishigami_testbed()
    assert (2 * rover.half_wheelbase_m, 2 * rover.half_tread_m, rover.mass_kg) == (0.44, 0.30, 13.5)
    assert (2 * rover.wheel.radius_m, rover.wheel.width_m) == (0.10, 0.064)
    assert_allclose(rover.steer_limit_rad, math.pi / 2)
    g = PaperGains.table1()
    assert (g.k1, g.k2, g.k3, g.k4, g.k5, g.k6, g.v_d_mps) == (10.0, 2.0, 0.30, 0.10, 0.30, 0.0, 0.045)


@pytest.mark.parametrize(("make", "match"), [
    (lambda: WheelParams(radius_m=-0.1, width_m=0.1),
     r"WheelParams.radius_m = -0.1 is out of range: must be in \(0, inf\)"),
    (lambda: WheelParams(radius_m=0.0, width_m=0.1), r"WheelParams.radius_m = 0 is out of range"),
    (lambda: WheelParams(radius_m=0.1, width_m=0.1, shear_coefficient=1.2),
     r"WheelParams.shear_coefficient = 1.2 is out of range: must be in \[0, 1\]"),
    (lambda: WheelParams(radius_m=math.nan, width_m=0.1), r"WheelParams.radius_m = nan is not finite"),
    (lambda: WheelParams(radius_m=0.1, width_m=0.1, n_lugs=2.5),
     r"WheelParams.n_lugs = 2.5 is not an integer"),
    (lambda: WheelParams(radius_m=0.1, width_m="wide"), r"WheelParams.width_m = 'wide' is not a number"),
    (lambda: dataclasses.replace(SoilParams.ding_simulant_wh1(), friction_angle_rad=2.0),
     r"SoilParams.friction_angle_rad = 2 is out of range"),
    (lambda: dataclasses.replace(SoilParams.ding_simulant_wh1(), c2=-0.6), r"maximum-stress angle"),
    (lambda: dataclasses.replace(RoverParams.ishigami_testbed(), mass_kg=0.0), r"RoverParams.mass_kg = 0"),
    (lambda: dataclasses.replace(RoverParams.ishigami_testbed(), wheel=None), r"RoverParams.wheel"),
    (lambda: PaperGains(k1=-1.0), r"PaperGains.k1 = -1 is out of range: must be in \[0, 1e\+06\]"),
    (lambda: PaperGains(s_ref=0.95), r"PaperGains.s_ref = 0.95 is out of range"),
])
def test_invalid_values_raise_config_error_naming_field_and_range(make, match):
    with pytest.raises(ConfigError, match=match):
        make()


def test_params_are_frozen_and_replace_revalidates():
    w = WheelParams.ishigami_testbed()
    with pytest.raises(dataclasses.FrozenInstanceError):
        w.radius_m = 0.2  # type: ignore[misc]
    assert dataclasses.replace(w, radius_m=0.06).radius_m == 0.06
    with pytest.raises(ConfigError, match="lug_height_m"):
        dataclasses.replace(w, lug_height_m=0.5)


def test_numpy_integers_are_integers_and_booleans_are_not():
    import numpy as np

    from slipctl._validate import check_int

    for value in (np.int64(20), np.int32(20), np.uint8(20), 20, 20.0):
        got = check_int("Owner", "count", value, 2, 500)
        assert got == 20 and type(got) is int
    for value in (True, np.bool_(True)):
        with pytest.raises(ConfigError, match=r"Owner.count = .* is not an integer: must be in \[0, 5\]"):
            check_int("Owner", "count", value, 0, 5)
    with pytest.raises(ConfigError,
                       match=r"Owner.count = 600 is out of range: must be an integer in \[2, 500\]"):
        check_int("Owner", "count", np.int64(600), 2, 500)
    wheel = WheelParams(radius_m=0.1, width_m=0.1, n_lugs=np.int64(12))
    assert wheel.n_lugs == 12 and type(wheel.n_lugs) is int


@pytest.mark.parametrize("value", [10**400, -10**400], ids=["huge", "minus_huge"])
def test_an_integer_too_large_for_a_float_names_the_field_and_the_range(value):
    with pytest.raises(ConfigError, match=r"PaperGains.k1 = .* is not finite: must be in \[0, 1e\+06\]"):
        PaperGains(k1=value)
    with pytest.raises(ConfigError, match=r"WheelParams.n_lugs = .* is out of range: must be an integer"):
        WheelParams(radius_m=0.1, width_m=0.1, n_lugs=value)
