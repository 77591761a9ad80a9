"""Trace-imprint estimation models [T eqs 16–18, D eq 15] and the image pipeline [T Sec. V]."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

import estimation.trace_imprint as ti
from estimation.trace_imprint import (
    REASONS,
    ImprintEstimator,
    TraceEstimate,
    _fundamental_period,
    side_slip_from_trace,
    slip_ratio_from_lug_spacing,
    slip_ratio_from_trace,
)
from sim.imprint import render_imprint
from slipctl.errors import ConfigError
from slipctl.imprint_camera import ImprintCamera
from slipctl.params import WheelParams
from slipctl.slip import convert_slip_ratio, slip_ratio
from slipctl.trace import trace_unit_spacing

WHEEL = WheelParams.ding_wh2()


# --- estimation models --------------------------------------------------------------------


def test_table1_of_the_trace_paper_is_reproduced():
    # [T Table 1] gives Δx_p and the estimates s_e but neither the lug count n nor r_s. Its
    # first row fixes the pitch 2π r_s / n: s_e = 0.01 at Δx_p = 46.0 mm means
    # 2π r_s / n = 46.0 / (1 − 0.01) = 46.46 mm [T eq 18 with θ1 = π/2]. With n = 21 lugs
    # that is r_s = 155.3 mm, close to the stated r = 156 mm. Rows 2–4 are then a real test.
    pitch_m = 0.0460 / (1.0 - 0.01)
    n = 21
    r_s = pitch_m * n / (2.0 * math.pi)
    dx = np.array([46.0, 39.1, 30.7, 21.5]) * 1e-3
    s_e = np.array([0.01, 0.16, 0.33, 0.53])
    assert_allclose(slip_ratio_from_trace(dx, n, r_s), s_e, atol=0.01)
    # And the measured slips s_m within the paper's 0.03.
    assert_allclose(slip_ratio_from_trace(dx, n, r_s), [0.03, 0.13, 0.34, 0.55], atol=0.03)


def test_slip_from_trace_hand_case():
    # n = 30, r_s = 0.1686 m, θ1 = 70°: pitch 2π·0.1686/30 = 0.035311 m;
    # Δx_p = 0.0300 m → s = 1 − 0.0300·sin 70°/0.035311 = 1 − 0.0300·0.939693/0.035311.
    s = slip_ratio_from_trace(0.0300, 30, 0.1686, math.radians(70.0))
    assert_allclose(s, 1.0 - 0.0300 * 0.9396926 / (2 * math.pi * 0.1686 / 30), rtol=1e-6)
    assert_allclose(s, 0.20166, atol=1e-4)
    assert isinstance(s, float)


@given(st.floats(-0.5, 0.95), st.floats(-1.0, 1.0))
def test_slip_from_trace_inverts_spacing(s, beta):
    dx = trace_unit_spacing(s, beta, WHEEL.n_lugs, WHEEL.shearing_radius_m)
    back = slip_ratio_from_trace(dx, WHEEL.n_lugs, WHEEL.shearing_radius_m, math.pi / 2 - beta)
    assert_allclose(back, s, atol=1e-12)


def test_side_slip_from_trace_cases():
    assert_allclose(side_slip_from_trace(0.1, 0.1), math.radians(45.0), atol=1e-12)
    assert_allclose(side_slip_from_trace(0.165, 0.0), 0.0, atol=1e-12)
    assert side_slip_from_trace(0.16, -0.03) < 0.0
    # b1 = b_w sin θ1, l1 = b_w cos θ1 with θ1 = 60° → β = 30° [T eqs 16–17].
    assert_allclose(side_slip_from_trace(0.2 * math.sin(math.radians(60)),
                                         0.2 * math.cos(math.radians(60))),
                    math.radians(30.0), atol=1e-12)


@given(st.floats(0.05, 0.4), st.floats(math.radians(20), math.radians(160)))
def test_side_slip_is_pi_half_minus_theta1(b_w, theta1):
    beta = side_slip_from_trace(b_w * math.sin(theta1), b_w * math.cos(theta1))
    assert_allclose(beta, math.pi / 2 - theta1, atol=1e-12)


def test_lug_spacing_slip_branches():
    r_tip, n = 0.150, 24
    arc = r_tip * 2 * math.pi / n
    assert_allclose(slip_ratio_from_lug_spacing(arc, n, r_tip), 0.0, atol=1e-12)
    assert_allclose(slip_ratio_from_lug_spacing(0.5 * arc, n, r_tip), 0.5, atol=1e-12)
    assert_allclose(slip_ratio_from_lug_spacing(2.0 * arc, n, r_tip), -0.5, atol=1e-12)
    assert math.isnan(slip_ratio_from_lug_spacing(0.0, n, r_tip))


@given(st.floats(0.2, 3.0))
def test_lug_spacing_slip_matches_smooth_wheel_definition(ratio):
    # [D eq 15] is [D eq 3] with v T = L and ω T = γ_L: compare with slipctl.slip.
    wh1 = WheelParams.ding_wh1(lug_height_m=0.010)
    arc = wh1.lug_tip_radius_m * 2 * math.pi / wh1.n_lugs
    L = ratio * arc
    s2 = slip_ratio_from_lug_spacing(L, wh1.n_lugs, wh1.lug_tip_radius_m)
    ref = slip_ratio(L, 2 * math.pi / wh1.n_lugs, wh1.lug_tip_radius_m)
    assert_allclose(s2, ref, atol=1e-12)


@given(st.floats(0.05, 0.99))
def test_both_papers_agree_after_conversion(ratio):
    # [T eq 18] with r_s and [D eq 15] with r + h describe the same spacing: converting ŝ2 to
    # the r_s definition (docs/design.md §4) must give [T eq 18]'s value (both driving here).
    wh = WHEEL
    L = ratio * 2 * math.pi * wh.shearing_radius_m / wh.n_lugs
    s2 = slip_ratio_from_lug_spacing(L, wh.n_lugs, wh.lug_tip_radius_m)
    s_t = slip_ratio_from_trace(L, wh.n_lugs, wh.shearing_radius_m)
    assert_allclose(convert_slip_ratio(s2, wh.lug_tip_radius_m, wh.shearing_radius_m), s_t,
                    atol=1e-12)


def test_fundamental_beats_a_stronger_second_harmonic():
    # A narrow groove lit from the side is a bright and a dark edge: its second harmonic is
    # stronger than the fundamental. Period 40 px, 16 periods.
    x = np.arange(640.0)
    ph = 2 * np.pi * x / 40.0
    prof = 0.4 * np.sin(ph) + 1.0 * np.sin(2 * ph + 0.3) + 0.3 * np.sin(3 * ph)
    spec = np.abs(np.fft.rfft(prof))
    assert spec[32] > 2 * spec[16]  # the trap is real
    period, _, snr = _fundamental_period(prof, 5.0, 120.0)
    assert_allclose(period, 40.0, atol=0.05)
    assert snr > 100


# --- image pipeline: failures ---------------------------------------------------------------

CAM = ImprintCamera(px_per_m=1600.0, image_size=(480, 640))


@pytest.fixture(scope="module")
def estimator():
    return ImprintEstimator(WHEEL, CAM)


def _assert_failed(est: TraceEstimate, reason: str):
    assert est.ok is False
    assert est.reason == reason
    assert reason in REASONS
    for name in ("slip", "side_slip_rad", "dx_p_m", "theta1_rad", "slip_std",
                 "side_slip_std_rad", "dx_p_std_m", "dx_p_spectral_m"):
        assert math.isnan(getattr(est, name)), name


@pytest.mark.parametrize("image", [
    np.zeros((480, 640), np.float32),
    np.zeros((480, 640), np.uint16),
    np.zeros((480, 640), bool),
    [[0, 1], [2, 3]],
    None,
])
def test_wrong_dtype(estimator, image):
    _assert_failed(estimator.estimate(image), "wrong dtype: expected uint8")


@pytest.mark.parametrize("shape", [(480, 640, 3), (640,), (1, 480, 640)])
def test_wrong_shape(estimator, shape):
    _assert_failed(estimator.estimate(np.zeros(shape, np.uint8)),
                   "wrong shape: expected 2-D gray image")


def test_wrong_size(estimator):
    _assert_failed(estimator.estimate(np.zeros((240, 320), np.uint8)),
                   "wrong size: image does not match the camera")


@pytest.mark.parametrize("value", [0, 128, 255])
def test_blank_image(estimator, value):
    _assert_failed(estimator.estimate(np.full((480, 640), value, np.uint8)), "blank image")


def test_noise_without_trace(estimator):
    rng = np.random.default_rng(3)
    img = np.clip(rng.normal(128, 6, (480, 640)), 0, 255).astype(np.uint8)
    _assert_failed(estimator.estimate(img), "no trace found")


@pytest.mark.parametrize("s", [0.7, 0.85])
def test_merged_trace_beyond_the_method(estimator, s):
    shot = render_imprint(s, math.radians(10.0), WHEEL, rng=np.random.default_rng(5))
    _assert_failed(estimator.estimate(shot.image), "trace merged or broken")


def test_broken_trace(estimator):
    # Flatten most of the track (a rut without units): the trace is broken.
    shot = render_imprint(0.2, 0.0, WHEEL, rng=np.random.default_rng(6))
    img = shot.image.copy()
    rows = np.flatnonzero(shot.depth_m.max(axis=1) > 0)
    a, b = rows[0] + 6, rows[-1] - 6
    rng = np.random.default_rng(7)
    img[a:b] = np.clip(rng.normal(100, 3, (b - a, img.shape[1])), 0, 255).astype(np.uint8)
    _assert_failed(estimator.estimate(img), "trace merged or broken")


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0, 1, 2, 5, 40, 255]))
def test_estimate_never_raises(seed, spread):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, spread + 1, (480, 640), dtype=np.uint8)
    est = ImprintEstimator(WHEEL, CAM).estimate(img)
    assert est.ok in (True, False)
    if not est.ok:
        assert est.reason in REASONS


def test_estimator_rejects_bad_config():
    with pytest.raises(ConfigError, match="ImprintEstimator.max_slip"):
        ImprintEstimator(WHEEL, CAM, max_slip=2.0)
    with pytest.raises(ConfigError, match="n_lugs >= 1"):
        ImprintEstimator(WheelParams(radius_m=0.1, width_m=0.1), CAM)


# --- image pipeline: accuracy on rendered images ----------------------------------------------


@pytest.mark.parametrize(("s", "beta_deg"), [(0.0, 0.0), (0.1, 20.0), (0.3, 5.0), (0.4, 30.0),
                                             (0.5, 10.0), (0.6, 0.0), (0.6, 30.0)])
def test_round_trip_nadir(s, beta_deg):
    shot = render_imprint(s, math.radians(beta_deg), WHEEL,
                          rng=np.random.default_rng(int(100 * s + beta_deg)))
    est = ImprintEstimator(WHEEL, shot.camera).estimate(shot.image)
    assert est.ok, est.reason
    assert abs(est.slip - s) <= 0.02
    assert abs(math.degrees(est.side_slip_rad) - beta_deg) <= 1.0
    assert abs(est.dx_p_m - shot.truth.dx_p_m) <= 0.02 * shot.truth.dx_p_m
    assert abs(est.theta1_rad - shot.truth.theta1_rad) <= math.radians(1.0)
    assert est.slip_std > 0 and est.side_slip_std_rad > 0 and est.dx_p_std_m > 0


@pytest.mark.parametrize(("s", "beta_deg"), [(0.2, 10.0), (0.5, 20.0)])
def test_round_trip_tilted_camera(s, beta_deg):
    shot = render_imprint(s, math.radians(beta_deg), WHEEL, camera_tilt_rad=math.radians(10),
                          rng=np.random.default_rng(11))
    est = ImprintEstimator(WHEEL, shot.camera).estimate(shot.image)
    assert est.ok, est.reason
    assert abs(est.slip - s) <= 1.5 * 0.02
    assert abs(math.degrees(est.side_slip_rad) - beta_deg) <= 1.5 * 1.0


def test_tilt_matters_without_view_correction():
    # The same tilted image read with a nadir camera model gives a worse spacing: the view
    # correction is doing work.
    shot = render_imprint(0.2, 0.0, WHEEL, camera_tilt_rad=math.radians(20),
                          rng=np.random.default_rng(12))
    good = ImprintEstimator(WHEEL, shot.camera).estimate(shot.image)
    naive = ImprintEstimator(WHEEL, CAM).estimate(shot.image)
    assert good.ok
    assert abs(good.slip - 0.2) < 0.02
    assert not naive.ok or abs(naive.slip - 0.2) > 2 * abs(good.slip - 0.2)


def test_negative_side_slip_and_segmentation_estimate():
    shot = render_imprint(0.2, math.radians(-15.0), WHEEL, rng=np.random.default_rng(13))
    est = ImprintEstimator(WHEEL, shot.camera).estimate(shot.image)
    assert est.ok
    assert_allclose(math.degrees(est.side_slip_rad), -15.0, atol=1.0)
    assert est.l1_m < 0
    assert est.n_units >= 3
    assert_allclose(est.dx_p_segmentation_m, shot.truth.dx_p_m, rtol=0.02)
    assert_allclose(math.pi / 2 - est.theta1_hough_rad, math.radians(-15.0), atol=0.02)


def test_stages_are_images(estimator):
    shot = render_imprint(0.3, math.radians(10), WHEEL, rng=np.random.default_rng(14))
    est, stages = estimator.estimate_with_stages(shot.image)
    assert est.ok
    assert list(stages) == ["0_input", "1_view_corrected", "2_retinex", "3_binary", "4_opened",
                            "5_filtered", "6_segmentation", "7_features"]
    for img in stages.values():
        assert img.dtype == np.uint8 and img.shape == (480, 640)
    # Same numbers with and without the stage images.
    assert estimator.estimate(shot.image) == est


def test_stages_with_a_tilted_camera():
    shot = render_imprint(0.3, math.radians(10), WHEEL, camera_tilt_rad=math.radians(10),
                          rng=np.random.default_rng(15))
    est_obj = ImprintEstimator(WHEEL, shot.camera)
    est, stages = est_obj.estimate_with_stages(shot.image)
    assert est.ok and len(stages) == 8
    assert not np.array_equal(stages["0_input"], stages["1_view_corrected"])
    assert est_obj.estimate(shot.image) == est


@settings(max_examples=12, deadline=None)
@given(st.floats(0.0, 0.6), st.floats(-30.0, 30.0), st.integers(0, 2**31 - 1))
def test_round_trip_anywhere_in_the_valid_range(s, beta_deg, seed):
    shot = render_imprint(s, math.radians(beta_deg), WHEEL, rng=np.random.default_rng(seed))
    est = ImprintEstimator(WHEEL, shot.camera).estimate(shot.image)
    assert est.ok, est.reason
    assert abs(est.slip - s) <= 0.02
    assert abs(math.degrees(est.side_slip_rad) - beta_deg) <= 1.0


def test_the_slip_std_is_the_spacing_and_angle_stds_through_eq_18():
    # σ_s² = (∂s/∂Δx_p σ_Δx)² + (∂s/∂θ1 σ_β)² (θ1 = π/2 − β), the derivatives of [T eq 18] taken
    # here by central differences: with 20° of side slip the angle term is not negligible.
    shot = render_imprint(0.3, math.radians(20.0), WHEEL, rng=np.random.default_rng(1))
    est = ImprintEstimator(WHEEL, shot.camera).estimate(shot.image)
    assert est.ok

    def s_of(dx, th):
        return slip_ratio_from_trace(dx, WHEEL.n_lugs, WHEEL.shearing_radius_m, th)

    h_dx, h_th = 1e-7, 1e-6
    ds_dx = (s_of(est.dx_p_m + h_dx, est.theta1_rad) - s_of(est.dx_p_m - h_dx, est.theta1_rad)) / (
        2 * h_dx)
    ds_dth = (s_of(est.dx_p_m, est.theta1_rad + h_th) - s_of(est.dx_p_m, est.theta1_rad - h_th)) / (
        2 * h_th)
    angle_term = abs(ds_dth) * est.side_slip_std_rad
    assert angle_term > 0.2 * abs(ds_dx) * est.dx_p_std_m
    assert est.slip_std == pytest.approx(math.hypot(ds_dx * est.dx_p_std_m, angle_term), rel=1e-6)


def test_the_spacing_std_covers_half_the_segmentation_disagreement(monkeypatch):
    # Segmented units spaced 10 % wider than the spectral fundamental: Δx_p's std is at least
    # half the difference of the two spacings.
    shot = render_imprint(0.3, math.radians(20.0), WHEEL, rng=np.random.default_rng(1))
    est = ImprintEstimator(WHEEL, shot.camera)
    plain = est.estimate(shot.image)
    period = ti._period_from_positions
    monkeypatch.setattr(ti, "_period_from_positions", lambda x, guess: 1.1 * period(x, guess))
    wide = est.estimate(shot.image)
    assert wide.ok and wide.dx_p_m == plain.dx_p_m
    dev = abs(wide.dx_p_segmentation_m - wide.dx_p_spectral_m)
    assert dev > 0.05 * wide.dx_p_m
    assert wide.dx_p_std_m >= 0.5 * dev
    assert wide.dx_p_std_m > 5.0 * plain.dx_p_std_m


def test_the_angle_std_covers_half_the_tensor_to_phase_disagreement(monkeypatch):
    # The band's structure-tensor angle 3° off: the phase of the fundamental still gives the
    # true angle, and β's std is at least half the difference between the two.
    shot = render_imprint(0.3, math.radians(20.0), WHEEL, rng=np.random.default_rng(1))
    est = ImprintEstimator(WHEEL, shot.camera)
    tensor = ti._tensor_beta
    angles = []

    def band_angle_off(band, weight=None):
        beta, coherence = tensor(band, weight)
        angles.append(beta + (math.radians(3.0) if len(angles) == 1 else 0.0))
        return angles[-1], coherence

    monkeypatch.setattr(ti, "_tensor_beta", band_angle_off)
    off = est.estimate(shot.image)
    assert off.ok and len(angles) == 2
    assert math.degrees(off.side_slip_rad) == pytest.approx(20.0, abs=1.0)
    assert off.side_slip_std_rad >= 0.5 * abs(angles[1] - off.side_slip_rad)
    assert off.side_slip_std_rad > math.radians(1.0)


def test_negative_side_slip_beyond_the_limit_is_out_of_range():
    shot = render_imprint(0.2, math.radians(-30.0), WHEEL, rng=np.random.default_rng(13))
    refused = ImprintEstimator(WHEEL, shot.camera,
                               max_side_slip_rad=math.radians(20.0)).estimate(shot.image)
    _assert_failed(refused, "features out of range")
    read = ImprintEstimator(WHEEL, shot.camera).estimate(shot.image)
    assert read.ok and math.degrees(read.side_slip_rad) == pytest.approx(-30.0, abs=1.0)


@pytest.mark.parametrize(("refused", "read", "band"), [(1.4, 1.2, (0.8, 1.0)),
                                                       (0.5, 0.7, (1.3, 1.7))],
                         ids=["narrower", "much_wider"])
def test_a_track_of_another_width_than_the_wheel_is_not_its_trace(refused, read, band):
    # The trace of a 0.165 m wheel read for a wheel of another width. Read for one 1.4 times
    # as wide, its contours are 0.71 of that width apart, below the 0.8 a track of that wheel
    # has (1.2 times, 0.83, is read); for one half as wide they are 2.0 apart, above the 1.7 a
    # track has (0.7 times, 1.46, is read).
    shot = render_imprint(0.2, 0.0, WHEEL, rng=np.random.default_rng(7))
    other = dataclasses.replace(WHEEL, width_m=refused * WHEEL.width_m)
    _assert_failed(ImprintEstimator(other, shot.camera).estimate(shot.image), "no trace found")
    close = dataclasses.replace(WHEEL, width_m=read * WHEEL.width_m)
    est = ImprintEstimator(close, shot.camera).estimate(shot.image)
    assert est.ok and est.slip == pytest.approx(0.2, abs=0.02)
    assert band[0] < est.track_width_m / close.width_m < band[1]
