"""Run configurations: validation, overrides, grids and building the run's objects."""

import math

import pytest

from experiments.config import config_hash, expand, parse_value
from experiments.scenario import build_controller, build_scenario
from slipctl.controllers import NoControl, SlipCompensationController
from slipctl.errors import ConfigError


def test_defaults_reproduce_the_papers_scenario():
    (spec,) = expand({})
    sc = build_scenario(spec.config)
    assert sc.rover.mass_kg == 13.5 and sc.path.length_m == pytest.approx(1.07)
    assert sc.terrain.downhill_rad == pytest.approx(-math.pi / 2)
    assert isinstance(build_controller(sc), SlipCompensationController)


def test_the_laws_slip_angle_source_reaches_the_controller():
    for value in ("per_wheel", "axle_mean"):
        (spec,) = expand({"controller": {"slip_angles": value}})
        assert build_controller(build_scenario(spec.config)).slip_angles == value
    with pytest.raises(ConfigError, match=r"'controller.slip_angles' = 'mean'"):
        expand({"controller": {"slip_angles": "mean"}})


@pytest.mark.parametrize(("data", "match"), [
    ({"terrain": {"slop_deg": 5}}, r"unknown key 'terrain.slop_deg' \(did you mean 'slope_deg'\?\)"),
    ({"speed": 3}, r"unknown key 'speed'"),
    ({"rover": {"masss_kg": 3}}, r"unknown key 'rover.masss_kg' \(did you mean 'mass_kg'\?\)"),
    ({"rover": {"wheel": {"radius": 0.1}}}, r"unknown key 'rover.wheel.radius'"),
    ({"controller": {"kind": "pid"}}, r"'controller.kind' = 'pid' is not one of: 'none', 'paper'"),
    ({"terrain": {"slope_deg": "steep"}}, r"'terrain.slope_deg' = 'steep' has the wrong type"),
    ({"terrain": {"slope_deg": 80.0}}, r"'terrain.slope_deg' = 80.0 is out of range"),
    ({"seed": True}, r"'seed' = True has the wrong type"),
    ({"terrain": 5}, r"'terrain' must be a table"),
    ({"grid": {"terrain.slope": [1]}}, r"unknown key 'terrain.slope'"),
    ({"grid": {"seed": []}}, r"grid 'seed' must be a non-empty list"),
])
def test_bad_configs_name_the_key(data, match):
    with pytest.raises(ConfigError, match=match):
        expand(data)


def test_dataclass_values_are_checked_when_built():
    (spec,) = expand({"rover": {"wheel": {"radius_m": -0.05}}})
    with pytest.raises(ConfigError, match=r"^'rover.wheel': WheelParams.radius_m = -0.05 is out of range"):
        build_scenario(spec.config)
    (spec,) = expand({"soil": {"preset": "clay"}})
    with pytest.raises(ConfigError, match=r"'soil.preset' = 'clay' is not one of"):
        build_scenario(spec.config)


def test_preset_fields_and_degree_aliases():
    (spec,) = expand({"rover": {"mass_kg": 20.0, "steer_limit_deg": 45.0,
                                "wheel": {"radius_m": 0.06}},
                      "soil": {"friction_angle_deg": 30.0}})
    sc = build_scenario(spec.config)
    assert sc.rover.mass_kg == 20.0
    assert sc.rover.steer_limit_rad == pytest.approx(math.pi / 4)
    assert sc.rover.wheel.radius_m == 0.06 and sc.rover.wheel.width_m == 0.064  # rest of preset kept
    assert sc.soil.friction_angle_rad == pytest.approx(math.radians(30.0))


def test_grid_expands_to_the_cartesian_product_in_order():
    specs = expand({"grid": {"controller.kind": ["none", "paper"], "seed": [1, 2, 3]}})
    assert [(s.varying["controller.kind"], s.varying["seed"]) for s in specs] == [
        ("none", 1), ("none", 2), ("none", 3), ("paper", 1), ("paper", 2), ("paper", 3)]
    assert len({s.run_id for s in specs}) == 6
    assert isinstance(build_controller(build_scenario(specs[0].config)), NoControl)


def test_set_overrides_values_and_replace_grid_entries():
    data = {"grid": {"terrain.slope_deg": [5.0, 10.0], "seed": [1, 2]}}
    specs = expand(data, ["terrain.slope_deg=7.5", "controller.gains.k1=3", "path.kind='arc'"])
    assert len(specs) == 2
    assert all(s.config["terrain"]["slope_deg"] == 7.5 for s in specs)
    assert specs[0].config["controller"]["gains"]["k1"] == 3
    assert specs[0].config["path"]["kind"] == "arc"
    specs = expand({}, ["grid.seed=[4,5,6]"])
    assert [s.config["seed"] for s in specs] == [4, 5, 6]
    with pytest.raises(ConfigError, match=r"unknown key 'terrain.slop_deg'"):
        expand({}, ["terrain.slop_deg=3"])
    with pytest.raises(ConfigError, match=r"--set expects key.path=value"):
        expand({}, ["terrain.slope_deg"])


