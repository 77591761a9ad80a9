"""The node fed malformed and silent topics over ROS 2: what it commands and what its
diagnostics say. The test owns the clock (the node runs on sim time), so each tick is an
exact instant and nothing waits on wall-clock sleeps."""

import math
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from _ros_util import private_domain, wait_until  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from slipctl.messages import (  # noqa: E402
    ACCEL,
    GYRO,
    POSE_FIX,
    STEERING_ENCODERS,
    VISUAL_ODOMETRY,
    WHEEL_ENCODERS,
    Measurement,
)
from slipctl.path import StraightPath  # noqa: E402
from slipctl_ros import convert  # noqa: E402
from slipctl_ros.node import SlipctlNode  # noqa: E402
from slipctl_ros.settings import load_node_config  # noqa: E402

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
S = 1_000_000_000
T0 = S  # the test's clock starts at 1 s
#: The node of most tests: the overhead camera's fixes and the paper's law.
MOCAP = ["estimator.kind=mocap", "controller.kind=paper", "ros.use_sim_time=true",
         "ros.pose_fix_timeout_s=0.5"]
#: The EKF on the IMU, the joints and visual odometry, wheels at the configured 0.9 rad/s.
EKF = ["estimator.kind=ekf", "controller.kind=none", "ros.use_sim_time=true",
       "ros.path_from_config=true"]


