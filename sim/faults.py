"""Fault injection: sensor dropout windows, sensor bias steps, stuck wheels and soil changes.

A :class:`FaultSchedule` is plain frozen config. The simulator asks it, each step,

- :meth:`FaultSchedule.filter` — which measurements survive and with what added bias,
- :meth:`FaultSchedule.stuck_mask` — which wheels are held at ω = 0,
- :meth:`FaultSchedule.soil_override` — whether the soil everywhere has been replaced.

Time windows are half-open, [t_start, t_end): a fault is active from its start up to, not
including, its end; ``t_end_s = inf`` (TOML ``inf``) keeps it active to the end of the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slipctl._validate import check_int, check_range
from slipctl.errors import ConfigError, ShapeError
from slipctl.messages import IMPRINT, SENSOR_DIMS, SENSOR_NAMES, Measurement
from slipctl.params import SoilParams

_DATACLASS = dict(frozen=True, slots=True, kw_only=True)

#: Sensor names a fault may name without ``extra_sensor_names``: the built-ins and the imprint
#: camera (``"imprint"``). The camera is not a :class:`sim.sensors.SensorSuite` sensor: the
#: simulator drops its images in a dropout window, but they have no values a bias could offset.
KNOWN_SENSOR_NAMES: tuple[str, ...] = (*SENSOR_NAMES, IMPRINT)

#: Sensors a bias step may name without ``extra_sensor_names``: those with values.
BIAS_SENSOR_NAMES: tuple[str, ...] = SENSOR_NAMES


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


def _time(owner: str, name: str, value: Any) -> float:
    return check_range(owner, name, value)


def _end_time(owner: str, name: str, value: Any, start: float) -> float:
    """An end time ≥ start; +inf allowed (open-ended)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value == math.inf:
        return math.inf
    end = check_range(owner, name, value)
    if end < start:
        raise ConfigError(f"{owner}.{name} = {end:g} is before the start ({start:g}): "
                          f"must be in [{start:g}, inf]")
    return end


