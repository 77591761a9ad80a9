"""Slip truth from the force balance of the four wheels, with the simulator's disturbances.

The force balance itself — the equations and the Levenberg–Marquardt solver — lives in
:mod:`slipctl.force_balance` (shared with the NMPC's slip prediction). This module adds what only
the simulated world has: ground inhomogeneity that scales each wheel's soil forces
(docs/design.md §8).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from sim.slip_model import SlipContext, SlipSolution
from slipctl._validate import keep_in_range
from slipctl.force_balance import (
    BalanceProblem,
    BalanceSolverConfig,
    ForceBalanceSolver,
    SoilForceFunction,
    TabulatedForces,
    WheelForceFunction,
    exact_forces,
    forces_per_soil,
)
from slipctl.terramechanics import WheelForces

# Re-exported: the force functions the simulator's configs name.
ForceFunction = SoilForceFunction

#: The solver's own defaults, which the simulator's settings take over.
_SOLVER_DEFAULTS = BalanceSolverConfig()


@dataclass(frozen=True, slots=True, kw_only=True)
class EquilibriumConfig:
    """Settings of the force-balance solver and of the ground inhomogeneity.

    Attributes
    ----------
    tol_rel, traction_lost_rel, max_iter, fd_step_mps, stuck_regularisation, max_step_rel,
    max_speed_rel
        Solver settings, as :class:`slipctl.force_balance.BalanceSolverConfig`.
    variability_std
        Ground inhomogeneity: each wheel's drawbar pull and lateral force are scaled by 1 + ε_i,
        ε_i a Gauss–Markov process in distance travelled with this standard deviation (0: off).
        A simple stand-in for patchy soil strength that makes repeated runs differ.
    variability_length_m
        Correlation length of ε_i along the path [m].
    """

    tol_rel: float = _SOLVER_DEFAULTS.tol_rel
    traction_lost_rel: float = _SOLVER_DEFAULTS.traction_lost_rel
    max_iter: int = _SOLVER_DEFAULTS.max_iter
    fd_step_mps: float = _SOLVER_DEFAULTS.fd_step_mps
    stuck_regularisation: float = _SOLVER_DEFAULTS.stuck_regularisation
    max_step_rel: float = _SOLVER_DEFAULTS.max_step_rel
    max_speed_rel: float = _SOLVER_DEFAULTS.max_speed_rel
    variability_std: float = 0.0
    variability_length_m: float = 0.2

    def __post_init__(self) -> None:
        o = "EquilibriumConfig"
        # The solver settings are validated (and named) as BalanceSolverConfig's; keep its
        # checked values.
        solver = self.solver_config()
        for f in fields(BalanceSolverConfig):
            object.__setattr__(self, f.name, getattr(solver, f.name))
        keep_in_range(self, o, "variability_std", 0.0, 0.5)
        keep_in_range(self, o, "variability_length_m", 0.0, None, lo_open=True)

    def solver_config(self) -> BalanceSolverConfig:
        """The solver part of these settings."""
        return BalanceSolverConfig(**{f.name: getattr(self, f.name)
                                      for f in fields(BalanceSolverConfig)})


def _scaled(fn: WheelForceFunction, k: np.ndarray) -> WheelForceFunction:
    """``fn`` with each wheel's drawbar pull and lateral force multiplied by ``k`` (4,)."""
    def scaled(load: np.ndarray, s: np.ndarray, beta: np.ndarray,
               guess: np.ndarray | None, **modifiers: Any) -> WheelForces:
        f = fn(load, s, beta, guess, **modifiers)
        return WheelForces(f.load_N, f.drawbar_pull_N * k, f.torque_Nm, f.lateral_N * k,
                           f.sinkage_m, f.theta1_rad)
    return scaled


class GroundVariability:
    """The along-path ground inhomogeneity of :class:`EquilibriumConfig` (``variability_std``).

    Each wheel's drawbar pull and lateral force are scaled by 1 + ε_i, ε_i a Gauss–Markov process
    in the distance the body travelled, advanced once per step by :meth:`advance`.
    """

    def __init__(self, config: EquilibriumConfig, rng: np.random.Generator | None) -> None:
        if config.variability_std > 0 and rng is None:
            raise ValueError("ground variability needs an rng when variability_std > 0")
        self.config = config
        self._rng = rng
        self.strength = np.zeros(4)
        self.previous = np.zeros(4)

    @property
    def active(self) -> bool:
        return self.config.variability_std > 0

    def advance(self, ctx: SlipContext) -> None:
        """Move ε along by the distance of the last step (a stopped rover keeps it)."""
        cfg, prev = self.config, ctx.previous
        self.previous = self.strength
        if cfg.variability_std > 0 and self._rng is not None \
                and not np.all(np.abs(ctx.omega_radps) < 1e-9):
            moved = 0.0 if prev is None else float(np.hypot(prev.vx_mps, prev.vy_mps)) * ctx.dt_s
            a = np.exp(-moved / cfg.variability_length_m)
            if prev is None:
                self.strength = cfg.variability_std * self._rng.standard_normal(4)
            else:
                self.strength = a * self.strength + cfg.variability_std * np.sqrt(1 - a * a) \
                    * self._rng.standard_normal(4)

    def apply(self, forces: WheelForceFunction) -> WheelForceFunction:
        """``forces`` with the current factors applied (unchanged when inactive)."""
        return _scaled(forces, 1.0 + self.strength) if self.active else forces

    def residual_change(self, solver: ForceBalanceSolver,
                        problem: BalanceProblem) -> np.ndarray | None:
        """The change of the force residual at the last solution caused by the last advance."""
        last = solver.last
        if not self.active or last is None:
            return None
        gain = (self.strength - self.previous) / (1.0 + self.previous)
        return solver.wrench(problem, last.forces.drawbar_pull_N * gain,
                             last.forces.lateral_N * gain)


class ForceBalanceSlipModel:
    """Slip truth from the quasi-static force balance of the four wheels (docs/design.md §8).

    Parameters
    ----------
    forces
        Per-soil wheel force function: :func:`slipctl.force_balance.exact_forces` (the
        terramechanics model, the default) or a :class:`slipctl.force_balance.TabulatedForces`
        (the fast option).
    config
        Solver and ground-inhomogeneity settings.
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
        self.variability = GroundVariability(self.config, rng)
        self.solver = ForceBalanceSolver(self.config.solver_config())

    def solve(self, ctx: SlipContext) -> SlipSolution:
        if ctx.previous is None:
            self.solver.reset()
        self.variability.advance(ctx)
        problem = BalanceProblem(ctx.rover, ctx.steer_rad, ctx.omega_radps, ctx.load_N,
                                 ctx.gravity_body_mps2)
        forces = self.variability.apply(forces_per_soil(self.forces, ctx.rover.wheel, ctx.soils))
        change = self.variability.residual_change(self.solver, problem)
        sol = self.solver.solve(problem, forces, residual_change_N=change)
        f = sol.forces
        return SlipSolution(sol.vx_mps, sol.vy_mps, sol.yaw_rate_radps,
                            drawbar_pull_N=f.drawbar_pull_N, lateral_force_N=f.lateral_N,
                            torque_Nm=f.torque_Nm, sinkage_m=f.sinkage_m,
                            traction_lost=sol.traction_lost, residual=sol.residual_N,
                            iterations=sol.iterations)


__all__ = ["EquilibriumConfig", "GroundVariability", "ForceBalanceSlipModel", "ForceFunction",
           "TabulatedForces", "exact_forces"]
