"""A slip-state EKF on :class:`filterpy.kalman.ExtendedKalmanFilter` (docs/design.md §9.4).

The filter carries pose, body twist, gyro bias, attitude, the steering angles and wheel rates,
the common drift rates of the slips, the errors of the terramechanics inversion — one shared
by all wheels, one per wheel for the soil under it — and the steering zero errors (the 28
states of :mod:`estimation.ekf_model`). Slips are not states: s_i, β_i and β0 are functions of the twist,
the steering and the wheel rates [I eqs 1, 4, 15], reported with their covariance by Jacobian
propagation.

**Process** (predicted at every IMU sample, and at least every ``max_predict_dt_s``): the
servos move toward the commanded angles (plus each wheel's zero error) at the steering rate
limit, the wheel motors follow
their command with a short lag, and the wheels keep their slip ratio and slip angle while they
do — the twist follows the actuators through the shared kinematics ("held slip": a
quasi-static rover's slip is set by slope and soil, not by the steering). Pose and attitude
integrate the twist and the gyro's x/y rates with the slope kinematics of
:mod:`slipctl.attitude`. Random walks on every state cover what the model leaves out.

**Updates**, with whatever arrived, grouped by time stamp into one stacked update:

- gyro: ω_z + b_g; accelerometer: ω × v − g(φ, θ) (attitude, hence the wheel loads);
- wheel and steering encoders: the wheel-rate and steering states;
- terramechanics inversion [D eqs 23–24]: every 1/``inversion_rate_hz`` the averaged motor
  torques and the static loads of the estimated attitude (:mod:`slipctl.loads`) are inverted by
  :func:`estimation.terramechanics.invert_load_torque` with the estimator's own soil; its slip
  s_i + b_s + e_i is an update with the inversion's covariance plus a small model-error term:
  b_s takes up the soil-model error common to all wheels, e_i the soil under wheel i (patchy
  ground: a Gauss–Markov error over the wheel's travel, so that an inverted slip that stays off
  on one wheel is read as that wheel's soil, not as a lateral velocity of the body);
- trace imprint [T]: the (s, β) of the imaged wheel when the image estimator says ok. The image
  shows the track laid down when the wheel was ``camera.track_offset_m`` back along its track;
  the filter dates it by the distance the wheel travelled (its own estimate) and compares it
  with the current slip less the drift since, Δ (ṡ, β̇) — the common drift rates are states, so
  successive images reveal a trend (slip rising through a turn up the slope) and the delay
  does not hide it;
- pose fix (x, y, ψ), when a sensor sends one;
- visual odometry (v_x, v_y), the body's velocity over the ground, when a sensor sends it;
- standing still (all wheels commanded and estimated at rest): zero twist, which calibrates
  the gyro bias before a traverse.

Every block is gated by its NIS against the χ² quantile at ``gate_probability`` (99 %);
rejections are counted per sensor and reason in :attr:`SlipEKF.rejections`. Updates use
filterpy's Joseph form; P is symmetrised after every step and an update that leaves it
non-finite or not positive definite is undone and counted. A message with NaN/inf, the wrong
size, an unknown sensor or a time before the filter's, or an image frame without a camera model
or an integer wheel index, is rejected and counted, never used.
Nothing raises inside :meth:`SlipEKF.step`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.linalg
from filterpy.kalman import ExtendedKalmanFilter
from scipy.linalg import LinAlgWarning
from scipy.stats import chi2

from estimation import ekf_model as em
from estimation.ekf_config import EkfConfig, ModelPerturbation
from estimation.terramechanics import Inversion, invert_load_torque
from slipctl.attitude import gravity_in_body
from slipctl.force_balance import BalanceProblem, ExactForces, ForceBalanceSolver, forces_per_soil
from slipctl.imprint_camera import ImprintCamera
from slipctl.kinematics import rover_wheel_offsets, wheel_velocities
from slipctl.loads import static_wheel_loads
from slipctl.messages import (
    ACCEL,
    GYRO,
    IMPRINT,
    MOTOR_TORQUE,
    POSE_FIX,
    SENSOR_DIMS,
    STEERING_ENCODERS,
    VISUAL_ODOMETRY,
    WHEEL_ENCODERS,
    ImageFrame,
    Measurement,
    Message,
)
from slipctl.motors import drive_torque_limit, rate_on_torque_line
from slipctl.params import RoverParams, SoilParams
from slipctl.terramechanics import SLIP_ANGLE_MAX_RAD, ContactModel
from slipctl.types import SlipState, VehicleState, WheelCommand

N = em.N_STATE
INVERSION = "inversion"
#: A motor torque older than this no longer says whether a wheel is on its torque line [s]
#: (ten samples of the 50 Hz torque sensor).
MAX_TORQUE_AGE_S = 0.2
#: A predicted body speed [m/s] or yaw rate [rad/s] beyond these is a diverged filter, not a
#: rover (ten times anything the test bed can do, sliding included): the prediction is dropped
#: and the filter restored to its last good state, as for a non-finite one.
MAX_PLAUSIBLE_SPEED_MPS = 10.0
MAX_PLAUSIBLE_YAW_RATE_RADPS = 20.0
#: The zero-velocity pseudo-measurement while the rover stands still.
STANDSTILL = "standstill"
#: Sensors the filter counts rejections for.
SENSORS = (GYRO, ACCEL, WHEEL_ENCODERS, STEERING_ENCODERS, MOTOR_TORQUE, POSE_FIX,
           VISUAL_ODOMETRY, IMPRINT, INVERSION, STANDSTILL)
#: Reasons a measurement is not used.
REJECT_REASONS = ("invalid", "late", "gate", "no_estimate", "transient", "numerical")

_T_EPS_S = 1e-9
#: Sensors of the twist whose readings, gated out during a start from rest or after a lockout,
#: re-open these states by their residual and are taken (docs/design.md §9.4, §9.6).
_TWIST_REOPENS = {VISUAL_ODOMETRY: np.arange(em.IVX, em.IVY + 1), GYRO: np.array([em.IW])}
#: Driving, the gyro-bias watch acts only if no other sensor of the twist failed its gate
#: within this time [s] (a bias shows in the gyro alone).
_BIAS_WATCH_ALONE_S = 0.5


# --- filterpy ------------------------------------------------------------------------------


class _Filter(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear state prediction computed outside (with F), and
    *consider* states: their uncertainty enters every update, but no update moves them or
    shrinks their variance (a Schmidt–Kalman update: their rows of the gain are zero).

    A consider state is a parameter the measurements see only through channels that carry
    errors of their own; estimated, it would take up those errors (docs/design.md §9.6).
    """

    P: np.ndarray

    def __init__(self, consider: Sequence[int] = ()) -> None:
        super().__init__(dim_x=N, dim_z=1)
        self.x = np.zeros(N)
        self.x_next = np.zeros(N)
        self.consider = np.asarray(consider, dtype=int)

    def predict_x(self, u: Any = 0) -> None:
        self.x = self.x_next.copy()

    def update(self, z: Any, HJacobian: Any, Hx: Any, R: Any = None, args: Any = (),
               hx_args: Any = (), residual: Any = np.subtract) -> None:
        """The extended Kalman update with the consider states' gain rows zero.

        Gain K = P Hᵀ S⁻¹ with S = H P Hᵀ + R, then x ← x + K y and the Joseph form
        P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ, which holds for any gain, this one too. The
        arithmetic is filterpy's, in its order, so that without consider states the result is
        filterpy's to the last bit (a test checks it); so are the attributes it leaves (S, SI,
        K, y, z and the posterior copies).
        """
        jac = HJacobian(self.x, *args)
        p_jt = np.dot(self.P, jac.T)
        self.S = np.dot(jac, p_jt) + R
        self.SI = scipy.linalg.inv(self.S)
        gain = p_jt.dot(self.SI)
        gain[self.consider] = 0.0
        self.K = gain
        self.y = residual(z, Hx(self.x, *hx_args))
        self.x = self.x + np.dot(gain, self.y)
        keep = self._I - np.dot(gain, jac)
        self.P = np.dot(keep, self.P).dot(keep.T) + np.dot(gain, R).dot(gain.T)
        self._log_likelihood = self._likelihood = self._mahalanobis = None
        self.z = np.array(z, copy=True)
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()


