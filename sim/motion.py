"""The rover's motion inside one simulator step, so that sensors can sample along it.

The slip model gives one body twist per step, at the step's end. Inside the step
[t0, t1], dt = t1 − t0, τ = (t − t0)/dt, the motion is defined as follows (docs/design.md §8.7):

- twist: v(τ) = v0 + (v1 − v0) h(τ) with the smoothstep h = 3τ² − 2τ³, so velocity and
  acceleration are continuous across steps (h' = 0 at both ends) and the body acceleration
  a = v̇ + ω × v has no Δv/dt spikes: v̇ = (v1 − v0) 6τ(1 − τ)/dt;
- heading: ψ(τ) = ψ0 + c dt (ω0 τ + (ω1 − ω0) H(τ)), H = τ³ − τ⁴/2 = ∫h, with the heading
  rate factor c = cos φ0 / cos θ0 of a turn about the surface normal
  (:func:`slipctl.attitude.euler_rates`);
- position: p(τ) = p0 + dt ∫₀^τ u(ψ(σ), v(σ)) dσ with u the horizontal velocity of
  :func:`slipctl.attitude.horizontal_velocity` at the start's roll and pitch, by 5-point
  Gauss–Legendre quadrature;
- steering angles and wheel rates move linearly from the last step's to this step's values
  (a rate-limited servo moves at constant rate), wheel torques with h(τ) like the twist,
  gravity in the body frame linearly;
- body rates about the body axes: ω_x, ω_y from the attitude change over the step (the rotation
  vector of R0ᵀ R1 over dt), ω_z = ω(τ) about the surface normal.

The simulator integrates its pose with :func:`integrate_pose` (this motion at τ = 1), so the
samples are consistent with the logged truth. :class:`StepMotion` rebuilds the motion from two
truth samples; if their poses do not match the integral exactly (truths built by hand), the
mismatch is spread linearly over the step so that τ = 1 lands on the end truth.
"""

from __future__ import annotations

import math

import numpy as np

from sim.truth import TruthSample
from slipctl.attitude import attitude_matrix, horizontal_velocity

# 5-point Gauss–Legendre nodes and weights on [0, 1] (exact for polynomials of degree 9).
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(5)
_GL_X = 0.5 * (_GL_NODES + 1.0)
_GL_W = 0.5 * _GL_WEIGHTS


def smoothstep(tau: np.ndarray) -> np.ndarray:
    """h(τ) = 3τ² − 2τ³: 0 → 1 with zero slope at both ends."""
    return tau * tau * (3.0 - 2.0 * tau)


def smoothstep_rate(tau: np.ndarray) -> np.ndarray:
    """h'(τ) = 6τ(1 − τ)."""
    return 6.0 * tau * (1.0 - tau)


def smoothstep_integral(tau: np.ndarray) -> np.ndarray:
    """H(τ) = ∫₀^τ h = τ³ − τ⁴/2."""
    t3 = tau * tau * tau
    return t3 - 0.5 * t3 * tau


def heading_factor(roll_rad: float, pitch_rad: float) -> float:
    """ψ̇/ω_z for a turn about the surface normal: cos φ / cos θ."""
    return math.cos(roll_rad) / math.cos(pitch_rad)


def _yaw_offset(tau: np.ndarray, dt: float, c: float, w0: float, w1: float) -> np.ndarray:
    return c * dt * (w0 * tau + (w1 - w0) * smoothstep_integral(tau))


def _displacement(tau: np.ndarray, dt: float, yaw0: float, c: float, roll: float, pitch: float,
                  v0: tuple[float, float, float], v1: tuple[float, float, float]) -> np.ndarray:
    """∫₀^τ of the horizontal velocity times dt, for each τ (shape (k, 2))."""
    tau = np.asarray(tau, float)
    nodes = tau[:, None] * _GL_X[None, :]
    h = smoothstep(nodes)
    vx = v0[0] + (v1[0] - v0[0]) * h
    vy = v0[1] + (v1[1] - v0[1]) * h
    yaw = yaw0 + _yaw_offset(nodes, dt, c, v0[2], v1[2])
    ux, uy = horizontal_velocity(vx, vy, yaw, roll, pitch)
    scale = dt * tau[:, None] * _GL_W[None, :]
    return np.stack([(ux * scale).sum(axis=1), (uy * scale).sum(axis=1)], axis=-1)


