"""Each injected fault shows its effect on a simulated run."""

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim.equilibrium import ForceBalanceSlipModel
from sim.faults import BiasStep, DropoutWindow, FaultSchedule, SoilChange, StuckWheel
from sim.sensors import SensorSuite, SensorSuiteConfig
from sim.simulator import Simulator
from sim.slip_model import SlipContext, SlipSolution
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


# --- when a fault starts and ends --------------------------------------------------------------
#
# Step k runs over [k dt, (k + 1) dt] and is faulted if its start lies in the fault's window
# [t_start, t_end): a window on multiples of dt covers exactly steps t_start/dt … t_end/dt − 1,
# however far into the run (times such as 1.0 or 0.9 are not reached by summing 0.1 or 0.3).

WINDOWS = [(0.1, 1.0, 10.0), (0.1, 4.3, 30.0), (0.1, 12.5, 18.8), (0.3, 0.9, 9.3)]


class _Recorder:
    """A slip model that moves the rover slowly ahead and records what each step gave it."""

    def __init__(self) -> None:
        self.omega: list[np.ndarray] = []
        self.soils: list[tuple[SoilParams, ...]] = []

    def solve(self, ctx: SlipContext) -> SlipSolution:
        self.omega.append(np.array(ctx.omega_radps))
        self.soils.append(ctx.soils)
        return SlipSolution(0.02, 0.0, 0.0)


def _recorded_run(dt_s, seconds, **kw):
    model = _Recorder()
    sim = Simulator(ROVER, PlaneTerrain(slope_rad=0.0), SOIL, model, dt_s=dt_s, **kw)
    images = []
    for _ in range(round(seconds / dt_s)):
        sim.step(CMD)
        images += sim.images
    return model, images


@pytest.mark.parametrize("dt_s, start_s, end_s", WINDOWS)
def test_a_stuck_wheel_holds_exactly_the_steps_of_its_window(dt_s, start_s, end_s):
    faults = FaultSchedule(stuck_wheels=(StuckWheel(wheel=2, t_start_s=start_s, t_end_s=end_s),))
    model, _ = _recorded_run(dt_s, end_s + 5 * dt_s, faults=faults)
    stuck = [k for k, w in enumerate(model.omega) if w[1] == 0.0]
    assert stuck == list(range(round(start_s / dt_s), round(end_s / dt_s)))
    assert all(w[0] == 0.9 for w in model.omega)  # the other wheels turn throughout


@pytest.mark.parametrize("dt_s, start_s, _end_s", WINDOWS)
def test_a_soil_change_acts_from_the_step_that_starts_at_it(dt_s, start_s, _end_s):
    soft = dataclasses.replace(SOIL, n1=1.16)
    faults = FaultSchedule(soil_changes=(SoilChange(t_s=start_s, soil=soft),))
    model, _ = _recorded_run(dt_s, start_s + 5 * dt_s, faults=faults)
    changed = [k for k, soils in enumerate(model.soils) if soils == (soft,) * 4]
    assert changed == list(range(round(start_s / dt_s), len(model.soils)))
    assert all(soils == (SOIL,) * 4 for soils in model.soils[:changed[0]])


@pytest.mark.parametrize("dt_s, start_s, end_s", [(0.1, 5.1, 10.1), (0.3, 0.9, 2.7)])
def test_an_imprint_dropout_loses_exactly_the_images_of_its_window(dt_s, start_s, end_s):
    from sim.imprint import ImprintCameraSensor

    # A capture every other step from the first (its period two steps), looking right at the
    # wheel, so that images come at the window's start and end steps.
    every = 2
    cam = ImprintCameraSensor(ROVER.wheel, rate_hz=1.0 / (every * dt_s), wheel_index=1,
                              track_offset_m=0.0, image_size=(64, 96))
    faults = FaultSchedule(dropouts=(DropoutWindow(sensor="imprint", t_start_s=start_s,
                                                   t_end_s=end_s),))
    _, images = _recorded_run(dt_s, end_s + 3 * every * dt_s, faults=faults,
                              imprint_camera=cam, imprint_rng=np.random.default_rng(0))
    n = round((end_s + 3 * every * dt_s) / dt_s)
    due = [round(j * dt_s, 9) for j in range(1, n + 1, every)]  # nominal capture times
    kept = [t for t in due if not start_s <= t < end_s]
    assert start_s in due and end_s in due  # the window's ends fall on captures
    assert_allclose([im.t_s for im in images], kept, rtol=0, atol=1e-9)
