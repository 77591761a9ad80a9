"""The ``truth`` estimator: the simulator's ground truth handed to the controller.

It implements :class:`estimation.base.Estimator` like the real estimators, but it reads the
simulator instead of the messages, so it lives in ``experiments``, the only package allowed to
see the simulator (docs/design.md §2, §9). Results fed by it are ideal bounds: no noise, no
delay, no model error.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from slipctl.messages import Message
from slipctl.types import SlipState, VehicleState, WheelCommand


class TruthEstimator:
    """The true pose, twist, steering, attitude, steering zero errors and slips of ``sim`` after
    its latest step.

    Parameters
    ----------
    sim
        A :class:`sim.simulator.Simulator` (its ``truth`` is read at every :meth:`step`).
    """

    def __init__(self, sim: Any) -> None:
        self.sim = sim

    def reset(self, initial: VehicleState | None = None, t_s: float = 0.0) -> None:
        """Nothing to forget: the truth needs no start value."""

    def step(self, messages: Sequence[Message], command: WheelCommand,
             t_s: float) -> tuple[VehicleState, SlipState]:
        t = self.sim.truth
        state = VehicleState(t.x_m, t.y_m, t.yaw_rad, t.vx_mps, t.vy_mps, t.yaw_rate_radps,
                             steer_rad=t.steer_rad, roll_rad=t.roll_rad, pitch_rad=t.pitch_rad,
                             steer_zero_rad=self.sim.steer_zero_rad)
        return state, SlipState(t.slip_ratio, t.slip_angle_rad, t.vehicle_slip_angle_rad)


__all__ = ["TruthEstimator"]
