"""Static normal loads of the four wheels of a rigid rover resting on the local surface plane.

Body frame: x forward, y left, z along the surface normal; the contact points lie in the plane
z = 0 at p_1 = (+l, +d), p_2 = (−l, +d), p_3 = (−l, −d), p_4 = (+l, −d) (docs/design.md §3) and the
centre of gravity at (0, 0, h), h = ``RoverParams.cg_height_m``.

Equilibrium of the rover under its weight m·g (g in body coordinates), the normal loads W_i
(along +z at p_i) and the in-plane wheel–soil forces (in z = 0, so they have no roll or pitch
moment about the point O below the CG):

- normal force:   Σ W_i = −m g_z
- roll moment:    Σ y_i W_i = h m g_y
- pitch moment:   Σ x_i W_i = h m g_x

so the in-plane gravity components, acting at the CG height, move the centre of pressure
p = h (g_x, g_y) / (−g_z) downhill and load the downhill wheels.

Four supports and three equations leave one statically indeterminate "warp" mode
(W_1 − W_2 + W_3 − W_4, loading one diagonal against the other). We assume the warp is zero:
both diagonals carry half the load, W_1 + W_3 = W_2 + W_4. This is the minimum-norm solution
(the warp vector (1, −1, 1, −1) is orthogonal to the three equations' rows) and the exact answer
for a rigid chassis on four equal, linear suspension springs on a plane, whose deflections, hence
loads, are an affine function of (x, y). With A = N/4, B = h m g_y/(4d), C = h m g_x/(4l):
W_1 = A + B + C, W_2 = A + B − C, W_3 = A − B − C, W_4 = A − B + C.

Lift-off: all four loads are ≥ 0 while |p_x|/l + |p_y|/d ≤ 1. Beyond that (but with p still
inside the wheel rectangle) the wheel opposite p would need a negative load: it lifts off
(W = 0) and the other three carry the load, now statically determinate (barycentric coordinates
of p in their triangle). The two solutions agree on the boundary, so loads are continuous. If p
leaves the wheel rectangle fewer than three wheels can carry the load: the rover tips over an
edge. The loads then returned are those with p clamped onto that edge (the two wheels of the edge
share the normal force), and the tipping flag is set.
"""

from __future__ import annotations

import math

import numpy as np

from slipctl.errors import ShapeError
from slipctl.params import RoverParams

# Wheel contact positions in units of (l, d), wheel order of docs/design.md §3.
_SX = (1.0, -1.0, -1.0, 1.0)
_SY = (1.0, 1.0, -1.0, -1.0)


def _loads_at(n_N: float, px: float, py: float, l_m: float, d_m: float) -> np.ndarray:
    """Loads for total normal force N with centre of pressure (px, py) inside the rectangle."""
    a = n_N / 4.0
    u, v = px / l_m, py / d_m  # normalised centre of pressure, |u|, |v| ≤ 1
    w = np.array([a * (1.0 + sx * u + sy * v) for sx, sy in zip(_SX, _SY, strict=True)])
    if abs(u) + abs(v) <= 1.0:
        return np.maximum(w, 0.0)  # only rounding can make a load negative here
    # One wheel would pull: the one diagonally opposite p (both signs against p).
    lifted = next(i for i in range(4) if _SX[i] * u <= 0.0 and _SY[i] * v <= 0.0)
    # The remaining three: the wheel k at the corner nearest p, at (sx, sy), and its two
    # neighbours. Barycentric weights of p in their triangle: the neighbour on the other axle
    # takes (1 − sx·u)/2 of N, the neighbour on the other side (1 − sy·v)/2, corner k the rest,
    # (sx·u + sy·v)/2; this satisfies both moment equations exactly.
    k = (lifted + 2) % 4
    sx, sy = _SX[k], _SY[k]
    out = np.zeros(4)
    i_x = next(i for i in range(4) if _SX[i] == -sx and _SY[i] == sy)   # same side, other axle
    i_y = next(i for i in range(4) if _SX[i] == sx and _SY[i] == -sy)   # same axle, other side
    out[i_x] = n_N * (1.0 - sx * u) / 2.0
    out[i_y] = n_N * (1.0 - sy * v) / 2.0
    out[k] = n_N * (sx * u + sy * v) / 2.0
    return np.maximum(out, 0.0)


