"""Run configurations: TOML files with validated keys, dotted overrides and grids.

A configuration is a nested table. Every key must be known (an unknown key is an error that
names it and suggests the nearest known key); values are type- and range-checked when the run's
objects are built. Tables that stand for a parameter dataclass (``rover``, ``rover.wheel``,
``soil``, ``controller.gains``, ``sim.scripted``, ``sim.actuators``) take a ``preset`` plus any
field of the dataclass by its name; a field ``<name>_rad`` may also be given in degrees as
``<name>_deg``.

A ``[grid]`` table maps dotted keys to lists of values; a file with a grid stands for the
cartesian product of runs.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from estimation.ekf_config import EkfConfig, ModelPerturbation
from estimation.mocap import MocapConfig
from experiments.episode_end import EndCriteria
from sim.actuators import ActuatorConfig
from sim.equilibrium import EquilibriumConfig
from sim.sensors import (
    ImuConfig,
    MotorTorqueConfig,
    PoseFixConfig,
    SensorSuiteConfig,
    SteeringEncoderConfig,
    VisualOdometryConfig,
    WheelEncoderConfig,
)
from sim.slip_dynamics import WheelSoilConfig
from sim.slip_model import ScriptedSlipConfig
from sim.terrain import SoilFieldConfig
from slipctl.controllers import SupervisorLimits
from slipctl.controllers.nmpc_options import NMPCOptions, NMPCWeights
from slipctl.controllers.paper import SLIP_ANGLE_SOURCES
from slipctl.errors import ConfigError
from slipctl.params import PaperGains, RoverParams, SoilParams, WheelParams

# --- schema --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Leaf:
    """A scalar or list setting: accepted Python types, optional choices and range."""

    types: tuple[type, ...]
    choices: tuple[Any, ...] | None = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    doc: str = ""
    is_path: bool = False  # a file the run reads: its content is part of the run's identity


@dataclass(frozen=True)
class ParamTable:
    """A table that builds a parameter dataclass from a preset and field overrides."""

    cls: type
    presets: Mapping[str, Callable[[], Any]] = field(default_factory=dict)
    nested: Mapping[str, ParamTable] = field(default_factory=dict)

    def field_names(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self.cls)]


FLOAT = (float, int)
OFF_OR_FLOAT = (float, int, bool)  # false switches a supervisor check off
EPISODE = ParamTable(EndCriteria)
WHEEL = ParamTable(WheelParams, presets={
    "ishigami_testbed": WheelParams.ishigami_testbed,
    "ding_wh1": WheelParams.ding_wh1,
    "ding_wh2": WheelParams.ding_wh2,
})
ROVER = ParamTable(RoverParams, presets={"ishigami_testbed": RoverParams.ishigami_testbed},
                   nested={"wheel": WHEEL})
SOIL = ParamTable(SoilParams, presets={
    "ding_simulant_wh1": SoilParams.ding_simulant_wh1,
    "ding_simulant_wh2": SoilParams.ding_simulant_wh2,
    "ding_simulant_testbed": SoilParams.ding_simulant_testbed,
})
GAINS = ParamTable(PaperGains, presets={"table1": PaperGains.table1})
NMPC = ParamTable(NMPCOptions, nested={"weights": ParamTable(NMPCWeights), "fallback_gains": GAINS,
                                       "soil": SOIL, "wheel": WHEEL})
SENSORS = ParamTable(SensorSuiteConfig, nested={
    "imu": ParamTable(ImuConfig), "wheel_encoders": ParamTable(WheelEncoderConfig),
    "steering_encoders": ParamTable(SteeringEncoderConfig),
    "motor_torque": ParamTable(MotorTorqueConfig), "pose_fix": ParamTable(PoseFixConfig),
    "visual_odometry": ParamTable(VisualOdometryConfig)})

#: Valid values of ``estimator.kind``.
ESTIMATOR_KINDS = ("truth", "mocap", "ekf")
EKF = ParamTable(EkfConfig, nested={"perturbation": ParamTable(ModelPerturbation)})

SCHEMA: dict[str, Any] = {
    "name": Leaf((str,), doc="a label for the run"),
    "seed": Leaf((int,), lo=0, doc="seed of every random choice in the run"),
    "duration_s": Leaf(FLOAT, lo=0.0, lo_open=True, doc="longest run time [s]"),
    "control_period_s": Leaf(FLOAT, lo=0.0, lo_open=True,
                             doc="controller period [s], a whole multiple (>= 1) of sim.dt_s"),
    "sim": {
        "dt_s": Leaf(FLOAT, lo=0.0, lo_open=True, hi=1.0, doc="simulator step [s]"),
        "plant": Leaf((str,), choices=("realistic", "quasi_static"),
                      doc="'realistic': slip dynamics, combined slip, real actuators, patchy soil "
                          "(defaults for the test bed of [I]); 'quasi_static': the plant "
                          "without them. The keys of sim.wheel_soil, sim.actuators and "
                          "terrain.soil_field override either"),
        "slip_model": Leaf((str,), choices=("tabulated", "exact", "quasi_static", "scripted"),
                           doc="wheel forces of the force balance: 'tabulated' (fast splines) "
                               "or 'exact' (the terramechanics model; 'quasi_static' is an old "
                               "name of it); 'scripted' replaces the force balance"),
        "wheel_soil": ParamTable(WheelSoilConfig),
        "scripted": ParamTable(ScriptedSlipConfig),
        "equilibrium": ParamTable(EquilibriumConfig),
        "actuators": ParamTable(ActuatorConfig),
        "initial": {
            "lateral_std_m": Leaf(FLOAT, lo=0.0, doc="std of the initial offset from the path"),
            "yaw_std_deg": Leaf(FLOAT, lo=0.0, doc="std of the initial heading error"),
        },
    },
    "rover": ROVER,
    "soil": SOIL,
    "terrain": {
        "kind": Leaf((str,), choices=("plane", "heightmap")),
        "slope_deg": Leaf(FLOAT, lo=0.0, hi=60.0),
        "downhill_deg": Leaf(FLOAT, lo=-360.0, hi=360.0),
        "heightmap_file": Leaf((str,), is_path=True,
                               doc=".npy or .csv grid of heights [m], rows along y (a relative "
                                   "path is taken from the folder of the config or sweep spec "
                                   "that names it, or from the current folder with --set)"),
        "origin_xy_m": Leaf((list,), doc="world position of the file's grid node [0][0]"),
        "cell_m": Leaf(FLOAT, lo=0.0, lo_open=True, doc="height-map grid spacing [m]"),
        "extent_m": Leaf((list,), doc="[x_min, x_max, y_min, y_max] of a generated height map, "
                                      "and the test area of a plane (a run ends when the rover "
                                      "leaves it)"),
        "undulation_m": Leaf(FLOAT, lo=0.0, doc="std of random smooth bumps on the slope [m]"),
        "undulation_wavelength_m": Leaf(FLOAT, lo=0.0, lo_open=True),
        "patches": Leaf((list,), doc="soil patches: [{x_range_m, y_range_m | center_xy_m, "
                                     "radius_m, soil = {preset, fields}}]"),
        "soil_field": ParamTable(SoilFieldConfig),
    },
    "path": {
        "kind": Leaf((str,), choices=("straight", "arc", "polyline")),
        "length_m": Leaf(FLOAT, lo=0.0, lo_open=True),
        "heading_deg": Leaf(FLOAT, lo=-360.0, hi=360.0),
        "radius_m": Leaf(FLOAT, doc="arc radius, > 0 turns left, < 0 right"),
        "points": Leaf((list,), doc="polyline vertices [[x, y], ...] in m"),
        "corner_radius_m": Leaf(FLOAT, lo=0.0, lo_open=True),
    },
    "controller": {
        "kind": Leaf((str,), choices=("none", "paper", "nmpc")),
        "omega_radps": Leaf(FLOAT, doc="wheel rate of the 'none' controller"),
        "slip_regulation": Leaf((str,), choices=("paper", "speed")),
        "slip_angles": Leaf((str,), choices=SLIP_ANGLE_SOURCES),
        "gains": GAINS,
        "nmpc": NMPC,
        "supervisor": {
            "enabled": Leaf((bool,), doc="wrap the controller in the safety supervisor "
                                         "(docs/design.md §14)"),
            "slip_limit": Leaf(OFF_OR_FLOAT, lo=0.0, lo_open=True, hi=1.0,
                               doc="slip above which a stop follows (false: check off)"),
            "slip_window_s": Leaf(FLOAT, lo=0.0, doc="how long the slip may stay above it [s]"),
            "slip_measure": Leaf((str,), choices=("mean", "max")),
            "invalid_slip_window_s": Leaf(OFF_OR_FLOAT, lo=0.0,
                                          doc="how long slip estimates may stay unusable [s] "
                                              "(false: check off)"),
            "invalid_slip_grace_s": Leaf(FLOAT, lo=0.0,
                                         doc="driving time after the start in which unusable "
                                             "slip estimates are not counted [s]"),
            "max_distance_error_m": Leaf(OFF_OR_FLOAT, lo=0.0, lo_open=True,
                                         doc="largest |l_e| before a stop [m] (false: check off)"),
            "tip_margin_deg": Leaf(OFF_OR_FLOAT, lo=0.0, hi=89.0,
                                   doc="stop this close to the static tipping angle "
                                       "(false: check off)"),
            "stall_window_s": Leaf(OFF_OR_FLOAT, lo=0.0, lo_open=True,
                                   doc="stop when driving this long moves the rover less than "
                                       "stall_distance_m [s] (false: check off)"),
            "stall_distance_m": Leaf(FLOAT, lo=0.0, lo_open=True),
            "stall_fraction": Leaf(FLOAT, lo=0.0, hi=1.0,
                                   doc="stop when driving this long moves the rover less than "
                                       "this fraction of the commanded travel [-]"),
        },
    },
    "episode": EPISODE,
    "estimator": {
        "kind": Leaf((str,), choices=ESTIMATOR_KINDS,
                     doc="what feeds the controller: the simulator's truth (ideal bound), the "
                         "paper's overhead camera (mocap) or the EKF"),
        "start_position_std_m": Leaf(FLOAT, lo=0.0, doc="how well the start position is known "
                                                         "(std per axis; not used by truth)"),
        "start_yaw_std_deg": Leaf(FLOAT, lo=0.0, doc="how well the start heading is known"),
        "calibration_s": Leaf(FLOAT, lo=0.0, doc="seconds the rover stands still before the "
                                                 "traverse, sensors running (the time series "
                                                 "starts after it); a whole multiple of "
                                                 "sim.dt_s"),
        "mocap": ParamTable(MocapConfig),
        "ekf": EKF,
    },
    "sensors": {"enabled": Leaf((bool,), doc="store the sensor samples in the run's measurements "
                                             "table (they are sampled anyway for an estimator "
                                             "other than truth)"),
                "config": SENSORS,
                "imprint": {
                    "enabled": Leaf((bool,), doc="image one wheel's track and read slip from it"),
                    "rate_hz": Leaf(FLOAT, lo=0.0, lo_open=True, hi=100.0),
                    "wheel": Leaf((int,), lo=1, hi=4, doc="imaged wheel, 1-4 as docs/design.md §3"),
                    "camera_tilt_deg": Leaf(FLOAT, lo=0.0, hi=30.0),
                    "noise_std": Leaf(FLOAT, lo=0.0, hi=50.0, doc="image noise [gray levels]"),
                    "track_offset_m": Leaf(
                        (float, int, str), choices=("nearest",), lo=0.0, hi=10.0,
                        doc="distance along the track from the wheel's contact point back to "
                            "the image centre [m], so an image is offset / speed old; "
                            "'nearest': the wheel radius plus half the image's along-track "
                            "extent, the nearest stretch a camera looking straight down sees "
                            "(docs/design.md §8.8)"),
                }},
    # The ROS 2 node's own settings (slipctl_ros.settings.NodeSettings, checked there); a run
    # ignores them, so one file serves `slipctl run`, `slipctl ros-sim` and `slipctl ros-node`.
    "ros": Leaf((dict,), doc="settings of the ROS 2 node (docs/integration.md); ignored by runs"),
    "faults": {
        "dropouts": Leaf((list,), doc="[{sensor, t_start_s, t_end_s}]"),
        "bias_steps": Leaf((list,), doc="[{sensor, t_s, bias = [..]}]"),
        "stuck_wheels": Leaf((list,), doc="[{wheel (1-4), t_start_s, t_end_s}]"),
        "soil_changes": Leaf((list,), doc="[{t_s, soil = {preset, fields}}]"),
    },
}

_SUP = SupervisorLimits()
_SUPERVISOR_DEFAULTS = {
    "slip_limit": _SUP.slip_limit, "slip_window_s": _SUP.slip_window_s,
    "slip_measure": _SUP.slip_measure, "invalid_slip_window_s": _SUP.invalid_slip_window_s,
    "invalid_slip_grace_s": _SUP.invalid_slip_grace_s,
    "max_distance_error_m": _SUP.max_distance_error_m,
    "tip_margin_deg": None if _SUP.tip_margin_rad is None else math.degrees(_SUP.tip_margin_rad),
    "stall_window_s": _SUP.stall_window_s, "stall_distance_m": _SUP.stall_distance_m,
    "stall_fraction": _SUP.stall_fraction}

DEFAULTS: dict[str, Any] = {
    "name": "run",
    "seed": 0,
    "duration_s": 90.0,
    "control_period_s": 0.5,
    "sim": {"dt_s": 0.1, "plant": "realistic", "slip_model": "tabulated", "wheel_soil": {},
            "scripted": {},
            "equilibrium": {"variability_std": 0.05},
            "actuators": {},
            "initial": {"lateral_std_m": 0.003, "yaw_std_deg": 1.0}},
    "rover": {"preset": "ishigami_testbed"},
    "soil": {"preset": "ding_simulant_testbed"},
    "terrain": {"kind": "plane", "slope_deg": 10.0, "downhill_deg": -90.0, "cell_m": 0.05,
                "extent_m": [-1.0, 4.0, -2.5, 2.5], "undulation_m": 0.0,
                "undulation_wavelength_m": 0.6, "patches": [], "soil_field": {}},
    "path": {"kind": "straight", "length_m": 1.07, "heading_deg": 0.0, "radius_m": 1.0,
             "points": [], "corner_radius_m": 0.3},
    "controller": {"kind": "paper", "omega_radps": 0.9, "slip_regulation": "paper",
                   "slip_angles": "per_wheel",
                   "gains": {"preset": "table1"}, "nmpc": {},
                   "supervisor": {"enabled": False, **_SUPERVISOR_DEFAULTS}},
    "episode": {},
    "estimator": {"kind": "truth", "start_position_std_m": 0.005, "start_yaw_std_deg": 0.5,
                  "calibration_s": 0.0,
                  "mocap": {}, "ekf": {}},
    "sensors": {"enabled": False, "config": {},
                "imprint": {"enabled": False, "rate_hz": 2.0, "wheel": 2, "camera_tilt_deg": 0.0,
                            "noise_std": 3.0, "track_offset_m": "nearest"}},
    "faults": {"dropouts": [], "bias_steps": [], "stuck_wheels": [], "soil_changes": []},
}


def leaf_keys(schema: Any = None, prefix: str = "") -> list[tuple[str, Leaf]]:
    """Every (dotted key, :class:`Leaf`) of the schema's plain tables."""
    schema = SCHEMA if schema is None else schema
    out: list[tuple[str, Leaf]] = []
    for k, v in schema.items():
        if isinstance(v, Leaf):
            out.append((prefix + k, v))
        elif isinstance(v, dict):
            out += leaf_keys(v, f"{prefix}{k}.")
    return out


