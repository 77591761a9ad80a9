"""How well the slip EKF estimates what the paper's law needs, over many seeds.

The scenario of the estimator's acceptance: the paper's side-slope traverse at 5, 7.5 and 10°
(straight 1.07 m path across the slope) and a curved path across the 10° slope (an arc of 1 m
radius turning uphill, 1.07 m long, driven by the NMPC), and for reference the 10° traverse on
the quasi-static plant and on the realistic plant without steering zero errors; the paper's
law fed by the EKF after 5 s standing still (gyro calibration), the pose fix off, the imprint
camera behind the rear-left wheel, the estimator's own model perturbed from the
simulator's (`estimation.ekf.ModelPerturbation`), the plant as configured by default. The
ablation repeats it without the imprint, without the terramechanics inversion, without both,
and with a 1 Hz pose fix.

    python -m experiments.ekf_evaluation --seeds 20 --out results/ekf_eval [--workers 2]

writes ``DIR/metrics.csv`` (one row per run) and ``DIR/ekf_evaluation.md``: per scenario and
variant the mean over seeds, and the worst seed, of ``slip_ratio_rmse``,
``slip_angle_rmse_deg``, ``beta0_rmse_deg``, ``heading_rmse_deg``, ``position_drift_pct``,
``nees_in_band_frac``, with the law's RMS distance error beside them. Runs already done in DIR
are not run again. ``--rescore`` runs nothing: it recomputes the metrics of every run stored
in DIR from its time series (:func:`experiments.rescore.rescore_record`, the code as it is now)
and writes the table from those.
"""

from __future__ import annotations

import argparse
import copy
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

SCENARIOS: dict[str, dict[str, Any]] = {
    "slope 5°": {"terrain": {"slope_deg": 5.0}},
    "slope 7.5°": {"terrain": {"slope_deg": 7.5}},
    "slope 10°": {"terrain": {"slope_deg": 10.0}},
    # The paper's law cannot hold a 1 m arc in this simulator even fed by truth (it gets
    # stuck); the NMPC can, so it drives the curve.
    "curve 10° (NMPC)": {"terrain": {"slope_deg": 10.0}, "controller": {"kind": "nmpc"},
                         "path": {"kind": "arc", "radius_m": 1.0, "length_m": 1.07}},
    # For reference: the quasi-static plant (no slip dynamics, no patchy soil, ideal actuators).
    "slope 10°, quasi-static plant": {"terrain": {"slope_deg": 10.0},
                                      "sim": {"plant": "quasi_static"}},
    # For reference: the realistic plant with servos that point where they are told (no
    # steering zero errors): the law steers each wheel against its true slip angle, so a zero
    # error is left uncompensated and the wheels fight.
    "slope 10°, no steering zero errors": {"terrain": {"slope_deg": 10.0},
                                           "sim": {"actuators": {"steer_offset_std_deg": 0.0}}},
}

VARIANTS: dict[str, dict[str, Any]] = {
    "full": {},
    "no imprint": {"estimator": {"ekf": {"use_imprint": False}},
                   "sensors": {"imprint": {"enabled": False}}},
    "no inversion": {"estimator": {"ekf": {"use_inversion": False}}},
    "neither": {"estimator": {"ekf": {"use_imprint": False, "use_inversion": False}},
                "sensors": {"imprint": {"enabled": False}}},
    "with pose fix": {"sensors": {"config": {"pose_fix": {"enabled": True}}}},
    # A downward-looking camera measuring the ground velocity at 10 Hz. With the twist measured,
    # the filter's twist walks are the plant's own (docs/design.md §9.5: 1.5–2.1 mm/s/√s along,
    # 0.8–1.4 across) instead of the wider walk that covers the unmeasured twist.
    "with visual odometry": {"sensors": {"config": {"visual_odometry": {"enabled": True}}},
                             "estimator": {"ekf": {"twist_walk_mps_per_sqrt_s": 0.002,
                                                   "lateral_walk_mps_per_sqrt_s": 0.001}}},
}

BASE: dict[str, Any] = {
    "name": "ekf_evaluation",
    "controller": {"kind": "paper"},
    # The rover stands still 5 s before it starts, as rovers do to calibrate their gyros.
    "estimator": {"kind": "ekf", "calibration_s": 5.0},
    "sensors": {"imprint": {"enabled": True, "wheel": 2}},
}

