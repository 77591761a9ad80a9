"""Figures of batch results (matplotlib, Agg backend, written atomically as PNG).

Conventions in every figure: axes carry their units; each configuration (controller,
estimator, plant, and whatever else was varied) has its own colour, listed in the legend and the
same in every figure of a report (``colors``, from :func:`group_colors` over all of them); the
seeds of a configuration are told apart by line style (solid, dashed, dotted, dash-dot, then
again with markers), also listed in the legend.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.storage import atomic_write_bytes

LINESTYLES = ("-", "--", ":", "-.")
MARKERS = ("", "o", "s", "^", "v")
REFERENCE = {"color": "0.55", "lw": 5.0, "alpha": 0.35, "solid_capstyle": "butt"}
COLORS = ("tab:blue", "tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown",
          "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


@dataclass(frozen=True)
class Trace:
    """One run to draw: its group label, seed, slope and time series."""

    group: str
    seed: int
    slope_deg: float
    ts: Mapping[str, np.ndarray]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, out_png: Path, dpi: int = 120) -> Path:
    """Write a figure as PNG atomically and close it."""
    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(out_png, buf.getvalue())
    return out_png


def seed_style(index: int) -> dict[str, Any]:
    """Line style of the ``index``-th seed of a group (0-based)."""
    ls = LINESTYLES[index % len(LINESTYLES)]
    marker = MARKERS[(index // len(LINESTYLES)) % len(MARKERS)]
    return {"ls": ls, "marker": marker, "markevery": 0.1 if marker else None, "ms": 3}


def group_colors(groups: Iterable[str]) -> dict[str, str]:
    """A colour per group label, given in the labels' sorted order. A report takes them once
    over all its configurations and hands them to each figure (``colors``), so that a
    configuration has the same colour in a figure that draws only some of them."""
    return {g: COLORS[i % len(COLORS)] for i, g in enumerate(sorted(set(groups)))}


def _palette(groups: Iterable[str], colors: Mapping[str, str] | None) -> dict[str, str]:
    """The colours of the groups a figure draws, in their sorted order: those of ``colors``
    when given, else :func:`group_colors` of these groups alone."""
    drawn = sorted(set(groups))
    return group_colors(drawn) if colors is None else {g: colors[g] for g in drawn}


def _styles(traces: Sequence[Trace], colors: Mapping[str, str] | None = None
            ) -> tuple[dict[str, str], dict[int, dict[str, Any]]]:
    seeds = sorted({t.seed for t in traces})
    return (_palette((t.group for t in traces), colors),
            {s: seed_style(i) for i, s in enumerate(seeds)})


def _legend(fig: Any, colors: Mapping[str, str], seeds: Mapping[int, Mapping[str, Any]],
            extra: Sequence[tuple[str, Mapping[str, Any]]] = (), ncol: int = 1) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, lw=2, label=g) for g, c in colors.items()]
    if len(seeds) > 1:
        handles += [Line2D([], [], color="k", lw=1.2, label=f"seed {s}", **{
            k: v for k, v in st.items() if k in ("ls", "marker", "ms")}) for s, st in seeds.items()]
    handles += [Line2D([], [], label=lab, **kw) for lab, kw in extra]
    fig.legend(handles=handles, loc="lower center", ncol=ncol, fontsize=8, frameon=False)


def _legend_rows(n_items: int, ncol: int) -> float:
    """Height [in] the figure legend needs below the axes."""
    return 0.19 * math.ceil(n_items / ncol)


def plot_traces(traces: Sequence[Trace], path_xy: np.ndarray, out_png: Path,
                title: str = "", colors: Mapping[str, str] | None = None) -> Path:
    """CG motion traces per slope (one panel each) with the reference path, as [I Fig. 8].
    ``colors``: a colour per group label (by default :func:`group_colors` of the traces')."""
    plt = _plt()
    colors, seeds = _styles(traces, colors)
    slopes = sorted({t.slope_deg for t in traces})
    ncol = 2
    n_legend = len(colors) + (len(seeds) if len(seeds) > 1 else 0) + 1
    bottom = _legend_rows(n_legend, ncol) + 0.2
    panel_h = 2.2 if len(slopes) > 1 else 3.4  # one panel alone gets room for its spread
    fig, axes = plt.subplots(len(slopes), 1, figsize=(8.0, panel_h * len(slopes) + bottom + 0.4),
                             sharex=True, squeeze=False)
    for ax, slope in zip(axes[:, 0], slopes, strict=True):
        ax.plot(path_xy[:, 0], path_xy[:, 1], **REFERENCE)
        for t in traces:
            if t.slope_deg == slope:
                ax.plot(t.ts["x_m"], t.ts["y_m"], color=colors[t.group], lw=1.3, **seeds[t.seed])
        ax.set_title(f"slope {slope:g}°, falling to the right of travel (−y)", fontsize=9)
        ax.set_ylabel("y [m]")  # not to the scale of x: a drift of centimetres must show
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("x [m]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, bottom / fig.get_figheight(), 1, 1))
    _legend(fig, colors, seeds, [("reference path", REFERENCE)], ncol=ncol)
    return save(fig, out_png)


def _orientation_deg(ts: Mapping[str, np.ndarray]) -> np.ndarray:
    a = np.asarray(ts["yaw_rad"]) + np.asarray(ts["beta0_rad"]) - np.asarray(ts["theta_d_rad"])
    return np.degrees(np.arctan2(np.sin(a), np.cos(a)))


def _pick_slopes(slopes: Sequence[float], most: int = 3) -> list[float]:
    slopes = sorted(slopes)
    if len(slopes) <= most:
        return list(slopes)
    idx = np.unique(np.round(np.linspace(0, len(slopes) - 1, most)).astype(int))
    return [slopes[i] for i in idx]


def _widest_first(curves: list[tuple[Trace, np.ndarray]]) -> list[tuple[Trace, np.ndarray]]:
    """Curves by their mean absolute value, largest first: drawn in this order, the large
    excursions (no control's drift, a noisy estimate) lie under the small ones."""
    def size(c: tuple[Trace, np.ndarray]) -> float:
        v = np.abs(np.asarray(c[1], float))
        return float(np.nanmean(v)) if np.isfinite(v).any() else 0.0
    return sorted(curves, key=size, reverse=True)


def plot_time_series(traces: Sequence[Trace], out_png: Path, title: str = "",
                     colors: Mapping[str, str] | None = None) -> Path:
    """Distance and orientation errors, mean wheel slip ratio and vehicle slip angle against
    time; one column per slope (at most three: the lowest, a middle and the highest).
    ``colors`` as for :func:`plot_traces`."""
    plt = _plt()
    colors, seeds = _styles(traces, colors)
    slopes = _pick_slopes(sorted({t.slope_deg for t in traces}))
    rows = [("distance error l_e [mm]", lambda ts: 1e3 * np.asarray(ts["l_e_m"])),
            ("orientation error θ0+β0−θd [deg]", _orientation_deg),
            ("mean wheel slip ratio s [–]",
             lambda ts: np.mean([ts[f"slip{w}"] for w in (1, 2, 3, 4)], axis=0)),
            ("vehicle slip angle β0 [deg]", lambda ts: np.degrees(ts["beta0_rad"]))]
    ncol = 3
    n_legend = len(colors) + (len(seeds) if len(seeds) > 1 else 0)
    bottom = _legend_rows(n_legend, ncol) + 0.2
    fig, axes = plt.subplots(len(rows), len(slopes), sharex="col", squeeze=False,
                             figsize=(3.6 * len(slopes) + 0.8, 1.8 * len(rows) + bottom + 0.5))
    for j, slope in enumerate(slopes):
        axes[0, j].set_title(f"slope {slope:g}°", fontsize=9)
        for i, (label, fn) in enumerate(rows):
            ax = axes[i, j]
            for t, y in _widest_first([(t, fn(t.ts)) for t in traces if t.slope_deg == slope]):
                ax.plot(t.ts["t_s"], y, color=colors[t.group], lw=1.1, **seeds[t.seed])
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(label, fontsize=8)
        axes[-1, j].set_xlabel("time t [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, bottom / fig.get_figheight(), 1, 1))
    _legend(fig, colors, seeds, ncol=ncol)
    return save(fig, out_png)


def plot_estimates(traces: Sequence[Trace], out_png: Path, title: str = "",
                   colors: Mapping[str, str] | None = None) -> Path | None:
    """How far the estimate was from the truth, for runs whose time series has ``est_*``
    columns: the position error of the estimate, and estimate − truth of the vehicle slip angle
    β0 and of wheel 1's slip ratio and slip angle on the rows where :mod:`experiments.metrics`
    scores them (a slip angle of a body that does not travel, a slip ratio of a wheel that does
    not turn, are undefined and left blank; a series without the columns those rules read is
    drawn on every row). Each run in its group's colour (``colors`` as for :func:`plot_traces`),
    seeds by line style. None if nothing to draw."""
    from experiments.metrics import (
        body_moving,
        slip_angle_error,
        slip_angle_scored,
        slip_ratio_scored,
    )

    traces = [t for t in traces if "est_x_m" in t.ts]
    if not traces:
        return None
    plt = _plt()
    colors, seeds = _styles(traces, colors)

    def where(rule: Any, ts: Mapping[str, np.ndarray], err: np.ndarray) -> np.ndarray:
        try:
            return np.where(rule(ts), err, np.nan)
        except KeyError:  # a series without the columns the rule reads: every row
            return err

    panels = [
        ("position error |p̂ − p| [mm]",
         lambda ts: 1e3 * np.hypot(np.asarray(ts["est_x_m"]) - ts["x_m"],
                                   np.asarray(ts["est_y_m"]) - ts["y_m"])),
        ("vehicle slip angle β0: error [deg]",
         lambda ts: where(body_moving, ts, np.degrees(slip_angle_error(ts["est_beta0_rad"],
                                                                       ts["beta0_rad"])))),
        ("wheel 1 slip ratio s1: error [–]",
         lambda ts: where(lambda x: slip_ratio_scored(x, 1), ts,
                          np.asarray(ts["est_slip1"], float) - ts["slip1"])),
        ("wheel 1 slip angle β1: error [deg]",
         lambda ts: where(lambda x: slip_angle_scored(x, 1), ts, np.degrees(slip_angle_error(
             ts["est_beta1_rad"], ts["beta1_rad"])))),
    ]
    ncol = 2
    n_legend = len(colors) + (len(seeds) if len(seeds) > 1 else 0)
    bottom = _legend_rows(n_legend, ncol) + 0.2
    fig, axes = plt.subplots(2, 2, figsize=(10.0, 5.6 + bottom), sharex=True)
    for i, (ax, (label, err)) in enumerate(zip(axes.ravel(), panels, strict=True)):
        if i > 0:
            ax.axhline(0.0, color="0.3", lw=0.8)
        for t, e in _widest_first([(t, err(t.ts)) for t in traces]):
            ax.plot(t.ts["t_s"], e, color=colors[t.group], lw=1.0, alpha=0.8, **seeds[t.seed])
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, bottom / fig.get_figheight(), 1, 1))
    _legend(fig, colors, seeds, ncol=ncol)
    return save(fig, out_png)


def _edges(values: Sequence[float]) -> tuple[np.ndarray, bool]:
    """Cell edges for sorted axis values; geometric spacing gives log-spaced edges."""
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5]), False
    log = bool(np.all(v > 0) and len(v) > 2 and np.allclose(np.diff(np.log(v)),
                                                            np.diff(np.log(v))[0], rtol=1e-6))
    w = np.log(v) if log else v
    mid = 0.5 * (w[1:] + w[:-1])
    e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return (np.exp(e) if log else e), log


