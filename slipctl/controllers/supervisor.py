"""A safety supervisor around any controller: the slip check and its companions (docs/design.md §14).

The Mars Exploration Rovers stop a drive when the slip they measure exceeds a limit (0.40 on
Opportunity after Purgatory Dune): a rover that keeps driving at high slip digs itself in.
:class:`SafetySupervisor` does the same for any :class:`~slipctl.controllers.base.Controller`
and adds three checks of the same kind. It latches a stop (all wheel rates 0, steering held)
with status ``slip_check`` when

- the monitored slip ratio of usable estimates, averaged over the last ``slip_window_s``, is
  above ``slip_limit`` (as the Mars rovers measure slip over a drive segment);
- the slip estimates stay unusable for ``invalid_slip_window_s`` of driving (standing still,
  when slip is undefined, does not count, nor do the first ``invalid_slip_grace_s`` of driving
  after a start or a resume, while an estimator learns the slips);
- the estimated distance to the path |l_e| exceeds ``max_distance_error_m``;
- the wheels have been driven for ``stall_window_s`` while the estimated position moved less
  than ``stall_distance_m``, or less than ``stall_fraction`` of the distance the commanded wheel
  rates would have covered without slip (a stalled or stuck rover, or motors that cannot turn
  the wheels as commanded, which need not show as slip);
- the estimated attitude comes within ``tip_margin_rad`` of the static tipping angle
  (:func:`slipctl.loads.tip_margin_rad`, from the rover's geometry and CG height);

and with status ``controller_fault`` when the wrapped controller raises or returns an unusable
command. The stop holds until :meth:`SafetySupervisor.resume` (or :meth:`~SafetySupervisor.reset`).
Every step's observations and decision are in ``StepInfo.supervisor``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from slipctl._validate import check_range
from slipctl.controllers import _inputs
from slipctl.controllers.base import Controller
from slipctl.errors import ConfigError
from slipctl.loads import attitude_tip_margin_rad
from slipctl.params import RoverParams
from slipctl.path import Path
from slipctl.types import (
    STATUS_CONTROLLER_FAULT,
    STATUS_INVALID_INPUT,
    STATUS_SLIP_CHECK,
    StepInfo,
    SupervisorReport,
    VehicleState,
    WheelCommand,
)

#: The checks that can latch a stop, in the order they are evaluated.
TRIGGERS = ("tipping", "distance_error", "slip_high", "slip_invalid", "stalled",
            "controller_fault")


@dataclass(frozen=True, slots=True, kw_only=True)
class SupervisorLimits:
    """Limits of :class:`SafetySupervisor`; ``None`` switches a check off.

    Parameters
    ----------
    slip_limit
        Slip ratio above which a usable estimate counts as excessive (the MER slip check's
        0.40) [-], in (0, 1].
    slip_window_s
        The window over which the slip is averaged [s], ≥ 0 (0: each step's estimate alone).
        The check acts once the supervisor has seen a whole window.
    slip_measure
        ``"mean"``: the mean of the four wheels' slip ratios (the rover's slip, as the MER
        check measures it from visual odometry); ``"max"``: the largest of them.
    invalid_slip_window_s
        How long the slip estimates may stay unusable while the wheels are driven before the
        stop [s], ≥ 0. Time standing still (the last command turned no wheel) does not count:
        slip is undefined then, and an estimator cannot be asked for it.
    invalid_slip_grace_s
        Driving time after a start (:meth:`SafetySupervisor.reset`) or a resume during which
        unusable estimates are not counted [s], ≥ 0 (default 0: none). An estimator needs some
        travel before it knows the slips: the slip EKF reports them unknown for the first
        4–5 s of the test bed's traverse, so without a grace a supervised EKF run stops there.
        A grace lets it drive on while the slip check is blind; the other checks act
        throughout (docs/design.md §14.3 has what that cost in the fault campaign).
    max_distance_error_m
        Largest tolerated |l_e| of the estimated position from the path [m], > 0.
    tip_margin_rad
        Stop when the estimated attitude comes within this angle of the static tipping angle
        [rad], in [0, π/2). The check needs ``VehicleState.roll_rad`` and ``pitch_rad``; while
        they are not estimated it cannot act (``SupervisorReport.tip_margin_rad`` is NaN).
    stall_window_s, stall_distance_m, stall_fraction
        Stop when, over the last ``stall_window_s`` [s] of driving (a command that turns a
        wheel), the estimated position moved less than ``stall_distance_m`` [m], > 0, or less
        than ``stall_fraction`` [-], in [0, 1), of the commanded travel: the shearing radius r_s
        times the mean commanded |ω_i|, integrated over the window (the distance the commands
        would cover at zero slip). Moving a fraction f of it is an apparent slip 1 − f of the
        commands; the default 0.4 (apparent slip 0.6, the episode's dig-in slip) lies above the
        slip limit, so where the wheels follow their commands the slip check acts first.
    """

    slip_limit: float | None = 0.40
    slip_window_s: float = 2.0
    slip_measure: Literal["mean", "max"] = "mean"
    invalid_slip_window_s: float | None = 2.0
    invalid_slip_grace_s: float = 0.0
    max_distance_error_m: float | None = 0.20
    tip_margin_rad: float | None = math.radians(10.0)
    stall_window_s: float | None = 3.0
    stall_distance_m: float = 0.02
    stall_fraction: float = 0.4

    def __post_init__(self) -> None:
        o = "SupervisorLimits"
        if self.slip_limit is not None:
            object.__setattr__(self, "slip_limit",
                               check_range(o, "slip_limit", self.slip_limit, 0.0, 1.0, lo_open=True))
        object.__setattr__(self, "slip_window_s",
                           check_range(o, "slip_window_s", self.slip_window_s, 0.0, None))
        if self.slip_measure not in ("mean", "max"):
            raise ConfigError(f"{o}.slip_measure = {self.slip_measure!r}: must be 'mean' or 'max'")
        if self.invalid_slip_window_s is not None:
            object.__setattr__(self, "invalid_slip_window_s",
                               check_range(o, "invalid_slip_window_s", self.invalid_slip_window_s,
                                           0.0, None))
        object.__setattr__(self, "invalid_slip_grace_s",
                           check_range(o, "invalid_slip_grace_s", self.invalid_slip_grace_s, 0.0,
                                       None))
        if self.max_distance_error_m is not None:
            object.__setattr__(self, "max_distance_error_m",
                               check_range(o, "max_distance_error_m", self.max_distance_error_m,
                                           0.0, None, lo_open=True))
        if self.tip_margin_rad is not None:
            object.__setattr__(self, "tip_margin_rad",
                               check_range(o, "tip_margin_rad", self.tip_margin_rad, 0.0,
                                           math.pi / 2, hi_open=True))
        if self.stall_window_s is not None:
            object.__setattr__(self, "stall_window_s",
                               check_range(o, "stall_window_s", self.stall_window_s, 0.0, None,
                                           lo_open=True))
        object.__setattr__(self, "stall_distance_m",
                           check_range(o, "stall_distance_m", self.stall_distance_m, 0.0, None,
                                       lo_open=True))
        object.__setattr__(self, "stall_fraction",
                           check_range(o, "stall_fraction", self.stall_fraction, 0.0, 1.0,
                                       hi_open=True))


class SafetySupervisor:
    """Wraps a controller and latches a stop when slip, path error or attitude is unsafe.

    Parameters
    ----------
    inner
        The controller whose commands are supervised (any
        :class:`~slipctl.controllers.base.Controller`).
    limits
        :class:`SupervisorLimits` (defaults when None).
    rover
        The rover whose geometry gives the tipping angle and whose limits bound the commands;
        by default ``inner.rover``.

    Each :meth:`step`:

    1. A state, time or path that cannot be used (the checks every controller applies,
       docs/design.md §14) gives a stop with status ``invalid_input``; nothing is latched and
       the wrapped controller is not called.
    2. The monitors are updated: the slip ratio of a usable estimate (mean or largest of the
       wheels) and its mean over the usable estimates of the last ``slip_window_s``, the time
       the estimates have been unusable while the wheels were driven, |l_e|, the tipping
       margin of the estimated attitude, and how far the estimated position moved over the
       last ``stall_window_s`` of driving against how far the commands would have taken it.
       Time is measured by ``t_s``; a step back in time adds nothing. An unusable estimate
       does not enter the slip's mean, and only a usable estimate ends the time unusable.
    3. If a stop is latched, or a check trips now (tipping, distance, slip, unusable slip,
       stall, in that order), the command is a stop (wheel rates 0, steering held at the last
       command sent), status ``slip_check``, ``fallback=True``, the reason in ``message``.
    4. Otherwise the wrapped controller runs. If it raises or returns something other than a
       finite :class:`~slipctl.types.WheelCommand` with a :class:`~slipctl.types.StepInfo`,
       a stop is latched with status ``controller_fault``. A command beyond the rover's
       steering or wheel-rate limits is clamped to them (``SupervisorReport.clamped``).
       The wrapped controller's command and status go out.

    The supervisor never raises inside :meth:`step`.
    """

    def __init__(self, inner: Controller, limits: SupervisorLimits | None = None, *,
                 rover: RoverParams | None = None) -> None:
        if not isinstance(inner, Controller):
            raise ConfigError(f"SafetySupervisor.inner = {inner!r} must be a Controller "
                              "(with step(state, slip, path, t_s) and reset())")
        if limits is not None and not isinstance(limits, SupervisorLimits):
            raise ConfigError(f"SafetySupervisor.limits = {limits!r} must be a SupervisorLimits "
                              "or None")
        if rover is None:
            rover = getattr(inner, "rover", None)
            if not isinstance(rover, RoverParams):
                raise ConfigError("SafetySupervisor.rover: the wrapped controller has no "
                                  "RoverParams 'rover'; pass rover=")
        self.inner = inner
        self.limits = limits if limits is not None else SupervisorLimits()
        self.rover = _inputs.check_rover("SafetySupervisor", rover)
        self._r_s = float(self.rover.wheel.shearing_radius_m)
        self.reset()

    # -- public -------------------------------------------------------------------------------

    @property
    def latched(self) -> bool:
        """True while a stop is latched."""
        return bool(self._trigger)

    @property
    def trigger(self) -> str:
        """The check that latched the stop ("" when none)."""
        return self._trigger

    def resume(self) -> None:
        """Release a latched stop: the explicit go-ahead after a ``slip_check`` or fault.

        Clears the latch and the slip timers and resets the wrapped controller (its memories
        are stale after the stop); the commanded steering is kept.
        """
        self._trigger = ""
        self._reason = ""
        self._status = ""
        self._clear_monitors()
        self.inner.reset()

    def reset(self) -> None:
        """Start afresh (a new run): no latch, no timers, the wrapped controller reset."""
        self._last_steer = np.zeros(4)
        self._last_omega = np.zeros(4)
        self._trigger = ""
        self._reason = ""
        self._status = ""
        self._clear_monitors()
        self.inner.reset()

    def step(self, state: VehicleState, slip: Any, path: Path,
             t_s: float) -> tuple[WheelCommand, StepInfo]:
        t0 = time.perf_counter()
        try:
            return self._step(state, slip, path, t_s, t0)
        except Exception as exc:  # noqa: BLE001 - a supervisor that raises protects nothing
            self._latch("controller_fault", STATUS_CONTROLLER_FAULT,
                        f"supervisor failed: {type(exc).__name__}: {exc}")
            return self._stop(t0, self._report("stop", ""))

    # -- internals ----------------------------------------------------------------------------

    def _clear_monitors(self) -> None:
        self._t_prev: float | None = None
        self._t_first: float | None = None  # first step since reset/resume
        self._recent: deque[tuple[float, float]] = deque()  # (t, slip) of usable estimates
        self._window_mean = math.nan
        self._invalid = False       # the estimates have been unusable since ...
        self._slip_invalid_s = 0.0  # ... this long
        self._driving_s = 0.0       # time the wheels have been driven since reset/resume
        self._slip = math.nan
        self._distance = math.nan
        self._tip_margin = math.nan
        # (t, x, y, commanded travel since driving started) while driving
        self._driven: deque[tuple[float, float, float, float]] = deque()
        self._moved = math.nan
        self._commanded = math.nan

    def _latch(self, trigger: str, status: str, reason: str) -> None:
        if not self._trigger:
            self._trigger, self._status, self._reason = trigger, status, reason

    def _report(self, action: str, inner_status: str, clamped: bool = False) -> SupervisorReport:
        return SupervisorReport(action=action, latched=self.latched, trigger=self._trigger,
                                reason=self._reason, inner_status=inner_status, slip=self._slip,
                                slip_window_mean=self._window_mean,
                                slip_invalid_s=self._slip_invalid_s,
                                distance_error_m=self._distance, tip_margin_rad=self._tip_margin,
                                moved_m=self._moved, commanded_m=self._commanded,
                                clamped=clamped)

    def _stop(self, t0: float, report: SupervisorReport, status: str | None = None,
              message: str | None = None) -> tuple[WheelCommand, StepInfo]:
        cmd = WheelCommand.stop(_inputs.held_steering(self._last_steer))
        self._last_omega = np.zeros(4)
        return cmd, StepInfo(status or self._status, True, time.perf_counter() - t0,
                             message if message is not None else self._reason, report)

    def _monitor(self, state: VehicleState, slip: Any, path: Path, t_s: float) -> None:
        lim = self.limits
        dt = 0.0 if self._t_prev is None else max(0.0, t_s - self._t_prev)
        t = t_s if self._t_prev is None else max(self._t_prev, t_s)
        self._t_prev = t
        if self._t_first is None:
            self._t_first = t
        # Slip is undefined while the wheels stand still (no command turned them over the last
        # dt): only time spent driving, past the start's grace, counts as time without a usable
        # estimate.
        driving = bool(np.any(self._last_omega != 0.0))
        if driving:
            self._driving_s += dt
        counted = dt if driving and self._driving_s > lim.invalid_slip_grace_s + 1e-9 else 0.0
        if _inputs.slip_problem(slip):
            self._slip = math.nan
            self._slip_invalid_s = self._slip_invalid_s + counted if self._invalid else 0.0
            self._invalid = True
        else:
            s = np.asarray(slip.slip_ratio, dtype=float)
            self._slip = float(np.mean(s) if lim.slip_measure == "mean" else np.max(s))
            self._invalid, self._slip_invalid_s = False, 0.0
            self._recent.append((t, self._slip))
        # The usable estimates of the last window [t − W, t]; their mean once a whole window
        # has passed since the supervisor started watching.
        w = lim.slip_window_s
        while self._recent and self._recent[0][0] < t - w - 1e-9:
            self._recent.popleft()
        covered = t - self._t_first >= w - 1e-9
        self._window_mean = (float(np.mean([v for _, v in self._recent]))
                             if covered and self._recent else math.nan)
        pp, _ = _inputs.project(path, state)
        self._distance = abs(float(pp.l_e_m)) if pp is not None else math.nan
        self._tip_margin = attitude_tip_margin_rad(self.rover, state.roll_rad, state.pitch_rad)
        # Where the rover was while the last commands drove its wheels: the latest sample at or
        # before t − window is kept as the oldest.
        # The commanded travel adds r_s · mean|ω_i| of the command that drove over the last dt.
        self._moved = self._commanded = math.nan
        if lim.stall_window_s is not None and np.any(self._last_omega != 0.0):
            travel = (self._driven[-1][3] if self._driven else 0.0) + dt * self._r_s * float(
                np.mean(np.abs(self._last_omega)))
            self._driven.append((t, state.x_m, state.y_m, travel))
            while len(self._driven) > 1 and self._driven[1][0] <= t - lim.stall_window_s + 1e-9:
                self._driven.popleft()
            t0, x0, y0, c0 = self._driven[0]
            if t0 <= t - lim.stall_window_s + 1e-9:
                self._moved = math.hypot(state.x_m - x0, state.y_m - y0)
                self._commanded = travel - c0
        else:
            self._driven.clear()

    def _check(self) -> tuple[str, str]:
        """(trigger, reason) of the first check that trips, or ("", "")."""
        lim = self.limits
        if lim.tip_margin_rad is not None and self._tip_margin < lim.tip_margin_rad:
            return "tipping", (f"attitude within {math.degrees(self._tip_margin):.1f} deg of "
                               f"tipping (margin {math.degrees(lim.tip_margin_rad):.1f} deg)")
        if lim.max_distance_error_m is not None and self._distance > lim.max_distance_error_m:
            return "distance_error", (f"distance error {self._distance:.3f} m above "
                                      f"{lim.max_distance_error_m:g} m")
        if lim.slip_limit is not None and self._window_mean > lim.slip_limit:
            return "slip_high", (f"slip ({lim.slip_measure} of the wheels) {self._window_mean:.3f} "
                                 f"over the last {lim.slip_window_s:g} s, above {lim.slip_limit:g}")
        if (lim.invalid_slip_window_s is not None and self._invalid
                and self._slip_invalid_s >= lim.invalid_slip_window_s):
            return "slip_invalid", (f"slip estimate unusable for {self._slip_invalid_s:.2f} s "
                                    f"(limit {lim.invalid_slip_window_s:g} s)")
        if lim.stall_window_s is not None and self._moved < lim.stall_distance_m:
            return "stalled", (f"moved {self._moved:.3f} m in {lim.stall_window_s:g} s of "
                               f"driving (less than {lim.stall_distance_m:g} m)")
        if lim.stall_window_s is not None and self._moved < lim.stall_fraction * self._commanded:
            return "stalled", (f"moved {self._moved:.3f} m in {lim.stall_window_s:g} s of "
                               f"driving, less than {lim.stall_fraction:g} of the "
                               f"{self._commanded:.3f} m commanded")
        return "", ""

    def _step(self, state: VehicleState, slip: Any, path: Path, t_s: float,
              t0: float) -> tuple[WheelCommand, StepInfo]:
        why = _inputs.state_problem(state, t_s) or _inputs.path_problem(path)
        if why:
            return self._stop(t0, self._report("stop", ""), STATUS_INVALID_INPUT, why)
        t_s = float(t_s)
        self._monitor(state, slip, path, t_s)
        if not self.latched:
            trigger, reason = self._check()
            if trigger:
                self._latch(trigger, STATUS_SLIP_CHECK, reason)
        if self.latched:
            return self._stop(t0, self._report("stop", ""))
        try:
            out = self.inner.step(state, slip, path, t_s)
            cmd, info = out
            if not (isinstance(cmd, WheelCommand) and isinstance(info, StepInfo)):
                raise TypeError(f"returned {type(cmd).__name__}, {type(info).__name__}")
            if not cmd.is_finite():
                raise FloatingPointError("non-finite command")
        except Exception as exc:  # noqa: BLE001 - a failing controller is stopped, not propagated
            self._latch("controller_fault", STATUS_CONTROLLER_FAULT,
                        f"controller failed: {type(exc).__name__}: {exc}")
            return self._stop(t0, self._report("stop", ""))
        steer_lim, omega_lim = self.rover.steer_limit_rad, self.rover.omega_limit_radps
        steer = np.clip(cmd.steer_rad, -steer_lim, steer_lim)
        omega = np.clip(cmd.omega_radps, -omega_lim, omega_lim)
        clamped = bool(np.any(steer != cmd.steer_rad) or np.any(omega != cmd.omega_radps))
        message = info.message
        if clamped:
            cmd = WheelCommand(steer, omega)
            message = "; ".join(m for m in (message, "command clamped to the rover's limits") if m)
        self._last_steer = np.array(cmd.steer_rad, dtype=float)
        self._last_omega = np.array(cmd.omega_radps, dtype=float)
        if not self._driven and np.any(self._last_omega != 0.0):
            self._driven.append((t_s, state.x_m, state.y_m, 0.0))  # driving starts here
        return cmd, StepInfo(info.status, info.fallback, time.perf_counter() - t0, message,
                             self._report("pass", info.status, clamped))
