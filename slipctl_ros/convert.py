"""ROS 2 messages to and from slipctl's types (docs/integration.md has the tables).

Inputs: ``sensor_msgs/Imu`` → gyro and accelerometer :class:`~slipctl.messages.Measurement`;
``sensor_msgs/JointState`` → steering encoders (positions of the steering joints), wheel
encoders (velocities of the wheel joints) and motor torque (efforts of the wheel joints);
``nav_msgs/Odometry`` → pose fix (x, y, yaw); ``geometry_msgs/TwistStamped`` → visual odometry
(v_x, v_y); ``sensor_msgs/Image`` (mono8) → :class:`~slipctl.messages.ImageFrame`;
``nav_msgs/Path`` → :class:`~slipctl.path.PolylinePath`.
Each ``*_in`` function returns the converted parts and the reasons any part was rejected
(wrong lengths, NaN or infinity, missing joints, wrong frame or encoding); it never raises for a
bad message.

Outputs: :class:`~slipctl.types.WheelCommand` → two ``std_msgs/Float64MultiArray`` (the
ros2_control forward-command convention); :class:`~slipctl.types.SlipState` → one
``Float64MultiArray`` (s1..s4, β1..β4, β0); :class:`~slipctl.types.VehicleState` →
``nav_msgs/Odometry``; :class:`~slipctl_ros.core.Diagnostic` → ``diagnostic_msgs``.

Standard deviations: a message's covariance gives them where it has one (diagonal, square
root); a covariance of zeros means "unknown" (sensor_msgs/Imu) and the configured defaults
(:class:`SensorStd`) are used; element 0 = −1 means "not provided" and the part is skipped.
``JointState`` and ``TwistStamped`` have no covariance, so their parts always carry the
defaults.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import Image, Imu, JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from sim.sensors import VisualOdometryConfig
from slipctl.errors import SlipctlError
from slipctl.imprint_camera import ImprintCamera
from slipctl.messages import (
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
from slipctl.path import Path, PolylinePath
from slipctl.types import SlipState, VehicleState, WheelCommand
from slipctl_ros.core import Diagnostic

#: Label of the one dimension of ``slip_state``.
SLIP_STATE_LABEL = "s1,s2,s3,s4,beta1_rad,beta2_rad,beta3_rad,beta4_rad,beta0_rad"

Parts = tuple[list[Any], list[str]]


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorStd:
    """Standard deviations used where a message carries none (SI units, rad).

    The defaults are the simulator's sensors' (:mod:`sim.sensors`); a node takes them from the
    configuration's ``[sensors.config]``. ``ground_velocity_mps`` is the visual odometry's, per
    axis: 1 mm/s, :class:`~sim.sensors.VisualOdometryConfig`'s ``noise_std_mps``.
    """

    gyro_radps: float = math.radians(0.1)
    accel_mps2: float = 0.02
    steer_rad: float = math.radians(0.1)
    wheel_rate_radps: float = 0.005
    torque_Nm: float = 0.02
    position_m: float = 0.005
    yaw_rad: float = math.radians(0.5)
    ground_velocity_mps: float = VisualOdometryConfig().noise_std_mps


# --- time ------------------------------------------------------------------------------


def stamp_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def time_msg(t_ns: int) -> Time:
    """Integer nanoseconds (≥ 0) → ``builtin_interfaces/Time``."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def _t_s(stamp: Any) -> float:
    return stamp_ns(stamp) * 1e-9


# --- inputs ------------------------------------------------------------------------------


def _std_from_cov(cov: Any, idx: Sequence[int], default: float, what: str) -> np.ndarray | str | None:
    """Standard deviations from the diagonal entries ``idx`` of a row-major covariance.

    Returns None when the covariance says "not provided" (element 0 = −1), a reason string
    when it is unusable (not finite, a negative variance), else the stds, with ``default``
    where a variance is 0 ("unknown", as sensor_msgs/Imu defines an all-zero covariance).
    """
    c = np.asarray(cov, dtype=float)
    if c.size and c[0] == -1.0:
        return None
    if not np.all(np.isfinite(c)):
        return f"{what} covariance is not finite"
    d = c[list(idx)]
    if np.any(d < 0):
        return f"{what} covariance has a negative variance"
    return np.where(d > 0, np.sqrt(np.maximum(d, 0.0)), default)


