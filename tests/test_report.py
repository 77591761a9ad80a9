"""The Table II report [I Table II] from a small hand-made set of runs, and the paper's row."""

import pytest

from experiments.report import PAPER_TABLE2_AVERAGES, table2_markdown, table2_rows


def record(kind, slope, seed, rms_o, fin_o, rms_d, fin_d, done=1.0, status="ok"):
    return {"status": status, "run_id": f"{kind}-{slope}-{seed}",
            "config": {"controller": {"kind": kind}, "terrain": {"slope_deg": slope},
                       "seed": seed},
            "metrics": {} if status != "ok" else {
                "rms_orientation_deg": rms_o, "final_orientation_deg": fin_o,
                "rms_distance_m": rms_d, "rms_distance_pct": 100 * rms_d / 1.07,
                "final_distance_m": fin_d, "path_completed": done, "energy_J": 1.0}}


RECORDS = [
    record("paper", 5.0, 1, 1.5, 0.25, 0.0107, 0.00642),
    record("none", 5.0, 1, 6.0, 7.0, 0.05564, 0.107),
    record("paper", 5.0, 2, 2.5, 0.75, 0.0321, 0.0107),
    record("none", 5.0, 2, 8.0, 9.0, 0.0749, 0.1284, done=0.5),
    record("none", 5.0, 3, 0, 0, 0, 0, status="error"),   # a crashed run is left out
]


def test_rows_keep_the_table_columns_of_ok_runs():
    rows = table2_rows(RECORDS)
    assert [(r["controller"], r["slope_deg"], r["seed"]) for r in rows] == [
        ("paper", 5.0, 1), ("none", 5.0, 1), ("paper", 5.0, 2), ("none", 5.0, 2)]
    assert rows[3] == {"controller": "none", "slope_deg": 5.0, "seed": 2,
                       "rms_distance_m": 0.0749, "rms_distance_pct": 100 * 0.0749 / 1.07,
                       "final_distance_m": 0.1284, "rms_orientation_deg": 8.0,
                       "final_orientation_deg": 9.0, "path_completed": 0.5}


def test_markdown_table_by_hand():
    # Per-run cells: distances in m with % of the 1.07 m path (0.0107 m = 1.00 %); averages:
    # law (1.5 + 2.5)/2 = 2.00°, (0.25 + 0.75)/2 = 0.50°, (0.0107 + 0.0321)/2 = 0.0214 m
    # (2.00 %), (0.00642 + 0.0107)/2 = 0.00856 m (0.80 %); no control 7.00°, 8.00°,
    # (0.05564 + 0.0749)/2 = 0.06527 m (6.10 %), (0.107 + 0.1284)/2 = 0.1177 m (11.00 %),
    # path done (1 + 0.5)/2 = 75 %. Last row: [I Table II]'s "Average" row as printed.
    expected = (
        "| slope [deg] | run | slip compensation: orient. rms [deg] | final [deg] "
        "| dist. rms [m] | final [m] | path done | no control: orient. rms [deg] | final [deg] "
        "| dist. rms [m] | final [m] | path done |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
        "| 5 | #1 (seed 1) | 1.50 | 0.25 | 0.011 (1.00 %) | 0.006 (0.60 %) | 100 % "
        "| 6.00 | 7.00 | 0.056 (5.20 %) | 0.107 (10.00 %) | 100 % |\n"
        "| 5 | #2 (seed 2) | 2.50 | 0.75 | 0.032 (3.00 %) | 0.011 (1.00 %) | 100 % "
        "| 8.00 | 9.00 | 0.075 (7.00 %) | 0.128 (12.00 %) | 50 % |\n"
        "| **average** |  | 2.00 | 0.50 | 0.021 (2.00 %) | 0.009 (0.80 %) | 100 % "
        "| 7.00 | 8.00 | 0.065 (6.10 %) | 0.118 (11.00 %) | 75 % |\n"
        "| [I] average |  | 5.82 | 2.41 | 0.014 (1.34 %) | 0.011 (1.09 %) | – "
        "| 9.61 | 6.66 | 0.088 (8.13 %) | 0.146 (13.45 %) | – |\n")
    assert table2_markdown(table2_rows(RECORDS), 1.07) == expected


