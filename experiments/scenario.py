"""Turn a resolved run configuration into the objects of a run."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from experiments.config import GAINS, ROVER, SOIL, ParamTable, build_params
from sim.actuators import ActuatorConfig
from sim.equilibrium import EquilibriumConfig, ForceBalanceSlipModel, exact_forces
from sim.simulator import InitialPose, Simulator
from sim.slip_model import ScriptedSlipConfig, ScriptedSlipModel, SlipModel
from sim.terrain import PlaneTerrain, Terrain
from slipctl.controllers import Controller, NoControl, SlipCompensationController
from slipctl.errors import ConfigError
from slipctl.params import RoverParams, SoilParams
from slipctl.path import ArcPath, Path, PolylinePath, StraightPath


@dataclass(frozen=True)
class Scenario:
    """The parts of one run, built from its configuration."""

    config: dict[str, Any]
    rover: RoverParams
    soil: SoilParams
    terrain: Terrain
    path: Path
    seed: int

    def rngs(self) -> dict[str, np.random.Generator]:
        """Independent generators for each random part of the run, from the run's seed."""
        names = ("initial", "slip", "sensors", "estimator")
        seqs = np.random.SeedSequence(self.seed).spawn(len(names))
        return {n: np.random.default_rng(s) for n, s in zip(names, seqs, strict=True)}


def build_terrain(cfg: dict[str, Any]) -> Terrain:
    t = cfg["terrain"]
    if t["kind"] == "plane":
        return PlaneTerrain(slope_rad=math.radians(t["slope_deg"]),
                            downhill_rad=math.radians(t["downhill_deg"]))
    raise ConfigError(f"'terrain.kind' = {t['kind']!r} is not supported")


def build_path(cfg: dict[str, Any]) -> Path:
    p = cfg["path"]
    heading = math.radians(p["heading_deg"])
    if p["kind"] == "straight":
        return StraightPath((0.0, 0.0), heading, p["length_m"])
    if p["kind"] == "arc":
        return ArcPath.from_start((0.0, 0.0), heading, float(p["radius_m"]), p["length_m"])
    if p["kind"] == "polyline":
        if not p["points"]:
            raise ConfigError("'path.points' must list at least two [x, y] points for a polyline")
        return PolylinePath(tuple(map(tuple, p["points"])), corner_radius_m=p["corner_radius_m"])
    raise ConfigError(f"'path.kind' = {p['kind']!r} is not supported")


def build_scenario(cfg: dict[str, Any]) -> Scenario:
    rover = build_params(ROVER, cfg["rover"], "rover")
    soil = build_params(SOIL, cfg["soil"], "soil")
    return Scenario(cfg, rover, soil, build_terrain(cfg), build_path(cfg), int(cfg["seed"]))


def build_controller(sc: Scenario) -> Controller:
    c = sc.config["controller"]
    if c["kind"] == "none":
        return NoControl(sc.rover, omega_radps=float(c["omega_radps"]))
    if c["kind"] == "paper":
        gains = build_params(GAINS, c["gains"], "controller.gains")
        return SlipCompensationController(sc.rover, gains, slip_regulation=c["slip_regulation"])
    raise ConfigError(f"'controller.kind' = {c['kind']!r} is not supported")


def build_slip_model(sc: Scenario, rng: np.random.Generator) -> SlipModel:
    s = sc.config["sim"]
    if s["slip_model"] == "scripted":
        conf = build_params(ParamTable(ScriptedSlipConfig), s["scripted"], "sim.scripted")
        return ScriptedSlipModel(conf, rng)
    if s["slip_model"] == "quasi_static":
        eq = build_params(ParamTable(EquilibriumConfig), s["equilibrium"], "sim.equilibrium")
        return ForceBalanceSlipModel(exact_forces, eq)
    raise ConfigError(f"'sim.slip_model' = {s['slip_model']!r} is not supported")


def build_simulator(sc: Scenario, rngs: dict[str, np.random.Generator]) -> Simulator:
    s = sc.config["sim"]
    init = s["initial"]
    rng = rngs["initial"]
    start = sc.path.point_at(0.0)
    lateral = rng.normal(0.0, init["lateral_std_m"]) if init["lateral_std_m"] > 0 else 0.0
    yaw_err = rng.normal(0.0, math.radians(init["yaw_std_deg"])) if init["yaw_std_deg"] > 0 else 0.0
    pose = InitialPose(x_m=start.x_m - lateral * math.sin(start.theta_d_rad),
                       y_m=start.y_m + lateral * math.cos(start.theta_d_rad),
                       yaw_rad=start.theta_d_rad + yaw_err)
    actuators = build_params(ParamTable(ActuatorConfig), s["actuators"], "sim.actuators")
    return Simulator(sc.rover, sc.terrain, sc.soil, build_slip_model(sc, rngs["slip"]),
                     dt_s=s["dt_s"], initial=pose, actuators=actuators)