class _Fast:
    """A CasADi function of dense outputs evaluated through its buffer interface.

    The buffer points CasADi at NumPy arrays, so a call costs no DM conversions; the outputs
    are returned as fresh arrays (vectors flat, matrices (rows, cols)).
    """

    def __init__(self, fn: Any, in_sizes: Sequence[int]) -> None:
        self.args = [np.zeros(n) for n in in_sizes]
        self._buf, self._eval = fn.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[arg-type]
        self._outs = []
        for j in range(fn.n_out()):
            sp = fn.sparsity_out(j)
            if sp.nnz() != sp.numel():
                raise ValueError(f"{fn.name()}: output {j} must be dense")
            vals = np.zeros(sp.numel())
            self._buf.set_res(j, memoryview(vals))  # type: ignore[arg-type]
            self._outs.append((vals, (sp.size2(), sp.size1()) if sp.size2() > 1 else None))

    def __call__(self, *args: Any) -> list[np.ndarray]:
        for a, v in zip(self.args, args, strict=True):
            a[:] = v
        self._eval()
        # CasADi stores column-major: a (rows, cols) matrix is the transpose of (cols, rows).
        return [vals.copy() if shape is None else vals.reshape(shape).T.copy()
                for vals, shape in self._outs]


def _chi2_gates(p: float, n: int = 16) -> dict[int, float]:
    """χ² quantiles at ``p`` for 1 … n degrees of freedom (more are added when first needed)."""
    return {k: float(chi2.ppf(p, k)) for k in range(1, n + 1)}


def _finite_message(m: Message) -> bool:
    if isinstance(m, ImageFrame):
        # An image frame is not checked when it is built: its time, wheel and camera are
        # checked here, so that a malformed one is rejected and the rest of the tick used.
        img, j, t = m.image, m.wheel_index, m.t_s
        return (isinstance(t, (int, float, np.integer, np.floating)) and not isinstance(t, bool)
                and math.isfinite(t)
                and isinstance(j, (int, np.integer)) and not isinstance(j, bool) and 0 <= j < 4
                and isinstance(m.camera, ImprintCamera)
                and isinstance(img, np.ndarray) and img.ndim == 2 and img.dtype == np.uint8)
    n = SENSOR_DIMS.get(m.sensor)
    if n is None or not isinstance(m, Measurement) or m.value.shape != (n,) \
            or m.std.shape != (n,) or not math.isfinite(m.t_s):
        return False
    # One sum for all: a NaN or inf anywhere makes it non-finite, and so do values whose sum
    # overflows (rejected with them). Summed as Python floats, which overflow without the
    # RuntimeWarning NumPy's sum wrote from the loop; std ≥ 0.
    total = sum(m.value.tolist()) + sum(m.std.tolist())
    return math.isfinite(total) and float(m.std.min()) >= 0.0


