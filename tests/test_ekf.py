"""The slip EKF on hand-built messages: Jacobians, updates, rejections, outputs (no simulator)."""

import dataclasses
import math
import re
import types
import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import estimation.ekf as ekf_module
from estimation import ekf_model as em
from estimation.base import Estimator
from estimation.ekf import EkfConfig, ModelPerturbation, SlipEKF
from estimation.terramechanics import invert_load_torque
from slipctl.attitude import gravity_in_body
from slipctl.errors import ConfigError
from slipctl.force_balance import ExactForces, steady_slip
from slipctl.imprint_camera import ImprintCamera
from slipctl.kinematics import rover_wheel_offsets, wheel_slips
from slipctl.loads import static_wheel_loads
from slipctl.messages import (
    ACCEL,
    GYRO,
    IMPRINT,
    MOTOR_TORQUE,
    POSE_FIX,
    STEERING_ENCODERS,
    VISUAL_ODOMETRY,
    WHEEL_ENCODERS,
    ImageFrame,
    Measurement,
)
from slipctl.params import RoverParams, SoilParams
from slipctl.terramechanics import ContactModel, forces_at_load
from slipctl.types import VehicleState, WheelCommand

ROVER = RoverParams.ishigami_testbed()
SOIL = SoilParams.ding_simulant_testbed()
R_S = ROVER.wheel.shearing_radius_m
G = ROVER.gravity_mps2
GYRO_STD, ACCEL_STD, ENC_STD, STEER_STD = math.radians(0.1), 0.02, 0.005, math.radians(0.1)
VO_STD = 0.001


def functions(steer_tau_s=0.0):
    c = EkfConfig()
    return em.model_functions(tuple(rover_wheel_offsets(ROVER).ravel().tolist()), R_S,
                              ROVER.steer_rate_limit_radps, c.wheel_tau_s, c.min_wheel_speed_mps,
                              G, c.slip_rate_tau_s, c.soil_patch_length_m, steer_tau_s)


def random_state(rng):
    x = np.zeros(em.N_STATE)
    x[:3] = rng.uniform(-1, 1, 3)
    x[em.IVX] = rng.uniform(0.02, 0.05)
    x[em.IVY] = rng.uniform(-0.01, 0.01)
    x[em.IW] = rng.uniform(-0.05, 0.05)
    x[em.IBG] = rng.normal(0, 1e-3)
    x[em.IROLL], x[em.IPITCH] = rng.uniform(-0.2, 0.2, 2)
    x[em.IBS] = rng.normal(0, 0.05)
    x[em.ISTEER] = rng.uniform(-0.4, 0.4, 4)
    x[em.IOMEGA] = rng.uniform(0.6, 1.2, 4)
    x[em.ISDOT] = rng.normal(0, 0.01)
    x[em.IBDOT] = rng.normal(0, 0.005)
    x[em.ISOIL] = rng.normal(0, 0.05, 4)
    x[em.IOFF] = rng.normal(0, 0.02, 4)
    return x


#: The process input ``hold`` with no wheel held at rest.
_FREE = np.zeros(4)


def numeric(fn, *args):
    return [np.asarray(o.full()) for o in fn(*args)]


def fd_jacobian(f, x, eps=1e-6):
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize(("seed", "steer_tau_s"), [(0, 0.0), (1, 0.0), (2, 0.0), (3, 0.1)])
def test_casadi_jacobians_match_finite_differences(seed, steer_tau_s):
    rng = np.random.default_rng(seed)
    fns = functions(steer_tau_s)
    x = random_state(rng)
    gxy, dt = rng.normal(0, 1e-3, 2), 0.01
    # Steering commands within one servo step of the angles: there the Jacobian is the
    # derivative (beyond it, the servo's secant; the next test).
    step = ROVER.steer_rate_limit_radps * dt
    u = np.r_[x[em.ISTEER] - x[em.IOFF] + rng.uniform(-0.9, 0.9, 4) * step, x[em.IOMEGA] * 1.1]
    start = np.r_[np.full(4, 0.2), np.full(4, -0.1)]
    _, f, g_start, g_act = numeric(fns.process, x, u, gxy, dt, start, _FREE)
    def proc(xx):
        return numeric(fns.process, xx, u, gxy, dt, start, _FREE)[0].ravel()
    np.testing.assert_allclose(f, fd_jacobian(proc, x), rtol=1e-5, atol=1e-8)
    # Wheels at rest take the start slips: the Jacobian with respect to them.
    x0 = x.copy()
    x0[em.IOMEGA] = 0.0
    _, _, g0, _ = numeric(fns.process, x0, u, gxy, dt, start, _FREE)
    def proc_s(ss):
        return numeric(fns.process, x0, u, gxy, dt, ss, _FREE)[0].ravel()
    np.testing.assert_allclose(g0, fd_jacobian(proc_s, start), rtol=1e-5, atol=1e-8)
    assert np.abs(g_start).max() == 0.0  # moving wheels do not use the start slips
    # A wheel held at rest under the others keeps its ground velocity: the Jacobian with it
    # held, and it no longer uses its start slips.
    xh, hold = x.copy(), np.array([0.0, 0.0, 1.0, 0.0])
    xh[em.IOMEGA.start + 2] = 0.0
    _, fh, gh, _ = numeric(fns.process, xh, u, gxy, dt, start, hold)
    def proc_h(xx):
        return numeric(fns.process, xx, u, gxy, dt, start, hold)[0].ravel()
    np.testing.assert_allclose(fh, fd_jacobian(proc_h, xh), rtol=1e-5, atol=1e-8)
    assert np.abs(gh).max() == 0.0
    for fn in (fns.slips, fns.imu):
        _, jac = numeric(fn, x)
        np.testing.assert_allclose(jac, fd_jacobian(lambda xx, fn=fn: numeric(fn, xx)[0].ravel(), x),
                                   rtol=1e-5, atol=1e-8)
    assert g_act.shape == (em.N_STATE, 8)


def test_a_servo_at_its_rate_limit_is_linearised_by_its_secant():
    # Beyond its rate limit the servo takes one step toward its target whatever the target:
    # the derivative with respect to the zero error is 0 there. The process linearises it by
    # the secant instead, step / |error|, so that the encoders still reach the zero error.
    fns = functions()
    x = np.zeros(em.N_STATE)
    x[em.IOMEGA] = 0.9
    dt = 0.01
    step = ROVER.steer_rate_limit_radps * dt
    x[em.ISTEER] = [3 * step, -5 * step, 0.5 * step, 0.0]  # the angles, command 0, zero errors 0
    u = np.r_[np.zeros(4), np.full(4, 0.9)]
    xn, jac, _, _ = numeric(fns.process, x, u, np.zeros(2), dt, np.zeros(8), _FREE)
    steer_rows = jac[em.ISTEER]
    d_off, d_steer = steer_rows[:, em.IOFF], steer_rows[:, em.ISTEER]
    gain = np.array([1 / 3, 1 / 5, 1.0, 1.0])
    np.testing.assert_allclose(np.diag(d_off), gain, rtol=1e-12)
    np.testing.assert_allclose(np.diag(d_steer), 1.0 - gain, rtol=1e-12, atol=1e-15)
    # The predicted angles are the servo's own: one step toward the target, or the target.
    np.testing.assert_allclose(xn[em.ISTEER].ravel(), [2 * step, -4 * step, 0.0, 0.0],
                               atol=1e-15)


def test_a_servo_with_a_position_loop_closes_its_fraction_of_the_error_within_the_rate_limit():
    # τ = 0.1 s, dt = 10 ms: each step closes 1 − exp(−0.1) = 9.5 % of the error to the
    # command plus the zero error, but no more than the rate limit's step (0.86°). Its
    # Jacobian with respect to the zero error is that fraction, or the secant step / |error|.
    fns = functions(0.1)
    dt = 0.01
    step = ROVER.steer_rate_limit_radps * dt
    closes = 1.0 - math.exp(-dt / 0.1)
    x = np.zeros(em.N_STATE)
    x[em.IOMEGA] = 0.9
    x[em.IOFF] = [0.0, 0.01, 0.0, 0.0]
    u = np.r_[[0.05, 0.0, 0.5, -0.2], np.full(4, 0.9)]
    xn, jac, _, _ = numeric(fns.process, x, u, np.zeros(2), dt, np.zeros(8), _FREE)
    error = u[:4] + x[em.IOFF]                      # the angles are 0
    moved = np.clip(closes * error, -step, step)
    np.testing.assert_allclose(xn[em.ISTEER].ravel(), moved, rtol=1e-12, atol=1e-15)
    assert abs(closes * 0.5) > step and abs(closes * 0.05) < step   # both regimes are here
    d_off = np.diag(jac[em.ISTEER][:, em.IOFF])
    np.testing.assert_allclose(d_off, closes * step / np.maximum(np.abs(closes * error), step),
                               rtol=1e-12)
    np.testing.assert_allclose(d_off[[0, 1]], closes, rtol=1e-12)


def test_the_servo_lag_is_the_estimators_setting():
    # A step of 0.05 rad: without the lag the servo is there within 0.05 s (1.5 rad/s); with a
    # loop of 0.1 s it has closed 1 − exp(−0.5) of the step by then, however the filter splits
    # the interval into predictions (the lag stays inside the rate limit here).
    def after(tau):
        ekf = SlipEKF(ROVER, SOIL, EkfConfig(steer_tau_s=tau))
        ekf.reset(VehicleState(0.0, 0.0, 0.0, steer_rad=np.zeros(4)), 0.0)
        ekf.step([], WheelCommand(np.full(4, 0.05), np.zeros(4)), 0.05)
        return ekf.kf.x[em.ISTEER].copy()
    np.testing.assert_allclose(after(0.0), 0.05, rtol=1e-9)
    np.testing.assert_allclose(after(0.1), 0.05 * (1.0 - math.exp(-0.5)), rtol=1e-9)
    with pytest.raises(ConfigError, match="steer_tau_s"):
        EkfConfig(steer_tau_s=-0.1)


def _steady_state(vx, vy, w, yaw, steer=None, omega=None):
    """A state whose actuators hold still, so that the held slips give back its own twist.

    Default wheels: steered along their velocities and turning at slip 0.1.
    """
    off = rover_wheel_offsets(ROVER)
    vbx, vby = vx - w * off[:, 1], vy + w * off[:, 0]
    x = np.zeros(em.N_STATE)
    x[em.IPSI], x[em.IVX], x[em.IVY], x[em.IW] = yaw, vx, vy, w
    x[em.ISTEER] = np.arctan2(vby, vbx) if steer is None else steer
    x[em.IOMEGA] = np.hypot(vbx, vby) / (R_S * 0.9) if omega is None else omega
    x[em.ISOIL] = [0.04, -0.03, 0.02, 0.05]
    u = np.r_[x[em.ISTEER], x[em.IOMEGA]]
    return x, u


def test_the_pose_moves_along_the_heading_of_the_middle_of_the_step():
    # Flat ground, a twist the wheels hold: x⁺ = x + Δt R(ψ + ω Δt/2) (v_x, v_y), ψ⁺ = ψ + ω Δt.
    fns = functions()
    vx, vy, w, yaw, dt = 0.04, -0.01, 0.15, 0.7, 0.5
    x, u = _steady_state(vx, vy, w, yaw)
    xn, *_ = numeric(fns.process, x, u, np.zeros(2), dt, np.zeros(8), _FREE)
    xn = xn.ravel()
    np.testing.assert_allclose(xn[em.IVX:em.IW + 1], [vx, vy, w], atol=1e-12)
    mid = yaw + 0.5 * w * dt
    np.testing.assert_allclose(xn[:3], [dt * (vx * math.cos(mid) - vy * math.sin(mid)),
                                        dt * (vx * math.sin(mid) + vy * math.cos(mid)),
                                        yaw + w * dt], rtol=1e-12, atol=1e-15)


def test_each_wheels_soil_error_forgets_itself_over_its_ground_travel():
    # e_i⁺ = e_i exp(−|v_i| Δt / ℓ), v_i = (v_x − ω p_y, v_y + ω p_x) the wheel centre's ground
    # velocity, sideways part included.
    fns = functions()
    vx, vy, w, dt = 0.02, -0.03, 0.2, 0.5
    x, u = _steady_state(vx, vy, w, 0.0)
    xn, *_ = numeric(fns.process, x, u, np.zeros(2), dt, np.zeros(8), _FREE)
    off = rover_wheel_offsets(ROVER)
    speed = np.hypot(vx - w * off[:, 1], vy + w * off[:, 0])
    ell = EkfConfig().soil_patch_length_m
    np.testing.assert_allclose(xn.ravel()[em.ISOIL], x[em.ISOIL] * np.exp(-speed * dt / ell),
                               rtol=1e-9)


def test_a_wheel_sliding_beyond_the_contact_models_slip_angles_keeps_its_lateral_velocity():
    # Sideways at 76° slip angle (beyond the 60° of the contact model) with the actuators
    # still: the held lateral velocity is capped at the present one, which it does not exceed,
    # so the twist is kept.
    fns = functions()
    x, u = _steady_state(0.01, -0.04, 0.0, 0.0, steer=np.zeros(4), omega=np.full(4, 0.9))
    xn, *_ = numeric(fns.process, x, u, np.zeros(2), 0.1, np.zeros(8), _FREE)
    np.testing.assert_allclose(xn.ravel()[em.IVX:em.IW + 1], [0.01, -0.04, 0.0], atol=1e-12)


@pytest.mark.parametrize("in_strength", [False, True])
def test_each_wheels_soil_error_keeps_its_stationary_variance_while_driving(in_strength):
    # Predicted on for 60 s at 3 cm/s (1.8 m, 12 correlation lengths) without measurements:
    # what each soil error forgets over its travel is drawn anew, so its variance stays at
    # its stationary std², in slip or in log strength.
    c = EkfConfig(soil_patch_in_strength=in_strength, soil_patch_slip_std=0.06,
                  soil_patch_strength_std=0.1)
    ekf = SlipEKF(ROVER, SOIL, c)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.03, 0.0, 0.0))
    omega = 0.03 / (R_S * 0.8)
    ekf.kf.x[em.IOMEGA] = omega
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    for k in range(1, 601):
        ekf.step([], cmd, 0.1 * k)
    assert ekf._distance.min() > 10.0 * ekf.config.soil_patch_length_m
    np.testing.assert_allclose(np.diag(ekf.kf.P)[em.ISOIL], (0.1 if in_strength else 0.06) ** 2,
                               rtol=0.01)


def test_the_slip_drift_rates_decay_over_their_correlation_time():
    fns = functions()
    x, u = _steady_state(0.04, 0.0, 0.0, 0.0)
    x[em.ISDOT], x[em.IBDOT] = 0.02, -0.01
    dt, tau = 0.5, EkfConfig().slip_rate_tau_s
    xn, *_ = numeric(fns.process, x, u, np.zeros(2), dt, np.zeros(8), _FREE)
    xn = xn.ravel()
    np.testing.assert_allclose([xn[em.ISDOT], xn[em.IBDOT]],
                               np.array([0.02, -0.01]) * math.exp(-dt / tau), rtol=1e-12)