def static_wheel_loads_checked(
    rover: RoverParams,
    gravity_body_mps2: np.ndarray,
    accel_body_mps2: np.ndarray | None = None,
) -> tuple[np.ndarray, bool]:
    """Normal wheel loads W_i [N] from the rigid rover's static equilibrium, and a tipping flag.

    See the module docstring for the equations, the zero-warp assumption and the lift-off rule.

    Parameters
    ----------
    rover
        Geometry (l, d), CG height and mass.
    gravity_body_mps2
        Gravity vector in body coordinates, shape (3,) [m/s²] (``TruthSample.gravity_body_mps2``);
        its magnitude is used as given.
    accel_body_mps2
        Optional body acceleration, shape (3,) [m/s²]; its inertial (d'Alembert) force −m·a is
        added to the weight (dynamic load transfer). ``None``: quasi-static, a = 0.

    Returns
    -------
    loads_N
        Shape (4,), wheel order 1 FL, 2 RL, 3 RR, 4 FR; each ≥ 0, summing to −m g_z.
    tipped
        True if fewer than three wheels can carry the load (centre of pressure outside the wheel
        rectangle) or if gravity does not press the rover onto the surface (g_z ≥ 0). Non-finite
        input gives NaN loads and ``tipped = True``; this function never raises for numbers.
    """
    g = np.asarray(gravity_body_mps2, dtype=float)
    if g.shape != (3,):
        raise ShapeError(f"gravity_body_mps2 must have shape (3,), got {g.shape}")
    if accel_body_mps2 is not None:
        a = np.asarray(accel_body_mps2, dtype=float)
        if a.shape != (3,):
            raise ShapeError(f"accel_body_mps2 must have shape (3,), got {a.shape}")
        g = g - a
    gx, gy, gz = (float(v) for v in g)
    if not (math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz)):
        return np.full(4, np.nan), True
    m = rover.mass_kg
    n_N = -m * gz
    if n_N <= 0.0:
        return np.zeros(4), True
    l_m, d_m, h = rover.half_wheelbase_m, rover.half_tread_m, rover.cg_height_m
    px = h * gx / -gz
    py = h * gy / -gz
    tipped = abs(px) > l_m or abs(py) > d_m
    if tipped:
        px = min(max(px, -l_m), l_m)
        py = min(max(py, -d_m), d_m)
    return _loads_at(n_N, px, py, l_m, d_m), tipped


def static_wheel_loads(
    rover: RoverParams,
    gravity_body_mps2: np.ndarray,
    accel_body_mps2: np.ndarray | None = None,
) -> np.ndarray:
    """Normal wheel loads W_i [N], shape (4,); :func:`static_wheel_loads_checked` without the flag.

    When the rover tips, the loads returned are the edge loads described in the module docstring;
    call :func:`static_wheel_loads_checked` to learn that it happened.
    """
    return static_wheel_loads_checked(rover, gravity_body_mps2, accel_body_mps2)[0]


def gravity_direction_from_attitude(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Unit vector of gravity in body coordinates for a roll and pitch, shape (3,).

    With roll φ (left side up positive) and pitch θ (nose up positive) as the simulator defines
    them (the body x axis rises by θ; tan φ is the ratio of the body y and z axes' heights),
    the world's up axis reads (sin θ, cos θ sin φ, cos θ cos φ) in body coordinates and gravity
    points the other way.
    """
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    return -np.array([sp, cp * sr, cp * cr])


def tipping_angles_rad(rover: RoverParams) -> tuple[float, float]:
    """Static tipping angles of the rigid rover: (atan(d/h), atan(l/h)) [rad].

    Tilted sideways by more than atan(d/h), or nose up/down by more than atan(l/h), the centre
    of pressure h·(g_x, g_y)/(−g_z) of the module docstring leaves the wheel rectangle and the
    rover tips over the downhill wheels' edge.
    """
    h = rover.cg_height_m
    return math.atan2(rover.half_tread_m, h), math.atan2(rover.half_wheelbase_m, h)


def tip_margin_rad(rover: RoverParams, gravity_body: np.ndarray) -> float:
    """Angle by which gravity may still turn before the rover tips statically [rad].

    The smallest of the two margins atan(d/h) − atan(|g_y|/(−g_z)) (side edges) and
    atan(l/h) − atan(|g_x|/(−g_z)) (front and rear edges): negative exactly where
    :func:`static_wheel_loads_checked` reports ``tipped`` (the centre of pressure outside the
    wheel rectangle, or gravity not pressing the rover onto the ground). NaN for non-finite
    input; never raises for numbers.

    Parameters
    ----------
    rover
        Geometry (l, d) and CG height h.
    gravity_body
        Gravity (any magnitude) in body coordinates, shape (3,).
    """
    g = np.asarray(gravity_body, dtype=float)
    if g.shape != (3,):
        raise ShapeError(f"gravity_body must have shape (3,), got {g.shape}")
    if not np.all(np.isfinite(g)):
        return math.nan
    gx, gy, gz = (float(v) for v in g)
    roll_tip, pitch_tip = tipping_angles_rad(rover)
    side = roll_tip - math.atan2(abs(gy), -gz)
    ends = pitch_tip - math.atan2(abs(gx), -gz)
    return min(side, ends)


def attitude_tip_margin_rad(rover: RoverParams, roll_rad: float | None,
                            pitch_rad: float | None) -> float:
    """:func:`tip_margin_rad` for an estimated roll and pitch [rad]; NaN if either is unknown."""
    if roll_rad is None or pitch_rad is None:
        return math.nan
    if not (math.isfinite(roll_rad) and math.isfinite(pitch_rad)):
        return math.nan
    return tip_margin_rad(rover, gravity_direction_from_attitude(roll_rad, pitch_rad))


__all__ = ["static_wheel_loads", "static_wheel_loads_checked", "gravity_direction_from_attitude",
           "tipping_angles_rad", "tip_margin_rad", "attitude_tip_margin_rad"]
