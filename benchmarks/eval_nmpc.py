"""Closed-loop evaluation of the NMPC against the paper's law and no control.

Scenarios (each over ``--seeds`` seeds): the paper's straight side-slope traverse at 5, 7.5 and
10°; an arc (radius 1.5 m, turning up the slope) and an S-curve (a polyline with rounded
corners) across the slope at 10°; the straight traverse at 15 and 20°. Controllers: no control,
the paper's law, the NMPC with held slip and with predicted slip. The plant is whatever the
configuration gives (the realistic plant by default). ``--estimator ekf`` (the default) feeds
every controller the slip EKF set up as in ``experiments/ekf_evaluation.py`` (5 s standing still
for the gyro calibration, the imprint camera behind the rear-left wheel); ``--estimator truth``
feeds the simulator's true slip (an ideal bound). Every table names estimator and plant.

Prints one Markdown table per scenario with, per controller: mean and worst RMS distance
error, mean RMS orientation error, worst path completion, fallback fraction, NMPC step time,
whether the commanded and the actual steering and wheel rates stayed within the rover's
limits, and the acceptance checks of the NMPC run by run against the law and no control on the
same seed (RMS distance ≤ half the law's, and, for reference, the same on the estimate each
controller steered; orientation lower, over the run and, for reference,
from 1 s after the start's lurch; completes what the law completes; never worse than no
control), as the number of runs that pass.

Run: ``python benchmarks/eval_nmpc.py --seeds 10 [--first-seed 1] [--out DIR] [--set key=value]``.
With ``--out`` each run's metrics are kept in ``DIR/runs.jsonl`` and its time series in
``DIR/series/``, and runs already there are not run again; ``--also DIR ...`` reads the runs of
other such folders (runs split over several processes), ``--table-only`` prints the tables of
what is there without running anything, and ``--rescore`` recomputes the metrics of the kept
runs from their time series (after a metric's definition changed) and prints the tables.
"""

from __future__ import annotations

import argparse  # noqa: E402
import copy  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import _common  # noqa: F401  (one thread per pool, repository on sys.path)
import numpy as np  # noqa: E402

from experiments.config import deep_merge, expand  # noqa: E402
from experiments.ekf_evaluation import BASE as EKF_BASE  # noqa: E402
from experiments.episode import run_episode  # noqa: E402
from experiments.outcomes import OutcomeBounds  # noqa: E402
from experiments.report import ESTIMATOR_LABELS, estimator_label  # noqa: E402
from experiments.rescore import rescore_record  # noqa: E402
from experiments.scenario import build_scenario  # noqa: E402
from experiments.storage import (  # noqa: E402
    atomic_write_text,
    code_version,
    read_timeseries,
    write_timeseries,
)

SCENARIOS: dict[str, dict[str, Any]] = {
    "straight 5°": {"terrain": {"slope_deg": 5.0}},
    "straight 7.5°": {"terrain": {"slope_deg": 7.5}},
    "straight 10°": {"terrain": {"slope_deg": 10.0}},
    "arc up the slope 10°": {"terrain": {"slope_deg": 10.0},
                             "path": {"kind": "arc", "radius_m": 1.5, "length_m": 1.5},
                             "duration_s": 120.0},
    "S-curve 10°": {"terrain": {"slope_deg": 10.0},
                    "path": {"kind": "polyline", "corner_radius_m": 0.4,
                             "points": [[0.0, 0.0], [0.5, 0.0], [0.9, 0.35], [1.4, 0.35]]},
                    "duration_s": 120.0},
    "straight 15°": {"terrain": {"slope_deg": 15.0}},
    "straight 20°": {"terrain": {"slope_deg": 20.0}},
}
CONTROLLERS: dict[str, dict[str, Any]] = {
    "none": {"controller": {"kind": "none"}},
    "paper": {"controller": {"kind": "paper"}},
    # Time budgets far above the solve times: the runs do not depend on the machine's load
    # (a blown budget is a fallback); the step times are reported beside them.
    "nmpc hold": {"controller": {"kind": "nmpc", "nmpc": {"slip_mode": "hold",
                                                          "time_budget_s": 5.0}}},
    "nmpc predict": {"controller": {"kind": "nmpc",
                                    "nmpc": {"slip_mode": "predict", "solver": "ipopt",
                                             "time_budget_s": 5.0}}},
}
ESTIMATORS: dict[str, dict[str, Any]] = {
    "ekf": {k: v for k, v in EKF_BASE.items() if k in ("estimator", "sensors")},
    "truth": {"estimator": {"kind": "truth"}},
}
#: Slack on the limit checks: the actuators' own integration rounding [rad, rad/s].
_SLACK = 1e-6


