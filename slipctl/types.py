"""The values that cross the controller and estimator interfaces.

Rover software constructs these directly; the simulator and the estimators produce them. Wheel
arrays always have four entries in the wheel order of docs/design.md §3: 1 front-left, 2 rear-left,
3 rear-right, 4 front-right. Constructors check shapes (a caller error raises
:class:`slipctl.errors.ShapeError`) but accept NaN: a controller that receives NaN answers with a
safe command rather than an exception. An integer too large for a float becomes ±inf, for the
same reason (docs/design.md §3.6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from slipctl.errors import ShapeError

N_WHEELS = 4


def wheel_array(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a read-only float array of shape (4,), or raise :class:`ShapeError`.

    A scalar is broadcast to all four wheels.
    """
    if value is None or isinstance(value, (bool, np.bool_, str, bytes)):
        raise ShapeError(f"{name} must be 4 numbers (one per wheel), got {value!r}")
    try:
        arr = _float_array(value)
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be 4 numbers (one per wheel), got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(N_WHEELS, float(arr))
    if arr.shape != (N_WHEELS,):
        raise ShapeError(f"{name} must have shape (4,) (one per wheel), got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


def _as_float(value: Any) -> float:
    """``float(value)``, with an integer beyond the float range (of 400 digits, say) as ±inf
    instead of an ``OverflowError``: it is a value, not a type, and the code that uses it
    answers it like any other non-finite value (docs/design.md §3.6)."""
    try:
        return float(value)
    except OverflowError:
        if isinstance(value, (int, np.integer)):
            return math.inf if value > 0 else -math.inf
        raise ValueError(f"{value!r} is not a number") from None


def _float_array(value: Any) -> np.ndarray:
    """``np.array(value, dtype=float)``, with numbers beyond the float range as ±inf
    (:func:`_as_float`). Raises TypeError or ValueError for what is not numbers."""
    try:
        return np.array(value, dtype=float)
    except OverflowError:
        items = np.array(value, dtype=object)
        return np.array([_as_float(v) for v in items.ravel()], dtype=float).reshape(items.shape)


def _float(name: str, value: Any) -> float:
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ShapeError(f"{name} must be a number, got {value!r}")
    try:
        return _as_float(value)
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be a number, got {value!r}") from None


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Pose in the world frame and body-frame twist of the rover, with what an estimator knows.

    The first six fields are what every source gives; the optional ones are filled by sources
    that have them (an estimator with steering encoders and an IMU, the simulator's truth) and
    stay ``None`` otherwise, so callers that only know a pose and a twist keep working.

    Parameters
    ----------
    x_m, y_m
        Position of the centre of gravity, horizontal projection [m].
    yaw_rad
        Heading θ0: yaw of the body x axis [rad].
    vx_mps, vy_mps
        Body-frame velocity (x forward, y left) [m/s].
    yaw_rate_radps
        Yaw rate about the body z axis [rad/s].
    steer_rad
        Measured steering angles δ_i, shape (4,) [rad], or ``None`` when not measured.
    roll_rad, pitch_rad
        Attitude: roll (left side up positive) and pitch (nose up positive) [rad], or ``None``.
    cov
        Covariance of (x, y, yaw, v_x, v_y, yaw rate), shape (6, 6), or ``None``.
    steer_zero_rad
        Steering zero errors o_i, shape (4,) [rad], or ``None`` when unknown: where each wheel
        points once its servo has settled on a commanded angle, less that angle (trim,
        alignment). Controllers take it off the angles they command (docs/design.md §7.4).
    """

    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    steer_rad: np.ndarray | None = None
    roll_rad: float | None = None
    pitch_rad: float | None = None
    cov: np.ndarray | None = None
    steer_zero_rad: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps"):
            object.__setattr__(self, name, _float(f"VehicleState.{name}", getattr(self, name)))
        for name in ("steer_rad", "steer_zero_rad"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name,
                                   wheel_array(f"VehicleState.{name}", getattr(self, name)))
        for name in ("roll_rad", "pitch_rad"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _float(f"VehicleState.{name}", getattr(self, name)))
        if self.cov is not None:
            cov = _float_array(self.cov)
            if cov.shape != (6, 6):
                raise ShapeError(f"VehicleState.cov must have shape (6, 6), got {cov.shape}")
            cov.setflags(write=False)
            object.__setattr__(self, "cov", cov)

    def is_finite(self) -> bool:
        """True if every pose and twist field is finite (the optional fields are not checked)."""
        return all(math.isfinite(v) for v in (self.x_m, self.y_m, self.yaw_rad, self.vx_mps,
                                               self.vy_mps, self.yaw_rate_radps))

    @property
    def speed_mps(self) -> float:
        """Signed speed: |v| with the sign of v_x (negative when reversing) [m/s]."""
        s = math.hypot(self.vx_mps, self.vy_mps)
        return s if self.vx_mps >= 0 else -s


@dataclass(frozen=True, slots=True)
class SlipState:
    """Slip of the four wheels and of the vehicle body.

    Parameters
    ----------
    slip_ratio
        Longitudinal slip ratio s_i of each wheel [I eq 15], shape (4,).
    slip_angle_rad
        Wheel slip angle β_i = atan(v_iy / v_ix) in the wheel frame [I eq 4], shape (4,) [rad].
    vehicle_slip_angle_rad
        Vehicle slip angle β0 = atan(v_y / v_x) in the body frame [I eq 1] [rad].
    cov
        Optional covariance of (s_1..s_4, β_1..β_4, β0), shape (9, 9).
    valid
        False when the source could not produce an estimate; ``reason`` says why.
    reason
        Empty when valid; otherwise a short explanation.
    wheel_valid
        Optional per-wheel validity, shape (4,) of bool: False for a wheel whose slip the
        source cannot tell (stopped, or too uncertain); ``None`` when the source does not say
        (then ``valid`` covers all wheels).
    """

    slip_ratio: np.ndarray
    slip_angle_rad: np.ndarray
    vehicle_slip_angle_rad: float
    cov: np.ndarray | None = None
    valid: bool = True
    reason: str = ""
    wheel_valid: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "slip_ratio", wheel_array("SlipState.slip_ratio", self.slip_ratio))
        object.__setattr__(self, "slip_angle_rad",
                           wheel_array("SlipState.slip_angle_rad", self.slip_angle_rad))
        object.__setattr__(self, "vehicle_slip_angle_rad",
                           _float("SlipState.vehicle_slip_angle_rad", self.vehicle_slip_angle_rad))
        if self.cov is not None:
            cov = _float_array(self.cov)
            if cov.shape != (2 * N_WHEELS + 1, 2 * N_WHEELS + 1):
                raise ShapeError(f"SlipState.cov must have shape (9, 9), got {cov.shape}")
            cov.setflags(write=False)
            object.__setattr__(self, "cov", cov)
        if not isinstance(self.valid, (bool, np.bool_)):
            raise ShapeError(f"SlipState.valid must be True or False, got {self.valid!r}")
        object.__setattr__(self, "valid", bool(self.valid))
        if not isinstance(self.reason, str):
            raise ShapeError(f"SlipState.reason must be a string, got {self.reason!r}")
        if self.wheel_valid is not None:
            wv = np.array(self.wheel_valid, dtype=bool)
            if wv.shape != (N_WHEELS,):
                raise ShapeError(f"SlipState.wheel_valid must have shape (4,), got {wv.shape}")
            wv.setflags(write=False)
            object.__setattr__(self, "wheel_valid", wv)

    @classmethod
    def zero(cls) -> SlipState:
        """No slip on any wheel and no vehicle sideslip."""
        return cls(np.zeros(N_WHEELS), np.zeros(N_WHEELS), 0.0)

    def is_finite(self) -> bool:
        """True if all slips are finite."""
        return bool(np.all(np.isfinite(self.slip_ratio)) and np.all(np.isfinite(self.slip_angle_rad))
                    and math.isfinite(self.vehicle_slip_angle_rad))


@dataclass(frozen=True, slots=True)
class WheelCommand:
    """Steering angles and wheel rates for the four wheels.

    Parameters
    ----------
    steer_rad
        Steering angle δ_i of each wheel relative to the body x axis, positive to the left [rad].
    omega_radps
        Wheel angular velocity ω_i [rad/s].
    """

    steer_rad: np.ndarray
    omega_radps: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "steer_rad", wheel_array("WheelCommand.steer_rad", self.steer_rad))
        object.__setattr__(self, "omega_radps",
                           wheel_array("WheelCommand.omega_radps", self.omega_radps))

    @classmethod
    def stop(cls, steer_rad: Any = 0.0) -> WheelCommand:
        """All wheels stopped, steering held at ``steer_rad``."""
        return cls(steer_rad, np.zeros(N_WHEELS))

    def is_finite(self) -> bool:
        """True if all entries are finite."""
        return bool(np.all(np.isfinite(self.steer_rad)) and np.all(np.isfinite(self.omega_radps)))


# StepInfo.status values. docs/design.md §14 has the table of what each one means, which
# command comes with it and which controllers return it.
STATUS_OK = "ok"
STATUS_PATH_END = "path_end"
STATUS_INVALID_INPUT = "invalid_input"
STATUS_DEGRADED = "degraded"
STATUS_FALLBACK = "fallback"
STATUS_SLIP_CHECK = "slip_check"
STATUS_SOLVER_FAILED = "solver_failed"
STATUS_TIME_BUDGET = "time_budget_exceeded"
STATUS_CONTROLLER_FAULT = "controller_fault"

#: Every status a controller or the safety supervisor may return.
STATUSES: tuple[str, ...] = (STATUS_OK, STATUS_PATH_END, STATUS_INVALID_INPUT, STATUS_DEGRADED,
                             STATUS_FALLBACK, STATUS_SLIP_CHECK, STATUS_SOLVER_FAILED,
                             STATUS_TIME_BUDGET, STATUS_CONTROLLER_FAULT)

#: The statuses that come with a stop command (all wheel rates 0, steering held).
STOP_STATUSES: frozenset[str] = frozenset({STATUS_PATH_END, STATUS_INVALID_INPUT,
                                           STATUS_SLIP_CHECK, STATUS_CONTROLLER_FAULT})


@dataclass(frozen=True, slots=True)
class SupervisorReport:
    """What the safety supervisor saw and decided in one step (docs/design.md §14).

    Attributes
    ----------
    action
        ``"pass"``: the wrapped controller's command went out (possibly clamped to the rover's
        limits, see ``clamped``); ``"stop"``: the supervisor sent a stop command.
    latched
        True while a stop is latched (until ``resume()`` or ``reset()``).
    trigger
        Empty, or which check latched the stop: ``"slip_high"``, ``"slip_invalid"``,
        ``"distance_error"``, ``"tipping"``, ``"stalled"`` or ``"controller_fault"``; it stays
        set while latched.
    reason
        Human-readable explanation of the latch, with the values that tripped it.
    inner_status
        Status returned by the wrapped controller in this step; empty if it was not called.
    slip
        The monitored slip ratio of this step's estimate (mean or largest of the four wheels)
        [-]; NaN when the estimate is unusable.
    slip_window_mean
        Mean of the monitored slip over the usable estimates of the last ``slip_window_s``
        [-]; NaN until the supervisor has seen a whole window.
    slip_invalid_s
        For how long the slip estimates have been unusable [s].
    distance_error_m
        |l_e| of the estimated position against the path [m]; NaN if not known.
    tip_margin_rad
        Smallest angle by which the estimated attitude may still tilt before the rover tips
        statically [rad]; NaN when the attitude is not estimated.
    moved_m
        How far the estimated position moved over the last ``stall_window_s`` of driving [m];
        NaN until the wheels have been driven for a whole window.
    commanded_m
        How far the commands of that window would have moved the rover without slip [m]
        (shearing radius times the mean commanded wheel rate, integrated); NaN like ``moved_m``.
    clamped
        True if the wrapped controller's command exceeded the rover's steering or wheel-rate
        limits and was clamped to them.
    """

    action: str
    latched: bool
    trigger: str
    reason: str
    inner_status: str
    slip: float
    slip_window_mean: float
    slip_invalid_s: float
    distance_error_m: float
    tip_margin_rad: float
    moved_m: float = math.nan
    commanded_m: float = math.nan
    clamped: bool = False


@dataclass(frozen=True, slots=True)
class StepInfo:
    """What a controller step did.

    Parameters
    ----------
    status
        One of :data:`STATUSES`; docs/design.md §14 says what each one means. In short:
        ``"ok"`` the controller's own command from usable inputs; ``"degraded"`` its own command
        under a limitation named in ``message`` (a substituted slip estimate, a bounded slip
        regulation); ``"path_end"`` a stop at the end of the path; ``"invalid_input"`` a stop
        because the state, time or path was unusable; ``"fallback"``, ``"solver_failed"``,
        ``"time_budget_exceeded"`` a backup law's command; ``"slip_check"`` a latched stop of
        the safety supervisor; ``"controller_fault"`` a stop because a controller raised or
        produced an unusable command.
    fallback
        True if the command is not the controller's own answer (a stop for bad input or a
        fault, a backup law's command, a supervisor stop).
    solve_time_s
        Wall-clock time of the step [s].
    message
        Human-readable detail (empty when all is well).
    supervisor
        What the safety supervisor saw and decided, when one wrapped the controller; else None.
    """

    status: str
    fallback: bool
    solve_time_s: float
    message: str = ""
    supervisor: SupervisorReport | None = None
