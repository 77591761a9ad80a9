"""Quasi-static slip truth: the body twist at which the wheel–soil forces balance gravity.

Each step, for given steering angles δ_i, wheel rates ω_i and loads W_i, find the body twist
x = (v_x, v_y, ω) in the surface plane such that the four wheels' drawbar pulls DP_i (along each
wheel) and lateral forces F_y,i (across it) balance the in-plane pull of gravity (docs/design.md §8):

    Σ_i R(δ_i) [DP_i, F_y,i]ᵀ + m g_xy = 0                    (2 force equations)
    Σ_i p_i × R(δ_i) [DP_i, F_y,i]ᵀ = 0                         (yaw moment about the CG)

where s_i and β_i follow from x and the commands through the shared kinematics
(:func:`slipctl.kinematics.wheel_slips`, [I eqs 4, 15]) and DP_i, F_y,i from the terramechanics
(:mod:`slipctl.terramechanics`) or a table of it. The moment equation is divided by the half
wheelbase so that all three residuals are forces [N].

Solver: Levenberg–Marquardt (a damped Newton method), warm-started from the previous step's
twist and Jacobian (Broyden-updated; recomputed by forward differences, three perturbed twists
in one vectorised call of 12 wheels, when progress stalls).
It converges when the residual norm is below ``tol_rel`` · m g. When it cannot get there (no
equilibrium exists: traction is exhausted and the rover is stuck or sliding), it keeps the
least-squares twist and flags ``traction_lost`` (docs/design.md §8) — it never invents an equilibrium.

A rover whose wheels are all stopped is taken to be held by its locked wheels (zero twist):
a locked wheel's static friction is not modelled.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim.slip_model import SlipContext, SlipSolution
from slipctl._validate import check_int, check_range
from slipctl.force_map import ForceMap
from slipctl.kinematics import rover_wheel_offsets, wheel_slips
from slipctl.params import SoilParams, WheelParams
from slipctl.terramechanics import WheelForces, forces_at_load

# Largest wheel slip angle passed to the force model [rad] (tan β grows without bound at 90°).
_MAX_SLIP_ANGLE_RAD = np.radians(85.0)

ForceFunction = Callable[[np.ndarray, np.ndarray, np.ndarray, WheelParams, SoilParams,
                          np.ndarray | None], WheelForces]


def exact_forces(load_N: np.ndarray, slip: np.ndarray, slip_angle_rad: np.ndarray,
                 wheel: WheelParams, soil: SoilParams,
                 theta1_guess_rad: np.ndarray | None) -> WheelForces:
    """The terramechanics model itself (θ1 solved for each load) as a force function."""
    return forces_at_load(load_N, slip, slip_angle_rad, wheel, soil,
                          theta1_guess_rad=theta1_guess_rad)


class TabulatedForces:
    """The fast force function: :class:`slipctl.force_map.ForceMap` tables, one per (wheel, soil).

    Each table is built on first use (≈ 0.2 s) and kept. Accuracy against the exact model:
    ``slipctl.force_map.ERROR_BOUND`` (≤ 0.5 % of the load for DP and F_y on the default grids).
    """

    def __init__(self) -> None:
        self._maps: dict[tuple[WheelParams, SoilParams], ForceMap] = {}

    def __call__(self, load_N: np.ndarray, slip: np.ndarray, slip_angle_rad: np.ndarray,
                 wheel: WheelParams, soil: SoilParams,
                 theta1_guess_rad: np.ndarray | None) -> WheelForces:
        key = (wheel, soil)
        fm = self._maps.get(key)
        if fm is None:
            fm = self._maps[key] = ForceMap(wheel, soil)
        return fm.evaluate(load_N, slip, slip_angle_rad)


@dataclass(frozen=True, slots=True, kw_only=True)
class EquilibriumConfig:
    """Settings of the force-balance solver.

    Attributes
    ----------
    tol_rel
        Convergence: residual norm ≤ tol_rel · m g.
    traction_lost_rel
        A final residual above traction_lost_rel · m g means no equilibrium exists.
    max_iter
        Largest number of Levenberg–Marquardt iterations per step.
    fd_step_mps
        Forward-difference step of the velocity components [m/s] (the yaw rate uses it divided
        by the half wheelbase).
    stuck_regularisation
        Weight of the pull toward rest when no equilibrium exists: the twist minimises
        |R|² + (w · m g · |v| / v_ref)² with w this value and v_ref = r_s · max|ω|.
    variability_std
        Ground inhomogeneity: each wheel's drawbar pull and lateral force are scaled by 1 + ε_i,
        ε_i a Gauss–Markov process in distance travelled with this standard deviation (0: off).
        A simple stand-in for patchy soil strength that makes repeated runs differ.
    variability_length_m
        Correlation length of ε_i along the path [m].
    """

    tol_rel: float = 1e-4
    traction_lost_rel: float = 1e-3
    max_iter: int = 30
    fd_step_mps: float = 1e-7
    stuck_regularisation: float = 1e-3
    variability_std: float = 0.0
    variability_length_m: float = 0.2

    def __post_init__(self) -> None:
        o = "EquilibriumConfig"
        check_range(o, "tol_rel", self.tol_rel, 0.0, 1e-2, lo_open=True)
        check_range(o, "traction_lost_rel", self.traction_lost_rel, self.tol_rel, 1.0)
        check_int(o, "max_iter", self.max_iter, 1, 1000)
        check_range(o, "fd_step_mps", self.fd_step_mps, 0.0, 1e-3, lo_open=True)
        check_range(o, "stuck_regularisation", self.stuck_regularisation, 0.0, 1.0, lo_open=True)
        check_range(o, "variability_std", self.variability_std, 0.0, 0.5)
        check_range(o, "variability_length_m", self.variability_length_m, 0.0, None,
                    lo_open=True)


class ForceBalanceSlipModel:
    """Slip truth from the quasi-static force balance of the four wheels (docs/design.md §8).

    Parameters
    ----------
    forces
        Wheel force function: :func:`exact_forces` (the terramechanics model, the default) or a
        tabulated map with the same signature (the fast option).
    config
        Solver settings.
    rng
        Generator of the ground-inhomogeneity process (needed when ``variability_std > 0``).
    """

    def __init__(self, forces: ForceFunction = exact_forces,
                 config: EquilibriumConfig | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.forces = forces
        self.config = config or EquilibriumConfig()
        if self.config.variability_std > 0 and rng is None:
            raise ValueError("ForceBalanceSlipModel needs an rng when variability_std > 0")
        self._rng = rng
        self._strength = np.zeros(4)
        self._gravity_xy: np.ndarray | None = None
        self._offsets_for: object = None
        self._offsets_cache = np.zeros((4, 2))
        self._theta1: np.ndarray | None = None
        self._jac: np.ndarray | None = None

    # -- the residual, vectorised over a batch of twists ---------------------------------

    def _offsets(self, ctx: SlipContext) -> np.ndarray:
        if self._offsets_for is not ctx.rover:
            self._offsets_cache = rover_wheel_offsets(ctx.rover)
            self._offsets_for = ctx.rover
        return self._offsets_cache

    def _wheel_forces(self, ctx: SlipContext, twists: np.ndarray) -> WheelForces:
        """Forces of each wheel for each twist of ``twists`` (B, 3), from the slips it implies."""
        s, beta, _ = wheel_slips(twists[:, 0], twists[:, 1], twists[:, 2], ctx.steer_rad,
                                 ctx.omega_radps, self._offsets(ctx),
                                 ctx.rover.wheel.shearing_radius_m)
        beta = np.clip(beta, -_MAX_SLIP_ANGLE_RAD, _MAX_SLIP_ANGLE_RAD)
        load = np.broadcast_to(ctx.load_N, s.shape)
        guess = None if self._theta1 is None else np.broadcast_to(self._theta1, s.shape)
        return _forces_by_soil(self.forces, load, s, beta, ctx.rover.wheel, ctx.soils, guess)

    def _residual(self, ctx: SlipContext, twists: np.ndarray) -> tuple[np.ndarray, WheelForces]:
        f = self._wheel_forces(ctx, twists)
        if self.config.variability_std > 0:
            k = 1.0 + self._strength
            f = WheelForces(f.load_N, f.drawbar_pull_N * k, f.torque_Nm, f.lateral_N * k,
                            f.sinkage_m, f.theta1_rad)
        res = self._wheel_sum(ctx, f.drawbar_pull_N, f.lateral_N)
        m = ctx.rover.mass_kg
        res[..., 0] += m * ctx.gravity_body_mps2[0]
        res[..., 1] += m * ctx.gravity_body_mps2[1]
        return res, f

    def _wheel_sum(self, ctx: SlipContext, dp: np.ndarray, lat: np.ndarray) -> np.ndarray:
        """Total body-frame force (x, y) and yaw moment / l of wheel-frame forces (..., 4)."""
        c, s_ = np.cos(ctx.steer_rad), np.sin(ctx.steer_rad)
        fx = c * dp - s_ * lat
        fy = s_ * dp + c * lat
        offsets = self._offsets(ctx)
        return np.stack([fx.sum(axis=-1), fy.sum(axis=-1),
                         (offsets[:, 0] * fy - offsets[:, 1] * fx).sum(axis=-1)
                         / ctx.rover.half_wheelbase_m], axis=-1)

    # -- the solve -------------------------------------------------------------------------

    def _initial_twist(self, ctx: SlipContext) -> np.ndarray:
        r_s = ctx.rover.wheel.shearing_radius_m
        v = r_s * np.mean(ctx.omega_radps * np.cos(ctx.steer_rad)) * 0.8
        return np.array([v, 0.0, 0.0])

    def solve(self, ctx: SlipContext) -> SlipSolution:
        cfg = self.config
        if np.all(np.abs(ctx.omega_radps) < 1e-9):
            self._theta1 = None
            self._jac = None
            zero = np.zeros(4)
            return SlipSolution(0.0, 0.0, 0.0, zero, zero, zero, zero.copy(), False, 0.0, 0)
        prev = ctx.previous
        old_strength = self._strength
        if cfg.variability_std > 0 and self._rng is not None:
            moved = 0.0 if prev is None else float(np.hypot(prev.vx_mps, prev.vy_mps)) * ctx.dt_s
            a = np.exp(-moved / cfg.variability_length_m)
            if prev is None:
                self._strength = cfg.variability_std * self._rng.standard_normal(4)
            else:
                self._strength = a * self._strength + cfg.variability_std * np.sqrt(1 - a * a) \
                    * self._rng.standard_normal(4)
        warm = prev is not None and not prev.traction_lost
        x0 = (np.array([prev.vx_mps, prev.vy_mps, prev.yaw_rate_radps])
              if warm and prev is not None else self._initial_twist(ctx))
        g_xy = np.asarray(ctx.gravity_body_mps2[:2], float)
        if warm and prev is not None and self._jac is not None and self._gravity_xy is not None:
            # Predictor: the residual moves with the in-plane gravity by exactly m Δg and with
            # the ground-strength factors by the last forces times their change; one Newton step
            # on the last Jacobian absorbs both before any force evaluation.
            dres = np.zeros(3)
            dres[:2] = ctx.rover.mass_kg * (g_xy - self._gravity_xy)
            if cfg.variability_std > 0:
                gain = (self._strength - old_strength) / (1.0 + old_strength)
                dres += self._wheel_sum(ctx, prev.drawbar_pull_N * gain,
                                        prev.lateral_force_N * gain)
            try:
                x0 = x0 - np.linalg.solve(self._jac, dres)
            except np.linalg.LinAlgError:
                pass
        self._gravity_xy = g_xy
        weight = ctx.rover.mass_kg * ctx.rover.gravity_mps2
        x, norm, f_x, it, jac = self._levenberg_marquardt(ctx, x0, self._jac if warm else None,
                                                          0.0)
        lost = norm > cfg.traction_lost_rel * weight
        if lost:
            # No equilibrium: the residual is flat where the wheels' forces saturate, so a plain
            # least-squares twist is ill-determined. Take the least-squares twist closest to
            # rest (a small Tikhonov term, started from rest): a rover whose wheels cannot
            # balance the load stays stuck unless gravity drags it along.
            x, _, f_x, it2, _ = self._levenberg_marquardt(ctx, np.zeros(3), None,
                                                          cfg.stuck_regularisation)
            res, _ = self._single(ctx, x)
            norm = float(np.linalg.norm(res))
            it += it2
        self._jac = None if lost else jac
        self._theta1 = None if lost else np.asarray(f_x.theta1_rad).copy()
        return SlipSolution(float(x[0]), float(x[1]), float(x[2]),
                            drawbar_pull_N=np.asarray(f_x.drawbar_pull_N, float).copy(),
                            lateral_force_N=np.asarray(f_x.lateral_N, float).copy(),
                            torque_Nm=np.asarray(f_x.torque_Nm, float).copy(),
                            sinkage_m=np.asarray(f_x.sinkage_m, float).copy(),
                            traction_lost=bool(lost), residual=norm, iterations=it)

    def _levenberg_marquardt(self, ctx: SlipContext, x: np.ndarray, jac: np.ndarray | None,
                             reg: float) -> tuple[np.ndarray, float, WheelForces, int,
                                                  np.ndarray | None]:
        """Minimise |R(x)|² + |reg·m g·x/v_ref|² from ``x`` (``jac``: a Jacobian to start with).

        Returns (x, |R| of the minimised residual, forces at x, iterations, Jacobian of R).
        """
        cfg = self.config
        weight = ctx.rover.mass_kg * ctx.rover.gravity_mps2
        tol = cfg.tol_rel * weight
        h = cfg.fd_step_mps * np.array([1.0, 1.0, 1.0 / ctx.rover.half_wheelbase_m])
        v_ref = ctx.rover.wheel.shearing_radius_m * max(float(np.max(np.abs(ctx.omega_radps))),
                                                        1e-3)
        scale = reg * weight / v_ref * np.array([1.0, 1.0, ctx.rover.half_wheelbase_m])

        def aug(res: np.ndarray, x_: np.ndarray) -> np.ndarray:
            return np.concatenate([res, scale * x_]) if reg > 0 else res

        def aug_j(j: np.ndarray) -> np.ndarray:
            return np.vstack([j, np.diag(scale)]) if reg > 0 else j

        res_x, f_x = self._single(ctx, x)
        r_x = aug(res_x, x)
        norm = float(np.linalg.norm(r_x))
        # The Jacobian changes slowly from step to step: reuse the last one (with Broyden
        # updates) and recompute it by finite differences only when progress stalls.
        fresh = False
        mu = 1e-6
        it = 0
        while norm > tol and it < cfg.max_iter:
            it += 1
            if jac is None:
                jac = self._fd_jacobian(ctx, x, res_x, h)
                fresh = True
            ja = aug_j(jac)
            jtj = ja.T @ ja
            step = -np.linalg.solve(jtj + mu * np.diag(np.diag(jtj) + 1e-12), ja.T @ r_x)
            trial = x + step
            res_t, f_t = self._single(ctx, trial)
            r_t = aug(res_t, trial)
            norm_t = float(np.linalg.norm(r_t))
            if norm_t < norm:
                jac = jac + np.outer(res_t - res_x - jac @ step, step) / float(step @ step)
                slow = norm_t > 0.5 * norm
                x, res_x, r_x, f_x, norm = trial, res_t, r_t, f_t, norm_t
                mu = max(mu / 5.0, 1e-9)
                if slow and not fresh:
                    jac = None
                fresh = False
            elif not fresh:
                jac = None  # a stale Jacobian: recompute before damping
            else:
                mu *= 8.0
                if mu > 1e8:
                    break
        return x, float(np.linalg.norm(res_x)), f_x, it, jac

    def _single(self, ctx: SlipContext, x: np.ndarray) -> tuple[np.ndarray, WheelForces]:
        res, f = self._residual(ctx, x[None, :])
        return res[0], WheelForces(f.load_N[0], f.drawbar_pull_N[0], f.torque_Nm[0], f.lateral_N[0],
                                   f.sinkage_m[0], f.theta1_rad[0])

    def _fd_jacobian(self, ctx: SlipContext, x: np.ndarray, res_x: np.ndarray,
                     h: np.ndarray) -> np.ndarray:
        """Forward-difference Jacobian: the three perturbed twists in one vectorised call."""
        res, _ = self._residual(ctx, x + np.diag(h))
        return (res - res_x).T / h


def _forces_by_soil(fn: ForceFunction, load: np.ndarray, s: np.ndarray, beta: np.ndarray,
                    wheel: WheelParams, soils: Sequence[SoilParams],
                    guess: np.ndarray | None) -> WheelForces:
    """Evaluate ``fn`` for a (B, 4) batch where each wheel column may stand on its own soil."""
    first = soils[0]
    if all(sl is first or sl == first for sl in soils):
        return fn(load, s, beta, wheel, first, guess)
    out = {k: np.zeros(s.shape) for k in WheelForces.__slots__}
    for sl in {id(x): x for x in soils}.values():
        cols = np.array([x is sl or x == sl for x in soils])
        f = fn(load[:, cols], s[:, cols], beta[:, cols], wheel, sl,
               None if guess is None else guess[:, cols])
        for k in out:
            out[k][:, cols] = getattr(f, k)
    return WheelForces(**out)
