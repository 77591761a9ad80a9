"""The slipctl command line, as a user runs it."""

import csv
import json

import pytest

from experiments.cli import main

SHORT = """
name = "short"
duration_s = 3.0
[grid]
"controller.kind" = ["none", "paper"]
"""


@pytest.fixture
def config_file(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT)
    return p


def read_csv(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_run_writes_metrics_and_honours_set_overrides(config_file, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["run", str(config_file), "--out", str(out), "--workers", "1",
               "--set", "terrain.slope_deg=7.5", "--set", "grid.seed=[3,4]"])
    assert rc == 0
    rows = read_csv(out / "metrics.csv")
    assert len(rows) == 4
    assert {r["controller.kind"] for r in rows} == {"none", "paper"}
    assert {r["seed"] for r in rows} == {"3", "4"}
    for col in ("rms_distance_m", "rms_distance_pct", "final_distance_m", "rms_orientation_deg",
                "final_orientation_deg", "path_completed"):
        assert all(float(r[col]) >= 0.0 for r in rows)
    rec = json.loads((out / "runs" / f"{rows[0]['run_id']}.json").read_text())
    assert rec["config"]["terrain"]["slope_deg"] == 7.5 and rec["status"] == "ok"
    assert (out / "runs" / f"{rows[0]['run_id']}.parquet").exists()
    assert "4 of 4 runs ok" in capsys.readouterr().out


def test_run_resumes_finished_runs(config_file, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(config_file), "--out", str(out), "--workers", "1"]) == 0
    rows = read_csv(out / "metrics.csv")
    target = out / "runs" / f"{rows[0]['run_id']}.parquet"
    mtime = target.stat().st_mtime_ns
    assert main(["run", str(config_file), "--out", str(out), "--workers", "1"]) == 0
    assert target.stat().st_mtime_ns == mtime  # not rerun
    assert main(["run", str(config_file), "--out", str(out), "--workers", "1", "--no-resume"]) == 0
    assert target.stat().st_mtime_ns != mtime


def test_bad_config_exits_2_with_the_key_named(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text("[terrain]\nslop_deg = 5\n")
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "unknown key 'terrain.slop_deg'" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "config file not found" in capsys.readouterr().err


def test_run_with_sensors_and_imprint_writes_their_tables(tmp_path):
    p = tmp_path / "sensed.toml"
    # The camera looks 13 cm behind the wheel: the first track is under it after about 4 s.
    # The quasi-static plant, whose speed the image count below is reckoned with.
    p.write_text('duration_s = 5.5\n[sim]\nplant = "quasi_static"\n[sensors]\nenabled = true\n'
                 '[sensors.imprint]\nenabled = true\n')
    out = tmp_path / "out"
    assert main(["run", str(p), "--out", str(out), "--workers", "1"]) == 0
    (row,) = read_csv(out / "metrics.csv")
    assert float(row["imprint_images"]) == 4.0 and float(row["imprint_ok_fraction"]) == 1.0
    assert float(row["imprint_slip_rmse"]) < 0.02
    from experiments.storage import read_timeseries

    meas = read_timeseries(out / "runs" / f"{row['run_id']}.measurements.parquet")
    assert set(meas["sensor"]) >= {"gyro", "accel", "wheel_encoders", "motor_torque"}
    imp = read_timeseries(out / "runs" / f"{row['run_id']}.imprint.parquet")
    assert len(imp["t_s"]) == 4


def test_a_failing_run_is_recorded_and_the_others_go_on(tmp_path, capsys, seed_2_crashes):
    seed_2_crashes("the simulator fell over")
    p = tmp_path / "mixed.toml"
    p.write_text('duration_s = 1.0\n[grid]\nseed = [1, 2, 3]\n')
    out = tmp_path / "out"
    assert main(["run", str(p), "--out", str(out), "--workers", "1"]) == 1
    rows = read_csv(out / "metrics.csv")
    assert [r["status"] for r in rows] == ["ok", "error", "ok"]
    assert rows[1]["error"] == "RuntimeError: the simulator fell over"
    rec = json.loads((out / "runs" / f"{rows[1]['run_id']}.json").read_text())
    assert ", in crash\n" in rec["traceback"]  # the run's own traceback
    assert "failed: RuntimeError: the simulator fell over" in capsys.readouterr().err
