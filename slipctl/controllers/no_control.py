"""The paper's baseline: no steering and a constant wheel rate [I Sec. IV-B]."""

from __future__ import annotations

import time

import numpy as np

from slipctl._validate import check_range
from slipctl.params import RoverParams
from slipctl.path import Path
from slipctl.types import STATUS_OK, SlipState, StepInfo, VehicleState, WheelCommand


class NoControl:
    """All steering angles 0 and every wheel at a constant rate (0.9 rad/s in [I]).

    Parameters
    ----------
    rover
        The rover (its wheel-rate limit bounds ``omega_radps``).
    omega_radps
        Wheel rate of all four wheels [rad/s].
    """

    def __init__(self, rover: RoverParams, omega_radps: float = 0.9) -> None:
        self.rover = rover
        self.omega_radps = check_range("NoControl", "omega_radps", omega_radps,
                                       -rover.omega_limit_radps, rover.omega_limit_radps)
        self._command = WheelCommand(np.zeros(4), np.full(4, self.omega_radps))

    def step(self, state: VehicleState, slip: SlipState, path: Path,
             t_s: float) -> tuple[WheelCommand, StepInfo]:
        t0 = time.perf_counter()
        return self._command, StepInfo(STATUS_OK, False, time.perf_counter() - t0)

    def reset(self) -> None:
        """Nothing to forget."""
