"""The numbers the report's figures show: heatmap cells, the best cell, the diverged crosses,
the linear stability map and its counts, mean ± std against the slope, traces and time series.

Every case is small and built by hand, so that what a figure must show can be worked out on
paper; figures are inspected through their matplotlib objects instead of being written.
"""

import dataclasses
import functools
import math

import numpy as np
import pytest
from matplotlib.contour import ContourSet
from matplotlib.patches import Rectangle
from numpy.testing import assert_allclose

from experiments import plots, report
from experiments.config import expand
from experiments.report import Results, make_grid
from experiments.stability import spectral_radius
from slipctl.params import PaperGains, RoverParams

K1, K2 = "controller.gains.k1", "controller.gains.k2"
PATH_M = 1.07  # the default path's length
# Every run covers the 1.07 m path in this time: the operating speed is 3.2 cm/s.
DURATION_S = PATH_M / 0.032


@pytest.fixture
def figures(monkeypatch):
    """The figures the plotting functions draw, kept open for inspection instead of saved."""
    drawn = []
    monkeypatch.setattr(plots, "save", lambda fig, out_png, dpi=120: drawn.append(fig) or out_png)
    yield drawn
    for fig in drawn:
        plots._plt().close(fig)


def run(k1, k2, dist, orient, *, done=1.0, seed=1, status="ok"):
    """The record of one run of the paper's law at gains (k1, k2) with its two headline metrics
    (a failed run has no metrics, as the batch writes it)."""
    (spec,) = expand({"controller": {"kind": "paper", "gains": {"k1": k1, "k2": k2}},
                      "seed": seed})
    metrics = {"rms_distance_pct": dist, "rms_orientation_deg": orient, "path_completed": done,
               "duration_s": DURATION_S, "end_reason": "completed" if done == 1.0 else "timeout"}
    return {"run_id": f"{k1}-{k2}-{seed}", "status": status, "config": spec.config,
            "metrics": metrics if status == "ok" else {}}


# k1 ∈ {1, 10, 100} (columns) × k2 ∈ {0.5, 2} (rows); per cell, (distance RMS %, orientation
# RMS °) of its runs:
#   (1, 0.5)   (4, 3), (6, 3)            → 5, 3
#   (10, 0.5)  (1, 1.5), (2, 2.5), (6, 2) → mean 3 (median 2), 2
#   (100, 0.5) (0.5, 30), (0.5, 2)        → 0.5, 16; one run diverged (orientation > 12°)
#   (1, 2)     (8, 1)                     → 8, 1: the lowest orientation error
#   (10, 2)    (2.5, 2) and a failed run  → 2.5, 2 (the failed run has no numbers)
#   (100, 2)   (4, 2) over half the path  → 4, 2; diverged (less than 95 % of the path)
# The best cell is (10, 0.5): the lowest distance error among cells with no diverged or failed
# run; the lowest of all, (100, 0.5), and the lowest orientation error, (1, 2), are not it.
GAIN_RUNS = [(1, 0.5, 4, 3), (1, 0.5, 6, 3), (10, 0.5, 1, 1.5), (10, 0.5, 2, 2.5),
             (10, 0.5, 6, 2), (100, 0.5, 0.5, 30), (100, 0.5, 0.5, 2), (1, 2, 8, 1),
             (10, 2, 2.5, 2)]
GAIN_DIST = [[5, 3, 0.5], [8, 2.5, 4]]
GAIN_ORIENT = [[3, 2, 16], [1, 2, 2]]
GAIN_CROSSED = {(100.0, 0.5), (10.0, 2.0), (100.0, 2.0)}
GAIN_BEST = (10.0, 0.5)


@pytest.fixture
def gain_results(tmp_path):
    recs = [run(float(k1), k2, d, o, seed=i) for i, (k1, k2, d, o) in enumerate(GAIN_RUNS)]
    recs += [run(10.0, 2.0, 0.0, 0.0, seed=98, status="error"),
             run(100.0, 2.0, 4.0, 2.0, done=0.5, seed=99)]
    return Results(tmp_path, recs, [K1, K2], {})


@pytest.fixture
def gain_grid(gain_results):
    return make_grid(gain_results, K1, K2)


