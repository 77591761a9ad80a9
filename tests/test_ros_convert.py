"""ROS messages ↔ slipctl types: round trips, conventions and the rejection of bad messages."""

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("sensor_msgs.msg")

from geometry_msgs.msg import TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from sensor_msgs.msg import Image, Imu, JointState  # noqa: E402

from slipctl.imprint_camera import ImprintCamera  # noqa: E402
from slipctl.messages import (  # noqa: E402
    ACCEL,
    GYRO,
    MOTOR_TORQUE,
    POSE_FIX,
    STEERING_ENCODERS,
    VISUAL_ODOMETRY,
    WHEEL_ENCODERS,
    ImageFrame,
    Measurement,
)
from slipctl.path import ArcPath, StraightPath  # noqa: E402
from slipctl.types import SlipState, VehicleState, WheelCommand  # noqa: E402
from slipctl_ros import convert  # noqa: E402
from slipctl_ros.core import Diagnostic  # noqa: E402

STD = convert.SensorStd()
STEER = ("steer_1", "steer_2", "steer_3", "steer_4")
WHEEL = ("wheel_1", "wheel_2", "wheel_3", "wheel_4")
ONES = (1.0, 1.0, 1.0, 1.0)


def test_time_round_trips_in_integer_nanoseconds():
    for t_ns in (0, 1, 999_999_999, 1_000_000_000, 1_234_567_890_123):
        assert convert.stamp_ns(convert.time_msg(t_ns)) == t_ns
    m = convert.time_msg(2_500_000_001)
    assert (m.sec, m.nanosec) == (2, 500_000_001)


def test_imu_round_trip_and_not_provided_parts():
    g = Measurement(GYRO, 1.25, [0.01, -0.02, 0.3], [0.001, 0.002, 0.003])
    a = Measurement(ACCEL, 1.25, [0.1, 1.7, 9.6], 0.02)
    parts, problems = convert.imu_in(convert.imu_out(g, a, 1_250_000_000, "base_link"), STD)
    assert problems == []
    assert parts == [g, a]  # same sensor, time, values and std
    parts, problems = convert.imu_in(convert.imu_out(g, None, 1_250_000_000, "base_link"), STD)
    assert parts == [g] and problems == []


def test_imu_zero_covariance_means_unknown_and_takes_the_default():
    m = Imu()
    m.angular_velocity.z = 0.5
    m.linear_acceleration.z = 9.81
    parts, problems = convert.imu_in(m, STD)
    assert problems == []
    np.testing.assert_allclose(parts[0].std, STD.gyro_radps)
    np.testing.assert_allclose(parts[1].std, STD.accel_mps2)


def test_imu_with_nan_or_a_bad_covariance_is_rejected_part_by_part():
    m = convert.imu_out(Measurement(GYRO, 0.0, [0.0, 0.0, math.nan], 0.01),
                        Measurement(ACCEL, 0.0, [0.0, 0.0, 9.8], 0.02), 0, "base_link")
    parts, problems = convert.imu_in(m, STD)
    assert [p.sensor for p in parts] == [ACCEL]
    assert problems == ["imu: angular_velocity is not finite"]
    m.angular_velocity.z = 0.0
    m.angular_velocity_covariance[4] = -2.0
    parts, problems = convert.imu_in(m, STD)
    assert [p.sensor for p in parts] == [ACCEL] and "negative variance" in problems[0]
    m.angular_velocity_covariance[4] = math.nan
    assert convert.imu_in(m, STD)[1] == ["imu: angular_velocity covariance is not finite"]


