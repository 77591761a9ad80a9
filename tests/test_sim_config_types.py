"""The simulator's config classes stay buildable from TOML tables: frozen, slotted, keyword-only
dataclasses whose fields are numbers, bools, strings, tuples of those, or such dataclasses."""

from __future__ import annotations

import dataclasses
import types
import typing

import numpy as np
import pytest

from sim.actuators import ActuatorConfig, Actuators
from sim.equilibrium import EquilibriumConfig
from sim.faults import BiasStep, DropoutWindow, FaultSchedule, SoilChange, StuckWheel
from sim.sensors import (
    ImuConfig,
    MotorTorqueConfig,
    PoseFixConfig,
    SensorSuiteConfig,
    SteeringEncoderConfig,
    WheelEncoderConfig,
)
from sim.simulator import InitialPose
from sim.slip_dynamics import WheelSoilConfig
from sim.slip_model import ScriptedSlipConfig
from sim.terrain import HeightMapTerrain, PlaneTerrain, SoilFieldConfig, SoilPatch
from slipctl.errors import ConfigError
from slipctl.force_balance import BalanceSolverConfig
from slipctl.params import RoverParams
from slipctl.types import WheelCommand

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


# Configs with number fields, and the values their required fields need.
NUMERIC = [(ActuatorConfig, {}), (InitialPose, {}), (WheelSoilConfig, {}),
           (ScriptedSlipConfig, {}), (EquilibriumConfig, {}), (BalanceSolverConfig, {}),
           (SoilFieldConfig, {}), (PlaneTerrain, {"slope_rad": 0.1}), (ImuConfig, {}),
           (PoseFixConfig, {})]


def _number_fields(cls: type, required: dict) -> list[tuple[str, object]]:
    """(name, value) of the int and float fields, with the default or required value."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.init and hints[f.name] in (float, int):
            out.append((f.name, required.get(f.name, f.default)))
    return out


@pytest.mark.parametrize("cls, required", NUMERIC, ids=[c.__name__ for c, _ in NUMERIC])
def test_a_number_given_as_a_string_is_stored_as_the_number_it_was_checked_as(cls, required):
    # Every config keeps the value its check returned (as the sensor configs do): a float
    # field given as a string holds the float; an int field given as a whole float holds the
    # int; either equals the config built from the number.
    fields = _number_fields(cls, required)
    assert fields
    plain = cls(**required)
    for name, value in fields:
        given = str(value) if isinstance(value, float) else float(value)
        cfg = cls(**{**required, name: given})
        assert type(getattr(cfg, name)) is type(value), (name, getattr(cfg, name))
        assert cfg == plain, name
    name = fields[-1][0]
    with pytest.raises(ConfigError, match=f"{cls.__name__}.{name} = 'x' is not a number"):
        cls(**{**required, name: "x"})


def test_actuators_run_on_a_config_read_from_strings():
    rover = RoverParams.ishigami_testbed()
    cmd = WheelCommand(np.full(4, 0.2), np.full(4, 0.9))
    a = Actuators(rover, ActuatorConfig(wheel_lag_s="0.1", steer_lag_s="0.1",  # type: ignore[arg-type]
                                        motor_stall_torque_Nm="1.5"))  # type: ignore[arg-type]
    b = Actuators(rover, ActuatorConfig(wheel_lag_s=0.1, steer_lag_s=0.1,
                                        motor_stall_torque_Nm=1.5))
    for out_a, out_b in zip(a.update(cmd, 0.1), b.update(cmd, 0.1), strict=True):
        np.testing.assert_array_equal(out_a, out_b)


def test_imprint_camera_options_are_checked_when_it_is_built():
    from sim.imprint import ImprintCameraSensor

    wheel = RoverParams.ishigami_testbed().wheel
    with pytest.raises(ConfigError, match="unexpected keyword argument 'noise'"):
        ImprintCameraSensor(wheel, noise=3.0)
    with pytest.raises(ConfigError, match="render_imprint.noise_std = -1 is out of range"):
        ImprintCameraSensor(wheel, noise_std=-1.0)
    with pytest.raises(ConfigError, match="render_imprint.light_dir"):
        ImprintCameraSensor(wheel, light_dir="up")
    # Numbers given as strings render as the numbers.
    a = ImprintCameraSensor(wheel, noise_std="2", ambient="0.3", image_size=(64, 96))
    b = ImprintCameraSensor(wheel, noise_std=2.0, ambient=0.3, image_size=(64, 96))
    ia = a.maybe_capture(0.0, 0.2, 0.1, None, np.random.default_rng(3))
    ib = b.maybe_capture(0.0, 0.2, 0.1, None, np.random.default_rng(3))
    np.testing.assert_array_equal(ia.image, ib.image)
