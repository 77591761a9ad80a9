"""The trace-imprint estimator on odd images: a documented reason or a valid estimate, never an
exception, and no catch-all that would hide one."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import estimation.trace_imprint as ti
from estimation.trace_imprint import REASONS, ImprintEstimator
from sim.imprint import render_imprint
from slipctl.imprint_camera import ImprintCamera
from slipctl.params import WheelParams

WHEEL = WheelParams.ding_wh2()
H, W = 480, 640
NADIR = ImprintCamera(px_per_m=1600.0, image_size=(H, W))
TILTED = ImprintCamera(px_per_m=1600.0, image_size=(H, W), tilt_rad=math.radians(10.0))
ESTIMATORS = {"nadir": ImprintEstimator(WHEEL, NADIR), "tilted": ImprintEstimator(WHEEL, TILTED)}
NUMBERS = ("slip", "side_slip_rad", "dx_p_m", "theta1_rad", "b1_m", "l1_m", "dx_p_spectral_m",
           "slip_std", "side_slip_std_rad", "dx_p_std_m", "track_width_m")


@lru_cache(maxsize=4)
def _trace(camera_name: str, s: float = 0.2, beta_deg: float = 10.0) -> np.ndarray:
    tilt = 0.0 if camera_name == "nadir" else math.radians(10.0)
    shot = render_imprint(s, math.radians(beta_deg), WHEEL, camera_tilt_rad=tilt,
                          rng=np.random.default_rng(1))
    img = shot.image
    img.setflags(write=False)
    return img


def assert_reason_or_valid(est, estimator):
    """A failure has a documented reason and no numbers; an estimate is in the method's range."""
    if not est.ok:
        assert est.reason in REASONS
        assert all(math.isnan(getattr(est, n)) for n in NUMBERS)
        return
    assert est.reason == ""
    assert all(math.isfinite(getattr(est, n)) for n in NUMBERS)
    assert estimator.min_slip <= est.slip <= estimator.max_slip
    assert abs(est.side_slip_rad) <= estimator.max_side_slip_rad
    assert est.slip_std > 0 and est.side_slip_std_rad > 0 and est.dx_p_std_m > 0
    assert est.dx_p_m > 0
    assert 0.8 * WHEEL.width_m <= est.track_width_m <= 1.7 * WHEEL.width_m
    assert math.isclose(est.theta1_rad, 0.5 * math.pi - est.side_slip_rad, abs_tol=1e-12)


def _grid():
    return np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))