#: Metric, target (≤ unless noted), column label.
TARGETS: tuple[tuple[str, float, str], ...] = (
    ("slip_ratio_rmse", 0.02, "slip RMS"),
    ("slip_angle_rmse_deg", 1.0, "β_i RMS [°]"),
    ("beta0_rmse_deg", 1.0, "β0 RMS [°]"),
    ("heading_rmse_deg", 1.0, "heading RMS [°]"),
    ("position_drift_pct", 2.0, "drift [%]"),
    ("nees_in_band_frac", 0.9, "NEES in band"),
)


def specs(seeds: Sequence[int], scenarios: Sequence[str], variants: Sequence[str],
          overrides: Sequence[str] = ()) -> list[Any]:
    """One run per (scenario, variant, seed), labelled ``scenario | variant``.

    ``overrides`` are ``key.path=value`` items (as ``slipctl run --set``), applied to every run
    on top of its scenario and variant, e.g. ``estimator.ekf.twist_walk_mps_per_sqrt_s=0.003``.
    """
    from experiments.config import deep_merge, expand

    out = []
    for sc in scenarios:
        for var in variants:
            base = deep_merge(deep_merge(BASE, SCENARIOS[sc]), VARIANTS[var])
            for seed in seeds:
                (spec,) = expand({**copy.deepcopy(base), "seed": int(seed)}, overrides)
                out.append(type(spec)(spec.config, {"seed": seed}, f"{sc} | {var}"))
    return out


def _controller(sc: str) -> str:
    kind = SCENARIOS[sc].get("controller", {}).get("kind", BASE["controller"]["kind"])
    return {"paper": "slip compensation [I]", "nmpc": "NMPC"}.get(kind, kind)


def _plant(sc: str) -> str:
    sim = SCENARIOS[sc].get("sim", {})
    plant = str(sim.get("plant", "realistic")).replace("_", "-")
    if sim.get("actuators", {}).get("steer_offset_std_deg") == 0.0:
        plant += ", no steering zero errors"
    return plant


def _head_cells(sc: str, var: str, sel: Sequence[dict[str, Any]]) -> list[str]:
    """What fed a row: controller, estimator (the EKF and its variant), plant, scenario, seeds."""
    seeds = sorted(int(r["seed"]) for r in sel)
    return [_controller(sc), f"ekf ({var})", _plant(sc), sc,
            f"{len(sel)} ({seeds[0]}–{seeds[-1]})"]


