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
    SLIP_REGULATION_MIN_DIVISOR,
    paper_steering,
    paper_wheel_rate,
    rover_wheel_offsets,
    slip_regulated_rate,
    slip_regulation_bounded,
    speed_compensating_rate,
    wrap_angle,
)
from slipctl.params import PaperGains, RoverParams
from slipctl.path import Path, PathPoint
from slipctl.types import (
    STATUS_DEGRADED,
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
    - ω_i = |v_i| cos β_i / r_s [I eqs 12–14], then ω̂_i = ω_i / (1 − (s_ref − s_i)) [I eq 16]
      with the divisor bounded below by
      :data:`~slipctl.kinematics.SLIP_REGULATION_MIN_DIVISOR` (0.5) and the slip clipped to
      [−1, 1], then clipped to the wheel-rate limit.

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

    Inside :meth:`step` nothing raises. A non-finite state gives a stop command with the
    steering held (status ``"invalid_input"``, ``fallback=True``). Status ``"degraded"`` (the
    law's own command, ``fallback=False``, the reason in ``message``) when the slip estimate is
    unusable (``valid=False`` or non-finite: it is replaced by zero slip, so the law becomes
    plain path following) or when the slip regulation [I eq 16] had to be bounded (a wheel
    skidding at s_i < s_ref − 0.5, or a slip outside [−1, 1]).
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
        notes = []
        if not slip.valid or not slip.is_finite():
            notes.append(f"slip estimate unusable ({slip.reason or 'non-finite'}); "
                         "zero slip assumed")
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
        s = np.asarray(slip.slip_ratio)
        lim = self.rover.omega_limit_radps
        if self.slip_regulation == "paper":
            bounded = slip_regulation_bounded(s, g.s_ref)
            if bounded.any():
                wheels = ", ".join(str(i + 1) for i in np.flatnonzero(bounded))
                slips = ", ".join(f"{v:.2f}" for v in s[bounded])
                notes.append(f"slip regulation [I eq 16] bounded on wheel {wheels} (slip "
                             f"{slips}; divisor floor {SLIP_REGULATION_MIN_DIVISOR:g})")
            omega = slip_regulated_rate(omega, s, g.s_ref, lim)
        else:
            omega = speed_compensating_rate(omega * self._r_s, s, self._r_s)
        omega = np.clip(omega, -lim, lim)
        self._last_steer = steer
        status = STATUS_DEGRADED if notes else STATUS_OK
        return WheelCommand(steer, omega), StepInfo(status, False, time.perf_counter() - t0,
                                                    "; ".join(notes))