def _vec3(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def imu_in(msg: Imu, std: SensorStd) -> Parts:
    """``sensor_msgs/Imu`` → gyro and accelerometer measurements (body axes, REP 103/145).

    The orientation is not used. ``linear_acceleration`` is the specific force (+g on z at
    rest), as :data:`slipctl.messages.ACCEL`.
    """
    t = _t_s(msg.header.stamp)
    out: list[Any] = []
    problems: list[str] = []
    for sensor, vec, cov, default, what in (
            (GYRO, msg.angular_velocity, msg.angular_velocity_covariance, std.gyro_radps,
             "angular_velocity"),
            (ACCEL, msg.linear_acceleration, msg.linear_acceleration_covariance, std.accel_mps2,
             "linear_acceleration")):
        s = _std_from_cov(cov, (0, 4, 8), default, what)
        if s is None:
            continue
        if isinstance(s, str):
            problems.append(f"imu: {s}")
            continue
        v = _vec3(vec)
        if not np.all(np.isfinite(v)):
            problems.append(f"imu: {what} is not finite")
            continue
        out.append(Measurement(sensor, t, v, s))
    return out, problems


def joint_states_in(msg: JointState, steer_joints: Sequence[str], wheel_joints: Sequence[str],
                    steer_signs: Sequence[float], wheel_signs: Sequence[float],
                    std: SensorStd) -> Parts:
    """``sensor_msgs/JointState`` → steering encoders, wheel encoders and motor torque.

    Each group is taken only when all four of its joints are named and the field is
    filled; other joints are ignored. ``position``, ``velocity`` and ``effort`` must each be
    empty or as long as ``name`` (else the whole message is rejected); a group with a missing
    joint or a non-finite value is rejected and the other groups still used.
    """
    t = _t_s(msg.header.stamp)
    names = list(msg.name)
    n = len(names)
    fields = {"position": np.asarray(msg.position, float), "velocity": np.asarray(msg.velocity, float),
              "effort": np.asarray(msg.effort, float)}
    for k, a in fields.items():
        if a.size not in (0, n):
            return [], [f"joint_states: {k} has {a.size} entries for {n} names"]
    if len(set(names)) != n:
        return [], ["joint_states: a joint is named twice"]
    index = {name: i for i, name in enumerate(names)}
    out: list[Any] = []
    problems: list[str] = []
    for joints, signs, field, sensor, sd in (
            (steer_joints, steer_signs, "position", STEERING_ENCODERS, std.steer_rad),
            (wheel_joints, wheel_signs, "velocity", WHEEL_ENCODERS, std.wheel_rate_radps),
            (wheel_joints, wheel_signs, "effort", MOTOR_TORQUE, std.torque_Nm)):
        present = [j for j in joints if j in index]
        a = fields[field]
        if not present or a.size == 0:
            continue
        if len(present) != len(joints):
            missing = [j for j in joints if j not in index]
            problems.append(f"joint_states: {field} of {', '.join(missing)} missing")
            continue
        v = a[[index[j] for j in joints]] * np.asarray(signs, float)
        if not np.all(np.isfinite(v)):
            problems.append(f"joint_states: {field} of {', '.join(joints)} is not finite")
            continue
        out.append(Measurement(sensor, t, v, np.full(4, sd)))
    return out, problems


def yaw_of(q: Any) -> float:
    """Yaw of a quaternion (x, y, z, w), about z [rad]."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def roll_pitch_of(q: Any) -> tuple[float, float]:
    """slipctl's roll and pitch of a unit quaternion (x, y, z, w) [rad].

    The quaternion is REP 103's z-y-x rotation R_z(ψ) R_y(θ_ROS) R_x(φ), in which a positive
    rotation about +y (left) lowers the nose; slipctl's pitch is positive nose-up
    (docs/design.md §3.2, :mod:`slipctl.attitude`), so θ = −θ_ROS. Roll is the same in both.
    """
    roll = math.atan2(2.0 * (q.w * q.x + q.y * q.z), 1.0 - 2.0 * (q.x * q.x + q.y * q.y))
    s = max(-1.0, min(1.0, 2.0 * (q.w * q.y - q.z * q.x)))
    return roll, -math.asin(s)


def _frame_ok(frame_id: str, expected: str) -> bool:
    return frame_id.lstrip("/") in ("", expected.lstrip("/"))


def pose_fix_in(msg: Odometry, world_frame: str, std: SensorStd) -> Parts:
    """``nav_msgs/Odometry`` → pose fix (x [m], y [m], yaw [rad]) in the world frame.

    The header frame must be ``world_frame`` (or empty); the quaternion must be finite with a
    norm within 10 % of one. Standard deviations from the pose covariance (x, y, yaw entries).
    """
    if not _frame_ok(msg.header.frame_id, world_frame):
        return [], [f"pose_fix: frame {msg.header.frame_id!r} is not {world_frame!r}"]
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
    xy = np.array([p.x, p.y], dtype=float)
    if not (np.all(np.isfinite(quat)) and np.all(np.isfinite(xy))):
        return [], ["pose_fix: pose is not finite"]
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > 0.1:
        return [], [f"pose_fix: quaternion norm {norm:.3g} is not 1"]
    default = np.array([std.position_m, std.position_m, std.yaw_rad])
    s = _std_from_cov(msg.pose.covariance, (0, 7, 35), 0.0, "pose")
    if isinstance(s, str):
        return [], [f"pose_fix: {s}"]
    sd = default if s is None else np.where(s > 0, s, default)
    return [Measurement(POSE_FIX, _t_s(msg.header.stamp), np.array([xy[0], xy[1], yaw_of(q)]),
                        sd)], []


def visual_odometry_in(msg: TwistStamped, base_frame: str, std: SensorStd) -> Parts:
    """``geometry_msgs/TwistStamped`` → visual odometry (v_x, v_y [m/s]) in the body frame.

    ``linear.x`` and ``linear.y`` are the CG's velocity over the ground; the rest of the twist
    is not used. The header frame must be ``base_frame`` (or empty) and the two values finite.
    The message has no covariance: both axes carry ``std.ground_velocity_mps``.
    """
    if not _frame_ok(msg.header.frame_id, base_frame):
        return [], [f"visual_odometry: frame {msg.header.frame_id!r} is not {base_frame!r}"]
    lin = msg.twist.linear
    v = np.array([lin.x, lin.y], dtype=float)
    if not np.all(np.isfinite(v)):
        return [], ["visual_odometry: velocity is not finite"]
    return [Measurement(VISUAL_ODOMETRY, _t_s(msg.header.stamp), v,
                        np.full(2, std.ground_velocity_mps))], []


def image_in(msg: Image, camera: ImprintCamera, wheel_index: int) -> Parts:
    """``sensor_msgs/Image`` (``mono8``, the camera model's size) → an imprint ImageFrame."""
    h, w = camera.image_size
    if msg.encoding != "mono8":
        return [], [f"imprint/image: encoding {msg.encoding!r} is not 'mono8'"]
    if (msg.height, msg.width) != (h, w):
        return [], [f"imprint/image: size {msg.height}x{msg.width} is not {h}x{w}"]
    if msg.step < w or len(msg.data) != msg.step * h:
        return [], [f"imprint/image: {len(msg.data)} bytes do not fit step {msg.step} x {h} rows"]
    img = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(h, msg.step)[:, :w].copy()
    return [ImageFrame(_t_s(msg.header.stamp), wheel_index, img, camera)], []


def path_in(msg: PathMsg, world_frame: str, corner_radius_m: float) -> tuple[Path | None, list[str]]:
    """``nav_msgs/Path`` → a polyline through its positions (orientations are not used).

    Consecutive points closer than 1 µm are merged. An empty path gives ``None`` (clear the
    path); one point, a non-finite point, a wrong frame or a path that turns back on itself is
    rejected.
    """
    if not _frame_ok(msg.header.frame_id, world_frame):
        return None, [f"path: frame {msg.header.frame_id!r} is not {world_frame!r}"]
    if len(msg.poses) == 0:
        return None, []
    pts = np.array([[ps.pose.position.x, ps.pose.position.y] for ps in msg.poses], dtype=float)
    if not np.all(np.isfinite(pts)):
        return None, ["path: a point is not finite"]
    keep = [pts[0]]
    for p in pts[1:]:
        if math.hypot(*(p - keep[-1])) > 1e-6:
            keep.append(p)
    if len(keep) < 2:
        return None, ["path: fewer than two distinct points"]
    try:
        return PolylinePath(tuple(map(tuple, np.array(keep).tolist())),
                            corner_radius_m=corner_radius_m), []
    except SlipctlError as exc:
        return None, [f"path: {exc}"]


# --- outputs ---------------------------------------------------------------------------


def float_array(values: Any, label: str = "") -> Float64MultiArray:
    m = Float64MultiArray()
    data = [float(v) for v in values]
    if label:
        m.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data))]
    m.data = data
    return m


