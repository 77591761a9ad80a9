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


@pytest.mark.parametrize(("data", "match"), [
    ({"terrain": {"slope_deg": 60.001}}, r"^'terrain.slope_deg' = 60.001 is out of range: "
                                         r"must be in \[0, 60\]$"),
    ({"terrain": {"slope_deg": -0.5}}, r"^'terrain.slope_deg' = -0.5 is out of range: "
                                       r"must be in \[0, 60\]$"),
    ({"sim": {"dt_s": 0.0}}, r"^'sim.dt_s' = 0.0 is out of range: must be in \(0, 1\]$"),
    ({"duration_s": math.inf}, r"^'duration_s' = inf is out of range: must be in \(0, inf\)$"),
    ({"terrain": {"slope_deg": math.nan}}, r"^'terrain.slope_deg' = nan is out of range"),
    ({"path": {"radius_m": -math.inf}}, r"^'path.radius_m' = -inf is out of range: "
                                        r"must be in \(-inf, inf\)$"),
])
def test_values_outside_their_range_or_not_finite_are_refused_with_the_range(data, match):
    with pytest.raises(ConfigError, match=match):
        expand(data)


def test_the_ends_of_a_closed_range_are_accepted():
    (spec,) = expand({"terrain": {"slope_deg": 60.0}, "sim": {"dt_s": 1.0},
                      "sensors": {"imprint": {"wheel": 4, "rate_hz": 100.0}}})
    assert spec.config["terrain"]["slope_deg"] == 60.0 and spec.config["sim"]["dt_s"] == 1.0


def test_an_unknown_key_in_a_list_of_tables_names_its_place_and_the_nearest_key():
    from experiments.scenario import build_faults
    from slipctl.params import SoilParams

    (spec,) = expand({"faults": {"dropouts": [{"sensor": "imu", "t_start_s": 1.0,
                                               "t_end_s": 2.0},
                                              {"sensr": "imu", "t_start_s": 1.0}]}})
    with pytest.raises(ConfigError, match=r"^unknown key 'faults.dropouts\[1\].sensr' "
                                          r"\(did you mean 'sensor'\?\); known: sensor"):
        build_faults(spec.config, SoilParams.ding_simulant_testbed())


def test_the_supervisors_tipping_margin_is_given_in_degrees():
    from experiments.config import build_supervisor_limits

    limits = build_supervisor_limits({"enabled": True, "tip_margin_deg": 12.0,
                                      "max_distance_error_m": False})
    assert limits.tip_margin_rad == pytest.approx(math.radians(12.0), rel=1e-15)
    assert limits.max_distance_error_m is None
    assert build_supervisor_limits({"tip_margin_deg": False}).tip_margin_rad is None
    with pytest.raises(ConfigError, match=r"'controller.supervisor.slip_limit' = true"):
        build_supervisor_limits({"slip_limit": True})


def test_the_start_is_offset_to_the_left_of_the_path_by_the_drawn_lateral_error():
    """The initial offset is drawn from the run's 'initial' stream and taken to the left of the
    path's start (positive l_e); the heading error is added to the path's direction."""
    from experiments.scenario import build_run, random_streams

    (spec,) = expand({"path": {"heading_deg": 30.0},
                      "sim": {"initial": {"lateral_std_m": 0.01, "yaw_std_deg": 2.0}},
                      "seed": 7})
    parts = build_run(spec.config)
    rng = random_streams(7)["initial"]
    lateral = rng.normal(0.0, 0.01)
    yaw_err = rng.normal(0.0, math.radians(2.0))
    sim, path = parts.simulator, parts.scenario.path
    pp = path.project(sim.truth.x_m, sim.truth.y_m)
    assert pp.l_e_m == pytest.approx(lateral, abs=1e-12) and abs(lateral) > 1e-3
    assert pp.progress_m == pytest.approx(0.0, abs=1e-12)
    assert sim.truth.yaw_rad == pytest.approx(math.radians(30.0) + yaw_err, abs=1e-12)