def heatmap_panels(fig):
    """The heatmap axes of a figure (those holding a mesh), left to right."""
    return [ax for ax in fig.axes if ax.collections and ax.get_label() != "<colorbar>"]


def cell_edges(ax):
    """The x and y cell edges of the heatmap drawn in ``ax`` (the mesh's own corners)."""
    corners = ax.collections[0].get_coordinates()
    return corners[0, :, 0], corners[:, 0, 1]


def cell_of(ax, x, y):
    """The (column value index, row value index) of the heatmap cell holding the point."""
    xe, ye = cell_edges(ax)
    i, j = np.searchsorted(xe, x) - 1, np.searchsorted(ye, y) - 1
    assert xe[i] < x < xe[i + 1] and ye[j] < y < ye[j + 1], "a mark on a cell edge"
    return int(i), int(j)


def marks(ax, marker, xs, ys):
    """The cells (x value, y value) marked with ``marker``, one entry per mark."""
    out = []
    for line in ax.lines:
        if line.get_marker() == marker:
            i, j = cell_of(ax, line.get_xdata()[0], line.get_ydata()[0])
            out.append((xs[i], ys[j]))
    return out


def written(ax):
    """The numbers written in the cells: {(x, y): text}."""
    return {tuple(float(c) for c in t.get_position()): t.get_text() for t in ax.texts}


def expected_text(values, xs, ys, fmt):
    return {(x, y): fmt.format(values[j][i]) for j, y in enumerate(ys)
            for i, x in enumerate(xs) if np.isfinite(values[j][i])}


# --- the grid of a two-key sweep ---------------------------------------------------------------

def test_grid_cells_are_means_over_their_ok_runs_and_crossed_when_any_run_diverged(gain_grid):
    # Rows are k2, columns k1, as an image; a cell's number is the mean over its finished runs
    # (not the median: (10, 0.5) holds 1, 2, 6); one diverged or failed run crosses its cell.
    assert gain_grid.xs == [1.0, 10.0, 100.0] and gain_grid.ys == [0.5, 2.0]
    assert_allclose(gain_grid.mean("rms_distance_pct"), GAIN_DIST)
    assert_allclose(gain_grid.mean("rms_orientation_deg"), GAIN_ORIENT)
    assert gain_grid.diverged().tolist() == [[False, False, True], [False, True, True]]
    assert gain_grid.best("rms_distance_pct") == GAIN_BEST


# --- heatmaps ---------------------------------------------------------------------------------

def test_heatmap_cells_show_their_own_mean_at_their_own_gains(gain_grid, figures, tmp_path):
    report.plot_gain_heatmaps(gain_grid, tmp_path / "h.png")
    dist, orient = heatmap_panels(figures[0])
    xs, ys = gain_grid.xs, gain_grid.ys
    assert written(dist) == expected_text(GAIN_DIST, xs, ys, "{:.2g}")
    assert written(orient) == expected_text(GAIN_ORIENT, xs, ys, "{:.2g}")
    # The colours are the same numbers, rows k2 upwards and columns k1 rightwards.
    assert_allclose(dist.collections[0].get_array(), GAIN_DIST)
    assert_allclose(orient.collections[0].get_array(), GAIN_ORIENT)
    for ax in (dist, orient):
        for (x, y) in written(ax):
            assert cell_of(ax, x, y) == (xs.index(x), ys.index(y))


def test_heatmap_marks_the_best_distance_cell_and_crosses_the_diverged_ones(gain_grid, figures,
                                                                           tmp_path):
    # Both panels mark the same best cell: the lowest mean distance error among cells with no
    # diverged run, even on the orientation panel, whose lowest number is elsewhere.
    report.plot_gain_heatmaps(gain_grid, tmp_path / "h.png")
    xs, ys = gain_grid.xs, gain_grid.ys
    i, j = xs.index(GAIN_BEST[0]), ys.index(GAIN_BEST[1])
    for ax in heatmap_panels(figures[0]):
        (box,) = [p for p in ax.patches if isinstance(p, Rectangle)]
        xe, ye = cell_edges(ax)
        assert_allclose([box.get_x(), box.get_y()], [xe[i], ye[j]])
        assert_allclose([box.get_x() + box.get_width(), box.get_y() + box.get_height()],
                        [xe[i + 1], ye[j + 1]])
        assert marks(ax, "*", xs, ys) == [GAIN_BEST]
        crosses = marks(ax, "x", xs, ys)
        assert sorted(crosses) == sorted(GAIN_CROSSED)  # each diverged cell once


