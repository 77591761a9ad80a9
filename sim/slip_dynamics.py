"""Slip dynamics: the force balance with slips that relax over distance travelled.

The quasi-static plant (:mod:`sim.equilibrium`) puts each wheel's forces at the kinematic slips
of the body twist: a steering change moves the forces within the step. A real wheel in soil
carries a shear deformation that must be rebuilt as it rolls: soil elements under the contact
keep the displacement they acquired since they entered it, and only the elements that enter
after a change see the new slip. Here (docs/design.md §8.11):

**Relaxed slips.** Each wheel carries a force-generating slip ratio s̃ and lateral slip t̃ = tan β̃
that approach the kinematic slip s and tan β (:func:`slipctl.kinematics.wheel_slips`, [I eqs 4,
15]) as a first-order lag in the distance rolled, x with dx = max(r_s|ω|, |v_long|) dt (the
rim's or the ground's travel, whichever is longer — the contact is renewed by either):

    σ_x ds̃/dx = s − s̃,        σ_y dt̃/dx = tan β − t̃

(Pacejka, *Tire and Vehicle Dynamics*, ch. 7, the relaxation-length model of transient slip). A
body without mass has no state for the forces to act on, so the twist stays algebraic: it is
whatever makes the *relaxed* slips balance gravity. Each step the lags are integrated by
implicit Euler inside the force balance,

    s̃_{k+1} = (s̃_k + a_x s(x_{k+1})) / (1 + a_x),    a_x = Δx(x_{k+1}) / σ_x

(and alike for t̃), so the residual of the balance is a function of the new twist x_{k+1} alone
and :class:`slipctl.force_balance.ForceBalanceSolver` solves it as before. With σ = 0 the update
is skipped and s̃ = s exactly: the quasi-static plant. The body moves by as much as it must to
drag the relaxed slips to the new balance; a steering change or a change of soil then costs a
lateral slide of about σ·Δ(tan β) before the forces settle.

**Parked start.** At a reset the rover stands on the slope held by its wheels' shear: the relaxed
slips start at the balance of the rover at rest (:meth:`DynamicSlipModel._parked_shear`), so the
start is continuous (docs/design.md §8.11).

**Slip–sinkage transient.** The exponent of [D eq 16] uses a sinkage slip s_z,
N = n0 + n1 max(s_z, 0), that lags the relaxed slip over σ_z in the same way: the extra sinkage
of a slipping wheel (excavation by its lugs) takes travel to develop. A wheel that enters a
different soil (a patch, a soil change) starts there at s_z = 0, the static sinkage of the new
soil. σ_z = 0 gives [D]'s steady slip-sinkage.

**Motor torque limit.** With a torque-limited motor (:mod:`sim.actuators`) a wheel cannot hold
its rate when the soil resists more than the motor delivers at that rate: it turns at the rate
ω_i where the soil torque of the force balance equals the motor's available torque,
T_i(ω) = T_stall (1 − |ω_i|/ω0). Found, when a wheel needs it, by regula falsi on the rate with
the balance re-solved for each trial (the soil torque rises with the rate, the motor's falls).

Lengths, from the brush-model argument (Pacejka): for a rigid carriage the relaxation length is
half the contact length. The test-bed wheel of [I] (r = 5 cm) under its static load (33 N) on the
default soil enters the soil at θ1 ≈ 31°, a contact arc r θ1 ≈ 27 mm: σ_x = σ_y = 14 mm. The
sinkage slip is given the same length: [D Sec. III-D] saw steady sinkage "after running for
several seconds" at 10 mm/s with a 157 mm wheel, a few centimetres, about one contact length of
that wheel (54 mm at 80 N), which a lag of half a contact length reaches to ~90 %.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from sim.equilibrium import EquilibriumConfig, ForceFunction, GroundVariability
from sim.slip_model import SlipContext, SlipSolution
from slipctl._validate import check_range
from slipctl.errors import ConfigError
from slipctl.force_balance import (
    MAX_SLIP_ANGLE_RAD,
    BalanceProblem,
    BalanceSolution,
    ForceBalanceSolver,
    WheelForceFunction,
    balance_residual,
    forces_per_soil,
)
from slipctl.kinematics import rover_wheel_offsets, slip_angle, to_wheel_frame, wheel_velocities
from slipctl.params import SoilParams
from slipctl.slip import slip_ratio
from slipctl.terramechanics import ContactModel

# tan of the largest slip angle the force model takes (MAX_SLIP_ANGLE_RAD).
_MAX_TAN = float(np.tan(MAX_SLIP_ANGLE_RAD))


def _check_bool(owner: str, name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{owner}.{name} = {value!r} must be true or false")
    return value


@dataclass(frozen=True, slots=True, kw_only=True)
class WheelSoilConfig:
    """Slip dynamics and contact options of the realistic plant (docs/design.md §8).

    Attributes
    ----------
    relaxation_long_m
        Longitudinal relaxation length σ_x [m]; 0: the slip ratio follows the twist at once.
    relaxation_lat_m
        Lateral relaxation length σ_y [m]; 0: the slip angle follows the twist at once.
    sinkage_relaxation_m
        Relaxation length σ_z of the slip–sinkage [m]; 0: the steady slip-sinkage of [D].
    combined_slip
        Shear from the combined shear displacement (:class:`slipctl.terramechanics.ContactModel`).
    bulldozing
        Side-wall bulldozing on the lateral force.
    start_held
        Start (and reset) with the relaxed slips of the rover held at rest on the slope by its
        own force model (:meth:`DynamicSlipModel._parked_shear`); false: from unloaded contacts,
        s̃ = t̃ = 0. Needs both σ_x and σ_y > 0 to have an effect.
    """

    relaxation_long_m: float = 0.0
    relaxation_lat_m: float = 0.0
    sinkage_relaxation_m: float = 0.0
    combined_slip: bool = False
    bulldozing: bool = False
    start_held: bool = True

    def __post_init__(self) -> None:
        o = "WheelSoilConfig"
        for name in ("relaxation_long_m", "relaxation_lat_m", "sinkage_relaxation_m"):
            object.__setattr__(self, name, check_range(o, name, getattr(self, name), 0.0, 1.0))
        _check_bool(o, "combined_slip", self.combined_slip)
        _check_bool(o, "bulldozing", self.bulldozing)
        _check_bool(o, "start_held", self.start_held)

    @classmethod
    def quasi_static(cls) -> WheelSoilConfig:
        """No slip dynamics, the contact of [D] with independent lateral shear."""
        return cls()

    @classmethod
    def testbed(cls) -> WheelSoilConfig:
        """The realistic plant for the test bed of [I] (module docstring for the lengths)."""
        return cls(relaxation_long_m=0.014, relaxation_lat_m=0.014, sinkage_relaxation_m=0.014,
                   combined_slip=True, bulldozing=True)

    @property
    def contact(self) -> ContactModel:
        return ContactModel(combined_slip=self.combined_slip, bulldozing=self.bulldozing)

    @property
    def dynamic(self) -> bool:
        """True if any slip lags the twist."""
        return (self.relaxation_long_m > 0 or self.relaxation_lat_m > 0
                or self.sinkage_relaxation_m > 0)


class DynamicSlipModel:
    """Slip truth from the force balance with relaxed slips, soil strength and motor limits.

    Parameters
    ----------
    forces
        Per-soil wheel force function that takes the ``strength`` and ``sinkage_slip``
        modifiers: :class:`slipctl.force_balance.ExactForces` or a
        :class:`slipctl.force_balance.TabulatedForces` built with ``sensitivities=True``, with
        the contact options of ``wheel_soil``.
    config
        Solver and ground-variability settings (as :class:`sim.equilibrium.ForceBalanceSlipModel`).
    wheel_soil
        Relaxation lengths and contact options.
    rng
        Generator of the ground variability (needed when ``config.variability_std > 0``).
    """

    def __init__(self, forces: ForceFunction, config: EquilibriumConfig | None = None,
                 wheel_soil: WheelSoilConfig | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.forces = forces
        self.config = config or EquilibriumConfig()
        self.wheel_soil = wheel_soil or WheelSoilConfig()
        self.variability = GroundVariability(self.config, rng)
        self.solver = ForceBalanceSolver(self.config.solver_config())
        self._s = np.zeros(4)        # relaxed slip ratio s̃
        self._t = np.zeros(4)        # relaxed lateral slip tan β̃
        self._sz = np.zeros(4)       # sinkage slip s_z
        self._soils: tuple[SoilParams, ...] | None = None
        self._offsets_for: object = None
        self._offsets = np.zeros((4, 2))

    # -- the relaxed slips of a batch of twists ------------------------------------------------

    def _slip_function(self, ctx: SlipContext, omega: np.ndarray) -> Any:
        """Twists (B, 3) → relaxed (s̃, β̃) and the sinkage slip, for wheel rates ``omega``."""
        ws = self.wheel_soil
        r_s = ctx.rover.wheel.shearing_radius_m
        dt = ctx.dt_s
        rim = np.abs(r_s * omega)
        s_prev, t_prev, sz_prev = self._s, self._t, self._sz
        use_sz = ws.sinkage_relaxation_m > 0

        def slips(twists: np.ndarray) -> tuple[Any, ...]:
            vbx, vby = wheel_velocities(twists[:, 0], twists[:, 1], twists[:, 2], self._offsets)
            vl, vt = to_wheel_frame(vbx, vby, ctx.steer_rad)
            s_kin = slip_ratio(vl, omega, r_s)
            beta_kin = np.minimum(np.maximum(slip_angle(vl, vt), -MAX_SLIP_ANGLE_RAD),
                                  MAX_SLIP_ANGLE_RAD)
            dist = np.maximum(rim, np.abs(vl)) * dt
            if ws.relaxation_long_m > 0:
                ax = dist / ws.relaxation_long_m
                s = (s_prev + ax * s_kin) / (1.0 + ax)
            else:
                s = s_kin
            if ws.relaxation_lat_m > 0:
                ay = dist / ws.relaxation_lat_m
                beta = np.arctan((t_prev + ay * np.tan(beta_kin)) / (1.0 + ay))
            else:
                beta = beta_kin
            if not use_sz:
                return s, beta
            az = dist / ws.sinkage_relaxation_m
            sz = (sz_prev + az * s) / (1.0 + az)
            return s, beta, {"sinkage_slip": sz}

        return slips

    # -- one step ------------------------------------------------------------------------------

    def _forces(self, ctx: SlipContext) -> WheelForceFunction:
        base = forces_per_soil(self.forces, ctx.rover.wheel, ctx.soils)
        k = ctx.strength
        if k is None:
            return self.variability.apply(base)
        kk = np.asarray(k, dtype=float)

        def with_strength(load: np.ndarray, s: np.ndarray, beta: np.ndarray,
                          guess: np.ndarray | None, **modifiers: Any) -> Any:
            return base(load, s, beta, guess, strength=np.broadcast_to(kk, s.shape),
                        **modifiers)
        return self.variability.apply(with_strength)

    def solve(self, ctx: SlipContext) -> SlipSolution:
        if self._offsets_for is not ctx.rover:
            self._offsets = rover_wheel_offsets(ctx.rover)
            self._offsets_for = ctx.rover
        start = ctx.previous is None
        if start:
            self.solver.reset()
            self._s, self._t, self._sz = np.zeros(4), np.zeros(4), np.zeros(4)
            self._soils = None
        if self._soils is not None and self.wheel_soil.sinkage_relaxation_m > 0:
            # A wheel on a different soil starts there at its static sinkage.
            fresh = np.array([a is not b and a != b for a, b in zip(ctx.soils, self._soils,
                                                                  strict=True)])
            self._sz = np.where(fresh, 0.0, self._sz)
        self._soils = ctx.soils
        self.variability.advance(ctx)
        forces = self._forces(ctx)
        if start:
            self._s, self._t = self._parked_shear(ctx, forces)
        omega = np.asarray(ctx.omega_radps, dtype=float)
        problem = self._problem(ctx, omega)
        change = self.variability.residual_change(self.solver, problem)
        sol = self.solver.solve(problem, forces, slips=self._slip_function(ctx, omega),
                                residual_change_N=change)
        held = None
        if ctx.torque_limits is not None and not sol.traction_lost:
            sol, omega, held = self._torque_limited(ctx, forces, sol, omega)
        return self._commit(ctx, sol, omega, held)

    def _parked_shear(self, ctx: SlipContext,
                      forces: WheelForceFunction) -> tuple[np.ndarray, np.ndarray]:
        """Relaxed slips (s̃, tan β̃) of the rover parked at rest on the slope at the start.

        A rover standing on a slope is held by the soil's shear under its locked wheels: the
        body has crept by a small displacement d = (d_x, d_y, d_ψ) until the deformation it
        left in each contact balances gravity. Read through the relaxation lags, a wheel whose
        centre moved by (u_long, u_lat) in its own frame without turning carries
        s̃ = −u_long/σ_x and tan β̃ = u_lat/σ_y (the lag equations integrated over the creep at
        ω = 0, small-displacement limit). d solves the three balance equations of the plant's
        own force model by least squares, its drawbar at zero slip (the compaction resistance
        of a rolling wheel) included: the start is the onset of rolling, so that the first step
        moves on from a balance of the same forces. Where the soil cannot hold the rover the
        best d is kept and the first step finds no equilibrium. Without both lateral and longitudinal
        lags there is no such state and the slips start at 0 (docs/design.md §8.11).
        """
        ws = self.wheel_soil
        zero = np.zeros(4)
        if not ws.start_held or ws.relaxation_long_m <= 0 or ws.relaxation_lat_m <= 0:
            return zero, zero.copy()
        rover, off, steer = ctx.rover, self._offsets, np.asarray(ctx.steer_rad, float)
        g = np.asarray(ctx.gravity_body_mps2, float)
        load = np.asarray(ctx.load_N, float)[None, :]
        mods = ({"sinkage_slip": np.zeros((1, 4))} if ws.sinkage_relaxation_m > 0 else {})
        weight = rover.mass_kg * rover.gravity_mps2
        scale = np.array([ws.relaxation_long_m, ws.relaxation_lat_m,
                          ws.relaxation_lat_m / rover.half_wheelbase_m])

        def shear(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            ux, uy = wheel_velocities(d[0:1], d[1:2], d[2:3], off)
            ul, ut = to_wheel_frame(ux, uy, steer)
            s = np.clip(-ul / ws.relaxation_long_m, -1.0, 1.0)
            t = np.clip(ut / ws.relaxation_lat_m, -_MAX_TAN, _MAX_TAN)
            return s, t

        def residual(z: np.ndarray) -> np.ndarray:
            s, t = shear(z * scale)

            def fw(s_: np.ndarray, b_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                f = forces(load, s_, b_, None, **mods)
                return f.drawbar_pull_N, f.lateral_N

            r = balance_residual(zero[:1], zero[:1], zero[:1], steer, zero, g[0], g[1], rover,
                                 fw, slips=(s, np.arctan(t)), offsets=off)
            return np.concatenate(r) / weight

        fit = least_squares(residual, np.zeros(3), xtol=1e-10, ftol=1e-10, gtol=1e-12)
        s, t = shear(fit.x * scale)
        return s[0].copy(), t[0].copy()

    @staticmethod
    def _problem(ctx: SlipContext, omega: np.ndarray) -> BalanceProblem:
        return BalanceProblem(ctx.rover, ctx.steer_rad, omega, ctx.load_N, ctx.gravity_body_mps2)

    def _torque_limited(self, ctx: SlipContext, forces: WheelForceFunction,
                        sol: BalanceSolution, omega: np.ndarray
                        ) -> tuple[BalanceSolution, np.ndarray, np.ndarray | None]:
        """Slow down the wheels whose driving torque exceeds what their motors deliver.

        For each such wheel the rate ω_i solves g_i(ω_i) = T_i − T_avail(ω_i) = 0, T_i the soil
        torque of the force balance solved with the trial rates (it rises with ω_i, the
        available torque falls): regula falsi (Illinois) on [0, ω_cmd] for all held wheels at
        once, each trial a warm-started solve of the balance. Braking torque is not limited.
        """
        assert ctx.torque_limits is not None
        limits = ctx.torque_limits
        sgn = np.where(omega >= 0, 1.0, -1.0)

        def excess(s: BalanceSolution, w: np.ndarray) -> np.ndarray:
            return sgn * s.forces.torque_Nm - limits(w)[0]

        g_hi = excess(sol, omega)
        tol = 1e-3 * float(np.max(limits(np.zeros(4))[0]))
        held = g_hi > tol
        if not np.any(held):
            return sol, omega, None
        # Every trial starts from the step's own solution: chained warm starts (the bracket
        # at rest, then each trial from the last) can land on another root of the balance,
        # a twist jump of several times the rover's speed in one step.
        anchor = self.solver.warm_start()

        def solve_at(w: np.ndarray) -> BalanceSolution:
            self.solver.restore_warm_start(anchor)
            return self.solver.solve(self._problem(ctx, w), forces,
                                     slips=self._slip_function(ctx, w))

        hi, lo = omega.copy(), np.where(held, 0.0, omega)
        s_lo = solve_at(lo)
        g_lo = np.where(held, excess(s_lo, lo), 0.0)
        best, w = sol, omega
        for _ in range(12):
            ok = held & (g_lo < 0) & (g_hi > 0)
            w = np.where(ok, (lo * g_hi - hi * g_lo) / np.where(ok, g_hi - g_lo, 1.0),
                         np.where(held & (g_lo >= 0), lo, np.where(held, hi, omega)))
            best = solve_at(w)
            if best.traction_lost:
                break
            g = np.where(held, excess(best, w), 0.0)
            if np.all(np.abs(g[held]) <= tol):
                break
            up = held & (g > 0)
            dn = held & (g <= 0)
            # Illinois: halve the value at the end that stays.
            g_lo = np.where(up, 0.5 * g_lo, np.where(dn, g, g_lo))
            lo = np.where(dn, w, lo)
            g_hi = np.where(dn, 0.5 * g_hi, np.where(up, g, g_hi))
            hi = np.where(up, w, hi)
        return best, w, held

    def _commit(self, ctx: SlipContext, sol: BalanceSolution, omega: np.ndarray,
                held: np.ndarray | None) -> SlipSolution:
        """Store the relaxed slips of the solution as the state of the next step."""
        x = np.array([[sol.vx_mps, sol.vy_mps, sol.yaw_rate_radps]])
        out = self._slip_function(ctx, omega)(x)
        self._s = np.asarray(out[0][0], float).copy()
        self._t = np.tan(np.asarray(out[1][0], float))
        if len(out) > 2:
            self._sz = np.asarray(out[2]["sinkage_slip"][0], float).copy()
        f = sol.forces
        return SlipSolution(sol.vx_mps, sol.vy_mps, sol.yaw_rate_radps,
                            drawbar_pull_N=f.drawbar_pull_N, lateral_force_N=f.lateral_N,
                            torque_Nm=f.torque_Nm, sinkage_m=f.sinkage_m,
                            traction_lost=sol.traction_lost, residual=sol.residual_N,
                            iterations=sol.iterations,
                            omega_radps=None if held is None else omega.copy(),
                            force_slip_ratio=self._s.copy(),
                            force_slip_angle_rad=np.arctan(self._t))


__all__ = ["WheelSoilConfig", "DynamicSlipModel"]
