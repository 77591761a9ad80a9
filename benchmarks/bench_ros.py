"""Timing of the ROS 2 node (docs/integration.md, "Timing").

Run from the repository root with the extra ``ros`` installed: ``python benchmarks/bench_ros.py``.
Prints medians and 99th percentiles:

1. in process, no middleware: one tick of the node's logic (``NodeCore.tick``: buffering,
   watchdogs, the mocap estimator, on control ticks the paper's law and the diagnostics),
   against the baseline of calling the estimator and the controller directly in the same
   run; and the message conversions of one tick;
2. over Fast DDS on localhost, node in its own process (``slipctl ros-node``) on sim time
   driven by this script: from publishing a pose fix and the clock to receiving the node's
   estimate (``odom``) and, on control ticks, both commands; baseline: the round trip of a
   message through a plain rclpy echo process in the same run (the transport's floor);
3. real time: the node on the wall clock with a 10 Hz pose fix; the intervals between the
   wheel commands as a motor driver receives them (nominal 0.5 s).

The machine may be shared: rerun on a quiet machine for figures to quote.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _common  # noqa: I001  (first: one core, import path)
import numpy as np

SLIPCTL = str(Path(sys.executable).with_name("slipctl"))


def pct(a: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(a), q))


def in_process() -> None:
    from experiments.scenario import build_controller, build_estimator, build_scenario
    from slipctl.messages import POSE_FIX, Measurement
    from slipctl.types import WheelCommand
    from slipctl_ros.core import NodeCore
    from slipctl_ros.settings import load_node_config

    cfg = load_node_config(None, ["estimator.kind=mocap", "controller.kind=paper"])
    sc = build_scenario(cfg.run)

    def fix(k: int) -> Measurement:
        t = 0.1 * k
        return Measurement(POSE_FIX, t, [0.045 * t, -0.001 * t, 0.01], [0.005, 0.005, 0.01])

    n = 4000
    core = NodeCore(build_estimator(sc), build_controller(sc), cfg.ros, control_every=5,
                    required=("pose_fix",), path=sc.path)
    tick, ctl = [], []
    for k in range(n):
        t_ns = k * 100_000_000
        core.accept("pose_fix", t_ns, [fix(k)])
        t0 = time.perf_counter()
        res = core.tick(t_ns)
        (ctl if res.command is not None else tick).append(time.perf_counter() - t0)
    est, law = build_estimator(sc), build_controller(sc)
    est.reset(None, 0.0)
    cmd = WheelCommand.stop()
    b_tick, b_ctl = [], []
    for k in range(n):
        t0 = time.perf_counter()
        state, slip = est.step([fix(k)], cmd, 0.1 * k)
        if k % 5 == 0:
            cmd, _ = law.step(state, slip, sc.path, 0.1 * k)
            b_ctl.append(time.perf_counter() - t0)
        else:
            b_tick.append(time.perf_counter() - t0)
    print("1. in process (mocap estimator, paper's law), per tick [us]:")
    for name, a, b in (("estimator tick", tick, b_tick), ("control tick", ctl, b_ctl)):
        print(f"   {name:15s} node logic median {1e6 * pct(a, 50):6.0f}  p99 {1e6 * pct(a, 99):6.0f}"
              f" | estimator+law called directly median {1e6 * pct(b, 50):6.0f}"
              f"  p99 {1e6 * pct(b, 99):6.0f}  (x{pct(a, 50) / pct(b, 50):.2f})")
    try:
        from slipctl_ros import convert
    except ImportError:
        return
    from slipctl.messages import ACCEL, GYRO, MOTOR_TORQUE, STEERING_ENCODERS, WHEEL_ENCODERS

    std = convert.SensorStd()
    imu = convert.imu_out(Measurement(GYRO, 0.0, [0, 0, 0.1], 0.01),
                          Measurement(ACCEL, 0.0, [0, 1.7, 9.6], 0.02), 0, "base_link")
    js = convert.joint_states_out(
        [Measurement(STEERING_ENCODERS, 0.0, [0.1] * 4, 0.01),
         Measurement(WHEEL_ENCODERS, 0.0, [0.9] * 4, 0.01),
         Measurement(MOTOR_TORQUE, 0.0, [0.3] * 4, 0.01)], 0, ("s1", "s2", "s3", "s4"),
        ("w1", "w2", "w3", "w4"), (1.0,) * 4, (1.0,) * 4)
    pose = convert.pose_fix_out(fix(1), 0, "odom", "base_link")
    state, slip = core.state, core.slip
    for name, fn in (
            ("Imu in", lambda: convert.imu_in(imu, std)),
            ("JointState in (2 msgs)", lambda: [convert.joint_states_in(
                m, ("s1", "s2", "s3", "s4"), ("w1", "w2", "w3", "w4"), (1.0,) * 4, (1.0,) * 4,
                std) for m in js]),
            ("Odometry (pose fix) in", lambda: convert.pose_fix_in(pose, "odom", std)),
            ("odom + slip_state out", lambda: (convert.odom_out(state, 0, "odom", "base_link"),
                                               convert.slip_out(slip))),
            ("commands out", lambda: convert.commands_out(core.command, (1.0,) * 4, (1.0,) * 4))):
        print(f"   conversion {name:24s} {1e6 * _common.time_per_call(fn):6.1f} us")


ECHO = """
import rclpy, sys
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
rclpy.init()
n = rclpy.create_node('echo', namespace=sys.argv[1])
q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
pub = n.create_publisher(Float64MultiArray, 'pong', q)
n.create_subscription(Float64MultiArray, 'ping', pub.publish, q)
try:
    rclpy.spin(n)