def table(records: Sequence[dict[str, Any]], scenarios: Sequence[str],
          variants: Sequence[str]) -> str:
    """The Markdown table: mean over seeds (worst seed in brackets) per scenario and variant.

    Each row names its controller, its estimator (the EKF and its variant), its plant, its
    scenario and its seeds.
    """
    head = ["controller", "estimator", "plant", "scenario", "runs (seeds)"] + [
        lab for _, _, lab in TARGETS] + ["NEES below / above band", "path: dist. RMS [%]",
                                         "path done"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for sc in scenarios:
        for var in variants:
            sel = [r for r in records if r.get("case") == f"{sc} | {var}" and r.get("status") == "ok"]
            if not sel:
                continue
            cells = _head_cells(sc, var, sel)
            for key, target, _ in TARGETS:
                v = np.array([r["metrics"].get(key, np.nan) for r in sel], float)
                worst = np.nanmin(v) if key == "nees_in_band_frac" else np.nanmax(v)
                mean = float(np.nanmean(v))
                ok = mean >= target if key == "nees_in_band_frac" else mean <= target
                fmt = "{:.3f}" if key in ("slip_ratio_rmse", "nees_in_band_frac") else "{:.2f}"
                cells.append(("**" if not ok else "") + fmt.format(mean) + ("**" if not ok else "")
                             + f" ({fmt.format(worst)})")
            # Which way the NEES leaves its band: below, the covariance is larger than the
            # errors (cautious); above, smaller (overconfident).
            below, above = (float(np.nanmean([r["metrics"].get(k, np.nan) for r in sel]))
                            for k in ("nees_below_band_frac", "nees_above_band_frac"))
            cells.append(f"{below:.3f} / {above:.3f}")
            d = np.array([r["metrics"]["rms_distance_pct"] for r in sel])
            done = np.array([r["metrics"]["path_completed"] for r in sel])
            cells += [f"{d.mean():.2f} ({d.max():.2f})", f"{100 * done.mean():.0f} %"]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: Columns of the delay table: metric, label.
DELAY_COLUMNS: tuple[tuple[str, str], ...] = (
    ("delay_rows_slip_ratio_rmse", "slip RMS, EKF"),
    ("delay_truth_slip_ratio_rmse", "slip RMS, delayed truth"),
    ("delay_rows_slip_angle_rmse_deg", "β_i RMS [°], EKF"),
    ("delay_truth_slip_angle_rmse_deg", "β_i RMS [°], delayed truth"),
)


def delay_table(records: Sequence[dict[str, Any]], scenarios: Sequence[str],
                variants: Sequence[str]) -> str:
    """The Markdown table of the estimate against the delayed truth
    (:func:`experiments.metrics.delayed_truth_metrics`): mean over seeds (worst seed), on the
    rows after each wheel has travelled the imprint camera's track offset. Runs without an
    imprint camera have no row."""
    head = ["controller", "estimator", "plant", "scenario", "runs (seeds)"] + [
        lab for _, lab in DELAY_COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for sc in scenarios:
        for var in variants:
            sel = [r for r in records if r.get("case") == f"{sc} | {var}"
                   and r.get("status") == "ok"
                   and np.isfinite(r["metrics"].get("delay_truth_slip_ratio_rmse", np.nan))]
            if not sel:
                continue
            cells = _head_cells(sc, var, sel)
            for key, _ in DELAY_COLUMNS:
                v = np.array([r["metrics"][key] for r in sel], float)
                fmt = "{:.3f}" if "ratio" in key else "{:.2f}"
                cells.append(f"{fmt.format(float(np.nanmean(v)))} ({fmt.format(np.nanmax(v))})")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def rescore(out_dir: str | Path) -> list[dict[str, Any]]:
    """The records of the runs stored in ``out_dir``, the metrics their time series determine
    recomputed (:func:`experiments.rescore.rescore_record`; runs without one keep theirs; the
    stored records are not changed). A run of the same case and seed stored again under another
    code version counts once (the newest record)."""
    from experiments.batch import run_paths
    from experiments.rescore import rescore_record
    from experiments.storage import code_version, read_record, read_timeseries

    scorer = code_version()
    records = []
    written: dict[int, int] = {}  # id(record) -> when its file was written [ns]
    for path in sorted(Path(out_dir, "runs").glob("*.json")):
        rec = read_record(path)
        ts_path = run_paths(Path(out_dir), rec["run_id"])
        if rec.get("status") == "ok" and ts_path.exists():
            rec = rescore_record(rec, read_timeseries(ts_path), scorer)
        written[id(rec)] = path.stat().st_mtime_ns
        records.append(rec)
    # A record is written once, atomically, when its run finishes: the latest file is the
    # newest run (a commit hash says nothing about which code is newer).
    newest: dict[tuple[Any, Any], dict[str, Any]] = {}
    for rec in sorted(records, key=lambda r: written[id(r)]):
        newest[(rec.get("case"), rec.get("seed"))] = rec
    return list(newest.values())


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.ekf_evaluation",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=20, help="seeds per scenario and variant")
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--out", default="results/ekf_evaluation")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scenario", action="append", choices=list(SCENARIOS),
                   help="only these scenarios (repeatable; default all)")
    p.add_argument("--variant", action="append", choices=list(VARIANTS),
                   help="only these variants (repeatable; default all)")
    p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override a config value of every run (TOML syntax, e.g. "
                        "estimator.ekf.twist_walk_mps_per_sqrt_s=0.003); may be repeated")
    p.add_argument("--rescore", action="store_true",
                   help="run nothing: rescore the runs stored in --out from their time series")
    args = p.parse_args(argv)
    from experiments.batch import run_batch

    scenarios = args.scenario or list(SCENARIOS)
    variants = args.variant or list(VARIANTS)
    if args.rescore:
        records = rescore(args.out)
        failed: list[dict[str, Any]] = []
    else:
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        todo = specs(seeds, scenarios, variants, args.set)
        print(f"{len(todo)} runs into {args.out}/", file=sys.stderr, flush=True)
        res = run_batch(todo, args.out, workers=args.workers,
                        log=lambda line: print(line, file=sys.stderr, flush=True))
        records, failed = list(res.records), list(res.failed)
    md = table(records, scenarios, variants)
    delay = delay_table(records, scenarios, variants)
    if delay:
        md += ("\nAgainst the imprint's delay: the EKF and the delayed truth (every wheel's true "
               "slip of when the track in the camera's view was laid, held since), on the rows "
               "after each wheel has travelled the camera's track offset; mean over seeds "
               "(worst seed).\n\n" + delay)
    Path(args.out, "ekf_evaluation.md").write_text(
        "The controller fed by the EKF; mean over seeds (worst seed); bold: target missed.\n\n" + md)
    print(md)
    for rec in failed:
        print(f"run {rec.get('run_id')} failed", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
