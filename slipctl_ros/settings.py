"""The node's parameters and the loading of its parameter file.

One file configures a node: the keys of a run configuration that a rover shares with a run
(``control_period_s``, ``rover``, ``soil``, ``controller``, ``estimator``, ``sensors``, ``path``;
see :mod:`experiments.config`) and a ``[ros]`` table with what only the node has (:class:`NodeSettings`).
The same file drives ``slipctl ros-sim``, which also reads the simulator's keys; the node ignores
those. A run configuration's keys are validated exactly as for ``slipctl run``.

The file is TOML, or a ROS 2 parameter file (YAML): ``<node name or /**>: ros__parameters:``
with the same tables nested or as dotted names (``controller.kind: paper``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from slipctl._validate import check_range
from slipctl.errors import ConfigError

#: The node's input topics (relative names: a namespace or remapping moves them).
IMU, JOINT_STATES, POSE_FIX, VISUAL_ODOMETRY, IMPRINT_IMAGE, PATH = (
    "imu", "joint_states", "pose_fix", "visual_odometry", "imprint/image", "path")
SENSOR_TOPICS = (IMU, JOINT_STATES, POSE_FIX, VISUAL_ODOMETRY, IMPRINT_IMAGE)
#: Its output topics.
STEERING_COMMANDS, WHEEL_COMMANDS = "steering_controller/commands", "wheel_controller/commands"
SLIP_STATE, ODOM, DIAGNOSTICS = "slip_state", "odom", "diagnostics"

#: Input topics without which an estimator kind cannot estimate (the default of
#: ``ros.required_topics``): the motion-capture estimator lives on the pose fix, the EKF on the
#: IMU and the joint encoders.
REQUIRED_BY_ESTIMATOR: dict[str, tuple[str, ...]] = {
    "mocap": (POSE_FIX,),
    "ekf": (IMU, JOINT_STATES),
}



def _names(owner: str, name: str, value: Any, n: int = 4) -> tuple[str, ...]:
    items = tuple(value) if isinstance(value, (list, tuple)) else (value,)
    if len(items) != n or not all(isinstance(v, str) and v for v in items):
        raise ConfigError(f"{owner}.{name} = {value!r} must be {n} non-empty names")
    if len(set(items)) != n:
        raise ConfigError(f"{owner}.{name} = {value!r} names a joint twice")
    return items


def _signs(owner: str, name: str, value: Any) -> tuple[float, ...]:
    items = tuple(value) if isinstance(value, (list, tuple)) else (value,) * 4
    if len(items) != 4 or any(isinstance(v, bool) or v not in (1, -1, 1.0, -1.0) for v in items):
        raise ConfigError(f"{owner}.{name} = {value!r} must be 4 signs, each 1 or -1")
    return tuple(float(v) for v in items)


@dataclass(frozen=True, slots=True, kw_only=True)
class NodeSettings:
    """What the node needs beyond a run configuration (the ``[ros]`` table).

    Parameters
    ----------
    node_name
        ROS node name.
    estimator_period_s
        Period of the node's tick [s]: every tick hands the messages that arrived (stamped up to
        now) to the estimator and publishes ``odom`` and ``slip_state``; every
        ``round(control_period_s / estimator_period_s)``-th tick also runs the controller and
        publishes the commands and ``diagnostics``.
    use_sim_time
        Take time from ``/clock`` (as when ``slipctl ros-sim`` drives the node).
    steer_joints, wheel_joints
        Names in ``joint_states`` of the steering and wheel joints, in the wheel order
        1 front-left, 2 rear-left, 3 rear-right, 4 front-right.
    steer_signs, wheel_signs
        +1 or −1 per joint: multiplies the joint's position/velocity/effort into slipctl's
        convention (steering positive to the left, wheel rate positive driving forward) and the
        commands back into the joint's.
    world_frame, base_frame
        Frame of the path and pose fix (the estimate's ``odom`` parent) and of the body.
    imu_timeout_s, joint_states_timeout_s, pose_fix_timeout_s, visual_odometry_timeout_s, imprint_timeout_s
        A topic whose last accepted message is older than this is stale [s].
    required_topics
        Topics without which the node commands a stop; empty list: the estimator kind's
        default (:data:`REQUIRED_BY_ESTIMATOR`).
    max_future_stamp_s
        A message stamped later than the node's clock by more than this is rejected [s].
    path_from_config
        Start with the run configuration's ``[path]`` instead of waiting for ``path``.
    """

    node_name: str = "slipctl"
    estimator_period_s: float = 0.1
    use_sim_time: bool = False
    steer_joints: tuple[str, ...] = ("steer_1", "steer_2", "steer_3", "steer_4")
    wheel_joints: tuple[str, ...] = ("wheel_1", "wheel_2", "wheel_3", "wheel_4")
    steer_signs: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    wheel_signs: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    world_frame: str = "odom"
    base_frame: str = "base_link"
    imu_timeout_s: float = 0.5
    joint_states_timeout_s: float = 0.5
    pose_fix_timeout_s: float = 2.5
    visual_odometry_timeout_s: float = 0.5
    imprint_timeout_s: float = 5.0
    required_topics: tuple[str, ...] = ()
    max_future_stamp_s: float = 0.5
    path_from_config: bool = False

    def __post_init__(self) -> None:
        o = "ros"
        for name in ("node_name", "world_frame", "base_frame"):
            v = getattr(self, name)
            if not (isinstance(v, str) and v):
                raise ConfigError(f"{o}.{name} = {v!r} must be a non-empty string")
        for name in ("use_sim_time", "path_from_config"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{o}.{name} = {getattr(self, name)!r} must be true or false")
        object.__setattr__(self, "estimator_period_s", check_range(
            o, "estimator_period_s", self.estimator_period_s, 1e-3, 10.0))
        for name in ("imu_timeout_s", "joint_states_timeout_s", "pose_fix_timeout_s",
                     "visual_odometry_timeout_s", "imprint_timeout_s", "max_future_stamp_s"):
            object.__setattr__(self, name, check_range(o, name, getattr(self, name), 0.0, 3600.0,
                                                       lo_open=True))
        object.__setattr__(self, "steer_joints", _names(o, "steer_joints", self.steer_joints))
        object.__setattr__(self, "wheel_joints", _names(o, "wheel_joints", self.wheel_joints))
        if set(self.steer_joints) & set(self.wheel_joints):
            raise ConfigError(f"{o}.steer_joints and {o}.wheel_joints share a name")
        object.__setattr__(self, "steer_signs", _signs(o, "steer_signs", self.steer_signs))
        object.__setattr__(self, "wheel_signs", _signs(o, "wheel_signs", self.wheel_signs))
        req = tuple(self.required_topics)
        for t in req:
            if t not in SENSOR_TOPICS:
                raise ConfigError(f"{o}.required_topics: {t!r} is not one of "
                                  f"{', '.join(SENSOR_TOPICS)}")
        object.__setattr__(self, "required_topics", req)

    def timeout_s(self, topic: str) -> float:
        """Age after which ``topic`` is stale [s]."""
        return {IMU: self.imu_timeout_s, JOINT_STATES: self.joint_states_timeout_s,
                POSE_FIX: self.pose_fix_timeout_s,
                VISUAL_ODOMETRY: self.visual_odometry_timeout_s,
                IMPRINT_IMAGE: self.imprint_timeout_s}[topic]

    def required_for(self, estimator_kind: str) -> tuple[str, ...]:
        """The required topics: as set, or the estimator kind's default."""
        return self.required_topics or REQUIRED_BY_ESTIMATOR.get(estimator_kind, ())


@dataclass(frozen=True)
class NodeConfig:
    """A loaded parameter file: the resolved run configuration and the node's settings."""

    run: dict[str, Any]
    ros: NodeSettings

    def __post_init__(self) -> None:
        # The node runs the controller on every n-th of its ticks: the control period must be
        # a whole number of them, however the configuration was built.
        period = self.run["control_period_s"]
        ratio = period / self.ros.estimator_period_s
        if ratio < 1 - 1e-9 or not math.isclose(ratio, round(ratio), rel_tol=0, abs_tol=1e-6):
            raise ConfigError(f"control_period_s = {period:g} must be a whole multiple of "
                              f"ros.estimator_period_s = {self.ros.estimator_period_s:g}")

    @property
    def control_every(self) -> int:
        """Control ticks are every this many node ticks (at least 1)."""
        return max(1, round(self.run["control_period_s"] / self.ros.estimator_period_s))

    @property
    def estimator_kind(self) -> str:
        return str(self.run["estimator"]["kind"])


def _undot(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1, "a": {"c": 2}}`` → ``{"a": {"b": 1, "c": 2}}`` (ROS parameter names)."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        if isinstance(value, Mapping):
            value = _undot(value)
        node = out
        parts = str(key).split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"parameter '{key}': '{part}' is both a value and a table")
        last = parts[-1]
        if isinstance(value, dict) and isinstance(node.get(last), dict):
            node[last].update(value)
        else:
            node[last] = value
    return out


