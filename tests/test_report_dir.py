"""``slipctl report DIR`` on hand-made results: the comparison table, heatmaps, best gains."""

import json
import math

import cv2
import numpy as np
import pytest

from experiments.batch import write_metrics
from experiments.cli import main
from experiments.config import expand
from experiments.report import (
    DIVERGED_ORIENTATION_DEG,
    DIVERGED_PATH_COMPLETED,
    Results,
    camera_comparison_markdown,
    camera_comparison_rows,
    comparison_markdown,
    comparison_rows,
    describe_row,
    heatmap_groups,
    is_diverged,
    load_results,
    make_grid,
    operating_speed,
    plant_label,
    write_report,
)
from experiments.storage import write_record, write_timeseries


def fake_series(slope, seed, estimate=False):
    t = np.linspace(0.0, 10.0, 21)
    drift = -0.001 * slope * t * (1 + 0.1 * seed)
    ts = {"t_s": t, "x_m": 0.1 * t, "y_m": drift, "yaw_rad": 0.01 * np.sin(t),
          "beta0_rad": np.full_like(t, -0.02), "theta_d_rad": np.zeros_like(t), "l_e_m": drift,
          **{f"slip{w}": np.full_like(t, 0.1 * w) for w in (1, 2, 3, 4)},
          **{f"beta{w}_rad": np.full_like(t, -0.05) for w in (1, 2, 3, 4)}}
    if estimate:
        ts.update(est_x_m=ts["x_m"] + 0.003, est_y_m=ts["y_m"] - 0.004,
                  est_beta0_rad=ts["beta0_rad"] + 0.01, est_slip1=ts["slip1"] + 0.02,
                  est_beta1_rad=ts["beta1_rad"])
    return ts


def make_dir(out, runs):
    """runs: (overrides, metrics) pairs; writes records, series, batch.json and the table."""
    records, ids = [], []
    for i, (over, metrics) in enumerate(runs):
        (spec,) = expand(over)
        run_id = f"run{i:03d}"
        cfg = spec.config
        rec = {"run_id": run_id, "status": "ok", "config": cfg, "metrics": metrics,
               "varying": {}, "case": ""}
        write_record(out / "runs" / f"{run_id}.json", rec)
        write_timeseries(out / "runs" / f"{run_id}.parquet", fake_series(
            cfg["terrain"]["slope_deg"], cfg["seed"], cfg["estimator"]["kind"] != "truth"))
        records.append(rec)
        ids.append(run_id)
    varying = sorted({k for over, _ in runs for k in _flat(over)})
    (out / "batch.json").write_text(json.dumps({"varying": varying, "run_ids": ids}))
    write_metrics(out, records, varying)
    return out


def _flat(d, prefix=""):
    out = []
    for k, v in d.items():
        out += _flat(v, f"{prefix}{k}.") if isinstance(v, dict) else [prefix + k]
    return out


def m(dist, orient, done=1.0, final=0.5):
    return {"rms_distance_pct": dist, "final_distance_pct": final, "rms_orientation_deg": orient,
            "final_orientation_deg": orient / 2, "path_completed": done, "duration_s": 30.0,
            "rms_distance_m": dist * 0.0107, "end_reason": "completed" if done == 1.0 else "timeout"}


def table2_like(out):
    runs = []
    for kind, est, base in (("paper", "truth", 1.0), ("paper", "mocap", 5.0), ("none", "truth", 8.0)):
        for slope in (5.0, 10.0):
            for seed, dv in ((1, -1.0), (2, 1.0)):
                over = {"controller": {"kind": kind}, "estimator": {"kind": est},
                        "terrain": {"slope_deg": slope}, "seed": seed}
                runs.append((over, m(base + slope / 5 + dv, 2 * base + dv)))
    return make_dir(out, runs)


