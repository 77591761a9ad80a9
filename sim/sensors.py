"""Simulated sensors: IMU, wheel and steering encoders, motor torque, optional pose fix and
visual odometry.

Every sensor samples at its own rate with white noise, a bias (constant, a random turn-on part
drawn once, and a random walk) and random dropout, all from its config and from a seeded
:class:`numpy.random.Generator`.

Timing. Sample k of a sensor is due at t_k = k / rate_hz. :meth:`SensorSuite.sample` is called
once per simulator step with the truth at the end of the step; each sensor emits every sample due
since the previous call, with its own timestamp t_k ≤ truth.t_s, and each sample sees the truth
*at its own time* on the motion between the previous call's truth and this one
(:class:`sim.motion.StepMotion`: smooth twist and acceleration, linear steering and wheel
rates), not the end-of-step value. The gyro measures about the body axes: ω_z about the surface
normal along the step, ω_x and ω_y from the attitude change over the step.

Randomness. The suite spawns one child generator per built-in sensor (in a fixed order, whether
or not the sensor is enabled), so enabling one sensor or changing its rate does not change the
noise of another. Each sample draws one fixed-size block of standard normals — noise, bias walk
and a normal whose lower tail decides dropout (z < Φ⁻¹(p) happens with probability p) — so the
stream does not depend on how samples are grouped into steps or on ``dropout_prob``.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sim.motion import StepMotion
from sim.random_field import GridField, gaussian_field
from sim.truth import TruthSample
from slipctl._validate import check_int, check_range
from slipctl.errors import ConfigError
from slipctl.messages import (
    ACCEL,
    GYRO,
    MOTOR_TORQUE,
    POSE_FIX,
    STEERING_ENCODERS,
    VISUAL_ODOMETRY,
    WHEEL_ENCODERS,
    Measurement,
    trusted_measurement,
)

_DATACLASS = dict(frozen=True, slots=True, kw_only=True)

#: Times within this of a due time (or of a fault's start or end) count as reaching it [s]:
#: float round-off of k / rate and of k · dt.
TIME_TOL_S = 1e-9


def _wrap(a: Any) -> Any:
    """Angle(s) wrapped to [−π, π)."""
    return (np.asarray(a, float) + math.pi) % (2 * math.pi) - math.pi


def _normal_quantile(p: float) -> float:
    """Φ⁻¹(p) of the standard normal, with Φ⁻¹(0) = −inf and Φ⁻¹(1) = +inf."""
    if p <= 0.0:
        return -math.inf
    if p >= 1.0:
        return math.inf
    return statistics.NormalDist().inv_cdf(p)


# ---------------------------------------------------------------------------------------------
# The sensor protocol


@runtime_checkable
class Sensor(Protocol):
    """What :class:`SensorSuite` asks of a sensor (built-in or plugged in with ``add``)."""

    @property
    def name(self) -> str:
        """Unique sensor name, used as ``Measurement.sensor``."""

    def sample(self, truth: TruthSample) -> list[Measurement]:
        """Samples due since the last call, up to and including ``truth.t_s``."""


class SampleClock:
    """Due times of a periodic sensor: t_k = k / rate_hz.

    :meth:`due` returns, in order, the due times not returned before that are ≤ ``t_s``. The
    first call starts at the first due time ≥ its ``t_s`` (nothing before the simulation
    started is emitted). Non-finite or backward times give no samples.
    """

    __slots__ = ("rate_hz", "_k")

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = check_range("SampleClock", "rate_hz", rate_hz, 0.0, None, lo_open=True)
        self._k: int | None = None

    def due(self, t_s: float) -> np.ndarray:
        """Due sample times in (last call, t_s] [s] (first call: t_s itself if it is due)."""
        if not math.isfinite(t_s):
            return np.empty(0)
        r = self.rate_hz
        if self._k is None:
            self._k = math.ceil(t_s * r - TIME_TOL_S * r)
        k_last = math.floor((t_s + TIME_TOL_S) * r)
        if k_last < self._k:
            return np.empty(0)
        ks = np.arange(self._k, k_last + 1)
        self._k = k_last + 1
        return ks / r


# ---------------------------------------------------------------------------------------------
# Configs


def _common(obj: Any, o: str) -> None:
    """Validate and store the fields every sensor config has: enabled, rate_hz, dropout_prob."""
    _set(obj, "rate_hz", check_range(o, "rate_hz", obj.rate_hz, 0.0, 1e6, lo_open=True))
    _set(obj, "dropout_prob", check_range(o, "dropout_prob", obj.dropout_prob, 0.0, 1.0))
    if not isinstance(obj.enabled, bool):
        raise ConfigError(f"{o}.enabled = {obj.enabled!r} must be true or false")


def _vec(o: str, name: str, value: Any, n: int) -> tuple[float, ...]:
    """A tuple of n finite floats; a single number is repeated n times."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = (value,) * n
    try:
        items = tuple(value)
    except TypeError:
        raise ConfigError(f"{o}.{name} = {value!r} must be {n} numbers") from None
    if len(items) != n:
        raise ConfigError(f"{o}.{name} = {value!r} has {len(items)} entries: must have {n}")
    return tuple(check_range(o, f"{name}[{i}]", v) for i, v in enumerate(items))