def test_the_accelerometer_model_is_the_turn_of_the_velocity_less_gravity():
    # f = ω ẑ × v − g: (−ω v_y − g_x, ω v_x − g_y, −g_z), g the gravity of the roll and pitch.
    fns = functions()
    x = np.zeros(em.N_STATE)
    x[em.IVX], x[em.IVY], x[em.IW], x[em.IBG] = 0.04, -0.02, 0.3, 0.01
    x[em.IROLL], x[em.IPITCH] = 0.1, -0.15
    h, _ = numeric(fns.imu, x)
    gx, gy, gz = gravity_in_body(0.1, -0.15, G)
    np.testing.assert_allclose(h.ravel(), [0.31, -0.3 * -0.02 - gx, 0.3 * 0.04 - gy, -gz],
                               rtol=1e-12)


@pytest.mark.parametrize("told", [True, False])
def test_zero_errors_beyond_a_servo_step_are_learnt_standing_still(told):
    # The wheels stand where their servos hold them for the straight command: at their zero
    # errors, up to 2.5° here, several servo steps (0.86° at the IMU's 100 Hz). The encoders
    # say so; the filter must take that for the zero errors (told the angles at the start or
    # not), not keep slewing its servos toward straight ahead against the encoders.
    ekf = SlipEKF(ROVER, SOIL)
    angles = np.radians([2.5, -2.0, 1.5, 0.3])
    ekf.reset(VehicleState(0.0, 0.0, 0.0, steer_rad=angles if told else None), 0.0)
    run(ekf, 5.0, WheelCommand.stop(), steer=angles)
    np.testing.assert_allclose(ekf.kf.x[em.IOFF], angles, atol=math.radians(0.1))
    # The angles follow each encoder sample (σ 0.1°).
    np.testing.assert_allclose(ekf.kf.x[em.ISTEER], angles, atol=3 * STEER_STD)


def test_held_slip_process_keeps_the_slips_when_the_steering_changes():
    # [I eqs 4, 15]: the process moves the twist so that each wheel keeps its slip ratio and
    # slip angle while the servos turn (as long as the steering stays rigid-body consistent:
    # all four wheels turned alike, a crab motion).
    fns = functions()
    x = np.zeros(em.N_STATE)
    x[em.IVX], x[em.IVY] = 0.04, -0.006
    x[em.IOMEGA] = 0.9
    u = np.r_[np.full(4, 0.1), np.full(4, 0.9)]
    s0, _ = numeric(fns.slips, x)
    xn, *_ = numeric(fns.process, x, u, np.zeros(2), 0.05, np.zeros(8), _FREE)
    xn = xn.ravel()
    assert xn[em.ISTEER][0] == pytest.approx(0.05 * ROVER.steer_rate_limit_radps)
    s1, _ = numeric(fns.slips, xn)
    np.testing.assert_allclose(s1[:8], s0[:8], atol=1e-12)
    assert not np.allclose(xn[em.IVX:em.IW + 1], x[em.IVX:em.IW + 1])


def msgs_at(t, *, bias=0.0, omega=0.0, steer=0.0, accel=(0.0, 0.0, G), pose=None, vo=None,
            rng=None):
    rng = rng or np.random.default_rng(int(t * 1000))
    out = [Measurement(GYRO, t, [0.0, 0.0, bias] + rng.normal(0, GYRO_STD, 3), GYRO_STD),
           Measurement(ACCEL, t, np.array(accel) + rng.normal(0, ACCEL_STD, 3), ACCEL_STD)]
    if round(t * 100) % 2 == 0:
        out += [Measurement(WHEEL_ENCODERS, t, np.full(4, omega) + rng.normal(0, ENC_STD, 4),
                            ENC_STD),
                Measurement(STEERING_ENCODERS, t, np.full(4, steer) + rng.normal(0, STEER_STD, 4),
                            STEER_STD)]
    if pose is not None and round(t * 100) % 100 == 0:
        out.append(Measurement(POSE_FIX, t, pose(t), [0.001, 0.001, 0.002]))
    if vo is not None and round(t * 100) % 10 == 0:
        out.append(Measurement(VISUAL_ODOMETRY, t, np.asarray(vo(t)) + rng.normal(0, VO_STD, 2),
                               VO_STD))
    return out


def run(ekf, seconds, command, **kw):
    out = None
    for k in range(1, round(seconds / 0.1) + 1):
        t_end = k * 0.1
        msgs = [m for j in range(10) for m in msgs_at(round(t_end - 0.1 + (j + 1) * 0.01, 10), **kw)]
        out = ekf.step(msgs, command, t_end)
    return out


def test_is_an_estimator_and_standing_still_calibrates_the_gyro():
    ekf = SlipEKF(ROVER, SOIL)
    assert isinstance(ekf, Estimator)
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    bias = math.radians(0.05)
    state, slip = run(ekf, 5.0, WheelCommand.stop(), bias=bias)
    b, sb = ekf.kf.x[em.IBG], math.sqrt(ekf.kf.P[em.IBG, em.IBG])
    # 500 gyro samples of σ = 0.1 °/s against a zero twist: σ_b ≈ 0.1/√500 °/s.
    assert sb == pytest.approx(GYRO_STD / math.sqrt(500), rel=0.3)
    assert abs(b - bias) < 4 * sb
    # Level and at rest: no roll or pitch, no motion; slips of stopped wheels are unknown.
    assert abs(state.roll_rad) < 3e-3 and abs(state.pitch_rad) < 3e-3
    assert abs(state.vx_mps) < 1e-3 and state.cov.shape == (6, 6)
    assert not slip.valid and not slip.wheel_valid.any() and "wheel slip unknown" in slip.reason


def test_pose_fixes_recover_a_known_slip_without_any_simulator():
    # Straight ahead on level ground at ω = 0.9 rad/s with slip 0.2: v = r_s ω (1 − s). Pose
    # fixes at 1 Hz (1 mm) make the slip observable; the estimate must find it within 3σ.
    omega, s_true = 0.9, 0.2
    v = R_S * omega * (1.0 - s_true)
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False))
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    state, slip = run(ekf, 20.0, cmd, omega=omega, pose=lambda t: [v * t, 0.0, 0.0])
    sd = np.sqrt(np.diag(slip.cov))
    assert slip.valid and slip.wheel_valid.all()
    np.testing.assert_array_less(np.abs(slip.slip_ratio - s_true), 3 * sd[:4] + 1e-3)
    assert state.vx_mps == pytest.approx(v, abs=3 * math.sqrt(state.cov[3, 3]) + 2e-4)
    np.testing.assert_allclose(state.steer_rad, 0.0, atol=3e-3)
    assert np.all(np.linalg.eigvalsh(ekf.kf.P) > 0)


def test_visual_odometry_recovers_slip_and_a_sideways_drift_without_any_simulator():
    # Straight ahead on level ground at ω = 0.9 rad/s, slip 0.2, the body drifting sideways at
    # 4 mm/s: every wheel's slip angle is atan(v_y / v_x) ≈ −6.3°. Nothing but the ground
    # velocity sees the drift (no imprint, no inversion, no pose fix).
    omega, s_true, vy = 0.9, 0.2, -0.004
    vx = R_S * omega * (1.0 - s_true)
    beta = math.atan2(vy, vx)
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    config = EkfConfig(use_inversion=False, use_imprint=False)
    ekf, blind = SlipEKF(ROVER, SOIL, config), SlipEKF(ROVER, SOIL, config)
    for f in (ekf, blind):
        f.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    state, slip = run(ekf, 10.0, cmd, omega=omega, vo=lambda t: (vx, vy))
    sd = np.sqrt(np.diag(slip.cov))
    assert slip.valid and slip.wheel_valid.all()
    np.testing.assert_array_less(np.abs(slip.slip_ratio - s_true), 3 * sd[:4] + 2e-3)
    np.testing.assert_array_less(np.abs(slip.slip_angle_rad - beta), 3 * sd[4:8] + 2e-3)
    assert sd[4] < math.radians(1.5)
    assert state.vy_mps == pytest.approx(vy, abs=3 * math.sqrt(state.cov[4, 4]) + 2e-4)
    # Without it, the filter holds the start's slip angle of a level straight drive (zero).
    _, blind_slip = run(blind, 10.0, cmd, omega=omega)
    assert np.all(np.abs(blind_slip.slip_angle_rad - beta) > math.radians(4.0))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_filters_update_is_filterpys_and_leaves_consider_states_alone(seed):
    from filterpy.kalman import ExtendedKalmanFilter

    from estimation.ekf import _Filter

    rng = np.random.default_rng(seed)
    n = em.N_STATE
    a = rng.normal(size=(n, n))
    p0, x0 = a @ a.T + n * np.eye(n), rng.normal(size=n)
    h, r, z = rng.normal(size=(3, n)), np.diag(rng.uniform(0.5, 2.0, 3)), rng.normal(size=3)
    ref = ExtendedKalmanFilter(dim_x=n, dim_z=3)
    ours, cons = _Filter(), _Filter(consider=(em.IVOS, em.IBS))
    for f in (ref, ours, cons):
        f.x, f.P = x0.copy(), p0.copy()
        f.update(z, HJacobian=lambda _x: h, Hx=lambda _x: h @ _x, R=r)
    # No consider state: filterpy's update to the last bit.
    np.testing.assert_array_equal(ours.x, ref.x)
    np.testing.assert_array_equal(ours.P, ref.P)
    np.testing.assert_array_equal(ours.SI, ref.SI)
    # Consider states keep their value and variance; the others still move, and the Joseph
    # form keeps P symmetric positive definite.
    for i in (em.IVOS, em.IBS):
        assert cons.x[i] == x0[i] and cons.P[i, i] == pytest.approx(p0[i, i], rel=1e-12)
    assert not np.allclose(cons.x, x0)
    np.testing.assert_allclose(cons.P, cons.P.T, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(0.5 * (cons.P + cons.P.T)) > 0)


def test_the_visual_odometrys_scale_error_is_carried_in_the_covariance_and_never_estimated():
    # The odometry reads 3 % fast and its scale is uncertain by 5 %, a constant (the camera's
    # height over the ground). Driven on the odometry, the position along the path is then
    # known to a few percent of the distance, not to the millimetres of a scale taken as white
    # noise on each sample, which averaged away.
    omega, s_true, sigma = 0.9, 0.2, 0.05
    v = R_S * omega * (1.0 - s_true)
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    sd_x = {}
    for sig in (0.0, sigma):
        ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False, use_imprint=False,
                                             visual_odometry_scale_std=sig))
        ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
        state, _ = run(ekf, 20.0, cmd, omega=omega, vo=lambda t: (1.03 * v, 0.0))
        sd_x[sig] = math.sqrt(ekf.kf.P[em.IX, em.IX])
        assert abs(state.x_m - 20.0 * v) < 3 * sd_x[sig]
    assert sd_x[sigma] > 2.0 * sd_x[0.0] and sd_x[sigma] > 0.02 * state.x_m
    config = EkfConfig(use_inversion=False, use_imprint=False, visual_odometry_scale_std=sigma)
    # A consider state: the scale's estimate and variance stay as they started, with pose
    # fixes too (through the other sensors it would take up their errors, docs/design.md §9.6).
    fixed = SlipEKF(ROVER, SOIL, config)
    fixed.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    state, _ = run(fixed, 20.0, cmd, omega=omega, vo=lambda t: (1.03 * v, 0.0),
                   pose=lambda t: [v * t, 0.0, 0.0])
    assert fixed.kf.x[em.IVOS] == 0.0
    assert fixed.kf.P[em.IVOS, em.IVOS] == pytest.approx(sigma ** 2, rel=1e-9)
    # ... while the fixes hold the position: the covariance's cross terms are kept.
    assert abs(state.x_m - 20.0 * v) < 3 * math.sqrt(fixed.kf.P[em.IX, em.IX])
    assert math.sqrt(fixed.kf.P[em.IX, em.IX]) < 0.002
    assert em.STATE_NAMES[em.IVOS] == "vo_scale"


def _wheels_started_under_a_body_at_rest(omega=0.9):
    """1 s at rest, then 0.1 s of the wheels turning at ``omega`` while the ground velocity
    says the body has not moved: the filter within its start transient."""
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False, use_imprint=False))
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    run(ekf, 1.0, WheelCommand.stop())
    spin = [m for j in range(10) for m in msgs_at(round(1.0 + (j + 1) * 0.01, 10), omega=omega,
                                                    vo=lambda t: (0.0, 0.0))]
    ekf.step(spin, cmd, 1.1)
    return ekf, cmd


def test_the_start_transient_reopens_the_twist_to_the_ground_velocity_only_then():
    # A rover at rest starts its wheels: they spin in place (the ground velocity says zero)
    # and then the body lurches to 4 cm/s. The held-slip model has slip ≈ 1 by then and gates
    # the lurch out; within a wheel's first travel the ground velocity re-opens the twist.
    omega = 0.9
    ekf, cmd = _wheels_started_under_a_body_at_rest(omega)
    assert ekf.kf.x[em.IVX] < 0.005  # wheels spinning, body at rest
    n_open = ekf.reacquired.get("visual_odometry_start", 0)
    lurch = [Measurement(VISUAL_ODOMETRY, 1.15, [0.04, -0.01], VO_STD)]
    ekf.step(lurch, cmd, 1.15)
    assert ekf.reacquired.get("visual_odometry_start") == n_open + 1
    assert ekf.kf.x[em.IVX] == pytest.approx(0.04, abs=0.003)
    assert ekf.kf.x[em.IVY] == pytest.approx(-0.01, abs=0.003)
    assert ekf.rejections[VISUAL_ODOMETRY]["gate"] == 0
    # Well past the start, a jump like that is an outlier and is gated out.
    t = 1.15
    for _ in range(30):
        msgs = [m for j in range(10) for m in msgs_at(round(t + (j + 1) * 0.01, 10), omega=omega,
                                                        vo=lambda _t: (0.04, -0.01))]
        t = round(t + 0.1, 10)
        ekf.step(msgs, cmd, t)
    assert (ekf._distance - ekf._start_distance).min() > ekf.config.imprint_start_skip_m
    vx = ekf.kf.x[em.IVX]
    ekf.step([Measurement(VISUAL_ODOMETRY, t + 0.05, [vx + 0.03, -0.01], VO_STD)], cmd, t + 0.05)
    assert ekf.rejections[VISUAL_ODOMETRY]["gate"] == 1
    assert ekf.reacquired.get("visual_odometry_start") == n_open + 1
    assert ekf.kf.x[em.IVX] == pytest.approx(vx, abs=0.002)


def _driving_past_the_start(omega=0.9, vx=0.04):
    """The start of the tests above, then 3 s of driving at ``vx`` (the ground velocity agreeing)
    until every wheel is past its start transient."""
    ekf, cmd = _wheels_started_under_a_body_at_rest(omega)
    t = ekf.t_s
    for _ in range(30):
        msgs = [m for j in range(10) for m in msgs_at(round(t + (j + 1) * 0.01, 10), omega=omega,
                                                        vo=lambda _t: (vx, 0.0))]
        t = round(t + 0.1, 10)
        ekf.step(msgs, cmd, t)
    assert not ekf._starting_up()
    return ekf, cmd


