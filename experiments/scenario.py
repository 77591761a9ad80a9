"""Turn a resolved run configuration into the objects of a run.

:func:`build_run` builds every object of a run (scenario, random streams, simulator,
controller) without stepping anything; :func:`experiments.episode.run_episode` runs what it
builds, and :func:`check_config` calls it to validate a configuration before any run of a batch
starts. So every key the builders read is checked up front, including keys added later, as
long as the builders stay cheap: build parameter objects, defer anything slow (force-map tables,
solvers) to first use or cache it per process.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimation.base import Estimator
from estimation.ekf import EkfConfig, SlipEKF
from estimation.mocap import MocapConfig, MocapEstimator
from experiments.config import (
    EKF,
    ESTIMATOR_KINDS,
    GAINS,
    NMPC,
    ROVER,
    SENSORS,
    SOIL,
    ParamTable,
    build_items,
    build_params,
    build_supervisor_limits,
)
from experiments.truth import TruthEstimator
from sim.actuators import ActuatorConfig
from sim.equilibrium import EquilibriumConfig, ForceBalanceSlipModel
from sim.faults import BiasStep, DropoutWindow, FaultSchedule, SoilChange, StuckWheel
from sim.imprint import ImprintCameraSensor
from sim.sensors import (
    ImuConfig,
    MotorTorqueConfig,
    PoseFixConfig,
    SensorSuite,
    SensorSuiteConfig,
    SteeringEncoderConfig,
    WheelEncoderConfig,
)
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
from slipctl.controllers import (
    Controller,
    NMPCController,
    NoControl,
    SafetySupervisor,
    SlipCompensationController,
)
from slipctl.controllers.nmpc_options import NMPCOptions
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


STREAMS = ("initial", "slip", "sensors", "estimator", "terrain", "imprint", "soil_field",
           "actuators")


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
    """The height grid of a file, read once per process while the file is unchanged."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ConfigError(f"'terrain.heightmap_file' = {path!r} cannot be read: "
                          f"{exc.strerror or exc}") from None
    return _read_grid(path, st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _read_grid(path: str, mtime_ns: int, size: int) -> np.ndarray:
    try:
        if path.endswith(".npy"):
            z = np.load(path, allow_pickle=False)
        else:
            z = np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"'terrain.heightmap_file' = {path!r} cannot be read: {exc}") from None
    z = np.asarray(z, dtype=float)
    z.setflags(write=False)
    return z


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


@dataclass(frozen=True)
class RunParts:
    """Everything a run needs, built and not yet stepped."""

    scenario: Scenario
    rngs: dict[str, np.random.Generator]
    simulator: Simulator
    controller: Controller
    estimator: Estimator


#: Relative tolerance of a period that must be a whole number of simulator steps.
STEP_MULTIPLE_RTOL = 1e-9


def whole_steps(cfg: dict[str, Any], key: str, value: float, least: int) -> int:
    """A period in simulator steps of the run's ``sim.dt_s``.

    Parameters
    ----------
    cfg
        The resolved run configuration (its ``sim.dt_s`` is the step).
    key
        The period's name in the configuration, for the message (e.g. ``"control_period_s"``).
    value
        The period [s].
    least
        The fewest steps allowed.

    Returns
    -------
    int
        ``value / sim.dt_s``.

    Raises
    ------
    ConfigError
        Naming ``key`` and ``sim.dt_s``, unless ``value`` is a whole multiple (within
        :data:`STEP_MULTIPLE_RTOL`) of at least ``least`` steps.
    """
    dt = float(cfg["sim"]["dt_s"])
    n = round(float(value) / dt)
    if n < least or not math.isclose(float(value), n * dt, rel_tol=STEP_MULTIPLE_RTOL):
        bound = f" (>= {least})" if least else ""
        raise ConfigError(f"'{key}' = {value!r} must be a whole multiple{bound} of 'sim.dt_s' = "
                          f"{cfg['sim']['dt_s']!r}")
    return n


def control_steps(cfg: dict[str, Any]) -> int:
    """Simulator steps per control period: ``control_period_s`` must be a whole multiple
    (>= 1) of ``sim.dt_s`` (docs/design.md §11.2), else :class:`ConfigError`."""
    return whole_steps(cfg, "control_period_s", cfg["control_period_s"], 1)


