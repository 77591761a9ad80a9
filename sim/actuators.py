"""Steering servos and wheel motors (docs/design.md §8).

Steering, per wheel: the servo's position p moves toward the command through a first-order lag
(time constant ``steer_lag_s``) and no faster than the rover's steering rate limit, within the
steering range; the wheel's steering angle δ follows p through a backlash of width b
(``steer_backlash_rad``), the play operator of a gear train with a dead zone:

    δ_k = min(max(δ_{k−1}, p_k − b/2), p_k + b/2)

so δ stays put until the servo has taken up the play, then moves with it, b/2 behind.

Wheel motors, per wheel: the velocity loop makes the rate approach the command through a
first-order lag (``wheel_lag_s``), within ±``rover.omega_limit_radps`` and the motor's no-load
speed ω0. The motor delivers at most T_avail(ω) = T_stall (1 − |ω|/ω0) when driving (the speed–
torque line of a DC motor at full voltage); braking torque is not limited (docs/design.md §8.6):
a wheel held back by its motor against gravity or the soil keeps its rate whatever torque that
takes. Whether a driven wheel actually turns at its rate depends on the soil's resisting
torque, so the torque limit acts inside the slip model's force balance
(:mod:`sim.slip_dynamics`): :meth:`Actuators.torque_limits` gives the limits for the current
rate and :meth:`Actuators.set_actual_rates` takes back the rates the wheels reached.

With the defaults (:meth:`ActuatorConfig.ideal`) there is no lag, no backlash and no torque limit:
only the rover's rate and range limits (the plant before these effects).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slipctl._validate import keep_in_range
from slipctl.motors import drive_torque_limit
from slipctl.params import RoverParams
from slipctl.types import WheelCommand


@dataclass(frozen=True, slots=True, kw_only=True)
class ActuatorConfig:
    """Actuator dynamics beyond the rover's rate and range limits.

    Attributes
    ----------
    wheel_lag_s
        Time constant of the wheel-rate velocity loop [s]; 0 for none.
    steer_lag_s
        Time constant of the steering servo's position loop (before the rate limit) [s]; 0 for
        none.
    steer_backlash_rad
        Total play b between servo and wheel in the steering [rad] (configs may give
        ``steer_backlash_deg``); 0 for none.
    motor_stall_torque_Nm
        Stall torque T_stall of each wheel motor at the wheel [N·m], the most it drives with
        (braking is not limited); 0 means no torque limit.
    motor_no_load_radps
        No-load wheel speed ω0 of the motor [rad/s]; 0 means none (T_avail = T_stall at any
        rate).
    steer_offset_std_rad
        Standard deviation of each wheel's steering zero error [rad] (configs may give
        ``steer_offset_std_deg``): a fixed angle, drawn once per run, between where the servo
        believes the wheel points and where it points (trim, alignment); 0 for none.

    The realistic defaults (:meth:`testbed`) are sized for the test bed of [I] in
    docs/design.md §8.
    """

    wheel_lag_s: float = 0.0
    steer_lag_s: float = 0.0
    steer_backlash_rad: float = 0.0
    motor_stall_torque_Nm: float = 0.0
    motor_no_load_radps: float = 0.0
    steer_offset_std_rad: float = 0.0

    def __post_init__(self) -> None:
        o = "ActuatorConfig"
        for name, hi in (("wheel_lag_s", 100.0), ("steer_lag_s", 100.0),
                         ("steer_backlash_rad", math.radians(30.0)),
                         ("motor_stall_torque_Nm", 1e4), ("motor_no_load_radps", 1e4),
                         ("steer_offset_std_rad", math.radians(10.0))):
            keep_in_range(self, o, name, 0.0, hi)

    @classmethod
    def ideal(cls) -> ActuatorConfig:
        """No lag, no backlash, no torque limit (only the rover's rate and range limits)."""
        return cls()

    @classmethod
    def testbed(cls) -> ActuatorConfig:
        """Servos and motors sized for the test bed of [I] (13.5 kg, ⌀ 10 cm wheels).

        - Wheel motors: no-load speed ω0 = 3 rad/s, the rover's wheel-rate limit (15 cm/s at the
          rim, 3.3× the paper's 4.5 cm/s); stall torque 1.5 N·m, the smallest that still turns a
          wheel at the paper's 0.9 rad/s when it slips completely under the heaviest static
          load on a 10° side slope (soil torque ≈ 1.04 N·m at 37 N and s → 1 on the default soil:
          T_stall (1 − 0.9/3) ≥ 1.04 N·m). Faster commands — the law's slip regulation asks
          for more rate as the slip grows — meet a falling torque line and are not always
          reached.
        - Velocity loop 0.1 s: a small geared DC motor with an encoder loop.
        - Steering servo: position loop 0.1 s, the rover's 1.5 rad/s rate limit, 1° of play in
          the gear train and linkage, and a zero error of 1° (standard deviation per wheel, drawn
          per run): the trim of a hobby-class servo and the alignment of a hand-mounted wheel.
        """
        return cls(wheel_lag_s=0.1, steer_lag_s=0.1, steer_backlash_rad=math.radians(1.0),
                   motor_stall_torque_Nm=1.5, motor_no_load_radps=3.0,
                   steer_offset_std_rad=math.radians(1.0))


def _zero_nan(x: np.ndarray) -> np.ndarray:
    """A command with NaN entries replaced by 0 (a garbled command must not move anything)."""
    return np.where(np.isnan(x), 0.0, x)


def _lag(current: np.ndarray, target: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    if tau_s <= 0.0:
        return target
    return current + (target - current) * (1.0 - np.exp(-dt_s / tau_s))


def backlash(previous: np.ndarray, drive: np.ndarray, width: float) -> np.ndarray:
    """Play operator: the output stays within ±width/2 of ``drive``, moving only when pushed."""
    if width <= 0.0:
        return np.array(drive, dtype=float)
    half = 0.5 * width
    return np.minimum(np.maximum(previous, drive - half), drive + half)


class Actuators:
    """Steering servos and wheel motors of the four wheels.

    Steering moves toward the command at no more than ``rover.steer_rate_limit_radps`` and stays
    within ±``rover.steer_limit_rad``; wheel rates are limited to ±``rover.omega_limit_radps``
    (and the motor's no-load speed). A stuck wheel turns at 0 whatever it is told.

    Attributes
    ----------
    servo_rad
        Servo positions p (before the backlash), shape (4,).
    offset_rad
        Steering zero errors (drawn once from ``rng``), shape (4,).
    steer_rad
        Wheel steering angles δ (after the backlash), shape (4,).
    omega_radps
        Wheel rates the velocity loops aim at (before the torque limit), shape (4,).
    """

    def __init__(self, rover: RoverParams, config: ActuatorConfig | None = None,
                 steer_rad: np.ndarray | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.rover = rover
        self.config = config or ActuatorConfig()
        self.offset_rad = np.zeros(4)
        if self.config.steer_offset_std_rad > 0:
            if rng is None:
                raise ValueError("Actuators: steering offsets need an rng")
            self.offset_rad = self.config.steer_offset_std_rad * rng.standard_normal(4)
        self.servo_rad = np.zeros(4) if steer_rad is None else np.array(steer_rad, float)
        self.steer_rad = self.servo_rad + self.offset_rad
        self.omega_radps = np.zeros(4)

    def update(self, command: WheelCommand, dt_s: float,
               stuck: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance the actuators by ``dt_s`` toward ``command``; returns (steer, omega)."""
        r, c = self.rover, self.config
        target = np.clip(_zero_nan(command.steer_rad), -r.steer_limit_rad, r.steer_limit_rad)
        target = _lag(self.servo_rad, target, c.steer_lag_s, dt_s)
        max_step = r.steer_rate_limit_radps * dt_s
        self.servo_rad = self.servo_rad + np.clip(target - self.servo_rad, -max_step, max_step)
        self.steer_rad = backlash(self.steer_rad, self.servo_rad + self.offset_rad,
                                  c.steer_backlash_rad)
        lim = r.omega_limit_radps
        if c.motor_no_load_radps > 0.0:
            lim = min(lim, c.motor_no_load_radps)
        w_target = np.clip(_zero_nan(command.omega_radps), -lim, lim)
        self.omega_radps = _lag(self.omega_radps, w_target, c.wheel_lag_s, dt_s)
        if stuck is not None:
            self.omega_radps = np.where(stuck, 0.0, self.omega_radps)
        return self.steer_rad.copy(), self.omega_radps.copy()

    @property
    def torque_limited(self) -> bool:
        """True if the motors have a torque limit."""
        return self.config.motor_stall_torque_Nm > 0.0

    def torque_limits(self, omega_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(drive, brake) torque limits [N·m] at the wheel rates ``omega_radps``, shape (4,) each.

        Drive: the largest torque in the direction of rotation, T_stall (1 − |ω|/ω0) (≥ 0),
        infinite without a torque limit. Brake: the largest torque against it, always infinite:
        braking is not limited (docs/design.md §8.6).
        """
        c = self.config
        brake = np.full(4, np.inf)
        if c.motor_stall_torque_Nm <= 0.0:
            return np.full(4, np.inf), brake
        drive = drive_torque_limit(np.broadcast_to(omega_radps, (4,)), c.motor_stall_torque_Nm,
                                   c.motor_no_load_radps)
        return drive, brake

    def set_actual_rates(self, omega_radps: np.ndarray) -> None:
        """The rates the wheels turned at (a torque-limited wheel is slower than its loop aims)."""
        self.omega_radps = np.array(omega_radps, dtype=float)