def test_a_locked_out_ground_velocity_reopens_the_twist_and_is_taken_at_its_own_noise():
    # Past the start, a ground velocity that disagrees with the filter again and again: the
    # first gate_lockout_count readings are gated out, the next re-opens v_x, v_y by its
    # residual and is taken at its own noise, so the twist goes to the reading rather than a
    # fraction of the way (with the noise inflated to the gate instead, a filter held a
    # dug-in rover at rest for 20 s while the ground velocity said 4 cm/s). The gyro's
    # lockout keeps the inflated noise; the bias-fault tests above guard that.
    ekf, cmd = _driving_past_the_start()
    jump = 0.03
    target = ekf.kf.x[em.IVX] + jump
    n = ekf.config.gate_lockout_count
    n_start = ekf.reacquired.get("visual_odometry_start", 0)
    t = ekf.t_s
    for k in range(n + 1):
        t = round(t + 0.01, 10)
        z = Measurement(VISUAL_ODOMETRY, t, [target, ekf.kf.x[em.IVY]], VO_STD)
        ekf.step([z], cmd, t)
        if k < n:
            assert ekf.rejections[VISUAL_ODOMETRY]["gate"] == k + 1
            assert abs(ekf.kf.x[em.IVX] - target) > 0.5 * jump
    assert ekf.rejections[VISUAL_ODOMETRY]["gate"] == n
    assert ekf.reacquired.get(VISUAL_ODOMETRY) == 1
    assert ekf.reacquired.get("visual_odometry_start", 0) == n_start
    assert ekf.kf.x[em.IVX] == pytest.approx(target, abs=0.1 * jump)


def test_a_start_lurch_reopens_the_twist_by_the_square_of_its_residual():
    # The start of the test above, the lurch given at the filter's own time: the update is the
    # plain Kalman update of the ground velocity on a covariance whose v_x, v_y variances were
    # each increased by the square of their residual.
    omega = 0.9
    ekf, cmd = _wheels_started_under_a_body_at_rest(omega)
    assert ekf._starting_up()
    x0, p0 = ekf.kf.x.copy(), ekf.kf.P.copy()
    z = np.array([0.04, -0.01])
    scale = 1.0 + x0[em.IVOS]
    y = z - scale * x0[em.IVX:em.IVY + 1]
    h = np.zeros((2, em.N_STATE))
    h[0, em.IVX] = h[1, em.IVY] = scale
    h[:, em.IVOS] = x0[em.IVX:em.IVY + 1]
    r = np.diag(np.full(2, VO_STD ** 2))
    p_open = p0.copy()
    p_open[[em.IVX, em.IVY], [em.IVX, em.IVY]] += y * y
    gain = p_open @ h.T @ np.linalg.inv(h @ p_open @ h.T + r)
    gain[em.IVOS] = 0.0
    keep = np.eye(em.N_STATE) - gain @ h
    p_ref = keep @ p_open @ keep.T + gain @ r @ gain.T

    ekf.step([Measurement(VISUAL_ODOMETRY, ekf.t_s, z, VO_STD)], cmd, ekf.t_s)
    assert ekf.reacquired.get("visual_odometry_start") >= 1
    np.testing.assert_allclose(ekf.kf.x, x0 + gain @ y, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ekf.kf.P, 0.5 * (p_ref + p_ref.T), rtol=1e-7, atol=1e-15)


def test_a_start_lurch_in_yaw_goes_to_the_yaw_rate_not_the_gyro_bias():
    # The same start, turning: the body lurches into a yaw of 3 °/s that the held-slip model
    # (wheels straight, spinning) does not have. Within the wheels' first travel the gyro
    # re-opens the yaw rate by its residual, so the yaw rate takes the lurch and the bias
    # calibrated at rest stays; past the start a jump like that is gated out.
    omega, lurch = 0.9, math.radians(3.0)
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False, use_imprint=False))
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    run(ekf, 3.0, WheelCommand.stop())
    bias = ekf.kf.x[em.IBG]
    ekf.step([m for j in range(10) for m in msgs_at(round(3.0 + (j + 1) * 0.01, 10),
                                                     omega=omega, vo=lambda t: (0.0, 0.0))],
             cmd, 3.1)
    ekf.step([m for j in range(5) for m in msgs_at(round(3.1 + (j + 1) * 0.01, 10), omega=omega,
                                                    bias=lurch, vo=lambda t: (0.04, 0.0))],
             cmd, 3.15)
    assert ekf.reacquired.get("gyro_start", 0) >= 1
    assert ekf.kf.x[em.IW] == pytest.approx(lurch, abs=0.1 * lurch)
    assert abs(ekf.kf.x[em.IBG] - bias) < 0.01 * lurch
    assert ekf.rejections[GYRO]["gate"] == 0
    t = 3.15
    for _ in range(30):
        msgs = [m for j in range(10) for m in msgs_at(round(t + (j + 1) * 0.01, 10), omega=omega,
                                                        vo=lambda _t: (0.04, 0.0))]
        t = round(t + 0.1, 10)
        ekf.step(msgs, cmd, t)
    assert (ekf._distance - ekf._start_distance).min() > ekf.config.imprint_start_skip_m
    n_start, w = ekf.reacquired.get("gyro_start", 0), ekf.kf.x[em.IW]
    ekf.step([Measurement(GYRO, t + 0.01, [0.0, 0.0, w + lurch], GYRO_STD)], cmd, t + 0.01)
    assert ekf.rejections[GYRO]["gate"] == 1
    assert ekf.reacquired.get("gyro_start", 0) == n_start


def _drive_with_yaw(yaw_rate, t0, t1, seconds=8.0, vo_slide=0.0, kick=0.0):
    """Calibrated at rest for 3 s, then straight ahead while the gyro reads ``yaw_rate`` (a
    number, or a function of time) from t0 to t1 (the ground velocity, if ``vo_slide``,
    sliding sideways at it meanwhile; the accelerometer, if ``kick``, reading that much
    forward acceleration for 0.1 s from t0)."""
    rate = yaw_rate if callable(yaw_rate) else (lambda _t: yaw_rate)
    omega = 0.9
    v = R_S * omega * 0.8
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False, use_imprint=False))
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    run(ekf, 3.0, WheelCommand.stop())
    bias = ekf.kf.x[em.IBG]
    t = 3.0
    for _ in range(round(seconds / 0.1)):
        msgs = [m for j in range(10) for tj in [round(t + (j + 1) * 0.01, 10)]
                for m in msgs_at(tj, omega=omega, bias=rate(tj) if t0 < tj <= t1 else 0.0,
                                 vo=lambda tv: (v, vo_slide if t0 < tv <= t1 else 0.0),
                                 accel=(kick if t0 < tj <= t0 + 0.1 else 0.0, 0.0, G))]
        t = round(t + 0.1, 10)
        ekf.step(msgs, cmd, t)
    return ekf, bias


def test_a_gyro_bias_fault_while_driving_is_caught():
    # Driving straight, the gyro's bias jumps by 3 °/s and stays; the wheels and the ground
    # velocity say the rover goes straight on. A residual that large, of one sign, in the
    # gyro alone is a bias fault: the watch re-opens the bias, which takes up the step, and
    # the heading does not run away with it (3 °/s for the 6 s after the step would be 18°).
    step = math.radians(3.0)
    ekf, bias = _drive_with_yaw(step, 5.0, math.inf)
    assert ekf.reacquired.get("gyro_bias", 0) >= 1
    assert ekf.kf.x[em.IBG] - bias == pytest.approx(step, rel=0.1)
    assert abs(ekf.kf.x[em.IPSI]) < math.radians(3.0)


def test_a_bias_fault_at_a_change_of_the_wheels_commands_is_caught_too():
    # The wheels' commands change at the instant of the fault: the body accelerates (0.3 m/s²
    # for 0.1 s), which the accelerometer's model (no dv/dt) gates out. That says nothing
    # about the yaw, so the watch still takes the gyro's step for the bias it is.
    step = math.radians(3.0)
    ekf, bias = _drive_with_yaw(step, 5.0, math.inf, kick=0.3)
    assert ekf.rejections[ACCEL]["gate"] + ekf.reacquired.get(ACCEL, 0) > 0
    assert ekf.kf.x[em.IBG] - bias == pytest.approx(step, rel=0.1)


def test_a_slide_while_driving_turns_the_heading_not_the_gyro_bias():
    # The same gyro reading for 0.5 s, but the body slides: it yaws, and the ground velocity
    # shows it sliding sideways at 2 cm/s, far outside its gate. That is the body's own yaw,
    # which the held-slip map lacks, not a bias: the bias calibrated at rest stays and the
    # heading takes the 2.5° turn. (With the watch acting on any lasting residual, the bias
    # took up 0.16 °/s and the heading lost the turn and drifted on.)
    yaw_rate = math.radians(5.0)
    ekf, bias = _drive_with_yaw(yaw_rate, 6.0, 6.5, vo_slide=0.02)
    assert ekf.rejections[VISUAL_ODOMETRY]["gate"] + ekf.reacquired.get(VISUAL_ODOMETRY, 0) > 0
    assert ekf.reacquired.get("gyro_bias", 0) == 0
    assert abs(ekf.kf.x[em.IBG] - bias) < math.radians(0.01)
    assert ekf.kf.x[em.IPSI] == pytest.approx(yaw_rate * 0.5, rel=0.1)


def test_a_yaw_that_builds_up_while_driving_is_not_taken_for_a_bias():
    # The body's yaw rate rising to 5 °/s over 0.5 s and falling back (a turn beginning and
    # ending): the yaw-rate estimate lags it by a few tenths of a degree per second, a residual
    # of one sign that lasts, seen by the gyro alone. Below 1 °/s it is not a bias fault: the
    # bias stays and the heading takes the 2.5° turn.
    peak = math.radians(5.0)
    ekf, bias = _drive_with_yaw(lambda t: peak * (1.0 - abs(t - 6.5) / 0.5), 6.0, 7.0)
    assert ekf.reacquired.get("gyro_bias", 0) == 0
    assert abs(ekf.kf.x[em.IBG] - bias) < math.radians(0.01)
    assert ekf.kf.x[em.IPSI] == pytest.approx(peak * 0.5, rel=0.1)


def test_a_small_lasting_gyro_residual_while_driving_is_not_taken_for_a_bias():
    # A turn's yaw that the held-slip map has wrong by 0.5 °/s, for good: without an absolute
    # heading it cannot be told from a bias step of that size, and driving the watch leaves
    # it (the heading follows the gyro; at the next standstill the bias would be learned).
    ekf, bias = _drive_with_yaw(math.radians(0.5), 5.0, math.inf)
    assert ekf.reacquired.get("gyro_bias", 0) == 0
    assert abs(ekf.kf.x[em.IBG] - bias) < math.radians(0.01)


def test_bad_messages_are_rejected_and_counted_never_used_or_raised():
    ekf, twin = SlipEKF(ROVER, SOIL), SlipEKF(ROVER, SOIL)
    for f in (ekf, twin):  # the same (seeded) messages
        f.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
        run(f, 1.0, WheelCommand.stop())
    bad = [Measurement(GYRO, 1.01, [0.0, math.nan, 0.0], GYRO_STD),
           Measurement(ACCEL, 1.01, [0.0, 0.0, math.inf], ACCEL_STD),
           Measurement(WHEEL_ENCODERS, 1.02, [0.9, 0.9, 0.9], ENC_STD),      # wrong size
           Measurement(STEERING_ENCODERS, 1.02, [0.0] * 4, math.nan),         # NaN std
           Measurement(POSE_FIX, math.nan, [0.0, 0.0, 0.0], 0.01),            # NaN time
           Measurement(GYRO, 0.5, [0.0, 0.0, 0.0], GYRO_STD),                 # before the filter
           Measurement("sonar", 1.03, [1.0], 0.1),                            # unknown sensor
           ImageFrame(1.04, 1, np.zeros((4, 4), float), None)]                # not an image
    state, slip = ekf.step(bad, WheelCommand.stop(), 1.1)
    r = ekf.rejections
    assert (r[GYRO]["invalid"], r[ACCEL]["invalid"], r[WHEEL_ENCODERS]["invalid"],
            r[STEERING_ENCODERS]["invalid"], r[POSE_FIX]["invalid"]) == (1, 1, 1, 1, 1)
    assert r[GYRO]["late"] == 1 and r["unknown"]["invalid"] == 1 and r["imprint"]["invalid"] == 1
    assert state.is_finite() and np.all(np.isfinite(ekf.kf.P))
    assert np.all(np.linalg.eigvalsh(ekf.kf.P) > 0)
    # Nothing was used: the filter is where a filter that got no messages at all is.
    twin.step([], WheelCommand.stop(), 1.1)
    np.testing.assert_array_equal(ekf.kf.x, twin.kf.x)
    np.testing.assert_array_equal(ekf.kf.P, twin.kf.P)


@pytest.mark.parametrize("frame", [
    dict(camera=None), dict(camera="camera"), dict(wheel_index=1.5), dict(wheel_index=True),
    dict(wheel_index="1"), dict(wheel_index=4), dict(wheel_index=-1), dict(t_s="0.05")], ids=str)
def test_a_malformed_image_frame_is_rejected_and_the_rest_of_the_tick_used(frame):
    # A uint8 image of a valid wheel, but no camera model, a wheel index that is no index or
    # a time that is no number: rejected and counted like any bad message, and the pose fix
    # that came with it is used (the filter ends where its twin without the frame does).
    cam = ImprintCamera(px_per_m=4000.0, image_size=(16, 16), track_offset_m=0.13)
    ekf, twin = SlipEKF(ROVER, SOIL), SlipEKF(ROVER, SOIL)
    msgs = [Measurement(GYRO, 0.01, [0.0, 0.0, 0.0], GYRO_STD),
            Measurement(ACCEL, 0.01, [0.0, 0.0, G], ACCEL_STD),
            Measurement(POSE_FIX, 0.08, [0.02, 0.0, 0.0], [1e-3, 1e-3, 1e-3])]
    bad = ImageFrame(**{"t_s": 0.05, "wheel_index": 1, "image": np.zeros((16, 16), np.uint8),
                        "camera": cam, **frame})
    for f in (ekf, twin):
        f.reset(VehicleState(0.0, 0.0, 0.0))
    state, slip = ekf.step([*msgs, bad], WheelCommand.stop(), 0.1)
    twin.step(msgs, WheelCommand.stop(), 0.1)
    assert ekf.restores == {} and ekf.healthy
    assert ekf.rejections["imprint"]["invalid"] == 1 and ekf.imprint_log == []
    assert state.x_m > 0.015  # the fix was taken
    np.testing.assert_array_equal(ekf.kf.x, twin.kf.x)
    np.testing.assert_array_equal(ekf.kf.P, twin.kf.P)


def test_a_pose_fix_across_the_heading_wrap_is_taken_by_its_wrapped_residual():
    # Filter at ψ = π − 1 mrad, fix at −π + 1 mrad: 2 mrad apart, not 2π. The fix is taken and
    # pulls the heading across π; the state's heading stays within [−π, π].
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, math.pi - 1e-3))
    t = ekf.t_s
    ekf.step([Measurement(POSE_FIX, t, [0.0, 0.0, -math.pi + 1e-3], [1e-3, 1e-3, 1e-4])],
             WheelCommand.stop(), t)
    assert ekf.rejections[POSE_FIX] == dict.fromkeys(ekf.rejections[POSE_FIX], 0)
    assert not ekf.reacquired
    yaw = ekf.kf.x[em.IPSI]
    assert -math.pi <= yaw <= -math.pi + 1e-3


def test_standing_still_is_a_zero_twist_with_the_yaw_rate_std_over_the_half_wheelbase():
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    seen = []
    update = ekf._update

    def recorded(blocks):
        seen.extend(b for b in blocks if b[0] == "standstill")
        return update(blocks)

    ekf._update = recorded
    run(ekf, 0.1, WheelCommand.stop())
    assert len(seen) == 10  # one per gyro sample
    zs = ekf.config.standstill_std_mps
    for _, z, _, hm, r, _ in seen:
        np.testing.assert_array_equal(z, np.zeros(3))
        np.testing.assert_array_equal(hm[:, em.IVX:em.IW + 1], np.eye(3))
        np.testing.assert_allclose(r, [zs ** 2, zs ** 2, (zs / ROVER.half_wheelbase_m) ** 2],
                                   rtol=1e-15)