def test_heatmap_writes_light_numbers_on_dark_cells_and_dark_on_light(figures):
    # viridis runs from dark purple (lowest) to yellow (highest): the lowest number is written
    # in white, the highest in black, so that both can be read.
    fig, ax = plots._plt().subplots()
    figures.append(fig)
    values = np.array([[2.0, 3.0], [5.0, 6.0]])
    mesh = plots.draw_heatmap(ax, [1.0, 2.0], [1.0, 2.0], values, "v", fmt="{:.0f}")
    colour = {t.get_text(): t.get_color() for t in ax.texts}
    assert colour["2"] == "w" and colour["6"] == "k"
    # The colour scale spans the numbers shown: the lowest at its bottom, the highest at its top.
    assert (mesh.norm.vmin, mesh.norm.vmax) == (2.0, 6.0)


@pytest.mark.parametrize("best", [(1.0, 10.0), (2.0, 10.0), (1.0, 20.0), (2.0, 20.0)])
def test_the_best_and_diverged_marks_sit_in_the_cells_they_mark(figures, best):
    # Whichever cell is best, its outline and star are that cell's; a cross marks each
    # diverged cell (here the cell diagonally opposite the best one) and no other.
    fig, ax = plots._plt().subplots()
    figures.append(fig)
    xs, ys = [1.0, 2.0], [10.0, 20.0]
    i, j = xs.index(best[0]), ys.index(best[1])
    diverged = np.zeros((2, 2), dtype=bool)
    diverged[1 - j, 1 - i] = True
    plots.draw_heatmap(ax, xs, ys, np.array([[1.0, 2.0], [3.0, 4.0]]), "v", best=best,
                       diverged=diverged)
    (box,) = ax.patches
    assert cell_of(ax, box.get_x() + 0.5 * box.get_width(),
                   box.get_y() + 0.5 * box.get_height()) == (i, j)
    assert_allclose([box.get_width(), box.get_height()], [1.0, 10.0])  # one cell
    assert marks(ax, "*", xs, ys) == [best]
    assert marks(ax, "x", xs, ys) == [(xs[1 - i], ys[1 - j])]


@pytest.mark.parametrize(("values", "edges", "log"), [
    ([1.0, 10.0, 100.0], [10 ** -0.5, 10 ** 0.5, 10 ** 1.5, 10 ** 2.5], True),
    ([0.2, 0.4, 0.8, 1.6], [0.2 / 2 ** 0.5, 0.2 * 2 ** 0.5, 0.4 * 2 ** 0.5, 0.8 * 2 ** 0.5,
                            1.6 * 2 ** 0.5], True),
    ([1.0, 2.0, 5.0], [0.5, 1.5, 3.5, 6.5], False),           # not geometric: midpoints
    ([0.5, 2.0], [-0.25, 1.25, 2.75], False),                  # two values set no spacing
    ([3.0], [2.5, 3.5], False),
])
def test_heatmap_cells_are_centred_on_the_swept_values(values, edges, log):
    # Geometrically spaced values get cells bounded by geometric midpoints (drawn on a log
    # axis, each value in the middle of its cell); others by arithmetic midpoints, the outer
    # cells as wide as their neighbours' half-gap on the inside.
    got, is_log = plots._edges(values)
    assert is_log is log
    assert_allclose(got, edges, rtol=1e-12)


def test_a_geometric_axis_is_drawn_on_a_log_scale(gain_grid, figures, tmp_path):
    report.plot_gain_heatmaps(gain_grid, tmp_path / "h.png")
    for ax in heatmap_panels(figures[0]):
        assert (ax.get_xscale(), ax.get_yscale()) == ("log", "linear")


@pytest.fixture
def sweep_section(monkeypatch):
    """The Markdown of a k1 × k2 sweep section of a results folder; its linear stability map
    is drawn on a 4 × 4 grid of the model (its counts are those of the swept cells)."""
    monkeypatch.setattr(report, "stability_comparison",
                        functools.partial(report.stability_comparison, n_fine=4))
    return lambda res: "\n".join(report._sweep_section(res, (K1, K2), "sweep", "law", "", False))


