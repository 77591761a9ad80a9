"""Body attitude of a rover resting on a sloped surface.

The body z axis is the local surface normal; the body x axis is the tangent whose horizontal
projection has the heading θ0 (yaw). Roll and pitch follow from these axes.
"""

from __future__ import annotations

import math

import numpy as np


def body_axes(yaw_rad: float, dzdx: float, dzdy: float) -> np.ndarray:
    """Rotation matrix body → world (columns: body x, y, z in world coordinates).

    Parameters
    ----------
    yaw_rad
        Heading θ0 of the body x axis' horizontal projection [rad].
    dzdx, dzdy
        Surface gradient at the rover [-].
    """
    # Scalar arithmetic: this runs several times per simulator step.
    inv = 1.0 / math.sqrt(dzdx * dzdx + dzdy * dzdy + 1.0)
    n = (-dzdx * inv, -dzdy * inv, inv)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    tz = dzdx * c + dzdy * s
    k = 1.0 / math.sqrt(1.0 + tz * tz)
    tx = (c * k, s * k, tz * k)
    ty = (n[1] * tx[2] - n[2] * tx[1], n[2] * tx[0] - n[0] * tx[2], n[0] * tx[1] - n[1] * tx[0])
    return np.array([tx, ty, n]).T


def roll_pitch(r_body_to_world: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) [rad]: roll > 0 with the left side up, pitch > 0 with the nose up."""
    r = r_body_to_world
    pitch = math.atan2(r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    roll = math.atan2(r[2, 1], r[2, 2])
    return roll, pitch


def gravity_in_body(r_body_to_world: np.ndarray, gravity_mps2: float) -> np.ndarray:
    """Gravity vector in body coordinates [m/s²] (an ideal accelerometer at rest reads minus this)."""
    return r_body_to_world.T @ np.array([0.0, 0.0, -gravity_mps2])


def heading_rate(yaw_rate_radps: float, r_body_to_world: np.ndarray) -> float:
    """Rate of the heading θ0 for a rotation at ``yaw_rate_radps`` about the surface normal [rad/s].

    With body axes t_x, t_y and normal n, d/dt t_x = ω t_y, so the horizontal heading changes at
    θ̇0 = ω n_z / |t_x,horizontal|²; on level ground the factor is 1.
    """
    tx = r_body_to_world[:, 0]
    n = r_body_to_world[:, 2]
    return yaw_rate_radps * n[2] / (tx[0] ** 2 + tx[1] ** 2)