def test_the_imu_blocks_carry_the_z_gyros_variance_and_the_accelerometers_plus_model_error():
    # Gyro std (1, 1, 0.002) rad/s: the yaw-rate row has the z axis' variance; accelerometer std
    # (0.01, 0.02, 0.03) m/s²: each row its own variance plus accel_model_std_mps2².
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    seen = {}
    update = ekf._update

    def recorded(blocks):
        seen.update((b[0], b) for b in blocks)
        return update(blocks)

    ekf._update = recorded
    acc_std = np.array([0.01, 0.02, 0.03])
    ekf.step([Measurement(GYRO, 0.01, [0.0, 0.0, 0.0], [1.0, 1.0, 0.002]),
              Measurement(ACCEL, 0.01, [0.0, 0.0, G], acc_std),
              Measurement(POSE_FIX, 0.01, [0.0, 0.0, 0.0], 1e-3)], WheelCommand.stop(), 0.01)
    np.testing.assert_allclose(seen[GYRO][4], [0.002 ** 2], rtol=1e-15)
    np.testing.assert_allclose(seen[ACCEL][4], acc_std ** 2 + ekf.config.accel_model_std_mps2 ** 2,
                               rtol=1e-15)


def test_a_measurement_with_one_infinite_std_is_rejected_as_invalid():
    # Finite values, and a std that is finite on two axes but infinite on the third: no
    # measurement (its R would be infinite), rejected and counted, never used.
    ekf, twin = SlipEKF(ROVER, SOIL), SlipEKF(ROVER, SOIL)
    for f in (ekf, twin):
        f.reset(VehicleState(0.0, 0.0, 0.0))
    fix = Measurement(POSE_FIX, 0.05, [0.02, 0.0, 0.0], [1e-3, 1e-3, math.inf])
    ekf.step([fix], WheelCommand.stop(), 0.1)
    twin.step([], WheelCommand.stop(), 0.1)
    assert ekf.rejections[POSE_FIX]["invalid"] == 1 and ekf.healthy
    np.testing.assert_array_equal(ekf.kf.x, twin.kf.x)
    np.testing.assert_array_equal(ekf.kf.P, twin.kf.P)


def test_a_measurement_with_zero_std_is_used_with_its_noise_floor():
    # A std of 0 (a sensor that claims to be exact) is no bad message: the fix is taken, its
    # noise floored at 0.1 mm, and the position moves onto it.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    ekf.step([Measurement(POSE_FIX, 0.05, [0.005, 0.0, 0.0], 0.0)], WheelCommand.stop(), 0.05)
    assert ekf.rejections[POSE_FIX] == dict.fromkeys(ekf.rejections[POSE_FIX], 0)
    assert ekf.kf.x[em.IX] == pytest.approx(0.005, abs=2e-4)
    assert math.sqrt(ekf.kf.P[em.IX, em.IX]) < 1e-4


def _filter_at_rest(seconds=1.0):
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    run(ekf, seconds, WheelCommand.stop())
    return ekf


def test_a_block_of_a_failed_stack_is_gated_at_its_own_dimension():
    # A pose fix (3 rows) with an NIS of 9 — above χ²(1) = 6.6 but below χ²(3) = 11.3 at 99 % —
    # comes with a visual-odometry outlier at the filter's own time. The stack fails its gate;
    # gated block by block, the outlier is rejected and the fix is taken.
    ekf = _filter_at_rest()
    t = ekf.t_s
    std = np.array([1e-3, 1e-3, 2e-3])
    s = ekf.kf.P[:3, :3] + np.diag(std ** 2)
    y = 3.0 * np.linalg.cholesky(s)[:, 0]
    assert float(y @ np.linalg.solve(s, y)) == pytest.approx(9.0)
    x0 = ekf.kf.x.copy()
    fix = Measurement(POSE_FIX, t, x0[:3] + y, std)
    vo = Measurement(VISUAL_ODOMETRY, t, [0.5, 0.0], VO_STD)
    ekf.step([fix, vo], WheelCommand.stop(), t)
    r = ekf.rejections
    assert (r[VISUAL_ODOMETRY]["gate"], r[POSE_FIX]["gate"]) == (1, 0)
    assert abs(ekf.kf.x[em.IX] - x0[em.IX]) > 0.5 * abs(y[0])
    assert abs(ekf.kf.x[em.IVX]) < 1e-3


def test_a_reading_that_passes_its_own_gate_in_a_failed_stack_ends_its_run_of_rejections():
    # Three pose-fix outliers in a row (one short of gate_lockout_count), then a good fix that
    # comes with a visual-odometry outlier (the stack fails, the fix passes on its own), then
    # two more pose-fix outliers: the good fix ended the run, so both are gated out and none
    # is taken by re-acquisition.
    ekf = _filter_at_rest()
    assert ekf.config.gate_lockout_count == 4

    def tick(fix, *extra):
        t = ekf.t_s
        ekf.step([Measurement(POSE_FIX, t + 0.05, fix, 1e-3),
                  *(dataclasses.replace(m, t_s=t + 0.05) for m in extra)],
                 WheelCommand.stop(), t + 0.1)

    far = [5.0, 0.0, 0.0]
    for _ in range(3):
        tick(far)
    assert ekf.rejections[POSE_FIX]["gate"] == 3
    tick([0.0, 0.0, 0.0], Measurement(VISUAL_ODOMETRY, 0.0, [0.5, 0.0], VO_STD))
    assert ekf.rejections[VISUAL_ODOMETRY]["gate"] == 1
    assert ekf.rejections[POSE_FIX]["gate"] == 3
    for _ in range(2):
        tick(far)
    assert ekf.rejections[POSE_FIX]["gate"] == 5
    assert POSE_FIX not in ekf.reacquired
    assert abs(ekf.kf.x[em.IX]) < 1e-3


def test_an_update_leaves_the_covariance_exactly_symmetric():
    # The Joseph form's product is symmetric only to rounding; after an update P is its own
    # transpose to the last bit.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.03, 0.0, 0.0))
    drive = WheelCommand(np.full(4, 0.1), np.full(4, 0.9))
    run(ekf, 1.0, drive, omega=0.9, steer=0.1)
    x, t = ekf.kf.x, ekf.t_s
    msgs = [Measurement(POSE_FIX, t, x[:3] + [1e-3, -1e-3, 1e-3], [1e-3, 1e-3, 2e-3]),
            Measurement(VISUAL_ODOMETRY, t, x[em.IVX:em.IVY + 1] + [1e-3, 0.0], VO_STD),
            *msgs_at(t, omega=0.9, steer=0.1)]
    ekf.step(msgs, drive, t)
    p = ekf.kf.P
    assert not np.array_equal(p, np.diag(np.diag(p)))
    np.testing.assert_array_equal(p, p.T)


def test_an_update_that_leaves_a_variance_at_zero_is_undone_and_counted():
    # A state known exactly (zero variance, no correlation) that no measurement moves keeps its
    # zero variance through the update: P is not positive definite, so the update is undone
    # and counted as numerical, never used.
    ekf = _filter_at_rest()
    ekf.kf.P[em.IBS, :] = 0.0
    ekf.kf.P[:, em.IBS] = 0.0
    x0, p0 = ekf.kf.x.copy(), ekf.kf.P.copy()
    t = ekf.t_s
    fix = (POSE_FIX, x0[:3] + [2e-3, 0.0, 0.0], x0[:3].copy(), ekf._h_pose,
           np.full(3, 1e-3) ** 2, (2,))
    ekf._update([fix])
    assert ekf.rejections[POSE_FIX]["numerical"] == 1
    assert ekf.rejections[POSE_FIX]["gate"] == 0 and ekf.t_s == t
    np.testing.assert_array_equal(ekf.kf.x, x0)
    np.testing.assert_array_equal(ekf.kf.P, p0)


def test_an_outlier_is_gated_and_a_persistent_disagreement_reacquired():
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    run(ekf, 1.0, WheelCommand.stop())
    far = Measurement(POSE_FIX, 1.05, [5.0, 0.0, 0.0], 0.001)
    ekf.step([far], WheelCommand.stop(), 1.1)
    assert ekf.rejections[POSE_FIX]["gate"] == 1 and abs(ekf.kf.x[0]) < 1e-3
    for k in (2, 3, 4):  # the same disagreement again: still gated out ...
        ekf.step([dataclasses.replace(far, t_s=1.0 + 0.1 * k)], WheelCommand.stop(),
                 1.0 + 0.1 * k + 0.05)
    assert ekf.config.gate_lockout_count == 4
    assert ekf.rejections[POSE_FIX]["gate"] == 4 and abs(ekf.kf.x[0]) < 1e-3
    # ... and after four in a row (EkfConfig.gate_lockout_count) the next is taken, noise
    # inflated.
    ekf.step([dataclasses.replace(far, t_s=1.5)], WheelCommand.stop(), 1.55)
    assert ekf.rejections[POSE_FIX]["gate"] == 4 and ekf.reacquired[POSE_FIX] == 1
    assert ekf.kf.x[0] > 0.01  # moved toward the fix, by far more than its prior σ


def _fixes_with_outliers(lockout, every, n):
    """At rest with a pose fix every 0.1 s; every ``every``-th fix is 5 m off. The number of
    fixes gated out and taken by re-acquisition after each outlier."""
    rng = np.random.default_rng(0)
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(gate_lockout_count=lockout))
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    out = []
    for k in range(n):
        t0 = round(0.1 * k, 10)
        msgs = [m for j in range(10) for m in msgs_at(round(t0 + (j + 1) * 0.01, 10), rng=rng)]
        outlier = k % every == every - 1
        fix = [5.0, 0.0, 0.0] if outlier else rng.normal(0, 1e-3, 3).tolist()
        msgs.append(Measurement(POSE_FIX, round(t0 + 0.05, 10), fix, [1e-3, 1e-3, 1e-3]))
        ekf.step(msgs, WheelCommand.stop(), round(t0 + 0.1, 10))
        if outlier:
            out.append((ekf.rejections[POSE_FIX]["gate"], ekf.reacquired.get(POSE_FIX, 0)))
    return out, ekf


def test_good_readings_between_outliers_end_the_run_of_rejections():
    # Isolated outliers, each followed by nine good fixes taken in the stacked update, are not
    # rejections in a row: every one of them is gated out, none taken.
    out, ekf = _fixes_with_outliers(4, 10, 60)
    assert out == [(k, 0) for k in range(1, 7)]
    assert abs(ekf.kf.x[em.IX]) < 0.01


def test_a_lockout_count_of_one_rejects_one_reading_and_takes_the_next():
    out, _ = _fixes_with_outliers(1, 1, 4)
    assert out == [(1, 0), (1, 1), (2, 1), (2, 2)]


def test_step_never_raises_even_on_garbage():
    ekf = SlipEKF(ROVER, SOIL)
    state, slip = ekf.step([object()], WheelCommand.stop(), 0.1)  # not a message at all
    assert state.is_finite() and not ekf.healthy and not slip.valid
    state, slip = ekf.step([], WheelCommand(np.full(4, math.nan), np.full(4, math.inf)), 0.2)
    assert state.is_finite()


_POSE_TWIST = ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps")


