"""``slipctl ros-sim``: the simulator on the node's topics, so the whole loop runs over ROS.

The bridge builds the run of a configuration as ``slipctl run`` does (scenario, simulator with
its sensors, the surveyed start pose), publishes

- the sensors of every simulator step on ``imu``, ``joint_states``, ``pose_fix``,
  ``visual_odometry`` and ``imprint/image``, stamped with their sample times (a sensor the
  run has off publishes nothing),
- the path on ``path`` (every second) and the surveyed start pose on ``initialpose``,
- the true pose (roll and pitch included) on ``sim/truth`` and the command applied over each
  step on ``sim/applied_command`` (for comparison only; a node does not read them),
- the simulated time on ``/clock`` (ROS time = ``t0_s`` + simulator time),

and applies the commands it receives on ``steering_controller/commands`` and
``wheel_controller/commands``. It is the clock, so the node runs with ``use_sim_time``.

Two ways of keeping time:

- **real time** (default): a step every ``dt / rate`` seconds of wall time; the latest command
  is applied, and a stop if none came for ``command_timeout_s`` of sim time (a rover's command
  watchdog);
- **lockstep**: the bridge advances ``/clock`` one step at a time and, at each of the node's
  ticks, waits until the node has published its estimate for that instant (``odom`` stamped at
  it) and, at each control instant, both commands; the run's end too, when it is one of the
  node's ticks, so the bridge leaves only after the node has run its last tick. The run is
  then as fast as the node computes and does not depend on the machine's load; it is the mode
  the tests use.

Start-up: the bridge waits for the node (its subscriptions matched), publishes the start pose
stamped ``t0_s``, the instant of the first samples (a run in process resets its estimator at
t = 0 and steps it with those samples, so any earlier stamp adds a prediction the run does not
have), waits for the node's ``odom`` echo of it, then starts the clock at ``t0_s``. With the
node's tick timer started at ROS time 0, ``t0_s`` a whole number of tick periods puts the
node's ticks on the simulator's steps (docs/integration.md, "Timing").
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Imu, JointState
from std_msgs.msg import Float64MultiArray

from sim.truth import TruthSample
from slipctl.errors import ConfigError
from slipctl.messages import (
    ACCEL,
    GYRO,
    MOTOR_TORQUE,
    POSE_FIX,
    STEERING_ENCODERS,
    VISUAL_ODOMETRY,
    WHEEL_ENCODERS,
    ImageFrame,
)
from slipctl.types import VehicleState, WheelCommand
from slipctl_ros import convert
from slipctl_ros.node import INITIAL_POSE
from slipctl_ros.settings import (
    IMPRINT_IMAGE,
    IMU,
    JOINT_STATES,
    ODOM,
    PATH,
    STEERING_COMMANDS,
    WHEEL_COMMANDS,
    NodeConfig,
)
from slipctl_ros.settings import POSE_FIX as POSE_FIX_TOPIC
from slipctl_ros.settings import VISUAL_ODOMETRY as VISUAL_ODOMETRY_TOPIC

TRUTH = "sim/truth"
#: The command applied over each simulator step (δ1..δ4, ω1..ω4), stamped at the step's start.
APPLIED, APPLIED_LABEL = "sim/applied_command", "steer1..4_rad,omega1..4_radps"
QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


def truth_odom(truth: TruthSample, t_ns: int, world_frame: str, base_frame: str) -> Odometry:
    """A truth sample as ``nav_msgs/Odometry`` (``sim/truth``): the true pose with its roll
    and pitch, and the body twist, in the conventions of :func:`convert.odom_out`."""
    t = truth
    state = VehicleState(t.x_m, t.y_m, t.yaw_rad, t.vx_mps, t.vy_mps, t.yaw_rate_radps,
                         roll_rad=t.roll_rad, pitch_rad=t.pitch_rad)
    return convert.odom_out(state, t_ns, world_frame, base_frame)


class LockstepTimeout(RuntimeError):
    """The node did not answer within the lockstep timeout."""


@dataclass
class BridgeResult:
    """A finished run over ROS: the truth's time series and its path metrics."""

    timeseries: dict[str, np.ndarray]
    metrics: dict[str, float]
    steps: int
    commands_received: int
    wall_s: float
    recorded: dict[str, int] = field(default_factory=dict)


