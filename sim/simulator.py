"""The kinematic, quasi-static slope simulator.

Each step: the actuators move toward the command; the terrain gives the local slope and soil
under each wheel; the wheel loads follow from static equilibrium; the slip model gives the body
twist in the surface plane; the pose is integrated on the terrain along the step's smooth
motion (:mod:`sim.motion`, the same motion the sensors sample); the truth (with slips computed
by the shared kinematics) is recorded. Deterministic for a given generator.

The imprint camera looks at the track a distance ``track_offset_m`` behind the imaged wheel, so
an image taken at t shows the track laid down when the wheel was there: the simulator keeps the
wheel's distance travelled and slips, and renders (and labels as truth) the slip of that moment.
Until the wheel has travelled the offset there is no track under the camera and no image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sim.actuators import ActuatorConfig, Actuators
from sim.attitude import body_axes, gravity_in_body, roll_pitch
from sim.faults import FaultSchedule
from sim.imprint import ImprintCameraSensor, ImprintImage
from sim.motion import integrate_pose
from sim.sensors import TIME_TOL_S, SensorSuite
from sim.slip_model import SlipContext, SlipModel, SlipSolution
from sim.terrain import SoilStrengthField, Terrain
from sim.truth import TruthSample
from slipctl._validate import check_range, keep_in_range
from slipctl.kinematics import rover_wheel_offsets, wheel_slips, wheel_velocities, wrap_angle
from slipctl.loads import static_wheel_loads_checked
from slipctl.messages import IMPRINT, Measurement
from slipctl.params import RoverParams, SoilParams
from slipctl.types import SlipState, VehicleState, WheelCommand


@dataclass(frozen=True, slots=True, kw_only=True)
class InitialPose:
    """Initial pose [m, m, rad]; the rover starts at rest with straight wheels."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad"):
            keep_in_range(self, "InitialPose", name)


