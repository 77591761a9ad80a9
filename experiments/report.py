"""Tables and plots of batch results: the Table II comparison and motion traces."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments.storage import atomic_write_bytes

TABLE2_COLUMNS = ("controller", "slope_deg", "seed", "rms_distance_m", "rms_distance_pct",
                  "final_distance_m", "rms_orientation_deg", "final_orientation_deg",
                  "path_completed")

# [I Table II] averages over the six runs, for reference beside ours. The paper does not report
# how much of the path each run covered.
PAPER_TABLE2_AVERAGES = {
    "paper": {"rms_orientation_deg": 5.82, "final_orientation_deg": 2.41,
              "rms_distance_m": 0.014, "rms_distance_pct": 1.34, "final_distance_m": 0.011,
              "final_distance_pct": 1.09},
    "none": {"rms_orientation_deg": 9.61, "final_orientation_deg": 6.66,
             "rms_distance_m": 0.088, "rms_distance_pct": 8.13, "final_distance_m": 0.146,
             "final_distance_pct": 13.45},
}

CONTROLLER_LABELS = {"paper": "slip compensation", "none": "no control", "nmpc": "NMPC"}


def table2_rows(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per run with the Table II columns (failed runs are left out)."""
    rows = []
    for rec in records:
        if rec.get("status") != "ok":
            continue
        cfg, m = rec["config"], rec["metrics"]
        row = {"controller": cfg["controller"]["kind"], "slope_deg": cfg["terrain"]["slope_deg"],
               "seed": cfg["seed"]}
        row.update({k: m[k] for k in TABLE2_COLUMNS[3:]})
        rows.append(row)
    return rows


def _cell_dist(m: Mapping[str, Any], key: str, length_m: float) -> str:
    return f"{m[key]:.3f} ({100 * m[key] / length_m:.2f} %)"


def table2_markdown(rows: Sequence[Mapping[str, Any]], path_length_m: float) -> str:
    """A Markdown table laid out like [I Table II], with averages and the paper's averages."""
    controllers = [c for c in ("paper", "nmpc", "none") if any(r["controller"] == c for r in rows)]
    keys = sorted({(r["slope_deg"], r["seed"]) for r in rows})
    by = {(r["controller"], r["slope_deg"], r["seed"]): r for r in rows}
    head = ["slope [deg]", "run"]
    for c in controllers:
        lab = CONTROLLER_LABELS.get(c, c)
        head += [f"{lab}: orient. rms [deg]", "final [deg]", "dist. rms [m]", "final [m]",
                 "path done"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def cells(m: Mapping[str, Any] | None) -> list[str]:
        if m is None:
            return ["–"] * 5
        return [f"{m['rms_orientation_deg']:.2f}", f"{m['final_orientation_deg']:.2f}",
                _cell_dist(m, "rms_distance_m", path_length_m),
                _cell_dist(m, "final_distance_m", path_length_m),
                f"{100 * m['path_completed']:.0f} %" if "path_completed" in m else "–"]

    run_no: dict[float, int] = {}
    for slope, seed in keys:
        run_no[slope] = run_no.get(slope, 0) + 1
        line = [f"{slope:g}", f"#{run_no[slope]} (seed {seed})"]
        for c in controllers:
            line += cells(by.get((c, slope, seed)))
        lines.append("| " + " | ".join(line) + " |")
    avg = ["**average**", ""]
    ref = ["[I] average", ""]
    for c in controllers:
        sel = [r for r in rows if r["controller"] == c]
        mean = {k: float(np.mean([r[k] for r in sel])) for k in TABLE2_COLUMNS[3:]}
        avg += cells(mean)
        paper = PAPER_TABLE2_AVERAGES.get(c)
        if paper is not None:
            ref += [f"{paper['rms_orientation_deg']:.2f}", f"{paper['final_orientation_deg']:.2f}",
                    f"{paper['rms_distance_m']:.3f} ({paper['rms_distance_pct']:.2f} %)",
                    f"{paper['final_distance_m']:.3f} ({paper['final_distance_pct']:.2f} %)",
                    "–"]
        else:
            ref += ["–"] * 5
    lines.append("| " + " | ".join(avg) + " |")
    lines.append("| " + " | ".join(ref) + " |")
    return "\n".join(lines) + "\n"


def plot_motion_traces(traces: Sequence[tuple[Mapping[str, Any], Mapping[str, np.ndarray]]],
                       path_xy: np.ndarray, out_png: Path) -> None:
    """Motion traces of the CG per slope, as [I Fig. 8]; one panel per slope.

    ``traces`` holds (record, timeseries) pairs.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    slopes = sorted({rec["config"]["terrain"]["slope_deg"] for rec, _ in traces})
    fig, axes = plt.subplots(len(slopes), 1, figsize=(7.5, 2.3 * len(slopes) + 0.6), sharex=True,
                             squeeze=False)
    colors = {"paper": "tab:blue", "none": "tab:red", "nmpc": "tab:green"}
    for ax, slope in zip(axes[:, 0], slopes, strict=True):
        ax.plot(path_xy[:, 0], path_xy[:, 1], color="k", lw=1.0, ls="--", label="reference path")
        seen = set()
        for rec, ts in traces:
            cfg = rec["config"]
            if cfg["terrain"]["slope_deg"] != slope:
                continue
            kind = cfg["controller"]["kind"]
            label = CONTROLLER_LABELS.get(kind, kind) if kind not in seen else None
            seen.add(kind)
            ax.plot(ts["x_m"], ts["y_m"], color=colors.get(kind, "tab:gray"), lw=1.4, label=label)
        ax.set_title(f"slope {slope:g}° (downhill to the right of travel)", fontsize=10)
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="lower left", fontsize=8)
    axes[-1, 0].set_xlabel("x [m]")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=130)
    plt.close(fig)
    atomic_write_bytes(out_png, buf.getvalue())