def read_param_file(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """The tables of a TOML file, or the ``ros__parameters`` of a ROS parameter file.

    In a ROS parameter file the section of ``node_name`` (with or without a leading ``/``) is
    taken, else the wildcard section ``/**``, else the only section.
    """
    p = Path(path)
    if p.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:  # pragma: no cover - PyYAML comes with rclpy
            raise ConfigError("reading a ROS parameter file needs PyYAML") from None
        try:
            doc = yaml.safe_load(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"parameter file not found: {p}") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"{p}: invalid YAML: {exc}") from None
        if not isinstance(doc, dict) or not doc:
            raise ConfigError(f"{p}: a ROS parameter file maps node names to ros__parameters")
        names = [n for n in (node_name, f"/{node_name}" if node_name else None, "/**") if n]
        section = next((doc[n] for n in names if n in doc), None)
        if section is None:
            if len(doc) != 1:
                raise ConfigError(f"{p}: no section for node {node_name!r} or '/**' among "
                                  f"{', '.join(map(str, doc))}")
            section = next(iter(doc.values()))
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ConfigError(f"{p}: the node's section has no 'ros__parameters'")
        params = section["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise ConfigError(f"{p}: 'ros__parameters' must be a mapping")
        return _undot(params)
    from experiments.config import load_toml

    return load_toml(p)


def load_node_config(path: str | Path | None = None, overrides: Iterable[str] = (),
                     node_name: str | None = None) -> NodeConfig:
    """Load a node's parameter file (or the defaults) with ``--set`` style ``overrides``.

    Raises :class:`~slipctl.errors.ConfigError` naming the first bad key or value.
    """
    from experiments.config import ParamTable, build_params, check_keys, expand, parse_override

    data = read_param_file(path, node_name) if path is not None else {}
    ros_table = dict(data.pop("ros", {}) or {})
    if "grid" in data:
        raise ConfigError("a node runs one configuration: remove the [grid] table")
    run_overrides = []
    for item in overrides:
        key, value = parse_override(item)
        if key.startswith("ros."):
            ros_table[key[4:]] = value
        else:
            run_overrides.append(item)
    table = ParamTable(NodeSettings)
    check_keys(ros_table, table, "ros.")
    settings = build_params(table, ros_table, "ros")
    runs = expand(data, run_overrides)
    if len(runs) != 1:
        raise ConfigError("a node runs one configuration: remove the grid overrides")
    return NodeConfig(runs[0].config, settings)


__all__ = ["NodeSettings", "NodeConfig", "load_node_config", "read_param_file",
           "REQUIRED_BY_ESTIMATOR", "IMU", "JOINT_STATES", "POSE_FIX", "VISUAL_ODOMETRY",
           "IMPRINT_IMAGE", "PATH", "SENSOR_TOPICS", "STEERING_COMMANDS", "WHEEL_COMMANDS",
           "SLIP_STATE", "ODOM", "DIAGNOSTICS"]