class Driver:
    """The rover's side: publishes sensors, path and clock; reads commands and diagnostics."""

    def __init__(self, domain, ns, monkeypatch, sets=MOCAP):
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.ctx_node, self.ctx = rclpy.context.Context(), rclpy.context.Context()
        rclpy.init(context=self.ctx_node, domain_id=domain,
                   args=["test", "--ros-args", "-r", f"/clock:={ns}/clock"])
        rclpy.init(context=self.ctx, domain_id=domain)
        cfg = load_node_config(None, sets)
        self.node = SlipctlNode(cfg, context=self.ctx_node, namespace=ns)
        self._stop = False
        ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx_node)
        ex.add_node(self.node)

        def spin():
            while not self._stop:
                ex.spin_once(timeout_sec=0.02)
            ex.remove_node(self.node)

        self.thread = threading.Thread(target=spin, daemon=True)
        self.thread.start()
        n = self.me = rclpy.create_node("driver", namespace=ns, context=self.ctx)
        self.pub = {name: n.create_publisher(t, name, QOS) for name, t in (
            ("clock", Clock), ("pose_fix", Odometry), ("joint_states", JointState),
            ("imu", Imu), ("visual_odometry", TwistStamped), ("path", PathMsg))}
        self.pub["clock"] = n.create_publisher(Clock, f"{ns}/clock", QOS)
        self.odom_ns, self.odom, self.diag, self.wheel, self.steer = -1, None, [], [], []
        n.create_subscription(Odometry, "odom", self._odom, QOS)
        n.create_subscription(DiagnosticArray, "diagnostics", self.diag.append, QOS)
        n.create_subscription(Float64MultiArray, "wheel_controller/commands",
                              lambda m: self.wheel.append(np.array(m.data)), QOS)
        n.create_subscription(Float64MultiArray, "steering_controller/commands",
                              lambda m: self.steer.append(np.array(m.data)), QOS)
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(n)
        wait_until(self._matched, self.spin, 60.0, "discovery between driver and node")

    def _odom(self, m):
        self.odom_ns = max(self.odom_ns, convert.stamp_ns(m.header.stamp))
        self.odom = m

    def _matched(self):
        # Matching is not symmetric: a reader can see a writer before the writer has matched
        # the reader, and a sample written in between is lost. Both ends of every link are in
        # this process, so wait for both.
        node = self.node
        node_pubs = (node.pub_odom, node.pub_diag, node.pub_steer, node.pub_wheel)
        node_inputs = [s for s in node._inputs
                       if s.topic_name.endswith(("/pose_fix", "/joint_states", "/imu",
                                                 "/visual_odometry", "/path"))]
        return (all(p.get_subscription_count() > 0 for p in self.pub.values())
                and all(s.get_publisher_count() > 0 for s in self.me.subscriptions)
                and all(p.get_subscription_count() > 0 for p in node_pubs)
                and len(node_inputs) == 5
                and all(s.get_publisher_count() > 0 for s in node_inputs))

    def spin(self):
        self.ex.spin_once(timeout_sec=0.02)

    def fix(self, t_ns, x, frame="odom", qw=1.0):
        m = convert.pose_fix_out(Measurement(POSE_FIX, t_ns * 1e-9, [x, 0.0, 0.0], 0.002),
                                 t_ns, frame, "base_link")
        m.pose.pose.orientation.w = qw
        self.pub["pose_fix"].publish(m)

    def tick(self, t_ns):
        """Advance the clock to t_ns; wait for the node's estimate and, on a control tick,
        its commands and diagnostics for that instant."""
        n_wheel, n_steer, n_diag = len(self.wheel), len(self.steer), len(self.diag)
        clock = Clock(clock=convert.time_msg(t_ns))
        self.pub["clock"].publish(clock)
        # Matching is not symmetric: the driver can see the node's clock subscription before
        # the node has matched the driver's writer, and a sample written in between is lost.
        # Publishing the same instant again changes nothing for the node, so repeat it.
        last = [time.monotonic()]

        def spin_and_repeat():
            self.spin()
            if time.monotonic() - last[0] > 0.25:
                self.pub["clock"].publish(clock)
                last[0] = time.monotonic()

        wait_until(lambda: self.odom_ns >= t_ns, spin_and_repeat, 30.0, f"odom at {t_ns}")
        if (t_ns - T0) % (S // 2) == 0:
            wait_until(lambda: len(self.wheel) > n_wheel and len(self.steer) > n_steer
                       and len(self.diag) > n_diag
                       and convert.stamp_ns(self.diag[-1].header.stamp) == t_ns,
                       self.spin, 30.0, f"commands and diagnostics at {t_ns}")

    def status(self, name):
        for st in self.diag[-1].status:
            if st.name == name:
                return st.level[0], st.message, {kv.key: kv.value for kv in st.values}
        raise KeyError(name)

    def close(self):
        self._stop = True
        self.thread.join(timeout=10)
        self.node.destroy_node()
        self.me.destroy_node()
        rclpy.shutdown(context=self.ctx_node)
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def driver(request, monkeypatch):
    domain, ns = private_domain()
    d = Driver(domain, ns, monkeypatch, getattr(request, "param", MOCAP))
    yield d
    d.close()


def ticks(k0, k1):
    return [T0 + k * S // 10 for k in range(k0, k1 + 1)]


def test_malformed_and_silent_topics(driver):
    d = driver
    # t = 1.0: no path and no pose fix yet -> a stop command, both inputs in error.
    d.tick(T0)
    level, msg, v = d.status("slipctl: control")
    assert v["status"] == "invalid_input" and "no path" in msg and "pose_fix silent" in msg
    assert level == 2 and list(d.wheel[-1]) == [0.0] * 4
    assert d.status("slipctl: input path")[0] == 2
    assert d.status("slipctl: input pose_fix")[0] == 2

    # A path and a fix every tick: the rover is driven (wheel rates > 0), inputs ok.
    d.pub["path"].publish(convert.path_out(StraightPath((0.0, 0.0), 0.0, 1.0), T0, "odom"))
    x = 0.0
    for t in ticks(1, 10):
        x += 0.0045
        d.fix(t, x)
        d.tick(t)
    assert d.status("slipctl: control")[2]["status"] in ("ok", "degraded")
    assert np.all(d.wheel[-1] > 0.3)
    assert d.status("slipctl: input pose_fix")[0] == 0
    assert d.status("slipctl: input path")[2]["length_m"] == "1.000"

    # Malformed messages beside the good fixes: each is rejected and counted with its reason.
    bad_js = JointState(name=[f"steer_{i}" for i in range(1, 5)] + [f"wheel_{i}" for i in
                                                                    range(1, 5)],
                        position=[0.0] * 8, velocity=[0.5, 0.5])
    bad_imu = convert.imu_out(Measurement("gyro", 2.05, [0.0, 0.0, math.nan], 0.01), None,
                              T0 + 105 * S // 100, "base_link")
    one_point = convert.path_out(StraightPath((0.0, 0.0), 0.0, 1.0), T0, "odom")
    one_point.poses = one_point.poses[:1]
    for i, t in enumerate(ticks(11, 15)):
        x += 0.0045
        d.fix(t, x)
        if i == 0:
            d.fix(t - S // 20, math.nan)
            d.fix(t - S // 20, x, frame="map")
            d.fix(t - S // 20, x, qw=0.5)
            d.pub["joint_states"].publish(bad_js)
            d.pub["imu"].publish(bad_imu)
            d.pub["path"].publish(one_point)
        d.tick(t)
    fix = d.status("slipctl: input pose_fix")
    assert fix[0] == 1 and fix[2]["rejected"] == "3" and "quaternion norm 0.5" in fix[1]
    assert fix[2]["accepted"] == "15"
    js = d.status("slipctl: input joint_states")
    assert js[2]["rejected"] == "1" and "velocity has 2 entries for 8 names" in js[1]
    imu = d.status("slipctl: input imu")
    assert imu[2]["rejected"] == "1" and "angular_velocity is not finite" in imu[1]
    path = d.status("slipctl: input path")
    assert path[2]["rejected"] == "1" and "fewer than two" in path[2]["last_rejection"]
    assert path[2]["length_m"] == "1.000"  # the good path is kept
    assert np.all(d.wheel[-1] > 0.3)  # and the rover still driven
    # No new rejections in the next report: the warning clears.
    for t in ticks(16, 20):
        x += 0.0045
        d.fix(t, x)
        d.tick(t)
    assert d.status("slipctl: input pose_fix")[0] == 0

    # The pose fix falls silent after the one stamped 3.0. Timeout 0.5 s: at 3.5 the newest
    # fix is 0.5 s old, still fresh; at 4.0 it is 1.0 s old -> stop, still published at the
    # control period.
    n_before = len(d.wheel)
    for t in ticks(21, 30):
        d.tick(t)
    level, msg, v = d.status("slipctl: control")
    assert v["status"] == "invalid_input" and level == 2
    assert "required topic pose_fix stale for 1.00 s" in msg
    assert len(d.wheel) == n_before + 2
    assert np.all(d.wheel[-2] > 0.3) and list(d.wheel[-1]) == [0.0] * 4
    np.testing.assert_array_equal(d.steer[-1], d.steer[-2])  # steering held
    assert d.status("slipctl: input pose_fix")[2]["state"] == "stale"

    # Fixes again: driving again. Then an empty path: stop, "no path".
    for t in ticks(31, 35):
        x += 0.0045
        d.fix(t, x)
        d.tick(t)
    assert np.all(d.wheel[-1] > 0.3)
    empty = convert.path_out(StraightPath((0.0, 0.0), 0.0, 1.0), T0, "odom")
    empty.poses = []
    d.pub["path"].publish(empty)
    for t in ticks(36, 40):
        x += 0.0045
        d.fix(t, x)
        d.tick(t)
    level, msg, v = d.status("slipctl: control")
    assert v["status"] == "invalid_input" and msg.endswith("no path")
    assert list(d.wheel[-1]) == [0.0] * 4
    assert int(v["fallback_count"]) == 3  # t = 1.0 (nothing), 4.0 (silent), 5.0 (no path)


@pytest.mark.parametrize("driver", [EKF], indirect=True)
def test_the_ekf_follows_visual_odometry(driver):
    """Straight ahead on level ground at 0.9 rad/s, the body drifting sideways at 4 mm/s and
    slipping: only visual odometry sees either (the wheels alone give r_s ω = 39 mm/s ahead and
    nothing sideways), so the node's estimate moves to its reading only if it reaches the EKF."""
    d = driver
    vx, vy = 0.036, -0.004
    ones = (1.0,) * 4
    ros = d.node.cfg.ros
    for k, t in enumerate(ticks(0, 20)):
        ts, omega = t * 1e-9, 0.9 if k else 0.0  # the wheels start with the first command
        d.pub["imu"].publish(convert.imu_out(Measurement(GYRO, ts, [0.0, 0.0, 0.0], 0.002),
                                             Measurement(ACCEL, ts, [0.0, 0.0, 9.81], 0.02),
                                             t, "base_link"))
        for js in convert.joint_states_out(
                [Measurement(STEERING_ENCODERS, ts, [0.0] * 4, 0.002),
                 Measurement(WHEEL_ENCODERS, ts, [omega] * 4, 0.005)],
                t, ros.steer_joints, ros.wheel_joints, ones, ones):
            d.pub["joint_states"].publish(js)
        d.pub["visual_odometry"].publish(convert.visual_odometry_out(
            Measurement(VISUAL_ODOMETRY, ts, [vx, vy] if k else [0.0, 0.0], 0.001), t,
            "base_link"))
        if k == 10:  # beside the good reading: one in the wrong frame, one not finite
            bad = convert.visual_odometry_out(Measurement(VISUAL_ODOMETRY, ts, [vx, vy], 0.001),
                                              t, "odom")
            d.pub["visual_odometry"].publish(bad)
            bad.header.frame_id, bad.twist.linear.y = "base_link", math.nan
            d.pub["visual_odometry"].publish(bad)
        d.tick(t)
    watch = d.node.core.watch["visual_odometry"]
    wait_until(lambda: watch.accepted == 21, d.spin, 30.0, "every visual-odometry reading")
    assert watch.rejected == 2 and not watch.required
    assert watch.last_reason == "visual_odometry: velocity is not finite"
    assert not any(d.node.core.estimator.rejections[VISUAL_ODOMETRY].values())
    twist = d.odom.twist.twist.linear
    assert twist.x == pytest.approx(vx, abs=2e-4) and twist.y == pytest.approx(vy, abs=2e-4)
    level, msg, values = d.status("slipctl: input visual_odometry")
    assert level == 0 and msg == "ok" and values["required"] == "false"