def test_the_report_states_the_best_cells_own_numbers(gain_results, figures, sweep_section):
    # Best (10, 0.5): distance RMS the mean of 1, 2, 6 = 3 %, orientation RMS the mean of 1.5,
    # 2.5, 2 = 2°.
    assert ("k1 [rad/m²] = 10, k2 [1/m] = 0.5: distance RMS 3.000 % of the path, "
            "orientation RMS 2.00°.") in sweep_section(gain_results)


# --- the linear stability map beside the simulated sweep --------------------------------------

# k1 ∈ {5, 50, 500, 5000} × k2 ∈ {1, 2000}, one run per cell at 3.2 cm/s. With the other gains
# of [I Table I] the model holds the loop at k2 = 1 up to k1 = 500 and loses it at k1 = 5000, and
# k2 = 2000 is beyond the heading loop's limit 4 / (V T ρ) ≈ 350 1/m (docs/design.md §11.6):
# three predicted-stable cells, five predicted-unstable. Diverged in the "simulation" (30°):
# (50, 1), stable by the model, and (5, 2000), (50, 2000), (500, 2000), unstable by it.
STAB_K1, STAB_K2 = [5.0, 50.0, 500.0, 5000.0], [1.0, 2000.0]
STAB_DIVERGED = {(50.0, 1.0), (5.0, 2000.0), (50.0, 2000.0), (500.0, 2000.0)}
STAB_STABLE = {(5.0, 1.0), (50.0, 1.0), (500.0, 1.0)}


def stab_runs(cells):
    return [run(k1, k2, 1.0 + 0.1 * n, 30.0 if (k1, k2) in STAB_DIVERGED else 2.0, seed=n)
            for n, (k1, k2) in enumerate(cells)]


@pytest.fixture
def stab_results(tmp_path):
    return Results(tmp_path, stab_runs([(a, b) for b in STAB_K2 for a in STAB_K1]), [K1, K2], {})


def model_radius(k1, k2):
    """The model's spectral radius at the runs' speed and period, the other gains [I Table I]."""
    gains = dataclasses.replace(PaperGains.table1(), k1=float(k1), k2=float(k2))
    return spectral_radius(gains, RoverParams.ishigami_testbed(), 0.032, 0.5)


def expected_counts(cells):
    """Predicted-stable/unstable cells against diverged ones, from the model cell by cell."""
    out = {"stable_ok": 0, "stable_diverged": 0, "unstable_diverged": 0, "unstable_ok": 0}
    for cell in cells:
        stable = "stable" if model_radius(*cell) < 1.0 else "unstable"
        out[f"{stable}_{'diverged' if cell in STAB_DIVERGED else 'ok'}"] += 1
    return out


def test_the_model_predicts_the_stable_cells_worked_out_by_hand():
    cells = [(a, b) for b in STAB_K2 for a in STAB_K1]
    assert {c for c in cells if model_radius(*c) < 1.0} == STAB_STABLE


def test_stability_counts_cross_the_models_prediction_with_the_diverged_cells(stab_results,
                                                                             figures, tmp_path):
    grid = make_grid(stab_results, K1, K2)
    _, counts = report.stability_comparison(grid, stab_results, tmp_path / "s.png", n_fine=4)
    assert counts["speed_mps"] == pytest.approx(0.032, rel=1e-12)
    assert counts["period_s"] == 0.5
    del counts["speed_mps"], counts["period_s"]
    assert counts == expected_counts([(a, b) for b in STAB_K2 for a in STAB_K1])
    assert counts == {"stable_ok": 2, "stable_diverged": 1, "unstable_diverged": 3,
                      "unstable_ok": 2}


def test_stability_counts_do_not_depend_on_which_gain_is_across(stab_results, figures, tmp_path):
    # k2 across and k1 up: the same cells, the same counts, and the model's map transposed.
    across = make_grid(stab_results, K1, K2)
    up = make_grid(stab_results, K2, K1)
    _, c1 = report.stability_comparison(across, stab_results, tmp_path / "a.png", n_fine=4)
    _, c2 = report.stability_comparison(up, stab_results, tmp_path / "b.png", n_fine=4)
    assert c1 == c2
    map1, map2 = (fig.axes[0].collections[0].get_array() for fig in figures)
    assert_allclose(map2, np.asarray(map1).T)