def _nonneg(o: str, name: str, value: Any) -> float:
    return check_range(o, name, value, 0.0, None)


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


@dataclass(**_DATACLASS)
class ImuConfig:
    """A 3-axis gyro and 3-axis accelerometer sampled together.

    Defaults describe a typical industrial MEMS IMU at 100 Hz: gyro white noise 0.1 °/s per
    sample (≈ 0.01 °/s/√Hz), turn-on bias 0.05 °/s (1σ, after factory calibration), bias random
    walk 2·10⁻⁵ rad/s/√s (≈ 250 °/h/√h: after an hour the bias has wandered by ≈ 250 °/h,
    0.07 °/s, 1σ — on the pessimistic side for such a part); accelerometer noise 0.02 m/s² per
    sample (≈ 200 µg/√Hz), turn-on bias 0.02 m/s² (2 mg), bias walk 10⁻⁴ m/s²/√s.

    Parameters
    ----------
    enabled, rate_hz, dropout_prob
        On/off, sample rate [Hz] (both instruments), probability that a due sample is lost
        (drawn separately for gyro and accelerometer).
    gyro_noise_std_radps
        White noise per gyro sample, each axis [rad/s].
    gyro_bias_radps
        Constant gyro bias (x, y, z) [rad/s].
    gyro_bias_turn_on_std_radps
        Std of a random constant bias per axis, drawn once when the suite is built [rad/s].
    gyro_bias_walk_radps_per_sqrt_s
        Bias random-walk intensity: the bias changes by N(0, σ²·Δt) per sample [rad/s/√s].
    accel_noise_std_mps2, accel_bias_mps2, accel_bias_turn_on_std_mps2,
    accel_bias_walk_mps2_per_sqrt_s
        The same for the accelerometer [m/s², m/s², m/s², m/s²/√s].
    """

    enabled: bool = True
    rate_hz: float = 100.0
    dropout_prob: float = 0.0
    gyro_noise_std_radps: float = math.radians(0.1)
    gyro_bias_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias_turn_on_std_radps: float = math.radians(0.05)
    gyro_bias_walk_radps_per_sqrt_s: float = 2e-5
    accel_noise_std_mps2: float = 0.02
    accel_bias_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_bias_turn_on_std_mps2: float = 0.02
    accel_bias_walk_mps2_per_sqrt_s: float = 1e-4

    def __post_init__(self) -> None:
        o = "ImuConfig"
        _common(self, o)
        for name in ("gyro_noise_std_radps", "gyro_bias_turn_on_std_radps",
                     "gyro_bias_walk_radps_per_sqrt_s", "accel_noise_std_mps2",
                     "accel_bias_turn_on_std_mps2", "accel_bias_walk_mps2_per_sqrt_s"):
            _set(self, name, _nonneg(o, name, getattr(self, name)))
        _set(self, "gyro_bias_radps", _vec(o, "gyro_bias_radps", self.gyro_bias_radps, 3))
        _set(self, "accel_bias_mps2", _vec(o, "accel_bias_mps2", self.accel_bias_mps2, 3))


