"""Steering and drive actuators: rate limits, range limits and an optional first-order lag."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slipctl._validate import check_range
from slipctl.params import RoverParams
from slipctl.types import WheelCommand


@dataclass(frozen=True, slots=True, kw_only=True)
class ActuatorConfig:
    """Actuator dynamics beyond the rover's limits.

    Attributes
    ----------
    wheel_lag_s
        Time constant of a first-order lag on the wheel rate [s]; 0 for none.
    steer_lag_s
        Time constant of a first-order lag on the steering angle (before the rate limit) [s];
        0 for none.
    """

    wheel_lag_s: float = 0.0
    steer_lag_s: float = 0.0

    def __post_init__(self) -> None:
        check_range("ActuatorConfig", "wheel_lag_s", self.wheel_lag_s, 0.0, 100.0)
        check_range("ActuatorConfig", "steer_lag_s", self.steer_lag_s, 0.0, 100.0)


def _zero_nan(x: np.ndarray) -> np.ndarray:
    """A command with NaN entries replaced by 0 (a garbled command must not move anything)."""
    return np.where(np.isnan(x), 0.0, x)


def _lag(current: np.ndarray, target: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    if tau_s <= 0.0:
        return target
    return current + (target - current) * (1.0 - np.exp(-dt_s / tau_s))


class Actuators:
    """Steering servos and wheel motors of the four wheels.

    Steering moves toward the command at no more than ``rover.steer_rate_limit_radps`` and stays
    within ±``rover.steer_limit_rad``; wheel rates are limited to ±``rover.omega_limit_radps``. A
    stuck wheel turns at 0 whatever it is told.
    """

    def __init__(self, rover: RoverParams, config: ActuatorConfig | None = None,
                 steer_rad: np.ndarray | None = None) -> None:
        self.rover = rover
        self.config = config or ActuatorConfig()
        self.steer_rad = np.zeros(4) if steer_rad is None else np.array(steer_rad, float)
        self.omega_radps = np.zeros(4)

    def update(self, command: WheelCommand, dt_s: float,
               stuck: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance the actuators by ``dt_s`` toward ``command``; returns (steer, omega)."""
        r, c = self.rover, self.config
        target = np.clip(_zero_nan(command.steer_rad), -r.steer_limit_rad, r.steer_limit_rad)
        target = _lag(self.steer_rad, target, c.steer_lag_s, dt_s)
        max_step = r.steer_rate_limit_radps * dt_s
        self.steer_rad = self.steer_rad + np.clip(target - self.steer_rad, -max_step, max_step)
        w_target = np.clip(_zero_nan(command.omega_radps), -r.omega_limit_radps,
                           r.omega_limit_radps)
        self.omega_radps = _lag(self.omega_radps, w_target, c.wheel_lag_s, dt_s)
        if stuck is not None:
            self.omega_radps = np.where(stuck, 0.0, self.omega_radps)
        return self.steer_rad.copy(), self.omega_radps.copy()
