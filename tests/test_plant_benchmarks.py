"""The tables of the plant benchmarks (`benchmarks/plant_gains.py`, `benchmarks/plant_ablation.py`):
means, medians and ratios over hand-made run metrics, the runs themselves replaced."""

from __future__ import annotations

import csv
import importlib.util
import math
import sys
from pathlib import Path

import pytest

_BENCH = Path(__file__).resolve().parent.parent / "benchmarks"

# Per slope: distance 1, 2, 6 (mean 3, median 2) and orientation 0.5, 0.5, 2 (mean 1, median 0.5).
DIST = {5.0: 1.0, 7.5: 2.0, 10.0: 6.0}
ORIENT = {5.0: 0.5, 7.5: 0.5, 10.0: 2.0}


class Serial:
    """Runs the jobs in this process, in order."""

    def __init__(self, workers):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, jobs):
        return map(fn, jobs)


def load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", _BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def table_rows(out):
    return [line for line in out.splitlines() if line.startswith("| ") and "---" not in line]


def test_gains_table_gives_mean_median_and_the_ratio_of_zero_gains_to_table_one(
        monkeypatch, capsys):
    mod = load("plant_gains")
    scale = {"realistic": 1.0, "quasi-static": 100.0}
    feed_scale = {"truth": 1.0, "mocap": 10.0}

    def one(job):
        plant, feed, zero, slope, seed = job
        k = scale[plant] * feed_scale[feed]
        # Zero gains: distances 2, 4, 18 (mean 8, median 4), orientation doubled.
        return {"plant": plant, "feed": feed, "zero": zero,
                "dist": k * DIST[slope] * ((3.0 if slope == 10.0 else 2.0) if zero else 1.0),
                "orient": k * ORIENT[slope] * (2.0 if zero else 1.0)}

    monkeypatch.setattr(mod, "one", one)
    monkeypatch.setattr(mod, "ProcessPoolExecutor", Serial)
    monkeypatch.setattr(sys, "argv", ["plant_gains.py", "--seeds", "1"])
    mod.main()
    rows = table_rows(capsys.readouterr().out)[1:]
    # ratio of the means 8 / 3, of the medians 4 / 2
    assert rows == [
        "| realistic | truth | 3.00 (2.00) | 1.00 (0.50) | 8.00 (4.00) | 2.00 (1.00) | 2.67 (2.00) |",
        "| realistic | mocap | 30.00 (20.00) | 10.00 (5.00) | 80.00 (40.00) | 20.00 (10.00) "
        "| 2.67 (2.00) |",
        "| quasi-static | truth | 300.00 (200.00) | 100.00 (50.00) | 800.00 (400.00) "
        "| 200.00 (100.00) | 2.67 (2.00) |",
        "| quasi-static | mocap | 3000.00 (2000.00) | 1000.00 (500.00) | 8000.00 (4000.00) "
        "| 2000.00 (1000.00) | 2.67 (2.00) |",
    ]


def test_ablation_table_gives_mean_and_median_of_the_finite_errors_and_the_completed_share(
        monkeypatch, capsys, tmp_path):
    mod = load("plant_ablation")
    feed_scale = {"no control": 1.0, "law, truth": 10.0, "law, mocap": 100.0}

    def one(job):
        plant, feed, slope, seed = job
        k = feed_scale[feed]
        dist = k * DIST[slope]
        if (plant == "+ actuators" and feed == "law, mocap" and slope == 10.0) or (
                plant == "+ soil field" and feed == "no control"):
            dist = math.nan
        return {"plant": plant, "feed": feed, "slope_deg": slope, "seed": seed,
                "rms_distance_pct": dist, "rms_orientation_deg": k * ORIENT[slope],
                # A run that ends exactly at the path's end completed it.
                "path_completed": 0.5 if feed == "no control" and slope == 10.0 else 1.0,
                "traction_lost_fraction": 0.0}

    monkeypatch.setattr(mod, "one", one)
    monkeypatch.setattr(mod, "ProcessPoolExecutor", Serial)
    out_csv = tmp_path / "ablation.csv"
    monkeypatch.setattr(sys, "argv", ["plant_ablation.py", "--seeds", "1", "--csv", str(out_csv)])
    mod.main()
    out = capsys.readouterr().out
    rows = {r.split(" | ")[0][2:]: r for r in table_rows(out)[1:]}
    plain = "| 3.00 (2.00) | 1.00 (0.50) | 30.00 (20.00) | 10.00 (5.00) | 300.00 (200.00) " \
            "| 100.00 (50.00) |"
    assert rows["quasi-static"] == "| quasi-static " + plain
    # The one run without a finite distance is left out of its cell: 100 and 200.
    assert rows["+ actuators"] == ("| + actuators | 3.00 (2.00) | 1.00 (0.50) | 30.00 (20.00) "
                                   "| 10.00 (5.00) | 150.00 (150.00) | 100.00 (50.00) |")
    # No finite distance at all: a dash, the orientation still given.
    assert rows["+ soil field"].startswith("| + soil field | – | 1.00 (0.50) | 30.00 (20.00) ")
    # 54 runs, 6 of them (no control at 10°) half-way: 48 / 54 completed.
    assert (f"runs: 54; path completed in 89 % of them (worst 50 %); metrics per run in "
            f"{out_csv}") in out
    assert "4 runs without a finite distance error" in out
    with out_csv.open() as fh:
        stored = list(csv.DictReader(fh))
    assert len(stored) == 54 and list(stored[0])[:4] == ["plant", "feed", "slope_deg", "seed"]
    assert sum(math.isnan(float(r["rms_distance_pct"])) for r in stored) == 4


@pytest.mark.parametrize("name", ["plant_gains", "plant_ablation"])
def test_every_plant_and_feed_is_run_on_three_slopes_per_seed(monkeypatch, capsys, name,
                                                              tmp_path):
    mod = load(name)
    seen = []

    def one(job):
        seen.append(job)
        return {"plant": job[0], "feed": job[1], "zero": job[2] if len(job) == 5 else False,
                "dist": 1.0, "orient": 1.0, "rms_distance_pct": 1.0, "rms_orientation_deg": 1.0,
                "path_completed": 1.0}

    monkeypatch.setattr(mod, "one", one)
    monkeypatch.setattr(mod, "ProcessPoolExecutor", Serial)
    monkeypatch.setattr(sys, "argv", [name, "--seeds", "2", "--csv", str(tmp_path / "x.csv")]
                        if name == "plant_ablation" else [name, "--seeds", "2"])
    mod.main()
    per_run = 2 if name == "plant_gains" else 1  # the gains benchmark runs both gain sets
    assert len(seen) == len(mod.PLANTS) * len(mod.FEEDS) * 3 * 2 * per_run
    assert {j[-2] for j in seen} == {5.0, 7.5, 10.0} and {j[-1] for j in seen} == {1, 2}
