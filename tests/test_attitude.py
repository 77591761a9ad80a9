"""Attitude and pose kinematics on a slope (slipctl.attitude), against rotation matrices built
from their factors and against finite differences of the attitude."""

import math

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from slipctl.attitude import attitude_matrix, euler_rates, gravity_in_body, horizontal_velocity

yaws = st.floats(-math.pi, math.pi)
tilts = st.floats(-0.6, 0.6)
rates = st.floats(-1.0, 1.0)
speeds = st.floats(-0.5, 0.5)


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _skew_vector(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0


@settings(max_examples=100, deadline=None)
@given(yaws, tilts, tilts)
def test_attitude_matrix_is_the_z_y_x_product(yaw, roll, pitch):
    # R = R_z(ψ) R_y(−θ) R_x(φ): the minus because a positive turn about body y lowers the nose.
    r = attitude_matrix(yaw, roll, pitch)
    assert_allclose(r, _rz(yaw) @ _ry(-pitch) @ _rx(roll), atol=1e-12)
    assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_pitch_raises_the_nose_and_roll_raises_the_left_side():
    r = attitude_matrix(0.0, 0.2, 0.3)
    assert r[2, 0] > 0.0                               # body x points up
    assert_allclose(r[2, 0], math.sin(0.3), atol=1e-15)
    assert_allclose(r[2, 1], math.cos(0.3) * math.sin(0.2), atol=1e-15)


@settings(max_examples=100, deadline=None)
@given(speeds, speeds, yaws, tilts, tilts)
def test_horizontal_velocity_is_the_first_two_rows_of_the_rotation(vx, vy, yaw, roll, pitch):
    want = attitude_matrix(yaw, roll, pitch) @ np.array([vx, vy, 0.0])
    assert_allclose(horizontal_velocity(vx, vy, yaw, roll, pitch), want[:2], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(tilts, tilts, st.floats(1.0, 10.0))
def test_gravity_in_body_is_the_world_gravity_rotated_into_the_body(roll, pitch, g):
    want = attitude_matrix(0.7, roll, pitch).T @ np.array([0.0, 0.0, -g])
    assert_allclose(gravity_in_body(roll, pitch, g), want, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(rates, rates, rates, yaws, tilts, tilts)
def test_euler_rates_turn_the_attitude_at_the_body_rates(wx, wy, wz, yaw, roll, pitch):
    # Ṙ = R [ω]×: move the angles along the Euler rates and read the body rates back from the
    # change of the attitude matrix (central differences).
    d_roll, d_pitch, d_yaw = euler_rates(wx, wy, wz, roll, pitch)
    h = 1e-6
    r_plus = attitude_matrix(yaw + h * d_yaw, roll + h * d_roll, pitch + h * d_pitch)
    r_minus = attitude_matrix(yaw - h * d_yaw, roll - h * d_roll, pitch - h * d_pitch)
    r = attitude_matrix(yaw, roll, pitch)
    omega = _skew_vector(r.T @ (r_plus - r_minus) / (2.0 * h))
    assert_allclose(omega, [wx, wy, wz], atol=1e-7)


def test_numpy_and_casadi_evaluations_agree():
    args = (0.03, -0.02, 0.4, 0.9, -0.2, 0.25)
    s = [ca.SX.sym(n) for n in ("vx", "vy", "wx", "wy", "wz", "yaw", "roll", "pitch")]
    f = ca.Function("f", s, [ca.vertcat(*horizontal_velocity(s[0], s[1], s[5], s[6], s[7]),
                                        *euler_rates(s[2], s[3], s[4], s[6], s[7]))])
    vx, vy, wx, wy, wz, yaw, roll, pitch = (0.1, -0.05, *args)
    want = np.concatenate([horizontal_velocity(vx, vy, yaw, roll, pitch),
                           euler_rates(wx, wy, wz, roll, pitch)])
    got = np.asarray(f(vx, vy, wx, wy, wz, yaw, roll, pitch)).ravel()
    assert_allclose(got, want, atol=1e-14)