def test_the_imaged_wheel_is_numbered_from_one():
    from experiments.scenario import build_run

    (spec,) = expand({"sensors": {"imprint": {"enabled": True, "wheel": 3}}})
    assert build_run(spec.config).simulator.imprint_camera.wheel_index == 2


def test_the_imprint_cameras_track_offset_is_the_nearest_visible_stretch_or_the_one_given():
    """'nearest' is the wheel radius plus half the image's along-track extent; a number is taken
    as it is."""
    from experiments.scenario import build_run
    from sim.imprint import ImprintCameraSensor

    (near,) = expand({"sensors": {"imprint": {"enabled": True}}})
    parts = build_run(near.config)
    cam, wheel = parts.simulator.imprint_camera, parts.scenario.rover.wheel
    assert cam.track_offset_m == pytest.approx(ImprintCameraSensor(wheel).track_offset_m,
                                               rel=1e-15)
    assert cam.track_offset_m > wheel.radius_m + 0.05   # half of a 15 cm image beyond the rim
    (given,) = expand({"sensors": {"imprint": {"enabled": True, "track_offset_m": 0.06}}})
    assert build_run(given.config).simulator.imprint_camera.track_offset_m == 0.06
    (zero,) = expand({"sensors": {"imprint": {"enabled": True, "track_offset_m": 0}}})
    assert build_run(zero.config).simulator.imprint_camera.track_offset_m == 0.0


@pytest.mark.parametrize(("value", "match"), [
    (-0.01, r"^'sensors.imprint.track_offset_m' = -0.01 is out of range: must be in \[0, 10\]$"),
    (11.0, r"^'sensors.imprint.track_offset_m' = 11.0 is out of range"),
    ("near", r"^'sensors.imprint.track_offset_m' = 'near' is not one of: 'nearest', or a "
             r"number in \[0, 10\]$"),
    (True, r"^'sensors.imprint.track_offset_m' = True has the wrong type"),
])
def test_a_bad_imprint_track_offset_is_refused_naming_the_key(value, match):
    with pytest.raises(ConfigError, match=match):
        expand({"sensors": {"imprint": {"track_offset_m": value}}})


def test_an_unknown_key_suggests_a_known_key_that_is_only_roughly_alike():
    with pytest.raises(ConfigError, match=r"unknown key 'terrain.slope' \(did you mean "
                                          r"'slope_deg'\?\)"):
        expand({"terrain": {"slope": 5.0}})


def test_an_angle_in_degrees_must_be_a_number():
    from experiments.scenario import build_scenario

    (spec,) = expand({"rover": {"steer_limit_deg": True}})
    with pytest.raises(ConfigError, match=r"^'rover.steer_limit_deg' = True must be a number "
                                          r"\(degrees\)$"):
        build_scenario(spec.config)


def test_a_period_needs_at_least_its_fewest_steps():
    from experiments.scenario import whole_steps

    (spec,) = expand({})
    assert whole_steps(spec.config, "estimator.calibration_s", 0.0, 0) == 0
    with pytest.raises(ConfigError, match=r"^'control_period_s' = 0.0 must be a whole multiple "
                                          r"\(>= 1\) of 'sim.dt_s' = 0.1$"):
        whole_steps(spec.config, "control_period_s", 0.0, 1)
    with pytest.raises(ConfigError, match=r"\(>= 3\)"):
        whole_steps(spec.config, "control_period_s", 0.2, 3)
    assert whole_steps(spec.config, "control_period_s", 0.3, 3) == 3


def test_the_controller_is_built_as_configured_and_wrapped_by_an_enabled_supervisor():
    from slipctl.controllers import SafetySupervisor

    (spec,) = expand({"controller": {"kind": "none", "omega_radps": 1.3}})
    c = build_controller(build_scenario(spec.config))
    assert isinstance(c, NoControl) and c.omega_radps == 1.3
    (spec,) = expand({"controller": {"kind": "none", "supervisor": {"enabled": True,
                                                                    "slip_limit": 0.7}}})
    c = build_controller(build_scenario(spec.config))
    assert isinstance(c, SafetySupervisor) and isinstance(c.inner, NoControl)
    assert c.limits.slip_limit == 0.7
