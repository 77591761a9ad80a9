"""Four-wheel kinematics with slip, and the slip-compensated inverse kinematics of [I].

Written once for NumPy and CasADi: every function takes NumPy arrays (wheel quantities in the last
axis, length 4, broadcasting over leading axes) or CasADi expressions (wheel quantities as 4×1
column vectors, body quantities as scalars). Wheel order and frames as docs/design.md §3: 1 front-left
(+l, +d), 2 rear-left (−l, +d), 3 rear-right (−l, −d), 4 front-right (+l, −d); body x forward,
y left; steering angles positive to the left.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np

from slipctl._backend import clip, is_symbolic, ops, sign_nonneg
from slipctl.params import RoverParams
from slipctl.slip import slip_ratio, travel_velocity

FRONT = np.array([True, False, False, True])  # wheels 1 and 4
REAR = ~FRONT


def wheel_offsets(half_wheelbase_m: float, half_tread_m: float) -> np.ndarray:
    """Body-frame positions of the four wheels relative to the CG, shape (4, 2) [m] [I eqs 7–8]."""
    l, d = half_wheelbase_m, half_tread_m
    return np.array([[l, d], [-l, d], [-l, -d], [l, -d]], dtype=float)


def rover_wheel_offsets(rover: RoverParams) -> np.ndarray:
    """:func:`wheel_offsets` of a rover."""
    return wheel_offsets(rover.half_wheelbase_m, rover.half_tread_m)


def _cols(o: Any, offsets: np.ndarray) -> tuple[Any, Any]:
    offsets = np.asarray(offsets, dtype=float)
    return o.const(offsets[:, 0]), o.const(offsets[:, 1])


def _body(o: Any, x: Any) -> Any:
    """Body scalars broadcast against the wheel axis (NumPy: add a trailing axis)."""
    return x if o.name == "casadi" else np.asarray(x, dtype=float)[..., None]


def wheel_velocities(vx_mps: Any, vy_mps: Any, yaw_rate_radps: Any,
                     offsets: np.ndarray) -> tuple[Any, Any]:
    """Body-frame velocity of each wheel centre for a body twist, v_i = v + ω ẑ × p_i.

    Returns
    -------
    (v_ix, v_iy) in the body frame [m/s], each with a wheel axis of 4.
    """
    o = ops(vx_mps, vy_mps, yaw_rate_radps)
    px, py = _cols(o, offsets)
    vx, vy, w = _body(o, vx_mps), _body(o, vy_mps), _body(o, yaw_rate_radps)
    return vx - w * py, vy + w * px


def to_wheel_frame(v_bx: Any, v_by: Any, steer_rad: Any) -> tuple[Any, Any]:
    """Rotate body-frame wheel velocities into each wheel's frame (x along the wheel heading).

    Returns (v_long, v_lat) [m/s].
    """
    o = ops(v_bx, v_by, steer_rad)
    c, s = o.cos(steer_rad), o.sin(steer_rad)
    return c * v_bx + s * v_by, -s * v_bx + c * v_by


def from_wheel_frame(v_long: Any, v_lat: Any, steer_rad: Any) -> tuple[Any, Any]:
    """Rotate wheel-frame velocities back into the body frame (inverse of :func:`to_wheel_frame`)."""
    o = ops(v_long, v_lat, steer_rad)
    c, s = o.cos(steer_rad), o.sin(steer_rad)
    return c * v_long - s * v_lat, s * v_long + c * v_lat


def twist_matrix(offsets: np.ndarray) -> np.ndarray:
    """The 8×3 map A from body twist (v_x, v_y, ω) to stacked wheel velocities.

    Rows 0–3 give v_ix, rows 4–7 give v_iy.
    """
    offsets = np.asarray(offsets, dtype=float)
    a = np.zeros((8, 3))
    a[:4, 0] = 1.0
    a[:4, 2] = -offsets[:, 1]
    a[4:, 1] = 1.0
    a[4:, 2] = offsets[:, 0]
    return a


@lru_cache(maxsize=16)
def _twist_maps(offsets_key: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(A, pinv(A)) for wheel offsets given as a flat tuple (memoised: constant per rover)."""
    a = twist_matrix(np.array(offsets_key).reshape(4, 2))
    a.setflags(write=False)
    pinv = np.linalg.pinv(a)
    pinv.setflags(write=False)
    return a, pinv


