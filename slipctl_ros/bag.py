"""Recording ROS 2 traffic to a rosbag2 and playing it back (``slipctl ros-play``).

Messages are stored as the CDR bytes ROS sends (``rclpy.serialization``), with their type
definitions from the ``rosbags`` type store of ROS 2 kilted, in a rosbag2 directory (version 9,
SQLite storage) that ``ros2 bag play`` and ``ros2 bag info`` read as well as
:func:`play` here. Timestamps are the ROS time of each message (sim time under
``slipctl ros-sim``), and ``/clock`` is recorded, so a replay can drive a node on sim time.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

from slipctl.errors import ConfigError


def ros_type_name(msg_or_cls: Any) -> str:
    """``sensor_msgs.msg.Imu`` → ``"sensor_msgs/msg/Imu"``."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def ros_type(name: str) -> Any:
    """``"sensor_msgs/msg/Imu"`` → the rclpy message class."""
    pkg, kind, cls = name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), cls)


class BagRecorder:
    """Writes messages into a new rosbag2 directory ``path`` (which must not exist)."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if path.exists():
            raise ConfigError(f"record directory {path} exists already: give a new one")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._store = get_typestore(Stores.ROS2_KILTED)
        self._writer = Writer(path, version=9)
        self._writer.open()
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """Record ``msg`` (an rclpy message) on ``topic`` (a full name) at ROS time ``t_ns``."""
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, ros_type_name(msg), typestore=self._store)
            self._conns[topic] = conn
        self._writer.write(conn, int(t_ns), serialize_message(msg))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        self._writer.close()


def bag_topics(path: str | Path) -> dict[str, tuple[str, int]]:
    """Topic → (message type, count) of a rosbag2 directory."""
    with Reader(path) as reader:
        return {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}


def play(path: str | Path, publish: Callable[[str, str, bytes], None], *, rate: float = 1.0,
         topics: Iterable[str] | None = None, spin: Callable[[float], None] | None = None) -> int:
    """Play a bag: ``publish(topic, type, cdr_bytes)`` for each message in time order, paced
    by its timestamps at ``rate`` × real time (``rate <= 0``: as fast as possible). ``spin(s)``
    is called to wait (default: sleep). Returns the number of messages played."""
    keep = set(topics) if topics is not None else None
    wait = spin or time.sleep
    n = 0
    with Reader(path) as reader:
        conns = [c for c in reader.connections if keep is None or c.topic in keep]
        t_bag0: int | None = None
        wall0 = time.monotonic()
        for conn, t_ns, raw in reader.messages(connections=conns):
            if t_bag0 is None:
                t_bag0 = t_ns
            if rate > 0:
                due = wall0 + (t_ns - t_bag0) * 1e-9 / rate
                while (left := due - time.monotonic()) > 0:
                    wait(min(left, 0.05))
            publish(conn.topic, conn.msgtype, bytes(raw))
            n += 1
    return n


def run(argv: list[str]) -> int:
    """``slipctl ros-play DIR``: publish a recorded bag's messages on their topics."""
    import argparse

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from slipctl_ros.node import split_ros_args

    ours, ros_args = split_ros_args(argv)
    ap = argparse.ArgumentParser(
        prog="slipctl ros-play",
        description="Publish the messages of a rosbag2 directory (as written by slipctl ros-sim "
                    "--record) on their topics, paced by their time stamps; /clock is played "
                    "too, so a node with use_sim_time follows the bag's time. Does what "
                    "'ros2 bag play DIR' does where the ROS 2 command-line tools are installed.")
    ap.add_argument("bag", help="rosbag2 directory")
    ap.add_argument("--rate", type=float, default=1.0,
                    help="speed against real time (default: %(default)s; 0: as fast as possible)")
    ap.add_argument("--topics", nargs="*", help="only these topics (full names)")
    ap.add_argument("--lockstep", action="store_true",
                    help="after each /clock message on a whole tick, wait until the node has "
                         "published its odom for that time, and after a start pose for its echo "
                         "(deterministic as long as a tick's messages reach the node within "
                         "--settle; --rate is then ignored)")
    ap.add_argument("--tick", type=float, default=0.1, metavar="S",
                    help="the node's tick period, for --lockstep (default: %(default)s)")
    ap.add_argument("--settle", type=float, default=0.02, metavar="S",
                    help="for --lockstep: time given to the node to receive a tick's messages "
                         "before the /clock message of that tick (default: %(default)s)")
    ap.add_argument("--wait", type=float, default=5.0, metavar="S",
                    help="wait up to S seconds for every topic to have a subscriber before "
                         "playing (default: %(default)s)")
    args = ap.parse_args(ours)
    topics = bag_topics(args.bag)
    keep = [t for t in topics if args.topics is None or t in args.topics]
    context = rclpy.context.Context()
    rclpy.init(args=ros_args, context=context)
    node = rclpy.create_node("slipctl_play", context=context)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(ros_type(topics[t][0]), t, qos) for t in keep}
    odom_ns = [-1]  # the newest stamp of the node's odom
    odom_count = [0]  # odom messages received
    odom_sub: Any = None
    if args.lockstep:
        from nav_msgs.msg import Odometry

        from slipctl_ros.convert import stamp_ns

        def on_odom(msg: Any) -> None:
            odom_ns[0] = max(odom_ns[0], stamp_ns(msg.header.stamp))
            odom_count[0] += 1

        odom_sub = node.create_subscription(Odometry, "odom", on_odom, qos)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    tick_ns = round(args.tick * 1e9)

    def spin_for(seconds: float) -> None:
        until = time.monotonic() + seconds
        while (left := until - time.monotonic()) > 0:
            executor.spin_once(timeout_sec=min(left, 0.01))

    def publish(topic: str, msgtype: str, raw: bytes) -> None:
        on_tick = start_pose = False
        if args.lockstep and msgtype in ("rosgraph_msgs/msg/Clock",
                                         "geometry_msgs/msg/PoseWithCovarianceStamped"):
            from rclpy.serialization import deserialize_message

            from slipctl_ros.convert import stamp_ns

            msg = deserialize_message(raw, ros_type(msgtype))
            if msgtype == "rosgraph_msgs/msg/Clock":
                t_ns = stamp_ns(msg.clock)
                on_tick = t_ns % tick_ns == 0
            else:
                # A start pose: wait for the node's echo of it, as slipctl ros-sim does. It
                # may carry the stamp of the first tick, and must not be taken for its estimate.
                t_ns = stamp_ns(msg.header.stamp)
                start_pose = True
            if on_tick:
                # DDS keeps the order of one topic's messages, not across topics, and the
                # sensor subscriptions are best effort (no acknowledgement to wait for): give
                # the node's readers time to receive this tick's messages before the clock
                # message that runs the tick.
                spin_for(args.settle)
        n_odom = odom_count[0]
        pubs[topic].publish(raw)
        if on_tick or start_pose:
            limit = time.monotonic() + args.wait
            resend = time.monotonic() + 1.0
            # The node's answer: an odom received after this message, stamped at or after it.
            while odom_count[0] == n_odom or odom_ns[0] < t_ns:
                if time.monotonic() > limit:
                    raise ConfigError(f"--lockstep: no odom for t = {t_ns * 1e-9:.3f} s "
                                      f"within {args.wait:g} s")
                if on_tick and time.monotonic() > resend:
                    # rclpy's clock subscription is best effort with a depth of 1: a loaded
                    # machine can lose the tick's /clock message, and the same time sent
                    # again cannot move the node's clock twice.
                    pubs[topic].publish(raw)
                    resend = time.monotonic() + 1.0
                executor.spin_once(timeout_sec=0.01)

    try:
        deadline = time.monotonic() + args.wait

        def matched() -> bool:
            return all(p.get_subscription_count() > 0 for p in pubs.values()) and (
                not args.lockstep or odom_sub.get_publisher_count() > 0)

        while time.monotonic() < deadline and not matched():
            executor.spin_once(timeout_sec=0.05)
        if args.lockstep and not matched():
            raise ConfigError(f"--lockstep: no node subscribed to the bag's topics and publishing "
                              f"odom within {args.wait:g} s")
        n = play(args.bag, publish, rate=0.0 if args.lockstep else args.rate, topics=keep,
                 spin=lambda s: executor.spin_once(timeout_sec=s))
        # The last messages may follow the last tick (a fix stamped after it): give the
        # readers the same settling time before this process and its writers go away, or a
        # node stopped right after the replay has not received them yet.
        spin_for(args.settle)
        print(f"played {n} messages from {args.bag}")
    finally:
        executor.remove_node(node)
        node.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)
    return 0


__all__ = ["BagRecorder", "bag_topics", "play", "ros_type", "ros_type_name", "run"]