def test_joint_states_round_trip_with_signs():
    signs = (1.0, -1.0, -1.0, 1.0)
    steer = Measurement(STEERING_ENCODERS, 2.0, [0.1, 0.2, -0.3, 0.4], STD.steer_rad)
    rate = Measurement(WHEEL_ENCODERS, 2.0, [0.9, 0.8, 0.7, 0.6], STD.wheel_rate_radps)
    torque = Measurement(MOTOR_TORQUE, 2.0, [0.5, 0.4, 0.3, 0.2], STD.torque_Nm)
    msgs = convert.joint_states_out([steer, rate, torque], 2_000_000_000, STEER, WHEEL, signs,
                                    signs)
    assert [list(m.name) for m in msgs] == [list(STEER), list(WHEEL)]
    # A right wheel whose joint axis points the other way reports the opposite sign ...
    assert msgs[1].velocity[1] == pytest.approx(-0.8)
    got = []
    for m in msgs:
        parts, problems = convert.joint_states_in(m, STEER, WHEEL, signs, signs, STD)
        assert problems == []
        got += parts
    # ... and comes back in slipctl's convention.
    assert got == [steer, rate, torque]


def test_joint_states_in_one_message_in_any_joint_order_with_extra_joints():
    m = JointState()
    m.name = ["wheel_4", "steer_2", "mast", "steer_1", "wheel_1", "steer_4", "wheel_3",
              "steer_3", "wheel_2"]
    m.position = [9.0, 0.2, 5.0, 0.1, 9.0, 0.4, 9.0, 0.3, 9.0]   # wheel angles are not used
    m.velocity = [0.4, 0.0, 0.0, 0.0, 0.1, 0.0, 0.3, 0.0, 0.2]
    parts, problems = convert.joint_states_in(m, STEER, WHEEL, ONES, ONES, STD)
    assert problems == []
    assert [p.sensor for p in parts] == [STEERING_ENCODERS, WHEEL_ENCODERS]
    np.testing.assert_array_equal(parts[0].value, [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(parts[1].value, [0.1, 0.2, 0.3, 0.4])


@pytest.mark.parametrize("edit, reason", [
    (lambda m: setattr(m, "velocity", [1.0, 2.0]), "velocity has 2 entries for 8 names"),
    (lambda m: setattr(m, "name", [*STEER, *WHEEL[:3], "steer_1"]), "named twice"),
])
def test_joint_states_with_wrong_lengths_or_duplicates_are_rejected_whole(edit, reason):
    m = JointState()
    m.name = [*STEER, *WHEEL]
    m.position = [0.0] * 8
    m.velocity = [0.5] * 8
    edit(m)
    parts, problems = convert.joint_states_in(m, STEER, WHEEL, ONES, ONES, STD)
    assert parts == [] and reason in problems[0]


def test_joint_states_group_with_a_missing_joint_or_nan_is_rejected_alone():
    m = JointState()
    m.name = [*STEER, *WHEEL[:3]]
    m.position = [0.0] * 7
    m.velocity = [0.5] * 7
    parts, problems = convert.joint_states_in(m, STEER, WHEEL, ONES, ONES, STD)
    assert [p.sensor for p in parts] == [STEERING_ENCODERS]
    assert problems == ["joint_states: velocity of wheel_4 missing"]
    m.name = [*STEER, *WHEEL]
    m.position = [0.0, math.nan, 0.0, 0.0] + [0.0] * 4
    m.velocity = [0.5] * 8
    parts, problems = convert.joint_states_in(m, STEER, WHEEL, ONES, ONES, STD)
    assert [p.sensor for p in parts] == [WHEEL_ENCODERS]
    assert "position of steer_1, steer_2, steer_3, steer_4 is not finite" in problems[0]


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.9, math.pi - 1e-9])
def test_pose_fix_round_trip(yaw):
    fix = Measurement(POSE_FIX, 3.5, [0.4, -0.2, yaw], [0.005, 0.006, 0.01])
    msg = convert.pose_fix_out(fix, 3_500_000_000, "odom", "base_link")
    parts, problems = convert.pose_fix_in(msg, "odom", STD)
    assert problems == []
    np.testing.assert_allclose(parts[0].value, fix.value, atol=1e-12)
    np.testing.assert_allclose(parts[0].std, fix.std, rtol=1e-12)
    assert parts[0].t_s == 3.5


