"""The imprint renderer and camera model against the kinematics they come from [T eqs 14–17]."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from sim.imprint import ImprintCameraSensor, default_sinkage_m, render_imprint
from slipctl.errors import ConfigError
from slipctl.imprint_camera import ImprintCamera
from slipctl.params import WheelParams
from slipctl.trace import lug_point_position

WHEEL = WheelParams.ding_wh2()  # r 157.35 mm, b 165 mm, 30 lugs, h 15 mm, λ 0.75


def _departure_x(slip, beta, l_p, phi_offset):
    """x of the lug-departure point (z_p = 0 on the way up) of the lug at φ_k [T eq 14]."""
    z0 = default_sinkage_m(WHEEL)
    kw = dict(slip=slip, side_slip_rad=beta, r_m=WHEEL.radius_m,
              r_s_m=WHEEL.shearing_radius_m, h_p_m=WHEEL.lug_height_m, l_p_m=l_p,
              width_m=WHEEL.width_m, sinkage_m=z0)

    def z(psi):
        return float(lug_point_position(psi, **kw)[2])

    psi0 = brentq(z, 1e-6, 1.5)
    # The lug at φ_k reaches the same rotation ψ0 after the wheel turned φ_k more.
    x_c_extra = (1.0 - slip) * WHEEL.shearing_radius_m * phi_offset / math.cos(beta)
    return float(lug_point_position(psi0, **kw)[0]) + x_c_extra


@pytest.mark.parametrize(("s", "beta_deg"), [(0.0, 0.0), (0.3, 10.0), (0.55, 25.0)])
def test_truth_spacing_matches_kinematics_and_eq15(s, beta_deg):
    beta = math.radians(beta_deg)
    shot = render_imprint(s, beta, WHEEL)
    # [T eq 15] by hand for Wh2: 2π(1 − s)(0.15735 + 0.75·0.015)/(30 cos β).
    hand = 2 * math.pi * (1 - s) * (0.15735 + 0.75 * 0.015) / (30 * math.cos(beta))
    assert_allclose(shot.truth.dx_p_m, hand, rtol=1e-12)
    # [T eq 9] from the trajectory [T eq 14]: departure points of neighbouring lugs.
    step = 2 * math.pi / WHEEL.n_lugs
    dx = _departure_x(s, beta, 0.03, step) - _departure_x(s, beta, 0.03, 0.0)
    assert_allclose(shot.truth.dx_p_m, dx, rtol=1e-9)
    # θ1, b1, l1 [T eqs 16–17].
    assert_allclose(shot.truth.theta1_rad, math.pi / 2 - beta, atol=1e-12)
    assert_allclose(shot.truth.b1_m, 0.165 * math.cos(beta), atol=1e-12)
    assert_allclose(shot.truth.l1_m, 0.165 * math.sin(beta), atol=1e-12)


def test_lug_tip_is_lowest_at_the_bottom():
    # [T eq 14] with "−h_p": at φ = 0 the tip is h below the rim bottom (docs/design.md §6).
    x, y, z = lug_point_position(0.0, slip=0.2, side_slip_rad=0.0, r_m=0.15, r_s_m=0.16,
                                 h_p_m=0.01, l_p_m=0.05, width_m=0.2, sinkage_m=0.008)
    assert_allclose([x, y, z], [0.0, 0.05, -0.018], atol=1e-15)


def _groove_positions(row: np.ndarray) -> np.ndarray:
    """Sub-pixel centres of the deepest runs along a depth row."""
    deep = row > row.max() - 1e-4
    edges = np.flatnonzero(np.diff(deep.astype(np.int8)))
    starts, ends = edges[::2] + 1, edges[1::2]
    if deep[0]:
        starts, ends = edges[1::2] + 1, edges[2::2]
    n = min(starts.size, ends.size)
    return 0.5 * (starts[:n] + ends[:n])


@pytest.mark.parametrize(("s", "beta_deg"), [(0.0, 0.0), (0.2, 0.0), (0.3, 15.0)])
def test_rendered_depth_has_the_truth_spacing(s, beta_deg):
    shot = render_imprint(s, math.radians(beta_deg), WHEEL, noise_std=0.0)
    k = shot.camera.px_per_m
    row = shot.depth_m[240].astype(float)
    x = _groove_positions(row)
    assert x.size >= 6
    slope = np.polyfit(np.arange(x.size), x, 1)[0]
    assert_allclose(slope / k, shot.truth.dx_p_m, rtol=0.01)


def test_depth_levels_and_track_width():
    shot = render_imprint(0.0, 0.0, WHEEL, noise_std=0.0)
    d = shot.depth_m
    z0, h = shot.truth.sinkage_m, WHEEL.lug_height_m
    k = shot.camera.px_per_m
    assert_allclose(d.max(), z0 + h, atol=1e-6)          # lug tips
    assert_allclose(np.median(d[240]), z0, atol=1e-6)     # hub-pressed floor between grooves
    rows = np.flatnonzero(d.max(axis=1) > 0)
    assert_allclose((rows[-1] - rows[0] + 1) / k, WHEEL.width_m, atol=3 / k)
    assert d[:rows[0]].max() == 0.0 and d[rows[-1] + 1:].max() == 0.0


def test_grooves_lean_by_the_side_slip():
    beta = math.radians(20.0)
    shot = render_imprint(0.2, beta, WHEEL, noise_std=0.0)
    a, b = 200, 280
    xa, xb = _groove_positions(shot.depth_m[a]), _groove_positions(shot.depth_m[b])
    # A groove through (x, y) continues at x + (y' − y) tan β [T eq 14: lug along (sin β, cos β)].
    shift = (b - a) * math.tan(beta)
    j = np.argmin(np.abs(xb[:, None] - (xa[None, :] + shift)), axis=0)
    assert_allclose(xb[j][2:-2], xa[2:-2] + shift, atol=1.0)


def test_image_properties_and_determinism():
    a = render_imprint(0.2, 0.1, WHEEL, rng=np.random.default_rng(1))
    b = render_imprint(0.2, 0.1, WHEEL, rng=np.random.default_rng(1))
    c = render_imprint(0.2, 0.1, WHEEL, rng=np.random.default_rng(2))
    assert a.image.dtype == np.uint8 and a.image.shape == (480, 640)
    assert np.array_equal(a.image, b.image)
    assert not np.array_equal(a.image, c.image)
    assert a.camera.image_size == (480, 640)
    small = render_imprint(0.2, 0.1, WHEEL, image_size=(240, 320))
    assert small.image.shape == (240, 320)
    assert_allclose(small.camera.px_per_m, 0.55 * 240 / 0.165)


def test_render_rejects_bad_input():
    with pytest.raises(ConfigError, match=r"render_imprint.slip = 1.2 is out of range"):
        render_imprint(1.2, 0.0, WHEEL)
    with pytest.raises(ConfigError, match="render_imprint.side_slip_rad"):
        render_imprint(0.2, 2.0, WHEEL)
    with pytest.raises(ConfigError, match="needs n_lugs >= 1 and h > 0"):
        render_imprint(0.2, 0.0, WheelParams(radius_m=0.1, width_m=0.1))
    with pytest.raises(ConfigError, match="light_dir"):
        render_imprint(0.2, 0.0, WHEEL, light_dir=(0.0, 0.0, -1.0))


# --- camera model ----------------------------------------------------------------------------


def test_nadir_homography_is_identity():
    cam = ImprintCamera(px_per_m=1000.0)
    assert_allclose(cam.homography, np.eye(3), atol=1e-12)
    assert cam.is_nadir
    assert_allclose(cam.m_per_px, 1e-3)


def test_tilted_homography_is_a_pinhole_projection():
    tilt, dist, k = math.radians(12.0), 0.6, 1500.0
    cam = ImprintCamera(px_per_m=k, tilt_rad=tilt, distance_m=dist)
    # Independent projection: camera centre C looking at the ground origin along its axis.
    axis = np.array([math.sin(tilt), 0.0, math.cos(tilt)])  # world, z into the ground
    centre = -dist * axis
    x_c = np.array([math.cos(tilt), 0.0, -math.sin(tilt)])
    y_c = np.array([0.0, 1.0, 0.0])
    f = k * dist
    cu, cv = cam.principal_point
    for gx, gy in [(0.0, 0.0), (0.05, -0.03), (-0.08, 0.06)]:
        p = np.array([gx, gy, 0.0]) - centre
        u = cu + f * (p @ x_c) / (p @ axis)
        v = cv + f * (p @ y_c) / (p @ axis)
        ur, vr = cu + k * gx, cv + k * gy  # rectified pixel of that ground point
        assert_allclose(cam.rect_to_observed(ur, vr), (u, v), atol=1e-9)
        assert_allclose(cam.observed_to_rect(u, v), (ur, vr), atol=1e-9)


def test_camera_validation():
    with pytest.raises(ConfigError, match="ImprintCamera.px_per_m"):
        ImprintCamera(px_per_m=0.0)
    with pytest.raises(ConfigError, match="ImprintCamera.tilt_rad"):
        ImprintCamera(px_per_m=100.0, tilt_rad=1.2)
    with pytest.raises(ConfigError, match="image_size"):
        ImprintCamera(px_per_m=100.0, image_size=(480,))


# --- sensor ----------------------------------------------------------------------------------


def test_sensor_captures_at_its_rate():
    sensor = ImprintCameraSensor(WHEEL, rate_hz=2.0, wheel_index=2, image_size=(120, 160))
    rng = np.random.default_rng(0)
    times = []
    for i in range(21):  # 0 … 2 s in 0.1 s steps
        t = 0.1 * i
        shot = sensor.maybe_capture(t, 0.2, 0.05, float("nan"), rng)
        if shot is not None:
            times.append(shot.t_s)
            assert shot.wheel_index == 2
            assert shot.image.shape == (120, 160)
            assert_allclose(shot.truth.slip, 0.2)
            assert_allclose(shot.truth.sinkage_m, default_sinkage_m(WHEEL))
    assert_allclose(times, [0.0, 0.5, 1.0, 1.5, 2.0], atol=1e-9)


def test_sensor_clips_and_validates():
    sensor = ImprintCameraSensor(WHEEL, image_size=(120, 160))
    shot = sensor.maybe_capture(0.0, 1.5, 0.0, 0.01, np.random.default_rng(0))
    assert shot is not None and shot.truth.slip == 0.95
    with pytest.raises(ConfigError, match="rng is given per capture"):
        ImprintCameraSensor(WHEEL, rng=np.random.default_rng(0))
    with pytest.raises(ConfigError, match="ImprintCameraSensor.rate_hz"):
        ImprintCameraSensor(WHEEL, rate_hz=0.0)


@pytest.mark.filterwarnings("error")  # a 0/0 in the shading would be a RuntimeWarning
def test_sensor_clips_the_sinkage_to_what_it_renders():
    # A wheel sunk deeper than r/2 (or a negative sinkage) is rendered, and labelled, at the
    # nearest renderable depth instead of raising: the sensor runs inside the simulator's step.
    half = 0.5 * WHEEL.radius_m
    for sinkage, drawn in ((1.2 * half, half), (half, half), (-1e-3, 0.0), (0.0, 0.0),
                           (0.3 * half, 0.3 * half)):
        sensor = ImprintCameraSensor(WHEEL, image_size=(120, 160))
        shot = sensor.maybe_capture(0.0, 0.2, 0.0, sinkage, np.random.default_rng(0))
        assert shot is not None and shot.truth.sinkage_m == drawn
        # The lugs' grooves are still drawn (darker than the flat ground around them).
        assert shot.depth_m.max() > 0.0 and shot.image.min() < 0.5 * shot.image.max()
    sensor = ImprintCameraSensor(WHEEL, image_size=(120, 160))
    shot = sensor.maybe_capture(0.0, 0.2, 0.0, math.nan, np.random.default_rng(0))
    assert shot is not None and shot.truth.sinkage_m == default_sinkage_m(WHEEL)


def test_core_camera_and_kinematics_do_not_need_cv2():
    code = ("import sys, slipctl.imprint_camera, slipctl.trace; "
            "bad = [m for m in ('cv2', 'sim', 'estimation') if m in sys.modules]; "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
    code = "import sys, sim.imprint; sys.exit(1 if 'estimation' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
