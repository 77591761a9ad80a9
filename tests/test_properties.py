"""Property tests of everything that runs inside the rover's loop (docs/design.md §14).

Every controller and the supervisor, the slip EKF, the load/torque inversion and the imprint
estimator.

Any finite input gives a finite output within the documented limits; any non-finite input gives
the documented outcome; nothing raises. The budget (examples per test) comes from the hypothesis
profile loaded in conftest.py; the slow targets use a fraction of it.
"""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from estimation.ekf import SlipEKF
from estimation.terramechanics import invert_load_torque
from estimation.trace_imprint import REASONS, ImprintEstimator
from sim.imprint import render_imprint
from slipctl.controllers import (
    NMPCController,
    NMPCOptions,
    NoControl,
    SafetySupervisor,
    SlipCompensationController,
    SupervisorLimits,
)
from slipctl.controllers._inputs import state_problem
from slipctl.messages import (
    ACCEL,
    GYRO,
    SENSOR_DIMS,
    STEERING_ENCODERS,
    WHEEL_ENCODERS,
    Measurement,
)
from slipctl.params import PaperGains, RoverParams, SoilParams, WheelParams
from slipctl.path import ArcPath, PolylinePath, StraightPath
from slipctl.terramechanics import SLIP_BOUNDS
from slipctl.types import STATUSES, STOP_STATUSES, SlipState, VehicleState, WheelCommand

BUDGET = settings.default.max_examples
# Inside the loop nothing prints, so no warning either (NumPy's overflow warnings included).
pytestmark = pytest.mark.filterwarnings("error")
ROVER = RoverParams.ishigami_testbed()
SLOW_ROVER = RoverParams(half_wheelbase_m=0.3, half_tread_m=0.2, mass_kg=40.0, cg_height_m=0.3,
                         wheel=WheelParams.ishigami_testbed(), steer_limit_rad=0.6,
                         omega_limit_radps=1.0)

any_finite = st.floats(allow_nan=False, allow_infinity=False)
# Mostly the values a rover sees, sometimes anything finite (down to subnormals, up to 1e308).
finite = st.one_of(st.floats(-5.0, 5.0), any_finite)
non_finite = st.sampled_from([math.nan, math.inf, -math.inf])

paths = st.sampled_from([
    StraightPath((0.0, 0.0), 0.0, 1.07),
    ArcPath.from_start((0.0, 0.0), 0.3, 2.0, 1.5),
    PolylinePath([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (2.0, 1.5)], corner_radius_m=0.2),
])


@st.composite
def states(draw, value=finite):
    attitude = draw(st.none() | st.tuples(value, value))
    roll, pitch = attitude if attitude is not None else (None, None)
    # Steering zero errors of any size, finite or not: the trim is bounded (§7.4).
    zero = draw(st.none() | st.lists(st.one_of(value, non_finite), min_size=4, max_size=4))
    return VehicleState(draw(value), draw(value), draw(value), draw(value), draw(value),
                        draw(value), roll_rad=roll, pitch_rad=pitch, steer_zero_rad=zero)


@st.composite
def slips(draw, value=finite):
    return SlipState(draw(st.lists(value, min_size=4, max_size=4)),
                     draw(st.lists(value, min_size=4, max_size=4)), draw(value),
                     valid=draw(st.booleans()))


def controllers():
    gains = PaperGains(k1=1e6, k2=1e6, k3=1e6, k4=1e6, k5=1e6, k6=1e6, v_d_mps=10.0, s_ref=0.9)
    return [
        NoControl(ROVER), NoControl(ROVER, -ROVER.omega_limit_radps),
        SlipCompensationController(ROVER), SlipCompensationController(ROVER, slip_regulation="speed"),
        SlipCompensationController(SLOW_ROVER, gains),
        SafetySupervisor(SlipCompensationController(ROVER)),
        SafetySupervisor(NoControl(ROVER), SupervisorLimits(slip_window_s=0.0)),
    ]


def check_command(c, cmd, info):
    rover = c.rover
    assert cmd.is_finite()
    assert np.all(np.abs(cmd.steer_rad) <= rover.steer_limit_rad + 1e-12)
    assert np.all(np.abs(cmd.omega_radps) <= rover.omega_limit_radps + 1e-12)
    inner = c.inner if isinstance(c, SafetySupervisor) else c
    if isinstance(inner, (SlipCompensationController, NMPCController)):
        assert np.all(cmd.omega_radps >= 0.0)  # these laws never reverse a wheel
    assert info.status in STATUSES
    assert math.isfinite(info.solve_time_s)
    if info.status in STOP_STATUSES:
        assert np.all(cmd.omega_radps == 0.0)