def test_pose_fix_in_a_wrong_frame_or_with_a_bad_quaternion_is_rejected():
    msg = convert.pose_fix_out(Measurement(POSE_FIX, 0.0, [0, 0, 0], 0.01), 0, "map", "base_link")
    assert convert.pose_fix_in(msg, "odom", STD)[1] == ["pose_fix: frame 'map' is not 'odom'"]
    msg.header.frame_id = "odom"
    msg.pose.pose.orientation.w = 0.5
    assert "quaternion norm" in convert.pose_fix_in(msg, "odom", STD)[1][0]
    msg.pose.pose.orientation.w = 1.0
    msg.pose.pose.position.x = math.inf
    assert convert.pose_fix_in(msg, "odom", STD)[1] == ["pose_fix: pose is not finite"]


def test_pose_fix_without_covariance_takes_the_defaults():
    m = Odometry()
    m.header.frame_id = "odom"
    m.pose.pose.orientation.w = 1.0
    parts, _ = convert.pose_fix_in(m, "odom", STD)
    np.testing.assert_allclose(parts[0].std, [STD.position_m, STD.position_m, STD.yaw_rad])
    # A noise-free fix (variances 0 beside the unmeasured z, roll, pitch) is not rejected.
    m = convert.pose_fix_out(Measurement(POSE_FIX, 0.0, [0, 0, 0], 0.0), 0, "odom", "base_link")
    parts, problems = convert.pose_fix_in(m, "odom", STD)
    assert problems == [] and parts[0].std[0] == STD.position_m


def test_visual_odometry_round_trip_with_the_configured_std():
    std = convert.SensorStd(ground_velocity_mps=0.002)
    vo = Measurement(VISUAL_ODOMETRY, 4.25, [0.042, -0.004], 0.002)
    msg = convert.visual_odometry_out(vo, 4_250_000_000, "base_link")
    assert isinstance(msg, TwistStamped) and msg.header.frame_id == "base_link"
    assert (msg.twist.linear.x, msg.twist.linear.y) == (0.042, -0.004)
    parts, problems = convert.visual_odometry_in(msg, "base_link", std)
    assert problems == []
    assert parts == [vo]  # sensor, time, (v_x, v_y) and the std of the configuration
    # The message has no covariance: the std is the node's default, 1 mm/s as the simulator's.
    from sim.sensors import VisualOdometryConfig

    assert STD.ground_velocity_mps == VisualOdometryConfig().noise_std_mps == 0.001
    np.testing.assert_array_equal(convert.visual_odometry_in(msg, "base_link", STD)[0][0].std,
                                  [0.001, 0.001])
    for frame in ("", "/base_link"):
        msg.header.frame_id = frame
        assert convert.visual_odometry_in(msg, "base_link", std) == ([vo], [])


def test_the_node_takes_the_std_of_visual_odometry_from_the_sensors_configuration():
    from slipctl_ros.node import build_parts
    from slipctl_ros.settings import load_node_config

    cfg = load_node_config(None, ["estimator.kind=mocap",
                                  "sensors.config.visual_odometry.noise_std_mps=0.003"])
    assert build_parts(cfg).std.ground_velocity_mps == 0.003


def test_visual_odometry_in_a_wrong_frame_or_not_finite_is_rejected():
    msg = convert.visual_odometry_out(Measurement(VISUAL_ODOMETRY, 1.0, [0.04, 0.0], 0.001),
                                      1_000_000_000, "odom")
    assert convert.visual_odometry_in(msg, "base_link", STD) == (
        [], ["visual_odometry: frame 'odom' is not 'base_link'"])
    msg.header.frame_id = "base_link"
    for x, y in ((math.nan, 0.0), (0.04, math.inf)):
        msg.twist.linear.x, msg.twist.linear.y = x, y
        assert convert.visual_odometry_in(msg, "base_link", STD) == (
            [], ["visual_odometry: velocity is not finite"])


