"""Each injected fault shows its effect on a simulated run."""

import dataclasses
import math

import numpy as np
from numpy.testing import assert_allclose

from sim.equilibrium import ForceBalanceSlipModel
from sim.faults import BiasStep, DropoutWindow, FaultSchedule, SoilChange, StuckWheel
from sim.sensors import SensorSuite, SensorSuiteConfig
from sim.simulator import Simulator
from sim.terrain import PlaneTerrain
from slipctl.params import RoverParams, SoilParams
from slipctl.types import WheelCommand

ROVER = RoverParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_testbed()
CMD = WheelCommand(np.zeros(4), np.full(4, 0.9))


def run(faults, seconds=8.0, slope_deg=0.0):
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=math.radians(slope_deg)), SOIL,
                    ForceBalanceSlipModel(), dt_s=0.1,
                    sensors=SensorSuite(SensorSuiteConfig(), np.random.default_rng(1)),
                    faults=faults)
    truths, meas = [], []
    for _ in range(round(seconds / 0.1)):
        truths.append(sim.step(CMD))
        meas += sim.measurements
    return truths, meas


def series(meas, sensor):
    sel = [m for m in meas if m.sensor == sensor]
    return np.array([m.t_s for m in sel]), np.array([m.value for m in sel])


def test_stuck_wheel_stops_the_wheel_and_the_rover():
    truths, meas = run(FaultSchedule(stuck_wheels=(StuckWheel(wheel=1, t_start_s=3.0),)))
    before = [t for t in truths if t.t_s < 3.0]
    after = [t for t in truths if t.t_s > 3.5]
    assert all(t.omega_radps[0] == 0.0 for t in after) and after[-1].omega_radps[1] == 0.9
    # One locked wheel on this soil brakes more than three driven wheels can pull: stuck.
    assert all(t.traction_lost for t in after) and not any(t.traction_lost for t in before)
    assert after[-1].x_m - after[0].x_m < 0.01 * (before[-1].x_m - before[0].x_m) + 1e-3
    t, enc = series(meas, "wheel_encoders")
    assert np.all(np.abs(enc[t > 3.5, 0]) < 0.05) and np.all(enc[t > 3.5, 1] > 0.8)


def test_soil_change_changes_the_slip():
    soft = dataclasses.replace(SOIL, n1=1.16)
    truths, _ = run(FaultSchedule(soil_changes=(SoilChange(t_s=4.0, soil=soft),)))
    s_before = truths[30].slip_ratio  # t = 3.1 s
    s_after = truths[-1].slip_ratio
    assert np.all(s_after > s_before + 0.03)


def test_dropout_window_removes_the_sensor_samples():
    _, meas = run(FaultSchedule(dropouts=(DropoutWindow(sensor="gyro", t_start_s=2.0,
                                                        t_end_s=3.0),)))
    t, _ = series(meas, "gyro")
    assert not np.any((t >= 2.0) & (t < 3.0))
    assert np.any(t < 2.0) and np.any(t >= 3.0)
    t_acc, _ = series(meas, "accel")
    assert np.any((t_acc >= 2.0) & (t_acc < 3.0))  # other sensors unaffected


def test_bias_step_shifts_the_readings():
    bias = 0.05
    _, meas = run(FaultSchedule(bias_steps=(BiasStep(sensor="gyro", t_s=4.0,
                                                     bias=(0.0, 0.0, bias)),)))
    t, gyro = series(meas, "gyro")
    shift = gyro[t >= 4.0, 2].mean() - gyro[t < 4.0, 2].mean()
    # Straight drive on flat ground: true yaw rate 0; noise 0.1°/s per sample, ~400 samples.
    assert abs(shift - bias) < 0.002


def test_imprint_camera_captures_at_its_rate_and_drops_out_in_a_window():
    from sim.imprint import ImprintCameraSensor

    sim = Simulator(ROVER, PlaneTerrain(slope_rad=math.radians(10.0)), SOIL,
                    ForceBalanceSlipModel(), dt_s=0.1,
                    faults=FaultSchedule(dropouts=(DropoutWindow(sensor="imprint", t_start_s=2.0,
                                                                 t_end_s=3.0),)),
                    # Looking right at the wheel (no offset): an image shows the slip of its time.
                    imprint_camera=ImprintCameraSensor(ROVER.wheel, rate_hz=2.0, wheel_index=1,
                                                       track_offset_m=0.0),
                    imprint_rng=np.random.default_rng(0))
    shots = []
    for _ in range(40):
        truth = sim.step(CMD)
        for shot in sim.images:
            shots.append(shot)
            # The image shows the imaged wheel's true slip at the time of capture.
            assert shot.truth.slip == float(truth.slip_ratio[1])
            assert shot.truth.side_slip_rad == float(truth.slip_angle_rad[1])
    times = np.array([s.t_s for s in shots])
    assert not np.any((times >= 2.0) & (times < 3.0))
    # 2 Hz from the first step on (0.1, 0.6, ..., 3.6 s): the two inside the window are lost.
    assert_allclose(times, [0.1, 0.6, 1.1, 1.6, 3.1, 3.6], atol=1e-9)