except KeyboardInterrupt:
    pass
"""


def over_dds(ticks: int = 400) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    from slipctl.messages import POSE_FIX, Measurement
    from slipctl_ros import convert

    domain = 1 + os.getpid() % 100
    ns = f"/bench_{os.getpid()}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=tempfile.mkdtemp())
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    ros_args = ["--ros-args", "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"]
    node = subprocess.Popen([SLIPCTL, "ros-node", "--set", "estimator.kind=mocap", "--set",
                             "ros.use_sim_time=true", "--set", "ros.path_from_config=true",
                             *ros_args], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    echo = subprocess.Popen([sys.executable, "-c", ECHO, ns], env=env)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    me = rclpy.create_node("bench", namespace=ns, context=ctx)
    q = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    got = {"odom": -1, "wheel": 0, "steer": 0, "pong": 0}

    def on_odom(m: Odometry) -> None:
        got["odom"] = max(got["odom"], convert.stamp_ns(m.header.stamp))

    me.create_subscription(Odometry, "odom", on_odom, q)
    me.create_subscription(Float64MultiArray, "wheel_controller/commands",
                           lambda m: got.__setitem__("wheel", got["wheel"] + 1), q)
    me.create_subscription(Float64MultiArray, "steering_controller/commands",
                           lambda m: got.__setitem__("steer", got["steer"] + 1), q)
    me.create_subscription(Float64MultiArray, "pong",
                           lambda m: got.__setitem__("pong", got["pong"] + 1), q)
    p_clock = me.create_publisher(Clock, f"{ns}/clock", q)
    p_fix = me.create_publisher(Odometry, "pose_fix", q)
    p_ping = me.create_publisher(Float64MultiArray, "ping", q)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(me)

    def until(cond, limit_s: float = 60.0) -> None:
        t_end = time.monotonic() + limit_s
        while not cond():
            if time.monotonic() > t_end:
                raise RuntimeError("no answer")
            ex.spin_once(timeout_sec=0.001)

    try:
        until(lambda: p_clock.get_subscription_count() > 0 and p_ping.get_subscription_count() > 0
              and all(s.get_publisher_count() > 0 for s in me.subscriptions))
        rtt = []
        for _ in range(ticks):
            n0 = got["pong"]
            t0 = time.perf_counter()
            p_ping.publish(convert.float_array([1.0] * 8))
            until(lambda n0=n0: got["pong"] > n0)
            rtt.append(time.perf_counter() - t0)
        est, ctl = [], []
        t0_ns = 1_000_000_000
        for k in range(ticks):
            t_ns = t0_ns + k * 100_000_000
            nw, ns_ = got["wheel"], got["steer"]
            t0 = time.perf_counter()
            p_fix.publish(convert.pose_fix_out(Measurement(POSE_FIX, t_ns * 1e-9,
                                                           [0.0045 * k, 0.0, 0.0], 0.002),
                                               t_ns, "odom", "base_link"))
            p_clock.publish(Clock(clock=convert.time_msg(t_ns)))
            until(lambda t=t_ns: got["odom"] >= t)
            if k % 5 == 0:
                until(lambda a=nw, b=ns_: got["wheel"] > a and got["steer"] > b)
                ctl.append(time.perf_counter() - t0)
            else:
                est.append(time.perf_counter() - t0)
        print("2. over Fast DDS on localhost, node in its own process [ms]:")
        print(f"   pose fix + clock -> odom (estimator tick)  median {1e3 * pct(est, 50):5.2f}"
              f"  p99 {1e3 * pct(est, 99):5.2f}")
        print(f"   pose fix + clock -> both commands (control) median {1e3 * pct(ctl, 50):5.2f}"
              f"  p99 {1e3 * pct(ctl, 99):5.2f}")
        print(f"   baseline: echo round trip through a plain rclpy process median "
              f"{1e3 * pct(rtt, 50):5.2f}  p99 {1e3 * pct(rtt, 99):5.2f}  "
              f"(control tick x{pct(ctl, 50) / pct(rtt, 50):.1f})")
    finally:
        for p in (node, echo):
            p.send_signal(2)
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        me.destroy_node()
        rclpy.shutdown(context=ctx)


def real_time(seconds: float = 12.0) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    from slipctl.messages import POSE_FIX, Measurement
    from slipctl_ros import convert

    domain = 1 + (os.getpid() + 50) % 100
    ns = f"/bench_rt_{os.getpid()}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=tempfile.mkdtemp())
    node = subprocess.Popen([SLIPCTL, "ros-node", "--set", "estimator.kind=mocap", "--set",
                             "ros.path_from_config=true", "--ros-args", "-r", f"__ns:={ns}"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    me = rclpy.create_node("bench_rt", namespace=ns, context=ctx)
    q = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    arrivals: list[float] = []
    sub = me.create_subscription(Float64MultiArray, "wheel_controller/commands",
                                 lambda m: arrivals.append(time.monotonic()), q)
    p_fix = me.create_publisher(Odometry, "pose_fix", q)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(me)
    try:
        t_end = time.monotonic() + 60
        while not (p_fix.get_subscription_count() > 0 and sub.get_publisher_count()):
            if time.monotonic() > t_end:
                raise RuntimeError("no node")
            ex.spin_once(timeout_sec=0.01)
        start, k = time.monotonic(), 0
        while time.monotonic() - start < seconds:
            due = start + 0.1 * k
            while time.monotonic() < due:
                ex.spin_once(timeout_sec=max(0.0, min(0.01, due - time.monotonic())))
            now_ns = me.get_clock().now().nanoseconds
            p_fix.publish(convert.pose_fix_out(Measurement(POSE_FIX, now_ns * 1e-9,
                                                           [0.0045 * k, 0.0, 0.0], 0.002),
                                               now_ns, "odom", "base_link"))
            k += 1
        d = np.diff(arrivals[2:])
        print(f"3. real time, {len(d)} command intervals [ms] (nominal 500): median "
              f"{1e3 * np.median(d):6.1f}, |interval - 500| median {1e3 * np.median(np.abs(d - 0.5)):4.1f}"
              f" p99 {1e3 * pct(list(np.abs(d - 0.5)), 99):4.1f} max {1e3 * np.max(np.abs(d - 0.5)):4.1f}")
    finally:
        node.send_signal(2)
        try:
            node.wait(timeout=20)
        except subprocess.TimeoutExpired:
            node.kill()
        me.destroy_node()
        rclpy.shutdown(context=ctx)


def main() -> None:
    in_process()
    try:
        import rclpy  # noqa: F401
    except ImportError:
        print("(ROS 2 not installed: install the extra 'ros' for parts 2 and 3)")
        return
    over_dds()
    real_time()


if __name__ == "__main__":
    main()