def test_image_round_trip_with_row_padding_and_rejections():
    cam = ImprintCamera(px_per_m=2000.0, image_size=(32, 48))
    img = np.random.default_rng(1).integers(0, 256, (32, 48), dtype=np.uint8)
    msg = convert.image_out(ImageFrame(1.0, 1, img, cam), 1_000_000_000)
    parts, problems = convert.image_in(msg, cam, 1)
    assert problems == [] and parts[0].wheel_index == 1
    np.testing.assert_array_equal(parts[0].image, img)
    padded = np.zeros((32, 52), np.uint8)
    padded[:, :48] = img
    msg.step, msg.data = 52, padded.tobytes()
    np.testing.assert_array_equal(convert.image_in(msg, cam, 1)[0][0].image, img)
    msg.encoding = "rgb8"
    assert "encoding" in convert.image_in(msg, cam, 1)[1][0]
    bad = Image(height=32, width=40, encoding="mono8", step=40, data=bytes(32 * 40))
    assert "size 32x40" in convert.image_in(bad, cam, 1)[1][0]
    short = Image(height=32, width=48, encoding="mono8", step=48, data=bytes(100))
    assert "bytes do not fit" in convert.image_in(short, cam, 1)[1][0]


def test_path_round_trip_straight_and_arc():
    straight = StraightPath((0.1, -0.2), 0.3, 1.07)
    msg = convert.path_out(straight, 0, "odom")
    assert len(msg.poses) == 2
    path, problems = convert.path_in(msg, "odom", 0.3)
    assert problems == []
    for s in (0.0, 0.5, 1.07):
        p, q = path.point_at(s), straight.point_at(s)
        assert math.hypot(p.x_m - q.x_m, p.y_m - q.y_m) < 1e-12
    arc = ArcPath.from_start((0.0, 0.0), 0.0, 2.0, 1.5)
    path, problems = convert.path_in(convert.path_out(arc, 0, "odom", spacing_m=0.05), "odom", 0.3)
    assert problems == [] and path.length_m == pytest.approx(1.5, rel=1e-3)
    # The polyline through points 5 cm apart on a 2 m radius strays by < r(1 - cos(Δ/2r)).
    for s in np.linspace(0.0, 1.5, 31):
        p = arc.point_at(float(s))
        assert abs(path.project(p.x_m, p.y_m).l_e_m) < 2.0 * (1 - math.cos(0.05 / 4.0)) + 1e-9


def test_bad_paths_are_rejected_and_an_empty_path_clears():
    msg = convert.path_out(StraightPath((0.0, 0.0), 0.0, 1.0), 0, "odom")
    msg.poses = msg.poses[:1]
    assert convert.path_in(msg, "odom", 0.3) == (None, ["path: fewer than two distinct points"])
    msg.poses = []
    assert convert.path_in(msg, "odom", 0.3) == (None, [])
    back = convert.path_out(StraightPath((0.0, 0.0), 0.0, 1.0), 0, "odom")
    back.poses = [back.poses[0], back.poses[1], back.poses[0]]
    path, problems = convert.path_in(back, "odom", 0.3)
    assert path is None and "turns back" in problems[0]
    back.header.frame_id = "map"
    assert "frame 'map'" in convert.path_in(back, "odom", 0.3)[1][0]
    nan = convert.path_out(StraightPath((0.0, 0.0), 0.0, 1.0), 0, "odom")
    nan.poses[1].pose.position.y = math.nan
    assert convert.path_in(nan, "odom", 0.3) == (None, ["path: a point is not finite"])
    assert isinstance(nan, PathMsg)


def test_commands_follow_the_forward_command_convention():
    cmd = WheelCommand([0.1, 0.2, -0.3, -0.4], [1.0, 2.0, 3.0, 4.0])
    steer, wheel = convert.commands_out(cmd, ONES, (1.0, 1.0, -1.0, -1.0))
    assert list(steer.data) == [0.1, 0.2, -0.3, -0.4]
    assert list(wheel.data) == [1.0, 2.0, -3.0, -4.0]
    assert len(steer.layout.dim) == 0  # plain arrays, as forward_command_controller expects
    assert convert.commands_in(steer, wheel) is not None
    steer.data = [0.0, 0.0, 0.0]
    assert convert.commands_in(steer, wheel) is None


