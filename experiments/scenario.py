"""Turn a resolved run configuration into the objects of a run."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from experiments.config import GAINS, ROVER, SENSORS, SOIL, ParamTable, build_items, build_params
from sim.actuators import ActuatorConfig
from sim.equilibrium import EquilibriumConfig, ForceBalanceSlipModel
from sim.faults import BiasStep, DropoutWindow, FaultSchedule, SoilChange, StuckWheel
from sim.imprint import ImprintCameraSensor
from sim.sensors import SensorSuite
from sim.simulator import InitialPose, Simulator
from sim.slip_dynamics import DynamicSlipModel, WheelSoilConfig
from sim.slip_model import ScriptedSlipConfig, ScriptedSlipModel, SlipModel
from sim.terrain import (
    HeightMapTerrain,
    PatchedTerrain,
    PlaneTerrain,
    SoilFieldConfig,
    SoilPatch,
    SoilStrengthField,
    Terrain,
)
from slipctl.controllers import Controller, NoControl, SlipCompensationController
from slipctl.errors import ConfigError
from slipctl.force_balance import ExactForces, TabulatedForces, exact_forces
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
        return random_streams(self.seed)


STREAMS = ("initial", "slip", "sensors", "estimator", "terrain", "imprint", "soil_field")


def random_streams(seed: int) -> dict[str, np.random.Generator]:
    """One generator per random part of a run (:data:`STREAMS`), spawned from ``seed``."""
    seqs = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {n: np.random.default_rng(s) for n, s in zip(STREAMS, seqs, strict=True)}


def _soil_table(key: str, default_soil: SoilParams) -> Any:
    """Converter of ``soil`` tables in lists: a preset and/or fields over the run's soil."""
    def convert(field: str, value: Any) -> Any:
        if field == "soil":
            if not isinstance(value, dict):
                raise ConfigError(f"'{key}.soil' must be a table (preset and/or fields)")
            return build_params(SOIL, value, f"{key}.soil", base=default_soil)
        return value
    return convert


def _load_grid(path: str) -> np.ndarray:
    try:
        if path.endswith(".npy"):
            return np.load(path)
        return np.loadtxt(path, delimiter=",")
    except (OSError, ValueError) as exc:
        raise ConfigError(f"'terrain.heightmap_file' = {path!r} cannot be read: {exc}") from None


def build_terrain(cfg: dict[str, Any], rng: np.random.Generator | None = None,
                  soil: SoilParams | None = None) -> Terrain:
    """The terrain of a run: a plane, or a height map (from a file, or the plane with random
    smooth undulations drawn from ``rng``), with soil patches."""
    t = cfg["terrain"]
    slope, downhill = math.radians(t["slope_deg"]), math.radians(t["downhill_deg"])
    base: Terrain
    if t["kind"] == "plane":
        base = PlaneTerrain(slope_rad=slope, downhill_rad=downhill)
    elif t.get("heightmap_file"):
        origin = t.get("origin_xy_m", [0.0, 0.0])
        base = HeightMapTerrain(origin_xy_m=tuple(origin), cell_m=t["cell_m"],
                                heights_m=tuple(map(tuple, _load_grid(t["heightmap_file"])
                                                    .tolist())))
    else:
        ext = t["extent_m"]
        if not (isinstance(ext, list) and len(ext) == 4):
            raise ConfigError(f"'terrain.extent_m' = {ext!r} must be [x_min, x_max, y_min, y_max]")
        plane = HeightMapTerrain.from_plane(slope, downhill, tuple(ext), t["cell_m"])
        amp, lam = t["undulation_m"], t["undulation_wavelength_m"]
        if amp > 0:
            rng = rng or np.random.default_rng(int(cfg["seed"]))
            z = np.asarray(plane.heights_m) + amp * _smooth_field(
                np.asarray(plane.heights_m).shape, lam / t["cell_m"], rng)
            plane = HeightMapTerrain(origin_xy_m=plane.origin_xy_m, cell_m=plane.cell_m,
                                     heights_m=tuple(map(tuple, z.tolist())))
        base = plane
    if soil is None:
        soil = build_params(SOIL, cfg["soil"], "soil")
    patches = build_items(SoilPatch, t["patches"], "terrain.patches",
                          _soil_table("terrain.patches", soil))
    return PatchedTerrain(base=base, patches=patches) if patches else base


def _smooth_field(shape: tuple[int, ...], length_cells: float,
                  rng: np.random.Generator) -> np.ndarray:
    """A zero-mean, unit-std random field with a Gaussian correlation of ``length_cells``."""
    from scipy.ndimage import gaussian_filter

    field = gaussian_filter(rng.standard_normal(shape), sigma=max(length_cells / 2.0, 0.5),
                            mode="wrap")
    return (field - field.mean()) / (field.std() or 1.0)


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
    seed = int(cfg["seed"])
    terrain = build_terrain(cfg, random_streams(seed)["terrain"], soil)
    return Scenario(cfg, rover, soil, terrain, build_path(cfg), seed)


def build_faults(cfg: dict[str, Any], soil: SoilParams) -> FaultSchedule:
    f = cfg["faults"]
    return FaultSchedule(
        dropouts=build_items(DropoutWindow, f["dropouts"], "faults.dropouts"),
        bias_steps=build_items(BiasStep, f["bias_steps"], "faults.bias_steps"),
        stuck_wheels=build_items(StuckWheel, f["stuck_wheels"], "faults.stuck_wheels"),
        soil_changes=build_items(SoilChange, f["soil_changes"], "faults.soil_changes",
                                 _soil_table("faults.soil_changes", soil)))