def integrate_pose(x_m: float, y_m: float, yaw_rad: float, roll_rad: float, pitch_rad: float,
                   twist0: tuple[float, float, float], twist1: tuple[float, float, float],
                   dt_s: float) -> tuple[float, float, float]:
    """Pose (x, y, unwrapped yaw) at the end of a step that starts at the given pose.

    ``twist0`` is the twist (v_x, v_y, ω) at the step's start, ``twist1`` at its end.
    """
    c = heading_factor(roll_rad, pitch_rad)
    one = np.ones(1)
    d = _displacement(one, dt_s, yaw_rad, c, roll_rad, pitch_rad, twist0, twist1)[0]
    return (x_m + float(d[0]), y_m + float(d[1]),
            yaw_rad + float(_yaw_offset(one, dt_s, c, twist0[2], twist1[2])[0]))


def _rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis·angle of a rotation matrix (the matrix logarithm), for angles below π."""
    vee = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = float(np.linalg.norm(vee))  # sin(angle)
    c = 0.5 * (float(np.trace(r)) - 1.0)  # cos(angle)
    angle = math.atan2(s, c)
    # angle / sin(angle) → 1 as the angle → 0 (series to keep small steps exact).
    scale = angle / s if s > 1e-8 else 1.0 + angle * angle / 6.0
    return vee * scale


class StepMotion:
    """The motion between two truth samples (the module docstring defines it).

    Parameters
    ----------
    start
        Truth at the step's start, or ``None`` (first step: the motion holds ``end``).
    end
        Truth at the step's end.
    previous
        The motion of the step before, whose end is ``start`` (lets its attitude matrix be
        reused).
    """

    def __init__(self, start: TruthSample | None, end: TruthSample,
                 previous: StepMotion | None = None) -> None:
        self.end = end
        if start is None or not end.t_s > start.t_s:
            start = end
        self.start = start
        self.dt_s = end.t_s - start.t_s
        self._c = heading_factor(start.roll_rad, start.pitch_rad)
        self._v0 = (start.vx_mps, start.vy_mps, start.yaw_rate_radps)
        self._v1 = (end.vx_mps, end.vy_mps, end.yaw_rate_radps)
        self._rates_xy: np.ndarray | None = None
        self._r_start = (previous._r_end if previous is not None and previous.end is start
                         else None)
        self._r_end: np.ndarray | None = None
        self._tau_of: tuple[np.ndarray, np.ndarray] | None = None

    def _tau(self, times: np.ndarray) -> np.ndarray:
        cached = self._tau_of
        if cached is not None and cached[0] is times:
            return cached[1]
        if self.dt_s <= 0.0:
            tau = np.ones(np.shape(times))
        else:
            tau = (np.asarray(times, float) - self.start.t_s) / self.dt_s
            tau = np.minimum(np.maximum(tau, 0.0), 1.0)
        self._tau_of = (times, tau)
        return tau

    def _attitude_end(self) -> np.ndarray:
        if self._r_end is None:
            b = self.end
            self._r_end = attitude_matrix(b.yaw_rad, b.roll_rad, b.pitch_rad)
        return self._r_end

    def body_rates_xy(self) -> np.ndarray:
        """(ω_x, ω_y) over the step from the attitude change R0ᵀ R1 [rad/s]; 0 for no step."""
        if self._rates_xy is None:
            if self.dt_s <= 0.0:
                self._rates_xy = np.zeros(2)
            else:
                a = self.start
                r0 = (self._r_start if self._r_start is not None
                      else attitude_matrix(a.yaw_rad, a.roll_rad, a.pitch_rad))
                self._rates_xy = _rotation_vector(r0.T @ self._attitude_end())[:2] / self.dt_s
        return self._rates_xy

    def twist(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(v_x, v_y, ω) at ``times`` [m/s, m/s, rad/s]."""
        h = smoothstep(self._tau(times))
        v0, v1 = self._v0, self._v1
        return (v0[0] + (v1[0] - v0[0]) * h, v0[1] + (v1[1] - v0[1]) * h,
                v0[2] + (v1[2] - v0[2]) * h)

    def acceleration(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body-frame acceleration a = v̇ + ω × v in the surface plane at ``times`` [m/s²]."""
        vx, vy, w = self.twist(times)
        if self.dt_s > 0.0:
            hd = smoothstep_rate(self._tau(times)) / self.dt_s
            dvx, dvy = (self._v1[0] - self._v0[0]) * hd, (self._v1[1] - self._v0[1]) * hd
        else:
            dvx = dvy = np.zeros_like(vx)
        return dvx - w * vy, dvy + w * vx

    def gravity_body(self, times: np.ndarray) -> np.ndarray:
        """Gravity in body coordinates at ``times``, shape (k, 3) [m/s²] (linear in τ)."""
        g0 = np.asarray(self.start.gravity_body_mps2, float)
        g1 = np.asarray(self.end.gravity_body_mps2, float)
        return g0 + (g1 - g0) * self._tau(times)[:, None]

    def steer(self, times: np.ndarray) -> np.ndarray:
        """Steering angles at ``times``, shape (k, 4) [rad] (linear in τ)."""
        a, b = self.start.steer_rad, self.end.steer_rad
        return a + (b - a) * self._tau(times)[:, None]

    def omega(self, times: np.ndarray) -> np.ndarray:
        """Wheel rates at ``times``, shape (k, 4) [rad/s] (linear in τ)."""
        a, b = self.start.omega_radps, self.end.omega_radps
        return a + (b - a) * self._tau(times)[:, None]

    def torque(self, times: np.ndarray) -> np.ndarray:
        """Wheel torques at ``times``, shape (k, 4) [N·m] (smoothstep in τ, like the twist)."""
        a, b = self.start.torque_Nm, self.end.torque_Nm
        return a + (b - a) * smoothstep(self._tau(times))[:, None]

    def wheel_angle_increment(self, times: np.ndarray) -> np.ndarray:
        """∫ ω_i dt from the step's start to each time (linear ω), shape (k, 4) [rad]."""
        tau = self._tau(times)[:, None]
        a, b = self.start, self.end
        return self.dt_s * (a.omega_radps * tau + 0.5 * (b.omega_radps - a.omega_radps) * tau**2)

    def pose_at(self, times: np.ndarray) -> np.ndarray:
        """(x, y, yaw) at ``times``, shape (k, 3); yaw not wrapped."""
        tau = self._tau(times)
        a, b = self.start, self.end
        if self.dt_s <= 0.0:
            return np.tile([b.x_m, b.y_m, b.yaw_rad], (tau.size, 1))
        d = _displacement(tau, self.dt_s, a.yaw_rad, self._c, a.roll_rad, a.pitch_rad,
                          self._v0, self._v1)
        dyaw = _yaw_offset(tau, self.dt_s, self._c, self._v0[2], self._v1[2])
        # Spread any mismatch with the end truth linearly (zero for the simulator's own steps).
        one = np.ones(1)
        d1 = _displacement(one, self.dt_s, a.yaw_rad, self._c, a.roll_rad, a.pitch_rad,
                           self._v0, self._v1)[0]
        yaw1 = float(_yaw_offset(one, self.dt_s, self._c, self._v0[2], self._v1[2])[0])
        miss = np.array([b.x_m - a.x_m - d1[0], b.y_m - a.y_m - d1[1]])
        miss_yaw = math.remainder(b.yaw_rad - a.yaw_rad - yaw1, 2.0 * math.pi)
        return np.stack([a.x_m + d[:, 0] + tau * miss[0], a.y_m + d[:, 1] + tau * miss[1],
                         a.yaw_rad + dyaw + tau * miss_yaw], axis=-1)


__all__ = ["StepMotion", "integrate_pose", "smoothstep", "smoothstep_rate",
           "smoothstep_integral", "heading_factor"]