def test_the_stability_figure_draws_the_model_over_the_heatmaps_area(stab_results, figures,
                                                                    tmp_path):
    # Left: the model's spectral radius (colours saturate at 2) on a grid spanning the heatmap's
    # cells, geometric along the log k1 axis, linear along k2 (clipped at 0: no negative
    # gain), the unit level drawn as the predicted boundary on both panels. Right: the runs'
    # orientation RMS with the diverged cells crossed.
    grid = make_grid(stab_results, K1, K2)
    report.stability_comparison(grid, stab_results, tmp_path / "s.png", n_fine=4)
    (fig,) = figures
    model, sim = fig.axes[0], fig.axes[1]
    xe, ye = plots._edges(STAB_K1)[0], plots._edges(STAB_K2)[0]
    fx = np.geomspace(xe[0], xe[-1], 4)
    fy = np.clip(np.linspace(ye[0], ye[-1], 4), 0.0, None)
    expected = [[min(model_radius(a, b), 2.0) for a in fx] for b in fy]
    assert_allclose(model.collections[0].get_array(), expected, rtol=1e-9)
    for ax in (model, sim):
        (boundary,) = [c for c in ax.collections if isinstance(c, ContourSet)]
        assert list(boundary.levels) == [1.0]
    assert "V = 3.20 cm/s, T = 0.5 s" in model.get_title()
    orient = [[30.0 if (a, b) in STAB_DIVERGED else 2.0 for a in STAB_K1] for b in STAB_K2]
    assert written(sim) == expected_text(orient, STAB_K1, STAB_K2, "{:.1f}")
    assert sorted(marks(sim, "x", STAB_K1, STAB_K2)) == sorted(STAB_DIVERGED)


def test_a_cell_without_a_distance_gain_is_not_predicted_stable(tmp_path, figures):
    # With k1 = 0 nothing pulls l_e back: a pole stays on the unit circle (spectral radius 1),
    # and the loop is stable only with every pole inside it.
    res = Results(tmp_path, [run(0.0, 1.0, 1.0, 2.0), run(50.0, 1.0, 1.0, 2.0, seed=2)],
                  [K1, K2], {})
    _, counts = report.stability_comparison(make_grid(res, K1, K2), res, tmp_path / "s.png",
                                            n_fine=4)
    assert (counts["stable_ok"], counts["unstable_ok"]) == (1, 1)


def test_cells_without_a_run_are_not_counted(tmp_path, figures, sweep_section):
    # A sweep whose (5000, 2000) run is missing (stopped early, or never run): the model's
    # prediction there is compared with no simulation, so the cell is in no count; the other
    # seven are as in the full grid.
    cells = [(a, b) for b in STAB_K2 for a in STAB_K1 if (a, b) != (5000.0, 2000.0)]
    res = Results(tmp_path, stab_runs(cells), [K1, K2], {})
    _, counts = report.stability_comparison(make_grid(res, K1, K2), res, tmp_path / "s.png",
                                            n_fine=4)
    assert {k: v for k, v in counts.items() if k.endswith(("_ok", "_diverged"))} == \
        expected_counts(cells)
    assert counts["unstable_ok"] == 1
    assert "predicts 3 stable and 4 unstable" in sweep_section(res)


def test_the_report_sentence_gives_the_counts_of_agreement(stab_results, figures, sweep_section):
    md = sweep_section(stab_results)
    assert ("the model predicts 3 stable and 5 unstable; in the simulation, 1 of the "
            "predicted-stable cells diverged and 2 of the predicted-unstable cells did not.") in md


# --- metrics against the slope, traces, time series -------------------------------------------