class SlipEKF:
    """The slip-state EKF (module docstring). An :class:`estimation.base.Estimator`.

    Parameters
    ----------
    rover, soil
        The estimator's own rover (geometry, mass, CG height, wheel) and soil model — in
        experiments a perturbed copy of the simulator's (:class:`ModelPerturbation`).
    config
        Noise models and switches.
    imprint_estimator
        ``factory(wheel, camera) -> object with estimate(image)`` for imprint images; default
        :class:`estimation.trace_imprint.ImprintEstimator`.

    Attributes
    ----------
    rejections
        ``rejections[sensor][reason]``: messages (or inversion wheels) not used, by
        :data:`REJECT_REASONS`.
    imprint_log
        ``(t_s, wheel_index, estimate)`` of every image processed (the image estimator's result).
    """

    def __init__(self, rover: RoverParams, soil: SoilParams, config: EkfConfig | None = None,
                 imprint_estimator: Any = None) -> None:
        self.rover, self.soil = rover, soil
        self.config = c = config or EkfConfig()
        self._offsets = rover_wheel_offsets(rover)
        self._r_s = rover.wheel.shearing_radius_m
        fns = em.model_functions(tuple(self._offsets.ravel().tolist()), self._r_s,
                                 rover.steer_rate_limit_radps, c.wheel_tau_s,
                                 c.min_wheel_speed_mps, rover.gravity_mps2, c.slip_rate_tau_s,
                                 c.soil_patch_length_m, c.steer_tau_s)
        self._process = _Fast(fns.process, [N, 8, 2, 1, 8, 4])
        self._forces = ExactForces(ContactModel(combined_slip=c.combined_slip,
                                                bulldozing=c.bulldozing))
        self._start_var = np.r_[np.full(4, c.start_slip_std ** 2),
                                np.full(4, c.start_angle_std_rad ** 2)]
        self._slips = _Fast(fns.slips, [N])
        self._imu = _Fast(fns.imu, [N])
        self._gates = _chi2_gates(c.gate_probability)
        self._make_imprint = imprint_estimator
        self._imprint_estimators: dict[Any, Any] = {}
        q = np.zeros(N)
        q[[em.IX, em.IY]] = c.pose_walk_m_per_sqrt_s ** 2
        q[em.IPSI] = c.heading_walk_rad_per_sqrt_s ** 2
        q[[em.IVX, em.IVY]] = c.twist_walk_mps_per_sqrt_s ** 2
        if c.lateral_walk_mps_per_sqrt_s is not None:
            q[em.IVY] = c.lateral_walk_mps_per_sqrt_s ** 2
        q[em.IW] = c.yaw_rate_walk_radps_per_sqrt_s ** 2
        q[em.IBG] = c.gyro_bias_walk_radps_per_sqrt_s ** 2
        q[[em.IROLL, em.IPITCH]] = c.attitude_walk_rad_per_sqrt_s ** 2
        q[em.IBS] = c.inversion_bias_walk_per_sqrt_s ** 2
        # The soil error e_i under each wheel: in slip, or in log shear strength.
        self._patch_std = (c.soil_patch_strength_std if c.soil_patch_in_strength
                           else c.soil_patch_slip_std)
        q[em.ISDOT] = c.slip_rate_walk_per_s_sqrt_s ** 2
        q[em.IBDOT] = c.slip_angle_rate_walk_radps_per_sqrt_s ** 2
        q[em.IOFF] = c.steer_zero_walk_rad_per_sqrt_s ** 2
        self._q = q
        # Actuator model error: enters the steering and wheel-rate states through the
        # held-slip map (process Jacobian with respect to it), not as independent walks.
        self._q_act = np.r_[np.full(4, c.steer_walk_rad_per_sqrt_s ** 2),
                            np.full(4, c.wheel_rate_walk_radps_per_sqrt_s ** 2)]
        self._qm = np.zeros((N, N))
        self._diag = np.diag_indices(N)
        self._h_enc = np.zeros((4, N))
        self._h_enc[:, em.IOMEGA] = np.eye(4)
        self._h_steer = np.zeros((4, N))
        self._h_steer[:, em.ISTEER] = np.eye(4)
        self._h_pose = np.zeros((3, N))
        self._h_pose[:, :3] = np.eye(3)
        self._h_twist = np.zeros((3, N))
        self._h_twist[:, em.IVX:em.IW + 1] = np.eye(3)
        self.reset()

    # --- protocol ----------------------------------------------------------------------------

    def reset(self, initial: VehicleState | None = None, t_s: float = 0.0) -> None:
        """Start at ``initial`` at time ``t_s`` [s].

        Parameters
        ----------
        initial
            Pose [m, rad], twist [m/s, rad/s], steering angles [rad], roll and pitch [rad] and
            the covariance of (x, y, yaw, v_x, v_y, yaw rate) to start from. Each field that is
            ``None`` or not finite is replaced by the prior, field by field: the origin with
            σ = 1 cm and 1°, at rest (σ = 0.1 mm/s and 0.1 mrad/s), level (σ
            ``attitude_std_rad``), steering straight (σ = 1°; 0.2° when the angles are given).
            ``cov`` is used when it is finite, symmetric and positive semi-definite (a zero
            variance is a state known exactly), with the rows of fields that fell back to the
            prior replaced by the prior's; otherwise the prior's variances are. ``None``: all
            of the prior.
        t_s
            Time of the initial state [s].
        """
        c = self.config
        kf = self.kf = _Filter(consider=(em.IVOS,))
        x = np.zeros(N)
        p = np.zeros(N)
        p[:6] = [0.01**2, 0.01**2, math.radians(1.0)**2, 1e-8, 1e-8, 1e-8]
        steer_std = math.radians(1.0)
        p6 = np.diag(p[:6])
        if initial is not None:
            # A non-finite field is as good as none: it falls back to the prior, and so does
            # its covariance (a NaN in the state would stay there, and so would every restore).
            v6 = np.array([initial.x_m, initial.y_m, initial.yaw_rad, initial.vx_mps,
                           initial.vy_mps, initial.yaw_rate_radps])
            given = np.isfinite(v6)
            x[:6] = np.where(given, v6, 0.0)
            if initial.steer_rad is not None and np.all(np.isfinite(initial.steer_rad)):
                x[em.ISTEER] = initial.steer_rad
                steer_std = math.radians(0.2)
            if initial.roll_rad is not None and math.isfinite(initial.roll_rad):
                x[em.IROLL] = initial.roll_rad
            if initial.pitch_rad is not None and math.isfinite(initial.pitch_rad):
                x[em.IPITCH] = initial.pitch_rad
            if initial.cov is not None and np.all(np.isfinite(initial.cov)):
                cov = 0.5 * (initial.cov + initial.cov.T)
                if np.allclose(cov, initial.cov, rtol=1e-9, atol=0.0) and _is_psd(cov):
                    drop = ~given
                    cov[drop, :] = 0.0
                    cov[:, drop] = 0.0
                    cov[drop, drop] = p[:6][drop]
                    p6 = cov
        kf.x = x
        kf.P = np.diag(p)
        kf.P[:6, :6] = p6
        d = np.zeros(N)
        d[em.IBG] = c.gyro_bias_std_radps ** 2
        d[[em.IROLL, em.IPITCH]] = c.attitude_std_rad ** 2
        d[em.IBS] = c.inversion_bias_std ** 2
        d[em.ISTEER] = steer_std ** 2
        d[em.IOMEGA] = c.wheel_rate_std_radps ** 2
        d[em.ISDOT] = c.slip_rate_std_per_s ** 2
        d[em.IBDOT] = c.slip_angle_rate_std_radps ** 2
        d[em.ISOIL] = self._patch_std ** 2
        d[em.IOFF] = c.steer_zero_std_rad ** 2
        d[em.IVOS] = c.visual_odometry_scale_std ** 2
        kf.P[np.arange(6, N), np.arange(6, N)] = d[6:]
        kf.P = 0.5 * (kf.P + kf.P.T) + np.diag(np.full(N, 1e-14))
        self.t_s = float(t_s)
        self._cmd = np.zeros(8)
        self._gyro_xy = np.zeros(2)
        self._torque_sum = np.zeros(4)
        self._torque_now: np.ndarray | None = None
        self._torque_now_t = -math.inf
        self._torque_var = np.zeros(4)
        self._torque_n = 0
        self._next_inversion_t = self.t_s + 1.0 / c.inversion_rate_hz
        self._last_inversion: Inversion | None = None
        self._start = np.r_[np.full(4, c.start_slip), np.zeros(4)]
        self._start_for: np.ndarray | None = None  # the command the start slips were solved for
        # Per wheel: commanded to turn at the last prediction; started from rest (and when,
        # by the distance it had travelled then); started and not turning yet.
        self._turn_cmd = np.zeros(4, dtype=bool)
        self._started = np.zeros(4, dtype=bool)
        self._spinning_up = np.zeros(4, dtype=bool)
        self._history: list[tuple[float, np.ndarray]] = []
        self._distance = np.zeros(4)
        self.rejections = {s: dict.fromkeys(REJECT_REASONS, 0) for s in SENSORS}
        self.reacquired: dict[str, int] = {}
        self.restores: dict[str, int] = {}
        self._gyro_mean = 0.0
        self._gyro_big_since: float | None = None  # start of a large gyro residual of one sign
        self._gyro_big_sign = 0.0
        self._gyro_big_w0 = 0.0  # the yaw rate when it began
        # The IMU rate is not known in advance: the watch assumes 100 Hz samples.
        self._watch_a = math.exp(-0.01 / c.bias_watch_tau_s)
        self._streak: dict[str, int] = {}
        self._disagreed: dict[str, float] = {}  # when each sensor last failed its gate
        self._start_distance = np.zeros(4)
        # Every start of each wheel, by the distance it had travelled then (the imprint's
        # start transients).
        self._start_distances: list[list[float]] = [[] for _ in range(4)]
        self.imprint_log: list[tuple[float, int, Any]] = []
        self.healthy = True
        self._stationary = False
        self._last_good = (kf.x.copy(), kf.P.copy())
        self._last_good_t_s = self.t_s  # the time of that state [s]

    def step(self, messages: Sequence[Message], command: WheelCommand,
             t_s: float) -> tuple[VehicleState, SlipState]:
        try:
            self._step(messages, command, t_s)
        except Exception:  # noqa: BLE001 - nothing raises inside the loop (docs/design.md §3.6)
            self._restore("internal error")
        return self._output()

    # --- internals -----------------------------------------------------------------------------

    def _count(self, sensor: str, reason: str) -> None:
        self.rejections.setdefault(sensor, dict.fromkeys(REJECT_REASONS, 0))[reason] += 1

    def _restore(self, why: str, t_s: float | None = None) -> None:
        """Go back to the last good state and predict it to the filter's time.

        Parameters
        ----------
        why
            The reason, counted in :attr:`restores` and reported in ``SlipState.reason``.
        t_s
            The time the filter had reached [s] (default: :attr:`t_s`). The last good state
            is predicted from its own time to this one with the process model alone (no
            measurements): the pose moves on with the held twist and the covariance grows by
            the interval's process noise, as if the interval's measurements had not come
            (docs/design.md §9.4). If the process model makes no usable state of it (not
            finite, or a covariance not positive definite), the last good state is kept as
            it was.
        """
        x, p = self._last_good
        self.kf.x, self.kf.P = x.copy(), p.copy()
        self.healthy = False
        self._why = why
        self.restores[why] = self.restores.get(why, 0) + 1
        t_to = self.t_s if t_s is None else t_s
        dt = t_to - self._last_good_t_s
        try:
            with np.errstate(all="ignore"):
                while dt > _T_EPS_S:
                    h = max(min(dt, self.config.max_predict_dt_s), _T_EPS_S)
                    if self._predict(h) is not None:
                        break  # the process model fails from here too: keep what it reached
                    dt -= h
            ok = bool(np.isfinite(self.kf.x).all()) and _is_spd(self.kf.P)
        except Exception:  # noqa: BLE001 - nothing raises inside the loop (docs/design.md §3.6)
            ok = False
        if not ok:  # what the process model made of it is no state: the last good one it is
            self.kf.x, self.kf.P = x.copy(), p.copy()

    def _step(self, messages: Sequence[Message], command: WheelCommand, t_s: float) -> None:
        cmd = np.concatenate([command.steer_rad, command.omega_radps])
        if np.all(np.isfinite(cmd)):
            self._cmd = cmd
        c = self.config
        self._stationary = bool(np.all(self._cmd[4:] == 0.0)) and bool(
            np.all(np.abs(self.kf.x[em.IOMEGA]) * self._r_s < c.min_wheel_speed_mps))
        good: list[Message] = []
        for m in messages:
            if not _finite_message(m):
                self._count(m.sensor if m.sensor in self.rejections else "unknown", "invalid")
            elif m.t_s < self.t_s - _T_EPS_S:
                self._count(m.sensor, "late")
            else:
                good.append(m)
        good.sort(key=lambda m: m.t_s)
        pending: list[tuple[Any, ...]] = []
        imu_groups = 0
        i = 0
        while i < len(good):
            t = good[i].t_s
            group = []
            while i < len(good) and good[i].t_s <= t + _T_EPS_S:
                group.append(good[i])
                i += 1
            self._predict_to(t)
            blocks, frames, imu_only = self._collect(group)
            pending += blocks
            imu_groups += imu_only
            inversion_due = c.use_inversion and t >= self._next_inversion_t - _T_EPS_S
            if pending and (frames or inversion_due or not imu_only
                            or imu_groups >= c.imu_samples_per_update):
                self._update(pending)
                pending, imu_groups = [], 0
            for f in frames:
                if c.use_imprint:
                    self._imprint_update(f)
            if inversion_due:
                self._inversion_update()
                self._next_inversion_t += 1.0 / c.inversion_rate_hz
                if self._next_inversion_t <= t:
                    self._next_inversion_t = t + 1.0 / c.inversion_rate_hz
        if pending:
            self._update(pending)
        if math.isfinite(t_s):
            self._predict_to(t_s)

    def _predict_to(self, t: float) -> None:
        dt = t - self.t_s
        while dt > _T_EPS_S:
            # Never a zero step: the loop must end whatever the configuration says.
            h = max(min(dt, self.config.max_predict_dt_s), _T_EPS_S)
            why = self._predict(h)
            dt -= h
            if why is not None:
                self._restore(why, t - dt)
        self.t_s = max(self.t_s, t)

    def _start_slips(self, wheels: np.ndarray | None = None) -> None:
        """Slips for wheels starting from rest: the estimator's own force balance, solved for
        the commanded steering and wheel rates on the estimated attitude (docs/design.md §9.4).

        Parameters
        ----------
        wheels
            Which wheels start (4 bools; default all): their start is dated by the distance
            each has travelled now [m]. The balance is of the whole rover and gives the start
            slips of every wheel at rest.
        """
        c = self.config
        x = self.kf.x
        steer, omega = self._cmd[:4] + x[em.IOFF], self._cmd[4:]
        w = np.ones(4, dtype=bool) if wheels is None else np.asarray(wheels, dtype=bool)
        self._start_for = self._cmd.copy()
        self._start_distance = np.where(w, self._distance, self._start_distance)
        for j in np.flatnonzero(w):
            self._start_distances[j].append(float(self._distance[j]))
        self._started |= w
        try:
            g = np.array(gravity_in_body(x[em.IROLL], x[em.IPITCH], self.rover.gravity_mps2))
            loads = static_wheel_loads(self.rover, g)
            sol = ForceBalanceSolver().solve(
                BalanceProblem(self.rover, steer.copy(), omega.copy(), loads, g),
                forces_per_soil(self._forces, self.rover.wheel, (self.soil,) * 4))
            ok = (not sol.traction_lost and np.isfinite(sol.slip_ratio).all()
                  and np.isfinite(sol.slip_angle_rad).all())
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            ok = False
        if ok:
            self._start = np.r_[sol.slip_ratio, sol.slip_angle_rad]
        else:
            self._start = np.r_[np.full(4, c.start_slip), np.zeros(4)]

    def _reachable_command(self) -> np.ndarray:
        """The command with each wheel's rate capped where its motor cannot reach it.

        A wheel whose latest measured motor torque T exceeds what its motor delivers at the
        commanded rate, T_stall (1 − |ω_cmd|/ω0), turns at the rate of the torque line at T,
        ω0 (1 − T/T_stall), not at its command (docs/design.md §9.4). A torque older than
        :data:`MAX_TORQUE_AGE_S` (a silent torque sensor) caps nothing."""
        c = self.config
        t_now = self._torque_now
        if (c.motor_stall_torque_Nm <= 0 or t_now is None
                or self.t_s - self._torque_now_t > MAX_TORQUE_AGE_S):
            return self._cmd
        u = self._cmd[4:]
        drive = np.sign(u) * t_now
        held = (np.abs(u) > 0) & (drive > drive_torque_limit(u, c.motor_stall_torque_Nm,
                                                             c.motor_no_load_radps))
        if not held.any():
            return self._cmd
        line = rate_on_torque_line(drive, c.motor_stall_torque_Nm, c.motor_no_load_radps)
        out = self._cmd.copy()
        out[4:] = np.where(held, np.sign(u) * np.minimum(np.abs(u), line), u)
        return out

    def _predict(self, dt: float) -> str | None:
        """Predict the state ``dt`` [s] on with the process model. Returns why the prediction
        was dropped (the state left as it was), or ``None``."""
        kf = self.kf
        x = kf.x
        starting = np.abs(x[em.IOMEGA]) * self._r_s <= self.config.min_wheel_speed_mps
        turn = np.abs(self._cmd[4:]) * self._r_s > self.config.min_wheel_speed_mps
        # A wheel starts from rest when its command goes from rest to turning while it is at
        # rest, and only then: a wheel held at rest (stuck, or commanded to stop) while the
        # others drive does not start again at every change of their commands
        # (docs/design.md §9.4).
        started = starting & turn & ~self._turn_cmd
        self._turn_cmd = turn
        if started.any():
            self._start_slips(started)
        # A wheel at rest takes its start slips while it spins up from a start; at rest while
        # another wheel turns, and not starting, it is held (dragged by the body).
        self._spinning_up = (self._spinning_up | started) & starting & turn
        hold = starting & ~self._spinning_up & (~starting).any()
        x_next, f, g, g_act = self._process(x, self._reachable_command(), self._gyro_xy, dt,
                                            self._start, hold)
        if not (np.isfinite(x_next).all() and np.isfinite(f).all()):
            return "non-finite prediction"
        if (math.hypot(x_next[em.IVX], x_next[em.IVY]) > MAX_PLAUSIBLE_SPEED_MPS
                or abs(x_next[em.IW]) > MAX_PLAUSIBLE_YAW_RATE_RADPS):
            return "implausible prediction"
        x_next[em.IPSI] = _wrap(x_next[em.IPSI])
        kf.x_next = x_next
        kf.F = f
        q = self._qm
        q[:] = 0.0
        q[self._diag] = self._q * dt
        # The soil error's Gauss–Markov noise keeps its stationary variance (what it forgets
        # over the travel is drawn anew).
        c = self.config
        q[_SOIL_DIAG] = self._patch_std ** 2 * -np.expm1(
            -2.0 * self._wheel_speeds() * dt / c.soil_patch_length_m)
        q += (g_act * (self._q_act * dt)) @ g_act.T
        if starting.any():
            q += (g * self._start_var) @ g.T
        kf.Q = q
        with np.errstate(all="ignore"):  # a non-finite P is caught before the output (_output)
            kf.predict()
        p = kf.P
        kf.P = 0.5 * (p + p.T)
        return None

    # -- measurement blocks: (sensor, z, h, H, R, angle indices within the block)

    def _collect(self, group: list[Message]) -> tuple[list[tuple[Any, ...]], list[ImageFrame],
                                                      bool]:
        """Measurement blocks of one time stamp (residuals against the current prediction),
        the images among them, and whether the group held IMU samples only."""
        blocks: list[tuple[Any, ...]] = []
        frames: list[ImageFrame] = []
        x = self.kf.x
        imu = None
        imu_only = True
        for m in group:
            if isinstance(m, ImageFrame):
                frames.append(m)
                imu_only = False
                continue
            v, std = m.value, m.std
            if m.sensor not in (GYRO, ACCEL):
                imu_only = False
            if m.sensor == GYRO:
                self._gyro_xy = v[:2].copy()
                if imu is None:
                    imu = self._imu(x)
                h_imu, j_imu = imu
                blocks.append((GYRO, v[2:3], h_imu[0:1], j_imu[0:1],
                               np.maximum(std[2:3], 1e-6) ** 2, ()))
            elif m.sensor == ACCEL:
                if imu is None:
                    imu = self._imu(x)
                h_imu, j_imu = imu
                blocks.append((ACCEL, v, h_imu[1:4], j_imu[1:4],
                               std ** 2 + self.config.accel_model_std_mps2 ** 2, ()))
            elif m.sensor == WHEEL_ENCODERS:
                blocks.append((WHEEL_ENCODERS, v, x[em.IOMEGA].copy(), self._h_enc,
                               np.maximum(std, 1e-4) ** 2, ()))
            elif m.sensor == STEERING_ENCODERS:
                blocks.append((STEERING_ENCODERS, v, x[em.ISTEER].copy(), self._h_steer,
                               np.maximum(std, 1e-5) ** 2, (0, 1, 2, 3)))
            elif m.sensor == MOTOR_TORQUE:
                self._torque_now = np.asarray(v, dtype=float).copy()
                self._torque_now_t = m.t_s
                self._torque_sum += v
                self._torque_var += np.maximum(std, 1e-3) ** 2
                self._torque_n += 1
            elif m.sensor == POSE_FIX:
                blocks.append((POSE_FIX, v, x[:3].copy(), self._h_pose,
                               np.maximum(std, 1e-4) ** 2, (2,)))
            elif m.sensor == VISUAL_ODOMETRY:
                # The body's velocity over the ground in the body frame, times the sensor's
                # scale (1 + e_vo).
                twist = x[em.IVX:em.IVY + 1]
                h_vo = np.zeros((2, N))
                h_vo[[0, 1], [em.IVX, em.IVY]] = 1.0 + x[em.IVOS]
                h_vo[:, em.IVOS] = twist
                blocks.append((VISUAL_ODOMETRY, v, (1.0 + x[em.IVOS]) * twist, h_vo,
                               np.maximum(std, 1e-5) ** 2, ()))
        if self._stationary and any(m.sensor == GYRO for m in group
                                    if isinstance(m, Measurement)):
            # Standing still (every wheel commanded and measured at rest): the twist is zero,
            # a pseudo-measurement that lets the gyro calibrate its bias.
            zs = self.config.standstill_std_mps
            blocks.append((STANDSTILL, np.zeros(3), x[em.IVX:em.IW + 1].copy(), self._h_twist,
                           np.array([zs ** 2, zs ** 2, (zs / self.rover.half_wheelbase_m) ** 2]),
                           ()))
        return blocks, frames, imu_only

    def _update(self, blocks: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                         tuple[int, ...]]]) -> None:
        """One stacked update of measurement blocks (sensor, z, h(x), H, R diagonal, angles).

        filterpy's Joseph-form update runs on all blocks at once; the NIS of the whole stack is
        then checked against its gate. Only when that fails (rare) is the update undone and
        each block gated on its own NIS, so that the outlier, and only it, is rejected.
        """
        kf = self.kf
        ys = []
        for name, z, h, hm, r, ang in blocks:
            y = z - h
            for a in ang:
                y[a] = _wrap(y[a])
            ys.append(y)
            if name == GYRO and not self._starting_up():
                # During a start the residual is the body's lurch, not a bias.
                self._watch_gyro(float(y[0]), hm[0], float(r[0]))
        x0, p0 = kf.x.copy(), kf.P.copy()
        if self._apply(blocks, ys):
            for b in blocks:  # every sensor of the stack passed: no rejection in a row
                self._streak[b[0]] = 0
            return
        kf.x, kf.P = x0, p0
        keep, keep_y = [], []
        for b, y in zip(blocks, ys, strict=True):
            hm, r = b[3], b[4]
            s_bb = hm @ p0 @ hm.T
            s_bb[np.diag_indices(len(y))] += r
            try:
                nis = float(y @ np.linalg.solve(s_bb, y))
            except np.linalg.LinAlgError:
                self._count(b[0], "numerical")
                continue
            gate = self._gate(len(y))
            name = b[0]
            if math.isfinite(nis) and nis <= gate:
                keep.append(b)
                keep_y.append(y)
                self._streak[name] = 0
                continue
            self._disagreed[name] = self.t_s
            locked_out = self._streak.get(name, 0) >= self.config.gate_lockout_count
            starting = name in _TWIST_REOPENS and self._starting_up()
            if math.isfinite(nis) and (starting or (name == VISUAL_ODOMETRY and locked_out)):
                # The gyro and the ground velocity measure the twist itself, so a reading of
                # theirs that fails its gate can say that the twist is wrong: the twist is then
                # re-opened by the residual and the reading taken with its own noise (not the
                # gyro's bias: the residual is the body's motion). Two cases. A wheel has just
                # started from rest: it spins until the soil's shear has built up and the body
                # lurches, a transient the held-slip model does not have (docs/design.md
                # §9.6). Or the ground velocity was gated out gate_lockout_count times in a
                # row: the twist has been held where the wheels tell it nothing (every wheel
                # spinning at s = 1 gives no ground speed), and a reading taken with its noise
                # inflated to the gate would move it only a fraction of the way (docs/design.md
                # §9.4). A locked-out gyro is not taken this way: its lasting residual is as
                # likely a bias step, which the bias watch is there to tell.
                kf.P = kf.P.copy()
                iv = _TWIST_REOPENS[name]
                kf.P[iv, iv] += y * y
                keep.append(b)
                keep_y.append(y)
                self._streak[name] = 0
                key = f"{name}_start" if starting else name
                self.reacquired[key] = self.reacquired.get(key, 0) + 1
            elif math.isfinite(nis) and locked_out:
                # Any other sensor gated out again and again more likely shows that the filter
                # has drifted than that the sensor is wrong: after gate_lockout_count
                # rejections in a row its next reading is taken, with its noise inflated so
                # that its NIS sits on the gate (the filter re-acquires instead of locking
                # out, docs/design.md §9.4).
                keep.append((*b[:4], b[4] * (nis / gate), b[5]))
                keep_y.append(y)
                self._streak[name] = 0
                self.reacquired[name] = self.reacquired.get(name, 0) + 1
            else:
                self._count(name, "gate")
                self._streak[name] = self._streak.get(name, 0) + 1
        if keep and not self._apply(keep, keep_y, gate=False):
            kf.x, kf.P = x0, p0
            for b in keep:
                self._count(b[0], "numerical")

    def _gate(self, dof: int) -> float:
        """The NIS gate of a stack of ``dof`` rows: the χ² quantile at ``gate_probability``
        for its own dimension, however many rows it has (docs/design.md §9.4)."""
        g = self._gates.get(dof)
        if g is None:
            g = self._gates[dof] = float(chi2.ppf(self.config.gate_probability, dof))
        return g

    def _starting_up(self) -> bool:
        """Whether a wheel that started from rest is within ``imprint_start_skip_m`` of travel
        of its start (docs/design.md §9.6); wheels that never started do not count."""
        return bool(np.any(self._started & (self._distance - self._start_distance
                                            < self.config.imprint_start_skip_m)))

    def _watch_gyro(self, y: float, h: np.ndarray, r: float) -> None:
        """Detect a change of the gyro bias: a moving mean of the normalised gyro residual
        (time constant ``bias_watch_tau_s``) beyond ``bias_watch_threshold`` times its own
        std makes the bias uncertain again by the size of the shift (docs/design.md §9.4)."""
        c = self.config
        with np.errstate(all="ignore"):
            s = float(h @ self.kf.P @ h) + r
        if not (math.isfinite(s) and s > 0.0 and math.isfinite(y)):
            return  # a NaN here would stay in the moving mean for the rest of the run
        nu = y / math.sqrt(s)
        a = self._watch_a
        self._gyro_mean = a * self._gyro_mean + (1.0 - a) * nu
        limit = c.bias_watch_threshold * math.sqrt((1.0 - a) / (1.0 + a))
        if abs(y) < c.bias_watch_driving_min_radps:
            self._gyro_big_since = None
        elif self._gyro_big_since is None or math.copysign(1.0, y) != self._gyro_big_sign:
            self._gyro_big_since, self._gyro_big_sign = self.t_s, math.copysign(1.0, y)
            self._gyro_big_w0 = float(self.kf.x[em.IW])
        # At rest the zero-twist update pins the yaw rate, so a lasting residual can only be
        # the bias. Driving, it is as likely the body's yaw that the held-slip map lacks (a
        # turn, a slide), which a re-opened bias would take up and turn into heading drift:
        # only a large residual that keeps its sign, as a bias fault does, is taken.
        lasting = (self._gyro_big_since is not None
                   and self.t_s - self._gyro_big_since >= c.bias_watch_driving_persist_s)
        # A bias is seen by the gyro alone; the body's own yaw moves the other sensors of the
        # twist as well (a slide fails their gates too). Not the accelerometer: its model has
        # no dv/dt, so it fails its gate whenever the wheels' commands change.
        alone = all(self.t_s - self._disagreed.get(n, -math.inf) > _BIAS_WATCH_ALONE_S
                    for n in (WHEEL_ENCODERS, STEERING_ENCODERS, VISUAL_ODOMETRY))
        if abs(self._gyro_mean) > limit and (self._stationary or (lasting and alone)):
            shift = self._gyro_mean * math.sqrt(s)
            self.kf.P[em.IBG, em.IBG] += 4.0 * shift * shift
            if not self._stationary:
                # Driving, the watch acts on the step itself, as large as the residual, and
                # the yaw rate the gyro alone has shown since the step began was the bias
                # (the gyro reads their sum, which stays as it is).
                x = self.kf.x
                moved = float(x[em.IW]) - self._gyro_big_w0
                x[em.IW] -= moved
                x[em.IBG] += moved
                self.kf.P[em.IBG, em.IBG] += y * y
            self._gyro_mean = 0.0
            self.reacquired["gyro_bias"] = self.reacquired.get("gyro_bias", 0) + 1

    def _apply(self, blocks: Sequence[tuple[Any, ...]], ys: Sequence[np.ndarray],
               gate: bool = True) -> bool:
        """filterpy's update with the stacked blocks; False if gated out or numerically bad."""
        kf = self.kf
        if len(blocks) == 1:
            hm, y, rd = blocks[0][3], ys[0], blocks[0][4]
        else:
            hm = np.vstack([b[3] for b in blocks])
            y = np.concatenate(ys)
            rd = np.concatenate([b[4] for b in blocks])
        r = np.diag(rd)
        # The residual is formed outside (angles wrapped): z = y with h(x) = 0. filterpy
        # inverts S with scipy, which warns on an ill-conditioned S (a sensor far more precise
        # than the state, a gated-out outlier): the NIS gate and the checks below decide what
        # to keep, and a filter inside a control loop does not write to stderr.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", LinAlgWarning)
            kf.update(y, HJacobian=lambda _x: hm, Hx=lambda _x: np.zeros(len(y)), R=r)
        if gate:
            nis = float(y @ kf.SI @ y)
            if not (math.isfinite(nis) and nis <= self._gate(len(y))):
                return False
        x, p = kf.x, kf.P
        x[em.IPSI] = _wrap(x[em.IPSI])
        p = 0.5 * (p + p.T)
        kf.P = p
        if not (np.isfinite(x).all() and np.isfinite(p).all() and (np.diagonal(p) > 0.0).all()):
            return False
        self.healthy = True
        return True

    def _slip_rows(self, rows: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        sl, j = self._slips(self.kf.x)
        idx = list(rows)
        return sl[idx], j[idx]

    def _inversion_update(self) -> None:
        n = self._torque_n
        if n == 0:
            return
        torque = self._torque_sum / n
        torque_std = np.sqrt(self._torque_var) / n  # std of the mean
        self._torque_sum[:] = 0.0
        self._torque_var[:] = 0.0
        self._torque_n = 0
        c = self.config
        x = self.kf.x
        g = np.array(gravity_in_body(x[em.IROLL], x[em.IPITCH], self.rover.gravity_mps2))
        loads = static_wheel_loads(self.rover, g)
        moving = np.abs(x[em.IOMEGA]) * self._r_s > c.min_wheel_speed_mps
        # The torque of a wheel slipping sideways depends on its slip angle (combined slip):
        # inverted at the estimated one, within the range the force model covers.
        beta = np.clip(self._slips(x)[0][4:8], -SLIP_ANGLE_MAX_RAD, SLIP_ANGLE_MAX_RAD)
        inv = invert_load_torque(loads, torque, self.rover.wheel, self.soil,
                                 load_std_N=c.inversion_load_std_N,
                                 torque_std_Nm=float(max(np.max(torque_std), 1e-4)),
                                 initial=self._last_inversion, slip_angle_rad=beta,
                                 contact=self._forces.contact,
                                 strength_sensitivity=c.soil_patch_in_strength)
        self._last_inversion = inv
        ok = np.asarray(inv.ok) & moving & (torque > 0.0)
        for i in np.flatnonzero(~ok):
            if moving[i]:
                self._count(INVERSION, "no_estimate")
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return
        h, hm = self._slip_rows(idx.tolist())
        hm = hm.copy()
        # z = s + b_s + k e_i: k = 1 for a soil error in slip; for one in log strength, the
        # inversion's κ, so that a patch moves the slip read more the more the wheel slips.
        k = (np.asarray(inv.slip_per_log_strength)[idx] if c.soil_patch_in_strength
             else np.ones(idx.size))
        hm[:, em.IBS] += 1.0
        soil = em.ISOIL.start + idx
        hm[np.arange(idx.size), soil] += k
        r = np.asarray(inv.cov)[idx, 0, 0] + c.inversion_model_std ** 2
        z = np.asarray(inv.slip)[idx]
        self._update([(INVERSION, z, h + x[em.IBS] + k * x[soil], hm, r, ())])

    def _imprint_update(self, frame: ImageFrame) -> None:
        c = self.config
        est = self._imprint_estimate(frame)
        self.imprint_log.append((frame.t_s, frame.wheel_index, est))
        if est is None or not getattr(est, "ok", False) or not (
                math.isfinite(est.slip) and math.isfinite(est.side_slip_rad)):
            self._count(IMPRINT, "no_estimate")
            return
        j = frame.wheel_index
        delay, laid_m = self._delay(j, frame.camera.track_offset_m, frame.t_s)
        if self._in_start_transient(j, laid_m):
            self._count(IMPRINT, "transient")
            return
        h, hm = self._slip_rows([j, 4 + j])
        # The image shows the slip of ``delay`` ago: the current slip less the drift since.
        h = h - delay * self.kf.x[[em.ISDOT, em.IBDOT]]
        hm = hm.copy()
        hm[0, em.ISDOT] -= delay
        hm[1, em.IBDOT] -= delay
        s_std = max(float(getattr(est, "slip_std", 0.0) or 0.0), c.imprint_slip_std)
        b_std = max(float(getattr(est, "side_slip_std_rad", 0.0) or 0.0), c.imprint_angle_std_rad)
        if not (math.isfinite(s_std) and math.isfinite(b_std)):
            s_std, b_std = c.imprint_slip_std, c.imprint_angle_std_rad
        r = np.array([s_std ** 2 + c.slip_drift_per_sqrt_s ** 2 * delay,
                      b_std ** 2 + c.slip_angle_drift_rad_per_sqrt_s ** 2 * delay])
        self._update([(IMPRINT, np.array([est.slip, est.side_slip_rad]), h, hm, r, (1,))])

    def _in_start_transient(self, j: int, laid_m: float) -> bool:
        """Whether the track of wheel ``j`` laid at ``laid_m`` of its travel [m] shows a start
        from rest: laid before the wheel's first start (no track of its driving yet), or within
        ``imprint_start_skip_m`` after any of its starts, where the slip is a transient that
        says nothing about the slip now. Track laid before a later start (the wheel stopped
        and started again) is the slip of its earlier driving, as good as any other: a camera
        looking ``track_offset_m`` behind the wheel sees it for that much travel after the
        restart (docs/design.md §9.4)."""
        starts = self._start_distances[j]
        skip = self.config.imprint_start_skip_m
        if not starts:  # never seen starting (reset on the move): its first travel, as a start
            return laid_m < skip
        if laid_m < starts[0]:
            return True
        # The track in view only moves on: a start whose transient it has passed is kept
        # only as the first.
        self._start_distances[j] = starts = starts[:1] + [d for d in starts[1:]
                                                          if d + skip > laid_m]
        return any(d <= laid_m < d + skip for d in starts)

    def _wheel_speeds(self) -> np.ndarray:
        x = self.kf.x
        bx, by = wheel_velocities(x[em.IVX], x[em.IVY], x[em.IW], self._offsets)
        return np.hypot(bx, by)

    def _remember(self) -> None:
        """Keep (time, distance each wheel travelled) to date the imprint's track."""
        t = self.t_s
        if self._history:
            t0 = self._history[-1][0]
            self._distance = self._distance + self._wheel_speeds() * max(t - t0, 0.0)
        self._history.append((t, self._distance.copy()))
        if len(self._history) > _HISTORY:
            del self._history[: len(self._history) - _HISTORY]

    def _delay(self, j: int, offset_m: float, t_s: float) -> tuple[float, float]:
        """How long ago wheel j was ``offset_m`` back along its track [s] — from the distance
        it travelled by the filter's estimate, or offset / current speed before that — and
        the distance it had travelled then [m]."""
        speeds = self._wheel_speeds()
        hist = self._history
        fallback = min(offset_m / max(float(speeds[j]), 1e-3), 60.0)
        if not hist:
            return fallback, -offset_m
        now = hist[-1][1][j] + float(speeds[j]) * max(t_s - hist[-1][0], 0.0)
        target = now - offset_m
        if target <= hist[0][1][j]:
            return fallback, target
        k = len(hist) - 1
        while k > 0 and hist[k - 1][1][j] >= target:
            k -= 1
        a, b = hist[k - 1], hist[k]
        span = b[1][j] - a[1][j]
        f = 1.0 if span <= 0.0 else (target - a[1][j]) / span
        return min(max(t_s - (a[0] + f * (b[0] - a[0])), 0.0), 60.0), target

    def _imprint_estimate(self, frame: ImageFrame) -> Any:
        key = frame.camera
        est = self._imprint_estimators.get(key)
        if est is None:
            make = self._make_imprint
            if make is None:
                from estimation.trace_imprint import ImprintEstimator

                make = ImprintEstimator
            est = self._imprint_estimators[key] = make(self.rover.wheel, frame.camera)
        return est.estimate(frame.image)

    def _output(self) -> tuple[VehicleState, SlipState]:
        kf = self.kf
        c = self.config
        # Checked before the state is read out: a restored filter reports what it was restored to.
        if not _is_spd(kf.P):
            self._restore("covariance not positive definite")
        else:
            self._last_good = (kf.x.copy(), kf.P.copy())
            self._last_good_t_s = self.t_s
        x, p = kf.x, kf.P
        state = VehicleState(x[0], x[1], _wrap(x[2]), x[3], x[4], x[5],
                             steer_rad=x[em.ISTEER], roll_rad=x[em.IROLL],
                             pitch_rad=x[em.IPITCH], cov=p[:6, :6],
                             steer_zero_rad=x[em.IOFF])
        sl, j = self._slips(x)
        self._remember()
        cov = j @ p @ j.T
        var = np.diag(cov)
        moving = np.abs(x[em.IOMEGA]) * self._r_s > c.min_wheel_speed_mps
        wheel_ok = (moving & np.isfinite(sl[:4]) & np.isfinite(sl[4:8])
                    & (var[:4] < c.valid_slip_std ** 2) & (var[4:8] < c.valid_angle_std_rad ** 2))
        reasons = []
        if not self.healthy:
            reasons.append(f"filter restored ({getattr(self, '_why', '')})")
        if not wheel_ok.all():
            bad = ", ".join(str(i + 1) for i in np.flatnonzero(~wheel_ok))
            reasons.append(f"wheel slip unknown: {bad}")
        valid = bool(wheel_ok.all()) and self.healthy and bool(np.all(np.isfinite(sl)))
        slip = SlipState(np.nan_to_num(sl[:4]), np.nan_to_num(sl[4:8]), float(np.nan_to_num(sl[8])),
                         cov=cov if np.all(np.isfinite(cov)) else None, valid=valid,
                         reason="; ".join(reasons), wheel_valid=wheel_ok)
        return state, slip

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the filter's states (docs of :mod:`estimation.ekf_model`)."""
        return em.STATE_NAMES


_SOIL_DIAG = (np.arange(em.ISOIL.start, em.ISOIL.stop),) * 2
# Estimator steps of slip history kept for the imprint's delay (60 s at 10 Hz).
_HISTORY = 600
_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    """A scalar angle wrapped to [−π, π]."""
    return math.remainder(float(a), _TWO_PI)


def _is_psd(p: np.ndarray) -> bool:
    """Symmetric ``p`` positive semi-definite to rounding."""
    scale = float(np.max(np.abs(p), initial=0.0))
    return bool(np.linalg.eigvalsh(p).min() >= -1e-12 * scale)


def _is_spd(p: np.ndarray) -> bool:
    if not np.all(np.isfinite(p)):
        return False
    try:
        np.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        return False
    return True


__all__ = ["EkfConfig", "ModelPerturbation", "SlipEKF", "SENSORS", "REJECT_REASONS",
           "INVERSION"]
