"""``slipctl demo`` end to end at a small size: the files it writes, their columns and rows."""

import csv
import json

import cv2
import numpy as np
from numpy.testing import assert_allclose

from experiments.cli import main
from experiments.storage import read_timeseries

TABLE2_CSV_COLUMNS = ["controller", "estimator", "plant", "slope_deg", "seed", "rms_distance_m",
                      "rms_distance_pct", "final_distance_m", "final_distance_pct",
                      "rms_orientation_deg", "final_orientation_deg", "path_completed"]
CASES = [("no control", "– (uses none)"), ("slip compensation", "truth (ideal bound)"),
         ("slip compensation", "camera (mocap)"), ("slip compensation", "EKF"),
         ("NMPC", "truth (ideal bound)"), ("NMPC", "EKF")]


def read_csv(path):
    with path.open() as fh:
        reader = csv.DictReader(fh)
        return reader.fieldnames, list(reader)


def test_demo_at_a_small_size(tmp_path, capsys):
    out = tmp_path / "demo"
    # One slope, one seed, 4 s: one run per case of the demo (no control, the paper's law on
    # truth, on the camera and on the EKF, the NMPC on truth and on the EKF), all stopping
    # short. The EKF's runs stand still for their gyro calibration (5 s) first.
    rc = main(["demo", "--out", str(out), "--workers", "1", "--set", "duration_s=4.0",
               "--set", "grid.seed=[1]", "--set", "terrain.slope_deg=7.5"])
    assert rc == 0
    printed = capsys.readouterr().out

    cols, rows = read_csv(out / "table2.csv")
    assert cols == TABLE2_CSV_COLUMNS
    assert sorted((r["controller"], r["estimator"]) for r in rows) == sorted(CASES)
    assert all(float(r["slope_deg"]) == 7.5 and r["seed"] == "1" and r["plant"] for r in rows)

    mcols, mrows = read_csv(out / "metrics.csv")
    assert len(mrows) == len(CASES) and all(r["status"] == "ok" for r in mrows)
    assert mcols[:3] == ["run_id", "status", "case"]
    runs = sorted((out / "runs").iterdir())
    # A record and a time series per run; the runs with the wheel-track camera (the EKF's)
    # also keep its estimates.
    assert sorted("".join(p.suffixes) for p in runs) == (
        [".imprint.parquet"] * 2 + [".json"] * len(CASES) + [".parquet"] * len(CASES))

    # No control reads no estimate, whatever estimator its config names.
    by_case = {(r["controller.kind"], "truth" if r["controller.kind"] == "none"
                else r["estimator.kind"]): r for r in mrows}
    kinds = {"no control": "none", "slip compensation": "paper", "NMPC": "nmpc"}
    estimators = {"truth (ideal bound)": "truth", "camera (mocap)": "mocap", "EKF": "ekf",
                  "– (uses none)": "truth"}
    for row in rows:
        m = by_case[(kinds[row["controller"]], estimators[row["estimator"]])]
        ts = read_timeseries(out / "runs" / f"{m['run_id']}.parquet")
        # 4 s at 0.1 s steps: the start and 40 steps; the rover is far from the path's end.
        calibration = 5.0 if m["estimator.kind"] == "ekf" else 0.0
        assert len(ts["t_s"]) == 41
        assert_allclose(ts["t_s"][[0, -1]], [calibration, calibration + 4.0], atol=1e-9)
        # The table's numbers are those of the run's own time series: final values from its
        # last sample, progress over the 1.07 m path (CSV keeps 6 significant digits).
        assert_allclose(float(row["final_distance_m"]), abs(ts["l_e_m"][-1]), rtol=1e-5)
        assert_allclose(float(row["path_completed"]), ts["progress_m"][-1] / 1.07, rtol=1e-5)
        assert 0.01 < float(row["path_completed"]) < 0.5
        for key in TABLE2_CSV_COLUMNS[5:]:
            assert row[key] == m[key]
        rec = json.loads((out / "runs" / f"{m['run_id']}.json").read_text())
        assert rec["config"]["duration_s"] == 4.0 and rec["status"] == "ok"

    md = (out / "table2.md").read_text().splitlines()
    # header, rule, one row per case (one slope, so no all-slopes row), [I] x2
    assert len(md) == len(CASES) + 4
    assert [tuple(line.split(" | ")[:2]) for line in md[2:8]] == [
        ("| slip compensation", "truth (ideal bound)"), ("| slip compensation", "camera (mocap)"),
        ("| slip compensation", "EKF"), ("| NMPC", "truth (ideal bound)"), ("| NMPC", "EKF"),
        ("| no control", "– (uses none)")]
    law = next(r for r in rows if r["estimator"] == "truth (ideal bound)"
               and r["controller"] == "slip compensation")
    assert md[2].split(" | ")[5] == f"{float(law['rms_distance_pct']):.2f}"  # one run: its value
    assert md[-2] == ("| [I] slip compensation | camera (motion capture) | test bed | 5, 7.5, 10 "
                      "| 6 | 1.34 | 1.09 | 5.82 | 2.41 | – | – |")
    assert md[-2] in printed and md[2] in printed
    # The camera's own table: the law it fed and no control, which it measured beside it.
    camera = (out / "table2_camera.md").read_text().splitlines()
    assert [line.split(" | ")[0] for line in camera[2:]] == [
        "| slip compensation", "| no control", "| [I] slip compensation", "| [I] no control"]
    law_cam = next(r for r in mrows if r["controller.kind"] == "paper"
                   and r["estimator.kind"] == "mocap")
    assert camera[2].split(" | ")[6] == f"{float(law_cam['measured_rms_distance_pct']):.2f}"
    assert all(line in printed for line in camera)

    report = (out / "report.md").read_text()
    for name in ("motion_traces.png", "time_series.png", "estimates.png"):
        assert f"({name})" in report
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[0] > 200 and img.shape[1] > 400
        assert np.std(img) > 10  # a drawn figure, not an empty canvas