def calibration_steps(cfg: dict[str, Any]) -> int:
    """Simulator steps of the standstill before the traverse: ``estimator.calibration_s`` must
    be a whole multiple (0 included) of ``sim.dt_s`` (docs/design.md §11.2), else
    :class:`ConfigError`."""
    return whole_steps(cfg, "estimator.calibration_s", cfg["estimator"]["calibration_s"], 0)


def build_run(cfg: dict[str, Any]) -> RunParts:
    """Build the objects of one run from its resolved configuration (nothing is stepped).

    The control period and the calibration are checked to be whole numbers of simulator steps
    first (:func:`control_steps`, :func:`calibration_steps`).
    """
    control_steps(cfg)
    calibration_steps(cfg)
    sc = build_scenario(cfg)
    rngs = sc.rngs()
    sim = build_simulator(sc, rngs)
    return RunParts(sc, rngs, sim, build_controller(sc), build_estimator(sc, sim))


def check_config(cfg: dict[str, Any]) -> None:
    """Raise :class:`ConfigError` (naming the key and its valid range) if the run described by
    ``cfg`` cannot be built; builds the run's objects with :func:`build_run` and drops them."""
    build_run(cfg)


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
    """The run's controller (``controller.kind``), inside the safety supervisor when
    ``controller.supervisor.enabled`` (docs/design.md §14)."""
    c = sc.config["controller"]
    inner: Controller
    if c["kind"] == "none":
        inner = NoControl(sc.rover, omega_radps=float(c["omega_radps"]))
    elif c["kind"] == "paper":
        gains = build_params(GAINS, c["gains"], "controller.gains")
        inner = SlipCompensationController(sc.rover, gains, slip_regulation=c["slip_regulation"],
                                           slip_angles=c["slip_angles"])
    elif c["kind"] == "nmpc":
        inner = NMPCController(sc.rover, build_nmpc_options(sc.config))
    else:
        raise ConfigError(f"'controller.kind' = {c['kind']!r} is not supported")
    sup = c.get("supervisor", {})
    if sup.get("enabled", False):
        return SafetySupervisor(inner, build_supervisor_limits(sup))
    return inner


def build_nmpc_options(cfg: dict[str, Any]) -> NMPCOptions:
    """The NMPC's options from ``controller.nmpc``.

    Its stage length defaults to the control period, its fallback law to the paper's law with
    ``controller.gains``, and the slope it assumes when the state has no attitude to the
    terrain's (standing for the rover's inclinometers); its soil and wheel are its own.
    """
    c = cfg["controller"]
    gains = build_params(GAINS, c["gains"], "controller.gains")
    t = cfg["terrain"]
    base = NMPCOptions(dt_s=float(cfg["control_period_s"]), fallback_gains=gains,
                       slope_deg=float(t["slope_deg"]), downhill_deg=float(t["downhill_deg"]))
    return build_params(NMPC, c.get("nmpc", {}), "controller.nmpc", base=base)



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
    if exact:
        return DynamicSlipModel(ExactForces(ws.contact), eq, ws, rng)
    tab = TabulatedForces(ws.contact, sensitivities=needs_modifiers,
                          load_scale_N=sc.rover.weight_N / 4.0)
    # The table is built on first use, once per process (shared_force_map), not here: a batch
    # validates every run by building it (check_config), and a sweep over soils would build
    # every soil's table one after the other before the first run.
    return DynamicSlipModel(tab, eq, ws, rng)


def build_mocap_config(sc: Scenario) -> MocapConfig:
    """The overhead camera of the ``mocap`` estimator (``estimator.mocap.*``)."""
    conf: MocapConfig = build_params(ParamTable(MocapConfig), sc.config["estimator"]["mocap"],
                                     "estimator.mocap")
    return conf