@pytest.mark.parametrize("name", [*_POSE_TWIST, "roll_rad", "pitch_rad", "steer_rad", "cov"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_initial_field_falls_back_to_the_prior(name, bad):
    # Every field of the initial state alike: a non-finite one is replaced by the filter's
    # prior for it (what a reset without that field gives), the others are kept, and the
    # filter runs on. A NaN in the state stayed there for good: every prediction was
    # non-finite and restored to it.
    good = VehicleState(0.1, -0.2, 0.3, 0.0, 0.0, 0.0, steer_rad=np.full(4, 0.05),
                        roll_rad=0.02, pitch_rad=-0.03, cov=np.diag(np.full(6, 4e-6)))
    value = np.full(4, bad) if name == "steer_rad" else (
        np.full((6, 6), bad) if name == "cov" else bad)
    prior = None if name in ("roll_rad", "pitch_rad", "steer_rad", "cov") else 0.0
    ekf, ref = SlipEKF(ROVER, SOIL), SlipEKF(ROVER, SOIL)
    ekf.reset(dataclasses.replace(good, **{name: value}))
    ref.reset(dataclasses.replace(good, **{name: prior}))
    np.testing.assert_array_equal(ekf.kf.x, ref.kf.x)
    if name in _POSE_TWIST:
        # Its covariance is the prior's, not the one given for a value that was not.
        i = _POSE_TWIST.index(name)
        p0 = SlipEKF(ROVER, SOIL).kf.P
        assert ekf.kf.P[i, i] == p0[i, i]
        assert np.count_nonzero(ekf.kf.P[i, :6]) == 1
        others = [k for k in range(6) if k != i]
        np.testing.assert_array_equal(ekf.kf.P[np.ix_(others, others)],
                                      ref.kf.P[np.ix_(others, others)])
    else:
        np.testing.assert_array_equal(ekf.kf.P, ref.kf.P)
    state, slip = run(ekf, 1.0, WheelCommand.stop(), pose=lambda t: [0.1, -0.2, 0.3])
    assert ekf.restores == {} and state.is_finite() and np.all(np.isfinite(ekf.kf.P))
    assert math.isfinite(state.roll_rad) and np.all(np.isfinite(state.steer_rad))


def test_an_initial_covariance_that_is_no_covariance_falls_back_to_the_prior():
    ekf, ref = SlipEKF(ROVER, SOIL), SlipEKF(ROVER, SOIL)
    bad = np.diag([1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6])
    bad[0, 1] = bad[1, 0] = 1e-3  # not positive semi-definite
    ekf.reset(VehicleState(0.0, 0.0, 0.0, cov=bad))
    ref.reset(VehicleState(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(ekf.kf.P, ref.kf.P)
    # A variance of zero is a state known exactly, and is kept.
    exact = np.diag([0.0, 0.0, 1e-4, 1e-8, 1e-8, 1e-8])
    ekf.reset(VehicleState(0.0, 0.0, 0.0, cov=exact))
    assert ekf.kf.P[0, 0] < 1e-12 and ekf.kf.P[2, 2] == pytest.approx(1e-4)


# --- the imprint update, with a stand-in for the image estimator ---------------------------

_TRACK_OFFSET_M = 0.13
_CAM = ImprintCamera(px_per_m=4000.0, image_size=(16, 16), track_offset_m=_TRACK_OFFSET_M)
#: Wheel rates under a body that drives straight at _V: every wheel has a slip of its own.
_OMEGA = np.array([0.8, 0.9, 1.0, 0.85])
_V = 0.035


class _Reading:
    """An image estimator that reads whatever the test sets (slip, slip angle [rad])."""

    value = (0.0, 0.0)

    def __init__(self, wheel, camera):
        pass

    def estimate(self, image):
        s, b = _Reading.value
        return types.SimpleNamespace(ok=True, slip=s, side_slip_rad=b, slip_std=0.005,
                                     side_slip_std_rad=math.radians(0.3))


def _drive(ekf, t, seconds, omega, v):
    """Noise-free IMU, encoders and visual odometry of a straight drive at ``v`` [m/s]."""
    cmd = WheelCommand(np.zeros(4), omega)
    for _ in range(round(seconds / 0.1)):
        msgs = []
        for j in range(10):
            tj = round(t + (j + 1) * 0.01, 10)
            msgs += [Measurement(GYRO, tj, [0.0, 0.0, 0.0], GYRO_STD),
                     Measurement(ACCEL, tj, [0.0, 0.0, G], ACCEL_STD)]
            if j % 2:
                msgs += [Measurement(WHEEL_ENCODERS, tj, omega, ENC_STD),
                         Measurement(STEERING_ENCODERS, tj, np.zeros(4), STEER_STD)]
        msgs.append(Measurement(VISUAL_ODOMETRY, round(t + 0.1, 10), [v, 0.0], VO_STD))
        t = round(t + 0.1, 10)
        ekf.step(msgs, cmd, t)
    return t


def _imprint_filter():
    """A filter that started from rest and drove 8 s (28 cm) at _V on the wheel rates _OMEGA,
    its common slip drift rates set to 0.01 /s and 0.2 °/s; the imprint blocks it updates
    with are recorded in ``ekf.imprint_blocks``."""
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False), imprint_estimator=_Reading)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    t = _drive(ekf, 0.0, 1.0, np.zeros(4), 0.0)
    t = _drive(ekf, t, 8.0, _OMEGA, _V)
    ekf.kf.x[em.ISDOT], ekf.kf.x[em.IBDOT] = 0.01, math.radians(0.2)
    ekf.imprint_blocks = []
    update = ekf._update

    def recorded(blocks):
        ekf.imprint_blocks += [b for b in blocks if b[0] == IMPRINT]
        return update(blocks)

    ekf._update = recorded
    return ekf, t


def _image(ekf, t, j):
    """One image of wheel j at the filter's own time (no prediction before it)."""
    ekf.step([ImageFrame(t, j, np.zeros((16, 16), np.uint8), _CAM)],
             WheelCommand(np.zeros(4), _OMEGA), t)


def test_the_imprint_is_dated_by_the_distance_the_wheel_travelled():
    # At a constant 3.5 cm/s the track under the camera, 13 cm behind the wheel, was laid
    # 13 cm / 3.5 cm/s ago; the drift rates enter with that delay, negatively (the image
    # shows the slip of then, the current one less the drift since), and the drift model's
    # variance grows with it.
    ekf, t = _imprint_filter()
    c = ekf.config
    delay = _TRACK_OFFSET_M / _V
    for j in range(4):
        got, laid = ekf._delay(j, _TRACK_OFFSET_M, t)
        assert got == pytest.approx(delay, rel=1e-3)
        assert laid == pytest.approx(ekf._distance[j] - _TRACK_OFFSET_M, abs=1e-9)
    j = 2
    sl, jac = ekf._slips(ekf.kf.x)
    _Reading.value = (float(sl[j]), float(sl[4 + j]))
    _image(ekf, t, j)
    (name, z, h, hm, r, ang), = ekf.imprint_blocks
    x = ekf.kf.x  # (the update has moved it; h and H are of the state before)
    want = jac[[j, 4 + j]].copy()
    want[0, em.ISDOT] -= delay
    want[1, em.IBDOT] -= delay
    np.testing.assert_allclose(hm, want, rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(h, [sl[j] - delay * 0.01, sl[4 + j] - delay * math.radians(0.2)],
                               rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(r, [0.005 ** 2 + c.slip_drift_per_sqrt_s ** 2 * delay,
                                   math.radians(0.3) ** 2
                                   + c.slip_angle_drift_rad_per_sqrt_s ** 2 * delay], rtol=1e-3)
    assert ang == (1,) and np.all(np.isfinite(x))


@pytest.mark.parametrize("j", range(4))
def test_an_imprint_reading_is_compared_with_its_own_wheels_slip_of_then(j):
    # Every wheel slips differently (same body velocity, different wheel rates). A reading
    # that is wheel j's slip of 13 cm ago — its slip now less the drift since — agrees with
    # the filter: it is used and moves nothing. Compared with another wheel, or with the drift
    # taken the wrong way, the same reading is far off.
    ekf, t = _imprint_filter()
    x0 = ekf.kf.x.copy()
    sl, _ = ekf._slips(x0)
    assert np.min(np.abs(np.diff(np.sort(sl[:4])))) > 0.04
    delay = _TRACK_OFFSET_M / _V
    _Reading.value = (float(sl[j] - delay * 0.01), float(sl[4 + j] - delay * math.radians(0.2)))
    _image(ekf, t, j)
    assert len(ekf.imprint_blocks) == 1 and not any(ekf.rejections[IMPRINT].values())
    assert ekf.restores == {}
    np.testing.assert_allclose(ekf.kf.x, x0, rtol=0.0, atol=1e-6)


def test_an_imprint_reading_pulls_its_wheels_slip_of_then_toward_it():
    ekf, t = _imprint_filter()
    j, delay = 1, _TRACK_OFFSET_M / _V

    def then(x):
        sl, _ = ekf._slips(x)
        return np.array([sl[j] - delay * x[em.ISDOT], sl[4 + j] - delay * x[em.IBDOT]])

    before = then(ekf.kf.x)
    reading = before + [0.02, math.radians(1.0)]
    _Reading.value = tuple(reading)
    _image(ekf, t, j)
    assert not any(ekf.rejections[IMPRINT].values())
    moved = (then(ekf.kf.x) - before) / (reading - before)
    assert np.all(moved > 0.1) and np.all(moved < 1.0)


def test_track_laid_during_a_start_from_rest_is_not_used():
    # The first imprint_start_skip_m (5 cm) of a wheel's travel after it starts from rest is
    # the start's transient: an image of that track is counted, not used. Track laid later is.
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False), imprint_estimator=_Reading)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    t = _drive(ekf, 0.0, 1.0, np.zeros(4), 0.0)
    t = _drive(ekf, t, 5.0, _OMEGA, _V)  # 17.5 cm: the track under the camera was laid at 4.5
    assert (ekf._distance - _TRACK_OFFSET_M).max() < ekf.config.imprint_start_skip_m
    sl, _ = ekf._slips(ekf.kf.x)
    _Reading.value = (float(sl[0]) + 0.05, float(sl[4]))
    x0 = ekf.kf.x.copy()
    _image(ekf, t, 0)
    assert ekf.rejections[IMPRINT]["transient"] == 1
    np.testing.assert_array_equal(ekf.kf.x, x0)
    t = _drive(ekf, t, 1.0, _OMEGA, _V)  # 21 cm: laid at 8 cm
    assert (ekf._distance - _TRACK_OFFSET_M).min() > ekf.config.imprint_start_skip_m
    x0 = ekf.kf.x.copy()
    _image(ekf, t, 0)
    assert ekf.rejections[IMPRINT]["transient"] == 1 and ekf.rejections[IMPRINT]["gate"] == 0
    assert not np.array_equal(ekf.kf.x, x0)


def test_track_laid_before_a_wheels_restart_is_used_and_its_restart_transient_is_not():
    # Drive 8 s (28 cm), stop for 1 s, start again. Right after the restart the camera, 13 cm
    # behind the wheel, sees track laid before the stop (at ~15 cm): the slip of the earlier
    # driving, used. Once the track in view was laid within 5 cm after the restart it is that
    # start's transient, counted and not used; past it, track is used again.
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False), imprint_estimator=_Reading)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    t = _drive(ekf, 0.0, 1.0, np.zeros(4), 0.0)
    t = _drive(ekf, t, 8.0, _OMEGA, _V)
    t = _drive(ekf, t, 1.0, np.zeros(4), 0.0)
    t = _drive(ekf, t, 0.5, _OMEGA, _V)
    restart = ekf._start_distance[0]
    assert restart > 0.25 and ekf._distance[0] - _TRACK_OFFSET_M < restart

    def image_moves_the_state():
        sl, _ = ekf._slips(ekf.kf.x)
        _Reading.value = (float(sl[0]) + 0.02, float(sl[4]))
        x0 = ekf.kf.x.copy()
        _image(ekf, t, 0)
        assert ekf.rejections[IMPRINT]["gate"] == 0
        return not np.array_equal(ekf.kf.x, x0)

    assert image_moves_the_state() and ekf.rejections[IMPRINT]["transient"] == 0
    t = _drive(ekf, t, 4.0, _OMEGA, _V)  # the track in view was laid just after the restart
    laid = ekf._distance[0] - _TRACK_OFFSET_M
    assert restart <= laid < restart + ekf.config.imprint_start_skip_m
    assert not image_moves_the_state() and ekf.rejections[IMPRINT]["transient"] == 1
    t = _drive(ekf, t, 2.0, _OMEGA, _V)
    assert ekf._distance[0] - _TRACK_OFFSET_M > restart + ekf.config.imprint_start_skip_m
    assert image_moves_the_state() and ekf.rejections[IMPRINT]["transient"] == 1


def _drive_with_a_wheel_at_rest(ekf, seconds, held, v=0.03, omega=0.9, image_every=5):
    """From rest, drive 10 Hz ticks: wheel 1 held at rest (``held = "stuck"``: commanded like
    the others, its encoder reads 0; ``"stopped"``: commanded 0), the others at ``omega``, the
    commands changing by ±0.02 rad/s every 0.5 s; visual odometry says ``v``, an image of
    wheel 2 every ``image_every`` ticks. Returns the ticks' times."""
    rng = np.random.default_rng(1)
    t, times = ekf.t_s, []
    for k in range(round(seconds / 0.1)):
        cmd = np.full(4, omega + 0.02 * math.sin(k // 5))
        enc = np.full(4, omega)
        enc[0] = 0.0
        if held == "stopped":
            cmd[0] = 0.0
        msgs = []
        for j in range(10):
            tj = round(t + (j + 1) * 0.01, 10)
            msgs += [Measurement(GYRO, tj, rng.normal(0, 1e-3, 3), 1e-3),
                     Measurement(ACCEL, tj, [0.0, 0.0, G] + rng.normal(0, 0.02, 3), 0.02)]
            if j % 2:
                msgs += [Measurement(WHEEL_ENCODERS, tj, enc + rng.normal(0, ENC_STD, 4),
                                     ENC_STD),
                         Measurement(STEERING_ENCODERS, tj, rng.normal(0, 1e-3, 4), 1e-3)]
        t = round(t + 0.1, 10)
        msgs.append(Measurement(VISUAL_ODOMETRY, t, [v + rng.normal(0, VO_STD),
                                                     rng.normal(0, VO_STD)], VO_STD))
        if k % image_every == image_every - 1:
            msgs.append(ImageFrame(t, 1, np.zeros((16, 16), np.uint8), _CAM))
        ekf.step(msgs, WheelCommand(np.zeros(4), cmd), t)
        times.append(t)
    return times


class _Refusing:
    """An image estimator that reads nothing in any image."""

    def __init__(self, wheel, camera):
        pass

    def estimate(self, image):
        return types.SimpleNamespace(ok=False, reason="no trace found", slip=math.nan,
                                     side_slip_rad=math.nan)


def test_an_image_the_estimator_cannot_read_is_logged_and_counted_not_used():
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False), imprint_estimator=_Refusing)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    t = _drive(ekf, 0.0, 1.0, np.zeros(4), 0.0)
    t = _drive(ekf, t, 8.0, _OMEGA, _V)
    x0 = ekf.kf.x.copy()
    _image(ekf, t, 2)
    assert ekf.rejections[IMPRINT]["no_estimate"] == 1
    assert [(tt, j, e.ok) for tt, j, e in ekf.imprint_log] == [(t, 2, False)]
    np.testing.assert_array_equal(ekf.kf.x, x0)


def test_without_history_an_image_is_dated_by_its_own_wheels_speed():
    # Turning at 3 cm/s and 0.1 rad/s, before the filter has kept any history: the track
    # 13 cm back was laid 13 cm / (that wheel's speed) ago, each wheel at its own speed
    # |(v_x − ω y_i, v_y + ω x_i)|.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.03, 0.0, 0.1))
    assert ekf._history == []
    offsets = rover_wheel_offsets(ROVER)
    speeds = np.hypot(0.03 - 0.1 * offsets[:, 1], 0.1 * offsets[:, 0])
    assert np.ptp(speeds) > 0.2 * speeds.min()
    for j in range(4):
        delay, laid = ekf._delay(j, _TRACK_OFFSET_M, 0.0)
        assert delay == pytest.approx(_TRACK_OFFSET_M / speeds[j], rel=1e-12)
        assert laid == -_TRACK_OFFSET_M


def test_an_image_is_skipped_by_its_own_wheels_start_from_rest_only():
    # Wheel 1 commanded to stop while the others drive 10 s (30 cm), then started: wheel 1's
    # start is dated at 30 cm of its travel, the others' at 0. Half a second later the track
    # under the camera was laid at ≈ 18.5 cm: within 5 cm of wheel 1's start (before it, even)
    # but long after wheel 2's. An image of wheel 1 is counted as the transient, one of wheel
    # 2 is used.
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False), imprint_estimator=_Reading)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    _drive_with_a_wheel_at_rest(ekf, 10.0, "stopped", image_every=10 ** 6)
    t = _drive(ekf, ekf.t_s, 0.5, np.full(4, 0.9), 0.03)
    assert ekf._start_distance[0] > 0.25 and np.all(ekf._start_distance[1:] == 0.0)
    sl, _ = ekf._slips(ekf.kf.x)
    for j, transients_so_far in ((0, 1), (1, 1)):
        _Reading.value = (float(sl[j]), float(sl[4 + j]))
        x0 = ekf.kf.x.copy()
        ekf.step([ImageFrame(t, j, np.zeros((16, 16), np.uint8), _CAM)],
                 WheelCommand(np.zeros(4), np.full(4, 0.9)), t)
        assert ekf.rejections[IMPRINT]["transient"] == transients_so_far
        assert np.array_equal(ekf.kf.x, x0) is (j == 0)
    assert ekf.rejections[IMPRINT]["gate"] == 0 and ekf.rejections[IMPRINT]["no_estimate"] == 0


@pytest.mark.parametrize("held", ["stuck", "stopped"])
def test_a_wheel_held_at_rest_does_not_restart_the_others(held):
    # One wheel held at rest while the others drive, their commands changing every 0.5 s: the
    # only start from rest is the real one. It is solved once, dates each wheel's start by the
    # distance it had then, and the start's exceptions end once the wheels have travelled
    # imprint_start_skip_m from it. (Every change of the command used to restart all four
    # wheels: the start's exceptions never ended.)
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False), imprint_estimator=_Reading)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    solved = []
    start_slips = ekf._start_slips

    def counted(*args):
        solved.append(ekf.t_s)
        return start_slips(*args)

    ekf._start_slips = counted
    _drive_with_a_wheel_at_rest(ekf, 0.2, held)
    assert ekf._starting_up()
    _drive_with_a_wheel_at_rest(ekf, 29.8, held)
    assert solved == [0.0]
    np.testing.assert_array_equal(ekf._start_distance, np.zeros(4))
    assert (ekf._distance - ekf._start_distance).min() > ekf.config.imprint_start_skip_m
    assert not ekf._starting_up()


