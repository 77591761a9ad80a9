"""What the ROS node decides, without ROS (docs/design.md §12).

:class:`NodeCore` holds the estimator, the controller and the path. The ROS layer hands it
converted messages with the node's clock (:meth:`NodeCore.accept`, :meth:`NodeCore.set_path`)
and calls :meth:`NodeCore.tick` from a timer every ``estimator_period_s``; it publishes what the
tick returns. Time is integer nanoseconds of the node's clock (ROS time, which is ``/clock`` under
``use_sim_time``); message stamps are compared with it in nanoseconds, so ``stamp ≤ now`` is
exact at sim-time ticks.

Per tick:

1. the buffered messages stamped at or before now go to ``estimator.step`` with the command
   being applied, in the order of their stamps and, within one stamp, of their sensors (as a
   run in process passes them, not as they happened to arrive); messages stamped later wait
   for a later tick;
2. a tick at or past the next control instant (the first tick, then every ``control_every``
   ticks' worth of time, on a fixed grid) is a control tick: the controller runs
   on the estimate, unless the node must stop — no path, a required topic silent or stale, a
   non-finite estimate — in which case the command is a stop with the steering held and the
   status ``invalid_input``; the controller itself stops at the path's end (``path_end``)
   and, inside the safety supervisor, on a slip check (docs/design.md §14);
3. a control tick also returns the diagnostics.

Nothing here raises for bad data or a failing estimator or controller: a message part that
does not convert is rejected and counted per topic with its reason, a stamp too far in the
future or older than the topic's timeout is rejected, and an exception from the estimator or the
controller becomes a stop command (status ``invalid_input`` or ``controller_fault``) that the
diagnostics report. The command is fresh on every control tick, so nothing downstream holds a
stale command for longer than one control period while the node runs.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slipctl.controllers.base import Controller
from slipctl.messages import SENSOR_NAMES, Message
from slipctl.path import Path
from slipctl.types import (
    STATUS_CONTROLLER_FAULT,
    STATUS_DEGRADED,
    STATUS_INVALID_INPUT,
    STATUS_OK,
    STATUS_PATH_END,
    STATUS_SLIP_CHECK,
    SlipState,
    StepInfo,
    VehicleState,
    WheelCommand,
)
from slipctl_ros.settings import PATH, SENSOR_TOPICS, NodeSettings

# diagnostic_msgs/DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3

#: Status of the command → level of the node's control diagnostic.
STATUS_LEVEL = {STATUS_OK: OK, STATUS_PATH_END: OK, STATUS_INVALID_INPUT: ERROR,
                STATUS_CONTROLLER_FAULT: ERROR, STATUS_SLIP_CHECK: ERROR}


#: Rank of a message among those of one time stamp: the sensor order of
#: :data:`slipctl.messages.SENSOR_NAMES`, images after the measurements — the order in which a
#: run in process hands a step's messages to the estimator, whatever order they arrived in.
_RANK = {s: i for i, s in enumerate(SENSOR_NAMES)}


def to_ns(t_s: float) -> int:
    """Seconds → integer nanoseconds (rounded)."""
    return int(round(t_s * 1e9))


@dataclass(frozen=True, slots=True)
class Diagnostic:
    """One entry of the diagnostics (a ``diagnostic_msgs/DiagnosticStatus``)."""

    name: str
    level: int
    message: str
    values: dict[str, str]


@dataclass
class TopicWatch:
    """Counts and freshness of one input topic.

    Freshness is the age of the newest accepted data: node clock minus the newest accepted
    time stamp (nanoseconds), so it does not depend on when the executor happened to take a
    message.
    """

    topic: str
    timeout_ns: int
    required: bool
    received: int = 0
    accepted: int = 0
    rejected: int = 0
    late: int = 0
    last_reason: str = ""
    last_accepted_ns: int | None = None
    reset_ns: int | None = None

    def state(self, now_ns: int) -> str:
        """``"ok"``, ``"stale"`` (the newest accepted data is older than the timeout) or
        ``"silent"`` (nothing accepted yet).

        For a required topic a start pose (``initialpose``) at ``reset_ns`` counts as fresh
        information: for one timeout after it the topic is ``"ok"`` even before its first
        message, so a rover started from a surveyed pose moves on it as a run in process does.
        """
        times = [t for t in (self.last_accepted_ns, self.reset_ns) if t is not None]
        if not times:
            return "silent"
        return "stale" if now_ns - max(times) > self.timeout_ns else "ok"

    def age_s(self, now_ns: int) -> float:
        return math.nan if self.last_accepted_ns is None else (now_ns - self.last_accepted_ns) * 1e-9

    def values(self, now_ns: int) -> dict[str, str]:
        return {"state": self.state(now_ns), "required": str(self.required).lower(),
                "received": str(self.received), "accepted": str(self.accepted),
                "rejected": str(self.rejected), "late": str(self.late),
                "age_s": f"{self.age_s(now_ns):.3f}", "last_rejection": self.last_reason}


def initial_state(x_m: float, y_m: float, yaw_rad: float,
                  pose_cov: np.ndarray | None = None) -> VehicleState:
    """A known start pose of a rover at rest: the pose with its 3×3 covariance (x, y, yaw) and
    a zero twist known to 1e-4 m/s (rad/s) std."""
    cov = np.diag([0.0, 0.0, 0.0, 1e-8, 1e-8, 1e-8])
    if pose_cov is not None:
        cov[:3, :3] = pose_cov
    return VehicleState(x_m, y_m, yaw_rad, cov=cov)


def same_path(a: Path | None, b: Path | None, tol_m: float = 1e-9) -> bool:
    """True if two paths have the same length and the same points along it."""
    if a is None or b is None:
        return a is b
    if abs(a.length_m - b.length_m) > tol_m:
        return False
    for s in np.linspace(0.0, a.length_m, 17):
        p, q = a.point_at(float(s)), b.point_at(float(s))
        if math.hypot(p.x_m - q.x_m, p.y_m - q.y_m) > tol_m:
            return False
    return True


class _Timing:
    """Recent wall-clock durations of a step [s]."""

    def __init__(self, n: int = 600) -> None:
        self.samples: deque[float] = deque(maxlen=n)

    def add(self, dt_s: float) -> None:
        self.samples.append(dt_s)

    def values(self, prefix: str) -> dict[str, str]:
        if not self.samples:
            return {}
        a = np.asarray(self.samples) * 1e3
        return {f"{prefix}_median_ms": f"{np.median(a):.3f}",
                f"{prefix}_p99_ms": f"{np.percentile(a, 99):.3f}",
                f"{prefix}_max_ms": f"{a.max():.3f}"}


@dataclass
class TickResult:
    """What one tick publishes: the estimate always; command and diagnostics on control ticks."""

    t_ns: int
    state: VehicleState
    slip: SlipState
    command: WheelCommand | None = None
    info: StepInfo | None = None
    diagnostics: list[Diagnostic] = field(default_factory=list)


class NodeCore:
    """The node's logic: buffering, watchdogs, the control tick, counts and diagnostics.

    Parameters
    ----------
    estimator
        An :class:`estimation.base.Estimator` (anything with ``reset`` and ``step``).
    controller
        A :class:`~slipctl.controllers.base.Controller`.
    settings
        The node's settings.
    control_every
        A control tick every this many ticks.
    required
        Input topics without which the node stops.
    path
        A path to start with (``None``: wait for one on ``path``).
    names
        Estimator and controller kinds, for the diagnostics.
    """

    def __init__(self, estimator: Any, controller: Controller, settings: NodeSettings, *,
                 control_every: int = 5, required: Sequence[str] = (), path: Path | None = None,
                 names: tuple[str, str] = ("", "")) -> None:
        self.estimator = estimator
        self.controller = controller
        self.settings = settings
        self.control_every = max(1, int(control_every))
        self.names = names
        self.watch = {t: TopicWatch(t, to_ns(settings.timeout_s(t)), t in required)
                      for t in SENSOR_TOPICS}
        self.path: Path | None = path
        self.path_received = self.path_rejected = 0
        self.path_reason = ""
        self._buffer: list[tuple[int, Message]] = []
        self._next_control_ns: int | None = None
        self._last_tick_ns: int | None = None
        self._started = False
        self.command = WheelCommand.stop()
        self.info: StepInfo | None = None
        self.state = VehicleState(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
        self.slip = SlipState(np.full(4, math.nan), np.full(4, math.nan), math.nan, valid=False,
                              reason="no estimate yet")
        self.status_counts: Counter[str] = Counter()
        self.fallbacks = 0
        self.estimator_errors = 0
        self.late_ticks = 0
        self.resets = 0
        self.resumes = 0
        self._estimator_error = ""
        self.t_est, self.t_ctl = _Timing(), _Timing()
        self._rejected_seen: dict[str, int] = {t: 0 for t in SENSOR_TOPICS}

    # --- inputs ------------------------------------------------------------------------

    def accept(self, topic: str, now_ns: int, messages: Sequence[Message],
               problems: Sequence[str] = ()) -> int:
        """Take the converted parts of one received message on ``topic``.

        ``problems`` are the reasons parts of it were rejected during conversion. A message
        counts as rejected if any part was (its good parts are still used) and as accepted if
        any part is used. Returns the number of messages buffered.
        """
        w = self.watch[topic]
        w.received += 1
        bad = list(problems)
        good: list[tuple[int, Message]] = []
        future_ns = to_ns(self.settings.max_future_stamp_s)
        for m in messages:
            stamp = to_ns(m.t_s)
            # A clock at 0 has not started (sim time before the first /clock message): it
            # cannot tell a stamp from the future.
            if now_ns > 0 and stamp > now_ns + future_ns:
                bad.append(f"stamped {(stamp - now_ns) * 1e-9:.3f} s ahead of the node's clock")
            elif now_ns - stamp > w.timeout_ns:
                bad.append(f"stamped {(now_ns - stamp) * 1e-9:.3f} s ago, older than the "
                           f"timeout {w.timeout_ns * 1e-9:g} s")
            else:
                good.append((stamp, m))
        if bad:
            w.rejected += 1
            w.last_reason = bad[0]
        if good:
            w.accepted += 1
            newest = max(st for st, _ in good)
            w.last_accepted_ns = newest if w.last_accepted_ns is None else max(
                w.last_accepted_ns, newest)
            if self._last_tick_ns is not None and min(s for s, _ in good) <= self._last_tick_ns:
                w.late += 1
            self._buffer.extend(good)
        return len(good)

    def set_path(self, path: Path | None, problems: Sequence[str] = ()) -> None:
        """A message on ``path``: a new path (the controller is reset when it differs from the
        current one), ``None`` to clear it (the node then stops), or rejected with ``problems``
        (the current path is kept)."""
        self.path_received += 1
        if problems:
            self.path_rejected += 1
            self.path_reason = problems[0]
            return
        if not same_path(path, self.path):
            self.path = path
            self._reset_controller()

    def _reset_controller(self) -> None:
        """Forget the controller's memories (they refer to an old path or estimate) — unless a
        supervisor holds a latched stop, which only :meth:`resume` lifts (docs/design.md §14)."""
        if getattr(self.controller, "latched", False):
            return
        self.controller.reset()

    def resume(self) -> bool:
        """The operator's go-ahead after a latched supervisor stop (a ``resume`` message).
        Returns whether the controller has a latch to lift."""
        resume = getattr(self.controller, "resume", None)
        if resume is None:
            return False
        resume()
        self.resumes += 1
        return True

    def reset_estimate(self, initial: VehicleState, t_ns: int) -> TickResult:
        """Restart the estimator from a known pose at ``t_ns`` (an ``initialpose`` message):
        the estimate jumps, so the controller's memories are reset too. Messages stamped
        before ``t_ns`` are dropped. Returns the new estimate; never raises."""
        t_s = t_ns * 1e-9
        self._buffer = [(s, m) for s, m in self._buffer if s >= t_ns]
        for w in self.watch.values():
            if w.required:
                w.reset_ns = t_ns
        try:
            self.estimator.reset(initial, t_s)
            self._started = True
            self.state, self.slip = self.estimator.step([], self.command, t_s)
            self._estimator_error = ""
        except Exception as exc:  # as in a tick: report, do not crash
            self.estimator_errors += 1
            self._estimator_error = f"{type(exc).__name__}: {exc}"
        self._reset_controller()
        self.resets += 1
        return TickResult(t_ns, self.state, self.slip)

    # --- the tick ----------------------------------------------------------------------

    def tick(self, now_ns: int) -> TickResult:
        """Run the estimator, and on control ticks the controller; never raises."""
        t_s = now_ns * 1e-9
        period_ns = to_ns(self.settings.estimator_period_s)
        if self._last_tick_ns is not None and now_ns - self._last_tick_ns > 1.5 * period_ns:
            self.late_ticks += 1
        control = self._control_due(now_ns, period_ns)
        self._estimate(now_ns, t_s)
        self._last_tick_ns = now_ns
        out = TickResult(now_ns, self.state, self.slip)
        if control:
            t0 = time.perf_counter()
            self.command, self.info = self._control(now_ns, t_s)
            self.t_ctl.add(time.perf_counter() - t0)
            self.status_counts[self.info.status] += 1
            self.fallbacks += int(self.info.fallback)
            out.command, out.info = self.command, self.info
            out.diagnostics = self.diagnostics(now_ns)
        return out

    def _control_due(self, now_ns: int, period_ns: int) -> bool:
        """Is this tick a control tick? The first tick is; after it, control instants lie on
        the grid first + j · control period, and a tick runs the controller when it is at or
        past the next instant (within half a tick, for a real-time timer's jitter). A late or
        missed tick therefore does not shift the later control instants."""
        control_ns = self.control_every * period_ns
        nxt = self._next_control_ns
        if nxt is not None and now_ns < nxt - period_ns // 2:
            return False
        base = now_ns if nxt is None else nxt
        j = max(1, (now_ns - base + period_ns // 2) // control_ns + 1)
        self._next_control_ns = base + j * control_ns
        return True

    def _estimate(self, now_ns: int, t_s: float) -> None:
        ready = [(s, m) for s, m in self._buffer if s <= now_ns]
        self._buffer = [(s, m) for s, m in self._buffer if s > now_ns]
        ready.sort(key=lambda sm: (sm[0], _RANK.get(sm[1].sensor, len(_RANK))))
        t0 = time.perf_counter()
        try:
            if not self._started:
                self.estimator.reset(None, t_s)
                self._started = True
            self.state, self.slip = self.estimator.step([m for _, m in ready], self.command, t_s)
            self._estimator_error = ""
        except Exception as exc:  # the node outlives a failing estimator and says so
            self.estimator_errors += 1
            self._estimator_error = f"{type(exc).__name__}: {exc}"
            self.state = VehicleState(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
            self.slip = SlipState(np.full(4, math.nan), np.full(4, math.nan), math.nan,
                                  valid=False, reason=f"estimator failed: {self._estimator_error}")
        self.t_est.add(time.perf_counter() - t0)

    def _stop_reasons(self, now_ns: int) -> list[str]:
        why = []
        if self.path is None:
            why.append("no path")
        for w in self.watch.values():
            if w.required and w.state(now_ns) != "ok":
                why.append(f"required topic {w.topic} {w.state(now_ns)}"
                           + ("" if w.last_accepted_ns is None else
                              f" for {w.age_s(now_ns):.2f} s"))
        if self._estimator_error:
            why.append(f"estimator failed ({self._estimator_error})")
        elif not self.state.is_finite():
            why.append("estimate not finite")
        return why

    def _control(self, now_ns: int, t_s: float) -> tuple[WheelCommand, StepInfo]:
        hold = self.command.steer_rad
        why = self._stop_reasons(now_ns)
        if why:
            return WheelCommand.stop(hold), StepInfo(STATUS_INVALID_INPUT, True, 0.0,
                                                     "stopped: " + "; ".join(why))
        assert self.path is not None
        try:
            command, info = self.controller.step(self.state, self.slip, self.path, t_s)
            if not (isinstance(command, WheelCommand) and command.is_finite()):
                raise ValueError(f"not a finite WheelCommand: {command!r}")
        except Exception as exc:  # a controller must not raise; if it does, stop and say so
            return WheelCommand.stop(hold), StepInfo(
                STATUS_CONTROLLER_FAULT, True, 0.0,
                f"controller failed: {type(exc).__name__}: {exc}")
        limits = [f"{w.topic} stale" for w in self.watch.values()
                  if not w.required and w.state(now_ns) == "stale"]
        if not self.slip.valid:
            limits.append(f"slip estimate invalid ({self.slip.reason})")
        if limits and info.status == STATUS_OK:
            info = StepInfo(STATUS_DEGRADED, info.fallback, info.solve_time_s,
                            "; ".join(filter(None, [info.message, *limits])))
        return command, info

    # --- diagnostics ---------------------------------------------------------------------

    def diagnostics(self, now_ns: int) -> list[Diagnostic]:
        """The node's diagnostics: control, estimator, path and one entry per input topic."""
        info = self.info
        status = info.status if info else "none"
        values = {"status": status, "fallback": str(bool(info and info.fallback)).lower(),
                  "fallback_count": str(self.fallbacks), "control_ticks": str(
                      sum(self.status_counts.values())), "late_ticks": str(self.late_ticks),
                  "controller": self.names[1], "resumes": str(self.resumes),
                  "latched": str(bool(getattr(self.controller, "latched", False))).lower()}
        values.update({f"count_{k}": str(v) for k, v in sorted(self.status_counts.items())})
        values.update(self.t_ctl.values("control_step"))
        out = [Diagnostic("slipctl: control", STATUS_LEVEL.get(status, WARN),
                          status + (f": {info.message}" if info and info.message else ""), values)]
        est_level = OK if self.slip.valid and self.state.is_finite() else (
            ERROR if not self.state.is_finite() else WARN)
        est_values = {"estimator": self.names[0], "errors": str(self.estimator_errors),
                      "resets": str(self.resets),
                      "slip_valid": str(self.slip.valid).lower(), "reason": self.slip.reason}
        own = getattr(self.estimator, "rejected", None)
        if isinstance(own, int):
            est_values["estimator_rejected"] = str(own)  # the estimator's own count
        est_values.update(self.t_est.values("estimator_step"))
        out.append(Diagnostic("slipctl: estimator", est_level,
                              self._estimator_error or self.slip.reason or "ok", est_values))
        path_values = {"received": str(self.path_received), "rejected": str(self.path_rejected),
                       "last_rejection": self.path_reason,
                       "length_m": "nan" if self.path is None else f"{self.path.length_m:.3f}"}
        out.append(Diagnostic(f"slipctl: input {PATH}", OK if self.path else ERROR,
                              "ok" if self.path else "no path", path_values))
        for w in self.watch.values():
            st = w.state(now_ns)
            fresh_rejections = w.rejected - self._rejected_seen[w.topic]
            self._rejected_seen[w.topic] = w.rejected
            if st == "ok":
                level, msg = OK, "ok"
            elif w.required:
                level, msg = ERROR, f"{st} (required)"
            elif st == "silent":
                level, msg = OK, "not received (optional)"
            else:
                level, msg = WARN, "stale (optional)"
            if fresh_rejections:
                level = max(level, WARN)
                msg += f"; {fresh_rejections} rejected since the last report: {w.last_reason}"
            out.append(Diagnostic(f"slipctl: input {w.topic}", level, msg, w.values(now_ns)))
        return out


__all__ = ["NodeCore", "TickResult", "Diagnostic", "TopicWatch", "same_path", "to_ns",
           "initial_state",
           "OK", "WARN", "ERROR", "STALE"]