class Simulator:
    """A rover on a terrain, driven by wheel commands.

    Parameters
    ----------
    rover
        Rover parameters.
    terrain
        The terrain (plane or height map, with soil patches).
    soil
        Default soil where the terrain names none.
    slip_model
        How the body moves for given commands (:mod:`sim.slip_model`).
    dt_s
        Integration step [s].
    initial
        Initial pose.
    actuators
        Actuator dynamics.
    sensors
        The sensors sampled after every step (``None``: no measurements).
    faults
        Faults to inject: stuck wheels, soil changes, sensor dropouts and bias steps.
    imprint_camera
        A camera imaging one wheel's track (``None``: no images).
    imprint_rng
        Generator for the images' noise (required with ``imprint_camera``).
    soil_field
        A soil-strength field over the terrain (``None``: uniform strength); the slip model
        receives the strength under each wheel.
    actuator_rng
        Generator of the actuators' fixed errors (steering zero offsets), if any.

    After each :meth:`step`, :attr:`truth` holds the new ground truth, :attr:`measurements` the
    sensor samples of the step (faults applied; after construction, the samples at t = 0) and
    :attr:`images` the imprint images taken in it (a dropout window of sensor ``"imprint"``
    suppresses them).

    :attr:`t_s` is the simulated time [s], the number of steps times ``dt_s`` (a running sum
    would drift below the step's nominal time). Faults act from the step that starts at their
    start time: stuck wheels and soil changes are looked up at the step's start, imprint
    dropouts at the capture time, each within :data:`sim.sensors.TIME_TOL_S` as the sensors'
    clocks are (docs/design.md §8.8).
    """

    def __init__(self, rover: RoverParams, terrain: Terrain, soil: SoilParams,
                 slip_model: SlipModel, *, dt_s: float = 0.1,
                 initial: InitialPose | None = None,
                 actuators: ActuatorConfig | None = None,
                 sensors: SensorSuite | None = None,
                 faults: FaultSchedule | None = None,
                 imprint_camera: ImprintCameraSensor | None = None,
                 imprint_rng: np.random.Generator | None = None,
                 soil_field: SoilStrengthField | None = None,
                 actuator_rng: np.random.Generator | None = None) -> None:
        self.rover = rover
        self.terrain = terrain
        self.soil = soil
        self.slip_model = slip_model
        self.dt_s = check_range("Simulator", "dt_s", dt_s, 0.0, 1.0, lo_open=True)
        self._offsets = rover_wheel_offsets(rover)
        self._actuators = Actuators(rover, actuators, rng=actuator_rng)
        self.soil_field = soil_field
        self.sensors = sensors
        self.faults = faults or FaultSchedule()
        self.measurements: list[Measurement] = []
        if imprint_camera is not None and imprint_rng is None:
            raise ValueError("Simulator: an imprint camera needs imprint_rng")
        self.imprint_camera = imprint_camera
        self._imprint_rng = imprint_rng
        self.images: list[ImprintImage] = []
        # The imaged wheel's track: (time, distance travelled, slip, slip angle, sinkage).
        self._track: list[tuple[float, float, float, float, float]] = []
        self._track_m = 0.0
        init = initial or InitialPose()
        self._steps = 0
        self.t_s = 0.0
        self._x, self._y, self._yaw = init.x_m, init.y_m, init.yaw_rad
        self._previous: SlipSolution | None = None
        self._twist = (0.0, 0.0, 0.0)
        self._frame_key: tuple[float, float, float] | None = None
        _, g0 = self._frame()
        loads0, tipped0 = static_wheel_loads_checked(rover, g0)
        # At rest with the wheels stopped: no wheel forces or torques (sinkage unknown). The
        # wheels point where the servos hold them, their zero errors off straight ahead
        # (docs/design.md §8.6: the truth keeps the actual steering angles).
        rest = SlipSolution(0.0, 0.0, 0.0, drawbar_pull_N=np.zeros(4),
                            lateral_force_N=np.zeros(4), torque_Nm=np.zeros(4))
        self.truth = self._record(rest, *self._frame(), self._actuators.steer_rad.copy(),
                                  np.zeros(4), (0.0, 0.0), loads0, tipped0)
        # The sensors start with the simulation: their samples at t = 0.
        if self.sensors is not None:
            self.measurements = self.faults.filter(self.sensors.sample(self.truth))

    # --- what a controller or estimator may read (truth) -------------------------------------

    @property
    def vehicle_state(self) -> VehicleState:
        """The true pose and twist."""
        t = self.truth
        return VehicleState(t.x_m, t.y_m, t.yaw_rad, t.vx_mps, t.vy_mps, t.yaw_rate_radps)

    @property
    def slip_state(self) -> SlipState:
        """The true slips."""
        t = self.truth
        return SlipState(t.slip_ratio, t.slip_angle_rad, t.vehicle_slip_angle_rad)

    @property
    def steer_zero_rad(self) -> np.ndarray:
        """The true steering zero errors of the four servos (drawn once per run) [rad]."""
        return self._actuators.offset_rad.copy()

    # --- stepping -------------------------------------------------------------------------

    def _frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Body axes and gravity in the body frame at the current pose (cached per pose)."""
        key = (self._x, self._y, self._yaw)
        if self._frame_key != key:
            gx, gy = self.terrain.gradient(self._x, self._y)
            self._grad = (float(gx), float(gy))
            r = body_axes(self._yaw, *self._grad)
            self._frame_val = (r, gravity_in_body(r, self.rover.gravity_mps2))
            self._frame_key = key
        return self._frame_val

    def _wheel_world_xy(self, r: np.ndarray) -> np.ndarray:
        return np.array([self._x, self._y]) + self._offsets @ r[:2, :2].T

    def _soils(self, r: np.ndarray) -> tuple[SoilParams, ...]:
        override = self.faults.soil_override(self.t_s + TIME_TOL_S)
        if override is not None:
            return (override,) * 4
        return tuple(self.terrain.soil_at(float(px), float(py)) or self.soil
                     for px, py in self._wheel_world_xy(r))

    def _strength(self, r: np.ndarray) -> np.ndarray | None:
        if self.soil_field is None:
            return None
        f = self.soil_field
        return np.array([f.strength_at(float(px), float(py)) for px, py in self._wheel_world_xy(r)])

    def step(self, command: WheelCommand, stuck: np.ndarray | None = None) -> TruthSample:
        """Advance by one step ``dt_s`` under ``command``; returns the new truth sample."""
        dt = self.dt_s
        stuck_now = self.faults.stuck_mask(self.t_s + TIME_TOL_S)
        if stuck is not None:
            stuck_now = stuck_now | np.asarray(stuck, bool)
        steer, omega = self._actuators.update(command, dt, stuck_now)
        r, g_body = self._frame()
        loads, tipped = static_wheel_loads_checked(self.rover, g_body)
        ctx = SlipContext(self.rover, steer, omega, g_body, loads, self._soils(r), dt,
                          self._previous, strength=self._strength(r),
                          torque_limits=(self._actuators.torque_limits
                                         if self._actuators.torque_limited else None))
        sol = self.slip_model.solve(ctx)
        self._previous = sol
        if sol.omega_radps is not None:
            # A torque-limited wheel turned slower than its velocity loop aimed.
            omega = np.asarray(sol.omega_radps, float).copy()
            self._actuators.set_actual_rates(omega)
        vx, vy, w = sol.vx_mps, sol.vy_mps, sol.yaw_rate_radps
        # Pose at the end of the step's smooth motion from the last twist to this one
        # (sim.motion): the sensors sample the same motion.
        t0 = self.truth
        x1, y1, yaw1 = integrate_pose(self._x, self._y, self._yaw, t0.roll_rad, t0.pitch_rad,
                                      self._twist, (vx, vy, w), dt)
        self._advance_track(self._twist, (vx, vy, w), dt)
        self._x, self._y = x1, y1
        self._yaw = float(wrap_angle(yaw1))
        self._steps += 1
        self.t_s = self._steps * dt
        # The motion's acceleration a = v̇ + ω × v at the step's end, where v̇ = 0.
        accel = (-w * vy, w * vx)
        self._twist = (vx, vy, w)
        r_new, g_new = self._frame()
        self.truth = self._record(sol, r_new, g_new, steer, omega, accel, loads, tipped)
        if self.sensors is not None:
            self.measurements = self.faults.filter(self.sensors.sample(self.truth))
        self.images = self._capture()
        return self.truth

    def _advance_track(self, twist0: tuple[float, float, float],
                       twist1: tuple[float, float, float], dt: float) -> None:
        """Add the imaged wheel's distance over the step (mean of the end speeds)."""
        cam = self.imprint_camera
        if cam is None:
            return
        i = cam.wheel_index
        speeds = []
        for v in (twist0, twist1):
            bx, by = wheel_velocities(v[0], v[1], v[2], self._offsets)
            speeds.append(math.hypot(float(bx[i]), float(by[i])))
        self._track_m += 0.5 * (speeds[0] + speeds[1]) * dt

    def _remember_track(self) -> None:
        cam, t = self.imprint_camera, self.truth
        if cam is None:
            return
        i = cam.wheel_index
        sink = float(t.sinkage_m[i])
        self._track.append((t.t_s, self._track_m, float(t.slip_ratio[i]),
                            float(t.slip_angle_rad[i]), sink))
        # Keep what the camera can still see (and one entry before it).
        reach = self._track_m - cam.track_offset_m
        k = 0
        while k + 2 < len(self._track) and self._track[k + 1][1] < reach:
            k += 1
        if k:
            del self._track[:k]

    def _track_at(self, distance_m: float) -> tuple[float, float, float, float] | None:
        """(time, slip, slip angle, sinkage) when the wheel had travelled ``distance_m``."""
        tr = self._track
        if not tr or distance_m < tr[0][1] - 1e-12:
            return None
        for a, b in zip(tr, tr[1:], strict=False):
            if a[1] <= distance_m <= b[1]:
                f = 0.0 if b[1] <= a[1] else (distance_m - a[1]) / (b[1] - a[1])
                return tuple(pa + f * (pb - pa) for pa, pb in  # type: ignore[return-value]
                             zip((a[0], a[2], a[3], a[4]), (b[0], b[2], b[3], b[4]), strict=True))
        last = tr[-1]
        return (last[0], last[2], last[3], last[4]) if distance_m <= last[1] + 1e-12 else None

    def _capture(self) -> list[ImprintImage]:
        cam, t = self.imprint_camera, self.truth
        if cam is None or self._imprint_rng is None:
            return []
        self._remember_track()
        if self._track_m < cam.track_offset_m:
            return []  # no track under the camera yet
        seen = self._track_at(self._track_m - cam.track_offset_m)
        if seen is None:
            return []
        laid_t, slip, beta, sink = seen
        shot = cam.maybe_capture(t.t_s, slip, beta, sink if math.isfinite(sink) else None,
                                 self._imprint_rng)
        # The camera keeps its schedule through a dropout; the images taken then are lost.
        if shot is None or self.faults.sensor_dropped(IMPRINT, t.t_s + TIME_TOL_S):
            return []
        return [replace(shot, laid_t_s=laid_t)]

    def _record(self, sol: SlipSolution, r: np.ndarray, g_body: np.ndarray, steer: np.ndarray,
                omega: np.ndarray, accel: tuple[float, float], loads: np.ndarray,
                tipped: bool) -> TruthSample:
        s, beta, beta0 = wheel_slips(sol.vx_mps, sol.vy_mps, sol.yaw_rate_radps, steer, omega,
                                     self._offsets, self.rover.wheel.shearing_radius_m)
        roll, pitch = roll_pitch(r)
        return TruthSample(
            t_s=self.t_s, x_m=self._x, y_m=self._y,
            z_m=float(self.terrain.height(self._x, self._y)), yaw_rad=self._yaw,
            roll_rad=roll, pitch_rad=pitch, vx_mps=sol.vx_mps, vy_mps=sol.vy_mps,
            yaw_rate_radps=sol.yaw_rate_radps, ax_mps2=float(accel[0]), ay_mps2=float(accel[1]),
            gravity_body_mps2=g_body, steer_rad=steer, omega_radps=omega,
            slip_ratio=np.asarray(s, float), slip_angle_rad=np.asarray(beta, float),
            vehicle_slip_angle_rad=float(beta0), load_N=loads,
            drawbar_pull_N=sol.drawbar_pull_N, lateral_force_N=sol.lateral_force_N,
            torque_Nm=sol.torque_Nm, sinkage_m=sol.sinkage_m, traction_lost=sol.traction_lost,
            tipped=tipped)

