"""Static wheel loads of the rigid four-wheel rover (slipctl.loads)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.attitude import body_axes, gravity_in_body
from sim.terrain import PlaneTerrain
from slipctl.errors import ShapeError
from slipctl.loads import static_wheel_loads, static_wheel_loads_checked
from slipctl.params import RoverParams

ROVER = RoverParams.ishigami_testbed()  # l 0.22, d 0.15, h 0.12, m 13.5
X = np.array([1.0, -1.0, -1.0, 1.0]) * ROVER.half_wheelbase_m
Y = np.array([1.0, 1.0, -1.0, -1.0]) * ROVER.half_tread_m


def _residuals(rover: RoverParams, g: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Force and moment balance residuals [N, N·m, N·m] about the point below the CG."""
    m, h = rover.mass_kg, rover.cg_height_m
    x = np.array([1.0, -1.0, -1.0, 1.0]) * rover.half_wheelbase_m
    y = np.array([1.0, 1.0, -1.0, -1.0]) * rover.half_tread_m
    return np.array([w.sum() + m * g[2], y @ w - h * m * g[1], x @ w - h * m * g[0]])


def test_flat_ground_equal_loads() -> None:
    w, tipped = static_wheel_loads_checked(ROVER, np.array([0.0, 0.0, -9.81]))
    np.testing.assert_allclose(w, 13.5 * 9.81 / 4, rtol=1e-12)
    assert not tipped


def test_side_slope_hand_case() -> None:
    # 10° side slope, left side up: g_body = (0, −g sin10°, −g cos10°).
    # N = 13.5·9.81·cos10° = 130.4230 N, A = N/4 = 32.6058 N,
    # B = h m g_y / (4d) = 0.12·13.5·(−9.81·sin10°)/0.6 = −4.59942 N.
    # Left wheels A + B = 28.0063 N, right (downhill) wheels A − B = 37.2052 N.
    a = math.radians(10.0)
    g = np.array([0.0, -9.81 * math.sin(a), -9.81 * math.cos(a)])
    w = static_wheel_loads(ROVER, g)
    np.testing.assert_allclose(w, [28.006334, 28.006334, 37.205173, 37.205173], rtol=1e-6)


def test_pitch_hand_case() -> None:
    # Nose up 8° on a slope: g_body = (−g sin8°, 0, −g cos8°); C = h m g_x/(4l).
    # N = 13.5·9.81·cos8° = 131.14615 N → A = 32.786538; g sin8° = 1.365288,
    # C = 0.12·13.5·(−1.365288)/0.88 = −2.513371. Front (uphill) A + C = 30.273167,
    # rear A − C = 35.299909.
    a = math.radians(8.0)
    g = np.array([-9.81 * math.sin(a), 0.0, -9.81 * math.cos(a)])
    w = static_wheel_loads(ROVER, g)
    np.testing.assert_allclose(w, [30.273167, 35.299909, 35.299909, 30.273167], rtol=1e-7)


def test_matches_minimum_norm_solution_when_no_wheel_lifts() -> None:
    # Independent method: the minimum-norm solution of the three balance equations (pinv).
    m, h = ROVER.mass_kg, ROVER.cg_height_m
    a_mat = np.vstack([np.ones(4), Y, X])
    rng = np.random.default_rng(0)
    for _ in range(50):
        g = np.array([*rng.uniform(-1.5, 1.5, 2), -9.81])
        rhs = np.array([-m * g[2], h * m * g[1], h * m * g[0]])
        ref = np.linalg.pinv(a_mat) @ rhs
        assert np.all(ref > 0)
        np.testing.assert_allclose(static_wheel_loads(ROVER, g), ref, rtol=1e-10, atol=1e-10)


rovers = st.builds(
    lambda l, d, h: dataclasses.replace(ROVER, half_wheelbase_m=l, half_tread_m=d, cg_height_m=h),
    st.floats(0.05, 1.0), st.floats(0.05, 1.0), st.floats(0.0, 1.0))


@settings(max_examples=200, deadline=None)
@given(rover=rovers, slope=st.floats(0.0, 1.4), downhill=st.floats(-math.pi, math.pi),
       yaw=st.floats(-math.pi, math.pi))
def test_balance_and_nonnegativity(rover: RoverParams, slope: float, downhill: float,
                                   yaw: float) -> None:
    terrain = PlaneTerrain(slope_rad=slope, downhill_rad=downhill)
    g = gravity_in_body(body_axes(yaw, *terrain.gradient(0.0, 0.0)), 9.81)
    w, tipped = static_wheel_loads_checked(rover, g)
    assert np.all(w >= 0.0)
    # Loads sum to the normal component of the weight, always.
    np.testing.assert_allclose(w.sum(), rover.mass_kg * 9.81 * math.cos(slope), rtol=1e-9)
    res = _residuals(rover, g, w)
    if not tipped:
        np.testing.assert_allclose(res, 0.0, atol=1e-9 * rover.mass_kg * 9.81)
        # At most one wheel lifts off while the rover stands.
        assert np.count_nonzero(w == 0.0) <= 1 or w.sum() == 0.0
    else:
        # Tipping: the centre of pressure is outside the wheel rectangle.
        px = rover.cg_height_m * g[0] / -g[2]
        py = rover.cg_height_m * g[1] / -g[2]
        assert abs(px) > rover.half_wheelbase_m or abs(py) > rover.half_tread_m
        assert np.count_nonzero(w > 1e-12 * w.sum()) <= 2