#: Keys that name files a run reads (their content enters the run's identity).
PATH_KEYS = tuple(k for k, leaf in leaf_keys() if leaf.is_path)


# --- validation of keys ----------------------------------------------------------------------


def _suggest(key: str, known: Iterable[str]) -> str:
    near = difflib.get_close_matches(key, list(known), n=1)
    return f" (did you mean '{near[0]}'?)" if near else ""


def _param_keys(table: ParamTable) -> list[str]:
    keys = ["preset"] + table.field_names()
    keys += [n[:-4] + "_deg" for n in table.field_names() if n.endswith("_rad")]
    return keys


def check_keys(data: Mapping[str, Any], schema: Any = None, prefix: str = "") -> None:
    """Raise :class:`ConfigError` for the first key of ``data`` that the schema does not know."""
    schema = SCHEMA if schema is None else schema
    if isinstance(schema, ParamTable):
        known = _param_keys(schema)
        for k, v in data.items():
            if k in schema.nested:
                if not isinstance(v, Mapping):
                    raise ConfigError(f"'{prefix}{k}' must be a table")
                check_keys(v, schema.nested[k], f"{prefix}{k}.")
            elif k not in known:
                raise ConfigError(f"unknown key '{prefix}{k}'{_suggest(k, known)}; "
                                  f"known keys of '{prefix[:-1]}': {', '.join(known)}")
        return
    for k, v in data.items():
        if k not in schema:
            raise ConfigError(f"unknown key '{prefix}{k}'{_suggest(k, schema)}; "
                              f"known keys{' of ' + repr(prefix[:-1]) if prefix else ''}: "
                              f"{', '.join(schema)}")
        sub = schema[k]
        if isinstance(sub, (dict, ParamTable)):
            if not isinstance(v, Mapping):
                raise ConfigError(f"'{prefix}{k}' must be a table, got {v!r}")
            check_keys(v, sub, f"{prefix}{k}.")
        else:
            _check_leaf(f"{prefix}{k}", v, sub)


