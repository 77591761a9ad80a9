"""The checks every controller applies to its inputs before using them (docs/design.md §14).

One place decides what a usable state, time, path and slip estimate is, so that every
controller and the safety supervisor answer the same input with the same status:

- a state, time or path that cannot be used gives a stop command with status ``invalid_input``;
- a slip estimate that cannot be used is replaced by zero slip, status ``degraded``;
- a state at or beyond the end of the path gives a stop command with status ``path_end``.

Nothing here raises for a value; constructor arguments are checked by :func:`check_rover` and
friends, which raise :class:`~slipctl.errors.ConfigError`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from slipctl.errors import ConfigError
from slipctl.params import RoverParams
from slipctl.path import PathPoint
from slipctl.types import (
    N_WHEELS,
    STATUS_INVALID_INPUT,
    STATUS_PATH_END,
    SlipState,
    VehicleState,
)

#: Largest |x|, |y| of a usable state [m]. Beyond this the state is out of range (and the
#: path-error products of the paper's law could overflow).
MAX_ABS_POSITION_M = 1.0e7
#: Largest |v_x|, |v_y| of a usable state [m/s]: far above any rover's speed.
MAX_ABS_SPEED_MPS = 100.0
#: Largest |yaw rate| of a usable state [rad/s].
MAX_ABS_YAW_RATE_RADPS = 100.0
#: Largest |yaw| of a usable state [rad] (a heading may be unwrapped, but not without bound).
MAX_ABS_YAW_RAD = 1.0e6

#: Domain of a slip estimate: |s_i| ≤ 1 [I eq 15] and |β_i|, |β0| ≤ π/2 (atan [I eqs 1, 4]).
MAX_ABS_SLIP_RATIO = 1.0
MAX_ABS_SLIP_ANGLE_RAD = math.pi / 2


def check_rover(owner: str, rover: Any) -> RoverParams:
    """``rover`` if it is a :class:`RoverParams`, else raise :class:`ConfigError`."""
    if not isinstance(rover, RoverParams):
        raise ConfigError(f"{owner}.rover = {rover!r} must be a RoverParams")
    return rover


def state_problem(state: Any, t_s: Any) -> str:
    """Why ``state`` and ``t_s`` cannot be used, or "" if they can.

    Usable: a :class:`VehicleState` whose pose and twist are finite and inside the ranges
    :data:`MAX_ABS_POSITION_M`, :data:`MAX_ABS_SPEED_MPS`, :data:`MAX_ABS_YAW_RATE_RADPS`,
    :data:`MAX_ABS_YAW_RAD`, and a time that is a finite real number: one whose conversion to a
    float is finite (an integer too large for a float is not). The optional fields (steering,
    attitude, covariance) are not judged here.
    """
    if not isinstance(state, VehicleState):
        return f"state is not a VehicleState (got {type(state).__name__})"
    if isinstance(t_s, (bool, np.bool_)) or not isinstance(t_s, (int, float, np.integer, np.floating)):
        return f"time is not a number (got {type(t_s).__name__})"
    try:
        t = float(t_s)
    except (OverflowError, TypeError, ValueError):  # an integer beyond the float range
        return "time is not a finite number (beyond the float range)"
    if not math.isfinite(t):
        return f"time is not a finite number ({t_s!r})"
    if not state.is_finite():
        return "non-finite vehicle state"
    if max(abs(state.x_m), abs(state.y_m)) > MAX_ABS_POSITION_M:
        return f"position beyond ±{MAX_ABS_POSITION_M:g} m"
    if max(abs(state.vx_mps), abs(state.vy_mps)) > MAX_ABS_SPEED_MPS:
        return f"speed beyond ±{MAX_ABS_SPEED_MPS:g} m/s"
    if abs(state.yaw_rate_radps) > MAX_ABS_YAW_RATE_RADPS:
        return f"yaw rate beyond ±{MAX_ABS_YAW_RATE_RADPS:g} rad/s"
    if abs(state.yaw_rad) > MAX_ABS_YAW_RAD:
        return f"heading beyond ±{MAX_ABS_YAW_RAD:g} rad"
    return ""


def path_problem(path: Any) -> str:
    """Why ``path`` cannot be used as a :class:`~slipctl.path.Path`, or "" if it can."""
    if not (callable(getattr(path, "project", None)) and callable(getattr(path, "point_at", None))):
        return f"path has no project/point_at (got {type(path).__name__})"
    try:
        length = float(path.length_m)
    except Exception:  # noqa: BLE001 - any failure means the path is unusable
        return "path has no numeric length_m"
    if not (math.isfinite(length) and length > 0.0):
        return f"path length {length!r} is not a positive finite number"
    return ""


def project(path: Any, state: VehicleState) -> tuple[PathPoint | None, str]:
    """The projection of the state's position on the path, or (None, why) if it is unusable."""
    try:
        pp = path.project(state.x_m, state.y_m)
        vals = (pp.l_e_m, pp.theta_d_rad, pp.curvature_1pm, pp.progress_m)
        finite = all(math.isfinite(float(v)) for v in vals)
    except Exception as exc:  # noqa: BLE001 - a path that fails is an unusable input
        return None, f"path projection failed ({type(exc).__name__})"
    if not finite:
        return None, "path projection is not finite"
    return pp, ""