def test_by_slope_points_are_the_mean_and_sample_std_over_the_runs(figures, tmp_path):
    # The law at 5°: 1, 2, 6 → mean 3 (median 2), sample std √7 (population std √(14/3)); at
    # 0° one run, 4, and no spread. The slopes come in any order and are drawn ascending; each
    # group in its colour, given in the sorted order of the labels.
    data = {("law", "d"): {5.0: [1.0, 2.0, 6.0], 0.0: [4.0]},
            ("baseline", "d"): {0.0: [10.0, 12.0]}}
    plots.plot_metric_lines(data, [("d", "distance")], "slope [deg]", tmp_path / "l.png")
    (ax,) = figures[0].axes
    by_colour = {}
    for bars in ax.containers:
        line, _, (segments,) = bars.lines
        half = [abs(s[1, 1] - s[0, 1]) / 2 for s in segments.get_segments()]
        by_colour[line.get_color()] = (list(line.get_xdata()), list(line.get_ydata()), half)
    assert set(by_colour) == {plots.COLORS[0], plots.COLORS[1]}
    x, mean, std = by_colour[plots.COLORS[1]]  # "law" sorts after "baseline"
    assert x == [0.0, 5.0]
    assert_allclose(mean, [4.0, 3.0])
    assert_allclose(std, [0.0, math.sqrt(7.0)])
    x, mean, std = by_colour[plots.COLORS[0]]
    assert x == [0.0]
    assert_allclose(mean, [11.0])
    assert_allclose(std, [math.sqrt(2.0)])


def series(t, **columns):
    """A time series over ``t`` with the columns the trace figures read (zeros unless given)."""
    zero = np.zeros_like(t)
    ts = {"t_s": t, "x_m": 0.1 * t, "y_m": zero, "l_e_m": zero, "yaw_rad": zero,
          "beta0_rad": zero, "theta_d_rad": zero, **{f"slip{w}": zero for w in (1, 2, 3, 4)}}
    ts.update({k: np.broadcast_to(v, t.shape).astype(float) for k, v in columns.items()})
    return ts


T = np.linspace(0.0, 2.0, 3)


def test_motion_traces_have_a_panel_per_slope_with_the_reference_and_its_own_runs(figures,
                                                                                 tmp_path):
    # Panels by ascending slope; each draws the reference path first, then the traces of its
    # slope (x, y in the world frame), a colour per configuration (sorted labels) and a line
    # style per seed (sorted seeds: seed 1 solid, seed 2 dashed, whatever order runs come in).
    a10 = plots.Trace("b", 2, 10.0, series(T, y_m=[0.0, -0.01, -0.03]))
    b5 = plots.Trace("a", 2, 5.0, series(T, y_m=[0.0, -0.02, -0.02]))
    c10 = plots.Trace("a", 1, 10.0, series(T, y_m=[0.0, 0.01, 0.0]))
    path_xy = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    plots.plot_traces([a10, b5, c10], path_xy, tmp_path / "t.png")
    five, ten = figures[0].axes
    assert five.get_title().startswith("slope 5°") and ten.get_title().startswith("slope 10°")
    for ax, runs in ((five, [b5]), (ten, [a10, c10])):
        ref, *lines = ax.lines
        assert_allclose(ref.get_xydata(), path_xy)
        assert len(lines) == len(runs)
        for line, t in zip(lines, runs, strict=True):
            assert_allclose(line.get_xdata(), t.ts["x_m"])
            assert_allclose(line.get_ydata(), t.ts["y_m"])
            assert line.get_color() == plots.COLORS[["a", "b"].index(t.group)]
            assert line.get_linestyle() == {1: "-", 2: "--"}[t.seed]


def test_time_series_rows_are_in_their_units(figures, tmp_path):
    # l_e 2 mm; heading 179° with sideslip 3° is an orientation error of 182°, shown as −178°;
    # the slip ratio is the mean of the four wheels' (0.1 … 0.4 → 0.25); β0 in degrees.
    ts = series(T, l_e_m=[0.002, -0.001, 0.0], yaw_rad=math.radians(179.0),
                beta0_rad=math.radians(3.0), slip1=0.1, slip2=0.2, slip3=0.3, slip4=0.4)
    plots.plot_time_series([plots.Trace("law", 1, 5.0, ts)], tmp_path / "s.png")
    rows = [ax.lines[0].get_ydata() for ax in figures[0].axes]
    assert_allclose(rows[0], [2.0, -1.0, 0.0])
    assert_allclose(rows[1], -178.0)
    assert_allclose(rows[2], 0.25)
    assert_allclose(rows[3], 3.0)


