"""Fault injection (sim/faults.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.faults import BiasStep, DropoutWindow, FaultSchedule, SoilChange, StuckWheel
from sim.sensors import SensorSuite, SensorSuiteConfig
from sim.truth import TruthSample
from slipctl.errors import ConfigError, ShapeError
from slipctl.messages import Measurement
from slipctl.params import SoilParams

SOIL_A = SoilParams.ding_simulant(n0=1.1, n1=0.3, shear_modulus_m=0.011)
SOIL_B = SoilParams.ding_simulant(n0=1.1, n1=0.0, shear_modulus_m=0.02)
SOIL_C = SoilParams.ding_simulant_wh1()


def truth(t: float) -> TruthSample:
    z4 = np.zeros(4)
    return TruthSample(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                       np.array([0.0, 0.0, -9.81]), z4, z4, z4, z4, 0.0, z4, z4, z4, z4, z4)


def meas(sensor: str, t: float, value: list[float]) -> Measurement:
    return Measurement(sensor, t, np.array(value), np.full(len(value), 0.1))


def stream() -> list[Measurement]:
    out = []
    for k in range(11):
        t = 0.1 * k
        out += [meas("gyro", t, [0.0, 0.0, 1.0]), meas("wheel_encoders", t, [1.0, 2.0, 3.0, 4.0])]
    return out


def test_empty_schedule_changes_nothing() -> None:
    ms = stream()
    out = FaultSchedule().filter(ms)
    assert out == ms and out is not ms
    assert not FaultSchedule().stuck_mask(5.0).any()
    assert FaultSchedule().soil_override(5.0) is None


def test_dropout_window_removes_only_that_sensor_in_the_window() -> None:
    f = FaultSchedule(dropouts=(DropoutWindow(sensor="gyro", t_start_s=0.3, t_end_s=0.6),))
    out = f.filter(stream())
    gyro_t = [round(m.t_s, 9) for m in out if m.sensor == "gyro"]
    assert gyro_t == [0.0, 0.1, 0.2, 0.6, 0.7, 0.8, 0.9, 1.0]  # [0.3, 0.6) dropped
    assert sum(m.sensor == "wheel_encoders" for m in out) == 11
    # Open-ended window.
    f2 = FaultSchedule(dropouts=(DropoutWindow(sensor="wheel_encoders", t_start_s=0.95),))
    assert sum(m.sensor == "wheel_encoders" for m in f2.filter(stream())) == 10


def test_bias_steps_add_from_their_time_and_sum() -> None:
    f = FaultSchedule(bias_steps=(
        BiasStep(sensor="gyro", t_s=0.5, bias=(0.1, 0.0, -0.2)),
        BiasStep(sensor="gyro", t_s=0.8, bias=(0.01,)),          # one entry: all channels
        BiasStep(sensor="wheel_encoders", t_s=0.0, bias=(0.0, 0.0, 0.5, 0.0)),
    ))
    out = f.filter(stream())
    gyro = {round(m.t_s, 9): m.value for m in out if m.sensor == "gyro"}
    np.testing.assert_allclose(gyro[0.4], [0.0, 0.0, 1.0], rtol=0, atol=0)
    np.testing.assert_allclose(gyro[0.5], [0.1, 0.0, 0.8], rtol=0, atol=1e-15)
    np.testing.assert_allclose(gyro[0.9], [0.11, 0.01, 0.81], rtol=0, atol=1e-15)
    enc = [m.value for m in out if m.sensor == "wheel_encoders"]
    np.testing.assert_allclose(enc, np.tile([1.0, 2.0, 3.5, 4.0], (11, 1)), rtol=0, atol=0)
    stds = {tuple(m.std) for m in out}
    assert stds == {(0.1,) * 3, (0.1,) * 4}  # configured noise std unchanged
    assert [m.t_s for m in out] == [m.t_s for m in stream()]  # order kept


def test_bias_that_does_not_fit_a_plugged_in_sensor() -> None:
    f = FaultSchedule(bias_steps=(BiasStep(sensor="lidar", t_s=0.0, bias=(1.0, 2.0, 3.0)),),
                      extra_sensor_names=("lidar",))
    with pytest.raises(ShapeError, match="does not fit sensor 'lidar'"):
        f.filter([meas("lidar", 0.5, [0.1, 0.2])])


def test_the_imprint_camera_takes_dropouts_but_no_bias_steps() -> None:
    # Its images have no values to offset: a bias step on it would be accepted and do nothing.
    accepted = ("must be one of gyro, accel, wheel_encoders, steering_encoders, motor_torque, "
                "pose_fix, visual_odometry or a plugged-in sensor")
    with pytest.raises(ConfigError, match=r"BiasStep.sensor = 'imprint' takes no bias steps.*"
                                          + accepted):
        BiasStep(sensor="imprint", t_s=0.0, bias=(100.0,))
    with pytest.raises(ConfigError, match=r"BiasStep.sensor = 'imprint' takes no bias steps"):
        FaultSchedule(bias_steps=[{"sensor": "imprint", "t_s": 1.0, "bias": [1.0]}])
    f = FaultSchedule(dropouts=(DropoutWindow(sensor="imprint", t_start_s=1.0, t_end_s=2.0),))
    assert f.sensor_dropped("imprint", 1.5) and not f.sensor_dropped("imprint", 2.0)


def test_stuck_wheel_mask() -> None:
    f = FaultSchedule(stuck_wheels=(StuckWheel(wheel=3, t_start_s=1.0, t_end_s=2.0),
                                    StuckWheel(wheel=1, t_start_s=1.5)))
    np.testing.assert_array_equal(f.stuck_mask(0.99), [False, False, False, False])
    np.testing.assert_array_equal(f.stuck_mask(1.0), [False, False, True, False])  # wheel 3 = RR
    np.testing.assert_array_equal(f.stuck_mask(1.7), [True, False, True, False])
    np.testing.assert_array_equal(f.stuck_mask(2.0), [True, False, False, False])
    np.testing.assert_array_equal(f.stuck_mask(1e9), [True, False, False, False])
    assert StuckWheel(wheel=2, t_start_s=0.0).t_end_s == math.inf


def test_soil_override_latest_change_wins() -> None:
    f = FaultSchedule(soil_changes=(SoilChange(t_s=5.0, soil=SOIL_B),
                                    SoilChange(t_s=2.0, soil=SOIL_A),
                                    SoilChange(t_s=5.0, soil=SOIL_C)))
    assert f.soil_override(1.9) is None
    assert f.soil_override(2.0) is SOIL_A
    assert f.soil_override(4.99) is SOIL_A
    assert f.soil_override(5.0) is SOIL_C  # equal times: the one listed last
    assert f.soil_override(100.0) is SOIL_C


def test_filter_on_a_real_sensor_stream() -> None:
    suite = SensorSuite(SensorSuiteConfig(), np.random.default_rng(1))
    f = FaultSchedule(dropouts=(DropoutWindow(sensor="accel", t_start_s=0.0, t_end_s=0.5),),
                      bias_steps=(BiasStep(sensor="steering_encoders", t_s=0.0, bias=(0.2,)),))
    raw = suite.sample(truth(0.0)) + suite.sample(truth(1.0))
    out = f.filter(raw)
    accel = [m.t_s for m in out if m.sensor == "accel"]
    assert min(accel) == pytest.approx(0.5) and len(accel) == 51
    steer_raw = np.array([m.value for m in raw if m.sensor == "steering_encoders"])
    steer = np.array([m.value for m in out if m.sensor == "steering_encoders"])
    np.testing.assert_allclose(steer - steer_raw, 0.2, rtol=0, atol=1e-15)


def test_from_mappings_like_toml_tables() -> None:
    f = FaultSchedule(dropouts=[{"sensor": "pose_fix", "t_start_s": 1.0, "t_end_s": math.inf}],
                      stuck_wheels=[{"wheel": 4, "t_start_s": 0.0}])
    assert f.dropouts == (DropoutWindow(sensor="pose_fix", t_start_s=1.0),)
    assert f.stuck_mask(0.0)[3]


def test_validation() -> None:
    with pytest.raises(ConfigError, match=r"dropouts\[0\].sensor = 'gps' is not a known sensor: "
                                          r"must be one of gyro, accel, wheel_encoders, "
                                          r"steering_encoders, motor_torque, pose_fix, "
                                          r"visual_odometry, imprint"):
        FaultSchedule(dropouts=(DropoutWindow(sensor="gps", t_start_s=0.0),))
    with pytest.raises(ConfigError, match=r"bias_steps\[0\].sensor = 'lidar'"):
        FaultSchedule(bias_steps=(BiasStep(sensor="lidar", t_s=0.0, bias=(1.0,)),))
    FaultSchedule(bias_steps=(BiasStep(sensor="lidar", t_s=0.0, bias=(1.0,)),),
                  extra_sensor_names=("lidar",))
    with pytest.raises(ConfigError, match=r"DropoutWindow.t_end_s = 1 is before the start \(2\)"):
        DropoutWindow(sensor="gyro", t_start_s=2.0, t_end_s=1.0)
    with pytest.raises(ConfigError, match=r"StuckWheel.t_end_s = 0.5 is before the start"):
        StuckWheel(wheel=1, t_start_s=1.0, t_end_s=0.5)
    with pytest.raises(ConfigError, match=r"StuckWheel.wheel = 5 is out of range"):
        StuckWheel(wheel=5, t_start_s=0.0)
    with pytest.raises(ConfigError, match=r"StuckWheel.wheel = 0 is out of range"):
        StuckWheel(wheel=0, t_start_s=0.0)
    with pytest.raises(ConfigError, match=r"t_start_s = nan is not finite"):
        DropoutWindow(sensor="gyro", t_start_s=float("nan"))
    with pytest.raises(ConfigError, match=r"has 2 entries: sensor 'gyro' has 3 channels"):
        BiasStep(sensor="gyro", t_s=0.0, bias=(1.0, 2.0))
    with pytest.raises(ConfigError, match=r"BiasStep.bias\[1\] = nan is not finite"):
        BiasStep(sensor="gyro", t_s=0.0, bias=(1.0, float("nan"), 0.0))
    with pytest.raises(ConfigError, match="must be a SoilParams"):
        SoilChange(t_s=0.0, soil="clay")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"stuck_wheels\[0\] = 3 must be a StuckWheel"):
        FaultSchedule(stuck_wheels=(3,))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"dropouts\[0\]: .*unexpected keyword"):
        FaultSchedule(dropouts=[{"sensor": "gyro", "t_start": 0.0}])  # type: ignore[list-item]


def test_a_window_that_ends_at_its_start_is_valid_and_never_active() -> None:
    d = DropoutWindow(sensor="gyro", t_start_s=1.0, t_end_s=1.0)
    s = StuckWheel(wheel=2, t_start_s=1.0, t_end_s=1.0)
    assert not d.active(1.0) and not s.active(1.0)
    f = FaultSchedule(dropouts=(d,), stuck_wheels=(s,))
    assert not f.sensor_dropped("gyro", 1.0)
    assert not f.stuck_mask(1.0).any()
    assert len(f.filter([meas("gyro", 1.0, [0.0, 0.0, 0.0])])) == 1
