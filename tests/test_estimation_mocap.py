"""The motion-capture estimator on hand-built camera fixes (no simulator)."""

import dataclasses
import math

import numpy as np
import pytest

from estimation.base import Estimator
from estimation.mocap import MocapConfig, MocapEstimator
from slipctl.errors import ConfigError
from slipctl.messages import ACCEL, GYRO, POSE_FIX, Measurement
from slipctl.params import RoverParams
from slipctl.types import VehicleState, WheelCommand

ROVER = RoverParams.ishigami_testbed()
R_S = ROVER.wheel.shearing_radius_m


def fixes_of_straight_motion(yaw, vx, vy, rate_hz=10.0, n=8):
    """Fixes of a rover moving without turning at body velocity (vx, vy) with heading yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    vwx, vwy = c * vx - s * vy, s * vx + c * vy
    return [Measurement(POSE_FIX, k / rate_hz, [0.1 + vwx * k / rate_hz, -0.2 + vwy * k / rate_hz,
                                                yaw], 0.0) for k in range(1, n + 1)]


def test_is_an_estimator():
    assert isinstance(MocapEstimator(ROVER), Estimator)


def test_twist_and_slips_of_straight_motion_by_hand():
    yaw, vx, vy = math.radians(30.0), 0.04, -0.01
    est = MocapEstimator(ROVER, MocapConfig(rate_hz=10.0, diff_period_s=0.5))
    omega = 0.9
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    state, slip = est.step(fixes_of_straight_motion(yaw, vx, vy), cmd, 0.8)
    assert state.x_m == pytest.approx(0.1 + (math.cos(yaw) * vx - math.sin(yaw) * vy) * 0.8)
    assert state.yaw_rad == pytest.approx(yaw)
    assert (state.vx_mps, state.vy_mps, state.yaw_rate_radps) == pytest.approx((vx, vy, 0.0),
                                                                               abs=1e-12)
    # Unsteered wheels without turning all move at (vx, vy): s = 1 − vx/(r_s ω) [I eq 15],
    # β = atan(vy/vx) [I eq 4], and β0 is the same angle [I eq 1].
    assert slip.valid
    np.testing.assert_allclose(slip.slip_ratio, 1.0 - vx / (R_S * omega), atol=1e-12)
    np.testing.assert_allclose(slip.slip_angle_rad, math.atan(vy / vx), atol=1e-12)
    assert slip.vehicle_slip_angle_rad == pytest.approx(math.atan(vy / vx), abs=1e-12)


def test_turning_rover_chord_velocity_at_the_mean_heading():
    # A circle of radius 0.5 m at 0.05 m/s: the chord over T has the mean heading as direction
    # and length 2R sin(ωT/2), so the differenced speed is v sin(x)/x with x = ωT/2.
    v, w, r = 0.05, 0.1, 0.5
    est = MocapEstimator(ROVER, MocapConfig(rate_hz=10.0, diff_period_s=0.5))
    msgs = [Measurement(POSE_FIX, t, [r * math.sin(w * t), r * (1 - math.cos(w * t)), w * t], 0.0)
            for t in np.arange(1, 13) / 10.0]
    state, _ = est.step(msgs, WheelCommand(np.zeros(4), np.full(4, 1.0)), 1.2)
    x = w * 0.5 / 2
    assert state.vx_mps == pytest.approx(v * math.sin(x) / x, rel=1e-12)
    assert state.vy_mps == pytest.approx(0.0, abs=1e-12)
    assert state.yaw_rate_radps == pytest.approx(w, rel=1e-12)


@pytest.mark.parametrize("camera_hz", [20.0, 30.0, 100.0])
def test_the_velocity_is_differenced_over_the_period_whatever_the_cameras_rate(camera_hz):
    # The default configuration (a 10 Hz camera) fed a faster camera: the fix paired with the
    # newest is still the one diff_period_s before it. Along x = a t², a difference quotient
    # over (t0, t1) is a (t0 + t1): it shows which interval was used.
    c, a, t1 = MocapConfig(), 0.01, 2.0
    period = c.diff_period_s
    est = MocapEstimator(ROVER, c)
    n = round(t1 * camera_hz)
    fixes = [Measurement(POSE_FIX, k / camera_hz, [a * (k / camera_hz) ** 2, 0.0, 0.0], 0.0)
             for k in range(1, n + 1)]
    state, slip = est.step(fixes, WheelCommand(np.zeros(4), np.full(4, 0.9)), t1)
    assert slip.valid
    assert state.vx_mps == pytest.approx(a * (2.0 * t1 - period), rel=1e-9)
    assert state.cov[3, 3] == pytest.approx(2.0 * c.position_noise_std_m ** 2 / period ** 2,
                                            rel=1e-9)
    # Only what can be paired is kept: no fix older than 1.5 periods before the newest.
    assert t1 - min(f[0] for f in est._fixes) <= 1.5 * period + 1e-9


def test_a_turn_through_the_heading_wrap_is_differenced_across_it():
    # The circle of the test above, started 0.1 rad short of +π: the fixes' headings jump from
    # near +π to near −π within the period, and the heading change over it is still w T, not
    # w T − 2π.
    v, w, r, psi0 = 0.05, 0.1, 0.5, math.pi - 0.1
    est = MocapEstimator(ROVER, MocapConfig(rate_hz=10.0, diff_period_s=0.5))

    def fix(t):
        psi = psi0 + w * t
        return Measurement(POSE_FIX, t, [r * (math.sin(psi) - math.sin(psi0)),
                                         r * (math.cos(psi0) - math.cos(psi)),
                                         math.remainder(psi, 2.0 * math.pi)], 0.0)

    msgs = [fix(t) for t in np.arange(1, 13) / 10.0]
    assert msgs[-6].value[2] > 3.0 and msgs[-1].value[2] < -3.0
    state, _ = est.step(msgs, WheelCommand(np.zeros(4), np.full(4, 1.0)), 1.2)
    x = w * 0.5 / 2
    assert state.yaw_rate_radps == pytest.approx(w, rel=1e-9)
    assert state.vx_mps == pytest.approx(v * math.sin(x) / x, rel=1e-9)
    assert state.vy_mps == pytest.approx(0.0, abs=1e-12)


def test_a_fix_is_paired_only_if_at_least_half_a_period_before_the_newest():
    # diff_period_s = 0.5: a fix 0.2 s older than the newest is too close to difference, one
    # 0.25 s older (half the period) is paired.
    cmd = WheelCommand(np.zeros(4), np.full(4, 0.9))
    est = MocapEstimator(ROVER)
    close = [Measurement(POSE_FIX, t, [0.04 * t, 0.0, 0.0], 0.0) for t in (0.1, 0.3)]
    state, slip = est.step(close, cmd, 0.3)
    assert not slip.valid and state.vx_mps == 0.0
    est = MocapEstimator(ROVER)
    half = [Measurement(POSE_FIX, t, [0.04 * t, 0.0, 0.0], 0.0) for t in (0.0, 0.25)]
    state, slip = est.step(half, cmd, 0.25)
    assert slip.valid and state.vx_mps == pytest.approx(0.04, rel=1e-12)


def test_a_slow_camera_is_differenced_over_the_time_between_its_fixes():
    # Fixes 0.6 s apart with diff_period_s = 0.5: the one 0.6 s before the newest is still kept
    # (fixes are kept for 1.5 periods) and paired, and the velocity and its variance are over
    # the 0.6 s between the fixes, not over the nominal period.
    c, a = MocapConfig(), 0.01
    est = MocapEstimator(ROVER, c)
    fixes = [Measurement(POSE_FIX, t, [a * t * t, 0.0, 0.0], 0.0) for t in (0.0, 0.6, 1.2)]
    state, slip = est.step(fixes, WheelCommand(np.zeros(4), np.full(4, 0.9)), 1.2)
    assert slip.valid
    assert state.vx_mps == pytest.approx(a * (0.6 + 1.2), rel=1e-12)
    assert state.cov[3, 3] == pytest.approx(2.0 * c.position_noise_std_m ** 2 / 0.36, rel=1e-9)


def test_a_repeated_fix_time_is_rejected_and_the_first_fix_kept():
    est = MocapEstimator(ROVER)
    msgs = [Measurement(POSE_FIX, 0.5, [0.1, 0.2, 0.3], 0.0),
            Measurement(POSE_FIX, 0.5, [0.7, 0.8, 0.9], 0.0)]
    state, _ = est.step(msgs, WheelCommand.stop(), 0.5)
    assert est.rejected == 1
    assert (state.x_m, state.y_m, state.yaw_rad) == (0.1, 0.2, 0.3)
    assert len(est._fixes) == 1


def test_a_non_finite_wheel_command_gives_an_invalid_slip_with_its_reason():
    est = MocapEstimator(ROVER)
    cmd = WheelCommand(np.zeros(4), np.array([0.9, 0.9, math.nan, 0.9]))
    state, slip = est.step(fixes_of_straight_motion(0.0, 0.04, 0.0), cmd, 0.8)
    assert state.vx_mps == pytest.approx(0.04)
    assert not slip.valid and slip.reason == "non-finite slip from the commands"
    assert slip.is_finite()


def test_noise_goes_into_the_reported_covariance():
    cfg = MocapConfig(position_noise_std_m=0.005, yaw_noise_std_rad=math.radians(1.0),
                      diff_period_s=0.5)
    est = MocapEstimator(ROVER, cfg)
    state, _ = est.step(fixes_of_straight_motion(0.0, 0.04, 0.0), WheelCommand.stop(), 0.8)
    np.testing.assert_allclose(np.diag(state.cov),
                               [0.005**2, 0.005**2, math.radians(1.0)**2, 2 * 0.005**2 / 0.25,
                                2 * 0.005**2 / 0.25, 2 * math.radians(1.0)**2 / 0.25])


def test_before_two_fixes_the_slip_is_invalid_and_the_start_is_reported():
    est = MocapEstimator(ROVER)
    start = VehicleState(0.3, 0.4, 0.5)
    est.reset(start)
    state, slip = est.step([], WheelCommand.stop(), 0.0)
    assert state is start and not slip.valid and slip.reason
    state, slip = est.step(fixes_of_straight_motion(0.0, 0.04, 0.0, n=1), WheelCommand.stop(), 0.1)
    assert not slip.valid and state.vx_mps == 0.0


def test_before_a_pair_the_covariance_is_the_cameras_pose_noise_only():
    # One fix: the pose is the fix with the camera's noise on x, y and yaw; no twist yet, and
    # no variance on it.
    cfg = MocapConfig(position_noise_std_m=0.005, yaw_noise_std_rad=math.radians(1.0))
    est = MocapEstimator(ROVER, cfg)
    state, slip = est.step([Measurement(POSE_FIX, 0.1, [0.3, 0.4, 0.5], 0.0)],
                           WheelCommand.stop(), 0.1)
    assert not slip.valid and (state.x_m, state.y_m, state.yaw_rad) == (0.3, 0.4, 0.5)
    np.testing.assert_array_equal(
        state.cov, np.diag([0.005 ** 2, 0.005 ** 2, math.radians(1.0) ** 2, 0.0, 0.0, 0.0]))


def test_bad_fixes_are_rejected_and_counted_never_raised():
    est = MocapEstimator(ROVER)
    good = fixes_of_straight_motion(0.0, 0.04, 0.0)
    bad = [Measurement(POSE_FIX, 0.85, [math.nan, 0.0, 0.0], 0.0),
           Measurement(POSE_FIX, 0.86, [0.0, math.inf, 0.0], 0.0),
           Measurement(POSE_FIX, 0.87, [0.0, 0.0], 0.0),          # wrong size
           Measurement(POSE_FIX, 0.3, [9.0, 9.0, 0.0], 0.0)]       # older than the newest
    other = [Measurement(GYRO, 0.5, [0.0, 0.0, 0.1], 0.001)]      # not the camera: ignored
    state, slip = est.step(good + bad + other, WheelCommand(np.zeros(4), np.full(4, 0.9)), 0.9)
    assert est.rejected == 4
    assert state.is_finite() and slip.valid
    assert state.vx_mps == pytest.approx(0.04)


def test_config_rejects_a_differencing_period_shorter_than_a_frame():
    with pytest.raises(ConfigError, match=r"MocapConfig.diff_period_s = 0.05 is shorter"):
        MocapConfig(rate_hz=10.0, diff_period_s=0.05)
    with pytest.raises(ConfigError, match=r"MocapConfig.rate_hz = 0 is out of range"):
        MocapConfig(rate_hz=0.0)


# Whole values inside each field's range, so every way of giving them is exact.
_MOCAP_NUMBERS = {"rate_hz": 20, "position_noise_std_m": 1, "yaw_noise_std_rad": 1,
                  "diff_period_s": 2}


@pytest.mark.parametrize("kind", [int, np.int64, np.float32, np.float64, str],
                         ids=lambda k: k.__name__)
def test_config_stores_its_numbers_as_the_floats_they_were_checked_as(kind):
    # Each number field keeps the float its check returned, whatever type it was given in
    # (an int from a TOML file, a NumPy scalar from a sweep grid, a string).
    cfg = MocapConfig(**{name: kind(v) for name, v in _MOCAP_NUMBERS.items()})
    for name in _MOCAP_NUMBERS:
        assert type(getattr(cfg, name)) is float, (name, getattr(cfg, name))
    assert cfg == MocapConfig(**{name: float(v) for name, v in _MOCAP_NUMBERS.items()})

def imu_samples(t0, t1, rate_hz, gyro, accel):
    n = int(round((t1 - t0) * rate_hz))
    out = []
    for k in range(n + 1):
        t = t0 + k / rate_hz
        out += [Measurement(ACCEL, t, accel, 0.0), Measurement(GYRO, t, gyro, 0.0)]
    return out


def test_gyro_heading_integrates_the_yaw_rate_from_the_first_fix():
    # heading = "gyro" ([I Sec. IV-A]): the first fix gives the start heading, then the gyro's
    # z rate is integrated; the camera's later headings (here deliberately wrong) are not used.
    est = MocapEstimator(ROVER, MocapConfig(heading="gyro"))
    level = [0.0, 0.0, ROVER.gravity_mps2]
    msgs = [Measurement(POSE_FIX, 0.0, [0.0, 0.0, 0.3], 0.0)]
    msgs += imu_samples(0.0, 2.0, 100.0, [0.0, 0.0, 0.01], level)
    msgs += [Measurement(POSE_FIX, 2.0, [0.0, 0.0, -1.0], 0.0)]
    state, _ = est.step(msgs, WheelCommand.stop(), 2.0)
    assert state.yaw_rad == pytest.approx(0.3 + 0.01 * 2.0, abs=1e-9)
    # The camera heading (the default) reads the fix.
    cam = MocapEstimator(ROVER)
    assert cam.step(msgs, WheelCommand.stop(), 2.0)[0].yaw_rad == pytest.approx(-1.0)


def test_gyro_heading_integrates_by_the_trapezoidal_rule():
    # Two gyro samples 1 s apart, rates 0 and 0.02 rad/s: the heading turns by their mean
    # times the interval, 0.01 rad.
    est = MocapEstimator(ROVER, MocapConfig(heading="gyro"))
    msgs = [Measurement(POSE_FIX, 0.0, [0.0, 0.0, 0.3], 0.0),
            Measurement(GYRO, 0.0, [0.0, 0.0, 0.0], 0.0),
            Measurement(GYRO, 1.0, [0.0, 0.0, 0.02], 0.0),
            Measurement(POSE_FIX, 1.0, [0.0, 0.0, 0.0], 0.0)]
    state, _ = est.step(msgs, WheelCommand.stop(), 1.0)
    assert state.yaw_rad == pytest.approx(0.31, abs=1e-12)


def test_gyro_heading_on_a_tilted_rover_uses_the_euler_rates():
    # Rolled by φ (accelerometer g (0, sin φ, cos φ)), a body z rate ω_z turns the heading at
    # ψ̇ = ω_z cos φ (slipctl.attitude.euler_rates with ω_y = 0, θ = 0).
    phi, wz, g = 0.2, 0.01, ROVER.gravity_mps2
    est = MocapEstimator(ROVER, MocapConfig(heading="gyro", diff_period_s=1.0))
    msgs = imu_samples(0.0, 0.1, 100.0, [0.0, 0.0, wz], [0.0, g * math.sin(phi), g * math.cos(phi)])
    msgs += [Measurement(POSE_FIX, 0.1, [0.0, 0.0, 0.0], 0.0)]
    msgs += imu_samples(0.11, 1.1, 100.0, [0.0, 0.0, wz], [0.0, g * math.sin(phi), g * math.cos(phi)])
    msgs += [Measurement(POSE_FIX, 1.1, [0.0, 0.0, 0.0], 0.0)]
    state, _ = est.step(msgs, WheelCommand.stop(), 1.1)
    assert state.yaw_rad == pytest.approx(wz * math.cos(phi) * 1.0, rel=1e-9)
    assert state.yaw_rate_radps == pytest.approx(wz * math.cos(phi), rel=1e-9)


def test_gyro_heading_skips_bad_imu_samples():
    est = MocapEstimator(ROVER, MocapConfig(heading="gyro"))
    level = [0.0, 0.0, ROVER.gravity_mps2]
    msgs = [Measurement(POSE_FIX, 0.0, [0.0, 0.0, 0.0], 0.0),
            Measurement(GYRO, 0.0, [0.0, 0.0, 0.02], 0.0),
            Measurement(GYRO, 0.5, [0.0, 0.0, math.nan], 0.0),
            Measurement(ACCEL, 0.5, [math.inf, 0.0, 0.0], 0.0),
            Measurement(GYRO, 1.0, [0.0, 0.0, 0.02], 0.0),
            Measurement(ACCEL, 1.0, level, 0.0),
            Measurement(POSE_FIX, 1.0, [0.0, 0.0, 0.0], 0.0)]
    state, _ = est.step(msgs, WheelCommand.stop(), 1.0)
    assert state.is_finite() and state.yaw_rad == pytest.approx(0.02)


def test_config_rejects_an_unknown_heading_source():
    with pytest.raises(ConfigError, match=r"MocapConfig.heading = 'compass' is not one of: "
                                          r"'gyro', 'camera'"):
        MocapConfig(heading="compass")


def test_the_default_camera_is_the_papers_sensing_of_the_demo():
    # The demo's table2.toml spells out the paper's sensing (1 mm per fix, a gyro's 0.02° on the
    # heading, docs/design.md §8.13); a run that asks for `mocap` without options gets the same,
    # but for the calibration error of the paper's installation, which only table2.toml adds.
    from experiments.cli import packaged_config
    from experiments.config import expand, load_runs
    from experiments.scenario import build_mocap_config, build_scenario

    (spec, *_) = load_runs(packaged_config("table2.toml"), ["seed=1"])
    demo = build_mocap_config(build_scenario(spec.config))
    plain = build_mocap_config(build_scenario(expand({"estimator": {"kind": "mocap"}})[0].config))
    assert plain == MocapConfig()
    assert demo == dataclasses.replace(plain, calibration_error_std_m=0.01)
    assert (plain.calibration_error_std_m, plain.calibration_length_m) == (0.0, 0.5)
    assert MocapConfig().position_noise_std_m == 0.001
    assert MocapConfig().yaw_noise_std_rad == pytest.approx(math.radians(0.02), rel=1e-12)
