"""The whole loop over ROS 2 on localhost: `slipctl ros-node` and `slipctl ros-sim --lockstep`
drive the paper's scenario to the end of the path, and the path error is the in-process run's.

Why the two may differ at all: the node sees time as integer nanoseconds of ROS time, offset by
the bridge's start time (1 s), where the run in process uses the simulator's float seconds, so
time differences round differently in the last bit (~1e-16 s); the yaw goes through a
quaternion and each standard deviation through its variance (~1e-16 relative). Every other
value is a float64 sent as it is. In a stable closed loop these differences stay at the level
of rounding (here ~1e-13 m), hence the tolerance of 1e-6 m on the distance errors and 1e-4°
on the orientation error. A message arriving after the node's tick for its time stamp would be
used one tick later and show up as a difference of millimetres; the node counts such messages
(``late``) and the test checks there were none. The camera noise is 1 mm and 0.1° (not the default
5 mm, 0.9°): with those the law on noisy motion-capture velocities steers so hard that the
loop amplifies rounding differences until the two runs part, which would test the loop's
sensitivity, not the ROS layer.
"""

import json
import math
import signal
import subprocess

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from _ros_util import SLIPCTL, private_domain, ros_args, ros_env, wait_until  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from experiments.cli import packaged_config  # noqa: E402
from experiments.episode import run_episode  # noqa: E402
from experiments.scenario import control_steps  # noqa: E402
from slipctl_ros.bag import bag_topics  # noqa: E402
from slipctl_ros.settings import load_node_config  # noqa: E402

# The shipped configuration of docs/integration.md: the paper's 10° traverse, mocap, the
# paper's law, the node on sim time starting on the configured path.
CONFIG = packaged_config("ros.toml")

QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)

# The paper's traverse with the slip EKF, the node on sim time starting on the configured path
# (the keys the two runs below share).
_EKF_TRAVERSE = """
seed = 1
control_period_s = 0.5
[terrain]
slope_deg = 10.0
downhill_deg = -90.0
[path]
kind = "straight"
length_m = 1.07
[controller]
kind = "paper"
[estimator]
kind = "ekf"
[ros]
use_sim_time = true
path_from_config = true
"""

# The first 3 s of it with the EKF on the IMU, the joints and visual odometry (10 Hz, 1 mm/s).
VO_CONFIG = ('name = "ros_vo"\nduration_s = 3.0\n' + _EKF_TRAVERSE
             + "[sensors.config.visual_odometry]\nenabled = true\n")

# The first 5 s of it with the EKF on the IMU and the joints and the imprint camera behind the
# rear-left wheel (images at 2 Hz from 3.3 s); the perturbed estimator model of the run's seed,
# no calibration standstill.
EKF_CONFIG = ('name = "ros_ekf"\nduration_s = 5.0\n' + _EKF_TRAVERSE
              + "[sensors.imprint]\nenabled = true\n")


class Listener:
    """A third participant that watches the node's diagnostics and commands."""

    def __init__(self, domain, ns):
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("listener", namespace=ns, context=self.ctx)
        self.diag, self.wheel, self.steer = [], [], []
        self.node.create_subscription(DiagnosticArray, "diagnostics", self.diag.append, QOS)
        self.node.create_subscription(Float64MultiArray, "wheel_controller/commands",
                                      lambda m: self.wheel.append(list(m.data)), QOS)
        self.node.create_subscription(Float64MultiArray, "steering_controller/commands",
                                      lambda m: self.steer.append(list(m.data)), QOS)
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def matched(self):
        """Both subscriptions see the node's publishers."""
        return all(sub.get_publisher_count() > 0 for sub in self.node.subscriptions)

    def spin(self):
        self.ex.spin_once(timeout_sec=0.05)

    def last(self, name):
        for arr in reversed(self.diag):
            for st in arr.status:
                if st.name == name:
                    return st.level[0], st.message, {kv.key: kv.value for kv in st.values}
        return None

    def close(self):
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture(scope="module")
def driven(tmp_path_factory):
    """One run of the loop over ROS, recorded: (config file, results, listener, output, dir)."""
    tmp = tmp_path_factory.mktemp("ros_loop")
    ros, listener, out = _drive(CONFIG, tmp, "--record", str(tmp / "bag"))
    return CONFIG, ros, listener, out, tmp


