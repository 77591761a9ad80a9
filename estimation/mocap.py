"""The paper's motion-capture estimator: an overhead camera, velocities by differencing.

[I Sec. IV-A] measured the test bed with an overhead stereo camera that tracks a reflective
marker on the rover's centre of gravity; "the velocity of the rover, therefore, can be
calculated by the derivative of the time history of the position data", and slips followed
from those velocities and the commanded wheel motion [I eqs 1, 4, 15]. This module is that
set-up as an :class:`~estimation.base.Estimator` (docs/design.md §9):

- the camera's fixes arrive as :data:`~slipctl.messages.POSE_FIX` messages (x, y, yaw of the
  CG); the estimate's pose is the latest fix;
- the body twist is the difference quotient of two fixes one differencing period apart
  (default: the paper's control period, 0.5 s), expressed in the body frame at the mean heading:
  v_world = (p_k − p_j)/(t_k − t_j), (v_x, v_y) = R(ψ̄)ᵀ v_world, ω = wrap(ψ_k − ψ_j)/(t_k − t_j);
- wheel slips s_i, β_i and β0 from that twist and the *commanded* steering angles and wheel
  rates through the shared kinematics (:func:`slipctl.kinematics.wheel_slips`).

Nothing is filtered: the noise of two fixes goes straight into the velocity, and from there into
the slip angles the law steers against. That is the point of this estimator — it is what the
paper's controller was fed.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from slipctl._validate import keep_in_range
from slipctl.attitude import euler_rates
from slipctl.errors import ConfigError
from slipctl.kinematics import rover_wheel_offsets, wheel_slips, wrap_angle
from slipctl.messages import ACCEL, GYRO, POSE_FIX, Measurement, Message
from slipctl.params import RoverParams
from slipctl.types import SlipState, VehicleState, WheelCommand

# Half a tolerance for matching fix times to the differencing period [s].
_T_EPS_S = 1e-9
#: Fixes older than this many differencing periods before the newest are dropped.
_KEEP_PERIODS = 1.5
#: Where the heading comes from: the integrated gyro ([I Sec. IV-A]) or the camera.
HEADING_SOURCES = ("gyro", "camera")


@dataclass(frozen=True, slots=True, kw_only=True)
class MocapConfig:
    """The overhead camera and the differencing of its fixes.

    Defaults, and why:

    - ``rate_hz = 10``: [I] does not give the camera's rate. Any rate that puts a fresh fix at
      each 0.5 s control instant behaves the same here, because the velocity is a difference
      over the control period whatever the rate; 10 Hz is a modest rate for a tracking camera
      and keeps a fix at most 0.1 s old between control instants.
    - ``position_noise_std_m = 0.001``: the white noise of each fix is the tracker's precision,
      which is what differencing feels. [I Sec. IV-D] calls its ≈ 1 cm distance errors "almost
      equal to the sensor accuracy" of its camera; an optical tracker's precision is about a
      tenth of its accuracy (lens and calibration errors are smooth over the field and cancel
      in a difference), and [I Table II] bounds it too: its orientation error, computed from
      the same differenced velocities, leaves room for at most ≈ 1.6 mm per fix
      (docs/design.md §8.13). At 5 mm the slips from differenced fixes are noise: slip ratios
      of ±1 and slip angles of ±90° at the test bed's 4.5 cm/s.
    - ``yaw_noise_std_rad = 0.02°``: [I Sec. IV-A] takes the yaw from an integrated gyro, whose
      heading carries only the noise it gathers over a control period (docs/design.md §8.13).
      A heading from the camera itself (two markers one wheelbase apart, each with 5 mm of
      noise: atan(√2 · 5 mm / 0.44 m) ≈ 0.9°) makes the law's front and rear slip angles fight.
      ``heading = "gyro"`` integrates the gyro for real.
    - ``diff_period_s = 0.5``: the paper's control period, the interval over which it
      differentiated positions.
    - ``calibration_error_std_m = 0``: no calibration error. The accuracy of a camera is a
      property of one installation (its lens, its calibration, where it stands), not of the
      way of sensing; the demo's ``table2.toml`` adds that of [I]'s, 1 cm with a correlation
      length of 0.5 m (docs/design.md §8.13).
    - ``heading = "camera"``: the heading of each fix comes with the fix, with the noise above.
      ``"gyro"`` is what [I] did: the first fix's heading, then the integrated z rate of the
      rover's gyro (its IMU messages; the yaw rate ψ̇ of the body rates through
      :func:`slipctl.attitude.euler_rates`, with roll and pitch from the accelerometer standing
      in for [I]'s inclinometers). Its error is the gyro's drift instead of white noise.

    Parameters
    ----------
    rate_hz
        Camera frame rate [Hz].
    position_noise_std_m
        White noise of each fix, per axis [m].
    yaw_noise_std_rad
        White noise of each heading fix [rad] (configs may give ``yaw_noise_std_deg``).
    diff_period_s
        Time between the two fixes that are differenced [s]; the newest fix is paired with the
        one nearest to this long before it.
    heading
        ``"camera"`` or ``"gyro"`` (:data:`HEADING_SOURCES`).
    calibration_error_std_m, calibration_length_m
        The simulated camera's smooth error over the ground, per axis [m], and its correlation
        length [m] (``sim.sensors.PoseFixConfig``). The estimator does not know it, as [I] did
        not know its camera's: it configures only the simulated camera, like ``rate_hz``.
    """

    rate_hz: float = 10.0
    position_noise_std_m: float = 0.001
    yaw_noise_std_rad: float = math.radians(0.02)
    diff_period_s: float = 0.5
    heading: str = "camera"
    calibration_error_std_m: float = 0.0
    calibration_length_m: float = 0.5

    def __post_init__(self) -> None:
        o = "MocapConfig"
        keep_in_range(self, o, "calibration_error_std_m", 0.0, 1.0)
        keep_in_range(self, o, "calibration_length_m", 0.0, 100.0, lo_open=True)
        keep_in_range(self, o, "rate_hz", 0.0, 1000.0, lo_open=True)
        keep_in_range(self, o, "position_noise_std_m", 0.0, 1.0)
        keep_in_range(self, o, "yaw_noise_std_rad", 0.0, math.pi / 2)
        keep_in_range(self, o, "diff_period_s", 0.0, 60.0, lo_open=True)
        if self.heading not in HEADING_SOURCES:
            raise ConfigError(f"{o}.heading = {self.heading!r} is not one of: "
                              f"{', '.join(map(repr, HEADING_SOURCES))}")
        if self.diff_period_s * self.rate_hz < 1.0 - 1e-9:
            raise ConfigError(f"{o}.diff_period_s = {self.diff_period_s:g} is shorter than one "
                              f"camera frame (rate_hz = {self.rate_hz:g}): must be >= "
                              f"{1.0 / self.rate_hz:g}")


class MocapEstimator:
    """Pose from an overhead camera, twist by differencing fixes, slips from the commands.

    Parameters
    ----------
    rover
        The rover whose geometry and shearing radius the slips use.
    config
        Camera and differencing settings (only ``diff_period_s`` and the noise figures, for the
        reported covariance, are used here; the camera itself is whatever sends the fixes, at
        whatever rate: fixes are kept for 1.5 ``diff_period_s`` before the newest, so a
        camera slower than one frame in that time gives no twist).

    The covariance of the reported :class:`~slipctl.types.VehicleState` is the camera's: σ_p² on
    x, y, σ_ψ² on the yaw, and 2σ²/T² on the differenced velocities and yaw rate (two
    independent fixes over T); it leaves out the correlation between a fix and the velocity it
    enters (with ``heading = "gyro"`` the yaw variance stays the camera's figure: the gyro's
    drift is not modelled). Before two fixes T apart have arrived the twist is zero and the slip
    is reported invalid. Messages of other sensors are ignored (with ``heading = "gyro"`` the
    gyro and accelerometer are read); a fix with a non-finite value is dropped and counted in
    :attr:`rejected`, a non-finite IMU sample is skipped.
    """

    def __init__(self, rover: RoverParams, config: MocapConfig | None = None) -> None:
        self.rover = rover
        self.config = config or MocapConfig()
        self._offsets = rover_wheel_offsets(rover)
        self._r_s = rover.wheel.shearing_radius_m
        self.rejected = 0
        self.reset()

    def reset(self, initial: VehicleState | None = None, t_s: float = 0.0) -> None:
        """Forget all fixes; report ``initial`` (default: the origin) until the first arrives."""
        # Kept by age, not by count: the camera that sends the fixes may run at any rate.
        self._fixes: deque[tuple[float, float, float, float]] = deque()
        self._initial = initial if initial is not None else VehicleState(0.0, 0.0, 0.0)
        self._t0 = float(t_s)
        self.rejected = 0
        self._gyro_yaw: float | None = None   # integrated heading, from the first fix on
        self._gyro_t: float | None = None
        self._gyro_rate = 0.0
        self._tilt = (0.0, 0.0)

    def _add(self, m: Measurement) -> None:
        v = m.value
        if v.shape != (3,) or not np.all(np.isfinite(v)) or not math.isfinite(m.t_s):
            self.rejected += 1
            return
        if self._fixes and m.t_s <= self._fixes[-1][0]:
            self.rejected += 1  # out of order or repeated: the history must stay sorted
            return
        self._fixes.append((m.t_s, float(v[0]), float(v[1]), float(v[2])))
        # Only a fix near one differencing period before the newest is ever paired with it.
        oldest = m.t_s - _KEEP_PERIODS * self.config.diff_period_s - _T_EPS_S
        while self._fixes[0][0] < oldest:
            self._fixes.popleft()

    def _pair(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """The newest fix and the one nearest to ``diff_period_s`` before it (≥ half of it)."""
        if len(self._fixes) < 2:
            return None
        new = self._fixes[-1]
        target = new[0] - self.config.diff_period_s
        old = min(self._fixes, key=lambda f: abs(f[0] - target))
        if new[0] - old[0] < 0.5 * self.config.diff_period_s - _T_EPS_S:
            return None
        return old, new

    def _read_imu(self, m: Measurement) -> None:
        """Heading from the gyro (``heading = "gyro"``): tilt from the accelerometer, the yaw
        rate integrated by the trapezoidal rule from the first fix on."""
        v = m.value
        if v.shape != (3,) or not np.all(np.isfinite(v)) or not math.isfinite(m.t_s):
            return
        if m.sensor == ACCEL:
            # At rest an accelerometer reads −g in the body frame, g (sin θ, cos θ sin φ,
            # cos θ cos φ) (slipctl.attitude.gravity_in_body): an inclinometer.
            self._tilt = (math.atan2(v[1], v[2]), math.atan2(v[0], math.hypot(v[1], v[2])))
            return
        rate = float(euler_rates(v[0], v[1], v[2], *self._tilt)[2])
        if self._gyro_yaw is not None and self._gyro_t is not None and m.t_s > self._gyro_t:
            self._gyro_yaw += 0.5 * (rate + self._gyro_rate) * (m.t_s - self._gyro_t)
        self._gyro_rate, self._gyro_t = rate, m.t_s

    def step(self, messages: Sequence[Message], command: WheelCommand,
             t_s: float) -> tuple[VehicleState, SlipState]:
        gyro = self.config.heading == "gyro"
        for m in messages:  # in the order they came: the yaw of a fix is the gyro's so far
            if not isinstance(m, Measurement):
                continue
            if m.sensor == POSE_FIX:
                if gyro and m.value.shape == (3,) and np.all(np.isfinite(m.value)):
                    if self._gyro_yaw is None:
                        self._gyro_yaw = float(m.value[2])  # the start heading: the camera's
                    fix = np.array([m.value[0], m.value[1], self._gyro_yaw])
                    m = Measurement(POSE_FIX, m.t_s, fix, m.std)
                self._add(m)
            elif gyro and m.sensor in (GYRO, ACCEL):
                self._read_imu(m)
        c = self.config
        sp, sy = c.position_noise_std_m, c.yaw_noise_std_rad
        if not self._fixes:
            return self._initial, SlipState(np.zeros(4), np.zeros(4), 0.0, valid=False,
                                            reason="no camera fix yet")
        _, x, y, yaw = self._fixes[-1]
        pair = self._pair()
        if pair is None:
            cov = np.diag([sp**2, sp**2, sy**2, 0.0, 0.0, 0.0])
            return (VehicleState(x, y, yaw, cov=cov),
                    SlipState(np.zeros(4), np.zeros(4), 0.0, valid=False,
                              reason="no fix one differencing period old yet"))
        (t0, x0, y0, yaw0), (t1, x1, y1, yaw1) = pair
        dt = t1 - t0
        dyaw = float(wrap_angle(yaw1 - yaw0))
        mid = yaw0 + 0.5 * dyaw
        vwx, vwy = (x1 - x0) / dt, (y1 - y0) / dt
        cm, sm = math.cos(mid), math.sin(mid)
        vx, vy = cm * vwx + sm * vwy, -sm * vwx + cm * vwy
        w = dyaw / dt
        vv, vw = 2.0 * sp**2 / dt**2, 2.0 * sy**2 / dt**2
        state = VehicleState(x, y, yaw, vx, vy, w, cov=np.diag([sp**2, sp**2, sy**2, vv, vv, vw]))
        s, beta, beta0 = wheel_slips(vx, vy, w, command.steer_rad, command.omega_radps,
                                     self._offsets, self._r_s)
        slip = SlipState(s, beta, float(beta0))
        if not slip.is_finite():
            return state, SlipState(np.zeros(4), np.zeros(4), 0.0, valid=False,
                                    reason="non-finite slip from the commands")
        return state, slip


__all__ = ["MocapConfig", "MocapEstimator"]