def twist_from_wheel_velocities(v_bx: Any, v_by: Any,
                                offsets: np.ndarray) -> tuple[Any, Any, Any, Any]:
    """Least-squares rigid-body twist of four wheel velocity vectors, and its residual.

    Four wheel velocity vectors are 8 numbers, a planar rigid body has 3 degrees of freedom: the
    twist is the least-squares solution (a constant 3×8 pseudo-inverse) and the residual norm
    measures how much the wheels fight each other (docs/design.md §7).

    Parameters
    ----------
    v_bx, v_by
        Body-frame wheel velocities, wheel axis of 4 [m/s].
    offsets
        Wheel positions, shape (4, 2) [m].

    Returns
    -------
    (v_x, v_y, ω, residual) — residual is the 2-norm of the 8 velocity misfits [m/s].
    """
    o = ops(v_bx, v_by)
    a, pinv = _twist_maps(tuple(np.asarray(offsets, dtype=float).ravel().tolist()))  # 8×3, 3×8
    if o.name == "casadi":
        import casadi as ca

        stacked = ca.vertcat(v_bx, v_by)
        t = ca.DM(pinv) @ stacked
        r = stacked - ca.DM(a) @ t
        return t[0], t[1], t[2], ca.sqrt(ca.sumsqr(r))
    stacked = np.concatenate([np.asarray(v_bx, float), np.asarray(v_by, float)], axis=-1)
    t = stacked @ pinv.T
    r = stacked - t @ a.T
    return t[..., 0], t[..., 1], t[..., 2], np.linalg.norm(r, axis=-1)


def slip_angle(v_long: Any, v_lat: Any, still_speed_mps: float = 0.0) -> Any:
    """Slip angle atan(v_lat / v_long) [I eqs 1, 4], in [−π/2, π/2] [rad].

    Computed as atan2(v_lat·sgn(v_long), |v_long|) so that a wheel or body moving backwards still
    gets the angle of the printed formula, and v_long = 0 gives ±π/2 instead of a division by 0.
    Both the vehicle slip angle β0 (body velocities) and wheel slip angles β_i (wheel-frame
    velocities) use it.

    The angle of a velocity is undefined at rest (0 by atan2's convention) and its derivative is
    0/0 there. With ``still_speed_mps`` > 0 the angle of a velocity slower than it is 0, with a
    zero derivative in a CasADi graph: the inputs are made safe before atan2, so that no branch
    evaluates 0/0 (the slip EKF's Jacobians at a body at rest over turning wheels were NaN,
    docs/design.md §9.4).
    """
    o = ops(v_long, v_lat)
    if still_speed_mps > 0.0:
        still = v_long * v_long + v_lat * v_lat < still_speed_mps ** 2
        v_long, v_lat = o.where(still, 1.0, v_long), o.where(still, 0.0, v_lat)
    return o.atan2(v_lat * sign_nonneg(o, v_long), o.abs(v_long))


def wheel_slips(vx_mps: Any, vy_mps: Any, yaw_rate_radps: Any, steer_rad: Any, omega_radps: Any,
                offsets: np.ndarray, r_s_m: float,
                still_speed_mps: float = 0.0) -> tuple[Any, Any, Any]:
    """Slip ratios s_i [I eq 15], wheel slip angles β_i [I eq 4] and β0 [I eq 1] of a twist.

    ``still_speed_mps``: below this speed a slip angle is 0 (:func:`slip_angle`).

    Returns
    -------
    (s, β, β0): s and β with a wheel axis of 4, β0 a body quantity.
    """
    v_bx, v_by = wheel_velocities(vx_mps, vy_mps, yaw_rate_radps, offsets)
    v_long, v_lat = to_wheel_frame(v_bx, v_by, steer_rad)
    return (slip_ratio(v_long, omega_radps, r_s_m), slip_angle(v_long, v_lat, still_speed_mps),
            slip_angle(vx_mps, vy_mps, still_speed_mps))


def wheel_velocities_from_slips(omega_radps: Any, slip: Any, slip_angle_rad: Any, steer_rad: Any,
                                r_s_m: float) -> tuple[Any, Any]:
    """Body-frame velocity of each wheel that turns at ω with slip s and slip angle β.

    v_long = r_s ω (1 − s) (or r_s ω / (1 + s) when skidding) [D eq 7], v_lat = v_long tan β,
    rotated by the steering angle. The inverse of :func:`wheel_slips` for one wheel.
    """
    o = ops(omega_radps, slip, slip_angle_rad, steer_rad)
    v_long = travel_velocity(omega_radps, slip, r_s_m)
    return from_wheel_frame(v_long, v_long * o.tan(slip_angle_rad), steer_rad)


# --- Slip-compensated inverse kinematics of the paper's law [I eqs 7–16] -----------------------