def limits_kept(ts: dict[str, np.ndarray], lim_steer: float, lim_omega: float,
                prefix: str) -> bool:
    """Whether |δ_i| ≤ lim_steer and 0 ≤ ω_i ≤ lim_omega at every sample.

    ``prefix`` ``"cmd_"`` checks the commands, ``""`` the actual (simulated) joint states.
    """
    steer = np.stack([ts[f"{prefix}steer{w}_rad"] for w in (1, 2, 3, 4)])
    omega = np.stack([ts[f"{prefix}omega{w}_radps"] for w in (1, 2, 3, 4)])
    return bool(np.all(np.abs(steer) <= lim_steer + _SLACK) and np.all(omega >= -_SLACK)
                and np.all(omega <= lim_omega + _SLACK))


def estimator_name(cfg: dict[str, Any]) -> str:
    """The estimator column of the tables: its kind ("ekf", "truth"), and how the EKF's
    sensors differ from its standard set, as the reports say it ("ekf + visual odometry")."""
    kind = str(cfg["estimator"]["kind"])
    return kind + estimator_label(cfg).removeprefix(ESTIMATOR_LABELS.get(kind, kind))


def runs_of(records: list[dict[str, Any]], estimator: str,
            sets: list[str]) -> list[dict[str, Any]]:
    """The stored runs fed by the estimator kind ``estimator`` with the overrides ``sets``.

    A run's estimator column names its sensors as well ("ekf + visual odometry"), so it is
    matched on its first word, the kind the run was asked for."""
    return [r for r in records
            if r["sets"] == sets and str(r["estimator"]).split()[0] == estimator]


def config_of(scenario: str, ctrl: str, seed: int, estimator: str,
              sets: list[str]) -> dict[str, Any]:
    """The resolved configuration of one run of the evaluation."""
    base = deep_merge(copy.deepcopy(ESTIMATORS[estimator]), SCENARIOS[scenario])
    base = deep_merge(base, CONTROLLERS[ctrl])
    return expand({**base, "seed": seed}, sets)[0].config


def series_checks(ts: dict[str, np.ndarray], cfg: dict[str, Any]) -> dict[str, Any]:
    """What the evaluation reads from a run's time series beside its metrics: the limit
    checks of the commanded and the actual steering and wheel rates, and their extremes."""
    rover = build_scenario(cfg).rover
    return {
        "cmd_limits_kept": limits_kept(ts, rover.steer_limit_rad, rover.omega_limit_radps,
                                       "cmd_"),
        "actual_limits_kept": limits_kept(ts, rover.steer_limit_rad, rover.omega_limit_radps,
                                          ""),
        "max_abs_steer_deg": float(np.degrees(max(
            np.max(np.abs(ts[f"{p}steer{w}_rad"])) for w in (1, 2, 3, 4) for p in ("cmd_", "")))),
        "max_omega_radps": float(max(np.max(ts[f"{p}omega{w}_radps"])
                                     for w in (1, 2, 3, 4) for p in ("cmd_", ""))),
    }