def build_controller(sc: Scenario) -> Controller:
    c = sc.config["controller"]
    if c["kind"] == "none":
        return NoControl(sc.rover, omega_radps=float(c["omega_radps"]))
    if c["kind"] == "paper":
        gains = build_params(GAINS, c["gains"], "controller.gains")
        return SlipCompensationController(sc.rover, gains, slip_regulation=c["slip_regulation"])
    raise ConfigError(f"'controller.kind' = {c['kind']!r} is not supported")


@dataclass(frozen=True)
class Realism:
    """The realism settings of a run's plant (docs/design.md §8), validated."""

    wheel_soil: WheelSoilConfig
    actuators: ActuatorConfig
    soil_field: SoilFieldConfig


# sim.plant → the base of each realism table (its keys override).
PLANTS: dict[str, tuple[Any, Any, Any]] = {
    "realistic": (WheelSoilConfig.testbed, ActuatorConfig.testbed, SoilFieldConfig.testbed),
    "quasi_static": (WheelSoilConfig.quasi_static, ActuatorConfig.ideal, SoilFieldConfig),
}


def build_realism(cfg: dict[str, Any]) -> Realism:
    """The realism settings of a configuration: the ``sim.plant`` preset with the keys of
    ``sim.wheel_soil``, ``sim.actuators`` and ``terrain.soil_field`` over it.

    Raises :class:`ConfigError` naming the key and its valid range for a bad value (negative
    lengths, lags, limits, …).
    """
    s, t = cfg["sim"], cfg["terrain"]
    plant = s.get("plant", "realistic")
    if plant not in PLANTS:
        raise ConfigError(f"'sim.plant' = {plant!r} is not one of: {', '.join(map(repr, PLANTS))}")
    ws0, act0, field0 = (f() for f in PLANTS[plant])
    field_tbl = dict(t.get("soil_field", {}))
    if "extent_m" not in field_tbl and isinstance(t.get("extent_m"), list):
        field0 = _replace_extent(field0, t["extent_m"])
    return Realism(
        wheel_soil=build_params(ParamTable(WheelSoilConfig), s.get("wheel_soil", {}),
                                "sim.wheel_soil", base=ws0),
        actuators=build_params(ParamTable(ActuatorConfig), s.get("actuators", {}),
                               "sim.actuators", base=act0),
        soil_field=build_params(ParamTable(SoilFieldConfig), field_tbl, "terrain.soil_field",
                                base=field0))


def _replace_extent(field: SoilFieldConfig, extent: list[Any]) -> SoilFieldConfig:
    import dataclasses

    try:
        return dataclasses.replace(field, extent_m=tuple(extent))
    except ConfigError as exc:
        raise ConfigError(f"'terrain.extent_m': {exc}") from None


def build_slip_model(sc: Scenario, rng: np.random.Generator,
                     realism: Realism | None = None) -> SlipModel:
    s = sc.config["sim"]
    if s["slip_model"] == "scripted":
        conf = build_params(ParamTable(ScriptedSlipConfig), s["scripted"], "sim.scripted")
        return ScriptedSlipModel(conf, rng)
    if s["slip_model"] not in ("quasi_static", "exact", "tabulated"):
        raise ConfigError(f"'sim.slip_model' = {s['slip_model']!r} is not supported")
    realism = realism or build_realism(sc.config)
    eq = build_params(ParamTable(EquilibriumConfig), s["equilibrium"], "sim.equilibrium")
    exact = s["slip_model"] in ("quasi_static", "exact")
    ws = realism.wheel_soil
    if ws == WheelSoilConfig.quasi_static() and realism.soil_field.std == 0.0:
        # The quasi-static plant, exactly as before the slip dynamics.
        return ForceBalanceSlipModel(exact_forces if exact else TabulatedForces(), eq, rng)
    needs_modifiers = ws.sinkage_relaxation_m > 0 or realism.soil_field.std > 0
    forces = (ExactForces(ws.contact) if exact else
              TabulatedForces(ws.contact, sensitivities=needs_modifiers,
                              load_scale_N=sc.rover.weight_N / 4.0))
    return DynamicSlipModel(forces, eq, ws, rng)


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
    realism = build_realism(sc.config)
    field = (SoilStrengthField(realism.soil_field, rngs["soil_field"])
             if realism.soil_field.std > 0 else None)
    sensors = None
    if sc.config["sensors"]["enabled"]:
        conf = build_params(SENSORS, sc.config["sensors"]["config"], "sensors.config")
        sensors = SensorSuite(conf, rngs["sensors"])
    imp = sc.config["sensors"]["imprint"]
    camera = None
    if imp["enabled"]:
        camera = ImprintCameraSensor(sc.rover.wheel, rate_hz=imp["rate_hz"],
                                     wheel_index=imp["wheel"] - 1,
                                     camera_tilt_rad=math.radians(imp["camera_tilt_deg"]),
                                     noise_std=imp["noise_std"])
    return Simulator(sc.rover, sc.terrain, sc.soil, build_slip_model(sc, rngs["slip"], realism),
                     dt_s=s["dt_s"], initial=pose, actuators=realism.actuators, sensors=sensors,
                     faults=build_faults(sc.config, sc.soil), imprint_camera=camera,
                     imprint_rng=rngs["imprint"], soil_field=field)
