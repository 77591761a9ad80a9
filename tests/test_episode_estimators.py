"""The episode loop runs an estimator and feeds its latest estimate to the controller."""

import math

import numpy as np
import pytest

import experiments.episode as episode
import experiments.scenario as scenario
from experiments.cli import main
from experiments.config import expand
from experiments.scenario import build_scenario, build_sensor_config, build_simulator
from slipctl.errors import ConfigError
from slipctl.messages import ACCEL, GYRO, POSE_FIX

SHORT = {"duration_s": 3.0, "seed": 3, "terrain": {"slope_deg": 10.0}}


def run(**estimator):
    (spec,) = expand({**SHORT, "estimator": estimator})
    return episode.run_episode(spec.config)


def test_truth_estimate_is_the_truth():
    ts = run(kind="truth").timeseries
    for est, true in (("est_x_m", "x_m"), ("est_y_m", "y_m"), ("est_yaw_rad", "yaw_rad"),
                      ("est_beta0_rad", "beta0_rad"), ("est_slip2", "slip2"),
                      ("est_beta3_rad", "beta3_rad")):
        np.testing.assert_array_equal(ts[est], ts[true])
    assert np.all(np.isnan(ts["nees"]))


class Recorder:
    """Wraps a controller and keeps what it was fed."""

    def __init__(self, inner):
        self.inner, self.fed = inner, []

    def reset(self):
        self.inner.reset()

    def step(self, state, slip, path, t_s):
        self.fed.append((t_s, state, slip))
        return self.inner.step(state, slip, path, t_s)


def test_controller_gets_the_latest_estimate_at_its_control_instants(monkeypatch):
    made = []

    def build(sc):
        made.append(Recorder(episode_build(sc)))
        return made[-1]

    episode_build = scenario.build_controller
    monkeypatch.setattr(scenario, "build_controller", build)  # what build_run calls
    ts = run(kind="mocap").timeseries
    fed = made[0].fed
    assert [t for t, _, _ in fed] == pytest.approx(np.arange(0.0, 3.0, 0.5))
    for t_s, state, slip in fed:
        k = int(np.argmin(np.abs(ts["t_s"] - t_s)))
        assert state.x_m == ts["est_x_m"][k] and state.yaw_rad == ts["est_yaw_rad"][k]
        assert slip.vehicle_slip_angle_rad == ts["est_beta0_rad"][k] or not slip.valid
    # The camera's estimate is not the truth, but within a few σ of it.
    err = np.hypot(ts["est_x_m"] - ts["x_m"], ts["est_y_m"] - ts["y_m"])
    assert 0.0 < np.max(err[1:]) < 5 * 0.005 * math.sqrt(2)


def test_mocap_camera_is_the_pose_fix_sensor_at_the_configured_rate():
    (spec,) = expand({**SHORT, "estimator": {"kind": "mocap", "mocap": {"rate_hz": 4.0}}})
    sc = build_scenario(spec.config)
    sim = build_simulator(sc, sc.rngs())
    assert sim.sensors is not None and sim.sensors.names == (POSE_FIX,)
    times = []
    for _ in range(10):
        sim.step(episode.WheelCommand.stop())
        times += [m.t_s for m in sim.measurements]
    assert times == pytest.approx(np.arange(1, 5) / 4.0)


def test_a_gyro_heading_camera_also_samples_the_imu():
    (spec,) = expand({**SHORT, "estimator": {"kind": "mocap", "mocap": {"heading": "gyro"}}})
    sc = build_scenario(spec.config)
    sim = build_simulator(sc, sc.rngs())
    assert sim.sensors is not None and set(sim.sensors.names) == {POSE_FIX, GYRO, ACCEL}
    (spec,) = expand({**SHORT, "estimator": {"kind": "mocap", "mocap": {"heading": 3}}})
    with pytest.raises(ConfigError, match=r"MocapConfig.heading = 3 is not one of"):
        build_sensor_config(build_scenario(spec.config))


def test_pose_fix_stays_off_for_other_estimators_unless_configured():
    (spec,) = expand({**SHORT, "sensors": {"enabled": True}})
    assert not build_sensor_config(build_scenario(spec.config)).pose_fix.enabled
    (spec,) = expand({**SHORT, "estimator": {"kind": "mocap"},
                      "sensors": {"config": {"pose_fix": {"enabled": True}}}})
    with pytest.raises(ConfigError, match=r"the mocap camera is the pose fix"):
        build_sensor_config(build_scenario(spec.config))


def test_unknown_estimator_kind_is_rejected_with_the_valid_ones(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"'estimator.kind' = 'kalman' is not one of: 'truth', "
                                          r"'mocap'"):
        expand({"estimator": {"kind": "kalman"}})
    cfg = tmp_path / "c.toml"
    cfg.write_text("duration_s = 1.0\n")
    rc = main(["run", str(cfg), "--out", str(tmp_path / "o"), "--set", "estimator.kind='kalman'"])
    assert rc == 2
    assert "'estimator.kind' = 'kalman' is not one of: 'truth', 'mocap'" in capsys.readouterr().err


def test_every_message_reaches_the_estimator_imprint_images_included(monkeypatch):
    got = []

    class Listener:
        def __init__(self, inner):
            self.inner = inner

        def reset(self, initial=None, t_s=0.0):
            self.inner.reset(initial, t_s)

        def step(self, messages, command, t_s):
            got.append((t_s, list(messages)))
            return self.inner.step(messages, command, t_s)

    real = scenario.build_estimator
    monkeypatch.setattr(scenario, "build_estimator", lambda sc, sim: Listener(real(sc, sim)))
    (spec,) = expand({**SHORT, "duration_s": 6.5, "estimator": {"kind": "mocap"},
                      "sensors": {"enabled": True, "imprint": {"enabled": True}}})
    res = episode.run_episode(spec.config)
    frames = [m for _, ms in got for m in ms if isinstance(m, episode.ImageFrame)]
    assert len(frames) == len(res.tables["imprint"]["t_s"]) > 0
    assert all(f.camera.track_offset_m > 0.0 and f.wheel_index == 1 for f in frames)
    # Each call carries the samples taken since the previous one, none from the future.
    for (t_prev, _), (t_s, ms) in zip(got, got[1:], strict=False):
        assert all(t_prev < m.t_s <= t_s + 1e-9 for m in ms)
    sensors = {m.sensor for _, ms in got for m in ms}
    assert sensors == {"gyro", "accel", "wheel_encoders", "steering_encoders", "motor_torque",
                       "pose_fix", "imprint"}


def test_the_realtime_factor_sets_the_timed_traverse_against_its_wall_time(monkeypatch):
    # The wall clock starts after the standstill calibration (estimator.calibration_s), so the
    # simulated time it is set against must start there too. On a clock that advances by the
    # same amount at every reading, the same traverse gives the same factor with and without
    # a calibration before it, and the factor is the traverse's duration over the clock's
    # advance from the first reading to the last.
    import types

    readings = []

    def perf_counter():
        readings.append(1e-3 * (len(readings) + 1))
        return readings[-1]

    monkeypatch.setattr(episode, "time", types.SimpleNamespace(perf_counter=perf_counter))
    factors = []
    for calibration in (0.0, 3.0):
        readings.clear()
        m = run(kind="mocap", calibration_s=calibration).metrics
        assert m["duration_s"] == pytest.approx(SHORT["duration_s"])
        assert m["realtime_factor"] == pytest.approx(
            m["duration_s"] / (readings[-1] - readings[0]), rel=1e-12)
        factors.append(m["realtime_factor"])
    assert factors[1] == pytest.approx(factors[0], rel=1e-12)
