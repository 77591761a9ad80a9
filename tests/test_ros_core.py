"""The node's decisions without ROS (slipctl_ros.core): buffering by stamp, control ticks,
stale and silent topics, rejections, stop fallbacks, path handling, diagnostics."""

import math

import numpy as np
import pytest

from slipctl.controllers import NoControl
from slipctl.imprint_camera import ImprintCamera
from slipctl.messages import (
    ACCEL,
    GYRO,
    IMPRINT,
    POSE_FIX,
    STEERING_ENCODERS,
    VISUAL_ODOMETRY,
    WHEEL_ENCODERS,
    ImageFrame,
    Measurement,
)
from slipctl.params import RoverParams
from slipctl.path import PolylinePath, StraightPath
from slipctl.types import SlipState, VehicleState
from slipctl_ros.core import ERROR, OK, WARN, NodeCore, initial_state, same_path, to_ns
from slipctl_ros.settings import (
    IMPRINT_IMAGE,
    IMU,
    JOINT_STATES,
    REQUIRED_BY_ESTIMATOR,
    NodeSettings,
)
from slipctl_ros.settings import POSE_FIX as POSE_TOPIC
from slipctl_ros.settings import VISUAL_ODOMETRY as VO_TOPIC

S = 1_000_000_000  # ns per s
ROVER = RoverParams.ishigami_testbed()
PATH = StraightPath((0.0, 0.0), 0.0, 1.0)


class Recorder:
    """An estimator that reports the last pose fix and remembers every call."""

    def __init__(self, fail_at=None):
        self.calls, self.resets = [], []
        self.fail_at = fail_at
        self.state = VehicleState(0.0, 0.0, 0.0)

    def reset(self, initial=None, t_s=0.0):
        self.resets.append((initial, t_s))
        if initial is not None:
            self.state = initial

    def step(self, messages, command, t_s):
        self.calls.append(([m.t_s for m in messages], command, t_s))
        if self.fail_at is not None and abs(t_s - self.fail_at) < 1e-9:
            raise RuntimeError("boom")
        for m in messages:
            if m.sensor == POSE_FIX:
                self.state = VehicleState(*m.value, vx_mps=0.05)
        return self.state, SlipState.zero()


class Resettable(NoControl):
    def __init__(self):
        super().__init__(ROVER, omega_radps=0.9)
        self.resets = 0

    def reset(self):
        self.resets += 1


def fix(t_s, x=0.1, y=0.0, yaw=0.0):
    return Measurement(POSE_FIX, t_s, [x, y, yaw], [0.005, 0.005, 0.01])