def test_downhill_wheels_carry_more_and_more_with_higher_cg() -> None:
    terrain = PlaneTerrain(slope_rad=math.radians(15.0), downhill_rad=-math.pi / 2)
    g = gravity_in_body(body_axes(0.0, *terrain.gradient(0.0, 0.0)), 9.81)  # downhill = right
    low = static_wheel_loads(dataclasses.replace(ROVER, cg_height_m=0.05), g)
    high = static_wheel_loads(dataclasses.replace(ROVER, cg_height_m=0.10), g)
    for w in (low, high):
        assert w[2] > w[1] and w[3] > w[0]  # right (3, 4) > left (2, 1)
    assert high[2] - high[1] > low[2] - low[1] > 0.0
    # Zero CG height: no load transfer at all.
    flat = static_wheel_loads(dataclasses.replace(ROVER, cg_height_m=0.0), g)
    np.testing.assert_allclose(flat, flat[0], rtol=1e-12)


def test_lift_off_three_wheel_solution() -> None:
    # Centre of pressure towards wheel 1 (front-left) beyond the diamond |u| + |v| ≤ 1:
    # p = h (g_x, g_y)/(−g_z) with h = 0.12, g_z = −9.81: choose u = p_x/l = 0.7, v = p_y/d = 0.6.
    u, v = 0.7, 0.6
    gz = -9.81
    g = np.array([u * 0.22 * -gz / 0.12, v * 0.15 * -gz / 0.12, gz])
    w, tipped = static_wheel_loads_checked(ROVER, g)
    assert not tipped
    n = 13.5 * 9.81
    # Wheel 3 (rear-right) lifts; barycentric loads: W2 = N(1−u)/2, W4 = N(1−v)/2, W1 = N(u+v)/2.
    np.testing.assert_allclose(w, [n * 1.3 / 2, n * 0.3 / 2, 0.0, n * 0.4 / 2], rtol=1e-12)
    np.testing.assert_allclose(_residuals(ROVER, g, w), 0.0, atol=1e-9)


def test_loads_continuous_across_lift_off() -> None:
    gz = -9.81
    def g_of(u: float, v: float) -> np.ndarray:
        return np.array([u * 0.22 * -gz / 0.12, v * 0.15 * -gz / 0.12, gz])
    eps = 1e-7
    inside = static_wheel_loads(ROVER, g_of(-0.5, -0.5 + eps))   # wheel 1 just touching
    outside = static_wheel_loads(ROVER, g_of(-0.5, -0.5 - eps))  # wheel 1 just lifted
    np.testing.assert_allclose(inside, outside, atol=1e-5)
    assert outside[0] == 0.0


def test_tipping_flag_and_edge_loads() -> None:
    # 60° side slope with a 0.12 m CG on a 0.15 m half tread: p_y = 0.12·tan60° = 0.208 > 0.15.
    a = math.radians(60.0)
    g = np.array([0.0, -9.81 * math.sin(a), -9.81 * math.cos(a)])
    w, tipped = static_wheel_loads_checked(ROVER, g)
    assert tipped
    np.testing.assert_allclose(w, [0.0, 0.0, w[2], w[3]], atol=0)
    np.testing.assert_allclose(w[2:], 13.5 * 9.81 * math.cos(a) / 2, rtol=1e-12)
    # Just below the tipping angle (atan(0.15/0.12) = 51.34°) the rover stands.
    b = math.atan(0.15 / 0.12) - 1e-3
    assert not static_wheel_loads_checked(
        ROVER, np.array([0.0, -9.81 * math.sin(b), -9.81 * math.cos(b)]))[1]


def test_degenerate_inputs() -> None:
    w, tipped = static_wheel_loads_checked(ROVER, np.array([0.0, 0.0, 9.81]))  # upside down
    assert tipped and np.all(w == 0.0)
    w, tipped = static_wheel_loads_checked(ROVER, np.array([np.nan, 0.0, -9.81]))
    assert tipped and np.all(np.isnan(w))
    with pytest.raises(ShapeError, match=r"gravity_body_mps2 must have shape \(3,\)"):
        static_wheel_loads(ROVER, np.zeros(2))


def test_inertial_load_transfer() -> None:
    # Accelerating forward at 1 m/s²: d'Alembert force −m a shifts load to the rear,
    # C = h m (−a_x)/(4l) = 0.12·13.5·(−1)/0.88 = −1.840909 N.
    g = np.array([0.0, 0.0, -9.81])
    w = static_wheel_loads(ROVER, g, accel_body_mps2=np.array([1.0, 0.0, 0.0]))
    a = 13.5 * 9.81 / 4
    np.testing.assert_allclose(w, [a - 1.840909, a + 1.840909, a + 1.840909, a - 1.840909],
                               rtol=1e-6)