def test_rows_say_what_fed_them():
    (spec,) = expand({"controller": {"kind": "paper"}, "estimator": {"kind": "mocap"}})
    assert describe_row(spec.config) == ("slip compensation", "camera (mocap)", "realistic")
    (spec,) = expand({"controller": {"kind": "none"}, "sim": {"plant": "quasi_static",
                                                              "actuators": {"steer_lag_s": 0.5}}})
    c, e, p = describe_row(spec.config)
    assert (c, e) == ("no control", "– (uses none)")
    assert p == "quasi-static + actuators.steer_lag_s=0.5"
    (spec,) = expand({})
    assert plant_label(spec.config) == "realistic"
    # The slip EKF's row says how its sensors differ from its standard set (IMU, encoders,
    # motor torques through the inversion, the wheel-track camera).
    camera = {"imprint": {"enabled": True}}
    for over, label in [
            ({"sensors": camera}, "EKF"),
            ({}, "EKF without imprint"),
            ({"sensors": {**camera, "config": {"visual_odometry": {"enabled": True}}}},
             "EKF + visual odometry"),
            ({"sensors": {**camera, "config": {"pose_fix": {"enabled": True},
                                               "motor_torque": {"enabled": False}}}},
             "EKF + pose fix, without motor torques"),
            ({"sensors": camera, "estimator": {"ekf": {"use_inversion": False,
                                                       "use_imprint": False}}},
             "EKF without imprint, inversion")]:
        est = {"kind": "ekf", **over.get("estimator", {})}
        (spec,) = expand({"controller": {"kind": "paper"}, "sensors": over.get("sensors", {}),
                          "estimator": est})
        assert describe_row(spec.config)[1] == label
    (spec,) = expand({"sim": {"slip_model": "exact"}, "terrain": {"soil_field": {"std": 0.2}}})
    assert plant_label(spec.config) == "realistic (exact forces) + soil_field.std=0.2"


def test_comparison_table_by_hand(tmp_path):
    res = load_results(table2_like(tmp_path))
    rows = comparison_rows(res)
    key = {(r["controller"], r["estimator"], r["slope_deg"]): r for r in rows}
    # paper + truth at 5°: seeds give 1 + 1 − 1 = 1 and 1 + 1 + 1 = 3 → 2 ± √2
    r = key[("slip compensation", "truth (ideal bound)", 5.0)]
    assert r["runs"] == 2 and r["seeds"] == 2
    assert r["rms_distance_pct_mean"] == pytest.approx(2.0)
    assert r["rms_distance_pct_std"] == pytest.approx(math.sqrt(2.0))
    assert r["path_completed_mean"] == pytest.approx(100.0)
    # over both slopes: 1, 3, 2, 4 → mean 2.5, sample std √(5/3)
    r = key[("slip compensation", "truth (ideal bound)", None)]
    assert r["runs"] == 4
    assert r["rms_distance_pct_mean"] == pytest.approx(2.5)
    assert r["rms_distance_pct_std"] == pytest.approx(math.sqrt(5.0 / 3.0))
    # orientation of mocap rows: 2·5 ∓ 1 → 10 ± √2 at each slope
    r = key[("slip compensation", "camera (mocap)", 10.0)]
    assert r["rms_orientation_deg_mean"] == pytest.approx(10.0)
    md = comparison_markdown(rows).splitlines()
    assert md[0].startswith("| controller | estimator | plant | slope [deg] | runs (seeds) |")
    # rows in order: the law on truth, then on the camera, then no control; slopes ascending
    assert [line.split(" | ")[1] for line in md[2:11]] == (
        ["truth (ideal bound)"] * 3 + ["camera (mocap)"] * 3 + ["– (uses none)"] * 3)
    assert md[2] == ("| slip compensation | truth (ideal bound) | realistic | 5 | 2 (2) | "
                     "2.00 ± 1.41 | 0.50 ± 0.00 | 2.00 ± 1.41 | 1.00 ± 0.71 | 100 ± 0 | completed 2 |")
    assert md[4].split(" | ")[3:6] == ["all", "4 (2)", "**2.50 ± 1.29**"]
    assert md[-2] == ("| [I] slip compensation | camera (motion capture) | test bed | 5, 7.5, 10 "
                      "| 6 | 1.34 | 1.09 | 5.82 | 2.41 | – | – |")


