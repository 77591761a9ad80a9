"""``slipctl demo`` end to end at a small size: the files it writes, their columns and rows."""

import csv
import json

import cv2
import numpy as np
from numpy.testing import assert_allclose

from experiments.cli import main
from experiments.storage import read_timeseries

TABLE2_CSV_COLUMNS = ["controller", "slope_deg", "seed", "rms_distance_m", "rms_distance_pct",
                      "final_distance_m", "rms_orientation_deg", "final_orientation_deg",
                      "path_completed"]


def read_csv(path):
    with path.open() as fh:
        reader = csv.DictReader(fh)
        return reader.fieldnames, list(reader)


def test_demo_at_a_small_size(tmp_path, capsys):
    out = tmp_path / "demo"
    # One slope, one seed, 4 s: two runs (no control and the paper's law) that stop short.
    rc = main(["demo", "--out", str(out), "--workers", "1", "--set", "duration_s=4.0",
               "--set", "grid.seed=[1]", "--set", "terrain.slope_deg=7.5"])
    assert rc == 0
    printed = capsys.readouterr().out

    cols, rows = read_csv(out / "table2.csv")
    assert cols == TABLE2_CSV_COLUMNS
    assert sorted(r["controller"] for r in rows) == ["none", "paper"]
    assert all(float(r["slope_deg"]) == 7.5 and r["seed"] == "1" for r in rows)

    mcols, mrows = read_csv(out / "metrics.csv")
    assert len(mrows) == 2 and all(r["status"] == "ok" for r in mrows)
    assert mcols[:2] == ["run_id", "status"]
    runs = sorted((out / "runs").iterdir())
    assert sorted(p.suffix for p in runs) == [".json", ".json", ".parquet", ".parquet"]

    by_kind = {r["controller.kind"]: r for r in mrows}
    for row in rows:
        m = by_kind[row["controller"]]
        ts = read_timeseries(out / "runs" / f"{m['run_id']}.parquet")
        # 4 s at 0.1 s steps: the start and 40 steps; the rover is far from the path's end.
        assert len(ts["t_s"]) == 41
        assert_allclose(ts["t_s"][-1], 4.0, rtol=1e-12)
        # The table's numbers are those of the run's own time series: final values from its
        # last sample, progress over the 1.07 m path (CSV keeps 6 significant digits).
        assert_allclose(float(row["final_distance_m"]), abs(ts["l_e_m"][-1]), rtol=1e-5)
        assert_allclose(float(row["path_completed"]), ts["progress_m"][-1] / 1.07, rtol=1e-5)
        assert 0.05 < float(row["path_completed"]) < 0.5
        for key in TABLE2_CSV_COLUMNS[3:]:
            assert row[key] == m[key]
        rec = json.loads((out / "runs" / f"{m['run_id']}.json").read_text())
        assert rec["config"]["duration_s"] == 4.0 and rec["status"] == "ok"

    md = (out / "table2.md").read_text().splitlines()
    assert len(md) == 5  # header, rule, one run, our average, the paper's average
    assert md[2].startswith("| 7.5 | #1 (seed 1) |")
    assert md[3].split("|")[3:] == md[2].split("|")[3:]  # the average of one run is that run
    assert md[4] == ("| [I] average |  | 5.82 | 2.41 | 0.014 (1.34 %) | 0.011 (1.09 %) | – "
                     "| 9.61 | 6.66 | 0.088 (8.13 %) | 0.146 (13.45 %) | – |")
    assert md[4] in printed and md[2] in printed

    img = cv2.imread(str(out / "motion_traces.png"))
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 400
    assert np.std(img) > 10  # a drawn figure, not an empty canvas