def desired_wheel_velocities(v_d_mps: Any, theta_d_rad: Any, yaw_rad: Any, theta_dot_d: Any,
                             offsets: np.ndarray) -> tuple[Any, Any]:
    """World-frame wheel velocities of a body moving at v_d along θ_d and turning at θ̇_d.

    ẋ_i = v_d cos θ_d + Ẋ_i, ẏ_i = v_d sin θ_d + Ẏ_i with Ẋ_i = −(p_x sin θ0 + p_y cos θ0) θ̇_d and
    Ẏ_i = (p_x cos θ0 − p_y sin θ0) θ̇_d: the time derivative of the wheel offsets of [I eqs 7–8]
    under a turn rate θ̇_d. (The printed [I eq 10] has minus signs before Ẋ_i, Ẏ_i; the rigid-body
    relation [I eqs 7–8] and [I eq 14] need plus — docs/design.md §7.)

    ``theta_dot_d`` has a wheel axis (u_p on the front pair, u_β on the rear pair [I eq 11]).
    """
    o = ops(v_d_mps, theta_d_rad, yaw_rad, theta_dot_d)
    px, py = _cols(o, offsets)
    th0, thd, vd = _body(o, yaw_rad), _body(o, theta_d_rad), _body(o, v_d_mps)
    x_dot = -(px * o.sin(th0) + py * o.cos(th0)) * theta_dot_d
    y_dot = (px * o.cos(th0) - py * o.sin(th0)) * theta_dot_d
    return vd * o.cos(thd) + x_dot, vd * o.sin(thd) + y_dot


def paper_steering(v_d_mps: Any, theta_d_rad: Any, yaw_rad: Any, theta_dot_d: Any,
                   wheel_slip_angle_rad: Any, offsets: np.ndarray) -> Any:
    """Desired steering angles δ_di of [I eq 10] (sign-corrected, docs/design.md §7).

    δ_di = atan2(v_d sin θ_d + Ẏ_i, v_d cos θ_d + Ẋ_i) − θ_d − β_i, wrapped to (−π, π]. The
    reference direction is θ_d as printed (not θ0): this is what turns a heading error into
    lateral motion back toward the path.
    """
    o = ops(v_d_mps, theta_d_rad, yaw_rad, theta_dot_d, wheel_slip_angle_rad)
    xd, yd = desired_wheel_velocities(v_d_mps, theta_d_rad, yaw_rad, theta_dot_d, offsets)
    delta = o.atan2(yd, xd) - _body(o, theta_d_rad) - wheel_slip_angle_rad
    return wrap_angle(delta)


def paper_wheel_rate(v_d_mps: Any, theta_d_rad: Any, yaw_rad: Any, theta_dot_d: Any,
                     wheel_slip_angle_rad: Any, offsets: np.ndarray, r_m: float) -> Any:
    """Desired wheel rates ω_di = |v_i| cos β_i / r [I eqs 12–14] [rad/s].

    |v_i| is the magnitude of the desired wheel velocity (:func:`desired_wheel_velocities`); the
    magnitude form is [I eq 14] without its case split at θ_d = π/4.
    """
    o = ops(v_d_mps, theta_d_rad, yaw_rad, theta_dot_d, wheel_slip_angle_rad)
    xd, yd = desired_wheel_velocities(v_d_mps, theta_d_rad, yaw_rad, theta_dot_d, offsets)
    return o.hypot(xd, yd) * o.cos(wheel_slip_angle_rad) / r_m


#: Smallest divisor 1 − (s_ref − s_i) of the slip regulation [I eq 16]: the regulation at most
#: doubles a wheel's rate. Without a floor the divisor reaches 0 at s_i = s_ref − 1 (a wheel
#: skidding at s_i ≈ −0.9 for s_ref = 0.1) and turns negative below it, which would divide by
#: zero or reverse the wheel (docs/design.md §7).
SLIP_REGULATION_MIN_DIVISOR = 0.5


def slip_regulation_divisor(slip: Any, s_ref: float) -> Any:
    """The divisor 1 − (s_ref − s_i) of [I eq 16], bounded below by
    :data:`SLIP_REGULATION_MIN_DIVISOR`.

    The slip ratio is first clipped to its defined range [−1, 1] [I eq 15], so the divisor lies
    in [0.5, 2 − s_ref]. With NumPy input a non-finite slip counts as s_ref (divisor 1: no
    regulation, the wheel keeps its kinematic rate).
    """
    o = ops(slip)
    if o.name == "numpy":
        slip = np.asarray(slip, dtype=float)
        slip = np.where(np.isfinite(slip), slip, s_ref)
    return o.fmax(1.0 - (s_ref - clip(o, slip, -1.0, 1.0)), SLIP_REGULATION_MIN_DIVISOR)