def test_slip_state_layout():
    slip = SlipState([0.1, 0.2, 0.3, 0.4], [-0.1, -0.2, -0.3, -0.4], 0.05)
    msg = convert.slip_out(slip)
    assert list(msg.data) == pytest.approx([0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4, 0.05])
    assert msg.layout.dim[0].size == 9 and msg.layout.dim[0].label.startswith("s1,")
    back = convert.slip_in(msg)
    np.testing.assert_array_equal(back.slip_angle_rad, slip.slip_angle_rad)


def test_odometry_of_the_estimate():
    cov = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]) * 1e-4
    state = VehicleState(0.5, -0.1, 2.5, 0.04, -0.01, 0.02, cov=cov)
    msg = convert.odom_out(state, 7, "odom", "base_link")
    assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
    back = convert.odom_state(msg)
    for f in ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps"):
        assert getattr(back, f) == pytest.approx(getattr(state, f), abs=1e-12)
    pc = np.asarray(msg.pose.covariance).reshape(6, 6)
    tc = np.asarray(msg.twist.covariance).reshape(6, 6)
    assert (pc[0, 0], pc[1, 1], pc[5, 5], pc[2, 2]) == pytest.approx((1e-4, 2e-4, 3e-4, 0.0))
    assert (tc[0, 0], tc[1, 1], tc[5, 5]) == pytest.approx((4e-4, 5e-4, 6e-4))


def _rotation(q) -> np.ndarray:
    """Body → world rotation of a unit quaternion (x, y, z, w), straight from its components."""
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("roll_deg, pitch_deg", [(0.0, 10.0), (0.0, -10.0), (5.0, 8.0)])
def test_odometry_orientation_has_slipctl_attitude(roll_deg, pitch_deg):
    from slipctl.attitude import attitude_matrix

    roll, pitch, yaw = math.radians(roll_deg), math.radians(pitch_deg), 0.3
    state = VehicleState(0.5, -0.1, yaw, roll_rad=roll, pitch_rad=pitch)
    msg = convert.odom_out(state, 7, "odom", "base_link")
    r = _rotation(msg.pose.pose.orientation)
    # Nose up (pitch > 0) turns body x upward: its world z is sin(pitch).
    assert r[2, 0] == pytest.approx(math.sin(pitch), abs=1e-12)
    assert math.copysign(1.0, r[2, 0]) == math.copysign(1.0, pitch_deg)
    np.testing.assert_allclose(r, attitude_matrix(yaw, roll, pitch), rtol=0, atol=1e-12)
    back = convert.odom_state(msg)
    assert (back.roll_rad, back.pitch_rad, back.yaw_rad) == pytest.approx((roll, pitch, yaw),
                                                                          abs=1e-12)


@pytest.mark.parametrize("downhill_rad", [math.pi, -math.pi / 2, 2.5])
def test_the_bridge_publishes_the_true_attitude(downhill_rad):
    from sim.attitude import body_axes
    from sim.equilibrium import ForceBalanceSlipModel
    from sim.simulator import InitialPose, Simulator
    from sim.terrain import PlaneTerrain
    from slipctl.params import RoverParams, SoilParams
    from slipctl_ros.sim_bridge import truth_odom

    terrain = PlaneTerrain(slope_rad=math.radians(10.0), downhill_rad=downhill_rad)
    sim = Simulator(RoverParams.ishigami_testbed(), terrain, SoilParams.ding_simulant_testbed(),
                    ForceBalanceSlipModel(), initial=InitialPose(yaw_rad=0.2))
    t = sim.truth
    msg = truth_odom(t, 5, "odom", "base_link")
    # The quaternion turns body axes where the simulator has them on its terrain.
    expected = body_axes(t.yaw_rad, *terrain.gradient(t.x_m, t.y_m))
    np.testing.assert_allclose(_rotation(msg.pose.pose.orientation), expected, rtol=0, atol=1e-12)
    back = convert.odom_state(msg)
    assert (back.roll_rad, back.pitch_rad) == pytest.approx((t.roll_rad, t.pitch_rad), abs=1e-12)


