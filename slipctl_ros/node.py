"""``slipctl ros-node``: an estimator and a controller on a rover's ROS 2 topics.

The node is thin: callbacks convert messages (:mod:`slipctl_ros.convert`) and hand them with
the node's clock to :class:`~slipctl_ros.core.NodeCore`; one timer at ``ros.estimator_period_s``
ticks the core and publishes what it returns. Topic names are relative, so a namespace
(``--ros-args -r __ns:=/rover``) or remapping (``-r imu:=/imu/data``) moves them.

Subscribed: ``imu``, ``joint_states``, ``pose_fix``, ``visual_odometry``, ``imprint/image``
(best effort, so that reliable and best-effort publishers both connect), ``path``,
``initialpose`` and ``resume`` (reliable).
Published (reliable): ``steering_controller/commands``, ``wheel_controller/commands`` and
``diagnostics`` every control period, ``odom`` and ``slip_state`` every tick.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, Imu, JointState
from std_msgs.msg import Empty, Float64MultiArray

from slipctl.errors import ConfigError
from slipctl.imprint_camera import ImprintCamera
from slipctl.path import Path
from slipctl.types import WheelCommand
from slipctl_ros import convert
from slipctl_ros.core import NodeCore, TickResult, initial_state
from slipctl_ros.settings import (
    DIAGNOSTICS,
    IMPRINT_IMAGE,
    IMU,
    JOINT_STATES,
    ODOM,
    PATH,
    POSE_FIX,
    SLIP_STATE,
    STEERING_COMMANDS,
    VISUAL_ODOMETRY,
    WHEEL_COMMANDS,
    NodeConfig,
)

#: Topic of the start pose (as Nav2 and RViz's "2D Pose Estimate" use it).
INITIAL_POSE = "initialpose"
#: Topic of the operator's go-ahead after a latched supervisor stop (std_msgs/Empty).
RESUME = "resume"

SENSOR_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT,
                        history=HistoryPolicy.KEEP_LAST)
RELIABLE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_LAST)


@dataclass
class NodeParts:
    """What a node is built from (see :func:`build_parts`)."""

    estimator: Any
    controller: Any
    path: Path | None
    std: convert.SensorStd
    camera: ImprintCamera | None
    imprint_wheel_index: int
    corner_radius_m: float


def build_parts(cfg: NodeConfig) -> NodeParts:
    """Estimator, controller, start path and sensor defaults from a node configuration, with
    the builders a run uses (``experiments.scenario``), so a node and a run of the same file
    hold the same estimator and controller."""
    from experiments.config import SENSORS, build_params
    from experiments.scenario import (
        build_controller,
        build_estimator,
        build_scenario,
        imprint_track_offset,
    )

    if cfg.estimator_kind == "truth":
        raise ConfigError("'estimator.kind' = 'truth' reads the simulator's state and cannot run "
                          "on a rover: choose an estimator that reads messages (e.g. 'mocap')")
    sc = build_scenario(cfg.run)
    estimator = build_estimator(sc, None)
    controller = build_controller(sc)
    sensors = build_params(SENSORS, cfg.run["sensors"]["config"], "sensors.config")
    std = convert.SensorStd(
        gyro_radps=sensors.imu.gyro_noise_std_radps, accel_mps2=sensors.imu.accel_noise_std_mps2,
        steer_rad=sensors.steering_encoders.noise_std_rad,
        wheel_rate_radps=sensors.wheel_encoders.noise_std_radps,
        torque_Nm=sensors.motor_torque.noise_std_Nm,
        position_m=sensors.pose_fix.position_noise_std_m,
        yaw_rad=sensors.pose_fix.yaw_noise_std_rad,
        ground_velocity_mps=sensors.visual_odometry.noise_std_mps)
    imp = cfg.run["sensors"]["imprint"]
    camera = None
    if imp["enabled"]:
        from sim.imprint import ImprintCameraSensor, default_px_per_m

        # The simulator's camera, its track offset included: the estimator dates an image by
        # it (the image shows the track laid that far back along it), as in a run.
        camera = ImprintCamera(px_per_m=default_px_per_m(sc.rover.wheel),
                               tilt_rad=math.radians(imp["camera_tilt_deg"]),
                               track_offset_m=ImprintCameraSensor(
                                   sc.rover.wheel, track_offset_m=imprint_track_offset(imp)
                               ).track_offset_m)
    return NodeParts(estimator, controller, sc.path if cfg.ros.path_from_config else None, std,
                     camera, int(imp["wheel"]) - 1, float(cfg.run["path"]["corner_radius_m"]))


class SlipctlNode(Node):
    """The estimator and controller node (module docstring).

    Parameters
    ----------
    cfg
        The loaded parameter file.
    parts
        Prebuilt parts (default: :func:`build_parts` of ``cfg``).
    **node_kwargs
        Passed on to :class:`rclpy.node.Node` (``context``, ``cli_args``, ``namespace``).
    """

    def __init__(self, cfg: NodeConfig, parts: NodeParts | None = None, **node_kwargs: Any) -> None:
        ros = cfg.ros
        overrides = list(node_kwargs.pop("parameter_overrides", []))
        if ros.use_sim_time:
            overrides.append(Parameter("use_sim_time", Parameter.Type.BOOL, True))
        super().__init__(ros.node_name, parameter_overrides=overrides, **node_kwargs)
        self.cfg = cfg
        p = parts or build_parts(cfg)
        self.parts = p
        self.core = NodeCore(p.estimator, p.controller, ros, control_every=cfg.control_every,
                             required=ros.required_for(cfg.estimator_kind), path=p.path,
                             names=(cfg.estimator_kind, str(cfg.run["controller"]["kind"])))
        self.unexpected_errors = 0
        # The timer first: under sim time it then starts at ROS time 0, and its ticks fall on
        # whole multiples of the period of /clock (docs/integration.md, "Timing").
        self._timer = self.create_timer(ros.estimator_period_s, self._on_tick)
        self.pub_steer = self.create_publisher(Float64MultiArray, STEERING_COMMANDS, RELIABLE_QOS)
        self.pub_wheel = self.create_publisher(Float64MultiArray, WHEEL_COMMANDS, RELIABLE_QOS)
        self.pub_slip = self.create_publisher(Float64MultiArray, SLIP_STATE, RELIABLE_QOS)
        self.pub_odom = self.create_publisher(Odometry, ODOM, RELIABLE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, RELIABLE_QOS)
        std = p.std
        self._inputs = [self.create_subscription(
            Imu, IMU, self._sensor(IMU, lambda m: convert.imu_in(m, std)), SENSOR_QOS)]
        self._inputs.append(self.create_subscription(JointState, JOINT_STATES, self._sensor(
            JOINT_STATES, lambda m: convert.joint_states_in(
                m, ros.steer_joints, ros.wheel_joints, ros.steer_signs, ros.wheel_signs, std)),
            SENSOR_QOS))
        self._inputs.append(self.create_subscription(Odometry, POSE_FIX, self._sensor(
            POSE_FIX, lambda m: convert.pose_fix_in(m, ros.world_frame, std)), SENSOR_QOS))
        self._inputs.append(self.create_subscription(TwistStamped, VISUAL_ODOMETRY, self._sensor(
            VISUAL_ODOMETRY, lambda m: convert.visual_odometry_in(m, ros.base_frame, std)),
            SENSOR_QOS))
        if p.camera is not None:
            camera, wheel = p.camera, p.imprint_wheel_index
            self._inputs.append(self.create_subscription(Image, IMPRINT_IMAGE, self._sensor(
                IMPRINT_IMAGE, lambda m: convert.image_in(m, camera, wheel)), SENSOR_QOS))
        self._inputs.append(self.create_subscription(PathMsg, PATH, self._on_path, RELIABLE_QOS))
        self._inputs.append(self.create_subscription(
            PoseWithCovarianceStamped, INITIAL_POSE, self._on_initial_pose, RELIABLE_QOS))
        self._inputs.append(self.create_subscription(Empty, RESUME, self._on_resume,
                                                     RELIABLE_QOS))

    # --- callbacks ---------------------------------------------------------------------

    def now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _sensor(self, topic: str, conv: Callable[[Any], convert.Parts]) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            try:
                parts, problems = conv(msg)
            except Exception as exc:  # a message the converter did not foresee
                parts, problems = [], [f"{topic}: {type(exc).__name__}: {exc}"]
            self.core.accept(topic, self.now_ns(), parts, problems)
        return callback

    def _on_path(self, msg: PathMsg) -> None:
        try:
            path, problems = convert.path_in(msg, self.cfg.ros.world_frame,
                                             self.parts.corner_radius_m)
        except Exception as exc:
            path, problems = None, [f"path: {type(exc).__name__}: {exc}"]
        self.core.set_path(path, problems)

    def _on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        vals = np.array([p.x, p.y, q.x, q.y, q.z, q.w], dtype=float)
        cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        if not (np.all(np.isfinite(vals)) and np.all(np.isfinite(cov))) or not (
                0.9 < np.linalg.norm(vals[2:]) < 1.1):
            self.get_logger().warning("initialpose rejected: not finite or not a rotation")
            return
        idx = [0, 1, 5]
        state = initial_state(p.x, p.y, convert.yaw_of(q), cov[np.ix_(idx, idx)])
        res = self.core.reset_estimate(state, convert.stamp_ns(msg.header.stamp))
        self._publish_estimate(res)

    def drain_inputs(self, limit: int = 10_000) -> int:
        """Take every message waiting in the input subscriptions and run its callback now.

        The executor serves timers before subscriptions and one message per subscription per
        pass, so without this a tick can run while messages stamped before it still wait in
        the queues. Taking them as the executor does (``handle.take_message``) is safe: the
        executor then finds the queue empty and does nothing. Returns the number taken.
        """
        n = 0
        for sub in self._inputs:
            for _ in range(limit):
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                callback: Any = sub.callback
                callback(taken[0])
                n += 1
        return n

    def _on_resume(self, msg: Empty) -> None:
        if not self.core.resume():
            self.get_logger().warning("resume: the controller has no supervisor to resume")

    def _on_tick(self) -> None:
        try:
            self.drain_inputs()
            res = self.core.tick(self.now_ns())
            self._publish_estimate(res)
            if res.command is not None:
                self.publish_command(res.command)
                self.pub_diag.publish(convert.diagnostics_out(res.diagnostics, res.t_ns,
                                                              self.get_fully_qualified_name()))
        except Exception as exc:  # never die with a command held downstream: stop and say so
            self.unexpected_errors += 1
            self.get_logger().error(f"tick failed: {type(exc).__name__}: {exc}")
            self.publish_command(WheelCommand.stop(self.core.command.steer_rad))

    # --- publishing --------------------------------------------------------------------

    def _publish_estimate(self, res: TickResult) -> None:
        ros = self.cfg.ros
        self.pub_odom.publish(convert.odom_out(res.state, res.t_ns, ros.world_frame,
                                               ros.base_frame))
        self.pub_slip.publish(convert.slip_out(res.slip))

    def shutdown_stop(self) -> None:
        """On the way out: a stop command (steering held) and a last diagnostics report."""
        self.drain_inputs()
        self.publish_command(WheelCommand.stop(self.core.command.steer_rad))
        now = self.now_ns()
        self.pub_diag.publish(convert.diagnostics_out(self.core.diagnostics(now), now,
                                                      self.get_fully_qualified_name()))

    def publish_command(self, cmd: WheelCommand) -> None:
        steer, wheel = convert.commands_out(cmd, self.cfg.ros.steer_signs,
                                            self.cfg.ros.wheel_signs)
        self.pub_steer.publish(steer)
        self.pub_wheel.publish(wheel)


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``[ours..., --ros-args, theirs...]`` into our arguments and rclpy's."""
    argv = list(argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], ["slipctl", *argv[i:]]
    return argv, ["slipctl"]


