"""Slip models: how the body moves given the wheel commands and the slope.

A slip model answers one question per simulator step: with these steering angles and wheel rates,
on this local slope and soil, what body twist (v_x, v_y, ω) does the rover have, and what are the
wheel–soil forces? The simulator then derives the slip truth (s_i, β_i, β0) from that twist with
the shared kinematics of :mod:`slipctl.kinematics`, so every model yields slips of the same
definition.

Models: :class:`ScriptedSlipModel` (slip as a set function of slope and heading; for tests and
quick studies). The terramechanics-based quasi-static and tabulated models plug in behind the
same :class:`SlipModel` protocol.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from slipctl._validate import keep_in_range
from slipctl.kinematics import rover_wheel_offsets, twist_from_wheel_velocities
from slipctl.params import RoverParams, SoilParams
from slipctl.slip import travel_velocity

_NAN4 = np.full(4, np.nan)


@dataclass(frozen=True, slots=True)
class SlipContext:
    """Everything a slip model may use in one step.

    Attributes
    ----------
    rover
        Rover parameters.
    steer_rad, omega_radps
        Actual steering angles and wheel rates (after the actuators), shape (4,).
    gravity_body_mps2
        Gravity in the body frame (x forward, y left, z along the surface normal), shape (3,);
        its x, y part is the downhill pull in the surface plane.
    load_N
        Normal load of each wheel [N], shape (4,).
    soils
        Soil under each wheel.
    dt_s
        Step length [s].
    previous
        The previous step's solution (for warm starts), or ``None``.
    strength
        Soil shear-strength factor under each wheel (the soil-strength field), shape (4,), or
        ``None`` (1 everywhere).
    torque_limits
        ``torque_limits(omega_radps) -> (drive, brake)``: the torque limits of the wheel motors
        [N·m] (each shape (4,)) at given wheel rates, or ``None`` for ideal motors
        (:meth:`sim.actuators.Actuators.torque_limits`; its brake limit is infinite, braking
        is not limited).
    """

    rover: RoverParams
    steer_rad: np.ndarray
    omega_radps: np.ndarray
    gravity_body_mps2: np.ndarray
    load_N: np.ndarray
    soils: tuple[SoilParams, ...]
    dt_s: float
    previous: SlipSolution | None = None
    strength: np.ndarray | None = None
    torque_limits: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None


@dataclass(frozen=True, slots=True)
class SlipSolution:
    """Body twist in the surface plane and wheel–soil quantities (NaN where not modelled).

    ``omega_radps`` holds the wheel rates actually reached when a motor's torque limit held a
    wheel back (``None``: the rates of the context). ``force_slip_ratio`` and
    ``force_slip_angle_rad`` are the slips the forces were evaluated at — the relaxed slips of a
    plant with slip dynamics, which lag the kinematic slips of the twist (NaN where not
    modelled).
    """

    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    drawbar_pull_N: np.ndarray = field(default_factory=lambda: _NAN4.copy())
    lateral_force_N: np.ndarray = field(default_factory=lambda: _NAN4.copy())
    torque_Nm: np.ndarray = field(default_factory=lambda: _NAN4.copy())
    sinkage_m: np.ndarray = field(default_factory=lambda: _NAN4.copy())
    traction_lost: bool = False
    residual: float = 0.0
    iterations: int = 0
    omega_radps: np.ndarray | None = None
    force_slip_ratio: np.ndarray = field(default_factory=lambda: _NAN4.copy())
    force_slip_angle_rad: np.ndarray = field(default_factory=lambda: _NAN4.copy())


class SlipModel(Protocol):
    """The interface between the simulator and a slip model."""

    def solve(self, ctx: SlipContext) -> SlipSolution:
        """Body twist and wheel forces for one step."""
        ...


@dataclass(frozen=True, slots=True, kw_only=True)
class ScriptedSlipConfig:
    """Parameters of :class:`ScriptedSlipModel`.

    Attributes
    ----------
    slip_flat
        Slip ratio on level ground.
    slip_per_grade
        Added slip per unit of uphill grade along the wheel (sin α cos of the angle between wheel
        heading and the uphill direction); negative grades (downhill) reduce it, down to skid.
    drift_per_grade
        Downhill sideslip speed of every wheel, per unit of sin α and per m/s of wheel speed.
    noise_std
        Standard deviation of a slowly varying (Ornstein–Uhlenbeck) perturbation of each wheel's
        slip ratio, standing for soil inhomogeneity.
    noise_tau_s
        Correlation time of that perturbation [s].
    """

    slip_flat: float = 0.10
    slip_per_grade: float = 1.5
    drift_per_grade: float = 1.0
    noise_std: float = 0.02
    noise_tau_s: float = 2.0

    def __post_init__(self) -> None:
        o = "ScriptedSlipConfig"
        for name, lo, hi in (("slip_flat", -0.9, 0.9), ("slip_per_grade", 0.0, 20.0),
                             ("drift_per_grade", 0.0, 50.0), ("noise_std", 0.0, 0.5)):
            keep_in_range(self, o, name, lo, hi)
        keep_in_range(self, o, "noise_tau_s", 0.0, None, lo_open=True)


class ScriptedSlipModel:
    """Slip ratio and sideslip set as functions of slope and heading (no terramechanics).

    Each wheel travels at v = r_s ω (1 − s_i) along its heading, with s_i = slip_flat +
    slip_per_grade · grade_i + noise, and slides downhill at drift_per_grade · sin α · |v|. The
    body twist is the least-squares rigid motion of the four wheel velocity vectors.

    Parameters
    ----------
    config
        The scripted slip law.
    rng
        Random generator for the slip perturbation.
    """

    def __init__(self, config: ScriptedSlipConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._noise = np.zeros(4)

    def solve(self, ctx: SlipContext) -> SlipSolution:
        c = self.config
        g = float(np.linalg.norm(ctx.gravity_body_mps2))
        downhill = np.asarray(ctx.gravity_body_mps2[:2]) / g  # magnitude sin α
        heads = np.stack([np.cos(ctx.steer_rad), np.sin(ctx.steer_rad)], axis=-1)
        grade = -heads @ downhill  # > 0 when the wheel heads uphill
        if c.noise_std > 0:
            a = math.exp(-ctx.dt_s / c.noise_tau_s)
            self._noise = a * self._noise + c.noise_std * math.sqrt(1 - a * a) * \
                self._rng.standard_normal(4)
        slip = np.clip(c.slip_flat + c.slip_per_grade * grade + self._noise, -0.9, 0.95)
        r_s = ctx.rover.wheel.shearing_radius_m
        v_long = travel_velocity(np.asarray(ctx.omega_radps), slip, r_s)
        drift = c.drift_per_grade * np.abs(v_long)[:, None] * downhill[None, :]
        v_wheel = v_long[:, None] * heads + drift
        vx, vy, w, res = twist_from_wheel_velocities(v_wheel[:, 0], v_wheel[:, 1],
                                                     rover_wheel_offsets(ctx.rover))
        return SlipSolution(float(vx), float(vy), float(w), residual=float(res))