def test_the_average_row_is_the_mean_of_the_runs_not_their_median():
    # Three runs of the law: orientation RMS 1, 2, 6° (mean 3.00°, median 2.00°); final
    # 0.5, 1, 3° (mean 1.50°); distance RMS 1, 2, 6 % of the 1.07 m path (mean 0.0321 m, 3.00 %);
    # final 1, 1, 4 % (mean 0.0214 m, 2.00 %); path done 100, 100, 70 % (mean 90 %).
    rows = table2_rows([record("paper", 5.0, 1, 1.0, 0.5, 0.0107, 0.0107),
                        record("paper", 5.0, 2, 2.0, 1.0, 0.0214, 0.0107),
                        record("paper", 5.0, 3, 6.0, 3.0, 0.0642, 0.0428, done=0.7)])
    lines = table2_markdown(rows, 1.07).splitlines()
    assert lines[5] == ("| **average** |  | 3.00 | 1.50 | 0.032 (3.00 %) | 0.021 (2.00 %) "
                        "| 90 % |")


def test_a_missing_run_shows_a_dash_and_slopes_sort_by_value():
    rows = table2_rows([record("paper", 10.0, 1, 1, 1, 0.01, 0.01),
                        record("paper", 7.5, 1, 1, 1, 0.01, 0.01),
                        record("none", 7.5, 1, 1, 1, 0.01, 0.01)])
    lines = table2_markdown(rows, 1.07).splitlines()
    assert lines[2].startswith("| 7.5 | #1 (seed 1) |")
    assert lines[3].startswith("| 10 | #1 (seed 1) |")
    assert lines[3].endswith("| – | – | – | – | – |")


# [I Table II] as printed, run by run: orientation rms, final [deg]; distance rms, final [m]
# and their percentages of the path.
PAPER_RUNS = {
    "paper": [(5.61, 3.76, 0.005, 0.47, 0.002, 0.21), (5.54, 2.99, 0.011, 1.03, 0.015, 1.46),
              (5.65, 0.13, 0.015, 1.43, 0.015, 1.49), (5.08, 3.27, 0.012, 1.19, 0.013, 1.25),
              (6.47, 2.03, 0.020, 1.91, 0.012, 1.15), (6.59, 2.33, 0.021, 2.02, 0.010, 1.00)],
    "none": [(6.27, 7.42, 0.045, 4.20, 0.074, 6.99), (6.72, 0.23, 0.057, 5.22, 0.094, 8.65),
             (9.95, 11.80, 0.096, 9.02, 0.163, 15.29), (12.03, 9.20, 0.125, 12.17, 0.208, 20.29),
             (13.23, 5.10, 0.096, 8.58, 0.157, 13.97), (9.43, 6.18, 0.110, 9.61, 0.177, 15.48)],
}
KEYS = ("rms_orientation_deg", "final_orientation_deg", "rms_distance_m", "rms_distance_pct",
        "final_distance_m", "final_distance_pct")


def test_reference_row_is_the_papers_average_row():
    assert PAPER_TABLE2_AVERAGES["paper"] == {
        "rms_orientation_deg": 5.82, "final_orientation_deg": 2.41, "rms_distance_m": 0.014,
        "rms_distance_pct": 1.34, "final_distance_m": 0.011, "final_distance_pct": 1.09}
    assert PAPER_TABLE2_AVERAGES["none"] == {
        "rms_orientation_deg": 9.61, "final_orientation_deg": 6.66, "rms_distance_m": 0.088,
        "rms_distance_pct": 8.13, "final_distance_m": 0.146, "final_distance_pct": 13.45}


@pytest.mark.parametrize("kind", ["paper", "none"])
def test_reference_row_is_the_mean_of_the_papers_six_runs(kind):
    # The averages are means of the six runs, to the last printed digit (the paper averaged
    # unrounded values: the law's final orientation errors average 2.418°, printed 2.41).
    for j, key in enumerate(KEYS):
        mean = sum(run[j] for run in PAPER_RUNS[kind]) / 6
        unit = 0.001 if key.endswith("_m") else 0.01
        assert abs(mean - PAPER_TABLE2_AVERAGES[kind][key]) <= unit, key
