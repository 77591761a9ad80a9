"""The slip EKF's process and measurement models, built once as CasADi functions.

Every equation comes from the shared core: the wheel kinematics and slip definitions of
:mod:`slipctl.kinematics` ([I eqs 1, 4, 7–8, 15], [D eq 7]) and the slope attitude kinematics
of :mod:`slipctl.attitude`; this module only strings them together on CasADi symbols and asks
CasADi for the Jacobians (docs/design.md §9.4). The state is

====  ==========  =========================================================
 i    name        meaning
====  ==========  =========================================================
 0-2  x, y, ψ     CG position (horizontal) [m], heading [rad]
 3-5  v_x, v_y, ω body twist in the surface plane [m/s, m/s, rad/s]
 6    b_g         gyro z bias [rad/s]
 7-8  φ, θ        roll, pitch [rad]
 9    b_s         bias of the terramechanics inversion's slip [-]
10-13 δ_i         steering angles [rad]
14-17 ω_i         wheel rates [rad/s]
18-19 ṡ, β̇        common drift rate of the wheels' slip ratios and slip angles [1/s, rad/s]
20-23 e_i         error of the inversion's slip from the soil under wheel i [-]
24-27 o_i         steering zero error: where wheel i points when its servo has reached the
                  commanded angle, less that angle [rad]
28    e_vo        scale error of the visual odometry: it measures (1 + e_vo)(v_x, v_y) [-]
====  ==========  =========================================================

b_s is the part of the inversion's error that all wheels share (the estimator's soil model is
off as a whole); e_i is the part that belongs to the ground under one wheel (patchy soil). e_i
is a first-order Gauss–Markov process in the distance the wheel travels over the ground: it
forgets its value over a correlation length ℓ of travel, e_i ← e_i exp(−|v_i| dt / ℓ), v_i the
wheel centre's ground velocity (docs/design.md §9.4).

The servo drives each wheel toward the commanded angle plus its zero error o_i (trim,
alignment): without o_i the model would pull every steering angle toward the command between
two encoder samples, and the held-slip map would turn the twist with it each time.

e_vo is a random constant (the camera's height over the ground turns pixels into metres), which
the filter keeps as a consider state: in the covariance, never estimated (docs/design.md §9.6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from slipctl.attitude import euler_rates, gravity_in_body, horizontal_velocity
from slipctl.kinematics import (
    from_wheel_frame,
    to_wheel_frame,
    twist_from_wheel_velocities,
    wheel_slips,
    wheel_velocities,
)
from slipctl.slip import travel_velocity
from slipctl.terramechanics import SLIP_ANGLE_MAX_RAD

N_STATE = 29
#: Lowest slip ratio the held-slip map propagates. A skidding wheel's travel velocity is
#: r_s ω / (1 + s) [D eq 7]: at s = −1 (a locked wheel dragged by the others) it does not
#: follow from ω at all, and near it a wheel turning at 1 mm/s would be given metres per second
#: (seen: a wheel commanded to stop took the force balance's start slip −1, and the predicted
#: twist went to 1e41 in three IMU periods). At −0.9 a wheel moves at most ten times its rim
#: speed in the prediction; the measurements correct the rest (docs/design.md §9.4).
SKID_SLIP_MIN = -0.9
#: Largest slip angle the held-slip map propagates [rad]. A wheel's lateral velocity is
#: v_long tan β [I eq 4], unbounded at β = ±90° (a wheel sliding straight sideways, v_long = 0):
#: a slip-angle drift that carried β across 90°, or a slip-ratio drift that carried s past 1,
#: turned a wheel at v_long ≈ 0 into one moving at 1e12 m/s. The held slip ratio stays within
#: [SKID_SLIP_MIN, 1] and the slip angle within ±89° (tan 57).
HELD_SLIP_ANGLE_MAX_RAD = float(np.radians(89.0))
#: Below this speed over the ground [m/s] the model takes a wheel's or the body's slip angle as
#: 0 (:func:`slipctl.kinematics.slip_angle`). A velocity's angle has the derivative 0/0 at rest:
#: with the wheels turning under a body exactly at rest (a stalled start, every wheel at s = 1)
#: every prediction's Jacobian was NaN, and the filter, restored to that same state each time,
#: stopped predicting (one 20° run: 657 restores). At 1 µm/s the lateral velocity the angle
#: carries is far below any sensor's resolution.
STILL_SPEED_MPS = 1e-6
IX, IY, IPSI, IVX, IVY, IW, IBG, IROLL, IPITCH, IBS = range(10)
ISTEER = slice(10, 14)
IOMEGA = slice(14, 18)
ISDOT, IBDOT = 18, 19
ISOIL = slice(20, 24)
IOFF = slice(24, 28)
IVOS = 28
STATE_NAMES = ("x", "y", "yaw", "vx", "vy", "yaw_rate", "gyro_bias", "roll", "pitch",
               "inversion_bias", "steer1", "steer2", "steer3", "steer4", "omega1", "omega2",
               "omega3", "omega4", "slip_rate", "slip_angle_rate", "soil1", "soil2", "soil3",
               "soil4", "steer_zero1", "steer_zero2", "steer_zero3", "steer_zero4", "vo_scale")


@dataclass(frozen=True)
class ModelFunctions:
    """The compiled CasADi functions of one rover geometry (see :func:`model_functions`)."""

    process: ca.Function       # (x, u_cmd[8], gyro_xy[2], dt, start[8], hold[4])
    #                            -> (x⁺, ∂x⁺/∂x, ∂x⁺/∂start, ∂x⁺/∂w_actuators)
    slips: ca.Function         # x -> (s[4] β[4] β0 as 9-vector, ∂/∂x dense)
    imu: ca.Function           # x -> ((ω + b_g, f_x, f_y, f_z), ∂/∂x dense)


def _unpack(x: Any) -> dict[str, Any]:
    return {"x": x[IX], "y": x[IY], "psi": x[IPSI], "vx": x[IVX], "vy": x[IVY], "w": x[IW],
            "bg": x[IBG], "roll": x[IROLL], "pitch": x[IPITCH], "bs": x[IBS],
            "steer": x[ISTEER], "omega": x[IOMEGA], "sdot": x[ISDOT], "bdot": x[IBDOT],
            "soil": x[ISOIL], "off": x[IOFF], "vo_scale": x[IVOS]}


@lru_cache(maxsize=8)
def model_functions(offsets_key: tuple[float, ...], r_s_m: float, steer_rate_radps: float,
                    wheel_tau_s: float, min_wheel_speed_mps: float, gravity_mps2: float,
                    slip_rate_tau_s: float, soil_length_m: float,
                    steer_tau_s: float = 0.0) -> ModelFunctions:
    """Build the process, slip and IMU functions with their Jacobians (memoised per rover).

    Parameters
    ----------
    offsets_key
        Wheel offsets (4×2, flattened) [m].
    r_s_m
        Shearing radius of the slip definition [m].
    steer_rate_radps
        Steering rate limit of the estimator's servo model [rad/s].
    wheel_tau_s
        Time constant of the estimator's wheel-motor model [s].
    min_wheel_speed_mps
        Below this circumferential speed a wheel's slip is undefined; the held-slip map uses
        the process input ``start`` = (s_1..4, β_1..4) for it (the slips a wheel starting from
        rest is expected to take), and the process also returns the Jacobian with respect to
        ``start`` so that its uncertainty enters the prediction. A wheel whose process input
        ``hold`` is 1 (one held at rest while another turns) instead keeps the ground velocity
        of its centre.
    gravity_mps2
        Gravitational acceleration [m/s²].
    slip_rate_tau_s
        Correlation time of the slip drift rates ṡ, β̇ (they decay as exp(−t/τ)) [s].
    soil_length_m
        Correlation length ℓ of the per-wheel soil error e_i over the wheel's travel [m].
    steer_tau_s
        Time constant of the estimator's steering-servo model [s]: each servo closes a
        fraction 1 − exp(−dt/τ) of its error per step, at most the rate limit's step
        (the simulator's servos, docs/design.md §8.6); 0: the rate limit alone.
    """
    offsets = np.array(offsets_key).reshape(4, 2)
    x = ca.SX.sym("x", N_STATE)
    u = ca.SX.sym("u", 8)
    gxy = ca.SX.sym("gxy", 2)
    dt = ca.SX.sym("dt")
    start = ca.SX.sym("start", 8)
    hold = ca.SX.sym("hold", 4)
    w_act = ca.SX.sym("w_act", 8)  # actuator model error, evaluated at 0 for its Jacobian
    p = _unpack(x)
    steer, omega = p["steer"], p["omega"]
    # Actuators: a servo with a first-order position loop toward the commanded angle (plus the
    # wheel's zero error), no faster than the rate limit, and a first-order wheel motor.
    step = steer_rate_radps * dt
    closes = 1.0 - ca.exp(-dt / steer_tau_s) if steer_tau_s > 0.0 else 1.0
    err = closes * (u[:4] + p["off"] - steer)
    steer_now = steer + ca.fmin(ca.fmax(err, -step), step) + w_act[:4]
    # The rest of the process sees the new angles through this stand-in, so that their
    # Jacobian can be the servo's secant instead of its tangent (below).
    steer_new = ca.SX.sym("steer_new", 4)
    omega_new = omega + (u[4:] - omega) * (1.0 - ca.exp(-dt / wheel_tau_s)) + w_act[4:]
    # Held slip: the wheels keep their slip ratio and slip angle while steering and wheel rates
    # change, so the twist follows the actuators through the shared kinematics.
    s, beta, _ = wheel_slips(p["vx"], p["vy"], p["w"], steer, omega, offsets, r_s_m,
                             STILL_SPEED_MPS)
    moving = ca.fabs(omega) * r_s_m > min_wheel_speed_mps
    # ... up to their common drift: a wheel's slip changes at ṡ, its slip angle at β̇.
    s = ca.fmin(ca.fmax(ca.if_else(moving, s + p["sdot"] * dt, start[:4]), SKID_SLIP_MIN), 1.0)
    beta = ca.fmin(ca.fmax(ca.if_else(moving, beta + p["bdot"] * dt, start[4:]),
                           -HELD_SLIP_ANGLE_MAX_RAD), HELD_SLIP_ANGLE_MAX_RAD)
    # v_lat = v_long tan β grows without bound toward β = ±90°: a wheel sliding nearly
    # sideways that spins up would be carried sideways tens of times faster. Beyond the
    # contact model's slip angles the held lateral velocity is kept within the wheel's present
    # one (the map is unchanged wherever |β| ≤ SLIP_ANGLE_MAX_RAD or the lateral velocity
    # does not grow).
    v_long = travel_velocity(omega_new, s, r_s_m)
    gbx, gby = wheel_velocities(p["vx"], p["vy"], p["w"], offsets)
    _, lat_now = to_wheel_frame(gbx, gby, steer)
    lat_max = ca.fmax(ca.fabs(lat_now), ca.fabs(v_long) * math.tan(SLIP_ANGLE_MAX_RAD))
    v_lat = ca.fmin(ca.fmax(v_long * ca.tan(beta), -lat_max), lat_max)
    vbx, vby = from_wheel_frame(v_long, v_lat, steer_new)
    # A wheel held at rest while another turns (stuck, or commanded to stop) is dragged: it
    # has no slip to keep, and its centre keeps the ground velocity it has. Taken at its
    # start slip instead, its velocity r_s ω (1 − s) ≈ 0 pulled the fitted twist toward rest
    # at every step (docs/design.md §9.4).
    held = hold > 0.5
    vbx, vby = ca.if_else(held, gbx, vbx), ca.if_else(held, gby, vby)
    vx2, vy2, w2, _ = twist_from_wheel_velocities(vbx, vby, offsets)
    # Pose and attitude over dt at the mean twist (the simulator's motion is smooth in a step).
    vxm, vym, wm = 0.5 * (p["vx"] + vx2), 0.5 * (p["vy"] + vy2), 0.5 * (p["w"] + w2)
    droll, dpitch, dpsi = euler_rates(gxy[0], gxy[1], wm, p["roll"], p["pitch"])
    psi_mid = p["psi"] + 0.5 * dt * dpsi
    ux, uy = horizontal_velocity(vxm, vym, psi_mid, p["roll"], p["pitch"])
    decay = ca.exp(-dt / slip_rate_tau_s)
    # The soil error of each wheel forgets itself over ℓ of the wheel's travel over the ground.
    travel = dt * ca.sqrt(gbx * gbx + gby * gby + 1e-12)
    soil_new = p["soil"] * ca.exp(-travel / soil_length_m)
    x_new = ca.vertcat(p["x"] + dt * ux, p["y"] + dt * uy, p["psi"] + dt * dpsi, vx2, vy2, w2,
                       p["bg"], p["roll"] + dt * droll, p["pitch"] + dt * dpitch, p["bs"],
                       steer_new, omega_new, p["sdot"] * decay, p["bdot"] * decay, soil_new,
                       p["off"], p["vo_scale"])
    # The servo's rate limit is linearised by its secant, the step taken over the error to its
    # target (the loop's fraction inside the limit, step / |error| beyond it), not by its
    # tangent, which is 0 beyond
    # the limit: with the tangent, a wheel whose zero error is off by more than one step while
    # its angle holds still (a start, a settled command) left the encoders no way to correct
    # the zero error, the filter's servo forever slewing toward a wrong target that the
    # encoders kept undoing (docs/design.md §9.4).
    secant = closes * step / ca.fmax(ca.fabs(err), step)
    d_steer = ca.jacobian(steer, x)
    jac_steer_x = d_steer + ca.diag(secant) @ (ca.jacobian(p["off"], x) - d_steer)
    jac_steer_w = ca.horzcat(ca.SX.eye(4), ca.SX.zeros(4, 4))
    through = ca.jacobian(x_new, steer_new)
    # The actuator error enters before the held-slip map, so the twist moves with it: an
    # encoder that corrects a steering angle corrects the velocity direction too.
    jac_x = ca.jacobian(x_new, x) + through @ jac_steer_x
    jac_w = ca.jacobian(x_new, w_act) + through @ jac_steer_w
    jac_s = ca.jacobian(x_new, start)
    x_new, jac_x, jac_w, jac_s = (
        ca.substitute(ca.substitute(e, steer_new, steer_now), w_act, ca.DM.zeros(8))
        for e in (x_new, jac_x, jac_w, jac_s))
    process = ca.Function("ekf_process", [x, u, gxy, dt, start, hold],
                          [x_new, ca.densify(jac_x), ca.densify(jac_s), ca.densify(jac_w)])
    # Slips of the state [I eqs 1, 4, 15].
    s_x, b_x, b0_x = wheel_slips(p["vx"], p["vy"], p["w"], steer, omega, offsets, r_s_m,
                                 STILL_SPEED_MPS)
    sl = ca.vertcat(s_x, b_x, b0_x)
    slips = ca.Function("ekf_slips", [x], [sl, ca.densify(ca.jacobian(sl, x))])
    # Gyro z and accelerometer: f = a − g with a = ω × v (quasi-static: v̇ ≈ 0).
    gx, gy, gz = gravity_in_body(p["roll"], p["pitch"], gravity_mps2)
    h_imu = ca.vertcat(p["w"] + p["bg"], -p["w"] * p["vy"] - gx, p["w"] * p["vx"] - gy, -gz)
    imu = ca.Function("ekf_imu", [x], [h_imu, ca.densify(ca.jacobian(h_imu, x))])
    return ModelFunctions(process=process, slips=slips, imu=imu)


__all__ = ["N_STATE", "SKID_SLIP_MIN", "HELD_SLIP_ANGLE_MAX_RAD", "STILL_SPEED_MPS",
           "STATE_NAMES", "ModelFunctions", "model_functions", "IX", "IY", "IPSI", "IVX", "IVY",
           "IW", "IBG", "IROLL", "IPITCH", "IBS", "ISTEER", "IOMEGA", "ISDOT", "IBDOT", "ISOIL",
           "IOFF", "IVOS"]
