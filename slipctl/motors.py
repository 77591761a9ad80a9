"""The speed–torque line of a wheel's DC motor at full voltage (docs/design.md §8.6, §9.4).

A driving motor delivers at most T_avail(ω) = T_stall (1 − |ω|/ω0): its stall torque at rest,
nothing at its no-load speed ω0. The simulator's actuators limit the wheels with it; the slip EKF
models a wheel pushed past it as turning at the rate where the line meets its measured torque,
ω = ω0 (1 − T/T_stall). Both are written here once.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def drive_torque_limit(omega_radps: Any, stall_torque_Nm: float,
                       no_load_radps: float) -> np.ndarray:
    """Largest driving torque at the wheel rates ``omega_radps`` [N·m], ≥ 0.

    T_stall clip(1 − |ω|/ω0, 0, 1); without a no-load speed (``no_load_radps`` ≤ 0) T_stall at
    any rate.
    """
    w = np.abs(np.asarray(omega_radps, dtype=float))
    if no_load_radps <= 0.0:
        return np.full(w.shape, float(stall_torque_Nm))
    return stall_torque_Nm * np.clip(1.0 - w / no_load_radps, 0.0, 1.0)


def rate_on_torque_line(torque_Nm: Any, stall_torque_Nm: float,
                        no_load_radps: float) -> np.ndarray:
    """Wheel rate at which the motor's line delivers ``torque_Nm`` [rad/s], in [0, ω0].

    ω0 (1 − clip(T/T_stall, 0, 1)): the inverse of :func:`drive_torque_limit` on [0, ω0].
    """
    t = np.asarray(torque_Nm, dtype=float)
    return no_load_radps * (1.0 - np.clip(t / stall_torque_Nm, 0.0, 1.0))


__all__ = ["drive_torque_limit", "rate_on_torque_line"]
