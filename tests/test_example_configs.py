"""The example configs beside table2.toml run, at a short duration, and show what they say."""

import math
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from experiments.cli import packaged_config
from experiments.config import load_runs
from experiments.episode import run_episode
from experiments.scenario import build_scenario
from sim.terrain import HeightMapTerrain, PatchedTerrain

EXAMPLES = ["arc.toml", "heightmap.toml", "sensors.toml", "faults.toml"]


def runs(name, *overrides):
    return [(s.config, run_episode(s.config)) for s in load_runs(packaged_config(name),
                                                                  list(overrides))]


@pytest.mark.parametrize("name", EXAMPLES)
def test_examples_are_explained(name):
    text = packaged_config(name).read_text()
    # An opening paragraph saying what the example is, and how to run it.
    assert text.startswith("# ") and f"slipctl run experiments/configs/{name}" in text
    # Every table is introduced by a comment (on its line or the line before).
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if re.match(r"^\[", line):
            assert "#" in line or lines[i - 1].startswith("#"), f"{name}: {line} unexplained"


def test_arc():
    by = {cfg["controller"]["kind"]: res for cfg, res in runs("arc.toml", "duration_s=8.0")}
    assert set(by) == {"paper", "nmpc", "none"}
    for res in by.values():
        ts = res.timeseries
        # On a left-hand arc of radius 1.5 m from heading 0 the path heading is progress / R.
        assert_allclose(ts["theta_d_rad"][-1], ts["progress_m"][-1] / 1.5, rtol=1e-9)
        assert ts["theta_d_rad"][-1] > math.radians(5.0)
    rms = {k: r.metrics["rms_distance_m"] for k, r in by.items()}
    # Straight wheels leave the arc; the paper's law lags behind the turn; the NMPC follows.
    assert rms["nmpc"] < rms["paper"] < rms["none"]


def test_heightmap():
    (cfg, res), = runs("heightmap.toml", "duration_s=20.0")
    sc = build_scenario(cfg)
    assert isinstance(sc.terrain, PatchedTerrain)
    assert isinstance(sc.terrain.base, HeightMapTerrain)
    # Bumps of about 8 mm on the 7.5° plane: heights off the plane by millimetres.
    x, y = np.meshgrid(np.linspace(0.0, 1.5, 31), np.linspace(-0.5, 0.5, 21))
    plane = -np.tan(math.radians(7.5)) * -y  # the ground falls toward −y
    off = np.asarray(sc.terrain.height(x, y)) - plane
    off -= off.mean()
    assert 0.003 < np.std(off) < 0.02
    # Without the patch the same bumpy ground slips less where the patch would be.
    (_, flat_soil), = runs("heightmap.toml", "duration_s=20.0", "terrain.patches=[]")
    ts, ref = res.timeseries, flat_soil.timeseries
    n = min(len(ts["t_s"]), len(ref["t_s"]))
    extra = ts["slip1"][:n] - ref["slip1"][:n]
    before = ts["x_m"][:n] < 0.45 - 0.22 - 0.02   # front wheels not yet in the patch
    assert np.all(np.abs(extra[before]) < 1e-9)
    assert np.max(extra) > 0.03
    # The bumps move the load between wheels from step to step, which a plane does not (there
    # the load drifts only slowly, as the heading wanders with the servos' zero errors).
    (_, plane_res), = runs("heightmap.toml", "duration_s=20.0", "terrain.kind='plane'",
                           "terrain.patches=[]")
    bumpy = np.std(np.diff(ts["load1_N"][20:]))
    flat = np.std(np.diff(plane_res.timeseries["load1_N"][20:]))
    assert bumpy > 10 * flat


def test_sensors():
    (cfg, res), = runs("sensors.toml", "duration_s=8.0")
    m = res.tables["measurements"]
    names, counts = np.unique(m["sensor"], return_counts=True)
    counts = dict(zip(names.tolist(), counts.tolist(), strict=True))
    # Samples due in [0, 8] s (the first at t = 0): 100 Hz with 1 % lost (801 due, about 8
    # lost, a 5σ band), 50 Hz and 1 Hz without loss.
    assert 786 <= counts["gyro"] <= 801 and 786 <= counts["accel"] <= 801
    for s in ("wheel_encoders", "steering_encoders", "motor_torque"):
        assert counts[s] == 401
    assert counts["pose_fix"] == 9
    imp = res.tables["imprint"]
    assert np.all(imp["wheel"] == 2)  # behind the rear left
    # The camera looks a distance behind the wheel: no image until the wheel has laid a track
    # there, then one every 0.5 s (2 Hz).
    from sim.imprint import ImprintCameraSensor
    from slipctl.params import WheelParams

    offset = ImprintCameraSensor(WheelParams.ishigami_testbed()).track_offset_m
    t, ts = imp["t_s"], res.timeseries
    moved = np.interp(t[0], ts["t_s"], ts["progress_m"]) - ts["progress_m"][0]
    assert moved >= offset
    assert np.allclose(np.diff(t), 0.5) and len(t) == int((8.0 - t[0]) / 0.5 + 1e-9) + 1
    assert np.all(imp["ok"] == 1.0)
    assert np.max(np.abs(imp["slip_est"] - imp["slip_true"])) < 0.03


def test_faults():
    (cfg, res), = runs("faults.toml", "duration_s=20.0")
    ts, m = res.timeseries, res.tables["measurements"]
    t = ts["t_s"]
    # The rear-right wheel is held still from 8 to 12 s (and turns before and after).
    assert np.all(ts["omega3_radps"][(t > 8.15) & (t < 11.95)] == 0.0)
    assert np.all(ts["omega3_radps"][(t > 6.0) & (t < 7.95)] > 0.5)
    assert np.all(ts["omega3_radps"][t > 12.5] > 0.3)
    # No gyro samples between 3 and 5 s.
    g = m["t_s"][m["sensor"] == "gyro"]
    assert not np.any((g >= 3.0) & (g < 5.0)) and np.any(g < 3.0) and np.any(g >= 5.0)
    # Wheel encoder 1 reads 0.2 rad/s too high from 6 s on.
    enc = m["sensor"] == "wheel_encoders"
    te, err = m["t_s"][enc], m["v0"][enc] - np.interp(m["t_s"][enc], t, ts["omega1_radps"])
    assert abs(np.mean(err[te < 5.9])) < 0.01
    assert_allclose(np.mean(err[te > 6.2]), 0.2, atol=0.01)
    # The looser soil from 15 s on: more slip than before it.
    slip = ts["slip1"]
    assert np.mean(slip[(t > 16.0) & (t < 20.0)]) > np.mean(slip[(t > 13.0) & (t < 15.0)]) + 0.1
