"""The slip-compensation path-following law of Ishigami, Nagatani and Yoshida [I].

Front wheels follow the path with u_p [I eq 2], rear wheels cancel the vehicle's sideslip with
u_β [I eq 3] ([I eq 11] assigns them); steering by [I eq 10] with the sign correction of
docs/design.md §7, wheel rates by [I eqs 12–14] and slip regulation [I eq 16].
"""

from __future__ import annotations

import math
import time
from typing import Literal

import numpy as np

from slipctl.errors import ConfigError
from slipctl.kinematics import (
    FRONT,
    paper_steering,
    paper_wheel_rate,
    rover_wheel_offsets,
    slip_regulated_rate,
    speed_compensating_rate,
    wrap_angle,
)
from slipctl.params import PaperGains, RoverParams
from slipctl.path import Path, PathPoint
from slipctl.types import (
    STATUS_INVALID_INPUT,
    STATUS_OK,
    SlipState,
    StepInfo,
    VehicleState,
    WheelCommand,
)


class SlipCompensationController:
    """The paper's linear slip-compensation law [I eqs 2, 3, 10–16].

    Per step, with l_e, θ_d from the path projection, θ_e = θ0 − θ_d and v0 the signed vehicle
    speed:

    - u_p = −k1 v0 l_e − k2 |v0| θ_e − k3 |v0| θ̇_e (front wheels) [I eq 2],
    - u_β = k4 β0 − k5 |v0| θ_e − k6 |v0| θ̇_e (rear wheels) [I eq 3],
    - δ_i by [I eq 10] with θ̇_d = u_p or u_β, wrapped and clipped to the steering limit,
    - ω_i = |v_i| cos β_i / r_s [I eqs 12–14], then ω̂_i = ω_i / (1 − (s_ref − s_i)) [I eq 16].

    θ̇_e is the backward difference (θ_e,k − θ_e,k−1)/(t_k − t_k−1) of the wrapped error; it is 0
    on the first step after construction or :meth:`reset`, and when time does not advance.

    The wheel radius in [I eq 12] is the shearing radius r_s of the slip definition: a wheel that
    turns at v / r_s moves at v when its slip is zero (for the paper's 5 mm paddles and λ_s = 1/2
    this is 5 % below v / r).

    Parameters
    ----------
    rover
        The rover.
    gains
        Gains and set-points (:meth:`PaperGains.table1` for the paper's values).
    slip_regulation
        ``"paper"`` for [I eq 16]; ``"speed"`` for the speed-compensating variant
        ω = v_ix / (r_s (1 − s_i)) (not the paper's law; docs/design.md §7).

    Inside :meth:`step` nothing raises: a non-finite state or slip gives a stop command with the
    steering held (status ``"invalid_input"``); invalid slip estimates (``valid=False``) are
    replaced by zero slip, so the law degrades to plain path following.
    """

    def __init__(self, rover: RoverParams, gains: PaperGains | None = None,
                 slip_regulation: Literal["paper", "speed"] = "paper") -> None:
        if slip_regulation not in ("paper", "speed"):
            raise ConfigError(f"SlipCompensationController.slip_regulation = {slip_regulation!r}: "
                              "must be 'paper' or 'speed'")
        self.rover = rover
        self.gains = gains if gains is not None else PaperGains.table1()
        self.slip_regulation = slip_regulation
        self._offsets = rover_wheel_offsets(rover)
        self._r_s = rover.wheel.shearing_radius_m
        self.reset()

    def reset(self) -> None:
        self._prev_theta_e: float | None = None
        self._prev_t: float | None = None
        self._last_steer = np.zeros(4)

    def turn_rates(self, state: VehicleState, slip: SlipState, path: Path,
                   t_s: float) -> tuple[float, float]:
        """(u_p, u_β) [rad/s] for the current state; updates the θ̇_e memory."""
        return self._turn_rates(state, slip, path.project(state.x_m, state.y_m), t_s)

    def _turn_rates(self, state: VehicleState, slip: SlipState, pp: PathPoint,
                    t_s: float) -> tuple[float, float]:
        g = self.gains
        theta_e = float(wrap_angle(state.yaw_rad - pp.theta_d_rad))
        theta_e_dot = 0.0
        if self._prev_theta_e is not None and self._prev_t is not None and t_s > self._prev_t:
            theta_e_dot = float(wrap_angle(theta_e - self._prev_theta_e)) / (t_s - self._prev_t)
        self._prev_theta_e, self._prev_t = theta_e, t_s
        v0 = state.speed_mps
        u_p = -g.k1 * v0 * pp.l_e_m - g.k2 * abs(v0) * theta_e - g.k3 * abs(v0) * theta_e_dot
        u_b = (g.k4 * slip.vehicle_slip_angle_rad - g.k5 * abs(v0) * theta_e
               - g.k6 * abs(v0) * theta_e_dot)
        return u_p, u_b

    def step(self, state: VehicleState, slip: SlipState, path: Path,
             t_s: float) -> tuple[WheelCommand, StepInfo]:
        t0 = time.perf_counter()
        if not (state.is_finite() and math.isfinite(t_s)):
            return (WheelCommand.stop(self._last_steer),
                    StepInfo(STATUS_INVALID_INPUT, True, time.perf_counter() - t0,
                             "non-finite vehicle state or time"))
        message = ""
        if not slip.valid or not slip.is_finite():
            message = f"slip estimate unusable ({slip.reason or 'non-finite'}); zero slip assumed"
            slip = SlipState.zero()
        g = self.gains
        pp = path.project(state.x_m, state.y_m)
        u_p, u_b = self._turn_rates(state, slip, pp, t_s)
        theta_dot_d = np.where(FRONT, u_p, u_b)
        beta = np.asarray(slip.slip_angle_rad)
        steer = paper_steering(g.v_d_mps, pp.theta_d_rad, state.yaw_rad, theta_dot_d, beta,
                               self._offsets)
        lim = self.rover.steer_limit_rad
        steer = np.clip(steer, -lim, lim)
        omega = paper_wheel_rate(g.v_d_mps, pp.theta_d_rad, state.yaw_rad, theta_dot_d, beta,
                                 self._offsets, self._r_s)
        if self.slip_regulation == "paper":
            omega = slip_regulated_rate(omega, np.asarray(slip.slip_ratio), g.s_ref)
        else:
            omega = speed_compensating_rate(omega * self._r_s, np.asarray(slip.slip_ratio),
                                            self._r_s)
        omega = np.clip(omega, -self.rover.omega_limit_radps, self.rover.omega_limit_radps)
        self._last_steer = steer
        status = STATUS_OK
        return WheelCommand(steer, omega), StepInfo(status, False, time.perf_counter() - t0,
                                                    message)