def nmpc_controllers():
    return [NMPCController(ROVER, NMPCOptions(horizon=10)),
            SafetySupervisor(NMPCController(ROVER, NMPCOptions(horizon=10)))]


def run_finite(cs, steps, path):
    for c in cs:
        for state, slip, t in steps:
            cmd, info = c.step(state, slip, path, t)
            check_command(c, cmd, info)
            assert info.status != "controller_fault"
            usable = not state_problem(state, t)
            assert (info.status == "invalid_input") == (not usable)
            if usable and path.project(state.x_m, state.y_m).progress_m < path.length_m:
                allowed = {"ok", "degraded"}
                inner = c.inner if isinstance(c, SafetySupervisor) else c
                if isinstance(c, SafetySupervisor):
                    allowed.add("slip_check")
                if isinstance(inner, NMPCController):
                    allowed |= {"fallback", "solver_failed", "time_budget_exceeded"}
                assert info.status in allowed


step_lists = st.lists(st.tuples(states(), slips() | st.none(), any_finite), min_size=1,
                      max_size=3)


@given(step_lists, paths)
def test_controllers_any_finite_input_gives_a_bounded_command(steps, path):
    run_finite(controllers(), steps, path)


@settings(max_examples=max(5, BUDGET // 4))
@given(step_lists, paths)
def test_nmpc_any_finite_input_gives_a_bounded_command(steps, path):
    run_finite(nmpc_controllers(), steps, path)


@given(states(), slips(), st.integers(0, 5), non_finite, any_finite, paths)
def test_controllers_non_finite_state_is_invalid_input(state, slip, field, bad, t, path):
    names = ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps")
    kw = {n: getattr(state, n) for n in names}
    kw[names[field]] = bad
    broken = VehicleState(**kw)
    for c in controllers() + nmpc_controllers():
        for s, tt in ((broken, t), (state, bad)):
            cmd, info = c.step(s, slip, path, tt)
            check_command(c, cmd, info)
            assert info.status == "invalid_input" and info.fallback


@given(slips(value=st.one_of(finite, non_finite)))
def test_paper_law_non_finite_slip_is_degraded_on_zero_slip(slip):
    state = VehicleState(0.5, 0.01, 0.02, 0.045, -0.004, 0.0)
    path = StraightPath((0.0, 0.0), 0.0, 1.07)
    c = SlipCompensationController(ROVER)
    cmd, info = c.step(state, slip, path, 0.0)
    check_command(c, cmd, info)
    if not slip.is_finite():
        assert info.status == "degraded" and "zero slip assumed" in info.message
        ref, _ = SlipCompensationController(ROVER).step(state, SlipState.zero(), path, 0.0)
        np.testing.assert_allclose(cmd.omega_radps, ref.omega_radps, rtol=1e-12)


# --- the load/torque inversion [D eqs 23–24] -------------------------------------------------

WH2 = WheelParams.ding_wh2()
SOIL = SoilParams.ding_simulant_wh2()
INV_REASONS = {"non-finite input", "negative load", "zero load", "no solution in bounds",
               "singular jacobian", "covariance not finite"}


def check_inversion(est, load, torque):
    assert est.reason == "ok" or est.reason in INV_REASONS
    assert est.ok == (est.reason == "ok")
    if not (math.isfinite(load) and math.isfinite(torque)):
        assert est.reason == "non-finite input"
    elif load < 0:
        assert est.reason == "negative load"
    elif load == 0:
        assert est.reason == "zero load"
    if est.ok:
        assert SLIP_BOUNDS[0] <= est.slip <= SLIP_BOUNDS[1]
        assert 0.0 < est.theta1_rad <= math.pi / 2
        assert math.isfinite(est.sinkage_m) and math.isfinite(est.drawbar_pull_N)
        assert np.all(np.isfinite(est.cov))
        np.testing.assert_allclose(est.cov, est.cov.T, rtol=1e-9, atol=0.0)
        assert est.cov[0, 0] >= 0.0 and est.cov[1, 1] >= 0.0
    else:
        assert (est.slip, est.theta1_rad, est.sinkage_m, est.drawbar_pull_N) == (0.0, 0.0, 0.0, 0.0)
        assert np.all(np.isinf(est.cov))


load_values = st.one_of(st.floats(0.0, 400.0), any_finite, non_finite)
torque_values = st.one_of(st.floats(-5.0, 15.0), any_finite, non_finite)


@settings(max_examples=max(10, BUDGET // 2))
@given(load_values, torque_values)
def test_inversion_any_input_gives_a_documented_result(load, torque):
    est = invert_load_torque(load, torque, WH2, SOIL, load_std_N=2.0, torque_std_Nm=0.05)
    check_inversion(est, load, torque)


@settings(max_examples=max(5, BUDGET // 6))
@given(st.lists(st.tuples(load_values, torque_values), min_size=1, max_size=5))
def test_inversion_of_a_batch_is_the_inversion_of_each(pairs):
    loads, torques = (np.array(v) for v in zip(*pairs, strict=True))
    batch = invert_load_torque(loads, torques, WH2, SOIL, load_std_N=2.0, torque_std_Nm=0.05)
    for i, (load, torque) in enumerate(pairs):
        one = invert_load_torque(load, torque, WH2, SOIL, load_std_N=2.0, torque_std_Nm=0.05)
        assert batch.reason[i] == one.reason
        if one.ok:
            np.testing.assert_allclose(batch.slip[i], one.slip, atol=1e-6)


# --- the trace-imprint estimator [T Sec. V] ---------------------------------------------------

ESTIMATOR: dict[str, ImprintEstimator] = {}


def imprint_estimator(camera):
    if "e" not in ESTIMATOR:
        ESTIMATOR["e"] = ImprintEstimator(WH2, camera)
    return ESTIMATOR["e"]


def check_trace(est, estimator):
    fields = (est.slip, est.side_slip_rad, est.dx_p_m, est.theta1_rad, est.slip_std,
              est.side_slip_std_rad, est.dx_p_std_m)
    if est.ok:
        assert est.reason == ""
        assert all(math.isfinite(v) for v in fields)
        assert estimator.min_slip - 1e-9 <= est.slip <= estimator.max_slip + 1e-9
        assert abs(est.side_slip_rad) <= math.pi / 2
        assert est.dx_p_m > 0 and est.slip_std > 0 and est.side_slip_std_rad > 0
    else:
        assert est.reason in REASONS
        assert all(math.isnan(v) for v in fields)


@settings(max_examples=max(5, BUDGET // 4))
@given(s=st.floats(-0.3, 0.9), beta=st.floats(-0.7, 0.7), seed=st.integers(0, 2**31 - 1),
       damage=st.sampled_from(["none", "noise", "block", "dark", "saturate", "stripe"]))
def test_imprint_estimator_on_damaged_tracks(s, beta, seed, damage):
    rng = np.random.default_rng(seed)
    shot = render_imprint(s, beta, WH2, rng=rng)
    img = shot.image.astype(float)
    h, w = img.shape
    if damage == "noise":
        img += rng.normal(0.0, rng.uniform(5, 80), img.shape)
    elif damage == "block":
        r0, c0 = rng.integers(0, h // 2), rng.integers(0, w // 2)
        img[r0:r0 + h // 2, c0:c0 + w // 2] = rng.uniform(0, 255)
    elif damage == "dark":
        img *= rng.uniform(0.0, 0.1)
    elif damage == "saturate":
        img *= rng.uniform(3.0, 20.0)
    elif damage == "stripe":
        img[:, ::7] = 255.0
    image = np.clip(img, 0, 255).astype(np.uint8)
    estimator = imprint_estimator(shot.camera)
    check_trace(estimator.estimate(image), estimator)


def test_imprint_estimator_on_what_is_not_an_image():
    shot = render_imprint(0.2, 0.1, WH2, rng=np.random.default_rng(1))
    estimator = imprint_estimator(shot.camera)
    good = shot.image
    cases = {
        "wrong dtype: expected uint8": [None, "image", good.astype(float), np.full(good.shape, np.nan),
                                        good.astype(bool), good.tolist()],
        "wrong shape: expected 2-D gray image": [np.stack([good] * 3, axis=-1), good.ravel()],
        "wrong size: image does not match the camera": [good[:-1], good[:, :100]],
        "blank image": [np.full_like(good, 128)],
    }
    for reason, images in cases.items():
        for image in images:
            est = estimator.estimate(image)
            assert not est.ok and est.reason == reason
            check_trace(est, estimator)


# --- the slip EKF (estimation/ekf.py; docs/design.md §9) --------------------------------------


def ekf_after_a_start(seed: int = 0):
    """An EKF 1 s into a plausible start (standing still, then driving straight), so that the
    messages drawn below meet a filter with a history."""
    ekf = SlipEKF(ROVER, SoilParams.ding_simulant_testbed())
    ekf.reset(VehicleState(0.0, 0.0, 0.0), 0.0)
    cmd = WheelCommand(np.zeros(4), np.full(4, 0.9))
    for k in range(1, 11):
        t = 0.1 * k
        ekf.step([Measurement(GYRO, t, [0.0, 0.0, 0.0], math.radians(0.1)),
                  Measurement(ACCEL, t, [0.0, 0.0, ROVER.gravity_mps2], 0.02),
                  Measurement(WHEEL_ENCODERS, t, [0.9] * 4, 0.005),
                  Measurement(STEERING_ENCODERS, t, [0.0] * 4, math.radians(0.1))], cmd, t)
    return ekf


@st.composite
def ekf_messages(draw, value=finite):
    """One step's messages: sensors drawn with values of the right size, finite stds > 0."""
    out = []
    for sensor in draw(st.lists(st.sampled_from(sorted(SENSOR_DIMS)), max_size=4)):
        vals = draw(st.lists(value, min_size=SENSOR_DIMS[sensor], max_size=SENSOR_DIMS[sensor]))
        std = draw(st.floats(1e-6, 10.0))
        out.append((sensor, vals, std))
    return out


def check_ekf_output(ekf, state, slip):
    # Finite output, a positive definite covariance, slips inside their domains; an estimate
    # marked usable has every wheel's slip known.
    assert state.is_finite()
    assert state.cov is not None and np.all(np.isfinite(state.cov))
    # Positive definite to working precision: a Cholesky factor exists. (Extreme readings can
    # leave variances 10^16 apart, where an eigenvalue of -1e-7 beside one of 1e9 is rounding.)
    p = ekf.kf.P
    np.testing.assert_allclose(p, p.T, rtol=0.0, atol=1e-12 * float(np.max(np.abs(p))))
    np.linalg.cholesky(p)
    assert np.all(np.isfinite(slip.slip_ratio)) and np.all(np.isfinite(slip.slip_angle_rad))
    assert math.isfinite(slip.vehicle_slip_angle_rad)
    if slip.valid:
        assert slip.wheel_valid.all() and ekf.healthy


@settings(max_examples=max(5, BUDGET // 4))
@given(st.lists(st.tuples(ekf_messages(), st.lists(finite, min_size=8, max_size=8)),
                min_size=1, max_size=4))
def test_ekf_any_finite_messages_give_a_finite_estimate(steps):
    ekf = ekf_after_a_start()
    t = 1.0
    for msgs, cmd in steps:
        t += 0.1
        messages = [Measurement(s, t - 0.05, v, std) for s, v, std in msgs]
        state, slip = ekf.step(messages, WheelCommand(cmd[:4], cmd[4:]), t)
        check_ekf_output(ekf, state, slip)


@settings(max_examples=max(5, BUDGET // 4))
@given(ekf_messages(), st.integers(0, 3), non_finite)
# Values whose sum overflows: the check warned (an error here), which the filter took for an
# internal error instead of counting the message.
@example([("accel", [0.0, 8.988465674311579e307, 8.98846567431158e307], 1.0)], 1, math.nan)
def test_ekf_non_finite_messages_are_rejected_and_counted(msgs, field, bad):
    # Each message broken in one place (a value, its std or its time) is counted as invalid and
    # changes nothing: the filter ends where a filter that got no messages ends.
    ekf, twin = ekf_after_a_start(), ekf_after_a_start()
    messages = []
    for s, v, std in msgs:
        v = list(v)
        if field == 0:
            v[0] = bad
        elif field == 1:
            std = bad
        m = Measurement(s, 1.05 if field != 2 else bad, v, std)
        messages.append(m if field != 3 else Measurement(s, 1.05, v + [bad], std))
    before = {s: r["invalid"] for s, r in ekf.rejections.items()}
    state, slip = ekf.step(messages, WheelCommand(np.zeros(4), np.full(4, 0.9)), 1.1)
    check_ekf_output(ekf, state, slip)
    for s in {s for s, _, _ in msgs}:
        assert ekf.rejections[s]["invalid"] - before.get(s, 0) == sum(1 for m in msgs if m[0] == s)
    twin.step([], WheelCommand(np.zeros(4), np.full(4, 0.9)), 1.1)
    np.testing.assert_array_equal(ekf.kf.x, twin.kf.x)
    np.testing.assert_array_equal(ekf.kf.P, twin.kf.P)