def test_parse_value_reads_toml_scalars_and_falls_back_to_strings():
    assert parse_value("10") == 10 and parse_value("1.5") == 1.5 and parse_value("true") is True
    assert parse_value("[1, 2]") == [1, 2] and parse_value("paper") == "paper"


def test_config_hash_is_stable_and_sensitive():
    (a,) = expand({})
    (b,) = expand({})
    (c,) = expand({"seed": 1})
    assert config_hash(a.config) == config_hash(b.config) != config_hash(c.config)


@pytest.mark.parametrize(("over", "match"), [
    ({"control_period_s": 0.25},
     r"^'control_period_s' = 0.25 must be a whole multiple \(>= 1\) of 'sim.dt_s' = 0.1"),
    ({"control_period_s": 0.04},
     r"^'control_period_s' = 0.04 must be a whole multiple \(>= 1\) of 'sim.dt_s' = 0.1"),
    ({"control_period_s": 0.5, "sim": {"dt_s": 0.3}},
     r"^'control_period_s' = 0.5 must be a whole multiple \(>= 1\) of 'sim.dt_s' = 0.3"),
    ({"estimator": {"calibration_s": 0.05}},
     r"^'estimator.calibration_s' = 0.05 must be a whole multiple of 'sim.dt_s' = 0.1"),
    ({"estimator": {"calibration_s": 5.02}},
     r"^'estimator.calibration_s' = 5.02 must be a whole multiple of 'sim.dt_s' = 0.1"),
])
def test_the_control_period_and_the_calibration_are_whole_steps(over, match):
    # The loop steps at sim.dt_s: a period between two multiples would silently be another.
    from experiments.scenario import check_config

    (spec,) = expand(over)
    with pytest.raises(ConfigError, match=match):
        check_config(spec.config)


@pytest.mark.parametrize(("over", "control", "calibration"), [
    ({}, 5, 0),
    ({"control_period_s": 0.3}, 3, 0),       # 0.3 / 0.1 = 2.9999999999999996
    ({"control_period_s": 0.1}, 1, 0),
    ({"control_period_s": 0.7, "sim": {"dt_s": 0.05}}, 14, 0),
    ({"estimator": {"calibration_s": 5.0}}, 5, 50),
    ({"estimator": {"calibration_s": 0.3}, "sim": {"dt_s": 0.1}}, 5, 3),
])
def test_whole_multiples_within_rounding_give_their_step_counts(over, control, calibration):
    from experiments.scenario import calibration_steps, check_config, control_steps

    (spec,) = expand(over)
    check_config(spec.config)
    assert control_steps(spec.config) == control
    assert calibration_steps(spec.config) == calibration


@pytest.mark.parametrize(("item", "in_a_file"), [
    ("terrain={slope_deg=5.0}", {"terrain": {"slope_deg": 5.0}}),
    ("sim={dt_s=0.05}", {"sim": {"dt_s": 0.05}}),
    ("estimator={kind='mocap', mocap={position_noise_std_m=0.002}}",
     {"estimator": {"kind": "mocap", "mocap": {"position_noise_std_m": 0.002}}}),
    ("sim.initial={yaw_std_deg=2.0}", {"sim": {"initial": {"yaw_std_deg": 2.0}}}),
])
def test_a_table_given_with_set_is_merged_like_a_table_in_a_file(item, in_a_file):
    # --set 'terrain={slope_deg=5.0}' means what a [terrain] table with that key means in a
    # file: the table's other keys keep their values.
    from experiments.config import DEFAULTS
    from experiments.scenario import check_config

    (spec,) = expand({}, [item])
    (from_file,) = expand(in_a_file)
    assert spec.config == from_file.config
    (table,) = in_a_file
    assert set(spec.config[table]) == set(DEFAULTS[table])
    check_config(spec.config)


def test_a_table_given_with_set_wins_over_the_grid_of_what_it_sets():
    runs = expand({"grid": {"terrain.slope_deg": [3.0, 6.0], "seed": [1, 2]}},
                  ["terrain={slope_deg=5.0}"])
    assert [(r.config["terrain"]["slope_deg"], r.config["seed"]) for r in runs] == [
        (5.0, 1), (5.0, 2)]