def _sensor(owner: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{owner}.sensor = {value!r} must be a sensor name")
    return value


@dataclass(**_DATACLASS)
class DropoutWindow:
    """Every sample of ``sensor`` taken in [t_start_s, t_end_s) is lost.

    Parameters
    ----------
    sensor
        Sensor name (see :data:`KNOWN_SENSOR_NAMES`).
    t_start_s, t_end_s
        Window [s]; ``t_end_s`` ≥ ``t_start_s``, may be inf.
    """

    sensor: str
    t_start_s: float
    t_end_s: float = math.inf

    def __post_init__(self) -> None:
        o = "DropoutWindow"
        _set(self, "sensor", _sensor(o, self.sensor))
        _set(self, "t_start_s", _time(o, "t_start_s", self.t_start_s))
        _set(self, "t_end_s", _end_time(o, "t_end_s", self.t_end_s, self.t_start_s))

    def active(self, t_s: float) -> bool:
        """True if ``t_s`` is in [t_start_s, t_end_s)."""
        return self.t_start_s <= t_s < self.t_end_s


@dataclass(**_DATACLASS)
class BiasStep:
    """From ``t_s`` on, ``bias`` is added to every value of ``sensor``.

    Parameters
    ----------
    sensor
        Sensor name: one of :data:`BIAS_SENSOR_NAMES` or a plugged-in sensor; not the imprint
        camera, whose images have no values to offset.
    t_s
        Time of the step [s].
    bias
        Offset in the sensor's units: as many entries as the sensor has channels (gyro 3,
        accel 3, wheel_encoders 4, steering_encoders 4, motor_torque 4, pose_fix 3: x, y, yaw,
        visual_odometry 2: v_x, v_y),
        or a single entry added to every channel.
    """

    sensor: str
    t_s: float
    bias: tuple[float, ...]

    def __post_init__(self) -> None:
        o = "BiasStep"
        _set(self, "sensor", _sensor(o, self.sensor))
        if self.sensor == IMPRINT:
            raise ConfigError(f"{o}.sensor = {IMPRINT!r} takes no bias steps (the imprint "
                              "camera's images have no values to offset; it takes dropout "
                              f"windows): must be one of {', '.join(BIAS_SENSOR_NAMES)} or a "
                              "plugged-in sensor")
        _set(self, "t_s", _time(o, "t_s", self.t_s))
        b = self.bias
        if isinstance(b, (int, float)) and not isinstance(b, bool):
            b = (b,)
        try:
            items = tuple(b)
        except TypeError:
            raise ConfigError(f"{o}.bias = {self.bias!r} must be a list of numbers") from None
        if not items:
            raise ConfigError(f"{o}.bias = () must have at least one entry")
        items = tuple(check_range(o, f"bias[{i}]", v) for i, v in enumerate(items))
        n = SENSOR_DIMS.get(self.sensor)
        if n is not None and len(items) not in (1, n):
            raise ConfigError(f"{o}.bias = {items!r} has {len(items)} entries: sensor "
                              f"{self.sensor!r} has {n} channels (give {n} entries, or 1 for all)")
        _set(self, "bias", items)


@dataclass(**_DATACLASS)
class StuckWheel:
    """Wheel ``wheel`` is held at ω = 0 during [t_start_s, t_end_s) (a seized motor or gearhead).

    Parameters
    ----------
    wheel
        Wheel number 1–4 in the paper's numbering: 1 front-left, 2 rear-left, 3 rear-right,
        4 front-right.
    t_start_s, t_end_s
        Window [s]; open-ended by default.
    """

    wheel: int
    t_start_s: float
    t_end_s: float = math.inf

    def __post_init__(self) -> None:
        o = "StuckWheel"
        _set(self, "wheel", check_int(o, "wheel", self.wheel, 1, 4))
        _set(self, "t_start_s", _time(o, "t_start_s", self.t_start_s))
        _set(self, "t_end_s", _end_time(o, "t_end_s", self.t_end_s, self.t_start_s))

    def active(self, t_s: float) -> bool:
        """True if ``t_s`` is in [t_start_s, t_end_s)."""
        return self.t_start_s <= t_s < self.t_end_s


@dataclass(**_DATACLASS)
class SoilChange:
    """From ``t_s`` on, the soil everywhere (patches included) becomes ``soil``."""

    t_s: float
    soil: SoilParams

    def __post_init__(self) -> None:
        _set(self, "t_s", _time("SoilChange", "t_s", self.t_s))
        if not isinstance(self.soil, SoilParams):
            raise ConfigError(f"SoilChange.soil = {self.soil!r} must be a SoilParams")


def _items(owner: str, name: str, value: Any, cls: type) -> tuple[Any, ...]:
    """A tuple of ``cls`` instances; mappings (e.g. TOML tables) are built with ``cls(**m)``."""
    try:
        seq = tuple(value)
    except TypeError:
        raise ConfigError(f"{owner}.{name} = {value!r} must be a list of {cls.__name__}") from None
    out = []
    for i, item in enumerate(seq):
        if isinstance(item, dict):
            try:
                item = cls(**item)
            except TypeError as exc:
                raise ConfigError(f"{owner}.{name}[{i}]: {exc}") from None
        if not isinstance(item, cls):
            raise ConfigError(f"{owner}.{name}[{i}] = {item!r} must be a {cls.__name__}")
        out.append(item)
    return tuple(out)


@dataclass(**_DATACLASS)
class FaultSchedule:
    """All faults of a run (empty by default: no faults).

    Parameters
    ----------
    dropouts
        Sensor dropout windows.
    bias_steps
        Sensor bias steps (steps on the same sensor add up).
    stuck_wheels
        Stuck-wheel windows.
    soil_changes
        Soil changes; at any time the latest one that has happened applies (for equal times, the
        one listed last).
    extra_sensor_names
        Names of plugged-in sensors beyond :data:`KNOWN_SENSOR_NAMES` that faults may name.
    """

    dropouts: tuple[DropoutWindow, ...] = ()
    bias_steps: tuple[BiasStep, ...] = ()
    stuck_wheels: tuple[StuckWheel, ...] = ()
    soil_changes: tuple[SoilChange, ...] = ()
    extra_sensor_names: tuple[str, ...] = ()
    # Lookup tables built once in __post_init__.
    _drop_by_sensor: dict[str, tuple[tuple[float, float], ...]] = field(
        init=False, repr=False, compare=False)
    _bias_by_sensor: dict[str, tuple[tuple[float, np.ndarray], ...]] = field(
        init=False, repr=False, compare=False)
    _soil_sorted: tuple[SoilChange, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        o = "FaultSchedule"
        _set(self, "dropouts", _items(o, "dropouts", self.dropouts, DropoutWindow))
        _set(self, "bias_steps", _items(o, "bias_steps", self.bias_steps, BiasStep))
        _set(self, "stuck_wheels", _items(o, "stuck_wheels", self.stuck_wheels, StuckWheel))
        _set(self, "soil_changes", _items(o, "soil_changes", self.soil_changes, SoilChange))
        extra = tuple(self.extra_sensor_names)
        for i, name in enumerate(extra):
            if not isinstance(name, str) or not name:
                raise ConfigError(f"{o}.extra_sensor_names[{i}] = {name!r} must be a name")
        _set(self, "extra_sensor_names", extra)
        for field_name, known in (("dropouts", KNOWN_SENSOR_NAMES),
                                  ("bias_steps", BIAS_SENSOR_NAMES)):
            valid = (*known, *extra)
            for i, f in enumerate(getattr(self, field_name)):
                if f.sensor not in valid:
                    raise ConfigError(f"{o}.{field_name}[{i}].sensor = {f.sensor!r} is not a "
                                      f"known sensor: must be one of {', '.join(valid)}")
        drops: dict[str, list[tuple[float, float]]] = {}
        for d in self.dropouts:
            drops.setdefault(d.sensor, []).append((d.t_start_s, d.t_end_s))
        biases: dict[str, list[tuple[float, np.ndarray]]] = {}
        for b in self.bias_steps:
            biases.setdefault(b.sensor, []).append((b.t_s, np.array(b.bias)))
        _set(self, "_drop_by_sensor", {k: tuple(v) for k, v in drops.items()})
        _set(self, "_bias_by_sensor", {k: tuple(v) for k, v in biases.items()})
        # Stable sort: equal times keep their listed order, so the last listed wins.
        _set(self, "_soil_sorted", tuple(sorted(self.soil_changes, key=lambda c: c.t_s)))

    def sensor_dropped(self, sensor: str, t_s: float) -> bool:
        """True if a dropout window of ``sensor`` covers time ``t_s`` (t_start ≤ t < t_end)."""
        windows = self._drop_by_sensor.get(sensor)
        if not windows:
            return False
        return any(a <= t_s < b for a, b in windows)

    def filter(self, measurements: list[Measurement]) -> list[Measurement]:
        """Measurements with dropout windows removed and bias steps added (order kept).

        A measurement of sensor S at time t is dropped if a window of S has t_start ≤ t < t_end;
        otherwise every bias step of S with t_s ≤ t is added to its value (the pose-fix yaw is
        not re-wrapped). Raises :class:`ShapeError` if a bias does not fit the value's shape
        (a configuration error, e.g. a wrong-length bias for a plugged-in sensor).
        """
        if not self._drop_by_sensor and not self._bias_by_sensor:
            return list(measurements)
        out: list[Measurement] = []
        for m in measurements:
            if self.sensor_dropped(m.sensor, m.t_s):
                continue
            steps = self._bias_by_sensor.get(m.sensor)
            if steps:
                value = m.value
                for t, b in steps:
                    if t <= m.t_s:
                        try:
                            value = value + np.broadcast_to(b, m.value.shape)
                        except ValueError:
                            raise ShapeError(f"bias step of {b.size} entries does not fit "
                                             f"sensor {m.sensor!r} values of shape "
                                             f"{m.value.shape}") from None
                if value is not m.value:
                    m = Measurement(m.sensor, m.t_s, value, m.std)
            out.append(m)
        return out

    def stuck_mask(self, t_s: float) -> np.ndarray:
        """Boolean mask (4,), wheel order 1–4: True where the wheel is stuck (ω forced to 0)."""
        mask = np.zeros(4, dtype=bool)
        for s in self.stuck_wheels:
            if s.active(t_s):
                mask[s.wheel - 1] = True
        return mask

    def soil_override(self, t_s: float) -> SoilParams | None:
        """The soil of the latest soil change with t_s ≤ ``t_s``, or None before the first."""
        soil = None
        for c in self._soil_sorted:
            if c.t_s <= t_s:
                soil = c.soil
            else:
                break
        return soil


__all__ = ["KNOWN_SENSOR_NAMES", "BIAS_SENSOR_NAMES", "DropoutWindow", "BiasStep", "StuckWheel", "SoilChange",
           "FaultSchedule"]
