"""The one interface every path-following controller implements."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from slipctl.path import Path
from slipctl.types import SlipState, StepInfo, VehicleState, WheelCommand


@runtime_checkable
class Controller(Protocol):
    """A path-following controller.

    ``step`` is called once per control period. It never raises, prints or blocks for a numerical
    problem: it returns a defined command and says what happened in :class:`StepInfo`.
    """

    def step(self, state: VehicleState, slip: SlipState, path: Path,
             t_s: float) -> tuple[WheelCommand, StepInfo]:
        """Command for the current state, slip estimate and path at time ``t_s`` [s]."""
        ...

    def reset(self) -> None:
        """Forget all internal state (derivative memories, warm starts)."""
        ...