@dataclass(**_DATACLASS)
class WheelEncoderConfig:
    """Wheel-rate encoders ω_i of the four wheels.

    Defaults: 50 Hz, 0.005 rad/s white noise (a high-resolution motor-side encoder through the
    gearhead, rate filtered), no bias, no quantisation.

    Parameters
    ----------
    enabled, rate_hz, dropout_prob
        On/off, sample rate [Hz], probability that a due sample is lost.
    noise_std_radps
        White noise per sample [rad/s].
    bias_radps
        Constant bias per wheel [rad/s] (a number applies to all four).
    bias_walk_radps_per_sqrt_s
        Bias random-walk intensity [rad/s/√s].
    counts_per_rev
        If > 0, rates come from counting encoder edges: ω = Δcounts · 2π / (counts_per_rev · T)
        over each sample period T (quantisation 2π/(counts_per_rev·T)); 0 disables it.
    """

    enabled: bool = True
    rate_hz: float = 50.0
    dropout_prob: float = 0.0
    noise_std_radps: float = 0.005
    bias_radps: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    bias_walk_radps_per_sqrt_s: float = 0.0
    counts_per_rev: int = 0

    def __post_init__(self) -> None:
        o = "WheelEncoderConfig"
        _common(self, o)
        _set(self, "noise_std_radps", _nonneg(o, "noise_std_radps", self.noise_std_radps))
        _set(self, "bias_radps", _vec(o, "bias_radps", self.bias_radps, 4))
        _set(self, "bias_walk_radps_per_sqrt_s",
             _nonneg(o, "bias_walk_radps_per_sqrt_s", self.bias_walk_radps_per_sqrt_s))
        _set(self, "counts_per_rev", check_int(o, "counts_per_rev", self.counts_per_rev, 0))


@dataclass(**_DATACLASS)
class SteeringEncoderConfig:
    """Absolute steering-angle encoders δ_i of the four wheels.

    Defaults: 50 Hz, 0.1° white noise, no bias (a 12-bit absolute encoder is ≈ 0.09° per count).

    Parameters
    ----------
    enabled, rate_hz, dropout_prob
        On/off, sample rate [Hz], probability that a due sample is lost.
    noise_std_rad
        White noise per sample [rad].
    bias_rad
        Constant bias (mounting offset) per wheel [rad].
    bias_walk_rad_per_sqrt_s
        Bias random-walk intensity [rad/√s].
    """

    enabled: bool = True
    rate_hz: float = 50.0
    dropout_prob: float = 0.0
    noise_std_rad: float = math.radians(0.1)
    bias_rad: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    bias_walk_rad_per_sqrt_s: float = 0.0

    def __post_init__(self) -> None:
        o = "SteeringEncoderConfig"
        _common(self, o)
        _set(self, "noise_std_rad", _nonneg(o, "noise_std_rad", self.noise_std_rad))
        _set(self, "bias_rad", _vec(o, "bias_rad", self.bias_rad, 4))
        _set(self, "bias_walk_rad_per_sqrt_s",
             _nonneg(o, "bias_walk_rad_per_sqrt_s", self.bias_walk_rad_per_sqrt_s))


@dataclass(**_DATACLASS)
class MotorTorqueConfig:
    """Wheel torques T_i estimated from motor current (T = k_t · i · gear ratio · efficiency).

    The measurement is (1 + e_i) T_i + bias_i + noise, with a gain error e_i = ``gain_error[i]``
    plus a random part N(0, ``gain_error_std``²) drawn once (torque-constant and gearbox
    efficiency uncertainty; 3–10 % is typical, 0 by default). Defaults: 50 Hz, 0.02 N·m noise
    (current-sense noise of a small DC motor through its gearhead), no bias.

    Parameters
    ----------
    enabled, rate_hz, dropout_prob
        On/off, sample rate [Hz], probability that a due sample is lost.
    noise_std_Nm
        White noise per sample [N·m].
    bias_Nm
        Constant bias per wheel [N·m].
    bias_walk_Nm_per_sqrt_s
        Bias random-walk intensity [N·m/√s].
    gain_error
        Relative gain error per wheel [-], each in (−1, 1).
    gain_error_std
        Std of an additional random relative gain error per wheel [-].
    """

    enabled: bool = True
    rate_hz: float = 50.0
    dropout_prob: float = 0.0
    noise_std_Nm: float = 0.02
    bias_Nm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    bias_walk_Nm_per_sqrt_s: float = 0.0
    gain_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    gain_error_std: float = 0.0

    def __post_init__(self) -> None:
        o = "MotorTorqueConfig"
        _common(self, o)
        _set(self, "noise_std_Nm", _nonneg(o, "noise_std_Nm", self.noise_std_Nm))
        _set(self, "bias_Nm", _vec(o, "bias_Nm", self.bias_Nm, 4))
        _set(self, "bias_walk_Nm_per_sqrt_s",
             _nonneg(o, "bias_walk_Nm_per_sqrt_s", self.bias_walk_Nm_per_sqrt_s))
        gains = _vec(o, "gain_error", self.gain_error, 4)
        for i, g in enumerate(gains):
            check_range(o, f"gain_error[{i}]", g, -1.0, 1.0, lo_open=True, hi_open=True)
        _set(self, "gain_error", gains)
        _set(self, "gain_error_std", check_range(o, "gain_error_std", self.gain_error_std,
                                                 0.0, 0.5))


