"""The node's parameter file: TOML or ROS parameter file, validated like a run configuration."""

import pytest

from slipctl.errors import ConfigError
from slipctl_ros.settings import REQUIRED_BY_ESTIMATOR, NodeConfig, NodeSettings, load_node_config

TOML = """
control_period_s = 0.5
[controller]
kind = "none"
omega_radps = 0.7
[ros]
estimator_period_s = 0.05
wheel_signs = [1, 1, -1, -1]
steer_joints = ["fl_steer", "rl_steer", "rr_steer", "fr_steer"]
"""

YAML = """
slipctl:
  ros__parameters:
    control_period_s: 0.5
    controller.kind: none
    controller:
      omega_radps: 0.7
    ros:
      estimator_period_s: 0.05
      wheel_signs: [1, 1, -1, -1]
      steer_joints: [fl_steer, rl_steer, rr_steer, fr_steer]
"""


def test_toml_and_ros_parameter_file_give_the_same_configuration(tmp_path):
    pytest.importorskip("yaml")
    (tmp_path / "p.toml").write_text(TOML)
    (tmp_path / "p.yaml").write_text(YAML)
    a = load_node_config(tmp_path / "p.toml")
    b = load_node_config(tmp_path / "p.yaml", node_name="slipctl")
    assert a == b
    assert a.run["controller"] == {**a.run["controller"], "kind": "none", "omega_radps": 0.7}
    assert a.ros.wheel_signs == (1.0, 1.0, -1.0, -1.0)
    assert a.ros.steer_joints[0] == "fl_steer"
    assert a.control_every == 10


def test_wildcard_section_of_a_ros_parameter_file(tmp_path):
    pytest.importorskip("yaml")
    (tmp_path / "p.yaml").write_text("/**:\n  ros__parameters:\n    controller.kind: none\n")
    assert load_node_config(tmp_path / "p.yaml").run["controller"]["kind"] == "none"


def test_defaults_and_overrides():
    cfg = load_node_config(None, ["ros.estimator_period_s=0.25", "controller.kind=none"])
    assert cfg.ros.estimator_period_s == 0.25 and cfg.control_every == 2
    assert cfg.run["controller"]["kind"] == "none"
    assert cfg.ros.required_for("mocap") == REQUIRED_BY_ESTIMATOR["mocap"]
    assert NodeSettings(required_topics=("imu",)).required_for("mocap") == ("imu",)


@pytest.mark.parametrize("override, match", [
    ("ros.estimator_perod_s=0.1", "unknown key 'ros.estimator_perod_s'.*estimator_period_s"),
    ("ros.wheel_signs=[1, 2, 1, 1]", "wheel_signs.*1 or -1"),
    ("ros.steer_joints=['a', 'a', 'b', 'c']", "names a joint twice"),
    ("ros.required_topics=['gps']", "'gps' is not one of"),
    ("ros.estimator_period_s=0.3", "whole multiple"),
    ("ros.imu_timeout_s=0", r"imu_timeout_s = 0.*\(0, 3600\]"),
    ("controler.kind=none", "unknown key 'controler.kind'"),
    ("grid.seed=[1, 2]", "one configuration"),
])
def test_bad_parameters_are_named(override, match):
    with pytest.raises(ConfigError, match=match):
        load_node_config(None, [override])


def test_a_grid_in_the_file_is_refused(tmp_path):
    (tmp_path / "p.toml").write_text("[grid]\nseed = [1, 2]\n")
    with pytest.raises(ConfigError, match="one configuration"):
        load_node_config(tmp_path / "p.toml")


def test_a_node_config_built_directly_checks_its_control_period():
    # The check is the config's own, not only the loader's: a NodeConfig built in code with a
    # control period of 2.5 ticks would otherwise run the controller every 2 or 3 ticks.
    good = load_node_config(None, ["controller.kind=none"])
    bad_run = {**good.run, "control_period_s": 0.25}
    with pytest.raises(ConfigError, match=r"control_period_s = 0.25 must be a whole multiple of "
                                          r"ros.estimator_period_s = 0.1"):
        NodeConfig(bad_run, good.ros)
    assert NodeConfig({**good.run, "control_period_s": 0.3}, good.ros).control_every == 3
