"""The one interface every state and slip estimator implements.

An estimator turns the sensor messages of :mod:`slipctl.messages` into the two values the
controllers consume, :class:`~slipctl.types.VehicleState` and :class:`~slipctl.types.SlipState`.
It is called once per tick of the caller's loop (a simulator step, or the rover's estimator
rate) with everything that arrived since the previous call and the wheel command being
applied; the controller reads the latest estimate at its own, slower, control instants.

Inside :meth:`Estimator.step` nothing raises for bad data: a message with NaN, the wrong size
or an implausible value is rejected and counted, and an estimate that cannot be made is
returned with ``SlipState.valid = False`` and a reason.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from slipctl.messages import Message
from slipctl.types import SlipState, VehicleState, WheelCommand


@runtime_checkable
class Estimator(Protocol):
    """A state and slip estimator fed by sensor messages."""

    def reset(self, initial: VehicleState | None = None, t_s: float = 0.0) -> None:
        """Start again from ``initial`` (a known starting pose, at rest if no twist is given)
        at time ``t_s`` [s]; ``None`` starts from the estimator's own prior."""
        ...

    def step(self, messages: Sequence[Message], command: WheelCommand,
             t_s: float) -> tuple[VehicleState, SlipState]:
        """Fuse ``messages`` (those that arrived since the last call, any order) and return
        the estimate at time ``t_s`` [s]; ``command`` is the wheel command being applied."""
        ...


__all__ = ["Estimator"]