def test_the_camera_table_keeps_the_camera_runs_each_error_true_and_measured(tmp_path):
    runs = []
    for kind, est, base in (("paper", "mocap", 1.0), ("none", "mocap", 8.0),
                            ("paper", "truth", 0.5), ("paper", "ekf", 2.0)):
        for seed, dv in ((1, -1.0), (2, 1.0)):
            over = {"controller": {"kind": kind}, "estimator": {"kind": est},
                    "terrain": {"slope_deg": 5.0}, "seed": seed}
            metrics = m(base + dv, 2 * base) | {"measured_rms_distance_pct": base / 2 + dv,
                                                 "measured_rms_orientation_deg": 3 * base}
            runs.append((over, metrics))
    res = load_results(make_dir(tmp_path, runs))
    rows = camera_comparison_rows(res)
    # Only the runs the camera measured: the law on the camera and no control beside it.
    assert [(r["controller"], r["runs"]) for r in rows] == [("slip compensation", 2),
                                                             ("no control", 2)]
    law, none = rows
    assert law["rms_distance_pct_mean"] == pytest.approx(1.0)
    assert law["measured_rms_distance_pct_mean"] == pytest.approx(0.5)
    assert law["measured_rms_distance_pct_std"] == pytest.approx(math.sqrt(2.0))
    assert none["rms_orientation_deg_mean"] == pytest.approx(16.0)
    assert none["measured_rms_orientation_deg_mean"] == pytest.approx(24.0)
    md = camera_comparison_markdown(rows).splitlines()
    assert md[2] == ("| slip compensation | camera (mocap) | realistic | 5 | 2 (2) | "
                     "1.00 ± 1.41 | 0.50 ± 1.41 | 2.00 ± 0.00 | 3.00 ± 0.00 |")
    # [I]'s averages stand in the measured columns: its camera measured them.
    assert md[-2] == ("| [I] slip compensation | camera (motion capture) | test bed | "
                      "5, 7.5, 10 | 6 | – | 1.34 | – | 5.82 |")
    assert md[-1].endswith("| – | 8.13 | – | 9.61 |")
    assert camera_comparison_rows(load_results(table2_like(tmp_path / "b"))) != []
    no_camera = [(o, mm) for o, mm in runs if o["estimator"]["kind"] != "mocap"]
    assert camera_comparison_rows(load_results(make_dir(tmp_path / "c", no_camera))) == []


def test_report_writes_the_table_and_figures(tmp_path, capsys):
    table2_like(tmp_path)
    assert main(["report", str(tmp_path)]) == 0
    md = (tmp_path / "report.md").read_text()
    assert "## Comparison (as [I Table II])" in md and "ideal bounds" in md
    assert "## As the camera measured them" in md  # the law on the camera ran
    for name in ("motion_traces.png", "time_series.png", "estimates.png"):
        assert f"]({name})" in md
        img = cv2.imread(str(tmp_path / name))
        assert img is not None and img.shape[0] > 300 and np.std(img) > 10, name
    assert (tmp_path / "comparison.csv").exists()
    assert "Estimate against truth" in md and "steepest slope (10°)" in md


def test_report_over_more_slopes_than_it_draws(tmp_path, monkeypatch):
    # Nine slopes; the traces are drawn for four of them. The runs fed by an estimator must be
    # picked among the drawn runs, not among all runs in their order; a run without control
    # has an estimator running but feeds nothing, so it is not drawn as an estimate.
    from experiments import plots

    drawn = []
    real = plots.plot_estimates

    def record(traces, *args, **kwargs):
        drawn.extend(traces)
        return real(traces, *args, **kwargs)

    monkeypatch.setattr(plots, "plot_estimates", record)
    runs = []
    for kind, est in (("paper", "mocap"), ("none", "mocap")):
        for slope in np.linspace(0.0, 20.0, 9):
            over = {"controller": {"kind": kind}, "estimator": {"kind": est},
                    "terrain": {"slope_deg": float(slope)}, "seed": 1}
            runs.append((over, m(1.0 + slope / 5, 2.0)))
    make_dir(tmp_path, runs)
    md = write_report(tmp_path).read_text()
    assert "## Against the slope" in md and "steepest slope (20°)" in md
    assert [(t.group.split(" · ")[0], t.slope_deg) for t in drawn] == [("slip compensation",
                                                                        20.0)]
    img = cv2.imread(str(tmp_path / "estimates.png"))
    assert img is not None and np.std(img) > 10


def grid_dir(out):
    # k1 × k2 on a 3 × 3 grid, two seeds; distance error (k1 − 10)² + (k2 − 2)² + 1 by cell,
    # the (100, 20) cell diverged (orientation 30°), which would otherwise not be the best.
    runs = []
    for k1 in (1.0, 10.0, 100.0):
        for k2 in (0.2, 2.0, 20.0):
            for seed in (1, 2):
                dist = (math.log10(k1) - 1) ** 2 + (math.log10(k2) - math.log10(2)) ** 2 + 1 + seed
                orient = 30.0 if (k1, k2) == (100.0, 20.0) else 2.0
                if (k1, k2) == (100.0, 20.0):
                    dist = 0.1
                over = {"controller": {"kind": "paper", "gains": {"k1": k1, "k2": k2}}, "seed": seed,
                        "terrain": {"slope_deg": 10.0}}
                runs.append((over, m(dist, orient)))
    return make_dir(out, runs)