def _drive(cfg_file, tmp_path, *extra_sim):
    domain, ns = private_domain()
    env = ros_env(domain, tmp_path / "log")
    listener = Listener(domain, ns)
    node = subprocess.Popen([SLIPCTL, "ros-node", "--params", str(cfg_file), *ros_args(ns)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wait_until(listener.matched, listener.spin, 60.0, "the node's publishers")
    sim = subprocess.Popen([SLIPCTL, "ros-sim", str(cfg_file), "--lockstep", "--timeout", "60",
                            "--metrics", str(tmp_path / "ros.json"), *extra_sim, *ros_args(ns)],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_until(lambda: sim.poll() is not None, listener.spin, 180.0, "ros-sim to finish")
        sim_out = sim.stdout.read()
        assert sim.returncode == 0, sim_out
        # The bridge left after the node's last tick (at the run's end): one command per control
        # instant from t = 0 to the end. They may still be on their way to the listener.
        steps = json.loads((tmp_path / "ros.json").read_text())["steps"]
        n_commands = steps // control_steps(load_node_config(cfg_file).run) + 1
        wait_until(lambda: min(len(listener.wheel), len(listener.steer)) >= n_commands,
                   listener.spin, 30.0, f"the node's {n_commands} commands")
        # The bridge is done and its clock stands still, so the node's ticks stop with it.
        # Interrupted, the node's last command is a stop.
        node.send_signal(signal.SIGINT)
        wait_until(lambda: node.poll() is not None, listener.spin, 30.0, "the node to exit")
        node_out = node.stdout.read()
        assert node.returncode == 0, node_out
        # The stop, and the last of the diagnostics (one report per control tick, then one on
        # the way out), which the tests read.
        wait_until(lambda: min(len(listener.wheel), len(listener.steer)) > n_commands
                   and len(listener.diag) > n_commands, listener.spin, 30.0,
                   "the node's stop and last diagnostics")
        for _ in range(10):
            listener.spin()
        assert len(listener.wheel) == n_commands + 1 and listener.wheel[-1] == [0.0] * 4
    finally:
        for p in (node, sim):
            if p.poll() is None:
                p.kill()
                p.wait()
        listener.close()
    return json.loads((tmp_path / "ros.json").read_text()), listener, sim_out


def test_node_and_ros_sim_drive_the_paper_scenario_like_the_run_in_process(driven):
    paper_config, ros, diag, sim_out, tmp_path = driven
    local = run_episode(load_node_config(paper_config).run).metrics
    m = ros["metrics"]
    assert local["path_completed"] == 1.0 and m["path_completed"] == 1.0, sim_out
    assert m["duration_s"] == pytest.approx(local["duration_s"], abs=1e-6)
    for key in ("rms_distance_m", "final_distance_m", "max_distance_m"):
        assert abs(m[key] - local[key]) < 1e-6, (key, m[key], local[key])
    assert abs(m["rms_orientation_deg"] - local["rms_orientation_deg"]) < 1e-4
    # Commands came every control period: one per 0.5 s of the run, from t = 0.
    assert ros["commands_received"] == math.ceil(ros["steps"] / 5)
    # The node's own account: every pose fix (one at t = 0 and one per step) accepted, none
    # late, none rejected.
    level, _, fix = diag.last("slipctl: input pose_fix")
    assert int(fix["accepted"]) == ros["steps"] + 1
    assert fix["rejected"] == "0" and fix["late"] == "0"
    # The recorded bag holds what the bridge published, with its types.
    topics = bag_topics(tmp_path / "bag")
    ns = next(t for t in topics if t.endswith("/pose_fix"))[: -len("/pose_fix")]
    assert topics[f"{ns}/pose_fix"] == ("nav_msgs/msg/Odometry", ros["steps"] + 1)
    assert topics[f"{ns}/clock"][0] == "rosgraph_msgs/msg/Clock"
    assert topics[f"{ns}/initialpose"][0] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    assert topics[f"{ns}/sim/applied_command"][1] == ros["steps"]


def test_a_recorded_bag_replays_into_a_node(driven):
    """Play the recorded bag into a fresh node on sim time, in lockstep: the node accepts
    every message and gives the commands the recorded run applied, control tick by control
    tick."""
    paper_config, ros, _, _, tmp_path = driven
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader

    applied = []
    with Reader(tmp_path / "bag") as reader:
        conns = [c for c in reader.connections if c.topic.endswith("sim/applied_command")]
        for _, _, raw in reader.messages(connections=conns):
            applied.append(list(deserialize_message(raw, Float64MultiArray).data))
    domain, ns = private_domain()
    env = ros_env(domain, tmp_path / "log2")
    listener = Listener(domain, ns)
    # The bag's topics carry the recording's namespace; remap them into this test's.
    old_ns = next(t for t in bag_topics(tmp_path / "bag") if t.endswith("/pose_fix"))[:-9]
    remap = ["-r", f"__ns:={ns}", "-r", f"{old_ns}/pose_fix:={ns}/pose_fix",
             "-r", f"{old_ns}/clock:={ns}/clock", "-r", f"{old_ns}/initialpose:={ns}/initialpose",
             "-r", f"{old_ns}/path:={ns}/path"]
    node = subprocess.Popen([SLIPCTL, "ros-node", "--params", str(paper_config),
                             *ros_args(ns)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        wait_until(listener.matched, listener.spin, 60.0, "the node's publishers")
        play = subprocess.Popen([SLIPCTL, "ros-play", str(tmp_path / "bag"), "--lockstep",
                                 "--topics", f"{old_ns}/pose_fix", f"{old_ns}/clock",
                                 f"{old_ns}/initialpose", f"{old_ns}/path", "--wait", "20",
                                 "--ros-args", *remap], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        wait_until(lambda: play.poll() is not None, listener.spin, 120.0, "ros-play to finish")
        assert play.returncode == 0, play.stdout.read()
        node.send_signal(signal.SIGINT)
        wait_until(lambda: node.poll() is not None, listener.spin, 30.0, "the node to exit")
        for _ in range(10):
            listener.spin()
    finally:
        for p in (node, play):
            if p.poll() is None:
                p.kill()
                p.wait()
        listener.close()
    _, _, fix = listener.last("slipctl: input pose_fix")
    assert int(fix["accepted"]) == ros["steps"] + 1 and fix["rejected"] == "0"
    # The commands of the control ticks (every 5th step), then the stop on exit. The node
    # drains its queues at each tick and the bag keeps each message before the clock tick it
    # belongs to, so the replay reproduces the run's commands to the last bit.
    wheel = np.array(listener.wheel)
    rec = np.array(applied)[::5, 4:]
    assert wheel.shape == (len(rec) + 1, 4)
    np.testing.assert_allclose(wheel[:-1], rec, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(wheel[-1], 0.0)


def test_the_bridge_publishes_visual_odometry_and_the_node_takes_it(tmp_path):
    """With the simulator's visual odometry on, the bridge publishes every reading on
    `visual_odometry` (geometry_msgs/TwistStamped in the bag) and the node, an EKF for which the
    topic is optional, takes each one in time."""
    cfg_file = tmp_path / "vo.toml"
    cfg_file.write_text(VO_CONFIG)
    ros, diag, sim_out = _drive(cfg_file, tmp_path, "--record", str(tmp_path / "bag"))
    assert ros["commands_received"] == math.ceil(ros["steps"] / 5), sim_out
    # One reading at t = 0 and one per step, each accepted, none late or rejected.
    _, _, vo = diag.last("slipctl: input visual_odometry")
    assert int(vo["accepted"]) == ros["steps"] + 1
    assert vo["rejected"] == "0" and vo["late"] == "0" and vo["required"] == "false"
    topics = bag_topics(tmp_path / "bag")
    name = next(t for t in topics if t.endswith("/visual_odometry"))
    assert topics[name] == ("geometry_msgs/msg/TwistStamped", ros["steps"] + 1)


@pytest.mark.parametrize("visual_odometry", [False, True], ids=["imu_joints_imprint", "and_vo"])
def test_the_node_with_the_ekf_drives_like_the_run_in_process(tmp_path, visual_odometry):
    """The slip EKF in the node, fed by `ros-sim --lockstep`, gives the commands and the path
    of the run in process (5 s of the traverse, with and without visual odometry).

    The filter gets the same inputs both ways: the model perturbed by the run's seed, the start
    pose at the instant of the first samples, each stamp's messages in the sensors' order, the
    imprint camera with the simulator's track offset. (Stamped 1 µs early, the start pose added
    a prediction the run does not make, and the EKF adds the start-slip uncertainty of wheels
    at rest at every prediction: here the path error was 15.7 mm against 20.7 mm in process,
    5.02 against 4.74 mm with visual odometry. Without the track offset the filter took an
    image at 3.8 s that the run rejects as laid during the start: 20.0 against 20.7 mm.)

    What still differs is legitimate: times in integer nanoseconds offset by 1 s (~1e-16 s),
    and `initialpose` has no steering angles, so the node's filter starts its steering at
    0 ± 1° where the run gives it the true angles ± 0.2°; that moves the steering states of the
    first estimate by 6e-4 rad and nothing after (the servo model reaches the commanded angle
    within the next prediction). Measured: commands equal to ~1e-13, path errors to ~1e-16 m.
    The images are rendered from the true state in float32 and rounded to gray levels, so a
    difference that small can flip a pixel and move an image's reading (by 2e-7 in a command,
    once, between two runs over ROS): hence the tolerances of 1e-6 (m, rad, rad/s).
    """
    cfg = EKF_CONFIG + ("[sensors.config.visual_odometry]\nenabled = true\n"
                        if visual_odometry else "")
    cfg_file = tmp_path / "ekf.toml"
    cfg_file.write_text(cfg)
    local = run_episode(load_node_config(cfg_file).run)
    ros, diag, sim_out = _drive(cfg_file, tmp_path)
    m, lm = ros["metrics"], local.metrics
    assert ros["steps"] == len(local.timeseries["t_s"]) - 1 == 50, sim_out
    assert lm["imprint_images"] >= 2
    for key in ("rms_distance_m", "final_distance_m", "max_distance_m"):
        assert abs(m[key] - lm[key]) < 1e-6, (key, m[key], lm[key])
    assert abs(m["rms_orientation_deg"] - lm["rms_orientation_deg"]) < 1e-4
    # The commands of the control ticks (every 5th step, from t = 0); then come the command of
    # the tick at the run's end (5 s), which the run in process does not compute, and the stop.
    ts = local.timeseries
    for got, col in ((diag.steer, "cmd_steer{}_rad"), (diag.wheel, "cmd_omega{}_radps")):
        want = np.stack([ts[col.format(w)][1::5] for w in (1, 2, 3, 4)], axis=-1)
        assert len(got) == len(want) + 2 == 12
        np.testing.assert_allclose(np.array(got)[:-2], want, rtol=0, atol=1e-6)
    # Every message in time: none late, none rejected.
    topics = ["imu", "joint_states", "imprint/image"] + (["visual_odometry"] if visual_odometry
                                                         else [])
    for topic in topics:
        _, _, v = diag.last(f"slipctl: input {topic}")
        assert v["late"] == "0" and v["rejected"] == "0" and int(v["accepted"]) > 0, (topic, v)
