"""The simulator's ground truth at one time step, logged beside the measurements."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class TruthSample:
    """Ground truth at time ``t_s``. Wheel arrays have shape (4,) in the order of docs/design.md §3.

    Attributes
    ----------
    t_s
        Simulation time [s].
    x_m, y_m, z_m
        CG position (x, y horizontal; z the surface height below it) [m].
    yaw_rad, roll_rad, pitch_rad
        Attitude: yaw of the body x axis' horizontal projection, roll and pitch from the local
        surface normal [rad].
    vx_mps, vy_mps, yaw_rate_radps
        Body-frame twist in the local surface plane [m/s, m/s, rad/s].
    ax_mps2, ay_mps2
        Body-frame acceleration of the CG in the surface plane, a = v̇ + ω × v (finite difference
        of the twist plus the rotation term) [m/s²].
    gravity_body_mps2
        Gravity vector expressed in the body frame, shape (3,) [m/s²]; an ideal accelerometer
        reads acceleration minus this.
    steer_rad, omega_radps
        Actual (post-actuator) steering angles and wheel rates.
    slip_ratio, slip_angle_rad
        Wheel slip ratio s_i [I eq 15] and slip angle β_i [I eq 4].
    vehicle_slip_angle_rad
        β0 [I eq 1].
    load_N, drawbar_pull_N, lateral_force_N, torque_Nm, sinkage_m
        Wheel–soil quantities (NaN where the slip model does not compute them).
    traction_lost
        True if the slip model found no force equilibrium this step.
    tipped
        True if the static loads found fewer than three wheels able to carry the rover.
    """

    t_s: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    roll_rad: float
    pitch_rad: float
    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    ax_mps2: float
    ay_mps2: float
    gravity_body_mps2: np.ndarray
    steer_rad: np.ndarray
    omega_radps: np.ndarray
    slip_ratio: np.ndarray
    slip_angle_rad: np.ndarray
    vehicle_slip_angle_rad: float
    load_N: np.ndarray
    drawbar_pull_N: np.ndarray
    lateral_force_N: np.ndarray
    torque_Nm: np.ndarray
    sinkage_m: np.ndarray
    traction_lost: bool = False
    tipped: bool = False