def test_best_gains_skip_diverged_cells(tmp_path):
    res = load_results(grid_dir(tmp_path))
    grid = make_grid(res, "controller.gains.k1", "controller.gains.k2")
    assert grid.xs == [1.0, 10.0, 100.0] and grid.ys == [0.2, 2.0, 20.0]
    assert grid.mean("rms_distance_pct")[1, 1] == pytest.approx(1 + 1.5)   # seeds 1, 2
    assert grid.diverged()[2, 2] and grid.diverged().sum() == 1
    assert grid.best("rms_distance_pct") == (10.0, 2.0)
    assert is_diverged({"rms_orientation_deg": 2.0, "path_completed": 0.5})
    assert not is_diverged({"rms_orientation_deg": 2.0, "path_completed": 1.0})
    assert is_diverged({"rms_orientation_deg": 2.0, "path_completed": 1.0, "end_reason": "tipped"})


def test_a_run_exactly_at_the_divergence_thresholds_has_not_diverged():
    # The orientation RMS must exceed the threshold and the path done fall below its own.
    assert not is_diverged({"rms_orientation_deg": DIVERGED_ORIENTATION_DEG,
                            "path_completed": 1.0})
    assert not is_diverged({"rms_orientation_deg": 2.0,
                            "path_completed": DIVERGED_PATH_COMPLETED})
    assert not is_diverged({"rms_orientation_deg": DIVERGED_ORIENTATION_DEG,
                            "path_completed": DIVERGED_PATH_COMPLETED})
    assert is_diverged({"rms_orientation_deg": DIVERGED_ORIENTATION_DEG + 0.01,
                        "path_completed": 1.0})
    assert is_diverged({"rms_orientation_deg": 2.0,
                        "path_completed": DIVERGED_PATH_COMPLETED - 0.01})


def _timed_run(duration_s, orient=2.0):
    # A 0.9 m path covered in full: the travel speed is 0.9 m / duration_s.
    return {"status": "ok", "config": {"path": {"length_m": 0.9}},
            "metrics": {"path_completed": 1.0, "duration_s": duration_s,
                        "rms_orientation_deg": orient}}


def test_the_operating_speed_is_the_median_speed_of_the_runs_that_did_not_diverge():
    # 1, 2 and 9 cm/s: the median is 2 cm/s (the mean would be 4 cm/s).
    calm = [_timed_run(90.0), _timed_run(45.0), _timed_run(10.0)]
    assert operating_speed(calm) == pytest.approx(0.02, rel=1e-12)
    # Two diverged runs at 30 and 45 cm/s are left out (with them the median would be 9 cm/s).
    diverged = [_timed_run(3.0, orient=30.0), _timed_run(2.0, orient=30.0)]
    assert operating_speed(calm + diverged) == pytest.approx(0.02, rel=1e-12)


def test_the_operating_speed_falls_back_to_all_runs_when_every_run_diverged():
    runs = [_timed_run(90.0, orient=30.0), _timed_run(45.0, orient=30.0),
            _timed_run(10.0, orient=30.0)]
    assert operating_speed(runs) == pytest.approx(0.02, rel=1e-12)


def test_a_gain_sweep_over_two_slopes_has_a_heatmap_per_slope(tmp_path):
    recs = []
    for slope in (5.0, 10.0):
        for k1 in (1.0, 10.0, 100.0):
            for k2 in (0.2, 2.0, 20.0):
                (spec,) = expand({"controller": {"kind": "paper", "gains": {"k1": k1, "k2": k2}},
                                  "terrain": {"slope_deg": slope}})
                recs.append({"status": "ok", "config": spec.config, "metrics": m(1.0, 2.0)})
    res = Results(tmp_path, recs, ["controller.gains.k1", "controller.gains.k2",
                                   "terrain.slope_deg"], {})
    groups = heatmap_groups(res, "controller.gains.k1", "controller.gains.k2")
    assert [label for label, _ in groups] == [
        "slip compensation · truth (ideal bound) · realistic · slope 5°",
        "slip compensation · truth (ideal bound) · realistic · slope 10°"]
    for (_, g), slope in zip(groups, (5.0, 10.0), strict=True):
        assert len(g.records) == 9
        assert {r["config"]["terrain"]["slope_deg"] for r in g.records} == {slope}