def _check_leaf(key: str, value: Any, leaf: Leaf) -> None:
    if isinstance(value, bool) and bool not in leaf.types:
        raise ConfigError(f"'{key}' = {value!r} has the wrong type: expected "
                          f"{' or '.join(t.__name__ for t in leaf.types)}")
    if not isinstance(value, leaf.types):
        raise ConfigError(f"'{key}' = {value!r} has the wrong type: expected "
                          f"{' or '.join(t.__name__ for t in leaf.types)}")
    # Choices are the accepted strings; a leaf that takes numbers as well checks them by range.
    if leaf.choices is not None and isinstance(value, str) and value not in leaf.choices:
        numbers = (f", or a number in {_range_text(leaf)}"
                   if float in leaf.types or int in leaf.types else "")
        raise ConfigError(f"'{key}' = {value!r} is not one of: "
                          f"{', '.join(map(repr, leaf.choices))}{numbers}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        v = float(value)
        bad = not math.isfinite(v)
        bad |= leaf.lo is not None and (v <= leaf.lo if leaf.lo_open else v < leaf.lo)
        bad |= leaf.hi is not None and v > leaf.hi
        if bad:
            raise ConfigError(f"'{key}' = {value!r} is out of range: must be in "
                              f"{_range_text(leaf)}")


def _range_text(leaf: Leaf) -> str:
    """A leaf's range as an interval, e.g. ``[0, 10]`` or ``(0, inf)``."""
    lo = "-inf" if leaf.lo is None else f"{leaf.lo:g}"
    hi = "inf" if leaf.hi is None else f"{leaf.hi:g}"
    br = "(" if leaf.lo_open or leaf.lo is None else "["
    cl = ")" if leaf.hi is None else "]"  # an infinite end is never in the range
    return f"{br}{lo}, {hi}{cl}"


def _schema_at(path: list[str]) -> Any:
    node: Any = SCHEMA
    for i, part in enumerate(path):
        if isinstance(node, ParamTable):
            if part in node.nested:
                node = node.nested[part]
                continue
            if part in _param_keys(node) and i == len(path) - 1:
                return None
            raise ConfigError(f"unknown key '{'.'.join(path)}'{_suggest(part, _param_keys(node))}")
        if not isinstance(node, dict) or part not in node:
            known = node.keys() if isinstance(node, dict) else []
            raise ConfigError(f"unknown key '{'.'.join(path)}'{_suggest(part, known)}")
        node = node[part]
    return node


# --- merging, overrides, grids ---------------------------------------------------------------


def deep_merge(base: dict[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``top`` laid over it (tables merge, other values replace)."""
    out = copy.deepcopy(base)
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def split_key(key: str) -> list[str]:
    """The parts of a dotted key, read with TOML's key syntax.

    ``a.b.c`` gives ``['a', 'b', 'c']``; quoted parts may hold dots, so
    ``grid."terrain.slope_deg"`` gives ``['grid', 'terrain.slope_deg']``.
    """
    try:
        data: Any = tomllib.loads(f"{key} = 0")
    except tomllib.TOMLDecodeError:
        raise ConfigError(f"malformed key '{key}'") from None
    parts = []
    while isinstance(data, dict):
        ((part, data),) = data.items()
        parts.append(part)
    return parts


def normalise_key(key: str) -> str:
    """A dotted key in plain form: ``terrain."slope_deg"`` and ``"terrain.slope_deg"`` both give
    ``terrain.slope_deg`` (no key of the schema holds a dot)."""
    return ".".join(split_key(key))


def set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    """Set ``data['a']['b']['c'] = value`` for ``key = 'a.b.c'`` after checking the key exists.

    A table laid over a table is merged into it (:func:`deep_merge`), as a table in a file is
    merged over the defaults: ``terrain = {slope_deg = 5.0}`` changes the slope and keeps the
    other keys of ``terrain``.
    """
    parts = normalise_key(key).split(".")
    if not all(parts):
        raise ConfigError(f"malformed key '{key}'")
    _schema_at(parts)
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"'{key}': '{part}' is not a table")
    old = node.get(parts[-1])
    if isinstance(value, Mapping) and isinstance(old, dict):
        node[parts[-1]] = deep_merge(old, value)
    else:
        node[parts[-1]] = value


def override_keys(key: str, value: Any) -> list[str]:
    """The dotted keys that setting ``key = value`` gives a value: ``key``, or for a table laid
    over a table of the schema, the keys of its values (``terrain = {slope_deg = 5.0}`` sets
    ``terrain.slope_deg`` and nothing else, see :func:`set_dotted`)."""
    def walk(path: str, v: Any, node: Any) -> list[str]:
        if isinstance(v, Mapping) and isinstance(node, (dict, ParamTable)):
            subs = node if isinstance(node, dict) else node.nested
            return [k for name, sub in v.items()
                    for k in walk(f"{path}.{name}", sub, subs.get(name))]
        return [path]

    path = normalise_key(key)
    return walk(path, value, _schema_at(path.split(".")))


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (``10``, ``1.5``, ``true``, ``[1, 2]``, ``"x"``) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_override(item: str) -> tuple[str, Any]:
    """Split ``key.path=value`` into the key and the parsed value."""
    if "=" not in item:
        raise ConfigError(f"--set expects key.path=value, got '{item}'")
    key, text = item.split("=", 1)
    return normalise_key(key.strip()), parse_value(text.strip())


@dataclass(frozen=True)
class RunSpec:
    """One fully resolved run: the configuration table and the keys that vary in its batch."""

    config: dict[str, Any]
    varying: dict[str, Any]
    case: str = ""  # label of the sweep case the run belongs to, if any

    @property
    def run_id(self) -> str:
        return config_hash(self.config)


def config_hash(config: Mapping[str, Any]) -> str:
    """A short, stable hash of a resolved configuration (canonical JSON, SHA-256)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, with a one-line error for a missing, unreadable or malformed file."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"config path {p} is a folder, not a TOML file")
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file (TOML must be UTF-8)") from None
    except OSError as exc:
        raise ConfigError(f"config file {p} cannot be read: {exc.strerror or exc}") from None


def flatten_keys(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{'a': {'b': 1}, 'c.d': 2}`` → ``{'a.b': 1, 'c.d': 2}``: nested tables as dotted keys.

    Lists (including lists of tables) are values and stay whole.
    """
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{normalise_key(k) if '.' in k else k}"
        if isinstance(v, Mapping):
            out.update(flatten_keys(v, key + "."))
        else:
            out[key] = v
    return out


def _is_path_leaf(key: str) -> bool:
    try:
        leaf = _schema_at(key.split("."))
    except ConfigError:
        return False
    return isinstance(leaf, Leaf) and leaf.is_path


def resolve_paths(data: Mapping[str, Any], base_dir: str | Path) -> dict[str, Any]:
    """A copy of a config table whose relative file paths (``terrain.heightmap_file``, …) are
    made absolute against ``base_dir`` (the folder of the TOML file that names them), including
    those in its ``grid``."""
    out = copy.deepcopy(dict(data))

    def fix(value: Any) -> Any:
        if isinstance(value, str) and value and not Path(value).is_absolute():
            return str((Path(base_dir) / value).resolve())
        return value

    for key in PATH_KEYS:
        node: Any = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and parts[-1] in node:
            node[parts[-1]] = fix(node[parts[-1]])
    grid = out.get("grid")
    if isinstance(grid, dict):
        for k, v in flatten_keys(grid).items():
            if _is_path_leaf(k) and isinstance(v, list):
                grid.pop(k, None)
                grid[k] = [fix(x) for x in v]
    return out


def resolve_value(key: str, value: Any, base_dir: str | Path | None = None) -> Any:
    """``value`` of the dotted ``key`` with the file paths it holds made absolute: the value
    itself when ``key`` names a file (``terrain.heightmap_file``), the file keys inside a table
    value (``terrain = {heightmap_file = "hm.npy"}``).

    A relative path is taken from ``base_dir``, the folder of the TOML file that gives it; with
    no ``base_dir`` (a value given on the command line) from the current folder, and resolved
    as :func:`expand` resolves a ``--set`` path.
    """
    if isinstance(value, Mapping):
        return {k: resolve_value(f"{key}.{k}", v, base_dir) for k, v in value.items()}
    if not (_is_path_leaf(key) and isinstance(value, str) and value):
        return value
    if base_dir is None:
        return str(Path(value).resolve())
    return value if Path(value).is_absolute() else str((Path(base_dir) / value).resolve())


def expand_product(config: Mapping[str, Any], axes: Sequence[tuple[str, Sequence[Any]]],
                   cases: Sequence[Mapping[str, Any]] = ({},),
                   points: Sequence[Mapping[str, Any]] = ({},)) -> list[RunSpec]:
    """Runs of ``config`` for every case × every combination of the axes × every point.

    ``axes`` are (dotted key, values) pairs (the last varies fastest); ``cases`` and ``points``
    are tables of dotted key → value applied in that order. Each run's ``varying`` holds the
    values set (case, then axes, then point).
    """
    runs = []
    keys = [k for k, _ in axes]
    for case in cases:
        for combo in itertools.product(*(list(v) for _, v in axes)):
            for point in points:
                cfg = copy.deepcopy(dict(config))
                varying: dict[str, Any] = {}
                for k, v in [*case.items(), *zip(keys, combo, strict=True), *point.items()]:
                    set_dotted(cfg, k, v)
                    varying[k] = v
                check_keys(cfg)
                runs.append(RunSpec(cfg, varying))
    return runs


def expand(data: Mapping[str, Any], overrides: Iterable[str] = ()) -> list[RunSpec]:
    """Validate a configuration table, apply ``--set`` overrides and expand its grid.

    Returns one :class:`RunSpec` per run, in grid order (the last grid key varies fastest).
    Keys are checked here; values are checked when the run's objects are built
    (:func:`experiments.scenario.check_config`).
    """
    data = dict(data)
    raw_grid = data.pop("grid", {}) or {}
    if not isinstance(raw_grid, dict):
        raise ConfigError("'grid' must be a table of key = [values]")
    grid = flatten_keys(raw_grid)
    check_keys(data)
    config = deep_merge(DEFAULTS, data)
    for item in overrides:
        key, value = parse_override(item)
        if key.startswith("grid."):
            grid_key = key[5:]
            _schema_at(grid_key.split("."))
            values = value if isinstance(value, list) else [value]
            grid[grid_key] = [resolve_value(grid_key, v) for v in values]
            continue
        value = resolve_value(key, value)  # a file named here is taken from the current folder
        set_dotted(config, key, value)
        for k in {key, *override_keys(key, value)}:  # the override wins over a grid axis
            grid.pop(k, None)
    for key, values in grid.items():
        _schema_at(key.split("."))
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid '{key}' must be a non-empty list of values")
    check_keys(config)
    return expand_product(config, list(grid.items()))


def load_runs(path: str | Path, overrides: Iterable[str] = ()) -> list[RunSpec]:
    """:func:`expand` applied to a TOML file; relative file paths in it are taken from the
    file's folder, those given in ``overrides`` from the current folder."""
    return expand(resolve_paths(load_toml(path), Path(path).resolve().parent), overrides)


# --- building parameter objects ----------------------------------------------------------


def build_items(cls: type, items: Any, key: str,
                convert: Callable[[str, Any], Any] | None = None) -> tuple[Any, ...]:
    """Build a tuple of ``cls`` from a list of tables, rejecting unknown keys by name.

    ``convert(field, value)`` may turn a table value into the field's type (e.g. a soil table
    into :class:`SoilParams`).
    """
    if not isinstance(items, list):
        raise ConfigError(f"'{key}' must be a list of tables")
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    out = []
    for i, item in enumerate(items):
        where = f"{key}[{i}]"
        if not isinstance(item, Mapping):
            raise ConfigError(f"'{where}' must be a table, got {item!r}")
        for k in item:
            if k not in names:
                raise ConfigError(f"unknown key '{where}.{k}'{_suggest(k, names)}; known: "
                                  f"{', '.join(names)}")
        kwargs = {k: (convert(k, v) if convert else v) for k, v in item.items()}
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}
        try:
            out.append(cls(**kwargs))
        except ConfigError as exc:
            raise ConfigError(f"'{where}': {exc}") from None
        except TypeError as exc:
            raise ConfigError(f"'{where}': {exc}") from None
    return tuple(out)


def build_supervisor_limits(data: Mapping[str, Any]) -> SupervisorLimits:
    """:class:`SupervisorLimits` from ``controller.supervisor`` (``false`` switches a check
    off; the tipping margin is given in degrees)."""
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        if k == "enabled":
            continue
        if v is True:
            raise ConfigError(f"'controller.supervisor.{k}' = true: give a number, or false to "
                              "switch the check off")
        v = None if v is False else v
        if k == "tip_margin_deg":
            kwargs["tip_margin_rad"] = None if v is None else math.radians(v)
        else:
            kwargs[k] = v
    try:
        return SupervisorLimits(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"'controller.supervisor': {exc}") from None


def build_params(table: ParamTable, data: Mapping[str, Any], key: str, base: Any = None) -> Any:
    """Build the dataclass of ``table`` from ``data`` (preset + field overrides).

    ``base`` is the object to start from when ``data`` names no preset (e.g. the rover preset's
    wheel for ``rover.wheel``).
    """
    data = dict(data)
    preset = data.pop("preset", None)
    if preset is not None:
        if preset not in table.presets:
            raise ConfigError(f"'{key}.preset' = {preset!r} is not one of: "
                              f"{', '.join(map(repr, table.presets))}")
        base = table.presets[preset]()
    kwargs: dict[str, Any] = {}
    names = table.field_names()
    for k, v in data.items():
        if k in table.nested:
            nested_base = getattr(base, k) if base is not None else None
            kwargs[k] = build_params(table.nested[k], v, f"{key}.{k}", nested_base)
        elif k.endswith("_deg") and (k[:-4] + "_rad") in names:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"'{key}.{k}' = {v!r} must be a number (degrees)")
            kwargs[k[:-4] + "_rad"] = math.radians(v)
        else:
            kwargs[k] = tuple(v) if isinstance(v, list) else v
    try:
        if base is not None:
            return dataclasses.replace(base, **kwargs)
        return table.cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"'{key}': {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"'{key}': {exc}") from None