@pytest.mark.parametrize("held", ["stuck", "stopped"])
def test_a_wheel_held_at_rest_is_dragged_and_the_others_images_are_used(held):
    # The same drive: the body moves at 3 cm/s on three wheels turning at 0.9 rad/s, slip
    # 1 − v / (r_s ω), and drags the fourth. The held wheel keeps the ground velocity of its
    # centre, so the twist stays where the ground velocity says it is, the distances the
    # wheels travel are the body's, and the images of a driving wheel agree with the filter
    # and are used once their track was laid 5 cm after the start. (Taken at its start
    # slip, the held wheel's velocity of ≈ 0 pulled the twist toward rest at every
    # prediction: the filter had the rover at a tenth of its speed and gated out the
    # ground velocity.)
    v, omega, seconds = 0.03, 0.9, 30.0
    s_true = 1.0 - v / (R_S * omega)
    _Reading.value = (s_true, 0.0)
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False), imprint_estimator=_Reading)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    times = _drive_with_a_wheel_at_rest(ekf, seconds, held, v=v, omega=omega)
    assert ekf.restores == {}
    assert ekf.rejections[VISUAL_ODOMETRY]["gate"] == 0
    assert ekf.kf.x[em.IVX] == pytest.approx(v, abs=3 * math.sqrt(ekf.kf.P[em.IVX, em.IVX]))
    np.testing.assert_allclose(ekf._distance, v * times[-1], rtol=0.05)
    images = [t for t, j, _ in ekf.imprint_log]
    early = sum(v * t - _TRACK_OFFSET_M < ekf.config.imprint_start_skip_m for t in images)
    r = ekf.rejections[IMPRINT]
    assert r["transient"] <= early + 1
    # (The stuck wheel's motor model, without a torque to say it is held, pulls it toward its
    # command between two encoder samples: the slip angles carry that noise, and a reading
    # may fail its gate.)
    assert len(images) - sum(r.values()) >= 0.9 * (len(images) - early)
    assert not ekf._starting_up()


def test_model_perturbation_sizes_and_the_slip_definition():
    rng = np.random.default_rng(0)
    r0, s0 = ModelPerturbation(scale=0.0).apply(ROVER, SOIL, rng)
    assert r0 == ROVER and s0 == SOIL
    ratios = []
    for seed in range(400):
        r, s = ModelPerturbation().apply(ROVER, SOIL, np.random.default_rng(seed))
        assert r.wheel.shearing_radius_m == pytest.approx(R_S, rel=1e-12)
        ratios.append([math.log(s.k_phi / SOIL.k_phi), math.log(r.mass_kg / ROVER.mass_kg),
                       math.log(r.cg_height_m / ROVER.cg_height_m)])
    np.testing.assert_allclose(np.std(ratios, axis=0), [0.2, 0.02, 0.1], rtol=0.15)


@pytest.mark.parametrize("kind", [int, np.int64, np.float32, np.float64, str],
                         ids=lambda k: k.__name__)
def test_model_perturbation_stores_its_numbers_as_the_floats_they_were_checked_as(kind):
    # Each field keeps the float its check returned, whatever type it was given in (an int
    # from a TOML file, a NumPy scalar from a sweep grid, a string).
    names = [f.name for f in dataclasses.fields(ModelPerturbation)]
    p = ModelPerturbation(**{name: kind(1) for name in names})
    for name in names:
        assert type(getattr(p, name)) is float, (name, getattr(p, name))
    assert p == ModelPerturbation(**{name: 1.0 for name in names})


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"EkfConfig.gate_probability = 1 is out of range"):
        EkfConfig(gate_probability=1.0)
    with pytest.raises(ConfigError, match=r"EkfConfig.twist_walk_mps_per_sqrt_s = -1"):
        EkfConfig(twist_walk_mps_per_sqrt_s=-1.0)
    with pytest.raises(ConfigError, match=r"EkfConfig.use_imprint = 1 must be true or false"):
        EkfConfig(use_imprint=1)
    with pytest.raises(ConfigError, match=r"EkfConfig.combined_slip = 1 must be true or false"):
        EkfConfig(combined_slip=1)


@pytest.mark.parametrize("value", [False, True, "0.02"])
@pytest.mark.parametrize("name", ["max_predict_dt_s", "twist_walk_mps_per_sqrt_s",
                                  "gate_probability", "start_slip", "gate_lockout_count"])
def test_a_numeric_field_takes_no_bool_or_string(name, value):
    # float(False) is 0 and float("0.02") is 0.02: neither is a number in a configuration.
    # False as the longest prediction step is a step of zero, and a prediction that never ends.
    with pytest.raises(ConfigError, match=rf"EkfConfig\.{name} = {re.escape(repr(value))} "
                                          r"is not a number"):
        EkfConfig(**{name: value})


def test_a_configuration_keeps_the_converted_value_and_its_switches_take_bools():
    c = EkfConfig(max_predict_dt_s=1, gate_lockout_count=4.0,
                  twist_walk_mps_per_sqrt_s=np.float32(0.25))
    assert type(c.max_predict_dt_s) is float and c.max_predict_dt_s == 1.0
    assert type(c.gate_lockout_count) is int and c.gate_lockout_count == 4
    assert type(c.twist_walk_mps_per_sqrt_s) is float and c.twist_walk_mps_per_sqrt_s == 0.25
    switches = {"use_imprint": False, "use_inversion": True, "combined_slip": False,
                "bulldozing": True, "soil_patch_in_strength": True}
    c = EkfConfig(**switches)
    assert {k: getattr(c, k) for k in switches} == switches
    for k in switches:
        with pytest.raises(ConfigError, match=rf"EkfConfig\.{k} = 0.0 must be true or false"):
            EkfConfig(**{k: 0.0})


def test_the_inversions_load_std_must_be_positive():
    # The inversion's covariance needs a load uncertainty: at zero every inversion would fail
    # inside the loop, so it is refused where it is configured.
    with pytest.raises(ConfigError, match=r"EkfConfig\.inversion_load_std_N = 0 is out of "
                                          r"range: must be in \(0, 1e\+06\]"):
        EkfConfig(inversion_load_std_N=0.0)
    assert EkfConfig(inversion_load_std_N=1e-3).inversion_load_std_N == 1e-3


def test_a_zero_prediction_step_cannot_stall_the_prediction():
    # The configuration refuses a zero step; the prediction loop does not rely on it.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    object.__setattr__(ekf.config, "max_predict_dt_s", 0.0)
    calls = []
    predict = ekf._predict

    def counted(dt):
        calls.append(dt)
        if len(calls) > 10_000:
            raise RuntimeError("the prediction does not end")
        return predict(dt)

    ekf._predict = counted
    ekf.step([], WheelCommand.stop(), 1e-7)
    assert ekf.restores == {} and ekf.t_s == 1e-7
    assert 0 < len(calls) <= 101


@pytest.mark.parametrize("combined", [True, False])
def test_start_slips_are_the_force_balance_of_the_configured_contact(combined):
    # A rover on a 10° side slope (roll 10°, downhill to its right) starting straight ahead:
    # the slips it expects are the steady slips of its own rover and soil on that plane, with
    # its contact model; computed here from the slope angle, not from its roll and pitch.
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(combined_slip=combined, bulldozing=combined))
    slope = math.radians(10.0)
    ekf.reset(VehicleState(x_m=0.0, y_m=0.0, yaw_rad=0.0, roll_rad=slope, pitch_rad=0.0))
    ekf._cmd = np.r_[np.zeros(4), np.full(4, 0.9)]
    ekf._start_slips()
    want = steady_slip(ROVER, SOIL, slope, -math.pi / 2, 0.0, 0.9,
                       forces=ExactForces(ContactModel(combined_slip=combined,
                                                       bulldozing=combined)))
    np.testing.assert_allclose(ekf._start[:4], want.slip_ratio, atol=1e-6)
    np.testing.assert_allclose(ekf._start[4:], want.slip_angle_rad, atol=1e-6)
    # The contact matters at this size: shared shear strength needs more slip for the same pull.
    other = steady_slip(ROVER, SOIL, slope, -math.pi / 2, 0.0, 0.9,
                        forces=ExactForces(ContactModel(combined_slip=not combined,
                                                        bulldozing=not combined)))
    assert np.abs(other.slip_ratio - want.slip_ratio).min() > 0.01


def test_a_gyro_bias_step_at_standstill_is_caught_and_relearned():
    # At rest the zero-twist update pins the yaw rate, so a step of the gyro bias shows as a
    # persistent residual: the bias watch re-opens the bias's covariance and the filter learns
    # the new bias within a few seconds instead of the minutes its random walk would take.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    run(ekf, 3.0, WheelCommand.stop(), bias=0.0)
    step = math.radians(0.3)
    for k in range(31, 61):
        t_end = k * 0.1
        msgs = [m for j in range(10)
                for m in msgs_at(round(t_end - 0.1 + (j + 1) * 0.01, 10), bias=step)]
        ekf.step(msgs, WheelCommand.stop(), t_end)
    assert ekf.reacquired.get("gyro_bias", 0) >= 1
    assert abs(ekf.kf.x[em.IBG] - step) < 0.1 * step


def test_a_steering_zero_error_is_learned_and_the_servo_model_keeps_it():
    # Servos commanded straight whose wheels point 2° off (trim): the encoders show it. The
    # filter learns the zero error, and its servo model then keeps the wheels there between
    # encoder samples instead of driving them back to the command at the rate limit (which
    # would turn the twist with them through the held-slip map).
    off, omega = math.radians(2.0), 0.9
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(use_inversion=False))
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    cmd = WheelCommand(np.zeros(4), np.full(4, omega))
    run(ekf, 10.0, cmd, omega=omega, steer=off)
    np.testing.assert_allclose(ekf.kf.x[em.IOFF], off, atol=math.radians(0.2))
    # 0.1 s of IMU samples only: at 1.5 rad/s a servo model without the zero error would be
    # back at the command (2° in 23 ms).
    msgs = [m for j in range(10) for m in msgs_at(round(10.0 + (j + 1) * 0.01, 10))
            if m.sensor in (GYRO, ACCEL)]
    state, _ = ekf.step(msgs, cmd, 10.1)
    np.testing.assert_allclose(state.steer_rad, off, atol=math.radians(0.2))


def _with_torque(ekf, seconds, command, omega, torque):
    """Drive as ``run`` does, with motor torque messages of ``torque`` at 50 Hz."""
    for k in range(1, round(seconds / 0.1) + 1):
        t_end = k * 0.1
        msgs = []
        for j in range(10):
            t = round(t_end - 0.1 + (j + 1) * 0.01, 10)
            msgs += msgs_at(t, omega=omega)
            if round(t * 100) % 2 == 0:
                msgs.append(Measurement(MOTOR_TORQUE, t, np.full(4, torque), 0.02))
        ekf.step(msgs, command, t_end)


@pytest.mark.parametrize("stall", [1.5, 0.0])
def test_a_wheel_held_on_its_torque_line_is_followed_by_its_encoder(stall):
    # Asked for 1.8 rad/s, the motors (T_stall 1.5 N·m, ω0 3 rad/s) deliver 0.6 N·m there, and
    # the soil takes 0.9 N·m: the wheels turn at 3 (1 − 0.9/1.5) = 1.2 rad/s, the encoders say
    # so. A filter that knows the torque line follows them; one whose motors reach every
    # command (stall = 0) gates the encoders out again and again. The encoders here read
    # 1.2 rad/s from the first sample on: a fast motor model (20 ms) keeps the start, which a
    # motor does not make in a step, from being what tells the two filters apart.
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(motor_stall_torque_Nm=stall, motor_no_load_radps=3.0,
                                         wheel_tau_s=0.02))
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    _with_torque(ekf, 3.0, WheelCommand(np.zeros(4), np.full(4, 1.8)), omega=1.2, torque=0.9)
    gated = ekf.rejections[WHEEL_ENCODERS]["gate"]
    if stall > 0:
        assert gated == 0
        np.testing.assert_allclose(ekf.kf.x[em.IOMEGA], 1.2, atol=0.02)
    else:
        assert gated > 20


def test_a_motor_below_its_torque_line_is_modelled_as_reaching_its_command():
    # 0.9 rad/s with 0.7 N·m (the motors deliver 1.5 (1 − 0.3) = 1.05 there): the torque line
    # is not reached, and the filter is the one of motors that reach every command, exactly.
    a, b = (SlipEKF(ROVER, SOIL, EkfConfig(motor_stall_torque_Nm=s)) for s in (1.5, 0.0))
    cmd = WheelCommand(np.zeros(4), np.full(4, 0.9))
    for f in (a, b):
        f.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
        _with_torque(f, 2.0, cmd, omega=0.9, torque=0.7)
    np.testing.assert_array_equal(a.kf.x, b.kf.x)


def test_a_silent_torque_sensor_caps_no_wheel():
    # On the torque line for 2 s (1.2 rad/s of the 1.8 asked for), then the torque sensor goes
    # silent while the wheels reach their command. Within MAX_TORQUE_AGE_S the last torque
    # still holds the model on the line (the encoders' jump to 1.8 is gated out); after it, a
    # silent sensor must cap nothing: no encoder is gated out any more and the model is at 1.8.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    cmd = WheelCommand(np.zeros(4), np.full(4, 1.8))
    _with_torque(ekf, 2.0, cmd, omega=1.2, torque=0.9)
    gated = []
    for k in range(21, 41):  # 2.1 … 4.0 s: encoders and IMU only
        t_end = k * 0.1
        ekf.step([m for j in range(10)
                  for m in msgs_at(round(t_end - 0.1 + (j + 1) * 0.01, 10), omega=1.8)],
                 cmd, t_end)
        gated.append(ekf.rejections[WHEEL_ENCODERS]["gate"])
    assert gated[-1] == gated[4]  # none gated out from 2.5 s on
    np.testing.assert_allclose(ekf.kf.x[em.IOMEGA], 1.8, atol=0.02)


@pytest.mark.parametrize("combined", [True, False])
def test_the_inversion_runs_at_the_estimated_slip_angle(combined):
    # A filter that holds its wheels at slip 0.3 and slip angle -20° (body sliding sideways,
    # wheels straight) is sent the torques those wheels make under combined slip. With its
    # contact model set to combined slip it inverts them at its slip angle and finds 0.3;
    # with the contact of [D] alone it finds less.
    ekf = SlipEKF(ROVER, SOIL, EkfConfig(combined_slip=combined, bulldozing=combined))
    ekf.reset(VehicleState(x_m=0.0, y_m=0.0, yaw_rad=0.0))
    r_s = ROVER.wheel.shearing_radius_m
    omega, s, beta = 0.9, 0.3, math.radians(-20.0)
    x = ekf.kf.x
    x[em.IVX] = r_s * omega * (1.0 - s)
    x[em.IVY] = x[em.IVX] * math.tan(beta)
    x[em.IOMEGA] = omega
    sl = ekf._slips(x)[0]
    np.testing.assert_allclose(sl[:4], s, atol=1e-12)
    np.testing.assert_allclose(sl[4:8], beta, atol=1e-12)
    loads = static_wheel_loads(ROVER, np.array(gravity_in_body(0.0, 0.0, ROVER.gravity_mps2)))
    torque = forces_at_load(loads, s, beta, ROVER.wheel, SOIL,
                            contact=ContactModel(combined_slip=True, bulldozing=True)).torque_Nm
    ekf._torque_sum[:] = torque
    ekf._torque_var[:] = 0.01 ** 2
    ekf._torque_n = 1
    ekf._inversion_update()
    got = np.asarray(ekf._last_inversion.slip)
    if combined:
        np.testing.assert_allclose(got, s, atol=0.005)
    else:
        assert np.all(got < s - 0.02)


