"""Attitude and pose kinematics of a rover on a sloped surface (NumPy and CasADi).

The body frame (docs/design.md §3.2) has z along the local surface normal and x along the
rover's heading; yaw ψ is the heading of the body x axis' horizontal projection, roll φ is
positive with the left side up and pitch θ positive with the nose up. As a rotation, body →
world is the z-y-x sequence R = R_z(ψ) · R_y(−θ) · R_x(φ) (minus, because a positive rotation
about body y, which points left, lowers the nose).

These relations are shared by the simulator (which integrates the pose with them) and the EKF
(whose process model they are), so each is written once here, for NumPy arrays and for CasADi
symbols alike:

- :func:`attitude_matrix` — R from (ψ, φ, θ);
- :func:`gravity_in_body` — the gravity vector Rᵀ (0, 0, −g) in body coordinates;
- :func:`horizontal_velocity` — the horizontal (world x, y) velocity of a body moving with
  (v_x, v_y) in its surface plane: the first two rows of R times (v_x, v_y, 0);
- :func:`euler_rates` — (φ̇, θ̇, ψ̇) from body angular rates (ω_x, ω_y, ω_z): the z-y-x Euler
  kinematics, ψ̇ = (ω_y sin φ + ω_z cos φ)/cos θ. A turn about the surface normal on a tilted
  plane changes the heading at ω_z cos φ / cos θ, not at ω_z.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from slipctl._backend import ops


def attitude_matrix(yaw_rad: Any, roll_rad: Any, pitch_rad: Any) -> Any:
    """Body → world rotation R = R_z(ψ) R_y(−θ) R_x(φ) (3×3; NumPy for floats, else CasADi)."""
    o = ops(yaw_rad, roll_rad, pitch_rad)
    cy, sy = o.cos(yaw_rad), o.sin(yaw_rad)
    cr, sr = o.cos(roll_rad), o.sin(roll_rad)
    cp, sp = o.cos(pitch_rad), o.sin(pitch_rad)
    rows = [[cy * cp, -sy * cr - cy * sp * sr, sy * sr - cy * sp * cr],
            [sy * cp, cy * cr - sy * sp * sr, -cy * sr - sy * sp * cr],
            [sp, cp * sr, cp * cr]]
    if o.name == "casadi":
        import casadi as ca

        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    return np.array(rows, dtype=float)


def gravity_in_body(roll_rad: Any, pitch_rad: Any, gravity_mps2: float) -> tuple[Any, Any, Any]:
    """Gravity in body coordinates, Rᵀ (0, 0, −g) = −g (sin θ, cos θ sin φ, cos θ cos φ) [m/s²].

    The yaw does not enter. An accelerometer at rest reads minus this.
    """
    o = ops(roll_rad, pitch_rad)
    cp = o.cos(pitch_rad)
    return (-gravity_mps2 * o.sin(pitch_rad), -gravity_mps2 * cp * o.sin(roll_rad),
            -gravity_mps2 * cp * o.cos(roll_rad))


def horizontal_velocity(vx_mps: Any, vy_mps: Any, yaw_rad: Any, roll_rad: Any,
                        pitch_rad: Any) -> tuple[Any, Any]:
    """World (x, y) velocity of a body moving at (v_x, v_y) in its surface plane [m/s].

    The first two rows of :func:`attitude_matrix` applied to (v_x, v_y, 0): on a slope the
    horizontal speed is less than the speed in the surface plane.
    """
    o = ops(vx_mps, vy_mps, yaw_rad, roll_rad, pitch_rad)
    cy, sy = o.cos(yaw_rad), o.sin(yaw_rad)
    cr, sr = o.cos(roll_rad), o.sin(roll_rad)
    cp, sp = o.cos(pitch_rad), o.sin(pitch_rad)
    return (cy * cp * vx_mps - (sy * cr + cy * sp * sr) * vy_mps,
            sy * cp * vx_mps + (cy * cr - sy * sp * sr) * vy_mps)


def euler_rates(wx_radps: Any, wy_radps: Any, wz_radps: Any, roll_rad: Any,
                pitch_rad: Any) -> tuple[Any, Any, Any]:
    """Rates (φ̇, θ̇, ψ̇) of roll, pitch and yaw for body angular rates (ω_x, ω_y, ω_z) [rad/s].

    φ̇ = ω_x − (ω_y sin φ + ω_z cos φ) tan θ, θ̇ = ω_z sin φ − ω_y cos φ,
    ψ̇ = (ω_y sin φ + ω_z cos φ) / cos θ — the z-y-x Euler kinematics written for this pitch
    sign (singular at θ = ±90°, which a rover never reaches).
    """
    o = ops(wx_radps, wy_radps, wz_radps, roll_rad, pitch_rad)
    cr, sr = o.cos(roll_rad), o.sin(roll_rad)
    q = wy_radps * sr + wz_radps * cr
    return (wx_radps - q * o.tan(pitch_rad), wz_radps * sr - wy_radps * cr,
            q / o.cos(pitch_rad))


__all__ = ["attitude_matrix", "gravity_in_body", "horizontal_velocity", "euler_rates"]