@st.composite
def odd_images(draw):
    """An odd 480×640 uint8 image of one of several kinds, from hypothesis' parameters."""
    kind = draw(st.sampled_from([
        "blank", "noise", "saturated", "dots", "thin_line", "stripes", "ramp", "checker",
        "rut_only", "trace_rows_blanked", "trace_cols_blanked", "trace_gain", "trace_layout"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    level = draw(st.integers(0, 255))
    cam = draw(st.sampled_from(sorted(ESTIMATORS)))
    if kind == "blank":
        img = np.full((H, W), level, np.uint8)
    elif kind == "noise":
        spread = draw(st.sampled_from([1, 2, 7, 8, 40, 255]))
        img = np.clip(level + rng.integers(-spread, spread + 1, (H, W)), 0, 255).astype(np.uint8)
    elif kind == "saturated":
        img = np.where(rng.random((H, W)) < draw(st.floats(0.0, 1.0)), 255, 0).astype(np.uint8)
    elif kind == "dots":
        img = np.full((H, W), level, np.uint8)
        n = draw(st.integers(1, 60))
        img[rng.integers(0, H, n), rng.integers(0, W, n)] = draw(st.integers(0, 255))
    elif kind == "thin_line":
        img = np.full((H, W), level, np.uint8)
        r = draw(st.integers(0, H - 1))
        img[r:r + draw(st.integers(1, 3))] = draw(st.integers(0, 255))
        if draw(st.booleans()):
            c = draw(st.integers(0, W - 1))
            img[:, c:c + draw(st.integers(1, 3))] = draw(st.integers(0, 255))
    elif kind == "stripes":
        u, v = _grid()
        ang, period = draw(st.floats(-1.5, 1.5)), draw(st.floats(2.0, 300.0))
        x = u * math.cos(ang) + v * math.sin(ang)
        img = (127.5 + 127.5 * np.sign(np.sin(2 * math.pi * x / period))).astype(np.uint8)
        if draw(st.booleans()):  # confined to a band, like a track
            a = draw(st.integers(0, H - 2))
            b = draw(st.integers(a + 1, H))
            img[:a] = level
            img[b:] = level
    elif kind == "ramp":
        u, v = _grid()
        gu, gv = draw(st.floats(-2.0, 2.0)), draw(st.floats(-2.0, 2.0))
        img = np.clip(gu * u + gv * v + level, 0, 255).astype(np.uint8)
    elif kind == "checker":
        u, v = _grid()
        sq = draw(st.integers(1, 120))
        img = (((u // sq + v // sq) % 2) * 255).astype(np.uint8)
    elif kind == "rut_only":
        img = np.full((H, W), 128, np.uint8)
        a = draw(st.integers(0, H - 2))
        b = draw(st.integers(a + 1, min(H, a + 300)))
        img[a:b] = rng.integers(0, 256, (b - a, W)) if draw(st.booleans()) else level
    else:
        img = _trace(cam).copy()
        if kind == "trace_rows_blanked":
            a = draw(st.integers(0, H - 1))
            img[a:draw(st.integers(a, H))] = level
        elif kind == "trace_cols_blanked":
            a = draw(st.integers(0, W - 1))
            img[:, a:draw(st.integers(a, W))] = level
        elif kind == "trace_gain":
            g, o = draw(st.floats(0.0, 4.0)), draw(st.floats(-255.0, 255.0))
            img = np.clip(img * g + o, 0, 255).astype(np.uint8)
        else:  # the same pixels in other memory layouts
            img = draw(st.sampled_from([
                np.asfortranarray(img), img[::-1, ::-1], np.repeat(img, 2, axis=1)[:, ::2],
                np.ma.masked_array(img, mask=False), _trace(cam)]))
    return cam, kind, img


@settings(max_examples=150, deadline=None)
@given(odd_images())
def test_odd_images_give_a_reason_or_a_valid_estimate(case):
    cam, _, img = case
    est = ESTIMATORS[cam].estimate(img)  # an exception here fails the test
    assert_reason_or_valid(est, ESTIMATORS[cam])


BAD_INPUTS = st.one_of(
    st.sampled_from([None, 3, "image", [[0, 1], [2, 3]], b"\x00" * 16]),
    st.builds(lambda dt: np.zeros((H, W), dt),
              st.sampled_from([np.float32, np.float64, np.int8, np.int16, np.int32, np.int64,
                               np.uint16, np.uint32, bool, np.complex64])),
    st.builds(lambda shape: np.zeros(shape, np.uint8),
              st.sampled_from([(W,), (H, W, 3), (H, W, 1), (1, H, W), (0, 0), (H, 0),
                               (W, H), (H - 1, W), (H, W + 1), ()])),
)


@given(BAD_INPUTS, st.sampled_from(sorted(ESTIMATORS)))
def test_wrong_type_or_shape_gives_a_reason(image, cam):
    est = ESTIMATORS[cam].estimate(image)
    assert not est.ok and est.reason in REASONS[:3]


@settings(max_examples=30, deadline=None)
@given(st.integers(16, 96), st.integers(16, 96), st.sampled_from([0.0, 0.3]),
       st.integers(0, 2**32 - 1), st.sampled_from(["noise", "stripes", "blank"]))
def test_tiny_cameras(h, w, tilt, seed, kind):
    est = ImprintEstimator(WHEEL, ImprintCamera(px_per_m=1600.0, image_size=(h, w),
                                                tilt_rad=tilt))
    rng = np.random.default_rng(seed)
    if kind == "noise":
        img = rng.integers(0, 256, (h, w), dtype=np.uint8)
    elif kind == "stripes":
        img = ((np.arange(w) // 3 % 2) * 255 * np.ones((h, 1))).astype(np.uint8)
    else:
        img = np.full((h, w), 77, np.uint8)
    assert_reason_or_valid(est.estimate(img), est)


def test_reasons_are_documented_and_have_no_catch_all():
    assert "internal error" not in REASONS
    assert len(set(REASONS)) == len(REASONS)
    for reason in REASONS:
        assert reason in ti.__doc__ or reason in ti.REASONS


@pytest.mark.parametrize("helper", ["_tensor_beta", "_fundamental_period", "_deskewed_profile"])
def test_a_defect_inside_the_pipeline_propagates(monkeypatch, helper):
    # A bug inside a stage must surface as the exception it is, not as a failed estimate.
    def broken(*args, **kwargs):
        raise ZeroDivisionError("defect in " + helper)

    monkeypatch.setattr(ti, helper, broken)
    with pytest.raises(ZeroDivisionError, match=helper):
        ESTIMATORS["nadir"].estimate(_trace("nadir"))


def test_ramps_and_steps_are_not_read_as_traces():
    # Found by the search above: clipped ramps used to give "estimates" with s = −100 and a
    # track as wide as the image.
    u, v = _grid()
    for gu, gv, off in ((1.0, 0.9, -120.0), (0.4, -0.3, 200.0), (2.0, 0.0, -300.0)):
        img = np.clip(gu * u + gv * v + off, 0, 255).astype(np.uint8)
        est = ESTIMATORS["nadir"].estimate(img)
        assert not est.ok and est.reason in REASONS


def test_a_trace_in_other_memory_layouts_reads_the_same():
    img = _trace("nadir")
    ref = ESTIMATORS["nadir"].estimate(img)
    assert ref.ok
    for other in (np.asfortranarray(img), np.ascontiguousarray(img[::-1, ::-1])[::-1, ::-1],
                  np.ma.masked_array(img, mask=False)):
        est = ESTIMATORS["nadir"].estimate(other)
        assert est.ok and math.isclose(est.slip, ref.slip, abs_tol=1e-9)


@pytest.mark.parametrize("period_px", [110.0, 150.0, 200.0])
def test_a_pattern_coarser_than_any_trace_is_not_read_by_its_harmonic(period_px):
    # Square-wave stripes across a band as wide as a track, with a period longer than the
    # longest unit spacing searched (2π r_s / n · (1 − min_slip) = 56.5 px · 1.4 = 79 px here).
    # Their third harmonic, p / 3, lies inside the searched band; read as the fundamental it
    # would give s = 1 − (p / 3) / 56.5 px, a plausible number (0.35 to −0.18) from a pattern
    # no wheel of this size makes.
    u, v = _grid()
    x = u * math.cos(0.1) + v * math.sin(0.1)
    img = (127.5 + 127.5 * np.sign(np.sin(2 * math.pi * x / period_px))).astype(np.uint8)
    img[:90] = 128
    img[390:] = 128  # 300 px = 1.14 wheel widths: a track's width
    est = ESTIMATORS["nadir"].estimate(img)
    assert not est.ok and est.reason == "trace merged or broken"


def test_side_slip_beyond_the_limit_is_out_of_range():
    shot = render_imprint(0.2, math.radians(55.0), WHEEL, rng=np.random.default_rng(4))
    est = ImprintEstimator(WHEEL, shot.camera, max_side_slip_rad=math.radians(45.0))
    refused = est.estimate(shot.image)
    assert not refused.ok and refused.reason == "features out of range"
    read = ImprintEstimator(WHEEL, shot.camera).estimate(shot.image)  # default limit 60°
    assert read.ok and abs(math.degrees(read.side_slip_rad) - 55.0) < 5.0