def _mid(a: float, b: float, log: bool, f: float) -> float:
    """The point a fraction ``f`` of the way from ``a`` to ``b`` (geometrically if ``log``)."""
    return float(a * (b / a) ** f) if log else a + f * (b - a)


def draw_heatmap(ax: Any, xs: Sequence[float], ys: Sequence[float], values: np.ndarray,
                 label: str, *, best: tuple[float, float] | None = None,
                 diverged: np.ndarray | None = None, fmt: str = "{:.2g}",
                 cmap: str = "viridis", log_color: bool = True) -> Any:
    """A heatmap of ``values`` (rows ys, columns xs) with each cell's value written in it; the
    best cell outlined in gold with a star in its corner, diverged cells marked with a red ×
    in their corner."""
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import FuncFormatter

    xe, xlog = _edges(xs)
    ye, ylog = _edges(ys)
    finite = values[np.isfinite(values)]
    positive = finite[finite > 0]
    if log_color and positive.size and positive.max() / max(positive.min(), 1e-300) > 30:
        norm: Any = LogNorm(positive.min(), positive.max())
    else:
        norm = Normalize(finite.min() if finite.size else 0, finite.max() if finite.size else 1)
    mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(values), cmap=cmap, norm=norm,
                         shading="flat")
    if xlog:
        ax.set_xscale("log")
    if ylog:
        ax.set_yscale("log")
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            v = values[j, i]
            if np.isfinite(v):
                rgba = mesh.cmap(norm(v))
                dark = 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2] < 0.5
                ax.text(x, y, fmt.format(v), ha="center", va="center", fontsize=6,
                        color="w" if dark else "k")
            if diverged is not None and diverged[j, i]:
                ax.plot([_mid(xe[i], xe[i + 1], xlog, 0.82)], [_mid(ye[j], ye[j + 1], ylog, 0.78)],
                        marker="x", ms=4.5, mew=1.3, color="red")
    if best is not None:
        i, j = list(xs).index(best[0]), list(ys).index(best[1])
        ax.add_patch(Rectangle((xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j], fill=False,
                               ec="gold", lw=2.2))
        ax.plot([_mid(xe[i], xe[i + 1], xlog, 0.18)], [_mid(ye[j], ye[j + 1], ylog, 0.78)],
                marker="*", ms=7, color="gold", mec="k", mew=0.4)
    cb = ax.figure.colorbar(mesh, ax=ax, fraction=0.046, pad=0.03)
    cb.set_label(label, fontsize=8)
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    if isinstance(norm, LogNorm):
        from matplotlib.ticker import LogLocator

        cb.ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    cb.ax.yaxis.set_major_formatter(plain)
    cb.ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    return mesh