def commands_out(cmd: WheelCommand, steer_signs: Sequence[float],
                 wheel_signs: Sequence[float]) -> tuple[Float64MultiArray, Float64MultiArray]:
    """Steering angles [rad] and wheel rates [rad/s] in the joints' sign convention."""
    return (float_array(np.asarray(cmd.steer_rad) * np.asarray(steer_signs)),
            float_array(np.asarray(cmd.omega_radps) * np.asarray(wheel_signs)))


def commands_in(steer: Any, wheel: Any) -> WheelCommand | None:
    """Two command arrays → a WheelCommand, or ``None`` unless both are 4 finite numbers."""
    s, w = np.asarray(steer.data, float), np.asarray(wheel.data, float)
    if s.shape != (4,) or w.shape != (4,) or not (np.all(np.isfinite(s)) and np.all(np.isfinite(w))):
        return None
    return WheelCommand(s, w)


def slip_out(slip: SlipState) -> Float64MultiArray:
    """(s1..s4, β1..β4 [rad], β0 [rad]), NaN where the estimate has none."""
    return float_array([*slip.slip_ratio, *slip.slip_angle_rad, slip.vehicle_slip_angle_rad],
                       SLIP_STATE_LABEL)


def slip_in(msg: Float64MultiArray) -> SlipState | None:
    d = np.asarray(msg.data, float)
    if d.shape != (9,):
        return None
    return SlipState(d[:4], d[4:8], float(d[8]))