class SimBridge(Node):
    """The simulator as a ROS node (module docstring).

    Parameters
    ----------
    cfg
        The loaded configuration (the run's keys and the ``[ros]`` table the node uses, for
        joint names, frames and the node's tick period).
    lockstep
        Wait for the node at each of its ticks instead of running in real time.
    rate
        Real-time mode: speed against wall time.
    record
        Directory of a new rosbag2 of everything the bridge publishes.
    t0_s
        ROS time of the simulator's t = 0 [s].
    timeout_s
        Wall time to wait for the node at start and, in lockstep, for each answer [s].
    command_timeout_s
        Real-time mode: sim time after the last command at which the wheels stop [s].

    Raises
    ------
    ConfigError
        Before anything is built, if ``control_period_s`` is not a whole multiple (>= 1) of
        ``sim.dt_s`` (as a run in process refuses it) or, in lockstep, if
        ``ros.estimator_period_s`` is not; the message names the key and ``sim.dt_s``.
    """

    def __init__(self, cfg: NodeConfig, *, lockstep: bool = False, rate: float = 1.0,
                 record: str | Path | None = None, t0_s: float = 1.0, timeout_s: float = 30.0,
                 command_timeout_s: float = 1.0, **node_kwargs: Any) -> None:
        from experiments.episode import _initial_estimate
        from experiments.scenario import build_scenario, build_simulator, control_steps, whole_steps

        run = cfg.run
        # Checked before anything is built, with the check of a run in process.
        steps_per_control = control_steps(run)
        # In lockstep the bridge waits for the node at each of its ticks, so a tick must be a
        # whole number of steps. In real time the bridge steps on without counting ticks, and
        # the node's timer fires at the steps that reach its instants.
        steps_per_tick = (whole_steps(run, "ros.estimator_period_s", cfg.ros.estimator_period_s,
                                      1) if lockstep else None)
        super().__init__("slipctl_sim", **node_kwargs)
        self.cfg, self.ros = cfg, cfg.ros
        self.sc = build_scenario(run)
        rngs = self.sc.rngs()
        self.sim = build_simulator(self.sc, rngs)
        self.initial: VehicleState = _initial_estimate(self.sim, self.sc, rngs["estimator"])
        self.lockstep, self.rate = lockstep, float(rate)
        self.timeout_s, self.command_timeout_s = float(timeout_s), float(command_timeout_s)
        self.dt_ns = round(self.sim.dt_s * 1e9)
        #: Simulator steps per node tick in lockstep; None in real time.
        self.steps_per_tick: int | None = steps_per_tick
        #: Simulator steps per control period.
        self.steps_per_control = steps_per_control
        period_ns = round(cfg.ros.estimator_period_s * 1e9)
        self.t0_ns = max(1, round(t0_s * 1e9 / period_ns)) * period_ns
        self.recorder = None
        if record is not None:
            from slipctl_ros.bag import BagRecorder

            self.recorder = BagRecorder(record)
        self.pub = {
            IMU: self.create_publisher(Imu, IMU, QOS),
            JOINT_STATES: self.create_publisher(JointState, JOINT_STATES, QOS),
            POSE_FIX_TOPIC: self.create_publisher(Odometry, POSE_FIX_TOPIC, QOS),
            VISUAL_ODOMETRY_TOPIC: self.create_publisher(TwistStamped, VISUAL_ODOMETRY_TOPIC, QOS),
            IMPRINT_IMAGE: self.create_publisher(Image, IMPRINT_IMAGE, QOS),
            PATH: self.create_publisher(PathMsg, PATH, QOS),
            INITIAL_POSE: self.create_publisher(type(convert.initial_pose_out(
                self.initial, 0, "x")), INITIAL_POSE, QOS),
            TRUTH: self.create_publisher(Odometry, TRUTH, QOS),
            APPLIED: self.create_publisher(Float64MultiArray, APPLIED, QOS),
            "/clock": self.create_publisher(Clock, "/clock", QOS),
        }
        self._steer: Any = None
        self._wheel: Any = None
        self.n_steer = self.n_wheel = 0
        self._cmd_t_ns = -1
        self._odom_ns = -1
        self.create_subscription(Float64MultiArray, STEERING_COMMANDS, self._on_steer, QOS)
        self.create_subscription(Float64MultiArray, WHEEL_COMMANDS, self._on_wheel, QOS)
        self.create_subscription(Odometry, ODOM, self._on_odom, QOS)
        self.command = WheelCommand.stop()
        self.now_ns = 0

    # --- callbacks ---------------------------------------------------------------------

    def _on_steer(self, msg: Float64MultiArray) -> None:
        self._steer, self.n_steer = msg, self.n_steer + 1
        self._update_command()

    def _on_wheel(self, msg: Float64MultiArray) -> None:
        self._wheel, self.n_wheel = msg, self.n_wheel + 1
        self._update_command()

    def _update_command(self) -> None:
        if self._steer is None or self._wheel is None:
            return
        cmd = convert.commands_in(self._steer, self._wheel)
        if cmd is not None:
            signs_s, signs_w = np.asarray(self.ros.steer_signs), np.asarray(self.ros.wheel_signs)
            self.command = WheelCommand(np.asarray(cmd.steer_rad) * signs_s,
                                        np.asarray(cmd.omega_radps) * signs_w)
            self._cmd_t_ns = self.now_ns

    def _on_odom(self, msg: Odometry) -> None:
        self._odom_ns = max(self._odom_ns, convert.stamp_ns(msg.header.stamp))

    # --- publishing ----------------------------------------------------------------------

    def _publish(self, topic: str, msg: Any, t_ns: int) -> None:
        self.pub[topic].publish(msg)
        if self.recorder is not None:
            self.recorder.write(self.pub[topic].topic_name, msg, t_ns)

    def _publish_clock(self, t_ns: int) -> None:
        self.now_ns = t_ns
        self._publish("/clock", Clock(clock=convert.time_msg(t_ns)), t_ns)

    def _publish_step(self) -> None:
        ros, t0 = self.ros, self.t0_ns
        by_time: dict[int, dict[str, Any]] = defaultdict(dict)
        for m in self.sim.measurements:
            by_time[t0 + round(m.t_s * 1e9)][m.sensor] = m
        for t_ns in sorted(by_time):
            group = by_time[t_ns]
            if GYRO in group or ACCEL in group:
                self._publish(IMU, convert.imu_out(group.get(GYRO), group.get(ACCEL), t_ns,
                                                   ros.base_frame), t_ns)
            joints = [group[k] for k in (STEERING_ENCODERS, WHEEL_ENCODERS, MOTOR_TORQUE)
                      if k in group]
            for js in convert.joint_states_out(joints, t_ns, ros.steer_joints, ros.wheel_joints,
                                               ros.steer_signs, ros.wheel_signs):
                self._publish(JOINT_STATES, js, t_ns)
            if POSE_FIX in group:
                self._publish(POSE_FIX_TOPIC, convert.pose_fix_out(
                    group[POSE_FIX], t_ns, ros.world_frame, ros.base_frame), t_ns)
            if VISUAL_ODOMETRY in group:
                self._publish(VISUAL_ODOMETRY_TOPIC, convert.visual_odometry_out(
                    group[VISUAL_ODOMETRY], t_ns, ros.base_frame), t_ns)
        for shot in self.sim.images:
            t_shot = float(shot.t_s if shot.t_s is not None else self.sim.truth.t_s)
            t_ns = t0 + round(t_shot * 1e9)
            frame = ImageFrame(t_shot, int(shot.wheel_index or 0), shot.image, shot.camera)
            self._publish(IMPRINT_IMAGE, convert.image_out(frame, t_ns), t_ns)
        t = self.sim.truth
        t_ns = t0 + round(t.t_s * 1e9)
        self._publish(TRUTH, truth_odom(t, t_ns, ros.world_frame, ros.base_frame), t_ns)

    def publish_path(self) -> None:
        self._publish(PATH, convert.path_out(self.sc.path, self.now_ns, self.ros.world_frame),
                      self.now_ns)

    # --- running -------------------------------------------------------------------------

    def _wait(self, spin: Callable[[float], None], done: Callable[[], bool], what: str,
              timeout_s: float | None = None, every: Callable[[], None] | None = None) -> None:
        """Spin until ``done()``; raise :class:`LockstepTimeout` after ``timeout_s`` wall."""
        limit = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        last_every = time.monotonic()
        while not done():
            if time.monotonic() > limit:
                raise LockstepTimeout(f"no answer from the node within "
                                      f"{self.timeout_s if timeout_s is None else timeout_s:g} s: "
                                      f"{what}")
            spin(0.01)
            if every is not None and time.monotonic() - last_every > 1.0:
                every()
                last_every = time.monotonic()

    def _odom_after(self, t_ns: int) -> Callable[[], bool]:
        return lambda: self._odom_ns >= t_ns

    def _wait_for_tick(self, spin: Callable[[float], None], t_ns: int) -> None:
        """Lockstep: wait until the node has published its estimate for the tick at ``t_ns``,
        whose /clock message has just been published."""
        # rclpy's clock subscription is best effort with a depth of 1, so a loaded machine can
        # lose the tick's /clock message; sending the same time again cannot move the node's
        # clock twice (not recorded: the bag has it once).
        self._wait(spin, self._odom_after(t_ns), f"no odom for t = {t_ns * 1e-9:.3f} s",
                   every=partial(self.pub["/clock"].publish, Clock(clock=convert.time_msg(t_ns))))

    def _commands_after(self, n_steer: int, n_wheel: int) -> Callable[[], bool]:
        return lambda: self.n_steer > n_steer and self.n_wheel > n_wheel

    def node_ready(self) -> bool:
        """The node's subscriptions to the start pose and the clock and its command and odom
        publishers are all matched."""
        return (self.pub[INITIAL_POSE].get_subscription_count() > 0
                and self.pub["/clock"].get_subscription_count() > 0
                and all(s.get_publisher_count() > 0 for s in self.subscriptions
                        if s.topic_name.endswith((STEERING_COMMANDS, WHEEL_COMMANDS, ODOM))))

    def start(self, spin: Callable[[float], None]) -> None:
        """Wait for the node, hand it the start pose and wait for its echo."""
        self._wait(spin, self.node_ready, "node not found (is slipctl ros-node running with "
                                          "use_sim_time?)")
        self.publish_path()
        # At the instant of the first samples, as a run resets its estimator. The echo then
        # carries the stamp of the first tick, whose wait in :meth:`run` is therefore met at
        # once; the first tick is a control tick, and the wait for its commands holds the step.
        t_init = self.t0_ns
        msg = convert.initial_pose_out(self.initial, t_init, self.ros.world_frame)
        self._publish(INITIAL_POSE, msg, t_init)
        self._wait(spin, lambda: self._odom_ns >= t_init, "no odom after the start pose",
                   every=lambda: self._publish(INITIAL_POSE, msg, t_init))

    def run(self, spin: Callable[[float], None]) -> BridgeResult:
        """Run the episode to the path's end or ``duration_s``; ``spin(s)`` lets ROS work."""
        wall0 = time.monotonic()
        self.start(spin)
        pace0 = time.monotonic()  # real time counts from the end of the start-up
        path, sim = self.sc.path, self.sim
        n_steps = math.ceil(self.cfg.run["duration_s"] / sim.dt_s - 1e-9)
        rows = [_row(sim, path)]
        self._publish_step()  # the sensors' samples at t = 0, as the run in process has them
        last_path_pub = self.t0_ns
        k = 0
        for k in range(n_steps):  # noqa: B007 - k is reported after the loop
            t_ns = self.t0_ns + k * self.dt_ns
            n_s, n_w = self.n_steer, self.n_wheel  # before the clock: the answer may be quick
            self._publish_clock(t_ns)
            if t_ns - last_path_pub >= 1_000_000_000:
                self.publish_path()
                last_path_pub = t_ns
            if self.steps_per_tick is not None:  # lockstep
                if k % self.steps_per_tick == 0:
                    self._wait_for_tick(spin, t_ns)
                if k % self.steps_per_control == 0:
                    self._wait(spin, self._commands_after(n_s, n_w),
                               f"no commands for t = {t_ns * 1e-9:.3f} s")
            else:
                due = pace0 + k * sim.dt_s / self.rate
                while (left := due - time.monotonic()) > 0:
                    spin(min(left, 0.02))
                spin(0.0)
                if self._cmd_t_ns < 0 or t_ns - self._cmd_t_ns > self.command_timeout_s * 1e9:
                    self.command = WheelCommand.stop(self.command.steer_rad)
            sim.step(self.command)
            self._publish(APPLIED, convert.float_array(
                [*self.command.steer_rad, *self.command.omega_radps], APPLIED_LABEL), t_ns)
            rows.append(_row(sim, path))
            self._publish_step()
            if rows[-1]["progress_m"] >= path.length_m:
                break
        # The commands for the run's steps, not those the node computes at the end.
        commands_received = min(self.n_steer, self.n_wheel)
        t_end = self.t0_ns + (k + 1) * self.dt_ns
        self._publish_clock(t_end)
        if self.steps_per_tick is not None and (k + 1) % self.steps_per_tick == 0:
            # The run's end is one of the node's ticks: in lockstep it is waited for like the
            # others. A bridge that left at once lost that /clock message now and then (best
            # effort), and the node never ran its last tick.
            self._wait_for_tick(spin, t_end)
        from experiments.metrics import path_metrics

        ts = {c: np.array([r[c] for r in rows]) for c in rows[0]}
        metrics = path_metrics(ts, path.length_m)
        metrics["duration_s"] = float(ts["t_s"][-1])
        recorded: dict[str, int] = {}
        if self.recorder is not None:
            recorded = dict(self.recorder.counts)
            self.recorder.close()
            self.recorder = None
        return BridgeResult(ts, metrics, k + 1, commands_received, time.monotonic() - wall0,
                            recorded)