def at_path_end(pp: PathPoint, path: Any) -> bool:
    """True when the projected progress has reached the path's length."""
    return float(pp.progress_m) >= float(path.length_m)


#: The message of a stop at the end of the path.
PATH_END_MESSAGE = "end of the path reached"


def screen(state: Any, path: Any, t_s: Any) -> tuple[PathPoint | None, str, str]:
    """The checks that come first in every controller's step: (pp, stop, why).

    ``stop`` is "" when the controller goes on with the projection ``pp``;
    ``STATUS_INVALID_INPUT`` (``pp`` None) when the state, time or path cannot be used, with
    ``why``; ``STATUS_PATH_END`` when the state is at or beyond the end of the path.
    """
    why = state_problem(state, t_s) or path_problem(path)
    pp = None
    if not why:
        pp, why = project(path, state)
    if why or pp is None:
        return None, STATUS_INVALID_INPUT, why
    if at_path_end(pp, path):
        return pp, STATUS_PATH_END, PATH_END_MESSAGE
    return pp, "", ""


def slip_problem(slip: Any) -> str:
    """Why the slip estimate cannot be used, or "" if it can.

    Usable: a :class:`SlipState` with ``valid=True`` whose values are finite and inside their
    domain, |s_i| ≤ 1 and |β_i|, |β0| ≤ π/2.
    """
    if not isinstance(slip, SlipState):
        return f"no slip estimate (got {type(slip).__name__})"
    if not slip.valid:
        return f"slip estimate invalid ({slip.reason or 'no reason given'})"
    if not slip.is_finite():
        return "slip estimate not finite"
    s, b = np.asarray(slip.slip_ratio), np.asarray(slip.slip_angle_rad)
    if np.any(np.abs(s) > MAX_ABS_SLIP_RATIO):
        return "slip ratio outside [-1, 1]"
    if (np.any(np.abs(b) > MAX_ABS_SLIP_ANGLE_RAD)
            or abs(slip.vehicle_slip_angle_rad) > MAX_ABS_SLIP_ANGLE_RAD):
        return "slip angle outside [-pi/2, pi/2]"
    return ""


def held_steering(last_steer: np.ndarray) -> np.ndarray:
    """The steering to hold in a stop command: the last finite command (0 where unknown)."""
    last = np.asarray(last_steer, dtype=float).reshape(N_WHEELS)
    return np.where(np.isfinite(last), last, 0.0)


#: Largest steering zero error a controller takes off its commands [rad]. Servo trim and
#: alignment errors are a degree or two; an estimate beyond this is not trusted further.
MAX_STEER_TRIM_RAD = math.radians(5.0)


def steer_trim(state: VehicleState) -> np.ndarray:
    """The steering zero errors to take off the commanded angles (docs/design.md §7.4).

    The state's ``steer_zero_rad`` (a (4,) array, :class:`VehicleState` checks its shape) where
    it is finite, clipped to ±:data:`MAX_STEER_TRIM_RAD`; 0 for a wheel whose value is not
    finite, and for every wheel when the state carries none.
    """
    zero = state.steer_zero_rad
    if zero is None:
        return np.zeros(N_WHEELS)
    return np.clip(np.where(np.isfinite(zero), zero, 0.0), -MAX_STEER_TRIM_RAD,
                   MAX_STEER_TRIM_RAD)


def trimmed_steering(steer_rad: np.ndarray, state: VehicleState,
                     limit_rad: float) -> np.ndarray:
    """The angles to command for wheels that should point at ``steer_rad``: less their zero
    errors (:func:`steer_trim`), within ±``limit_rad``."""
    return np.clip(np.asarray(steer_rad, dtype=float) - steer_trim(state), -limit_rad, limit_rad)
