"""How an episode ends, honestly (docs/design.md §14): the reason is a metric, never a silent "ok".

:class:`EpisodeEnd` watches an episode: each controller step's status (counted per status), and
after each simulator step the truth. It says when the run is over and why:

=====================  ======================================================================
``end_reason``         when
=====================  ======================================================================
``completed``          the rover's true progress reached the end of the path
``tipped``             the static loads found fewer than three wheels able to carry the rover
``left_terrain``       the rover's CG left the terrain (a height map's grid, a plane's test
                       area ``terrain.extent_m``)
``traction_lost``      no force equilibrium existed for ``traction_lost_window_s`` on end
``dug_in``             the true mean slip of the four wheels stayed above ``dig_in_slip`` for
                       ``dig_in_window_s``
``stuck``              commanded to drive for ``stuck_window_s``, the rover moved less than
                       ``stuck_distance_m``
``path_end``           the controller stopped at the end of the path as it estimated it (and
                       kept the stop for ``stop_settle_s``)
``slip_check``         the safety supervisor latched a stop, and ``stop_settle_s`` passed
``controller_fault``   a controller fault latched a stop, and ``stop_settle_s`` passed
``timeout``            ``duration_s`` ran out first
=====================  ======================================================================

The checks run in the order of the table, so a rover that tips while sliding ends ``tipped``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from slipctl._validate import check_range
from slipctl.types import (
    STATUS_CONTROLLER_FAULT,
    STATUS_PATH_END,
    STATUS_SLIP_CHECK,
    STATUSES,
    StepInfo,
    WheelCommand,
)

#: Every ``end_reason`` an episode can have.
END_REASONS = ("completed", "tipped", "left_terrain", "traction_lost", "dug_in", "stuck",
               "path_end", "slip_check", "controller_fault", "timeout")

#: Reasons that mean the run failed physically (the rest are a finished path, a deliberate stop
#: or the time running out).
PHYSICAL_FAILURES = frozenset({"tipped", "left_terrain", "traction_lost", "dug_in", "stuck"})

#: Controller statuses whose stop ends the run once it has held for ``stop_settle_s``.
_FINAL_STOPS = (STATUS_PATH_END, STATUS_SLIP_CHECK, STATUS_CONTROLLER_FAULT)


@dataclass(frozen=True, slots=True, kw_only=True)
class EndCriteria:
    """When an episode ends early (``episode.*`` in a run configuration).

    Parameters
    ----------
    traction_lost_window_s
        How long traction may be lost without a break before the run ends [s], ≥ 0.
    dig_in_slip, dig_in_window_s
        The run ends ``dug_in`` when the true mean slip ratio of the four wheels stays above
        ``dig_in_slip`` (in (0, 1]) for ``dig_in_window_s`` [s]: the wheels are digging in.
    stuck_window_s, stuck_distance_m
        The run ends ``stuck`` when, over the last ``stuck_window_s`` [s] of commanded driving,
        the CG moved less than ``stuck_distance_m`` [m].
    stop_settle_s
        How long a final stop (path end, supervisor, fault) is simulated before the run ends,
        so that the rover is seen to come to rest [s], ≥ 0.
    """

    traction_lost_window_s: float = 5.0
    dig_in_slip: float = 0.6
    dig_in_window_s: float = 5.0
    stuck_window_s: float = 5.0
    stuck_distance_m: float = 0.01
    stop_settle_s: float = 1.0

    def __post_init__(self) -> None:
        o = "EndCriteria"
        for name in ("traction_lost_window_s", "dig_in_window_s", "stuck_window_s",
                     "stop_settle_s"):
            object.__setattr__(self, name, check_range(o, name, getattr(self, name), 0.0, None))
        object.__setattr__(self, "dig_in_slip",
                           check_range(o, "dig_in_slip", self.dig_in_slip, 0.0, 1.0, lo_open=True))
        object.__setattr__(self, "stuck_distance_m",
                           check_range(o, "stuck_distance_m", self.stuck_distance_m, 0.0, None,
                                       lo_open=True))


def terrain_extent(terrain: Any, area_m: Any = None) -> tuple[float, float, float, float] | None:
    """(x_min, x_max, y_min, y_max) of the terrain [m]: a height map's grid, else ``area_m``
    (a plane's test area, ``terrain.extent_m`` in a run configuration), else None."""
    for t in (terrain, getattr(terrain, "base", None)):
        ext = getattr(t, "extent_m", None)
        if ext is not None:
            return tuple(float(v) for v in ext)  # type: ignore[return-value]
    if area_m is not None:
        x0, x1, y0, y1 = (float(v) for v in area_m)
        return x0, x1, y0, y1
    return None


class EpisodeEnd:
    """Watches one episode; see the module docstring for the reasons and their order.

    Parameters
    ----------
    criteria
        The thresholds.
    path_length_m
        Length of the reference path [m].
    extent_m
        The terrain's extent (:func:`terrain_extent`), or None.
    """

    def __init__(self, criteria: EndCriteria, path_length_m: float,
                 extent_m: tuple[float, float, float, float] | None = None) -> None:
        self.criteria = criteria
        self.path_length_m = float(path_length_m)
        self.extent_m = extent_m
        self.counts = dict.fromkeys(STATUSES, 0)
        self.unknown_statuses = 0
        self.reason = ""
        self.trigger = ""
        self._lost_s = 0.0
        self._lost_longest = 0.0
        self._dig_s = 0.0
        self._dig_longest = 0.0
        self._stop_since: float | None = None
        self._stop_status = ""
        self._driving: deque[tuple[float, float, float]] = deque()
        self._prev: tuple[float, float, float] | None = None

    def start(self, truth: Any) -> None:
        """The truth before the first step."""
        self._prev = (float(truth.t_s), float(truth.x_m), float(truth.y_m))

    def control(self, info: StepInfo, t_s: float) -> None:
        """Record one controller step (its status) taken at time ``t_s``."""
        if info.status in self.counts:
            self.counts[info.status] += 1
        else:
            self.unknown_statuses += 1
        if info.supervisor is not None and info.supervisor.trigger:
            self.trigger = info.supervisor.trigger
        if info.status in _FINAL_STOPS:
            if self._stop_status != info.status:
                self._stop_since, self._stop_status = t_s, info.status
        else:
            self._stop_since, self._stop_status = None, ""

    def step(self, truth: Any, progress_m: float, command: WheelCommand) -> str:
        """Judge the state after a simulator step under ``command``; returns the end reason,
        or "" to go on."""
        c = self.criteria
        t, x, y = float(truth.t_s), float(truth.x_m), float(truth.y_m)
        prev = self._prev if self._prev is not None else (t, x, y)
        self._prev = (t, x, y)
        dt = max(0.0, t - prev[0])
        if truth.tipped:
            return self._end("tipped")
        if self.extent_m is not None:
            x0, x1, y0, y1 = self.extent_m
            if not (x0 <= x <= x1 and y0 <= y <= y1):
                return self._end("left_terrain")
        # Each step with lost traction counts its whole length; a step with traction resets.
        self._lost_s = self._lost_s + dt if truth.traction_lost else 0.0
        self._lost_longest = max(self._lost_longest, self._lost_s)
        if truth.traction_lost and self._lost_s >= c.traction_lost_window_s - 1e-9:
            return self._end("traction_lost")
        slip = float(np.mean(truth.slip_ratio))
        digging = bool(slip > c.dig_in_slip)  # NaN slip (no model) is not digging in
        self._dig_s = self._dig_s + dt if digging else 0.0
        self._dig_longest = max(self._dig_longest, self._dig_s)
        if digging and self._dig_s >= c.dig_in_window_s - 1e-9:
            return self._end("dug_in")
        if np.any(np.asarray(command.omega_radps) != 0.0):
            if not self._driving:
                self._driving.append(prev)
            self._driving.append((t, x, y))
            # Keep the latest sample at or before t − window as the oldest.
            while len(self._driving) > 1 and self._driving[1][0] <= t - c.stuck_window_s + 1e-9:
                self._driving.popleft()
            t0, xa, ya = self._driving[0]
            if t0 <= t - c.stuck_window_s + 1e-9 and math.hypot(x - xa, y - ya) < c.stuck_distance_m:
                return self._end("stuck")
        else:
            self._driving.clear()
        if progress_m >= self.path_length_m:
            return self._end("completed")
        if self._stop_since is not None and t - self._stop_since >= c.stop_settle_s - 1e-9:
            return self._end(self._stop_status)
        return ""

    def timeout(self) -> str:
        """The reason when the run's time ran out (call once the loop is over)."""
        return self.reason or self._end("timeout")

    def _end(self, reason: str) -> str:
        self.reason = reason
        return reason

    def metrics(self) -> dict[str, Any]:
        """``end_reason``, ``supervisor_trigger``, the longest stretches of lost traction and of
        slip above ``dig_in_slip``, and one count per status (``status_<name>``: control steps
        that returned it)."""
        out: dict[str, Any] = {"end_reason": self.reason or "timeout",
                               "supervisor_trigger": self.trigger,
                               "traction_lost_longest_s": self._lost_longest,
                               "dig_in_longest_s": self._dig_longest,
                               "control_steps": float(sum(self.counts.values())
                                                      + self.unknown_statuses)}
        out.update({f"status_{k}": float(v) for k, v in self.counts.items()})
        if self.unknown_statuses:
            out["status_unknown"] = float(self.unknown_statuses)
        return out


__all__ = ["END_REASONS", "PHYSICAL_FAILURES", "EndCriteria", "EpisodeEnd", "terrain_extent"]