@pytest.mark.parametrize("in_strength", [False, True])
def test_the_inversion_update_is_a_kalman_update_of_slip_plus_bias_plus_soil_error(in_strength):
    # Wheels 1–3 turning at slip 0.3, wheel 4 at rest; two torque samples of the torques those
    # wheels make. The update is the plain Kalman update (Joseph form) of the moving wheels'
    # inverted slips, measured as s_i + b_s + e_i with the inversion's variance (torque std:
    # that of the mean of the two samples) plus the model error; the wheel at rest is left
    # out without being counted as a failed inversion. With the soil error in log strength
    # the measurement is s_i + b_s + κ_i e_i, κ_i the inversion's slip per log strength.
    c = EkfConfig(soil_patch_in_strength=in_strength)
    ekf = SlipEKF(ROVER, SOIL, c)
    ekf.reset(VehicleState(x_m=0.0, y_m=0.0, yaw_rad=0.0))
    omega, s = 0.9, 0.3
    x = ekf.kf.x
    x[em.IVX] = R_S * omega * (1.0 - s)
    x[em.IOMEGA] = [omega, omega, omega, 0.0]
    x[em.IBS], x[em.ISOIL] = 0.01, [0.02, -0.01, 0.005, 0.0]
    loads = static_wheel_loads(ROVER, np.array(gravity_in_body(0.0, 0.0, G)))
    contact = ContactModel(combined_slip=True, bulldozing=True)
    torque = forces_at_load(loads, s, 0.0, ROVER.wheel, SOIL, contact=contact).torque_Nm
    torque = np.asarray(torque) * np.array([1.0, 1.02, 0.98, 1.0])
    ekf._torque_sum[:] = 2.0 * torque
    ekf._torque_var[:] = 0.02 ** 2 + 0.05 ** 2
    ekf._torque_n = 2
    x0, p0 = ekf.kf.x.copy(), ekf.kf.P.copy()

    inv = invert_load_torque(loads, torque, ROVER.wheel, SOIL, load_std_N=c.inversion_load_std_N,
                             torque_std_Nm=math.sqrt(0.02 ** 2 + 0.05 ** 2) / 2.0,
                             slip_angle_rad=0.0, contact=contact, strength_sensitivity=True)
    moving = [0, 1, 2]
    assert np.all(inv.ok[moving])
    slip0 = ekf._slips(x0)[0]
    h = np.zeros((3, em.N_STATE))
    for k in range(em.N_STATE):  # slip Jacobian by central differences
        dx = np.zeros(em.N_STATE)
        dx[k] = 1e-7
        h[:, k] = (ekf._slips(x0 + dx)[0][moving] - ekf._slips(x0 - dx)[0][moving]) / 2e-7
    k = inv.slip_per_log_strength[moving] if in_strength else np.ones(3)
    if in_strength:
        assert np.all((k > 0.4) & (k < 0.8))  # about 0.57 at slip 0.3
    h[:, em.IBS] += 1.0
    h[[0, 1, 2], [em.ISOIL.start + i for i in moving]] += k
    y = inv.slip[moving] - (slip0[moving] + x0[em.IBS] + k * x0[em.ISOIL][moving])
    r = np.diag(inv.cov[moving, 0, 0] + c.inversion_model_std ** 2)
    gain = p0 @ h.T @ np.linalg.inv(h @ p0 @ h.T + r)
    gain[em.IVOS] = 0.0
    keep = np.eye(em.N_STATE) - gain @ h
    p_ref = keep @ p0 @ keep.T + gain @ r @ gain.T

    ekf._inversion_update()
    assert ekf.rejections["inversion"] == dict.fromkeys(ekf.rejections["inversion"], 0)
    np.testing.assert_allclose(ekf.kf.x, x0 + gain @ y, rtol=0, atol=1e-7)
    np.testing.assert_allclose(ekf.kf.P, 0.5 * (p_ref + p_ref.T), rtol=1e-5, atol=1e-12)
    assert np.all(np.abs(ekf.kf.x - x0)[em.ISOIL][moving] > 1e-4)


def test_the_inversion_inverts_the_mean_torque_with_the_std_of_that_mean(monkeypatch):
    # Two torque samples with stds 0.02 and 0.05 N m before the first inversion (at 0.5 s):
    # inverted is their mean, with the std of a mean of two, √(0.02² + 0.05²) / 2.
    calls = []

    def recorded(loads, torque, *args, **kw):
        calls.append((np.array(torque), kw["torque_std_Nm"]))
        return invert_load_torque(loads, torque, *args, **kw)

    monkeypatch.setattr(ekf_module, "invert_load_torque", recorded)
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.02, 0.0, 0.0))
    ekf.kf.x[em.IOMEGA] = 0.9
    cmd = WheelCommand(np.zeros(4), np.full(4, 0.9))
    a, b = np.array([0.4, 0.5, 0.6, 0.7]), np.array([0.5, 0.6, 0.7, 0.8])
    ekf.step([Measurement(MOTOR_TORQUE, 0.45, a, 0.02), Measurement(MOTOR_TORQUE, 0.48, b, 0.05),
              Measurement(WHEEL_ENCODERS, 0.5, np.full(4, 0.9), ENC_STD)], cmd, 0.5)
    assert len(calls) == 1
    torque, std = calls[0]
    np.testing.assert_allclose(torque, 0.5 * (a + b), rtol=1e-15)
    assert std == pytest.approx(math.sqrt(0.02 ** 2 + 0.05 ** 2) / 2.0, rel=1e-12)


def test_a_braking_wheels_inversion_is_not_used_and_is_counted():
    # All wheels turning at slip 0.3, wheel 4's torque that of a wheel skidding at slip −0.2
    # (negative): its inversion is not used and is counted, its soil error is left as it was;
    # the other wheels' are updated.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(x_m=0.0, y_m=0.0, yaw_rad=0.0))
    omega, s = 0.9, 0.3
    x = ekf.kf.x
    x[em.IVX] = R_S * omega * (1.0 - s)
    x[em.IOMEGA] = omega
    x[em.ISOIL] = [0.02, -0.01, 0.005, 0.01]
    loads = static_wheel_loads(ROVER, np.array(gravity_in_body(0.0, 0.0, G)))
    contact = ContactModel(combined_slip=True, bulldozing=True)
    torque = np.asarray(forces_at_load(loads, s, 0.0, ROVER.wheel, SOIL, contact=contact).torque_Nm)
    torque[3] = float(forces_at_load(loads[3], -0.2, 0.0, ROVER.wheel, SOIL,
                                     contact=contact).torque_Nm)
    assert torque[3] < 0.0
    ekf._torque_sum[:] = torque * 1.02
    ekf._torque_var[:] = 0.02 ** 2
    ekf._torque_n = 1
    x0 = ekf.kf.x.copy()
    ekf._inversion_update()
    assert ekf._last_inversion.ok[3]  # the braking wheel inverts, but is not used
    assert ekf.rejections["inversion"]["no_estimate"] == 1
    assert ekf.kf.x[em.ISOIL.start + 3] == x0[em.ISOIL.start + 3]
    assert np.all(ekf.kf.x[em.ISOIL][:3] != x0[em.ISOIL][:3])


def test_the_motor_model_is_the_test_beds_velocity_loop():
    # The filter's wheel motors are the test bed's data sheet, as the simulator's actuators are:
    # the same velocity loop and torque line (a change to one of them should be a change to both).
    from sim.actuators import ActuatorConfig

    bed, c = ActuatorConfig.testbed(), EkfConfig()
    assert c.wheel_tau_s == bed.wheel_lag_s
    assert (c.motor_stall_torque_Nm, c.motor_no_load_radps) == (bed.motor_stall_torque_Nm,
                                                                bed.motor_no_load_radps)
    # ... and the process model's wheel follows a command step as a first-order lag of it.
    fns = functions()
    x = np.zeros(em.N_STATE)
    u = np.r_[np.zeros(4), np.full(4, 1.0)]
    for dt in (0.01, 0.05, 0.2):
        x_next = np.array(fns.process(x, u, np.zeros(2), dt, np.zeros(8), _FREE)[0]).ravel()
        np.testing.assert_allclose(x_next[em.IOMEGA], 1.0 - math.exp(-dt / c.wheel_tau_s),
                                   rtol=1e-12)


def test_the_lateral_walk_replaces_the_twist_walk_for_v_y_only():
    default = SlipEKF(ROVER, SOIL)
    lateral = SlipEKF(ROVER, SOIL, EkfConfig(twist_walk_mps_per_sqrt_s=0.004,
                                             lateral_walk_mps_per_sqrt_s=0.002))
    assert default._q[em.IVY] == default._q[em.IVX] == pytest.approx(0.004 ** 2)
    assert lateral._q[em.IVX] == pytest.approx(0.004 ** 2)
    assert lateral._q[em.IVY] == pytest.approx(0.002 ** 2)
    # At rest the held-slip map sets the twist from the standing wheels, so after a prediction
    # the variance of v_y is the walk's alone (v_x also carries the wheel rates' uncertainty).
    lateral.reset(VehicleState(0.0, 0.0, 0.0))
    lateral._predict(0.01)
    assert lateral.kf.P[em.IVY, em.IVY] == pytest.approx(0.002 ** 2 * 0.01, rel=1e-6)
    with pytest.raises(ConfigError, match="lateral_walk_mps_per_sqrt_s"):
        EkfConfig(lateral_walk_mps_per_sqrt_s=-0.001)


def _imu_only(ekf, seconds, rng):
    """IMU samples alone at 100 Hz, at rest on level ground."""
    t = ekf.t_s
    for _ in range(round(seconds / 0.1)):
        msgs = []
        for j in range(10):
            tj = round(t + (j + 1) * 0.01, 10)
            msgs += [Measurement(GYRO, tj, rng.normal(0, GYRO_STD, 3), GYRO_STD),
                     Measurement(ACCEL, tj, [0.0, 0.0, G] + rng.normal(0, ACCEL_STD, 3),
                                 ACCEL_STD)]
        t = round(t + 0.1, 10)
        ekf.step(msgs, WheelCommand.stop(), t)


@pytest.mark.parametrize("n", [10, 20])
def test_long_stacks_of_imu_samples_are_one_update(n):
    # At rest each IMU sample is 4 rows and the zero twist 3: ten samples and more stack to
    # more than 64 rows. Stacked or not, the samples carry the same information about the
    # gyro's bias.
    sd = {}
    for k in (2, n):
        ekf = SlipEKF(ROVER, SOIL, EkfConfig(imu_samples_per_update=k))
        ekf.reset(VehicleState(0.0, 0.0, 0.0))
        _imu_only(ekf, 2.0, np.random.default_rng(0))
        assert ekf.restores == {} and ekf.healthy
        sd[k] = math.sqrt(ekf.kf.P[em.IBG, em.IBG])
    assert sd[n] < 0.2 * EkfConfig().gyro_bias_std_radps
    assert sd[n] == pytest.approx(sd[2], rel=0.01)


def test_a_stack_is_gated_at_its_own_dimension():
    # 20 rows, each on a state of its own: the NIS is Σ z_k² for residuals of z_k standard
    # deviations, and the gate is χ²(20) at 99 %, not the quantile of a smaller dimension.
    from scipy.stats import chi2

    rows = np.arange(20)
    gate = chi2.ppf(EkfConfig().gate_probability, rows.size)
    for nis, taken in ((0.5 * (chi2.ppf(0.99, 16) + gate), True), (1.05 * gate, False)):
        ekf = SlipEKF(ROVER, SOIL)
        ekf.reset(VehicleState(0.0, 0.0, 0.0))
        p = np.diag(ekf.kf.P)[rows]
        z = np.full(rows.size, math.sqrt(nis / rows.size))
        blocks, ys = [], []
        for part in np.split(rows, 5):  # five blocks of four rows, stacked
            h = np.zeros((part.size, em.N_STATE))
            h[np.arange(part.size), part] = 1.0
            blocks.append((POSE_FIX, None, None, h, p[part], ()))
            ys.append(z[part] * np.sqrt(2.0 * p[part]))  # S = H P Hᵀ + R = 2 P
        assert ekf._apply(blocks, ys) is taken
        assert float(np.concatenate(ys) @ ekf.kf.SI @ np.concatenate(ys)) == pytest.approx(nis)


def test_an_ill_conditioned_update_writes_nothing():
    # Two position rows that are the same to 1e-15 with noise of 1e-15 m: S is singular to
    # working precision, and scipy's inverse inside filterpy warns. The filter decides by its
    # gate and checks; it does not write to stderr from the loop.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    h = np.zeros((2, em.N_STATE))
    h[0, em.IX], h[1, em.IX] = 1.0, 1.0 + 1e-15
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ekf._apply([(POSE_FIX, None, None, h, np.array([1e-30, 1e-30]), ())],
                   [np.array([1e-3, 1e-3])])
    assert not caught, [str(w.message) for w in caught]
    assert np.all(np.isfinite(ekf.kf.x)) and np.all(np.isfinite(ekf.kf.P))


def test_a_wheel_at_rest_with_a_locked_wheels_start_slip_keeps_the_twist_finite():
    # A wheel commanded to stop while the others push the rover takes the force balance's slip
    # of a locked wheel, s = −1, as its start slip. The held-slip map gives it the velocity
    # r_s ω / (1 + s) [D eq 7], unbounded at s = −1: with the wheel still turning at 0.013 rad/s
    # (a rim speed under the 1 mm/s at which slip is defined) the prediction used to put the
    # body at metres per second within one IMU period. Clipped at SKID_SLIP_MIN, the wheel moves
    # at most ten times its rim speed.
    fns = functions()
    x = np.zeros(em.N_STATE)
    x[em.IVX], x[em.IVY] = 0.005, 0.003
    x[em.IOMEGA] = [0.18, 0.013, 0.68, 0.33]
    u = np.r_[np.zeros(4), 0.18, 0.0, 0.68, 0.33]
    start = np.r_[0.67, -1.0, 0.8, 0.6, 0.06, -0.74, -0.6, -0.17]
    xn, *_ = numeric(fns.process, x, u, np.zeros(2), 0.01, start, _FREE)
    xn = xn.ravel()
    assert np.all(np.isfinite(xn))
    rim = R_S * 0.013
    assert math.hypot(xn[em.IVX], xn[em.IVY]) < 0.02
    assert abs(xn[em.IW]) < 0.2
    # The clip is exactly the bound: the wheel's own velocity is r_s ω / (1 + SKID_SLIP_MIN).
    x1 = x.copy()
    x1[em.IOMEGA] = 0.013
    xs, *_ = numeric(fns.process, x1, np.r_[np.zeros(4), np.full(4, 0.013)], np.zeros(2), 0.01,
                     np.r_[np.full(4, -1.0), np.zeros(4)], _FREE)
    omega_new = 0.013  # commanded = current: the motor model leaves it
    assert xs.ravel()[em.IVX] == pytest.approx(R_S * omega_new / (1.0 + em.SKID_SLIP_MIN), rel=1e-9)
    assert rim < 1e-3  # the wheel is "at rest" for the filter: its start slip is used


_F4 = st.lists(st.floats(-1.5, 1.5), min_size=4, max_size=4)
_RATES = st.lists(st.floats(0.0, 3.0), min_size=4, max_size=4)


@settings(max_examples=max(200, 20 * settings.default.max_examples), deadline=None)
@given(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-1.0, 1.0), _F4, _RATES, _F4,
       _RATES, st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
       st.lists(st.floats(-1.2, 1.2), min_size=4, max_size=4), st.floats(-0.5, 0.5),
       st.floats(-0.5, 0.5), st.booleans())
