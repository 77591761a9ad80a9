"""Stage pictures of the trace-imprint pipeline: all written, also when estimation fails, and
each one different from the others."""

import itertools
import math

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimation.trace_imprint import STAGES, ImprintEstimator
from experiments.cli import main
from sim.imprint import render_imprint
from slipctl.params import WheelParams

WHEEL = WheelParams.ding_wh2()
FILES = [f"stage_{name}.png" for name in STAGES] + ["depth.png"]


def _pictures(out):
    imgs = {}
    for name in FILES:
        img = cv2.imread(str(out / name))
        assert img is not None, name
        imgs[name] = img
    return imgs


def _all_different(imgs):
    for (a, ia), (b, ib) in itertools.combinations(imgs.items(), 2):
        assert ia.shape != ib.shape or not np.array_equal(ia, ib), (a, b)


@pytest.mark.parametrize(("args", "rc", "said"), [
    (["--slip", "0.8"], 1, "estimate: none (trace merged or broken"),  # units merged
    (["--slip", "0.3", "--tilt-deg", "10"], 0, "estimate: s = 0.30"),
])
def test_every_stage_is_written_and_no_two_are_alike(tmp_path, capsys, args, rc, said):
    out = tmp_path / "imprint"
    assert main(["imprint", *args, "--out", str(out)]) == rc
    printed = capsys.readouterr().out
    assert said in printed and f"wrote {len(FILES)} images" in printed
    imgs = _pictures(out)
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    for img in imgs.values():
        assert img.shape[0] >= 500 and img.shape[1] >= 700  # a picture with room for text
    _all_different(imgs)


def test_inspection_of_a_failed_estimate_has_every_stage():
    shot = render_imprint(0.8, math.radians(10.0), WHEEL, rng=np.random.default_rng(2))
    insp = ImprintEstimator(WHEEL, shot.camera).inspect(shot.image)
    assert not insp.estimate.ok and insp.failed_step == "contour search"
    assert list(insp.stages) == list(STAGES)
    for img in insp.stages.values():
        assert img.dtype == np.uint8 and img.shape == (480, 640)
    # Everything after the view correction was computed only to be looked at.
    assert insp.filled == STAGES[2:]
    # The Otsu stage shows something (the rut walls), not an empty frame.
    assert 0 < np.count_nonzero(insp.stages["3_binary"]) < insp.stages["3_binary"].size


def test_inspection_of_a_refused_input():
    est = ImprintEstimator(WHEEL, render_imprint(0.2, 0.0, WHEEL).camera)
    ramp = np.tile(np.linspace(0.0, 1.0, 640), (480, 1))  # float: refused by the input check
    insp = est.inspect(ramp)
    assert insp.estimate.reason == "wrong dtype: expected uint8"
    assert insp.failed_step == "input check"
    assert list(insp.stages) == list(STAGES)
    # The input is shown scaled to gray levels: dark on the left, bright on the right.
    assert insp.stages["0_input"][0, 0] == 0 and insp.stages["0_input"][0, -1] == 255


def test_inspection_of_a_good_estimate_matches_the_estimate():
    shot = render_imprint(0.3, math.radians(-12.0), WHEEL, rng=np.random.default_rng(3))
    est_obj = ImprintEstimator(WHEEL, shot.camera)
    insp = est_obj.inspect(shot.image)
    assert insp.estimate == est_obj.estimate(shot.image)
    assert insp.estimate.ok and insp.failed_step == "" and insp.filled == ()
    g = insp.geometry
    # The drawn unit lines are the measured ones: spacing Δx_p, lean −12° (tan β_lines).
    assert_allclose(g["period_px"] / shot.camera.px_per_m, insp.estimate.dx_p_m, rtol=1e-12)
    assert_allclose(math.atan(g["tan_beta"]), insp.estimate.side_slip_rad, atol=1e-9)
    assert g["v_top"] < g["va"] < g["vb"] <= g["v_bot"] + 1