def slip_regulation_bounded(slip: Any, s_ref: float) -> np.ndarray:
    """Where the bounds of :func:`slip_regulation_divisor` change [I eq 16] (NumPy only).

    True for a non-finite slip, a slip outside [−1, 1] and a slip whose divisor
    1 − (s_ref − s_i) is below :data:`SLIP_REGULATION_MIN_DIVISOR`.
    """
    s = np.asarray(slip, dtype=float)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(s) & (np.abs(s) <= 1.0) & (1.0 - (s_ref - s) >= SLIP_REGULATION_MIN_DIVISOR)
    return ~ok


def slip_regulated_rate(omega_d_radps: Any, slip: Any, s_ref: float,
                        omega_limit_radps: float | None = None) -> Any:
    """Slip regulation ω̂_di = ω_di / (1 − (s_ref − s_i)) [I eq 16] [rad/s], bounded.

    The divisor is :func:`slip_regulation_divisor` (never below
    :data:`SLIP_REGULATION_MIN_DIVISOR`, so ω̂ keeps the sign of ω_d and is at most 2 ω_d);
    with ``omega_limit_radps`` the result is also clipped to ±limit. Use
    :func:`slip_regulation_bounded` to report where the bounds acted.
    """
    o = ops(omega_d_radps, slip)
    out = omega_d_radps / slip_regulation_divisor(slip, s_ref)
    if omega_limit_radps is not None:
        out = clip(o, out, -omega_limit_radps, omega_limit_radps)
    return out


def speed_compensating_rate(v_long_mps: Any, slip: Any, r_m: float) -> Any:
    """Variant of [I eq 16] that restores the travel speed: ω = v_ix / (r (1 − s_i)) [rad/s].

    Not the paper's law; offered for comparison (docs/design.md §7). Slip is capped at 0.95 so that a
    stalled wheel does not demand an infinite rate.
    """
    o = ops(v_long_mps, slip)
    return v_long_mps / (r_m * (1.0 - o.fmin(slip, 0.95)))


def slip_limited_speed(v_ref_mps: float, slip: Any, slip_max: float) -> float:
    """Reference speed slowed where the slip exceeds its limit [m/s] (NumPy only).

    v = v_ref min(1, (1 − s̄) / (1 − s_max)), s̄ the mean of the finite slip ratios, clipped to
    [0, 0.95]. At s̄ ≤ s_max the speed is v_ref; above, the wheels turn no faster than moving at
    v_ref with slip s_max needs, r ω = v_ref / (1 − s_max), instead of faster and faster with
    the slip (ω = v / (r (1 − s))). The speed counterpart of the slip regulation of [I eq 16],
    which slows the paper's law's wheels as their slip grows (docs/design.md §10.3).
    """
    s = np.asarray(slip, dtype=float)
    s = s[np.isfinite(s)]
    if s.size == 0 or slip_max >= 1.0:
        return float(v_ref_mps)
    mean = float(np.clip(np.mean(s), 0.0, 0.95))
    return float(v_ref_mps) * min(1.0, (1.0 - mean) / (1.0 - slip_max))


def slip_limited_wheel_rate(v_ref_mps: float, curvature_1pm: float, offsets: np.ndarray,
                            r_s_m: float, slip_max: float) -> float:
    """Fastest wheel rate worth commanding on loose soil [rad/s] (NumPy only).

    ω_cap = v_ref max_i |(1 − κ p_y,i, κ p_x,i)| / (r_s (1 − s_max)): the rate at which the
    outermost wheel of a body moving at v_ref along a path of curvature κ (rigid-body wheel
    speeds v_ref (1 − κ p_y, κ p_x), [I eqs 7–8]) travels at its speed with the slip limit
    s_max [D eq 7]. A model that holds the slip fixed sees only more speed in a faster wheel; on
    loose soil beyond the slip limit the extra rate goes mostly into slip and sinkage, and the
    wheel digs in (docs/design.md §10.3). ``inf`` for s_max ≥ 1.

    Parameters
    ----------
    v_ref_mps
        Reference body speed [m/s].
    curvature_1pm
        Path curvature κ [1/m] (either sign; the sharpest of a preview, say).
    offsets
        Wheel offsets (4×2) [m].
    r_s_m
        Shearing radius [m].
    slip_max
        Slip-ratio limit s_max (the MER limit 0.4).
    """
    if slip_max >= 1.0:
        return math.inf
    # The wheel speeds per unit body speed: the twist (1, 0, κ) through the rigid-body map.
    ux, uy = wheel_velocities(1.0, 0.0, float(curvature_1pm), np.asarray(offsets, dtype=float))
    ratio = float(np.max(np.hypot(ux, uy)))
    return float(v_ref_mps) * ratio / (r_s_m * (1.0 - slip_max))


def wrap_angle(a: Any) -> Any:
    """Wrap angles to (−π, π] (NumPy or CasADi)."""
    if is_symbolic(a):
        import casadi as ca

        return ca.atan2(ca.sin(a), ca.cos(a))
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)