def _quat_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of REP 103's z-y-x rotation R_z(yaw) R_y(pitch) R_x(roll).

    ``pitch`` here is REP 103's (positive lowers the nose): callers pass minus slipctl's.
    """
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def odom_out(state: VehicleState, t_ns: int, world_frame: str, base_frame: str) -> Odometry:
    """The estimate as ``nav_msgs/Odometry``: pose in the world frame, twist in the body frame.

    The orientation is the body → world rotation of :func:`slipctl.attitude.attitude_matrix`,
    R_z(ψ) R_y(−θ) R_x(φ) with slipctl's nose-up pitch θ (docs/design.md §3.2): as REP 103's
    z-y-x quaternion, its pitch is −θ. A missing roll or pitch is taken as 0.

    Covariances are filled from ``state.cov`` (x, y, yaw; v_x, v_y, yaw rate); entries the
    estimate does not have (z, roll, pitch) are 0 with −1 nowhere (Odometry has no such flag);
    without ``state.cov`` both covariances are zero (unknown).
    """
    m = Odometry()
    m.header.stamp = time_msg(t_ns)
    m.header.frame_id = world_frame
    m.child_frame_id = base_frame
    m.pose.pose.position.x, m.pose.pose.position.y = state.x_m, state.y_m
    q = _quat_rpy(state.roll_rad or 0.0, -(state.pitch_rad or 0.0), state.yaw_rad)
    o = m.pose.pose.orientation
    o.x, o.y, o.z, o.w = q
    m.twist.twist.linear.x, m.twist.twist.linear.y = state.vx_mps, state.vy_mps
    m.twist.twist.angular.z = state.yaw_rate_radps
    if state.cov is not None:
        c = np.asarray(state.cov)
        pose_cov, twist_cov = np.zeros((6, 6)), np.zeros((6, 6))
        ip, it = [0, 1, 5], [0, 1, 5]
        pose_cov[np.ix_(ip, ip)] = c[:3, :3]
        twist_cov[np.ix_(it, it)] = c[3:, 3:]
        m.pose.covariance = pose_cov.ravel().tolist()
        m.twist.covariance = twist_cov.ravel().tolist()
    return m


def odom_state(msg: Odometry) -> VehicleState:
    """``nav_msgs/Odometry`` → VehicleState (pose with roll and pitch, body twist).

    The inverse of :func:`odom_out`: roll and pitch in slipctl's signs (:func:`roll_pitch_of`).
    """
    p, tw, q = msg.pose.pose.position, msg.twist.twist, msg.pose.pose.orientation
    roll, pitch = roll_pitch_of(q)
    return VehicleState(p.x, p.y, yaw_of(q), tw.linear.x, tw.linear.y, tw.angular.z,
                        roll_rad=roll, pitch_rad=pitch)


def path_out(path: Path, t_ns: int, world_frame: str, spacing_m: float = 0.05) -> PathMsg:
    """A path as ``nav_msgs/Path``: its end points and points every ``spacing_m`` where it
    curves (a straight path is two poses)."""
    m = PathMsg()
    m.header.stamp = time_msg(t_ns)
    m.header.frame_id = world_frame
    n = max(1, math.ceil(path.length_m / spacing_m))
    s_all = np.linspace(0.0, path.length_m, n + 1)
    pts = [path.point_at(float(s)) for s in s_all]
    if all(abs(p.curvature_1pm) < 1e-12 for p in pts) and all(
            abs(p.theta_d_rad - pts[0].theta_d_rad) < 1e-12 for p in pts):
        pts = [pts[0], pts[-1]]
    poses = []
    for p in pts:
        ps = PoseStamped()
        ps.header = m.header
        ps.pose.position.x, ps.pose.position.y = p.x_m, p.y_m
        o = ps.pose.orientation
        o.x, o.y, o.z, o.w = _quat_rpy(0.0, 0.0, p.theta_d_rad)
        poses.append(ps)
    m.poses = poses
    return m


def _cov3(std: np.ndarray) -> list[float]:
    return np.diag(np.asarray(std, float) ** 2).ravel().tolist()


def imu_out(gyro: Measurement | None, accel: Measurement | None, t_ns: int,
            frame: str) -> Imu:
    """Gyro and/or accelerometer samples of one instant as ``sensor_msgs/Imu``; a missing one
    and the orientation are marked "not provided" (covariance element 0 = −1)."""
    m = Imu()
    m.header.stamp = time_msg(t_ns)
    m.header.frame_id = frame
    m.orientation_covariance[0] = -1.0
    for meas, vec, attr in ((gyro, m.angular_velocity, "angular_velocity_covariance"),
                            (accel, m.linear_acceleration, "linear_acceleration_covariance")):
        if meas is None:
            getattr(m, attr)[0] = -1.0
            continue
        vec.x, vec.y, vec.z = (float(v) for v in meas.value)
        setattr(m, attr, _cov3(meas.std))
    return m


def joint_states_out(parts: Sequence[Measurement], t_ns: int, steer_joints: Sequence[str],
                     wheel_joints: Sequence[str], steer_signs: Sequence[float],
                     wheel_signs: Sequence[float]) -> list[JointState]:
    """Steering-encoder, wheel-encoder and motor-torque samples of one instant as
    ``sensor_msgs/JointState``: one message for the steering joints (positions) and one for
    the wheel joints (velocities and/or efforts), each only if it has data."""
    by = {m.sensor: m for m in parts}
    out = []
    steer = by.get(STEERING_ENCODERS)
    if steer is not None:
        js = JointState()
        js.header.stamp = time_msg(t_ns)
        js.name = list(steer_joints)
        js.position = (np.asarray(steer.value) * np.asarray(steer_signs)).tolist()
        out.append(js)
    rate, torque = by.get(WHEEL_ENCODERS), by.get(MOTOR_TORQUE)
    if rate is not None or torque is not None:
        js = JointState()
        js.header.stamp = time_msg(t_ns)
        js.name = list(wheel_joints)
        if rate is not None:
            js.velocity = (np.asarray(rate.value) * np.asarray(wheel_signs)).tolist()
        if torque is not None:
            js.effort = (np.asarray(torque.value) * np.asarray(wheel_signs)).tolist()
        out.append(js)
    return out


def pose_fix_out(fix: Measurement, t_ns: int, world_frame: str, base_frame: str) -> Odometry:
    """A pose fix (x, y, yaw) as ``nav_msgs/Odometry``: pose covariance from its std, the
    unmeasured z, roll and pitch with variance 1e6, the twist unknown (covariance 0)."""
    m = Odometry()
    m.header.stamp = time_msg(t_ns)
    m.header.frame_id = world_frame
    m.child_frame_id = base_frame
    x, y, yaw = (float(v) for v in fix.value)
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    o = m.pose.pose.orientation
    o.x, o.y, o.z, o.w = _quat_rpy(0.0, 0.0, yaw)
    sd = np.asarray(fix.std, float)
    cov = np.diag([sd[0] ** 2, sd[1] ** 2, 1e6, 1e6, 1e6, sd[2] ** 2])
    m.pose.covariance = cov.ravel().tolist()
    return m


def visual_odometry_out(vo: Measurement, t_ns: int, base_frame: str) -> TwistStamped:
    """A visual-odometry sample (v_x, v_y [m/s]) as ``geometry_msgs/TwistStamped`` in the body
    frame; the other components are 0 and the std is not carried (the message has no
    covariance)."""
    m = TwistStamped()
    m.header.stamp = time_msg(t_ns)
    m.header.frame_id = base_frame
    m.twist.linear.x, m.twist.linear.y = (float(v) for v in vo.value)
    return m


def image_out(frame: ImageFrame, t_ns: int, frame_id: str = "imprint_camera") -> Image:
    """An imprint image as ``sensor_msgs/Image`` (mono8)."""
    img = np.ascontiguousarray(frame.image, dtype=np.uint8)
    m = Image()
    m.header.stamp = time_msg(t_ns)
    m.header.frame_id = frame_id
    m.height, m.width = int(img.shape[0]), int(img.shape[1])
    m.encoding = "mono8"
    m.is_bigendian = 0
    m.step = int(img.shape[1])
    m.data = img.tobytes()
    return m


def initial_pose_out(state: VehicleState, t_ns: int, world_frame: str) -> PoseWithCovarianceStamped:
    """A start pose as ``geometry_msgs/PoseWithCovarianceStamped`` (the ``initialpose`` topic),
    with the (x, y, yaw) block of ``state.cov`` if it has one."""
    m = PoseWithCovarianceStamped()
    m.header.stamp = time_msg(t_ns)
    m.header.frame_id = world_frame
    m.pose.pose.position.x, m.pose.pose.position.y = state.x_m, state.y_m
    o = m.pose.pose.orientation
    o.x, o.y, o.z, o.w = _quat_rpy(0.0, 0.0, state.yaw_rad)
    cov = np.zeros((6, 6))
    if state.cov is not None:
        idx = [0, 1, 5]
        cov[np.ix_(idx, idx)] = np.asarray(state.cov)[:3, :3]
    m.pose.covariance = cov.ravel().tolist()
    return m


def diagnostics_out(entries: Sequence[Diagnostic], t_ns: int, hardware_id: str) -> DiagnosticArray:
    m = DiagnosticArray()
    m.header.stamp = time_msg(t_ns)
    m.status = [DiagnosticStatus(level=bytes([e.level]), name=e.name, message=e.message,
                                 hardware_id=hardware_id,
                                 values=[KeyValue(key=k, value=v) for k, v in e.values.items()])
                for e in entries]
    return m


__all__ = ["SensorStd", "imu_in", "joint_states_in", "pose_fix_in", "visual_odometry_in",
           "image_in", "path_in", "commands_out", "commands_in", "slip_out", "slip_in",
           "odom_out", "odom_state", "path_out", "diagnostics_out", "stamp_ns", "time_msg",
           "yaw_of", "roll_pitch_of", "SLIP_STATE_LABEL", "imu_out", "joint_states_out", "pose_fix_out",
           "visual_odometry_out", "image_out", "initial_pose_out"]