# A body sliding straight sideways over a turning wheel (s = 1, β = 90°) with a slip drift that
# carried s past 1: v_long tan β at v_long ≈ 0 gave 1e12 m/s.
@example(0.0, 0.125, 0.0, [0.0] * 4, [0.0, 0.0, 0.0, 1.0], [0.0] * 4, [0.0] * 4, [0.0] * 4,
         [0.0] * 4, 0.5, 0.0, False)
# A body sliding sideways at 0.28 m/s over a wheel that barely turns (β held near 89°, s at
# the skid limit) and spins up toward 3 rad/s: v_long tan β took it to 1.1 m/s in 10 ms.
@example(0.0, 0.28125, 0.0, [0.0, 0.0, 0.0, 0.03125], [0.0, 0.0, 0.0, 0.0234375], [0.0] * 4,
         [0.0, 0.0, 0.0, 3.0], [0.0] * 4, [0.0] * 4, 0.0, 0.5, False)
# A wheel at rest whose start slip is a locked wheel's, s = −1.
@example(0.005, 0.003, 0.0, [0.0] * 4, [0.18, 0.013, 0.68, 0.33], [0.0] * 4,
         [0.18, 0.0, 0.68, 0.33], [0.67, -1.0, 0.8, 0.6], [0.06, -0.74, -0.6, -0.17], 0.0, 0.0,
         False)
# A body exactly at rest over turning wheels (a stalled start, the wheels spinning at s = 1):
# the slip angles' derivatives were 0/0.
@example(0.0, 0.0, 0.0, [0.0] * 4, [0.5] * 4, [0.0] * 4, [0.5] * 4, [0.0] * 4, [0.0] * 4, 0.0,
         0.0, False)
def test_one_imu_period_of_prediction_keeps_a_slow_body_slow(vx, vy, w, steer, omega, cmd_steer,
                                                              cmd_omega, start_s, start_b, sdot,
                                                              bdot, held):
    # Whatever the wheels, commands, start slips and slip drifts: a body at ≤ 0.42 m/s and
    # 1 rad/s stays below 1 m/s and 10 rad/s over 10 ms, and the prediction's Jacobians are
    # finite. The held-slip map is singular at s = −1 (r_s ω / (1 + s)) and β = ±90°
    # (v_long tan β); it is kept off both. A slip angle's derivative is 0/0 at rest. With
    # ``held`` the wheels at rest are held as the filter holds them when another wheel turns
    # (dragged), else they take the start slips.
    fns = functions()
    x = np.zeros(em.N_STATE)
    x[em.IVX], x[em.IVY], x[em.IW] = vx, vy, w
    x[em.ISTEER], x[em.IOMEGA] = steer, omega
    x[em.ISDOT], x[em.IBDOT] = sdot, bdot
    rest = np.abs(np.asarray(omega)) * R_S <= EkfConfig().min_wheel_speed_mps
    hold = (rest & (~rest).any() & held).astype(float)
    xn, *jacobians = numeric(fns.process, x, np.r_[cmd_steer, cmd_omega], np.zeros(2), 0.01,
                             np.r_[start_s, start_b], hold)
    xn = xn.ravel()
    assert np.all(np.isfinite(xn))
    assert all(np.all(np.isfinite(j)) for j in jacobians)
    assert np.all(np.isfinite(numeric(fns.slips, x)[1]))
    assert math.hypot(xn[em.IVX], xn[em.IVY]) < 1.0
    assert abs(xn[em.IW]) < 10.0


def test_a_body_at_rest_over_spinning_wheels_has_finite_jacobians_and_is_predicted_on():
    # The twist exactly zero while the wheels turn: every wheel slips at s = 1 and its slip
    # angle is that of a zero velocity. Its derivative was 0/0, so the prediction's Jacobian
    # was NaN, the filter was restored to this same state at every IMU period and predicted
    # nothing more (on a 20° slope: hundreds of restores a run, the position frozen).
    fns = functions()
    x = np.zeros(em.N_STATE)
    x[em.IOMEGA] = 0.5
    u = np.r_[np.zeros(4), np.full(4, 0.5)]
    _, f, g, g_act = numeric(fns.process, x, u, np.zeros(2), 0.01, np.zeros(8), _FREE)
    sl, jac = numeric(fns.slips, x)
    for a in (f, g, g_act, jac):
        assert np.all(np.isfinite(a))
    np.testing.assert_allclose(sl.ravel()[:4], 1.0)  # s = 1 [I eq 15]
    np.testing.assert_array_equal(sl.ravel()[4:], 0.0)  # the angle of a zero velocity: 0
    # Off rest the slips are the shared definition's [I eqs 1, 4, 15], and so are their
    # derivatives.
    x[em.IVX], x[em.IVY] = 0.01, -0.004
    def slips(xx):
        return numeric(fns.slips, xx)[0].ravel()
    s_ref, b_ref, b0_ref = wheel_slips(0.01, -0.004, 0.0, np.zeros(4), np.full(4, 0.5),
                                       rover_wheel_offsets(ROVER), R_S)
    np.testing.assert_allclose(slips(x), np.r_[s_ref, b_ref, b0_ref], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(numeric(fns.slips, x)[1], fd_jacobian(slips, x), rtol=1e-5,
                               atol=1e-8)
    # The filter itself: wheels that start turning under a body that does not move.
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    ekf.kf.x[em.IOMEGA] = 0.5
    ekf._last_good = (ekf.kf.x.copy(), ekf.kf.P.copy())
    t0 = ekf.t_s
    state, slip = ekf.step([], WheelCommand(np.zeros(4), np.full(4, 0.5)), t0 + 0.1)
    assert ekf.restores == {}
    assert slip.valid and ekf.t_s == pytest.approx(t0 + 0.1)
    assert np.all(np.isfinite(ekf.kf.P))


def test_a_diverged_prediction_is_dropped_and_the_filter_restored():
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.02, 0.0, 0.0))
    drive = WheelCommand(np.zeros(4), np.full(4, 0.5))
    run(ekf, 0.5, drive, omega=0.5)
    good_x = ekf.kf.x.copy()
    ekf._last_good = (good_x.copy(), ekf.kf.P.copy())
    ekf.kf.x = good_x.copy()
    # Finite, but no rover: wheels at 1000 rad/s and the body at 50 m/s, which the held-slip
    # map carries on.
    ekf.kf.x[em.IVX], ekf.kf.x[em.IOMEGA] = 50.0, 1000.0
    state, slip = ekf.step([], drive, ekf.t_s + 0.01)
    assert not slip.valid and "implausible prediction" in slip.reason
    assert ekf.restores == {"implausible prediction": 1}
    assert abs(state.vx_mps) < 1.0
    assert np.all(np.isfinite(ekf.kf.P))


def test_every_restore_is_counted_by_its_reason():
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    for k in (1, 2, 3):
        state, slip = ekf.step([object()], WheelCommand.stop(), 0.1 * k)
        assert ekf.restores == {"internal error": k}
        assert not slip.valid and "filter restored (internal error)" in slip.reason


def _driven(config=None):
    ekf = SlipEKF(ROVER, SOIL, config)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.03, 0.0, 0.0))
    drive = WheelCommand(np.zeros(4), np.full(4, 0.9))
    return ekf, run(ekf, 1.0, drive, omega=0.9, vo=lambda t: (0.03, 0.0))


def test_a_wheels_slip_is_valid_while_its_standard_deviations_stay_below_the_thresholds():
    # Driving with visual odometry, the slip stds are ≈ 0.02 and ≈ 1.7°. The same run with the
    # thresholds above both, below the slip std only, or below the angle std only.
    _, (_, slip) = _driven()
    sd = np.sqrt(np.diag(slip.cov))
    s_sd, b_sd = sd[:4], sd[4:8]
    assert slip.valid and slip.wheel_valid.all()
    for valid_slip, valid_angle, expected in (
            (1.2 * s_sd.max(), 1.2 * b_sd.max(), True),
            (0.8 * s_sd.min(), 1.2 * b_sd.max(), False),
            (1.2 * s_sd.max(), 0.8 * b_sd.min(), False)):
        cfg = EkfConfig(valid_slip_std=float(valid_slip), valid_angle_std_rad=float(valid_angle))
        _, (_, out) = _driven(cfg)
        np.testing.assert_array_equal(out.slip_ratio, slip.slip_ratio)
        assert out.wheel_valid.tolist() == [expected] * 4 and out.valid is expected
        assert ("wheel slip unknown: 1, 2, 3, 4" in out.reason) is not expected


def test_a_wheel_slower_than_the_minimum_circumferential_speed_has_no_valid_slip():
    # Wheel 4's rate set to half of min_wheel_speed_mps / r_s (but well above 1e-3 rad/s): its
    # slip is reported invalid, however small its variance; the others stay valid.
    ekf, _ = _driven()
    omega = 0.5 * ekf.config.min_wheel_speed_mps / R_S
    assert omega > 2e-3
    ekf.kf.x[em.IOMEGA.start + 3] = omega
    _, slip = ekf._output()
    assert slip.cov[3, 3] < ekf.config.valid_slip_std ** 2
    assert slip.wheel_valid.tolist() == [True, True, True, False]
    assert not slip.valid and "wheel slip unknown: 4" in slip.reason


def test_a_restored_filter_reports_the_state_it_was_restored_to():
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    ekf._last_good = (ekf.kf.x.copy(), ekf.kf.P.copy())
    bad_p = ekf.kf.P.copy()
    bad_p[0, 0] = -1.0
    ekf.kf.x = ekf.kf.x.copy()
    ekf.kf.x[em.IX] = 1e6
    ekf.kf.P = bad_p
    state, slip = ekf._output()
    assert "covariance not positive definite" in slip.reason
    assert state.x_m == 0.0 and ekf.kf.x[em.IX] == 0.0
    assert np.all(np.linalg.eigvalsh(state.cov) > 0.0)


class _Failing:
    """An image estimator that fails (raises) on every image: the filter's catch-all restores."""

    def __init__(self, wheel, camera):
        pass

    def estimate(self, image):
        raise RuntimeError("no estimate")


def _driving_filter():
    ekf = SlipEKF(ROVER, SOIL, imprint_estimator=_Failing)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.03, 0.0, 0.0))
    ekf.kf.x[em.IOMEGA] = 0.9
    ekf._last_good = (ekf.kf.x.copy(), ekf.kf.P.copy())
    return ekf


def _imu_tick(t):
    """Ten IMU samples (at rest in yaw, level) of the tick that ends at ``t``."""
    return [m for j in range(10) for tj in [round(t - 0.1 + (j + 1) * 0.01, 10)]
            for m in (Measurement(GYRO, tj, [0.0, 0.0, 0.0], GYRO_STD),
                      Measurement(ACCEL, tj, [0.0, 0.0, G], ACCEL_STD))]


def test_a_restore_predicts_the_last_good_state_to_the_filters_time():
    # Three filters on the same IMU samples, driving at 3 cm/s: one is restored at 1.0 s (an
    # image estimator that raises, after the tick's samples), one gets no samples in that
    # tick at all. A restore goes back to the state of 0.9 s and predicts it to 1.0 s with the
    # process model alone: it ends where the filter without the tick's measurements is, the
    # pose moved on with the twist and the covariance grown by the interval's process noise.
    # (Restored without its clock, the filter lagged by v · 0.1 s for the rest of the run.)
    cmd = WheelCommand(np.zeros(4), np.full(4, 0.9))
    a, b, blind = _driving_filter(), _driving_filter(), _driving_filter()
    for k in range(1, 21):
        t = round(0.1 * k, 10)
        msgs = _imu_tick(t)
        a.step(msgs, cmd, t)
        frame = [ImageFrame(t, 1, np.zeros((16, 16), np.uint8), _CAM)] if k == 10 else []
        if k == 10:
            good_x, good_p, good_t = *b._last_good, b._last_good_t_s
        sb, slip = b.step(msgs + frame, cmd, t)
        blind.step([] if k == 10 else msgs, cmd, t)
        if k == 10:
            assert b.restores == {"internal error": 1} and good_t == pytest.approx(0.9)
            assert "filter restored (internal error)" in slip.reason
            np.testing.assert_allclose(b.kf.x, blind.kf.x, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(b.kf.P, blind.kf.P, rtol=1e-12, atol=1e-18)
            assert sb.x_m - good_x[em.IX] == pytest.approx(0.1 * good_x[em.IVX], rel=1e-3)
            grown = b.kf.P - good_p
            assert np.linalg.eigvalsh(0.5 * (grown + grown.T)).max() > 0.0
            assert np.all(np.diag(b.kf.P)[:6] > np.diag(good_p)[:6])
    # No lasting lag: the restored filter is where the others are, within a small part of
    # its own position σ (what the tick's samples would have told it).
    sd = math.sqrt(b.kf.P[em.IX, em.IX])
    assert abs(b.kf.x[em.IX] - a.kf.x[em.IX]) < 0.1 * sd
    assert abs(b.kf.x[em.IX] - a.kf.x[em.IX]) < 0.01 * 0.1 * a.kf.x[em.IVX]


def test_a_dropped_prediction_restores_to_the_last_good_state_predicted_on():
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0, 0.02, 0.0, 0.0))
    drive = WheelCommand(np.zeros(4), np.full(4, 0.5))
    run(ekf, 0.5, drive, omega=0.5)
    good_x, t0 = ekf.kf.x.copy(), ekf.t_s
    assert ekf._last_good_t_s == t0
    ekf.kf.x = good_x.copy()
    ekf.kf.x[em.IVX], ekf.kf.x[em.IOMEGA] = 50.0, 1000.0  # no rover
    state, slip = ekf.step([], drive, t0 + 0.1)
    assert ekf.restores == {"implausible prediction": 1} and ekf.t_s == pytest.approx(t0 + 0.1)
    # The restored state was predicted over the whole interval, not held at its old time.
    assert state.x_m - good_x[em.IX] == pytest.approx(0.1 * good_x[em.IVX], rel=0.05)


def test_a_restore_whose_prediction_makes_no_usable_state_keeps_the_last_good_one():
    # Predicting the last good state on gives a covariance that is not finite (a process
    # model that breaks after its first step): the restore keeps the last good state as it
    # was, not what the prediction made of it.
    ekf = _driving_filter()
    good_x, good_p = (a.copy() for a in ekf._last_good)
    predict = ekf._predict
    calls = []

    def breaks_after_one_step(dt):
        calls.append(dt)
        why = predict(dt)
        if len(calls) > 1:
            ekf.kf.P[0, 0] = math.nan
        return why

    ekf._predict = breaks_after_one_step
    ekf._restore("test", t_s=ekf._last_good_t_s + 0.05)
    assert len(calls) == 3 and ekf.restores == {"test": 1} and not ekf.healthy
    np.testing.assert_array_equal(ekf.kf.x, good_x)
    np.testing.assert_array_equal(ekf.kf.P, good_p)


def test_a_non_finite_covariance_does_not_disable_the_gyro_bias_watch():
    ekf = SlipEKF(ROVER, SOIL)
    ekf.reset(VehicleState(0.0, 0.0, 0.0))
    h = np.zeros(em.N_STATE)
    h[em.IW] = h[em.IBG] = 1.0
    p = ekf.kf.P.copy()
    ekf.kf.P = np.full_like(p, np.inf)
    ekf._watch_gyro(0.01, h, 1e-6)
    ekf.kf.P = p
    assert math.isfinite(ekf._gyro_mean)
    ekf._watch_gyro(0.01, h, 1e-6)  # and it still reacts to the next residual
    assert ekf._gyro_mean != 0.0