def run(core, k0, k1):
    """Tick at k0/10, ..., k1/10 s; return the last control tick's result."""
    last = None
    for k in range(k0, k1 + 1):
        res = core.tick(k * S // 10)
        if res.command is not None:
            last = res
    return last


def make(required=(POSE_TOPIC,), path=PATH, est=None, **kw):
    settings = NodeSettings(estimator_period_s=0.1, pose_fix_timeout_s=0.35, **kw)
    ctl = Resettable()
    core = NodeCore(est or Recorder(), ctl, settings, control_every=5, required=required,
                    path=path, names=("test", "none"))
    return core, ctl


def test_messages_reach_the_estimator_at_the_first_tick_at_or_after_their_stamp():
    core, _ = make()
    est = core.estimator
    core.accept(POSE_TOPIC, 0, [fix(0.10), fix(0.05)])      # out of order, both due at 0.1
    core.accept(POSE_TOPIC, 0, [fix(0.15)])                  # due at 0.2
    core.tick(0)
    core.tick(to_ns(0.1))
    core.tick(to_ns(0.2))
    core.tick(to_ns(0.3))
    assert [c[0] for c in est.calls] == [[], [0.05, 0.10], [0.15], []]
    assert [c[2] for c in est.calls] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert len(est.resets) == 1  # once, at the first tick


def test_the_messages_of_one_stamp_reach_the_estimator_in_the_order_of_their_sensors():
    """Within one stamp the order is the sensors' (slipctl.messages.SENSOR_NAMES, images last),
    as a run in process passes a step's messages, not their arrival order, which DDS does not
    keep across topics."""

    class Sensors(Recorder):
        def step(self, messages, command, t_s):
            self.calls.append([(m.t_s, m.sensor) for m in messages])
            return self.state, SlipState.zero()

    core, _ = make(est=Sensors())
    meas = [Measurement(name, t, np.zeros(n), 0.1) for name, t, n in (
        (GYRO, 0.1, 3), (ACCEL, 0.1, 3), (GYRO, 0.05, 3), (ACCEL, 0.05, 3))]
    image = ImageFrame(0.1, 1, np.zeros((16, 16), np.uint8), ImprintCamera(px_per_m=4000.0))
    core.accept(IMPRINT_IMAGE, 0, [image])
    core.accept(VO_TOPIC, 0, [Measurement(VISUAL_ODOMETRY, 0.1, [0.01, 0.0], 0.001)])
    core.accept(POSE_TOPIC, 0, [fix(0.1)])
    core.accept(JOINT_STATES, 0, [Measurement(STEERING_ENCODERS, 0.1, np.zeros(4), 0.01),
                                  Measurement(WHEEL_ENCODERS, 0.1, np.zeros(4), 0.01)])
    core.accept(IMU, 0, meas[:2])
    core.accept(IMU, 0, meas[2:])
    core.tick(0)
    core.tick(to_ns(0.1))
    assert core.estimator.calls[-1] == [
        (0.05, GYRO), (0.05, ACCEL), (0.1, GYRO), (0.1, ACCEL), (0.1, WHEEL_ENCODERS),
        (0.1, STEERING_ENCODERS), (0.1, POSE_FIX), (0.1, VISUAL_ODOMETRY), (0.1, IMPRINT)]


def test_control_runs_on_the_first_tick_and_every_control_every_ticks():
    core, _ = make(required=())
    control = [core.tick(k * S // 10).command is not None for k in range(11)]
    assert control == [True, False, False, False, False, True, False, False, False, False, True]


def test_no_path_gives_a_stop_with_steering_held_and_an_error_diagnostic():
    core, _ = make(required=(), path=None)
    res = core.tick(0)
    assert res.info.status == "invalid_input" and res.info.fallback
    assert "no path" in res.info.message
    np.testing.assert_array_equal(res.command.omega_radps, 0.0)
    diag = {d.name: d for d in res.diagnostics}
    assert diag["slipctl: input path"].level == ERROR
    assert diag["slipctl: control"].level == ERROR
    core.set_path(PATH)
    res = run(core, 1, 5)
    assert res.info.status == "ok"
    np.testing.assert_array_equal(res.command.omega_radps, 0.9)


def test_a_silent_then_fresh_then_stale_required_topic():
    core, _ = make()
    res = core.tick(0)  # never received
    assert res.info.status == "invalid_input" and "pose_fix silent" in res.info.message
    diag = {d.name: d for d in res.diagnostics}
    assert diag["slipctl: input pose_fix"].level == ERROR
    assert diag["slipctl: input pose_fix"].values["state"] == "silent"
    run(core, 1, 4)
    core.accept(POSE_TOPIC, to_ns(0.45), [fix(0.45)])
    res = run(core, 5, 5)
    assert res.info.status == "ok"
    np.testing.assert_array_equal(res.command.omega_radps, 0.9)
    # Last accepted at 0.45 s, timeout 0.35 s: still fresh at 0.8, stale after 0.80 s.
    assert core.watch[POSE_TOPIC].state(to_ns(0.8)) == "ok"
    assert core.watch[POSE_TOPIC].state(to_ns(0.8) + 1) == "stale"
    res = run(core, 6, 10)
    assert res.info.status == "invalid_input"
    assert "required topic pose_fix stale for 0.55 s" in res.info.message
    np.testing.assert_array_equal(res.command.omega_radps, 0.0)
    assert res.diagnostics[0].values["fallback_count"] == "2"


def test_an_optional_stale_topic_degrades_but_does_not_stop():
    core, _ = make(required=())
    core.accept(IMU, 0, [Measurement(GYRO, 0.0, [0, 0, 0], 0.01)])
    assert core.tick(0).info.status == "ok"
    for k in range(1, 6):
        res = core.tick(k * S // 10)
    # imu timeout 0.5 s: at 0.5 s exactly not yet stale.
    assert res.info.status == "ok"
    for k in range(6, 11):
        res = core.tick(k * S // 10)
    assert res.info.status == "degraded" and "imu" in res.info.message
    np.testing.assert_array_equal(res.command.omega_radps, 0.9)
    diag = {d.name: d for d in res.diagnostics}
    assert diag["slipctl: input imu"].level == WARN
    assert diag["slipctl: input imprint/image"].level == OK  # never used: not a problem


def test_visual_odometry_is_an_optional_topic_with_its_own_timeout():
    assert not any(VO_TOPIC in topics for topics in REQUIRED_BY_ESTIMATOR.values())
    core, _ = make(required=(), visual_odometry_timeout_s=0.25)
    assert not core.watch[VO_TOPIC].required and core.watch[VO_TOPIC].timeout_ns == to_ns(0.25)
    assert {d.name: d for d in core.tick(0).diagnostics}[
        "slipctl: input visual_odometry"].message == "not received (optional)"
    core.accept(VO_TOPIC, to_ns(0.1), [Measurement(VISUAL_ODOMETRY, 0.1, [0.04, 0.0], 0.001)])
    assert core.watch[VO_TOPIC].accepted == 1
    res = run(core, 1, 5)  # at 0.5 s the reading of 0.1 s is 0.4 s old
    assert res.info.status == "degraded" and "visual_odometry stale" in res.info.message
    np.testing.assert_array_equal(res.command.omega_radps, 0.9)
    diag = {d.name: d for d in res.diagnostics}
    assert diag["slipctl: input visual_odometry"].level == WARN


def test_rejections_are_counted_with_their_reason():
    core, _ = make()
    w = core.watch[POSE_TOPIC]
    assert core.accept(POSE_TOPIC, S, [], ["pose_fix: pose is not finite"]) == 0
    assert core.accept(POSE_TOPIC, S, [fix(1.6)]) == 0          # 0.6 s ahead > 0.5 s
    assert "ahead" in w.last_reason
    assert core.accept(POSE_TOPIC, S, [fix(0.6)]) == 0          # 0.4 s old > timeout 0.35 s
    assert "older than the timeout" in w.last_reason
    assert core.accept(POSE_TOPIC, S, [fix(1.2)]) == 1          # 0.2 s ahead: kept for later
    assert (w.received, w.accepted, w.rejected) == (4, 1, 3)
    # A message with one good and one bad part counts once as accepted and once as rejected.
    assert core.accept(POSE_TOPIC, S, [fix(0.9)], ["joint_states: velocity ... not finite"]) == 1
    assert (w.received, w.accepted, w.rejected) == (5, 2, 4)
    diag = {d.name: d for d in core.tick(S).diagnostics}
    entry = diag["slipctl: input pose_fix"]
    assert entry.level == WARN and entry.values["rejected"] == "4"
    assert "4 rejected since the last report" in entry.message
    later = {d.name: d for d in core.diagnostics(S)}
    assert later["slipctl: input pose_fix"].level == OK  # no new rejections since


def test_before_the_clock_starts_no_stamp_is_too_new():
    core, _ = make()
    assert core.accept(POSE_TOPIC, 0, [fix(5.0)]) == 1     # sim time not started yet
    assert core.accept(POSE_TOPIC, S, [fix(5.0)]) == 0     # 4 s ahead of a running clock


def test_late_messages_are_used_and_counted():
    core, _ = make(required=())
    core.tick(S)
    core.accept(POSE_TOPIC, S + 5, [fix(0.95)])  # stamped before the tick that already ran
    assert core.watch[POSE_TOPIC].late == 1
    core.tick(S + S // 10)
    assert core.estimator.calls[-1][0] == [0.95]


def test_a_failing_estimator_stops_the_rover_and_is_reported():
    core, _ = make(required=(), est=Recorder(fail_at=0.5))
    assert core.tick(0).info.status == "ok"
    for k in range(1, 6):
        res = core.tick(k * S // 10)
    assert res.info.status == "invalid_input" and "estimator failed" in res.info.message
    np.testing.assert_array_equal(res.command.omega_radps, 0.0)
    diag = {d.name: d for d in res.diagnostics}
    assert diag["slipctl: estimator"].level == ERROR
    assert diag["slipctl: estimator"].values["errors"] == "1"
    for k in range(6, 11):
        res = core.tick(k * S // 10)
    assert res.info.status == "ok"  # it recovers when the estimator does


def test_a_raising_controller_gives_a_fallback_stop():
    core, ctl = make(required=())

    def boom(*a):
        raise ValueError("bad")

    ctl.step = boom
    res = core.tick(0)
    assert res.info.status == "controller_fault" and res.info.fallback
    assert "ValueError" in res.info.message
    np.testing.assert_array_equal(res.command.omega_radps, 0.0)
    assert {d.name: d for d in res.diagnostics}["slipctl: control"].level == ERROR


def test_a_latched_supervisor_stop_survives_a_new_path_until_resume():
    from slipctl.controllers.supervisor import SafetySupervisor, SupervisorLimits

    core, _ = make(required=())
    sup = SafetySupervisor(NoControl(ROVER), SupervisorLimits(max_distance_error_m=0.05))
    core.controller = sup
    core.accept(POSE_TOPIC, 0, [fix(0.0, x=0.2, y=0.1)])   # 10 cm off the path
    res = run(core, 0, 0)
    assert res.info.status == "slip_check" and sup.latched
    core.set_path(StraightPath((0.0, 0.1), 0.0, 1.0))      # a new path: the latch stays
    core.reset_estimate(initial_state(0.2, 0.1, 0.0), S // 20)
    assert sup.latched
    res = run(core, 1, 5)
    assert res.info.status == "slip_check"
    assert core.resume() and not sup.latched
    res = run(core, 6, 10)
    assert res.info.status == "degraded" and "pose_fix stale" in res.info.message
    np.testing.assert_array_equal(res.command.omega_radps, 0.9)   # driving again
    assert res.diagnostics[0].values["resumes"] == "1"


def test_stop_at_the_end_of_the_path():
    core, _ = make(required=())
    core.accept(POSE_TOPIC, 0, [fix(0.0, x=1.0)])
    res = run(core, 0, 0)
    assert res.info.status == "path_end" and not res.info.fallback
    np.testing.assert_array_equal(res.command.omega_radps, 0.0)


def test_path_changes_reset_the_controller_and_the_same_path_does_not():
    core, ctl = make(required=())
    same = PolylinePath(((0.0, 0.0), (1.0, 0.0)))
    assert same_path(PATH, same)
    core.set_path(same)
    assert ctl.resets == 0
    core.set_path(PolylinePath(((0.0, 0.0), (1.0, 0.1))))
    assert ctl.resets == 1
    core.set_path(None, ["path: a point is not finite"])   # rejected: path kept
    assert core.path is not None and core.path_rejected == 1
    core.set_path(None)                                      # an empty path clears it
    assert core.path is None and ctl.resets == 2
    assert not same_path(PATH, StraightPath((0.0, 0.0), 0.0, 1.1))


def test_a_start_pose_resets_estimator_and_controller_and_counts_as_fresh():
    core, ctl = make()
    start = initial_state(0.01, -0.02, 0.03, np.diag([1e-4, 1e-4, 1e-3]))
    res = core.reset_estimate(start, S)
    est = core.estimator
    assert est.resets == [(start, 1.0)] and ctl.resets == 1
    assert res.state.x_m == 0.01 and res.state.cov[2, 2] == 1e-3
    # The required pose fix has not arrived, but the start pose is fresh for one timeout.
    res = core.tick(S)
    assert res.info.status == "ok"
    assert core.watch[POSE_TOPIC].state(S + to_ns(0.35)) == "ok"
    assert core.watch[POSE_TOPIC].state(S + to_ns(0.35) + 1) == "stale"
    assert core.watch[IMPRINT_IMAGE].state(S) == "silent"  # optional topics are not affected


def test_control_instants_stay_on_their_grid_when_ticks_are_late_or_missed():
    core, _ = make(required=())
    times = [0.0, 0.1, 0.2, 0.3, 0.4, 0.52, 0.6, 0.7, 0.8, 1.2, 1.3, 1.45, 1.5, 1.6, 2.1, 2.5]
    control = [round(t, 2) for t in times if core.tick(to_ns(t)).command is not None]
    # Due at 0, 0.5, 1.0, 1.5, 2.0, 2.5: 0.52 is late for 0.5, 1.2 for 1.0 (0.8 too early),
    # 1.45 is within half a tick of 1.5, 2.1 late for 2.0; 2.5 stays on the grid.
    assert control == [0.0, 0.52, 1.2, 1.45, 2.1, 2.5]


def test_late_ticks_are_counted():
    core, _ = make(required=())
    core.tick(0)
    core.tick(to_ns(0.1))
    core.tick(to_ns(0.3))  # 0.2 s after the last: a missed tick
    assert core.late_ticks == 1


def test_nan_estimate_stops():
    class NanEst(Recorder):
        def step(self, messages, command, t_s):
            return VehicleState(math.nan, 0.0, 0.0), SlipState.zero()

    core, _ = make(required=(), est=NanEst())
    res = core.tick(0)
    assert res.info.status == "invalid_input" and "not finite" in res.info.message