def test_diagnostics_message():
    msg = convert.diagnostics_out([Diagnostic("slipctl: control", 2, "stopped", {"a": "1"})], 5,
                                  "/slipctl")
    st = msg.status[0]
    assert st.level == b"\x02" and st.name == "slipctl: control" and st.hardware_id == "/slipctl"
    assert [(kv.key, kv.value) for kv in st.values] == [("a", "1")]


def test_initial_pose_round_trip():
    from slipctl_ros.core import initial_state

    start = initial_state(0.01, 0.02, -0.5, np.diag([1e-4, 2e-4, 3e-4]))
    msg = convert.initial_pose_out(start, 10, "odom")
    assert convert.yaw_of(msg.pose.pose.orientation) == pytest.approx(-0.5)
    c = np.asarray(msg.pose.covariance).reshape(6, 6)
    assert (c[0, 0], c[1, 1], c[5, 5]) == pytest.approx((1e-4, 2e-4, 3e-4))


@pytest.fixture
def ros_context(monkeypatch):
    """An rclpy context of its own on a private domain, for a bridge built in the test."""
    import rclpy
    from _ros_util import private_domain

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=private_domain()[0])
    yield ctx
    rclpy.shutdown(context=ctx)


#: A node tick of one and a half simulator steps; the control period is three steps.
HALF_STEP_TICK = ["sim.dt_s=0.05", "ros.estimator_period_s=0.075", "control_period_s=0.15",
                  "duration_s=0.6"]


@pytest.mark.parametrize("lockstep", [False, True], ids=["real_time", "lockstep"])
def test_the_bridge_refuses_a_control_period_that_is_not_whole_steps(ros_context, lockstep):
    from experiments.scenario import check_config
    from slipctl.errors import ConfigError
    from slipctl_ros.settings import load_node_config
    from slipctl_ros.sim_bridge import SimBridge

    cfg = load_node_config(None, ["sim.dt_s=0.03"])  # 0.5 s is 16.7 steps
    with pytest.raises(ConfigError) as in_process:
        check_config(cfg.run)
    with pytest.raises(ConfigError, match=r"'control_period_s' = 0.5 must be a whole multiple "
                                          r"\(>= 1\) of 'sim.dt_s' = 0.03") as bridged:
        SimBridge(cfg, lockstep=lockstep, context=ros_context)
    assert str(bridged.value) == str(in_process.value)


@pytest.mark.parametrize("sets, period", [
    (HALF_STEP_TICK, "0.075"),
    # Off by 1e-7 steps: the tolerance is the run's, not a looser one of the bridge's own.
    (["ros.estimator_period_s=0.10000001"], "0.10000001"),
], ids=["half_step", "near_whole"])
def test_in_lockstep_the_bridge_refuses_a_tick_that_is_not_whole_steps(ros_context, sets,
                                                                       period):
    from slipctl.errors import ConfigError
    from slipctl_ros.settings import load_node_config
    from slipctl_ros.sim_bridge import SimBridge

    cfg = load_node_config(None, sets)
    with pytest.raises(ConfigError, match=rf"'ros.estimator_period_s' = {period} must be a "
                                          rf"whole multiple \(>= 1\) of 'sim.dt_s' = "):
        SimBridge(cfg, lockstep=True, context=ros_context)


def test_in_real_time_the_bridge_steps_the_simulator_whatever_the_tick(ros_context):
    # Real time does not count the node's ticks: a tick of 1.5 steps is accepted and the
    # clock still advances by one step per simulator step (the node's timer fires at the steps
    # that reach its instants).
    from slipctl_ros.settings import load_node_config
    from slipctl_ros.sim_bridge import SimBridge

    bridge = SimBridge(load_node_config(None, HALF_STEP_TICK), rate=1e4, context=ros_context)
    try:
        assert bridge.steps_per_tick is None and bridge.steps_per_control == 3
        clocks: list[int] = []
        publish_clock = bridge._publish_clock

        def record(t_ns: int) -> None:
            clocks.append(t_ns)
            publish_clock(t_ns)

        bridge._publish_clock = record  # type: ignore[method-assign]
        bridge.start = lambda spin: None  # type: ignore[method-assign]  # no node to wait for
        res = bridge.run(lambda s: None)
    finally:
        bridge.destroy_node()
    assert res.steps == 12
    np.testing.assert_allclose(res.timeseries["t_s"], 0.05 * np.arange(13), rtol=0, atol=1e-12)
    assert clocks[0] == bridge.t0_ns and set(np.diff(clocks)) == {50_000_000}