#: The ground (x_min, x_max, y_min, y_max) [m] over which an overhead camera's calibration
#: error is drawn (:class:`PoseFixConfig`): the simulator's default test area, the soil field's.
CALIBRATION_EXTENT_M = (-1.0, 4.0, -2.5, 2.5)


@dataclass(**_DATACLASS)
class PoseFixConfig:
    """A low-rate external pose fix (x, y, yaw): an overhead camera or motion capture.

    Disabled by default (the rover has no absolute positioning); when enabled, 1 Hz with 5 mm
    position and 0.5° yaw noise, like a calibrated overhead camera over a test bed.

    Parameters
    ----------
    enabled, rate_hz, dropout_prob
        On/off, sample rate [Hz], probability that a due sample is lost.
    position_noise_std_m
        White noise per sample on x and y [m].
    yaw_noise_std_rad
        White noise per sample on the yaw [rad]; the measured yaw is wrapped to [−π, π).
    position_bias_m
        Constant (x, y) offset [m].
    yaw_bias_rad
        Constant yaw offset [rad].
    calibration_error_std_m
        Standard deviation, per axis, of a smooth error over the ground [m]: the part of an
        overhead camera's accuracy that its precision does not show (lens and stereo
        calibration residuals). Each axis's error is a function of the true position, a
        Gaussian random field (:func:`sim.random_field.gaussian_field`) drawn once per run over
        :data:`CALIBRATION_EXTENT_M` (edge values beyond it). 0 (the default): none
        (docs/design.md §8.13).
    calibration_length_m
        Correlation length ℓ of that error [m] (correlation exp(−r²/ℓ²)), > 0.
    """

    enabled: bool = False
    rate_hz: float = 1.0
    dropout_prob: float = 0.0
    position_noise_std_m: float = 0.005
    yaw_noise_std_rad: float = math.radians(0.5)
    position_bias_m: tuple[float, float] = (0.0, 0.0)
    yaw_bias_rad: float = 0.0
    calibration_error_std_m: float = 0.0
    calibration_length_m: float = 0.5

    def __post_init__(self) -> None:
        o = "PoseFixConfig"
        _common(self, o)
        _set(self, "position_noise_std_m",
             _nonneg(o, "position_noise_std_m", self.position_noise_std_m))
        _set(self, "yaw_noise_std_rad", _nonneg(o, "yaw_noise_std_rad", self.yaw_noise_std_rad))
        _set(self, "position_bias_m", _vec(o, "position_bias_m", self.position_bias_m, 2))
        _set(self, "yaw_bias_rad", check_range(o, "yaw_bias_rad", self.yaw_bias_rad))
        _set(self, "calibration_error_std_m",
             check_range(o, "calibration_error_std_m", self.calibration_error_std_m, 0.0, 1.0))
        _set(self, "calibration_length_m",
             check_range(o, "calibration_length_m", self.calibration_length_m, 0.0, 100.0,
                         lo_open=True))


@dataclass(**_DATACLASS)
class VisualOdometryConfig:
    """A downward-looking camera that measures the CG's velocity over the ground (v_x, v_y).

    Visual odometry tracks the ground's texture from frame to frame; the displacement between
    two frames over their interval is the body's velocity over the ground in the body frame —
    the one quantity from which every wheel's slip follows at once (docs/design.md §9.6). [I
    Sec. IV-E] names it as the on-board replacement for its overhead camera. The camera sits at
    the CG looking down, so it sees the CG's velocity; the sample is the velocity at its time
    (the mean over a 0.1 s frame interval differs from it by a·Δt/2, micrometres per second at
    the test bed's accelerations). Off by default.

    Defaults and why: 10 Hz; 1 mm/s white noise per axis — a camera 0.15 m above the sand
    with 640 pixels across a 0.2 m patch sees 0.3 mm per pixel, frame-to-frame correlation of
    sand texture resolves 0.1–0.2 pixel (0.03–0.06 mm, 0.3–0.6 mm/s at 10 Hz), doubled for
    motion blur and dust; a scale error drawn once per run with 1 % std — pixels become metres
    through the camera's height over the ground, which the body's sinkage and tilt change by a
    millimetre or two out of 150.

    Parameters
    ----------
    enabled, rate_hz, dropout_prob
        On/off, sample rate [Hz], probability that a due sample is lost.
    noise_std_mps
        White noise per sample on v_x and v_y [m/s].
    bias_mps
        Constant (v_x, v_y) offset [m/s].
    scale_error
        Relative scale error of both axes [-], in (−1, 1): the measurement is (1 + e) v.
    scale_error_std
        Std of an additional random scale error drawn once [-].
    """

    enabled: bool = False
    rate_hz: float = 10.0
    dropout_prob: float = 0.0
    noise_std_mps: float = 0.001
    bias_mps: tuple[float, float] = (0.0, 0.0)
    scale_error: float = 0.0
    scale_error_std: float = 0.01

    def __post_init__(self) -> None:
        o = "VisualOdometryConfig"
        _common(self, o)
        _set(self, "noise_std_mps", _nonneg(o, "noise_std_mps", self.noise_std_mps))
        _set(self, "bias_mps", _vec(o, "bias_mps", self.bias_mps, 2))
        _set(self, "scale_error", check_range(o, "scale_error", self.scale_error, -1.0, 1.0,
                                              lo_open=True, hi_open=True))
        _set(self, "scale_error_std", check_range(o, "scale_error_std", self.scale_error_std,
                                                  0.0, 0.5))


