"""The paper's baseline: no steering and a constant wheel rate [I Sec. IV-B]."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from slipctl._validate import check_range
from slipctl.controllers import _inputs
from slipctl.params import RoverParams
from slipctl.path import Path
from slipctl.types import (
    STATUS_INVALID_INPUT,
    STATUS_OK,
    SlipState,
    StepInfo,
    VehicleState,
    WheelCommand,
)


class NoControl:
    """All steering angles 0 and every wheel at a constant rate (0.9 rad/s in [I]).

    Parameters
    ----------
    rover
        The rover (its wheel-rate limit bounds ``omega_radps``).
    omega_radps
        Wheel rate of all four wheels [rad/s].

    The slip estimate is not used, so it never makes a step ``degraded``. Statuses
    (docs/design.md §14): ``ok``; ``path_end`` (stop) once the state's progress reaches the end
    of the path; ``invalid_input`` (stop) when the state, time or path cannot be used.
    """

    def __init__(self, rover: RoverParams, omega_radps: float = 0.9) -> None:
        self.rover = _inputs.check_rover("NoControl", rover)
        self.omega_radps = check_range("NoControl", "omega_radps", omega_radps,
                                       -rover.omega_limit_radps, rover.omega_limit_radps)
        self._command = WheelCommand(np.zeros(4), np.full(4, self.omega_radps))
        self._stop = WheelCommand.stop(0.0)

    def step(self, state: VehicleState, slip: SlipState | Any, path: Path,
             t_s: float) -> tuple[WheelCommand, StepInfo]:
        t0 = time.perf_counter()
        _, stop, why = _inputs.screen(state, path, t_s)
        if stop:
            return self._stop, StepInfo(stop, stop == STATUS_INVALID_INPUT,
                                        time.perf_counter() - t0, why)
        return self._command, StepInfo(STATUS_OK, False, time.perf_counter() - t0)

    def reset(self) -> None:
        """Nothing to forget."""