@pytest.mark.parametrize(("slopes", "shown"), [
    ([0.0, 5.0, 10.0, 15.0, 20.0], [0.0, 10.0, 20.0]),
    ([0.0, 5.0, 10.0, 15.0], [0.0, None, 15.0]),   # the middle one of 5 and 10
    ([10.0, 5.0], [5.0, 10.0]),
])
def test_time_series_show_the_lowest_a_middle_and_the_highest_slope(figures, tmp_path, slopes,
                                                                   shown):
    # At most three columns; each column holds the runs of its own slope only.
    traces = [plots.Trace("law", 1, s, series(T, l_e_m=0.001 * s)) for s in slopes]
    plots.plot_time_series(traces, tmp_path / "s.png")
    top = [ax for ax in figures[0].axes if ax.get_title()]
    titles = [float(ax.get_title().removeprefix("slope ").removesuffix("°")) for ax in top]
    assert len(titles) == len(shown)
    for got, want in zip(titles, shown, strict=True):
        assert got == want if want is not None else got in (5.0, 10.0)
    for ax, slope in zip(top, titles, strict=True):
        (line,) = ax.lines
        assert_allclose(line.get_ydata(), slope)  # l_e = slope mm


def test_time_series_draw_the_largest_curves_first(figures, tmp_path):
    # By mean absolute value: −50 mm lies under +10 mm, whatever its sign or its place in the
    # list, so that the small curve stays visible.
    small = plots.Trace("a", 1, 5.0, series(T, l_e_m=0.01))
    large = plots.Trace("b", 1, 5.0, series(T, l_e_m=-0.05))
    plots.plot_time_series([small, large], tmp_path / "s.png")
    first, second = figures[0].axes[0].lines
    assert_allclose(first.get_ydata(), -50.0)
    assert_allclose(second.get_ydata(), 10.0)


def test_seed_styles_and_group_colours_follow_their_documented_order():
    # Seeds: solid, dashed, dotted, dash-dot, then the same with markers; configurations: the
    # palette in the sorted order of their labels, whatever order they come in.
    styles = [plots.seed_style(i) for i in range(8)]
    assert [s["ls"] for s in styles] == ["-", "--", ":", "-."] * 2
    assert [bool(s["marker"]) for s in styles] == [False] * 4 + [True] * 4
    assert len({(s["ls"], s["marker"]) for s in map(plots.seed_style, range(20))}) == 20
    assert plots.group_colors(["c", "a", "b", "a"]) == {"a": plots.COLORS[0],
                                                        "b": plots.COLORS[1],
                                                        "c": plots.COLORS[2]}


def test_sensitivity_panels_hold_the_points_of_their_own_parameter(figures, tmp_path):
    points = {"g": [(0, 1.0, 5.0), (1, 100.0, 7.0), (0, 2.0, 6.0), (1, 1000.0, 8.0)]}
    plots.plot_sensitivity(points, [("a", "A"), ("b", "B")], "metric", tmp_path / "p.png",
                           log_keys=["b"])
    first, second = figures[0].axes[:2]
    assert_allclose(first.collections[0].get_offsets(), [[1.0, 5.0], [2.0, 6.0]])
    assert_allclose(second.collections[0].get_offsets(), [[100.0, 7.0], [1000.0, 8.0]])
    assert (first.get_xscale(), second.get_xscale()) == ("linear", "log")


def test_a_configuration_has_one_colour_in_every_figure_of_a_report(tmp_path, figures):
    # No control, the law on truth and the law on the camera, over three slopes. The estimate
    # figure draws only the law on the camera: it must keep the colour the other figures give
    # it (the second of the three sorted labels), not take the first colour of its own.
    from test_report_dir import m, make_dir

    runs = [({"controller": {"kind": kind}, "estimator": {"kind": est},
              "terrain": {"slope_deg": slope}, "seed": 1}, m(1.0 + slope / 5, 2.0))
            for kind, est in (("none", "truth"), ("paper", "truth"), ("paper", "mocap"))
            for slope in (0.0, 5.0, 10.0)]
    report.write_report(make_dir(tmp_path, runs))
    camera = "slip compensation · camera (mocap) · realistic"
    seen = []
    for fig in figures:
        legend = {h.get_label(): h.get_color() for h in fig.legends[0].legend_handles}
        if camera in legend:
            seen.append(legend[camera])
    assert len(seen) == 4  # by slope, motion traces, time series, estimates
    assert set(seen) == {plots.COLORS[1]}
