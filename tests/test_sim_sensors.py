"""Simulated sensors (sim/sensors.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.attitude import body_axes, gravity_in_body, roll_pitch
from sim.motion import _rotation_vector
from sim.sensors import (
    GyroSensor,
    ImuConfig,
    MotorTorqueConfig,
    PoseFixConfig,
    SampleClock,
    SensorSuite,
    SensorSuiteConfig,
    SteeringEncoderConfig,
    VisualOdometryConfig,
    WheelEncoderConfig,
)
from sim.terrain import PlaneTerrain
from sim.truth import TruthSample
from slipctl.attitude import attitude_matrix
from slipctl.errors import ConfigError, ShapeError
from slipctl.messages import SENSOR_NAMES, Measurement

G = 9.81


def truth(t: float = 0.0, **kw: object) -> TruthSample:
    base = dict(t_s=t, x_m=0.0, y_m=0.0, z_m=0.0, yaw_rad=0.0, roll_rad=0.0, pitch_rad=0.0,
                vx_mps=0.0, vy_mps=0.0, yaw_rate_radps=0.0, ax_mps2=0.0, ay_mps2=0.0,
                gravity_body_mps2=np.array([0.0, 0.0, -G]), steer_rad=np.zeros(4),
                omega_radps=np.zeros(4), slip_ratio=np.zeros(4), slip_angle_rad=np.zeros(4),
                vehicle_slip_angle_rad=0.0, load_N=np.zeros(4), drawbar_pull_N=np.zeros(4),
                lateral_force_N=np.zeros(4), torque_Nm=np.zeros(4), sinkage_m=np.zeros(4))
    base.update(kw)
    return TruthSample(**base)  # type: ignore[arg-type]


QUIET_IMU = ImuConfig(gyro_noise_std_radps=0.0, gyro_bias_turn_on_std_radps=0.0,
                      gyro_bias_walk_radps_per_sqrt_s=0.0, accel_noise_std_mps2=0.0,
                      accel_bias_turn_on_std_mps2=0.0, accel_bias_walk_mps2_per_sqrt_s=0.0)


def run(config: SensorSuiteConfig, seed: int, t_end: float, dt: float = 0.1,
        **truth_kw: object) -> list[Measurement]:
    suite = SensorSuite(config, np.random.default_rng(seed))
    out: list[Measurement] = []
    for k in range(int(round(t_end / dt)) + 1):
        out += suite.sample(truth(k * dt, **truth_kw))
    return out


def values(ms: list[Measurement], name: str) -> np.ndarray:
    return np.array([m.value for m in ms if m.sensor == name])


def times(ms: list[Measurement], name: str) -> np.ndarray:
    return np.array([m.t_s for m in ms if m.sensor == name])


ALL_ON = SensorSuiteConfig(pose_fix=PoseFixConfig(enabled=True),
                           visual_odometry=VisualOdometryConfig(enabled=True))


def test_deterministic_for_a_seed() -> None:
    kw = dict(omega_radps=np.full(4, 0.9), torque_Nm=np.full(4, 0.3), x_m=0.2)
    a = run(ALL_ON, 7, 3.0, **kw)
    b = run(ALL_ON, 7, 3.0, **kw)
    c = run(ALL_ON, 8, 3.0, **kw)
    assert [m.sensor for m in a] == [m.sensor for m in b]
    assert {m.sensor for m in a} == set(SENSOR_NAMES)
    for ma, mb in zip(a, b, strict=True):
        assert ma.t_s == mb.t_s
        np.testing.assert_array_equal(ma.value, mb.value)
    assert len(a) == len(c)
    assert any(not np.array_equal(ma.value, mc.value) for ma, mc in zip(a, c, strict=True))


def test_sample_stream_does_not_depend_on_step_size() -> None:
    kw = dict(omega_radps=np.full(4, 0.9))
    a = run(ALL_ON, 3, 2.0, dt=0.1, **kw)
    b = run(ALL_ON, 3, 2.0, dt=0.05, **kw)
    for name in ("accel", "wheel_encoders", "pose_fix"):
        np.testing.assert_array_equal(times(a, name), times(b, name))
        # Same random stream; only the summation order of the bias walk differs (round-off).
        np.testing.assert_allclose(values(a, name), values(b, name), rtol=0, atol=1e-12)


@pytest.mark.parametrize("dt", [0.1, 0.003, 0.25])
def test_sample_counts_and_timestamps(dt: float) -> None:
    ms = run(ALL_ON, 1, 10.0, dt=dt)
    t_last = round(10.0 / dt) * dt
    for name, rate in (("gyro", 100.0), ("accel", 100.0), ("wheel_encoders", 50.0),
                       ("steering_encoders", 50.0), ("motor_torque", 50.0), ("pose_fix", 1.0)):
        t = times(ms, name)
        n_expected = math.floor(t_last * rate + 1e-6) + 1  # samples at 0, 1/rate, …, ≤ t_last
        assert t.size == n_expected, name
        np.testing.assert_allclose(t, np.arange(n_expected) / rate, rtol=0, atol=1e-12)
    all_t = np.array([m.t_s for m in ms])
    assert np.all(np.diff(all_t) >= 0.0)  # sorted by time


def test_sample_clock_first_call_and_backwards_time() -> None:
    c = SampleClock(10.0)
    np.testing.assert_allclose(c.due(0.25), [0.3][:0])  # first call at 0.25: 0.3 not yet due
    np.testing.assert_allclose(c.due(0.31), [0.3])
    assert c.due(0.2).size == 0
    assert c.due(float("nan")).size == 0
    np.testing.assert_allclose(c.due(0.5), [0.4, 0.5])


@pytest.mark.parametrize("name, cfg, std", [
    ("gyro", SensorSuiteConfig(imu=dataclasses.replace(QUIET_IMU, gyro_noise_std_radps=0.01)),
     0.01),
    ("accel", SensorSuiteConfig(imu=dataclasses.replace(QUIET_IMU, accel_noise_std_mps2=0.05)),
     0.05),
    ("wheel_encoders", SensorSuiteConfig(wheel_encoders=WheelEncoderConfig(noise_std_radps=0.02)),
     0.02),
    ("steering_encoders",
     SensorSuiteConfig(steering_encoders=SteeringEncoderConfig(noise_std_rad=0.003)), 0.003),
    ("motor_torque", SensorSuiteConfig(motor_torque=MotorTorqueConfig(noise_std_Nm=0.1)), 0.1),
])
def test_noise_statistics(name: str, cfg: SensorSuiteConfig, std: float) -> None:
    true = {"gyro": [0.0, 0.0, 0.05], "accel": [0.0, 0.0, G], "wheel_encoders": [0.9] * 4,
            "steering_encoders": [0.1, -0.1, 0.2, 0.0], "motor_torque": [0.3, 0.2, 0.3, 0.4]}
    ms = run(cfg, 11, 100.0, dt=100.0, yaw_rate_radps=0.05, omega_radps=np.full(4, 0.9),
             steer_rad=np.array([0.1, -0.1, 0.2, 0.0]), torque_Nm=np.array([0.3, 0.2, 0.3, 0.4]))
    v = values(ms, name)
    n = v.shape[0]
    assert n >= 5000
    err = v - np.array(true[name])
    # Mean within 5 standard errors; sample std within 5 of its standard errors σ/√(2n).
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=5 * std / math.sqrt(n))
    np.testing.assert_allclose(err.std(axis=0, ddof=1), std, atol=5 * std / math.sqrt(2 * n))
    m0 = next(m for m in ms if m.sensor == name)
    np.testing.assert_array_equal(m0.std, np.full(m0.value.shape, std))


def test_dropout_fraction() -> None:
    cfg = SensorSuiteConfig(imu=dataclasses.replace(QUIET_IMU, dropout_prob=0.3))
    ms = run(cfg, 5, 200.0, dt=200.0)
    n_due = 200 * 100 + 1
    kept = times(ms, "gyro").size / n_due
    assert abs((1 - kept) - 0.3) < 5 * math.sqrt(0.3 * 0.7 / n_due)
    # Gyro and accelerometer drop independently.
    assert not np.array_equal(times(ms, "gyro"), times(ms, "accel"))
    # p = 0 keeps all, p = 1 drops all.
    cfg1 = SensorSuiteConfig(imu=dataclasses.replace(QUIET_IMU, dropout_prob=1.0))
    assert times(run(cfg1, 5, 1.0), "gyro").size == 0
    assert times(run(SensorSuiteConfig(imu=QUIET_IMU), 5, 1.0), "gyro").size == 101


@pytest.mark.parametrize("downhill, expect_axis, expect_sign", [
    (-math.pi / 2, 1, +1.0),  # falls to the right: left side up, roll = +10°
    (math.pi / 2, 1, -1.0),   # falls to the left: roll = −10°
    (math.pi, 0, +1.0),       # falls behind: nose up, pitch = +10°
])
def test_accelerometer_on_tilted_rover_at_rest(downhill: float, expect_axis: int,
                                               expect_sign: float) -> None:
    # By hand, roll φ = +10° (left side up, heading +x, slope falling to −y): the body y axis
    # (left) points up by sin φ, so gravity (0, 0, −g) has body component g_y = −g sin φ and
    # g_z = −g cos φ. At rest a = 0, so f = a − g = (0, +g sin φ, g cos φ): the support force
    # leans toward the uphill (left, +y) side. Nose up by θ: body x points up by sin θ, so
    # f_x = +g sin θ. Mirror cases flip the sign.
    slope = math.radians(10.0)
    r = body_axes(0.0, *PlaneTerrain(slope_rad=slope, downhill_rad=downhill).gradient(0.0, 0.0))
    roll, pitch = roll_pitch(r)
    g_body = gravity_in_body(r, G)
    ms = run(SensorSuiteConfig(imu=QUIET_IMU), 0, 0.0, roll_rad=roll, pitch_rad=pitch,
             gravity_body_mps2=g_body)
    f = values(ms, "accel")[0]
    expected = np.zeros(3)
    expected[expect_axis] = expect_sign * G * math.sin(slope)
    expected[2] = G * math.cos(slope)
    np.testing.assert_allclose(f, expected, rtol=0, atol=1e-12)
    angle = roll if expect_axis == 1 else pitch
    np.testing.assert_allclose(angle, expect_sign * slope, rtol=0, atol=1e-12)


def test_accelerometer_sees_the_smooth_acceleration_along_the_step() -> None:
    # The twist goes from (0, 0) to (0.03, −0.02) m/s over 0.1 s without turning: along the
    # step v(τ) = Δv (3τ² − 2τ³), so a(τ) = Δv 6τ(1 − τ)/dt at τ = k/10, and f = a − g.
    suite = SensorSuite(SensorSuiteConfig(imu=QUIET_IMU), np.random.default_rng(0))
    suite.sample(truth(0.0))
    ms = suite.sample(truth(0.1, vx_mps=0.03, vy_mps=-0.02))
    f = values(ms, "accel")
    tau = np.arange(1, 11) / 10.0
    rate = 6.0 * tau * (1.0 - tau) / 0.1
    np.testing.assert_allclose(f[:, 0], 0.03 * rate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f[:, 1], -0.02 * rate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f[:, 2], G, rtol=0, atol=1e-12)
    # No Δv/dt spike: the reading is 0 at the step's end, and Simpson's rule over the step
    # (with the 0 at its start) integrates the samples to the velocity change exactly.
    assert f[-1, 0] == 0.0
    simpson = 0.01 / 3 * (0.0 + 4 * f[0:9:2, 0].sum() + 2 * f[1:8:2, 0].sum() + f[9, 0])
    assert simpson == pytest.approx(0.03, abs=1e-14)


def test_accelerometer_sees_the_turn_of_the_velocity() -> None:
    # Constant twist (0.04 m/s ahead, turning at 0.5 rad/s): a = ω × v = (0, 0.02) m/s².
    kw = dict(vx_mps=0.04, yaw_rate_radps=0.5)
    ms = run(SensorSuiteConfig(imu=QUIET_IMU), 0, 0.3, **kw)
    np.testing.assert_allclose(values(ms, "accel"), np.tile([0.0, 0.02, G], (31, 1)), rtol=0,
                               atol=1e-12)


def test_gyro_constant_bias_and_rates_from_attitude_change() -> None:
    imu = dataclasses.replace(QUIET_IMU, gyro_bias_radps=(0.01, -0.02, 0.03))
    suite = SensorSuite(SensorSuiteConfig(imu=imu), np.random.default_rng(0))
    m0 = [m for m in suite.sample(truth(0.0)) if m.sensor == "gyro"]
    np.testing.assert_allclose(m0[0].value, [0.01, -0.02, 0.03], rtol=0, atol=1e-15)
    # Roll +0.01 rad over 0.1 s while the yaw rate rises from 0 to 0.5 rad/s: ω_x = +0.1 rad/s
    # over the step, ω_z(τ) = 0.5 (3τ² − 2τ³) at each sample's τ = k/10, plus the bias.
    m1 = [m for m in suite.sample(truth(0.1, roll_rad=0.01, yaw_rate_radps=0.5))
          if m.sensor == "gyro"]
    assert len(m1) == 10
    for k, m in enumerate(m1, start=1):
        tau = k / 10.0
        np.testing.assert_allclose(m.value, [0.11, -0.02, 0.03 + 0.5 * tau**2 * (3 - 2 * tau)],
                                   rtol=0, atol=1e-12)
    # Then pitch +0.02 rad (nose up) over 0.1 s at zero roll: a nose-up pitch is a negative
    # rotation about body y, ω_y = −0.2 rad/s.
    suite.sample(truth(0.2))
    m2 = [m for m in suite.sample(truth(0.3, pitch_rad=0.02)) if m.sensor == "gyro"]
    np.testing.assert_allclose(m2[-1].value, [0.01, -0.22, 0.03], rtol=0, atol=1e-12)


def test_gyro_turning_on_a_plane_has_no_roll_pitch_rate() -> None:
    # Turning about the normal of a 15° plane changes roll and pitch (they trade with the
    # heading), but the body rotates about its z axis only: ω_x = ω_y = 0.
    plane = PlaneTerrain(slope_rad=math.radians(15.0), downhill_rad=-math.pi / 2)
    grad = plane.gradient(0.0, 0.0)
    suite = SensorSuite(SensorSuiteConfig(imu=QUIET_IMU), np.random.default_rng(0))
    rolls = []
    for k in range(6):
        yaw = 0.3 * k
        roll, pitch = roll_pitch(body_axes(yaw, *grad))
        rolls.append(roll)
        ms = suite.sample(truth(0.1 * k, yaw_rad=yaw, roll_rad=roll, pitch_rad=pitch,
                                yaw_rate_radps=0.7))
        for m in (m for m in ms if m.sensor == "gyro"):
            np.testing.assert_allclose(m.value, [0.0, 0.0, 0.7], rtol=0, atol=1e-12)
    assert np.ptp(rolls) > 0.05  # roll did change by several degrees


def test_attitude_matrix_inverts_roll_pitch() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        yaw = rng.uniform(-math.pi, math.pi)
        r = body_axes(yaw, *rng.uniform(-0.8, 0.8, 2))
        np.testing.assert_allclose(attitude_matrix(yaw, *roll_pitch(r)), r, rtol=0, atol=1e-12)


def test_rotation_vector_matches_scipy() -> None:
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(100, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    vecs = axes * np.concatenate([10.0 ** rng.uniform(-9, -3, 30), rng.uniform(1e-3, 3.1, 70)])[
        :, None]  # angles below π, including tiny ones (series branch)
    for v in vecs:
        r = Rotation.from_rotvec(v).as_matrix()
        np.testing.assert_allclose(_rotation_vector(r), v, rtol=1e-9, atol=1e-12)


def test_gyro_turn_on_bias_and_random_walk_statistics() -> None:
    sigma_on, sigma_w, t_end = 0.002, 0.001, 4.0
    imu = dataclasses.replace(QUIET_IMU, gyro_bias_turn_on_std_radps=sigma_on)
    imu_w = dataclasses.replace(QUIET_IMU, gyro_bias_walk_radps_per_sqrt_s=sigma_w)
    first, walked = [], []
    for seed in range(300):
        gyro = GyroSensor(imu, np.random.default_rng(seed))
        first.append(gyro.sample(truth(0.0))[0].value)
        gyro = GyroSensor(imu_w, np.random.default_rng(seed))
        gyro.sample(truth(0.0))
        walked.append(gyro.sample(truth(t_end))[-1].value)
    first_a, walked_a = np.ravel(first), np.ravel(walked)
    n = first_a.size
    np.testing.assert_allclose(first_a.std(), sigma_on, rtol=5 / math.sqrt(2 * n))
    # After t_end the walk (one step per sample, 401 steps of 0.01 s) has std σ_w √(401·0.01).
    np.testing.assert_allclose(walked_a.std(), sigma_w * math.sqrt(4.01),
                               rtol=5 / math.sqrt(2 * n))
    np.testing.assert_allclose(walked_a.mean(), 0.0, atol=5 * sigma_w * 2.0 / math.sqrt(n))


def test_wheel_encoder_quantisation_keeps_counts() -> None:
    cfg = SensorSuiteConfig(wheel_encoders=WheelEncoderConfig(noise_std_radps=0.0,
                                                              counts_per_rev=100))
    omega = np.array([1.0, 0.5, -0.7, 2.0])
    ms = run(cfg, 2, 20.0, omega_radps=omega)
    v = values(ms, "wheel_encoders")
    step = 2 * math.pi / (100 * 0.02)  # one count per 20 ms period
    np.testing.assert_allclose(v / step, np.round(v / step), rtol=0, atol=1e-9)
    # Counts are never lost: the integrated rate matches the true angle within one count.
    total = v.sum(axis=0) * 0.02
    assert np.all(np.abs(total - omega * v.shape[0] * 0.02) <= 2 * math.pi / 100 + 1e-12)
    assert np.unique(v[:, 0]).size == 2  # 1 rad/s = 0.318 counts per period → 0 or 1 count


def test_the_first_quantised_encoder_sample_reads_the_rate_the_wheel_turns_at() -> None:
    # Before the first sample the wheel is taken to have turned at its rate for one period:
    # every sample, the first included, is within one count per period of the true rate.
    cfg = SensorSuiteConfig(wheel_encoders=WheelEncoderConfig(noise_std_radps=0.0,
                                                              counts_per_rev=10000))
    omega = np.array([1.0, 0.5, -0.7, 2.0])
    v = values(run(cfg, 4, 1.0, omega_radps=omega), "wheel_encoders")
    step = 2 * math.pi / (10000 * 0.02)
    assert np.all(np.abs(v - omega) <= step + 1e-9)


def test_motor_torque_gain_error_and_nan() -> None:
    cfg = SensorSuiteConfig(motor_torque=MotorTorqueConfig(noise_std_Nm=0.0,
                                                          gain_error=(0.1, -0.1, 0.0, 0.05)))
    ms = run(cfg, 0, 0.0, torque_Nm=np.array([1.0, 2.0, 3.0, np.nan]))
    v = values(ms, "motor_torque")[0]
    np.testing.assert_allclose(v[:3], [1.1, 1.8, 3.0], rtol=0, atol=1e-12)
    assert math.isnan(v[3])
    cfg2 = SensorSuiteConfig(motor_torque=MotorTorqueConfig(gain_error_std=0.05))
    suite = SensorSuite(cfg2, np.random.default_rng(4))
    gain = suite.get("motor_torque").gain  # type: ignore[attr-defined]
    assert np.all(gain != 1.0) and np.all(np.abs(gain - 1.0) < 0.3)


def test_pose_fix_default_off_and_wrapped_yaw() -> None:
    assert "pose_fix" not in SensorSuite(SensorSuiteConfig(), np.random.default_rng(0)).names
    cfg = SensorSuiteConfig(pose_fix=PoseFixConfig(enabled=True, position_noise_std_m=0.0,
                                                   yaw_noise_std_rad=0.0,
                                                   position_bias_m=(0.01, 0.0)))
    ms = run(cfg, 0, 0.0, x_m=1.0, y_m=2.0, yaw_rad=3 * math.pi / 2)
    np.testing.assert_allclose(values(ms, "pose_fix")[0], [1.01, 2.0, -math.pi / 2],
                               rtol=0, atol=1e-12)


def test_visual_odometry_measures_the_body_velocity_with_its_scale_error() -> None:
    assert "visual_odometry" not in SensorSuite(SensorSuiteConfig(),
                                                np.random.default_rng(0)).names
    quiet = VisualOdometryConfig(enabled=True, noise_std_mps=0.0, scale_error=0.02,
                                 scale_error_std=0.0, bias_mps=(0.0, 0.001))
    cfg = SensorSuiteConfig(imu=QUIET_IMU, visual_odometry=quiet)
    ms = run(cfg, 0, 1.0, vx_mps=0.04, vy_mps=-0.01, yaw_rate_radps=0.1, x_m=0.3, yaw_rad=1.0)
    v = values(ms, "visual_odometry")
    assert v.shape == (11, 2)  # 10 Hz over 1 s, both ends
    # Body frame, whatever the heading and position; (1 + e) v + bias.
    np.testing.assert_allclose(v, np.tile([0.0408, -0.0092], (11, 1)), rtol=0, atol=1e-12)
    # Along a step the sample sees the velocity of its own time, not the step's end.
    suite = SensorSuite(SensorSuiteConfig(imu=QUIET_IMU, visual_odometry=dataclasses.replace(
        quiet, rate_hz=20.0, scale_error=0.0, bias_mps=(0.0, 0.0))), np.random.default_rng(0))
    suite.sample(truth(0.0))
    mid = [m for m in suite.sample(truth(0.1, vx_mps=0.04)) if m.sensor == "visual_odometry"]
    assert [m.t_s for m in mid] == pytest.approx([0.05, 0.1])
    assert 0.0 < mid[0].value[0] < 0.04 and mid[1].value[0] == pytest.approx(0.04)
    # The random scale error is drawn once per run with its std.
    noisy = VisualOdometryConfig(enabled=True, noise_std_mps=0.0)
    scales = [SensorSuite(SensorSuiteConfig(visual_odometry=noisy), np.random.default_rng(k))
              .get("visual_odometry").scale for k in range(400)]  # type: ignore[attr-defined]
    assert np.std(scales) == pytest.approx(0.01, rel=0.15)
    assert np.mean(scales) == pytest.approx(1.0, abs=0.003)


def test_visual_odometry_does_not_change_the_other_sensors_streams() -> None:
    kw = dict(omega_radps=np.full(4, 0.9), torque_Nm=np.full(4, 0.3), vx_mps=0.03)
    base = SensorSuiteConfig(pose_fix=PoseFixConfig(enabled=True))
    a = run(base, 3, 1.0, **kw)
    b = [m for m in run(ALL_ON, 3, 1.0, **kw) if m.sensor != "visual_odometry"]
    assert a == b


class _Camera:
    name = "imprint"

    def __init__(self) -> None:
        self.calls = 0

    def sample(self, truth: TruthSample) -> list[Measurement]:
        self.calls += 1
        return [Measurement("imprint", truth.t_s - 0.005, np.array([0.2, 0.1]), np.ones(2))]


def test_plugged_in_sensor() -> None:
    suite = SensorSuite(SensorSuiteConfig(imu=QUIET_IMU), np.random.default_rng(0))
    cam = _Camera()
    suite.add(cam)
    suite.sample(truth(0.0))
    ms = suite.sample(truth(0.1))
    assert cam.calls == 2
    t = [m.t_s for m in ms]
    assert t == sorted(t)
    assert [m.sensor for m in ms if m.t_s == pytest.approx(0.095)] == ["imprint"]
    with pytest.raises(ConfigError, match="already in the suite"):
        suite.add(_Camera())
    with pytest.raises(ConfigError, match="is not a Sensor"):
        suite.add(object())  # type: ignore[arg-type]


def test_measurement_is_read_only_and_compares_by_value() -> None:
    m = Measurement("gyro", 0.0, [1.0, 2.0, 3.0], 0.1)
    assert m.std.shape == (3,)
    assert m == Measurement("gyro", 0.0, np.array([1.0, 2.0, 3.0]), [0.1, 0.1, 0.1])
    assert m != Measurement("gyro", 0.0, [1.0, 2.0, 3.5], 0.1)
    assert m != Measurement("accel", 0.0, [1.0, 2.0, 3.0], 0.1)
    with pytest.raises(ValueError, match="read-only"):
        m.value[0] = 5.0


def test_a_measurement_std_of_another_shape_is_a_shape_error_naming_it() -> None:
    # A value of the wrong length is data for the estimator to reject; a std that does not fit
    # the value is a caller error, named as one.
    assert Measurement("gyro", 0.0, [1.0, 2.0], 0.1).value.shape == (2,)
    assert Measurement("gyro", 0.0, [1.0, 2.0, 3.0], [0.1]).std.shape == (3,)
    for std in ([0.1, 0.1], [[0.1, 0.1, 0.1]] * 2):
        with pytest.raises(ShapeError, match=r"Measurement\.std of shape \(\d+(, \d+)*,?\) does "
                                             r"not match value of shape \(3,\)"):
            Measurement("gyro", 0.0, [1.0, 2.0, 3.0], std)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match=r"ImuConfig.dropout_prob = 1.5 is out of range"):
        ImuConfig(dropout_prob=1.5)
    with pytest.raises(ConfigError, match=r"ImuConfig.rate_hz = 0 is out of range"):
        ImuConfig(rate_hz=0.0)
    with pytest.raises(ConfigError, match=r"gyro_bias_radps = \(1.0, 2.0\) has 2 entries"):
        ImuConfig(gyro_bias_radps=(1.0, 2.0))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"WheelEncoderConfig.enabled = 1 must be true or false"):
        WheelEncoderConfig(enabled=1)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"counts_per_rev = -3 is out of range"):
        WheelEncoderConfig(counts_per_rev=-3)
    with pytest.raises(ConfigError, match=r"gain_error\[1\] = -1 is out of range"):
        MotorTorqueConfig(gain_error=(0.0, -1.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match=r"noise_std_rad = -0.1 is out of range"):
        SteeringEncoderConfig(noise_std_rad=-0.1)
    with pytest.raises(ConfigError, match=r"VisualOdometryConfig.scale_error = -1 is out of range"):
        VisualOdometryConfig(scale_error=-1.0)
    with pytest.raises(ConfigError, match=r"VisualOdometryConfig.bias_mps = \(0.1,\) has 1"):
        VisualOdometryConfig(bias_mps=(0.1,))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"SensorSuiteConfig.imu"):
        SensorSuiteConfig(imu=PoseFixConfig())  # type: ignore[arg-type]
    # A single number is repeated over the channels.
    assert WheelEncoderConfig(bias_radps=0.1).bias_radps == (0.1,) * 4  # type: ignore[arg-type]