def plot_metric_lines(series: Mapping[tuple[str, str], Mapping[float, Sequence[float]]],
                      panels: Sequence[tuple[str, str]], xlabel: str, out_png: Path,
                      title: str = "", colors: Mapping[str, str] | None = None) -> Path:
    """Metrics against one swept value (e.g. the slope), mean ± std over seeds per group.

    ``series[(group, metric)]`` maps each x to the metric's values over the seeds; ``panels``
    lists (metric, axis label), one panel each; ``colors`` as for :func:`plot_traces`.
    """
    plt = _plt()
    colors = _palette((g for g, _ in series), colors)
    groups = list(colors)
    ncol = 2
    bottom = _legend_rows(len(groups), ncol) + 0.2
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 3.8 + bottom),
                             squeeze=False)
    for ax, (metric, label) in zip(axes[0], panels, strict=True):
        for g in groups:
            data = series.get((g, metric), {})
            xs = sorted(data)
            if not xs:
                continue
            mean = np.array([np.mean(data[x]) for x in xs])
            std = np.array([np.std(data[x], ddof=1) if len(data[x]) > 1 else 0.0 for x in xs])
            ax.errorbar(xs, mean, yerr=std, color=colors[g], marker="o", ms=3.5, lw=1.3,
                        capsize=3)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, bottom / fig.get_figheight(), 1, 1))
    _legend(fig, colors, {}, ncol=ncol)
    return save(fig, out_png)