def series_name(scenario: str, ctrl: str, seed: int, estimator: str, sets: list[str]) -> str:
    """The file name of a run's time series in ``DIR/series/``: a hash of what names the run."""
    key = json.dumps([scenario, ctrl, seed, estimator, sets])
    return hashlib.sha256(key.encode()).hexdigest()[:16] + ".parquet"


def run_one(scenario: str, ctrl: str, seed: int, estimator: str,
            sets: list[str], series_dir: Path | None = None) -> dict[str, Any]:
    """One episode; its metrics plus the limit checks, estimator and plant names. With
    ``series_dir`` its time series is kept there too (``--rescore`` reads it)."""
    cfg = config_of(scenario, ctrl, seed, estimator, sets)
    t0 = time.perf_counter()
    res = run_episode(cfg)
    m: dict[str, Any] = {k: (v if isinstance(v, str) else float(v))
                         for k, v in res.metrics.items() if isinstance(v, (int, float, str))}
    m.update(series_checks(res.timeseries, cfg))
    m["wall_s"] = time.perf_counter() - t0
    rec = {"scenario": scenario, "controller": ctrl, "seed": seed,
           "estimator": estimator_name(cfg), "plant": cfg["sim"]["plant"],
           "sets": sets, "metrics": m}
    if series_dir is not None:
        series_dir.mkdir(parents=True, exist_ok=True)
        rec["series"] = series_name(scenario, ctrl, seed, estimator, sets)
        write_timeseries(series_dir / rec["series"], res.timeseries)
    return rec


def rescore(store: Path) -> tuple[int, int]:
    """Recompute, from the kept time series, what each run's series determines (its metrics
    through :func:`experiments.rescore.rescore_record` and :func:`series_checks`), keep the
    rest (step and wall times, fallbacks, how the run ended), and write ``store`` again,
    atomically. Returns (runs rescored, runs without a series)."""
    records = read_runs(store)
    scorer = code_version()
    done = 0
    for rec in records:
        path = store.parent / "series" / rec.get("series", "")
        if "series" not in rec or not path.is_file():
            continue
        estimator = str(rec["estimator"]).split()[0]
        cfg = config_of(rec["scenario"], rec["controller"], rec["seed"], estimator, rec["sets"])
        ts = read_timeseries(path)
        fresh = rescore_record({"config": cfg, "metrics": rec["metrics"]}, ts, scorer)
        rec["metrics"] = {**fresh["metrics"], **series_checks(ts, cfg)}
        rec["metrics_code_version"] = scorer
        done += 1
    atomic_write_text(store, "".join(json.dumps(r) + "\n" for r in records))
    return done, len(records) - done


def read_runs(path: Path) -> list[dict[str, Any]]:
    """The runs stored in ``path`` (one JSON record a line). A last line cut short — the
    process killed while it wrote — is left out with a note on stderr; the run is redone."""
    lines = path.read_text().splitlines() if path.exists() else []
    runs = []
    for i, line in enumerate(lines):
        if not line:
            continue
        try:
            runs.append(json.loads(line))
        except json.JSONDecodeError:
            if i < len(lines) - 1:
                raise ValueError(f"{path}:{i + 1} is not a JSON record") from None
            print(f"{path}: its last line is cut short; that run is run again",
                  file=sys.stderr)
    return runs