def test_demo_tables_name_what_else_varied(tmp_path, capsys):
    # Two values of k1 for every case: the printed table, table2.md and table2.csv tell the
    # runs apart by it, as report.md does.
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--workers", "1", "--quiet", "--set", "duration_s=1.0",
               "--set", "grid.seed=[1]", "--set", "terrain.slope_deg=7.5",
               "--set", "grid.'controller.gains.k1'=[5.0, 20.0]"])
    assert rc == 0
    printed = capsys.readouterr().out
    md = (out / "table2.md").read_text().splitlines()
    head = md[0].split(" | ")
    assert head[:5] == ["| controller", "estimator", "plant", "k1 [rad/m²]", "slope [deg]"]
    rows = [line.split(" | ") for line in md[2:-2]]
    assert len(rows) == 2 * len(CASES)
    assert sorted((r[0][2:], r[1], r[3]) for r in rows) == sorted(
        (c, e, k1) for c, e in CASES for k1 in ("5", "20"))
    assert all(line in printed for line in md)
    assert "| k1 [rad/m²] |" in (out / "report.md").read_text()

    cols, csv_rows = read_csv(out / "table2.csv")
    assert cols == [*TABLE2_CSV_COLUMNS[:3], "controller.gains.k1", *TABLE2_CSV_COLUMNS[3:]]
    assert sorted((r["controller"], r["estimator"], float(r["controller.gains.k1"]))
                  for r in csv_rows) == sorted((c, e, k1) for c, e in CASES for k1 in (5.0, 20.0))
    # each row's k1 is its run's: its metrics are those of the run with that k1
    _, runs = read_csv(out / "metrics.csv")
    by_run = {(r["controller.kind"], r["estimator.kind"], float(r["controller.gains.k1"])):
              r["rms_distance_m"] for r in runs}
    kinds = {"no control": "none", "slip compensation": "paper", "NMPC": "nmpc"}
    estimators = {"truth (ideal bound)": "truth", "camera (mocap)": "mocap", "EKF": "ekf",
                  "– (uses none)": "mocap"}  # no control: the base config's estimator
    for row in csv_rows:
        key = (kinds[row["controller"]], estimators[row["estimator"]],
               float(row["controller.gains.k1"]))
        assert row["rms_distance_m"] == by_run[key]