def build_sensor_config(sc: Scenario) -> SensorSuiteConfig | None:
    """The simulated sensors of a run, or ``None`` when nothing needs them.

    Sensors are sampled when ``sensors.enabled`` (which also stores them in the run's
    measurements table) or when the estimator is not ``truth``. With ``estimator.kind = mocap``
    the pose fix *is* the mocap camera, configured by ``estimator.mocap.*`` (a pose fix enabled
    under ``sensors.config`` as well is an error), and the other sensors are off unless
    ``sensors.enabled``. Otherwise the pose fix is as ``sensors.config.pose_fix`` says (off by
    default: the EKF then gets no absolute pose).
    """
    kind = sc.config["estimator"]["kind"]
    store = sc.config["sensors"]["enabled"]
    if not store and kind == "truth":
        return None
    conf: SensorSuiteConfig = build_params(SENSORS, sc.config["sensors"]["config"],
                                           "sensors.config")
    if kind == "mocap":
        if conf.pose_fix.enabled:
            raise ConfigError("'sensors.config.pose_fix.enabled' = true with estimator.kind = "
                              "'mocap': the mocap camera is the pose fix; configure it under "
                              "'estimator.mocap'")
        cam = build_mocap_config(sc)
        pose = PoseFixConfig(enabled=True, rate_hz=cam.rate_hz,
                             position_noise_std_m=cam.position_noise_std_m,
                             yaw_noise_std_rad=cam.yaw_noise_std_rad,
                             calibration_error_std_m=cam.calibration_error_std_m,
                             calibration_length_m=cam.calibration_length_m)
        if store:
            return dataclasses.replace(conf, pose_fix=pose)
        # The paper's rover integrated a gyro for its heading [I Sec. IV-A].
        imu = conf.imu if cam.heading == "gyro" else ImuConfig(enabled=False)
        return SensorSuiteConfig(imu=imu,
                                 wheel_encoders=WheelEncoderConfig(enabled=False),
                                 steering_encoders=SteeringEncoderConfig(enabled=False),
                                 motor_torque=MotorTorqueConfig(enabled=False), pose_fix=pose)
    return conf


def build_estimator(sc: Scenario, sim: Any = None) -> Estimator:
    """The estimator of ``estimator.kind`` (``truth`` reads ``sim``, the others messages)."""
    kind = sc.config["estimator"]["kind"]
    if kind == "truth":
        return TruthEstimator(sim)
    if kind == "mocap":
        return MocapEstimator(sc.rover, build_mocap_config(sc))
    if kind == "ekf":
        conf: EkfConfig = build_params(EKF, sc.config["estimator"]["ekf"], "estimator.ekf")
        # The estimator's own rover and soil: the simulator's, perturbed by one draw per run
        # (a child of the estimator stream, so the start-pose survey error stays independent).
        rng = random_streams(sc.seed)["estimator"].spawn(1)[0]
        rover, soil = conf.perturbation.apply(sc.rover, sc.soil, rng)
        return SlipEKF(rover, soil, conf)
    raise ConfigError(f"'estimator.kind' = {kind!r} is not one of: "
                      f"{', '.join(map(repr, ESTIMATOR_KINDS))}")


def imprint_track_offset(imprint: Mapping[str, Any]) -> float | None:
    """The imprint camera's track offset of a ``sensors.imprint`` table [m].

    ``None`` for ``"nearest"``: :class:`sim.imprint.ImprintCameraSensor` then takes the nearest
    stretch of track a camera looking straight down sees (docs/design.md §8.8).
    """
    offset = imprint["track_offset_m"]
    return None if offset == "nearest" else float(offset)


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
    conf = build_sensor_config(sc)
    sensors = None if conf is None else SensorSuite(conf, rngs["sensors"])
    imp = sc.config["sensors"]["imprint"]
    camera = None
    if imp["enabled"]:
        camera = ImprintCameraSensor(sc.rover.wheel, rate_hz=imp["rate_hz"],
                                     wheel_index=imp["wheel"] - 1,
                                     track_offset_m=imprint_track_offset(imp),
                                     camera_tilt_rad=math.radians(imp["camera_tilt_deg"]),
                                     noise_std=imp["noise_std"])
    return Simulator(sc.rover, sc.terrain, sc.soil, build_slip_model(sc, rngs["slip"], realism),
                     dt_s=s["dt_s"], initial=pose, actuators=realism.actuators, sensors=sensors,
                     faults=build_faults(sc.config, sc.soil), imprint_camera=camera,
                     imprint_rng=rngs["imprint"], soil_field=field,
                     actuator_rng=rngs["actuators"])