def _row(sim: Any, path: Any) -> dict[str, float]:
    """The truth columns :func:`experiments.metrics.path_metrics` reads."""
    from slipctl.kinematics import wrap_angle

    t = sim.truth
    pp = path.project(t.x_m, t.y_m)
    # The twist tells the metrics which rows the body moves in (its orientation is scored
    # on those only), as in the episode's log.
    return {"t_s": t.t_s, "x_m": t.x_m, "y_m": t.y_m, "yaw_rad": t.yaw_rad,
            "vx_mps": t.vx_mps, "vy_mps": t.vy_mps,
            "beta0_rad": t.vehicle_slip_angle_rad, "l_e_m": pp.l_e_m,
            "theta_d_rad": pp.theta_d_rad, "progress_m": pp.progress_m,
            "theta_e_rad": float(wrap_angle(t.yaw_rad - pp.theta_d_rad))}


def run(argv: list[str]) -> int:
    """``slipctl ros-sim CONFIG``."""
    import argparse

    import rclpy

    from slipctl_ros.node import split_ros_args
    from slipctl_ros.settings import load_node_config

    ours, ros_args = split_ros_args(argv)
    ap = argparse.ArgumentParser(
        prog="slipctl ros-sim",
        description="Run the simulator of a configuration on the node's ROS 2 topics: publish "
                    "its sensors, the path, the start pose and /clock, apply the commands it "
                    "receives. Start 'slipctl ros-node --params CONFIG --ros-args -p "
                    "use_sim_time:=true' beside it (docs/integration.md).")
    ap.add_argument("config", help="TOML configuration (a run plus the node's [ros] table)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                    help="override a value (as for slipctl run); may be repeated")
    ap.add_argument("--lockstep", action="store_true",
                    help="wait for the node at every tick (as fast as the node computes, "
                         "independent of load) instead of running in real time")
    ap.add_argument("--rate", type=float, default=1.0,
                    help="real-time mode: speed against wall time (default: %(default)s)")
    ap.add_argument("--record", metavar="DIR", help="write a rosbag2 of all published topics")
    ap.add_argument("--metrics", metavar="FILE",
                    help="write the run's path metrics (and step and command counts) as JSON")
    ap.add_argument("--timeout", type=float, default=30.0, metavar="S",
                    help="seconds to wait for the node (default: %(default)s)")
    args = ap.parse_args(ours)
    if args.rate <= 0:
        raise ConfigError(f"--rate = {args.rate:g} must be > 0")
    cfg = load_node_config(args.config, args.set)
    context = rclpy.context.Context()
    rclpy.init(args=ros_args, context=context,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        bridge = SimBridge(cfg, lockstep=args.lockstep, rate=args.rate, record=args.record,
                           timeout_s=args.timeout, context=context)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(bridge)
        print(f"slipctl ros-sim: {'lockstep' if args.lockstep else f'real time x{args.rate:g}'}; "
              f"waiting for the node ...", flush=True)
        try:
            res = bridge.run(lambda s: executor.spin_once(timeout_sec=s))
        except LockstepTimeout as exc:
            print(f"slipctl ros-sim: {exc}", flush=True)
            return 1
        finally:
            executor.remove_node(bridge)
        m = res.metrics
        print(f"{res.steps} steps ({m['duration_s']:.1f} s simulated) in {res.wall_s:.1f} s; "
              f"{res.commands_received} commands received; distance error rms "
              f"{m['rms_distance_m']:.4f} m ({m['rms_distance_pct']:.2f} %), final "
              f"{m['final_distance_m']:.4f} m; orientation rms {m['rms_orientation_deg']:.2f} deg; "
              f"path done {100 * m['path_completed']:.0f} %", flush=True)
        if args.metrics:
            import json

            Path(args.metrics).write_text(json.dumps(
                {"metrics": m, "steps": res.steps, "commands_received": res.commands_received,
                 "wall_s": res.wall_s, "recorded": res.recorded}, indent=1))
        if res.recorded:
            print(f"recorded {sum(res.recorded.values())} messages on {len(res.recorded)} topics "
                  f"into {args.record}", flush=True)
        bridge.destroy_node()
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
    return 0


__all__ = ["SimBridge", "BridgeResult", "LockstepTimeout", "TRUTH", "APPLIED", "run",
           "truth_odom"]