def spin_until_signal(node: Node, on_exit: Callable[[], None] | None = None,
                      stop: Callable[[], bool] | None = None) -> None:
    """Spin ``node`` until SIGINT/SIGTERM (or ``stop()``), then call ``on_exit`` while the node
    can still publish (the node's last command is a stop)."""
    requested = []

    def handler(signum: int, frame: Any) -> None:
        requested.append(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while not requested and node.context.ok() and not (stop and stop()):
            executor.spin_once(timeout_sec=0.05)
        if on_exit is not None and node.context.ok():
            on_exit()
            # Give the last messages a moment to leave (bounded, not a correctness wait).
            deadline = time.monotonic() + 0.2
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.02)
    finally:
        executor.remove_node(node)
        for s, h in old.items():
            signal.signal(s, h)


def run(argv: Sequence[str]) -> int:
    """``slipctl ros-node``: parse the arguments, load the parameters, spin until a signal."""
    import argparse

    from slipctl_ros.settings import load_node_config

    ours, ros_args = split_ros_args(argv)
    ap = argparse.ArgumentParser(
        prog="slipctl ros-node",
        description="Run the estimator and the controller as a ROS 2 node on the rover's topics "
                    "(docs/integration.md). Arguments after --ros-args go to ROS (remapping, "
                    "namespace, use_sim_time).")
    ap.add_argument("--params", metavar="FILE",
                    help="TOML file (a run configuration plus a [ros] table) or ROS 2 parameter "
                         "file (YAML); default: the built-in defaults")
    ap.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                    help="override a parameter, e.g. controller.kind=none or "
                         "ros.estimator_period_s=0.05; may be repeated")
    args = ap.parse_args(ours)
    cfg = load_node_config(args.params, args.set)
    context = rclpy.context.Context()
    rclpy.init(args=ros_args, context=context,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        node = SlipctlNode(cfg, context=context)
        required = [w.topic for w in node.core.watch.values() if w.required]
        node.get_logger().info(
            f"estimator {cfg.estimator_kind}, controller {cfg.run['controller']['kind']}, tick "
            f"{cfg.ros.estimator_period_s:g} s, control every {cfg.control_every} ticks; "
            f"required topics: {', '.join(required) or 'none'}")
        spin_until_signal(node, on_exit=node.shutdown_stop)
        node.destroy_node()
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
    return 0


__all__ = ["SlipctlNode", "NodeParts", "build_parts", "run", "split_ros_args",
           "spin_until_signal", "INITIAL_POSE", "RESUME"]
