"""The overhead camera's accuracy: a smooth calibration error over the ground (sim/sensors.py,
sim/random_field.py), and what it does to the camera-fed law (docs/design.md §8.13)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import experiments.episode as episode
from experiments.cli import packaged_config
from experiments.config import expand, load_runs
from experiments.scenario import build_scenario, build_sensor_config, build_simulator
from sim.random_field import GridField, gaussian_field
from sim.sensors import (
    CALIBRATION_EXTENT_M,
    PoseFixConfig,
    PoseFixSensor,
    SensorSuite,
    SensorSuiteConfig,
)
from sim.truth import TruthSample
from slipctl.errors import ConfigError
from slipctl.messages import POSE_FIX


def truth(t: float, x: float, y: float) -> TruthSample:
    z4 = np.zeros(4)
    return TruthSample(t_s=t, x_m=x, y_m=y, z_m=0.0, yaw_rad=0.3, roll_rad=0.0, pitch_rad=0.0,
                       vx_mps=0.0, vy_mps=0.0, yaw_rate_radps=0.0, ax_mps2=0.0, ay_mps2=0.0,
                       gravity_body_mps2=np.array([0.0, 0.0, -9.81]), steer_rad=z4,
                       omega_radps=z4, slip_ratio=z4, slip_angle_rad=z4,
                       vehicle_slip_angle_rad=0.0, load_N=z4, drawbar_pull_N=z4,
                       lateral_force_N=z4, torque_Nm=z4, sinkage_m=z4)


def fixes(config: PoseFixConfig, seed: int,
          points: list[tuple[float, float]]) -> tuple[np.ndarray, PoseFixSensor]:
    """The last pose fix of a rover standing at each point in turn for 0.5 s, and the camera."""
    suite = SensorSuite(SensorSuiteConfig(pose_fix=config), np.random.default_rng(seed))
    out = []
    for k, (x, y) in enumerate(points):
        suite.sample(truth(float(k), x, y))  # arrive
        ms = [m for m in suite.sample(truth(k + 0.5, x, y)) if m.sensor == POSE_FIX]
        out.append(ms[-1].value)
    sensor = suite.get(POSE_FIX)
    assert isinstance(sensor, PoseFixSensor)
    return np.array(out), sensor


CAMERA = PoseFixConfig(enabled=True, rate_hz=10.0, position_noise_std_m=0.001,
                       yaw_noise_std_rad=0.0, calibration_error_std_m=0.01,
                       calibration_length_m=0.5)
POINTS = [(0.0, 0.0), (0.3, 0.1), (1.07, -0.2), (2.5, 1.5)]


# --- the grid field ------------------------------------------------------------------------

def test_grid_field_is_bilinear_between_its_nodes_and_clamped_outside():
    f = GridField(np.array([[0.0, 1.0, 2.0], [10.0, 11.0, 12.0]]), (1.0, -1.0), 0.5)
    assert f.at(1.0, -1.0) == 0.0 and f.at(2.0, -0.5) == 12.0
    assert f.at(1.25, -1.0) == pytest.approx(0.5)                # along x
    assert f.at(1.0, -0.75) == pytest.approx(5.0)                # along y
    assert f.at(1.25, -0.75) == pytest.approx(5.5)               # mean of the four corners
    assert f.at(-3.0, -9.0) == 0.0 and f.at(9.0, 9.0) == 12.0    # edge values beyond the grid
    assert f.at(math.nan, 0.0) == 0.0 and f.at(1.0, math.inf, default=7.0) == 7.0
    with pytest.raises(ValueError, match="2 × 2"):
        GridField(np.zeros((1, 5)), (0.0, 0.0), 0.1)
    for cell in (0.0, -0.1, math.nan):
        with pytest.raises(ValueError, match="cell_m"):
            GridField(np.zeros((2, 2)), (0.0, 0.0), cell)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-2.0, 3.0), st.floats(-2.0, 3.0)), min_size=1, max_size=8))
def test_grid_field_at_many_is_at_at_each_point(points):
    f = gaussian_field(0.3, 0.4, (0.0, 1.0, 0.0, 1.0), np.random.default_rng(1))
    x, y = np.array(points).T
    assert f.at_many(x, y).tolist() == [f.at(a, b) for a, b in points]


def test_gaussian_field_has_zero_mean_the_stated_std_and_is_seeded():
    a = gaussian_field(0.01, 0.5, CALIBRATION_EXTENT_M, np.random.default_rng(4))
    b = gaussian_field(0.01, 0.5, CALIBRATION_EXTENT_M, np.random.default_rng(4))
    c = gaussian_field(0.01, 0.5, CALIBRATION_EXTENT_M, np.random.default_rng(5))
    assert abs(float(a.values.mean())) < 1e-15
    assert float(a.values.std()) == pytest.approx(0.01, rel=1e-12)
    assert np.array_equal(a.values, b.values) and not np.array_equal(a.values, c.values)
    assert a.cell_m == 0.125 and a.origin_xy_m == (-1.0, -2.5)
    assert a.values.shape == (41, 41)  # 5 m / 0.125 m = 40 cells per axis


# --- the camera --------------------------------------------------------------------------------

def test_a_fix_is_off_by_the_field_at_the_true_position_plus_white_noise():
    quiet = dataclasses.replace(CAMERA, position_noise_std_m=0.0)
    got, sensor = fixes(quiet, 7, POINTS)
    assert sensor.calibration_error is not None
    ex, ey = sensor.calibration_error
    want = [[x + ex.at(x, y), y + ey.at(x, y)] for x, y in POINTS]
    np.testing.assert_allclose(got[:, :2], want, rtol=0, atol=1e-15)
    assert np.ptp(got[:, 0] - [p[0] for p in POINTS]) > 1e-3  # the error differs over the ground
    np.testing.assert_allclose(got[:, 2], 0.3, rtol=0, atol=1e-15)  # the heading is untouched
    # The two axes are independent draws, and each has the configured spread.
    assert not np.array_equal(ex.values, ey.values)
    assert float(ex.values.std()) == pytest.approx(0.01, rel=1e-12)
    assert abs(np.corrcoef(ex.values.ravel(), ey.values.ravel())[0, 1]) < 0.5


def test_the_field_leaves_the_white_noise_stream_as_it_was():
    with_field, sensor = fixes(CAMERA, 3, POINTS)
    without, _ = fixes(dataclasses.replace(CAMERA, calibration_error_std_m=0.0), 3, POINTS)
    assert sensor.calibration_error is not None
    ex, ey = sensor.calibration_error
    field = np.array([[ex.at(x, y), ey.at(x, y)] for x, y in POINTS])
    np.testing.assert_allclose(with_field[:, :2] - field, without[:, :2], rtol=0, atol=1e-15)
    assert np.max(np.abs(field)) > 1e-3


def test_no_field_by_default():
    assert PoseFixConfig().calibration_error_std_m == 0.0
    assert PoseFixSensor(PoseFixConfig(enabled=True),
                         np.random.default_rng(0)).calibration_error is None


@pytest.mark.parametrize(("key", "value", "bounds"), [
    ("calibration_error_std_m", -0.01, r"\[0, 1\]"),
    ("calibration_length_m", 0.0, r"\(0, 100\]"),
    ("calibration_length_m", math.nan, r"\(0, 100\]"),
])
def test_bad_calibration_settings_are_refused_by_name(key, value, bounds):
    with pytest.raises(ConfigError, match=rf"PoseFixConfig.{key} = .* {bounds}"):
        PoseFixConfig(**{key: value})
    (spec,) = expand({"estimator": {"kind": "mocap", "mocap": {key: value}}})
    with pytest.raises(ConfigError, match=rf"MocapConfig.{key} = .* {bounds}"):
        build_sensor_config(build_scenario(spec.config))


def test_the_mocap_settings_reach_the_simulated_camera():
    (spec,) = expand({"estimator": {"kind": "mocap", "mocap": {
        "calibration_error_std_m": 0.02, "calibration_length_m": 0.7}}})
    pose = build_sensor_config(build_scenario(spec.config)).pose_fix
    assert (pose.calibration_error_std_m, pose.calibration_length_m) == (0.02, 0.7)


# --- what it does in closed loop ---------------------------------------------------------------

def law_on_the_camera(calibration_m: float, seed: int = 1):
    """The demo's camera-fed law at 10°, and the camera's calibration error of that run."""
    (spec,) = load_runs(packaged_config("table2.toml"), [
        "controller.kind='paper'", "terrain.slope_deg=10.0", f"seed={seed}", "duration_s=60.0",
        f"estimator.mocap.calibration_error_std_m={calibration_m}"])
    sc = build_scenario(spec.config)
    camera = build_simulator(sc, sc.rngs()).sensors.get(POSE_FIX)
    return episode.run_episode(spec.config).timeseries, camera.calibration_error


def test_the_camera_fed_law_follows_the_cameras_distorted_line():
    # The law keeps the *measured* position's direction along the path (its feedforward acts
    # within a control period, its gains slowly), so the true lateral offset y becomes the
    # camera's error left behind since the start, e_y(start) − e_y(here), and the true distance
    # error grows with the camera's accuracy rather than with its 1 mm precision.
    # Seed 3 at 10°: 9 mm RMS of the field's change along the path.
    ts, (ex, ey) = law_on_the_camera(0.01, seed=3)
    ts0, none = law_on_the_camera(0.0, seed=3)
    assert none is None
    x, y = np.asarray(ts["x_m"]), np.asarray(ts["y_m"])
    left_behind = ey.at(float(x[0]), float(y[0])) - ey.at_many(x, y)
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    assert rms(left_behind) > 0.006                       # this seed's field moves along the path
    assert rms(y) > 1.5 * rms(np.asarray(ts0["y_m"]))     # worse than on a precise camera
    assert rms(y - left_behind) < 0.5 * rms(y)            # and it is the camera's error
