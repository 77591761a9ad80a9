"""Linear stability of the paper's law [I eqs 2, 3, 10–16] on a straight path, over its gains.

The model (docs/design.md §11.6) linearises the sampled closed loop about the path (l_e = θ_e =
β0 = 0) at an operating speed V, assuming that the law's slip compensation works: every wheel
moves in the direction it is steered to (its slip angle cancelled by the −β_i of [I eq 10])
with a common ratio ρ = V / v_d of ground speed to the law's set speed (what the slip regulation
[I eq 16] leaves of it). The slope then drops out; it sets V.

Wheel directions by [I eq 10] with θ_d = 0: the desired wheel velocity is
v_d e_x + θ̇_d,i ẑ × R(θ0) p_i, and subtracting θ_d (not θ0) makes it the wheel's direction in the
body frame. To first order (θ̇_d,i is small) each wheel moves at ρ(v_d − θ̇_d,i p_yi,
θ̇_d,i p_xi) in the body frame, with θ̇_d,i = u_p on the front pair and u_β on the rear pair
[I eq 11]. The least-squares body twist of these four vectors (docs/design.md §7.1) is

    v_x = ρ v_d,    (v_y, ω) = ρ G (u_p, u_β)

with G the 2×2 block of the 3×8 pseudo-inverse acting on the two rotation fields; for the
symmetric test bed v_y = ρ l (u_p − u_β)/2, ω = ρ (u_p + u_β)/2 (l the half wheelbase).
The command is held for the control period T, so the twist is constant over it and, to first
order,

    θ_e⁺ = θ_e + ω T
    l_e⁺ = l_e + (V θ_e + v_y) T + V ω T²/2
    β0⁺  = v_y / V                      (the sideslip the law will see at the next instant)

and the law at a control instant, with θ̇_e the backward difference over T and |v0| = V:

    u_p = −k1 V l_e − k2 V θ_e − k3 V (θ_e − θ_e⁻)/T            [I eq 2]
    u_β =  k4 β0    − k5 V θ_e − k6 V (θ_e − θ_e⁻)/T            [I eq 3]

:func:`error_dynamics` builds the plant (state l_e, θ_e, β0; input u_p, u_β) and the law
(state θ_e⁻) as python-control discrete-time systems and closes the loop with
``control.feedback``; the loop is stable when every closed-loop pole lies inside the unit
circle. :func:`closed_loop_step` is the same loop without linearisation, built from the
controller itself (:class:`slipctl.controllers.SlipCompensationController`) and an ideal
kinematic plant, so the model can be checked against finite differences of it.

What the model leaves out, and the simulator has: slip that responds to the steering within
the period (the law compensates the slip angle it measured, a period old), steering-rate
limits, the steering range, the wheel-rate limit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from slipctl.controllers import SlipCompensationController
from slipctl.kinematics import FRONT, rover_wheel_offsets, twist_from_wheel_velocities, wrap_angle
from slipctl.params import PaperGains, RoverParams
from slipctl.path import StraightPath
from slipctl.types import SlipState, VehicleState

#: Closed-loop state order of :func:`error_dynamics` and :func:`closed_loop_step`.
STATE = ("l_e_m", "theta_e_rad", "beta0_rad", "theta_e_prev_rad")


def rotation_gains(rover: RoverParams) -> np.ndarray:
    """G: (v_y, ω) of the least-squares twist per unit turn rate of the front pair (column 0)
    and of the rear pair (column 1), for wheels moving on the rotation fields θ̇ ẑ × p_i."""
    p = rover_wheel_offsets(rover)
    rows = np.zeros((8, 3))
    rows[:4, 0] = 1.0
    rows[:4, 2] = -p[:, 1]
    rows[4:, 1] = 1.0
    rows[4:, 2] = p[:, 0]
    g = np.zeros((2, 2))
    for j, pair in enumerate((FRONT, ~FRONT)):
        field = np.concatenate([np.where(pair, -p[:, 1], 0.0), np.where(pair, p[:, 0], 0.0)])
        twist = np.linalg.lstsq(rows, field, rcond=None)[0]
        g[:, j] = twist[1:]
    return g


def error_dynamics(gains: PaperGains, rover: RoverParams, speed_mps: float,
                   period_s: float) -> Any:
    """The linearised closed loop as a python-control discrete-time state-space system.

    State order :data:`STATE`; no external input (the loop is autonomous).

    Parameters
    ----------
    gains
        The law's gains; ``v_d_mps`` is its set speed.
    rover
        Wheel positions.
    speed_mps
        Operating speed V [m/s] (> 0), the speed the law sees and the rover travels at.
    period_s
        Control period T [s].
    """
    import control as ct

    v, t, g = float(speed_mps), float(period_s), gains
    if not (v > 0.0 and t > 0.0):
        raise ValueError("speed_mps and period_s must be > 0")
    rho = v / g.v_d_mps
    gy, gw = rho * rotation_gains(rover)          # rows: v_y and ω per (u_p, u_β)
    a_p = np.array([[1.0, v * t, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    b_p = np.vstack([t * gy + 0.5 * v * t * t * gw, t * gw, gy / v])
    plant = ct.ss(a_p, b_p, np.eye(3), np.zeros((3, 2)), dt=t)
    d = t
    law = ct.ss([[0.0]], [[0.0, 1.0, 0.0]],
                [[g.k3 * v / d], [g.k6 * v / d]],
                [[-g.k1 * v, -g.k2 * v - g.k3 * v / d, 0.0],
                 [0.0, -g.k5 * v - g.k6 * v / d, g.k4]], dt=t)
    return ct.feedback(plant, law, sign=1)


def spectral_radius(gains: PaperGains, rover: RoverParams, speed_mps: float,
                    period_s: float) -> float:
    """Largest closed-loop pole magnitude of :func:`error_dynamics` (< 1: stable)."""
    import control as ct

    return float(np.max(np.abs(ct.poles(error_dynamics(gains, rover, speed_mps, period_s)))))


def stability_map(k1: Sequence[float] | np.ndarray, k2: Sequence[float] | np.ndarray, gains: PaperGains,
                  rover: RoverParams, speed_mps: float, period_s: float) -> np.ndarray:
    """Spectral radius over a (k1, k2) grid, the other gains from ``gains``;
    shape (len(k2), len(k1)) (rows k2, columns k1, as an image)."""
    out = np.empty((len(k2), len(k1)))
    for j, b in enumerate(k2):
        for i, a in enumerate(k1):
            out[j, i] = spectral_radius(dataclasses.replace(gains, k1=float(a), k2=float(b)),
                                        rover, speed_mps, period_s)
    return out


def _slip_for_ratio(rho: float, s_ref: float) -> float:
    """The driving slip s at which [I eq 16] leaves ρ = (1 − s)/(1 − s_ref + s) of v_d."""
    return (1.0 - rho * (1.0 - s_ref)) / (1.0 + rho)


def closed_loop_step(z: Sequence[float] | np.ndarray, gains: PaperGains, rover: RoverParams,
                     speed_mps: float, period_s: float) -> np.ndarray:
    """One control period of the loop, not linearised: the controller itself on an ideal plant.

    The plant: every wheel has slip angle 0 and the same driving slip s (chosen so that
    [I eq 16] gives the ground-speed ratio ρ = V / v_d), so wheel i moves at r_s ω_i (1 − s)
    along its steering direction; the body takes the least-squares twist of the four wheel
    velocities (:func:`slipctl.kinematics.twist_from_wheel_velocities`) and moves on the
    exact arc of that constant twist for one period. ``z`` is in :data:`STATE` order; the
    rover's speed at the control instant is V (its deviation is of second order).
    """
    l_e, theta, beta0, theta_prev = (float(x) for x in z)
    v, t = float(speed_mps), float(period_s)
    s = _slip_for_ratio(v / gains.v_d_mps, gains.s_ref)
    path = StraightPath((-1.0, 0.0), 0.0, 100.0)
    law = SlipCompensationController(rover, gains)
    slip = SlipState(slip_ratio=np.full(4, s), slip_angle_rad=np.zeros(4),
                     vehicle_slip_angle_rad=beta0)
    vx, vy = v * math.cos(beta0), v * math.sin(beta0)
    law.step(VehicleState(0.0, l_e, theta_prev, vx, vy, 0.0), slip, path, 0.0)  # θ_e memory
    cmd, _ = law.step(VehicleState(0.0, l_e, theta, vx, vy, 0.0), slip, path, t)
    r_s = rover.wheel.shearing_radius_m
    speed = r_s * np.asarray(cmd.omega_radps) * (1.0 - s)
    steer = np.asarray(cmd.steer_rad)
    bx, by, w, _ = twist_from_wheel_velocities(speed * np.cos(steer), speed * np.sin(steer),
                                               rover_wheel_offsets(rover))
    bx, by, w = float(bx), float(by), float(w)
    if abs(w * t) > 1e-12:
        dx = (math.sin(w * t) * bx - (1.0 - math.cos(w * t)) * by) / w
        dy = ((1.0 - math.cos(w * t)) * bx + math.sin(w * t) * by) / w
    else:
        dx, dy = bx * t, by * t
    y_next = l_e + math.sin(theta) * dx + math.cos(theta) * dy
    return np.array([y_next, float(wrap_angle(theta + w * t)), math.atan2(by, bx), theta])


def closed_loop_jacobian(gains: PaperGains, rover: RoverParams, speed_mps: float,
                         period_s: float, eps: float = 1e-6) -> np.ndarray:
    """Central finite differences of :func:`closed_loop_step` at the path (z = 0)."""
    jac = np.zeros((4, 4))
    for j in range(4):
        dz = np.zeros(4)
        dz[j] = eps
        jac[:, j] = (closed_loop_step(dz, gains, rover, speed_mps, period_s)
                     - closed_loop_step(-dz, gains, rover, speed_mps, period_s)) / (2 * eps)
    return jac