def plot_sensitivity(points: Mapping[str, Sequence[tuple[int, float, float]]],
                     keys: Sequence[tuple[str, str]], ylabel: str, out_png: Path,
                     title: str = "", log_keys: Sequence[str] = (),
                     colors: Mapping[str, str] | None = None) -> Path:
    """One metric against each sampled parameter: ``points[group]`` holds (key index, x, y)
    per run (x the parameter value, y the metric); one panel per key, a colour per group
    (``colors`` as for :func:`plot_traces`)."""
    plt = _plt()
    colors = _palette(points, colors)
    groups = list(colors)
    n = len(keys)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    ncol = 2
    bottom = _legend_rows(len(groups), ncol) + 0.2
    fig, axes = plt.subplots(rows, cols, figsize=(max(4.4 * cols, 8.5), 3.3 * rows + bottom),
                             squeeze=False)
    for k, (key, label) in enumerate(keys):
        ax = axes[k // cols, k % cols]
        for g in groups:
            sel = [(x, y) for i, x, y in points[g] if i == k]
            if sel:
                ax.scatter([x for x, _ in sel], [y for _, y in sel], s=14, color=colors[g],
                           alpha=0.8)
        if key in log_keys:
            ax.set_xscale("log")
        ax.set_xlabel(label)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    for k in range(n, rows * cols):
        axes[k // cols, k % cols].set_visible(False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, bottom / fig.get_figheight(), 1, 1))
    _legend(fig, colors, {}, ncol=ncol)
    return save(fig, out_png)
