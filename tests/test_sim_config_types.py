"""The simulator's config classes stay buildable from TOML tables: frozen, slotted, keyword-only
dataclasses whose fields are numbers, bools, strings, tuples of those, or such dataclasses."""

from __future__ import annotations

import dataclasses
import types
import typing

import pytest

from sim.faults import BiasStep, DropoutWindow, FaultSchedule, SoilChange, StuckWheel
from sim.sensors import (
    ImuConfig,
    MotorTorqueConfig,
    PoseFixConfig,
    SensorSuiteConfig,
    SteeringEncoderConfig,
    WheelEncoderConfig,
)
from sim.terrain import HeightMapTerrain, SoilPatch

CONFIGS = [HeightMapTerrain, SoilPatch, ImuConfig, WheelEncoderConfig, SteeringEncoderConfig,
           MotorTorqueConfig, PoseFixConfig, SensorSuiteConfig, DropoutWindow, BiasStep,
           StuckWheel, SoilChange, FaultSchedule]


def _simple(t: object) -> bool:
    if t in (float, int, bool, str, type(None)):
        return True
    if isinstance(t, type) and dataclasses.is_dataclass(t):
        return t.__dataclass_params__.frozen  # type: ignore[attr-defined]
    origin = typing.get_origin(t)
    if origin in (typing.Union, types.UnionType):
        return all(_simple(a) for a in typing.get_args(t))
    if origin is tuple:
        return all(a is Ellipsis or _simple(a) for a in typing.get_args(t))
    return False


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_config_class_shape(cls: type) -> None:
    params = cls.__dataclass_params__  # type: ignore[attr-defined]
    assert params.frozen and hasattr(cls, "__slots__")
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        assert f.kw_only, f.name
        assert _simple(hints[f.name]), f"{cls.__name__}.{f.name}: {hints[f.name]}"


def test_lists_from_toml_become_tuples() -> None:
    imu = ImuConfig(gyro_bias_radps=[0.1, 0.0, 0.0])  # type: ignore[arg-type]
    assert imu.gyro_bias_radps == (0.1, 0.0, 0.0)
    hm = HeightMapTerrain(origin_xy_m=[0, 0], cell_m=1, heights_m=[[0, 1], [2, 3]])  # type: ignore[arg-type]
    assert hm.heights_m == ((0.0, 1.0), (2.0, 3.0)) and hm.origin_xy_m == (0.0, 0.0)
    f = FaultSchedule(bias_steps=[BiasStep(sensor="gyro", t_s=0, bias=[1, 2, 3])])  # type: ignore[arg-type]
    assert f.bias_steps[0].bias == (1.0, 2.0, 3.0)
    hash(imu), hash(hm), hash(f)  # frozen configs are hashable (usable as cache keys)