def test_report_of_a_gain_sweep_has_heatmaps_and_the_stability_map(tmp_path):
    grid_dir(tmp_path)
    md = write_report(tmp_path).read_text()
    assert "k1 [rad/m²] = 10, k2 [1/m] = 2" in md
    assert "![stability](stability.png)" in md and "predicts 9 stable and 0 unstable" in md
    assert "1 of the predicted-stable cells diverged" in md
    assert "Comparison" not in md  # a gain sweep is not tabulated as Table II
    for name in ("heatmaps.png", "stability.png"):
        img = cv2.imread(str(tmp_path / name))
        assert img is not None and img.shape[1] > 800 and np.std(img) > 10, name


def test_report_of_a_folder_without_runs(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "is not a results folder" in capsys.readouterr().err


def test_report_of_sampled_soils_over_three_slopes(tmp_path):
    # Two cases, three slopes, four sampled cohesions: metrics against the slope and against
    # the sampled parameter; the table summarises over the samples (they are not rows).
    runs = []
    for kind in ("paper", "none"):
        for slope in (0.0, 5.0, 10.0):
            for c in (100.0, 300.0, 500.0, 700.0):
                over = {"controller": {"kind": kind}, "terrain": {"slope_deg": slope},
                        "soil": {"cohesion_Pa": c}}
                runs.append((over, m((2.0 if kind == "none" else 0.5) * (1 + slope) + c / 1e3,
                                     3.0)))
    make_dir(tmp_path, runs)
    (tmp_path / "sweep.json").write_text(json.dumps(
        {"name": "soils", "sample": {"method": "lhs", "n": 4, "seed": 0, "log": [],
                                     "bounds": {"soil.cohesion_Pa": [0.0, 1000.0]}}}))
    md = write_report(tmp_path).read_text()
    assert "over the seeds and sampled values" in md
    rows = comparison_rows(load_results(tmp_path))
    assert len(rows) == 2 * (3 + 1)  # per case: three slopes and all slopes
    r = next(r for r in rows if r["controller"] == "no control" and r["slope_deg"] == 5.0)
    # 2 · (1 + 5) + c / 1000 over c = 100, 300, 500, 700 → 12.4
    assert r["runs"] == 4 and r["rms_distance_pct_mean"] == pytest.approx(12.4)
    for name in ("by_slope.png", "sensitivity_distance.png", "sensitivity_orientation.png"):
        assert f"({name})" in md
        img = cv2.imread(str(tmp_path / name))
        assert img is not None and np.std(img) > 10, name


def test_figure_labels_name_only_keys_that_split_a_row(tmp_path):
    # The EKF's calibration time comes with the EKF: it tells no two runs of one controller ·
    # estimator · plant apart, so labels leave it out; a gain that differs within one does not.
    from experiments.config import expand
    from experiments.report import Results, extra_keys

    def rec(controller, estimator, calibration, k1):
        (spec,) = expand({"controller": {"kind": controller, "gains": {"k1": k1}},
                          "estimator": {"kind": estimator, "calibration_s": calibration}})
        return {"status": "ok", "config": spec.config}

    keys = ["controller.kind", "estimator.kind", "estimator.calibration_s",
            "controller.gains.k1"]
    same_gain = [rec("paper", "ekf", 5.0, 20.0), rec("paper", "mocap", 0.0, 20.0)]
    assert extra_keys(Results(tmp_path, same_gain, keys, {})) == []
    two_gains = same_gain + [rec("paper", "ekf", 5.0, 40.0)]
    assert extra_keys(Results(tmp_path, two_gains, keys, {})) == ["controller.gains.k1"]


def test_the_estimate_figure_draws_the_errors_the_metrics_score(monkeypatch, tmp_path):
    # Estimate − truth as experiments.metrics scores it: the slip ratio only where the wheel
    # turns fast enough, slip angles wrapped modulo 180° (89° against −89° is 2° off).
    from experiments import plots

    n = 20
    t = np.arange(n) * 0.1
    ts = {"t_s": t, "x_m": 0.01 * t, "y_m": np.zeros(n), "est_x_m": 0.01 * t + 0.003,
          "est_y_m": np.full(n, 0.004), "vx_mps": np.full(n, 0.02), "vy_mps": np.zeros(n),
          "beta0_rad": np.full(n, math.radians(-89.0)),
          "est_beta0_rad": np.full(n, math.radians(89.0)),
          "omega1_radps": np.where(t < 1.0, 0.05, 0.9), "slip1": np.full(n, 0.2),
          "est_slip1": np.full(n, 0.3), "wheel_speed1_mps": np.full(n, 0.02),
          "beta1_rad": np.zeros(n), "est_beta1_rad": np.full(n, math.radians(1.5))}
    figs = []
    monkeypatch.setattr(plots, "save", lambda fig, out_png, dpi=120: figs.append(fig) or out_png)
    assert plots.plot_estimates([plots.Trace("law · EKF", 1, 10.0, ts)], tmp_path / "e.png")
    pos, beta0, slip1, beta1 = (ax.lines[-1].get_ydata() for ax in figs[0].axes[:4])
    np.testing.assert_allclose(pos, 5.0)  # mm
    np.testing.assert_allclose(beta0, -2.0)
    slow = t < 1.0
    assert np.all(np.isnan(slip1[slow]))
    np.testing.assert_allclose(slip1[~slow], 0.1)
    np.testing.assert_allclose(beta1[~slow], 1.5)


def test_figure_labels_name_what_fed_each_run(tmp_path):
    # A legend names controller · estimator · plant, leaving out the estimator of a controller
    # that uses none (the table's column says "– (uses none)").
    from experiments.report import group_label, setting_label

    make_dir(tmp_path, [({"controller": {"kind": "none"}}, m(5.0, 9.0)),
                        ({"controller": {"kind": "paper"}, "estimator": {"kind": "mocap"}},
                         m(0.4, 0.3))])
    res = load_results(tmp_path)
    labels = sorted(group_label(res, r, []) for r in res.records)
    assert labels == ["no control · realistic", "slip compensation · camera (mocap) · realistic"]
    assert setting_label(res).count(" · ") == 3


def test_runs_on_other_simulator_steps_or_start_jitter_are_other_rows(tmp_path):
    # The plant label names neither the step, the initial-pose jitter nor the force balance's
    # solver settings (docs/design.md §11.7): a key among them that varies is a column of its
    # own, so runs that differ in it are not averaged into one row.
    runs = []
    for dt, dist in ((0.05, 1.0), (0.1, 3.0)):
        for seed in (1, 2):
            runs.append(({"sim": {"dt_s": dt}, "seed": seed}, m(dist + seed, 2.0)))
    res = load_results(make_dir(tmp_path, runs))
    rows = comparison_rows(res)
    assert [(r["sim.dt_s"], r["runs"], r["rms_distance_pct_mean"]) for r in rows] == [
        ("0.05", 2, pytest.approx(2.5)), ("0.1", 2, pytest.approx(4.5))]
    md = comparison_markdown(rows, ["sim.dt_s"]).splitlines()
    assert md[0].startswith("| controller | estimator | plant | sim.dt [s] | slope [deg] |")
    assert "## Comparison" in write_report(tmp_path).read_text()
    assert "| sim.dt [s] |" in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize(("key", "values"), [
    ({"initial": {"lateral_std_m": 0.0}}, {"initial": {"lateral_std_m": 0.01}}),
    ({"equilibrium": {"variability_std": 0.0}}, {"equilibrium": {"variability_std": 0.1}}),
])
def test_unlabelled_simulator_keys_split_rows(tmp_path, key, values):
    runs = [({"sim": key}, m(1.0, 2.0)), ({"sim": values}, m(3.0, 2.0))]
    rows = comparison_rows(load_results(make_dir(tmp_path, runs)))
    assert len(rows) == 2 and sorted(r["rms_distance_pct_mean"] for r in rows) == [1.0, 3.0]


def test_simulator_keys_the_plant_label_names_are_no_extra_column(tmp_path):
    # The plant label shows sim.plant and a changed actuator already: no column repeats them.
    from experiments.report import extra_keys

    runs = [({"sim": {"plant": "quasi_static", "actuators": {"steer_lag_s": 0.5}}}, m(1.0, 2.0)),
            ({"sim": {"plant": "realistic", "actuators": {"steer_lag_s": 0.2}}}, m(3.0, 2.0))]
    res = load_results(make_dir(tmp_path, runs))
    assert extra_keys(res) == []
    assert sorted(r["plant"] for r in comparison_rows(res)) == [
        "quasi-static + actuators.steer_lag_s=0.5", "realistic + actuators.steer_lag_s=0.2"]


def test_a_heatmap_per_controller_estimator_and_plant(tmp_path, monkeypatch):
    # k1 × k2 for the paper's law and for no control: each heatmap holds one of them, titled
    # with it, and its cells are that controller's runs only (never a mean over both).
    from experiments import report

    runs = []
    for kind, base in (("paper", 1.0), ("none", 50.0)):
        for k1 in (1.0, 10.0, 100.0):
            for k2 in (0.2, 2.0, 20.0):
                dist = base + (math.log10(k1) - 1) ** 2 + (math.log10(k2 / 2)) ** 2
                over = {"controller": {"kind": kind, "gains": {"k1": k1, "k2": k2}}, "seed": 1}
                runs.append((over, m(dist, 2.0)))
    make_dir(tmp_path, runs)
    (tmp_path / "sweep.json").write_text(json.dumps(
        {"name": "mixed", "report": {"heatmap": ["controller.gains.k1", "controller.gains.k2"]}}))
    drawn = []
    real = report.plot_gain_heatmaps
    monkeypatch.setattr(report, "plot_gain_heatmaps", lambda grid, out_png, title="": (
        drawn.append((grid, out_png.name, title)), real(grid, out_png, title))[1])
    md = write_report(tmp_path).read_text()
    assert len(drawn) == 2
    by_kind = {}
    for grid, png, title in drawn:
        kinds = {r["config"]["controller"]["kind"] for recs in grid.cells.values() for r in recs}
        assert len(kinds) == 1 and all(len(recs) == 1 for recs in grid.cells.values())
        (kind,) = kinds
        by_kind[kind] = (grid, png, title)
        assert f"]({png})" in md
        img = cv2.imread(str(tmp_path / png))
        assert img is not None and np.std(img) > 10
    assert by_kind["paper"][2] == "mixed: slip compensation · truth (ideal bound) · realistic"
    assert by_kind["none"][2] == "mixed: no control · realistic"
    assert by_kind["paper"][0].mean("rms_distance_pct")[1, 1] == pytest.approx(1.0)
    assert by_kind["none"][0].mean("rms_distance_pct")[1, 1] == pytest.approx(50.0)
    assert md.count("## Sweep over k1 [rad/m²] × k2 [1/m]") == 2
    assert "## Sweep over k1 [rad/m²] × k2 [1/m]: no control · realistic" in md
    # the stability map of the paper's law is drawn for its own runs
    assert md.count("![stability](") == 1 and "predicts 9 stable" in md


def test_a_heatmap_leaves_out_runs_without_a_number_for_its_keys(tmp_path):
    # Three runs set k1 and k2; one leaves k2 to its preset (no value in its config).
    from experiments.report import Results

    def rec(k1, k2=None):
        gains = {"k1": k1} if k2 is None else {"k1": k1, "k2": k2}
        (spec,) = expand({"controller": {"gains": gains}})
        return {"status": "ok", "config": spec.config, "metrics": m(k1, 2.0)}

    res = Results(tmp_path, [rec(1.0, 2.0), rec(10.0, 2.0), rec(10.0, 20.0), rec(5.0)],
                  ["controller.gains.k1", "controller.gains.k2"], {})
    grid = make_grid(res, "controller.gains.k1", "controller.gains.k2")
    assert grid.xs == [1.0, 10.0] and grid.ys == [2.0, 20.0]
    assert sum(len(v) for v in grid.cells.values()) == 3


def test_a_report_whose_heatmap_keys_no_run_has_says_so(tmp_path):
    # A results folder written with a hint that names a key no run has: the report is still
    # written, the rest of it too.
    grid_dir(tmp_path)
    (tmp_path / "sweep.json").write_text(json.dumps(
        {"name": "typo", "report": {"heatmap": ["controller.gains.k1", "controller.gain.k2"]}}))
    md = write_report(tmp_path).read_text()
    assert ("No run has a number for both controller.gains.k1 and controller.gain.k2: "
            "no heatmap.") in md
    assert "## How the runs ended" in md and not (tmp_path / "heatmaps.png").exists()