@dataclass(**_DATACLASS)
class SensorSuiteConfig:
    """One config per built-in sensor (defaults: all on except the pose fix and visual odometry)."""

    imu: ImuConfig = field(default_factory=ImuConfig)
    wheel_encoders: WheelEncoderConfig = field(default_factory=WheelEncoderConfig)
    steering_encoders: SteeringEncoderConfig = field(default_factory=SteeringEncoderConfig)
    motor_torque: MotorTorqueConfig = field(default_factory=MotorTorqueConfig)
    pose_fix: PoseFixConfig = field(default_factory=PoseFixConfig)
    visual_odometry: VisualOdometryConfig = field(default_factory=VisualOdometryConfig)

    def __post_init__(self) -> None:
        for name, cls in (("imu", ImuConfig), ("wheel_encoders", WheelEncoderConfig),
                          ("steering_encoders", SteeringEncoderConfig),
                          ("motor_torque", MotorTorqueConfig), ("pose_fix", PoseFixConfig),
                          ("visual_odometry", VisualOdometryConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"SensorSuiteConfig.{name} = {getattr(self, name)!r} must be "
                                  f"a {cls.__name__}")


# ---------------------------------------------------------------------------------------------
# Sensors


class _PeriodicSensor:
    """A sensor of n channels: value = h(truth, t) + bias(t) + white noise, sampled periodically.

    Subclasses implement ``_truth_values(motion, times)``, returning the true values at the
    sample times on the step's :class:`~sim.motion.StepMotion` as an array broadcastable to
    (len(times), n), and may override ``_finish(values)`` (post-processing after noise, e.g.
    angle wrapping) and ``_advance(motion)`` (state carried from step to step).

    :meth:`sample` takes a truth sample and builds the motion from the previous call's truth;
    :class:`SensorSuite` builds one motion per step and calls :meth:`sample_motion`.
    """

    def __init__(self, name: str, rate_hz: float, dropout_prob: float, rng: np.random.Generator,
                 noise_std: Any, bias: Any, bias_walk: Any, n: int) -> None:
        self._name = name
        self._clock = SampleClock(rate_hz)
        self._dt = 1.0 / self._clock.rate_hz
        self._rng = rng
        self._n = n
        self._std = np.broadcast_to(np.asarray(noise_std, float), (n,)).copy()
        self._std.setflags(write=False)
        self._bias = np.broadcast_to(np.asarray(bias, float), (n,)).copy()
        self._walk = np.broadcast_to(np.asarray(bias_walk, float), (n,)) * math.sqrt(self._dt)
        self._has_walk = bool(np.any(self._walk > 0.0))
        self._z_drop = _normal_quantile(dropout_prob)  # z < this happens with probability p
        self._prev: TruthSample | None = None

    @property
    def name(self) -> str:
        return self._name

    @property
    def bias(self) -> np.ndarray:
        """Current bias (constant + turn-on + random walk so far), shape (n,)."""
        return self._bias.copy()

    def _truth_values(self, motion: StepMotion, times: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _finish(self, values: np.ndarray) -> np.ndarray:
        return values

    def _advance(self, motion: StepMotion) -> None:
        """Carry state to the next step (called once per step, after sampling)."""

    def sample(self, truth: TruthSample) -> list[Measurement]:
        """Samples due since the last call, each at its time on the motion since that call."""
        out = self.sample_motion(StepMotion(self._prev, truth))
        if math.isfinite(truth.t_s):
            self._prev = truth
        return out

    def sample_motion(self, motion: StepMotion) -> list[Measurement]:
        """Samples due up to ``motion.end.t_s``, taken along ``motion``."""
        times = self._clock.due(motion.end.t_s)
        k = times.size
        if k == 0:
            self._advance(motion)
            return []
        n = self._n
        true = self._truth_values(motion, times)  # broadcastable to (k, n)
        self._advance(motion)
        z = self._rng.standard_normal((k, 2 * n + 1))
        if self._has_walk:
            biases = self._bias + np.cumsum(z[:, n:2 * n] * self._walk, axis=0)
            self._bias = biases[-1].copy()
            values = true + biases + z[:, :n] * self._std
        else:
            values = true + self._bias + z[:, :n] * self._std
        values = self._finish(values)
        values.setflags(write=False)  # rows become read-only views, shared without copies
        keep = (z[:, 2 * n] >= self._z_drop).tolist()
        t_list = times.tolist()
        name, std = self._name, self._std
        return [trusted_measurement(name, t_list[i], values[i], std)
                for i in range(k) if keep[i]]


class GyroSensor(_PeriodicSensor):
    """3-axis gyro: body angular rates (ω_x, ω_y, ω_z) [rad/s], about the body axes.

    ω_z is the rate about the surface normal (the body z axis) at the sample's time on the step's
    motion. ω_x and ω_y come from the change of attitude over the step: the rotation
    R_prevᵀ · R_now of the attitude matrices (:func:`slipctl.attitude.attitude_matrix` of yaw,
    roll, pitch) at the step's ends, divided by its length (0 on the first call), so they are
    constant within a step. On a plane this gives ω_x = ω_y = 0 for any turn about the normal,
    even though roll and pitch then trade with the heading; for a pure roll change ω_x is the
    roll rate, for a pure pitch change ω_y is minus the pitch rate (pitch is positive nose-up; a
    positive rotation about body y, which points left, lowers the nose). On a height map the
    normal's change as the rover moves shows up here.
    """

    def __init__(self, config: ImuConfig, rng: np.random.Generator) -> None:
        turn_on = rng.standard_normal(3) * config.gyro_bias_turn_on_std_radps
        super().__init__(GYRO, config.rate_hz, config.dropout_prob, rng,
                         config.gyro_noise_std_radps, np.asarray(config.gyro_bias_radps) + turn_on,
                         config.gyro_bias_walk_radps_per_sqrt_s, 3)

    def _truth_values(self, motion: StepMotion, times: np.ndarray) -> np.ndarray:
        wx, wy = motion.body_rates_xy()
        wz = motion.twist(times)[2]
        out = np.empty((times.size, 3))
        out[:, 0], out[:, 1], out[:, 2] = wx, wy, wz
        return out


class AccelSensor(_PeriodicSensor):
    """3-axis accelerometer: specific force f = a − g in body coordinates [m/s²].

    a = (a_x, a_y, 0) is the body acceleration v̇ + ω × v at the sample's time on the step's
    smooth motion (no acceleration along the normal on the quasi-static plane) and g the gravity
    in the body frame there; at rest f = −g, the support force per unit mass, pointing up along
    the normal tilted into the body axes.
    """

    def __init__(self, config: ImuConfig, rng: np.random.Generator) -> None:
        turn_on = rng.standard_normal(3) * config.accel_bias_turn_on_std_mps2
        super().__init__(ACCEL, config.rate_hz, config.dropout_prob, rng,
                         config.accel_noise_std_mps2, np.asarray(config.accel_bias_mps2) + turn_on,
                         config.accel_bias_walk_mps2_per_sqrt_s, 3)

    def _truth_values(self, motion: StepMotion, times: np.ndarray) -> np.ndarray:
        ax, ay = motion.acceleration(times)
        f = -motion.gravity_body(times)
        f[:, 0] += ax
        f[:, 1] += ay
        return f


class WheelEncoderSensor(_PeriodicSensor):
    """Wheel rates ω_i [rad/s], optionally from quantised encoder counts (see the config)."""

    def __init__(self, config: WheelEncoderConfig, rng: np.random.Generator) -> None:
        # Random initial encoder phase within one count (drawn even without quantisation so
        # the noise stream is the same either way).
        phase = rng.random(4)
        super().__init__(WHEEL_ENCODERS, config.rate_hz, config.dropout_prob, rng,
                         config.noise_std_radps, config.bias_radps,
                         config.bias_walk_radps_per_sqrt_s, 4)
        self._cpr = config.counts_per_rev
        self._count_per_rad = self._cpr / (2 * math.pi)
        # True wheel angle [rad] at the start of the current step, and the encoder count at the
        # last sample (None until the first sample).
        self._angle = phase / self._count_per_rad if self._cpr else np.zeros(4)
        self._count_last: np.ndarray | None = None

    def _truth_values(self, motion: StepMotion, times: np.ndarray) -> np.ndarray:
        omega = motion.omega(times)
        if not self._cpr:
            return omega
        # True angle at each sample time on the step's motion, then count edges per period.
        angles = self._angle + motion.wheel_angle_increment(times)
        counts = np.floor(angles * self._count_per_rad)
        if self._count_last is None:
            # Pretend the wheel has turned at the current rate for one period already.
            self._count_last = np.floor((angles[0] - omega[0] * self._dt) * self._count_per_rad)
        rates = np.diff(np.vstack((self._count_last, counts)), axis=0) / (
            self._count_per_rad * self._dt)
        self._count_last = counts[-1].copy()
        return rates

    def _advance(self, motion: StepMotion) -> None:
        if self._cpr:
            self._angle = self._angle + motion.wheel_angle_increment(
                np.array([motion.end.t_s]))[0]


class SteeringEncoderSensor(_PeriodicSensor):
    """Steering angles δ_i [rad]."""

    def __init__(self, config: SteeringEncoderConfig, rng: np.random.Generator) -> None:
        super().__init__(STEERING_ENCODERS, config.rate_hz, config.dropout_prob, rng,
                         config.noise_std_rad, config.bias_rad, config.bias_walk_rad_per_sqrt_s, 4)

    def _truth_values(self, motion: StepMotion, times: np.ndarray) -> np.ndarray:
        return motion.steer(times)


class MotorTorqueSensor(_PeriodicSensor):
    """Wheel torques T_i [N·m] from motor current, with gain error (NaN where truth is NaN)."""

    def __init__(self, config: MotorTorqueConfig, rng: np.random.Generator) -> None:
        self._gain = (1.0 + np.asarray(config.gain_error)
                      + rng.standard_normal(4) * config.gain_error_std)
        super().__init__(MOTOR_TORQUE, config.rate_hz, config.dropout_prob, rng,
                         config.noise_std_Nm, config.bias_Nm, config.bias_walk_Nm_per_sqrt_s, 4)

    @property
    def gain(self) -> np.ndarray:
        """Actual measurement gain 1 + e_i per wheel."""
        return self._gain.copy()

    def _truth_values(self, motion: StepMotion, times: np.ndarray) -> np.ndarray:
        return self._gain * motion.torque(times)


class PoseFixSensor(_PeriodicSensor):
    """External pose fix (x [m], y [m], yaw [rad]); yaw wrapped to [−π, π)."""

    def __init__(self, config: PoseFixConfig, rng: np.random.Generator) -> None:
        std = (config.position_noise_std_m, config.position_noise_std_m, config.yaw_noise_std_rad)
        bias = (*config.position_bias_m, config.yaw_bias_rad)
        self.calibration_error: tuple[GridField, GridField] | None = None
        if config.calibration_error_std_m > 0.0:
            # A child stream, so that the white noise is the same with and without the field.
            g = rng.spawn(1)[0]
            ex, ey = (gaussian_field(config.calibration_error_std_m, config.calibration_length_m,
                                     CALIBRATION_EXTENT_M, g) for _ in range(2))
            self.calibration_error = (ex, ey)
        super().__init__(POSE_FIX, config.rate_hz, config.dropout_prob, rng, std, bias, 0.0, 3)

    def _truth_values(self, motion: StepMotion, times: np.ndarray) -> np.ndarray:
        pose = motion.pose_at(times)
        if self.calibration_error is None:
            return pose
        ex, ey = self.calibration_error
        pose = np.array(pose, dtype=float)
        x, y = pose[:, 0].copy(), pose[:, 1].copy()
        pose[:, 0] += ex.at_many(x, y)
        pose[:, 1] += ey.at_many(x, y)
        return pose

    def _finish(self, values: np.ndarray) -> np.ndarray:
        values = values.copy()
        values[:, 2] = _wrap(values[:, 2])
        return values


class VisualOdometrySensor(_PeriodicSensor):
    """Ground velocity of the CG in the body frame (v_x, v_y) [m/s], with a scale error."""

    def __init__(self, config: VisualOdometryConfig, rng: np.random.Generator) -> None:
        self._scale = 1.0 + config.scale_error + rng.standard_normal() * config.scale_error_std
        super().__init__(VISUAL_ODOMETRY, config.rate_hz, config.dropout_prob, rng,
                         config.noise_std_mps, config.bias_mps, 0.0, 2)

    @property
    def scale(self) -> float:
        """Actual scale factor 1 + e of the measurement."""
        return self._scale

    def _truth_values(self, motion: StepMotion, times: np.ndarray) -> np.ndarray:
        vx, vy, _ = motion.twist(times)
        return self._scale * np.column_stack((vx, vy))


class SensorSuite:
    """All sensors of the rover; :meth:`sample` is called once per simulator step.

    Parameters
    ----------
    config
        Which sensors are on and how they behave.
    rng
        Source of all randomness; one child generator per built-in sensor is spawned from it.
    """

    def __init__(self, config: SensorSuiteConfig, rng: np.random.Generator) -> None:
        if not isinstance(config, SensorSuiteConfig):
            raise ConfigError(f"SensorSuite config = {config!r} must be a SensorSuiteConfig")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"SensorSuite rng must be a numpy.random.Generator, got {rng!r}")
        self.config = config
        g_gyro, g_accel, g_enc, g_steer, g_torque, g_pose, g_vo = rng.spawn(7)
        self._sensors: list[Sensor] = []
        if config.imu.enabled:
            self._sensors += [GyroSensor(config.imu, g_gyro), AccelSensor(config.imu, g_accel)]
        if config.wheel_encoders.enabled:
            self._sensors.append(WheelEncoderSensor(config.wheel_encoders, g_enc))
        if config.steering_encoders.enabled:
            self._sensors.append(SteeringEncoderSensor(config.steering_encoders, g_steer))
        if config.motor_torque.enabled:
            self._sensors.append(MotorTorqueSensor(config.motor_torque, g_torque))
        if config.pose_fix.enabled:
            self._sensors.append(PoseFixSensor(config.pose_fix, g_pose))
        if config.visual_odometry.enabled:
            self._sensors.append(VisualOdometrySensor(config.visual_odometry, g_vo))
        self._prev: TruthSample | None = None
        self._motion: StepMotion | None = None

    @property
    def sensors(self) -> tuple[Sensor, ...]:
        """The active sensors, in sampling order."""
        return tuple(self._sensors)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the active sensors."""
        return tuple(s.name for s in self._sensors)

    def get(self, name: str) -> Sensor:
        """The active sensor called ``name`` (KeyError if there is none)."""
        for s in self._sensors:
            if s.name == name:
                return s
        raise KeyError(f"no active sensor {name!r}; active: {', '.join(self.names)}")

    def add(self, sensor: Sensor) -> None:
        """Plug in another sensor (e.g. an imprint camera); its name must be new."""
        if not isinstance(sensor, Sensor):
            raise ConfigError(f"{sensor!r} is not a Sensor (needs name and sample(truth))")
        if sensor.name in self.names:
            raise ConfigError(f"a sensor named {sensor.name!r} is already in the suite")
        self._sensors.append(sensor)

    def sample(self, truth: TruthSample) -> list[Measurement]:
        """All samples due since the last call, sorted by time (ties: sensor order).

        Built-in sensors sample along the motion from the previous call's truth to ``truth``;
        plugged-in sensors get ``truth``.
        """
        motion = StepMotion(self._prev, truth, self._motion)
        if math.isfinite(truth.t_s):
            self._prev, self._motion = truth, motion
        out: list[Measurement] = []
        for s in self._sensors:
            if isinstance(s, _PeriodicSensor):
                out.extend(s.sample_motion(motion))
            else:
                out.extend(s.sample(truth))
        out.sort(key=lambda m: m.t_s)
        return out


__all__ = [
    "Sensor", "SampleClock",
    "ImuConfig", "WheelEncoderConfig", "SteeringEncoderConfig", "MotorTorqueConfig",
    "CALIBRATION_EXTENT_M", "PoseFixConfig", "VisualOdometryConfig", "SensorSuiteConfig",
    "GyroSensor", "AccelSensor", "WheelEncoderSensor", "SteeringEncoderSensor",
    "MotorTorqueSensor", "PoseFixSensor", "VisualOdometrySensor", "SensorSuite",
]