def append_run(path: Path, record: dict[str, Any]) -> None:
    """Append one run to ``path`` in a single write, flushed to the disk before it returns, so
    that a run either is stored whole or, cut short, is read as missing (:func:`read_runs`)."""
    data = (json.dumps(record) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def completed(m: dict[str, Any]) -> bool:
    """Whether a run completed its path: it ended ``completed``, or stopped at the controller's
    ``path_end`` having covered the share of the path that the outcome classes ask for."""
    end = m.get("end_reason")
    return end == "completed" or (end == "path_end" and m["path_completed"]
                                  >= OutcomeBounds().min_path_completed)


def _pairs(ms: list[dict[str, Any]], other: list[dict[str, Any]],
           key: str) -> list[tuple[float, float]]:
    """(this run's, the other's) ``key`` for the pairs of runs on the same seeds where both
    have a finite figure (runs stored before a figure was kept have none)."""
    return [(a[key], b[key]) for a, b in zip(ms, other, strict=True)
            if np.isfinite(a.get(key, np.nan)) and np.isfinite(b.get(key, np.nan))]


def checks(ms: list[dict[str, Any]], law: list[dict[str, Any]] | None,
           none: list[dict[str, Any]] | None) -> str:
    """The acceptance checks of one controller, run by run on the same seeds."""
    n = len(ms)
    out = []
    if law is not None:
        half = sum(a["rms_distance_m"] <= 0.5 * b["rms_distance_m"] for a, b in zip(ms, law, strict=True))
        orient = sum(a["rms_orientation_deg"] < b["rms_orientation_deg"]
                     for a, b in zip(ms, law, strict=True))
        done = sum(completed(a) or not completed(b) for a, b in zip(ms, law, strict=True))
        ratio = np.mean([a["rms_distance_m"] for a in ms]) / np.mean(
            [b["rms_distance_m"] for b in law])
        out += [f"RMS ≤ ½ law: {half}/{n} (mean ratio {ratio:.2f})"]
        # The same comparison on the estimate each controller steered (what it believed the
        # distance error was; experiments.metrics.measured_path_metrics), where both have it.
        pairs = _pairs(ms, law, "measured_rms_distance_m")
        if pairs:
            on_est = sum(a <= 0.5 * b for a, b in pairs)
            out.append(f"on the estimate: {on_est}/{len(pairs)}")
        out.append(f"orientation lower: {orient}/{n}")
        # The same comparison from 1 s after the start's lurch (experiments.metrics), for the
        # pairs where both runs have the figure (runs stored before it was kept have none).
        pairs = _pairs(ms, law, "rms_orientation_after_start_deg")
        if pairs:
            after = sum(a < b for a, b in pairs)
            out.append(f"orientation lower after the start: {after}/{len(pairs)}")
        out.append(f"completes what the law completes: {done}/{n}")
    if none is not None:
        ok = sum(a["rms_distance_m"] <= b["rms_distance_m"] for a, b in zip(ms, none, strict=True))
        out.append(f"RMS ≤ no control: {ok}/{n}")
    return "; ".join(out)


HEADER = ("| scenario | controller | estimator | plant | seeds | RMS dist. mean (worst) [mm] | "
          "RMS orient. [deg] | completed, path done (min) | ended | fallback | step median / p99 [ms] | "
          "limits kept (cmd / actual) |\n|---|---|---|---|---|---|---|---|---|---|---|---|")


def table(records: list[dict[str, Any]], scenario: str, controllers: list[str],
          seeds: list[int]) -> tuple[list[str], list[str]]:
    """Table rows and acceptance checks of one scenario, over the seeds every controller ran."""
    sel = {ctrl: {r["seed"]: r for r in records
                  if r["scenario"] == scenario and r["controller"] == ctrl}
           for ctrl in controllers}
    sel = {ctrl: runs for ctrl, runs in sel.items() if runs}
    if not sel:
        return [], []
    common = [s for s in seeds if all(s in runs for runs in sel.values())]
    if not common:
        return [], []
    by = {ctrl: [runs[s]["metrics"] for s in common] for ctrl, runs in sel.items()}
    first = next(iter(sel.values()))[common[0]]
    est, plant = first["estimator"], first["plant"]
    seed_txt = (f"{len(common)} ({common[0]}–{common[-1]})" if common == list(
        range(common[0], common[-1] + 1)) else f"{len(common)} ({', '.join(map(str, common))})")
    rows = []
    for ctrl, ms in by.items():
        d = 1e3 * np.array([m["rms_distance_m"] for m in ms])
        step = (f"{np.mean([m['solve_time_median_ms'] for m in ms]):.1f} / "
                f"{np.mean([m['solve_time_p99_ms'] for m in ms]):.1f}"
                if ctrl.startswith("nmpc") else "–")
        fb = np.mean([m.get("fallback_frac", math.nan) for m in ms])
        ends: dict[str, int] = {}
        for m in ms:
            ends[str(m.get("end_reason", "?"))] = ends.get(str(m.get("end_reason", "?")), 0) + 1
        rows.append(
            f"| {scenario} | {ctrl} | {est} | {plant} | {seed_txt} | {d.mean():.1f} "
            f"({d.max():.1f}) | {np.mean([m['rms_orientation_deg'] for m in ms]):.2f} | "
            f"{sum(completed(m) for m in ms)}/{len(ms)}, {min(m['path_completed'] for m in ms):.2f} | "
            f"{', '.join(f'{k} {v}' for k, v in sorted(ends.items()))} | {fb:.3f} | {step} | "
            f"{sum(bool(m['cmd_limits_kept']) for m in ms)}/{len(ms)} / "
            f"{sum(bool(m['actual_limits_kept']) for m in ms)}/{len(ms)} |")
    notes = [f"{scenario}, {ctrl}: " + checks(by[ctrl], by.get("paper"), by.get("none"))
             for ctrl in by if ctrl.startswith("nmpc")]
    return rows, notes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--estimator", choices=list(ESTIMATORS), default="ekf")
    ap.add_argument("--set", action="append", default=[], help="config override key=value")
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    ap.add_argument("--controllers", nargs="*", default=list(CONTROLLERS))
    ap.add_argument("--out", default=None, help="folder keeping each run's metrics (resume)")
    ap.add_argument("--also", nargs="*", default=[],
                    help="further folders whose runs are read (not written)")
    ap.add_argument("--table-only", action="store_true", help="print the tables, run nothing")
    ap.add_argument("--rescore", action="store_true",
                    help="run nothing: recompute the metrics of the runs kept in --out from "
                         "their time series, then print the tables")
    args = ap.parse_args()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    store = Path(args.out, "runs.jsonl") if args.out else None
    if args.rescore:
        if store is None:
            ap.error("--rescore needs --out")
        done, without = rescore(store)
        print(f"rescored {done} runs in {store}; {without} without a kept time series",
              file=sys.stderr)
        args.table_only = True
    records: list[dict[str, Any]] = []
    if store is not None:
        store.parent.mkdir(parents=True, exist_ok=True)
        records = read_runs(store)
    for extra in args.also:
        records += read_runs(Path(extra, "runs.jsonl"))
    done = {(r["scenario"], r["controller"], r["seed"])
            for r in runs_of(records, args.estimator, args.set)}
    # Seed by seed, so that a run cut short leaves complete pairs of runs on the same seeds.
    for seed in seeds if not args.table_only else []:
        for name in args.scenarios:
            for ctrl in args.controllers:
                if (name, ctrl, seed) in done:
                    continue
                rec = run_one(name, ctrl, seed, args.estimator, args.set,
                              store.parent / "series" if store is not None else None)
                records.append(rec)
                print(f"{name} | {ctrl} | seed {seed}: "
                      f"{1e3 * rec['metrics']['rms_distance_m']:.1f} mm, "
                      f"{rec['metrics']['wall_s']:.1f} s", file=sys.stderr, flush=True)
                if store is not None:
                    append_run(store, rec)
    mine = runs_of(records, args.estimator, args.set)
    rows, notes = [], []
    for name in args.scenarios:
        r, n = table(mine, name, args.controllers, seeds)
        rows += r
        notes += n
    print(HEADER + "\n" + "\n".join(rows) + "\n\n" + "\n".join(f"- {n}" for n in notes))


if __name__ == "__main__":
    main()