def test_a_covariance_that_starts_negative_but_not_at_minus_one_is_rejected():
    m = Imu()
    m.angular_velocity.z = 0.5
    m.angular_velocity_covariance = [-0.5, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4]
    parts, problems = convert.imu_in(m, STD)
    assert [p.sensor for p in parts] == [ACCEL]
    assert problems == ["imu: angular_velocity covariance has a negative variance"]


def test_an_image_whose_rows_are_shorter_than_its_width_is_rejected():
    cam = ImprintCamera(px_per_m=2000.0, image_size=(32, 48))
    msg = Image(height=32, width=48, encoding="mono8", step=40, data=bytes(32 * 40))
    assert convert.image_in(msg, cam, 1) == (
        [], ["imprint/image: 1280 bytes do not fit step 40 x 32 rows"])


def test_joint_state_fields_must_match_the_names_even_when_four_long():
    m = JointState()
    m.name = [*STEER, "arm_1", "arm_2"]
    m.position = [0.1, 0.2, 0.3, 0.4]
    assert convert.joint_states_in(m, STEER, WHEEL, ONES, ONES, STD) == (
        [], ["joint_states: position has 4 entries for 6 names"])


def test_a_curved_path_is_sent_with_poses_no_farther_apart_than_the_spacing():
    arc = ArcPath.from_start((0.0, 0.0), 0.0, 2.0, 1.5)
    msg = convert.path_out(arc, 0, "odom", spacing_m=0.07)
    xy = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses])
    gaps = np.hypot(*np.diff(xy, axis=0).T)
    assert len(msg.poses) == 23 and np.all(gaps <= 0.07)


def test_commands_with_a_non_finite_wheel_rate_are_refused():
    steer, wheel = convert.commands_out(WheelCommand(np.zeros(4), np.ones(4)), ONES, ONES)
    wheel.data = [1.0, math.inf, 1.0, 1.0]
    assert convert.commands_in(steer, wheel) is None
    wheel.data = [1.0, 1.0, 1.0, 1.0]
    steer.data = [0.0, math.nan, 0.0, 0.0]
    assert convert.commands_in(steer, wheel) is None



def test_ros_arguments_are_split_off_at_ros_args():
    from slipctl_ros.node import split_ros_args

    assert split_ros_args(["--params", "a.toml", "--ros-args", "-r", "imu:=/imu/data"]) == (
        ["--params", "a.toml"], ["slipctl", "--ros-args", "-r", "imu:=/imu/data"])
    assert split_ros_args(["--set", "x=1"]) == (["--set", "x=1"], ["slipctl"])


def test_the_node_takes_the_imaged_wheel_and_the_steering_std_from_the_configuration():
    from slipctl_ros.node import build_parts
    from slipctl_ros.settings import load_node_config

    cfg = load_node_config(None, ["estimator.kind=mocap", "sensors.imprint.enabled=true",
                                  "sensors.imprint.wheel=3",
                                  "sensors.config.steering_encoders.noise_std_rad=0.004"])
    parts = build_parts(cfg)
    assert parts.imprint_wheel_index == 2 and parts.camera is not None
    assert parts.std.steer_rad == 0.004
    # The camera's track offset dates each image: the node's is the run's.
    assert parts.camera.track_offset_m == pytest.approx(0.128, abs=5e-4)
    cfg = load_node_config(None, ["estimator.kind=mocap", "sensors.imprint.enabled=true",
                                  "sensors.imprint.track_offset_m=0.07"])
    assert build_parts(cfg).camera.track_offset_m == 0.07
