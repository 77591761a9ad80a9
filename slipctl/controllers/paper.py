"""The slip-compensation path-following law of Ishigami, Nagatani and Yoshida [I].

Front wheels follow the path with u_p [I eq 2], rear wheels cancel the vehicle's sideslip with
u_β [I eq 3] ([I eq 11] assigns them); steering by [I eq 10] with the sign correction of
docs/design.md §7, wheel rates by [I eqs 12–14] and slip regulation [I eq 16].
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np

from slipctl.controllers import _inputs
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
    STATUS_CONTROLLER_FAULT,
    STATUS_DEGRADED,
    STATUS_INVALID_INPUT,
    STATUS_OK,
    SlipState,
    StepInfo,
    VehicleState,
    WheelCommand,
)

#: Valid values of ``slip_angles``.
SLIP_ANGLE_SOURCES = ("per_wheel", "axle_mean")


def axle_mean(values: np.ndarray) -> np.ndarray:
    """Each wheel's value replaced by the mean over its axle (:data:`~slipctl.kinematics.FRONT`
    and the rear)."""
    v = np.asarray(values, dtype=float)
    return np.where(FRONT, v[FRONT].mean(), v[~FRONT].mean())


#: Shortest time step over which θ̇_e is differenced [s]; a smaller one counts as "time does
#: not advance" (θ̇_e = 0), which keeps the law's products finite.
MIN_DERIVATIVE_DT_S = 1e-6


class SlipCompensationController:
    """The paper's linear slip-compensation law [I eqs 2, 3, 10–16].

    Per step, with l_e, θ_d from the path projection, θ_e = θ0 − θ_d and v0 the signed vehicle
    speed:

    - u_p = −k1 v0 l_e − k2 |v0| θ_e − k3 |v0| θ̇_e (front wheels) [I eq 2],
    - u_β = k4 β0 − k5 |v0| θ_e − k6 |v0| θ̇_e (rear wheels) [I eq 3],
    - δ_i by [I eq 10] with θ̇_d = u_p or u_β, wrapped and clipped to the steering limit; the
      command is δ_i less the state's steering zero error o_i when it carries one
      (``VehicleState.steer_zero_rad``, docs/design.md §7.4),
    - ω_i = |v_i| cos β_i / r_s [I eqs 12–14], then ω̂_i = ω_i / (1 − (s_ref − s_i)) [I eq 16]
      with the divisor bounded below by
      :data:`~slipctl.kinematics.SLIP_REGULATION_MIN_DIVISOR` (0.5) and the slip clipped to
      [−1, 1], then clipped to the wheel-rate limit.

    θ̇_e is the backward difference (θ_e,k − θ_e,k−1)/(t_k − t_k−1) of the wrapped error; it is 0
    on the first step after construction or :meth:`reset`, and when time advances by less than
    :data:`MIN_DERIVATIVE_DT_S`.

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
    slip_angles
        ``"per_wheel"`` ([I eq 10]: each wheel steered against its own slip angle β_i) or
        ``"axle_mean"`` (each wheel against the mean slip angle of its axle; not the paper's
        law). Measured against the commanded steering, [I eq 10] makes each wheel's angle an
        integrator of its own direction error, and a left–right difference (a toe angle) that
        leaves the body's motion alone is never corrected; the axle mean leaves the toe to the
        desired velocities (docs/design.md §8.13).

    Inside :meth:`step` nothing raises (docs/design.md §14). A state, time or path that cannot
    be used (:mod:`slipctl.controllers._inputs`: not a :class:`VehicleState`, non-finite,
    outside the plausible range) gives a stop command with the steering held, status
    ``"invalid_input"``, ``fallback=True``. A state whose progress has reached the end of the
    path gives a stop command, status ``"path_end"``. Status ``"degraded"`` (the law's own
    command, ``fallback=False``, the reason in ``message``) when the slip estimate is unusable
    (``valid=False``, non-finite, |s_i| > 1, |β_i| or |β0| > π/2, or not a :class:`SlipState`:
    it is replaced by zero slip, so the law becomes plain path following) or when the slip
    regulation [I eq 16] had to be bounded (a wheel skidding at s_i < s_ref − 0.5). An exception
    inside the law, or a non-finite command, gives a stop with status ``"controller_fault"``.
    Every command has |δ_i| ≤ the steering limit and 0 ≤ ω_i ≤ the wheel-rate limit.
    """

    def __init__(self, rover: RoverParams, gains: PaperGains | None = None,
                 slip_regulation: Literal["paper", "speed"] = "paper",
                 slip_angles: Literal["per_wheel", "axle_mean"] = "per_wheel") -> None:
        if slip_regulation not in ("paper", "speed"):
            raise ConfigError(f"SlipCompensationController.slip_regulation = {slip_regulation!r}: "
                              "must be 'paper' or 'speed'")
        if slip_angles not in SLIP_ANGLE_SOURCES:
            raise ConfigError(f"SlipCompensationController.slip_angles = {slip_angles!r}: "
                              f"must be one of {SLIP_ANGLE_SOURCES}")
        if gains is not None and not isinstance(gains, PaperGains):
            raise ConfigError(f"SlipCompensationController.gains = {gains!r} must be a "
                              "PaperGains or None")
        self.rover = _inputs.check_rover("SlipCompensationController", rover)
        self.gains = gains if gains is not None else PaperGains.table1()
        self.slip_regulation = slip_regulation
        self.slip_angles = slip_angles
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
        if (self._prev_theta_e is not None and self._prev_t is not None
                and t_s - self._prev_t >= MIN_DERIVATIVE_DT_S):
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
        try:
            with np.errstate(all="ignore"):
                cmd, status, fallback, message = self._step(state, slip, path, t_s)
            if not cmd.is_finite():
                raise FloatingPointError("non-finite command")
        except Exception as exc:  # noqa: BLE001 - the control loop never raises
            cmd = WheelCommand.stop(_inputs.held_steering(self._last_steer))
            status, fallback = STATUS_CONTROLLER_FAULT, True
            message = f"the law failed: {type(exc).__name__}: {exc}"
        return cmd, StepInfo(status, fallback, time.perf_counter() - t0, message)

    def _step(self, state: VehicleState, slip: SlipState, path: Path,
              t_s: float) -> tuple[WheelCommand, str, bool, str]:
        pp, stop, why = _inputs.screen(state, path, t_s)
        if stop or pp is None:
            return (WheelCommand.stop(self._last_steer), stop, stop == STATUS_INVALID_INPUT,
                    why)
        t_s = float(t_s)
        notes = []
        why_slip = _inputs.slip_problem(slip)
        if why_slip:
            notes.append(f"{why_slip}; zero slip assumed")
            slip = SlipState.zero()
        g = self.gains
        u_p, u_b = self._turn_rates(state, slip, pp, t_s)
        theta_dot_d = np.where(FRONT, u_p, u_b)
        beta = np.asarray(slip.slip_angle_rad, dtype=float)
        if self.slip_angles == "axle_mean":
            beta = axle_mean(beta)
        steer = paper_steering(g.v_d_mps, pp.theta_d_rad, state.yaw_rad, theta_dot_d, beta,
                               self._offsets)
        lim = self.rover.steer_limit_rad
        steer = np.clip(steer, -lim, lim)
        # The wheels should point at `steer`; the servos are told that less their zero errors.
        steer_cmd = _inputs.trimmed_steering(steer, state, lim)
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
        omega = np.clip(omega, 0.0, lim)
        cmd = WheelCommand(steer_cmd, omega)
        if cmd.is_finite():
            self._last_steer = steer_cmd
        return cmd, (STATUS_DEGRADED if notes else STATUS_OK), False, "; ".join(notes)
