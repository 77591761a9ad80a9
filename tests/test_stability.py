"""The linearised error dynamics of the paper's law, against the loop itself and by hand."""

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from experiments import stability
from experiments.stability import (
    closed_loop_jacobian,
    closed_loop_step,
    error_dynamics,
    rotation_gains,
    spectral_radius,
    stability_map,
)
from slipctl.params import PaperGains, RoverParams

ROVER = RoverParams.ishigami_testbed()
TABLE1 = PaperGains.table1()


@pytest.mark.parametrize(("k1", "k2", "k3", "k4", "k5", "k6", "speed"), [
    (10.0, 2.0, 0.3, 0.1, 0.3, 0.0, 0.033),        # [I Table I] at the simulated speed
    (300.0, 100.0, 0.3, 0.1, 0.3, 0.0, 0.033),
    (1000.0, 1000.0, 1.0, 0.5, 2.0, 0.7, 0.050),   # every gain on, faster than v_d
    (0.0, 5.0, 0.0, 2.0, 0.0, 0.0, 0.020),
])
def test_linearisation_matches_finite_differences_of_the_closed_loop(k1, k2, k3, k4, k5, k6,
                                                                     speed):
    # The loop: the controller's own step on an ideal plant (wheels move where they point,
    # least-squares twist, exact arc over the period). Central differences at steps h and h/2
    # combined by Richardson extrapolation, so the truncation error is O(h⁴) (h = 1e-4) and
    # rounding (about 1e-12 / h) stays below the tolerance.
    gains = dataclasses.replace(TABLE1, k1=k1, k2=k2, k3=k3, k4=k4, k5=k5, k6=k6)
    model = error_dynamics(gains, ROVER, speed, 0.5).A
    coarse = closed_loop_jacobian(gains, ROVER, speed, 0.5, eps=1e-4)
    fine = closed_loop_jacobian(gains, ROVER, speed, 0.5, eps=5e-5)
    fd = (4.0 * fine - coarse) / 3.0
    assert_allclose(model, fd, rtol=1e-6, atol=1e-7)
    assert np.max(np.abs(model)) > 0.5  # not a trivially small matrix


def test_the_path_is_an_equilibrium_of_the_loop():
    assert_allclose(closed_loop_step(np.zeros(4), TABLE1, ROVER, 0.033, 0.5), 0.0, atol=1e-14)


def test_rotation_gains_of_the_symmetric_test_bed():
    # Front pair turning at u (rear still): the body slides sideways at l u / 2 and yaws at u / 2
    # (half wheelbase l = 0.22 m); the rear pair gives the opposite slide.
    assert_allclose(rotation_gains(ROVER), [[0.11, -0.11], [0.5, 0.5]], atol=1e-12)


def test_heading_loop_alone_by_hand():
    # Only k2: u_p = −k2 V θ, so ω = ρ u_p / 2 and θ⁺ = (1 − k2 V T ρ / 2) θ. The pole is
    # 1 − k2 V T ρ / 2 and leaves the unit circle at k2 = 4 / (V T ρ).
    v, t = 0.033, 0.5
    rho = v / TABLE1.v_d_mps
    gains = dataclasses.replace(TABLE1, k1=0.0, k3=0.0, k4=0.0, k5=0.0, k6=0.0)
    for k2 in (1.0, 50.0, 300.0):
        poles = np.linalg.eigvals(error_dynamics(dataclasses.replace(gains, k2=k2), ROVER, v,
                                                 t).A)
        assert np.min(np.abs(poles - (1.0 - k2 * v * t * rho / 2))) < 1e-9
    edge = 4.0 / (v * t * rho)
    below = spectral_radius(dataclasses.replace(gains, k2=0.98 * edge), ROVER, v, t)
    above = spectral_radius(dataclasses.replace(gains, k2=1.02 * edge), ROVER, v, t)
    assert below <= 1.0 + 1e-12 < above


def test_no_gain_on_the_distance_leaves_it_marginal():
    # Without k1 nothing pulls l_e back: a pole stays at 1 (the rover keeps any offset).
    gains = dataclasses.replace(TABLE1, k1=0.0)
    assert spectral_radius(gains, ROVER, 0.033, 0.5) == pytest.approx(1.0, abs=1e-9)
    assert spectral_radius(TABLE1, ROVER, 0.033, 0.5) < 1.0


def test_stability_map_shape_and_orientation():
    k1 = [1.0, 10.0, 5000.0]
    k2 = [1.0, 2000.0]
    m = stability_map(k1, k2, TABLE1, ROVER, 0.033, 0.5)
    assert m.shape == (2, 3)
    assert m[0, 0] < 1.0 and m[0, 1] < 1.0      # small gains: stable
    assert m[0, 2] > 1.0 and m[1, 0] > 1.0      # a large k1 or a large k2: unstable
    assert m[0, 1] == spectral_radius(dataclasses.replace(TABLE1, k1=10.0, k2=1.0), ROVER,
                                      0.033, 0.5)


def test_speed_and_period_must_be_positive():
    with pytest.raises(ValueError, match="must be > 0"):
        error_dynamics(TABLE1, ROVER, 0.0, 0.5)
    assert math.isfinite(spectral_radius(TABLE1, ROVER, 0.1, 0.1))


@pytest.mark.parametrize(("bx", "by", "theta", "dy"), [
    (1.0, 0.0, 0.0, 1.0),             # forward, turning left: a quarter circle of radius 1/π
    (1.0, 0.0, math.pi / 2, 1.0),     # ... ends 1/π ahead and 1/π to the left
    (0.0, 1.0, 0.0, 1.0),             # sideways, turning left: 1/π to the left ...
    (0.0, 1.0, math.pi / 2, -1.0),    # ... and 1/π back
])
def test_one_period_follows_the_exact_arc_of_the_twist(monkeypatch, bx, by, theta, dy):
    # A twist of (bx, by) m/s and π rad/s held for T = 0.5 s turns the body a quarter turn.
    # At heading 0 the path's normal is the body's y, at heading π/2 its x: the distance to the
    # path grows by the body-frame displacement along that axis, ±1/π.
    monkeypatch.setattr(stability, "twist_from_wheel_velocities",
                        lambda *a: (bx, by, math.pi, None))
    z = closed_loop_step([0.02, theta, 0.0, theta], TABLE1, ROVER, 0.033, 0.5)
    assert z[0] == pytest.approx(0.02 + dy / math.pi, abs=1e-12)
    assert abs(z[1]) == pytest.approx(abs(math.remainder(theta + math.pi / 2, 2 * math.pi)))
    assert z[2] == pytest.approx(math.atan2(by, bx)) and z[3] == theta
