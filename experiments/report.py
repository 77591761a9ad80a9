"""Tables and plots of batch results: the Table II comparison, traces, sweeps, stability.

``write_report(DIR)`` (``slipctl report DIR``) reads a results folder and writes
``report.md`` with its figures; the demo's per-run table (:func:`table2_markdown`) is laid out
like [I Table II] itself.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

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


RUN_TABLE_COLUMNS = ("controller", "estimator", "plant", "slope_deg", "seed", "rms_distance_m",
                     "rms_distance_pct", "final_distance_m", "final_distance_pct",
                     "rms_orientation_deg", "final_orientation_deg", "path_completed")


def run_table_columns(extra: Sequence[str] = ()) -> tuple[str, ...]:
    """The columns of :func:`run_table_rows`: :data:`RUN_TABLE_COLUMNS` with the ``extra``
    keys (dotted config keys) after the plant."""
    return (*RUN_TABLE_COLUMNS[:3], *extra, *RUN_TABLE_COLUMNS[3:])


def run_table_rows(records: Sequence[Mapping[str, Any]],
                   extra: Sequence[str] = ()) -> list[dict[str, Any]]:
    """One row per finished run: what fed it (controller, estimator, plant), the value of each
    ``extra`` key (the other varied keys that tell runs apart, :func:`extra_keys`), slope, seed
    and the Table II metrics."""
    from experiments.config import flatten_keys

    rows = []
    for rec in records:
        if rec.get("status") != "ok":
            continue
        cfg, m = rec["config"], rec["metrics"]
        c, e, p = describe_row(cfg)
        flat = flatten_keys(cfg) if extra else {}
        row = {"controller": c, "estimator": e, "plant": p, **{k: flat.get(k) for k in extra},
               "slope_deg": cfg["terrain"]["slope_deg"], "seed": cfg["seed"]}
        row.update({k: m.get(k) for k in RUN_TABLE_COLUMNS[5:]})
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


# --- reports of a results folder (``slipctl report DIR``) ------------------------------------

ESTIMATOR_LABELS = {"truth": "truth (ideal bound)", "mocap": "camera (mocap)", "ekf": "EKF"}
PLANT_LABELS = {"realistic": "realistic", "quasi_static": "quasi-static"}
#: Force models that differ from the default (tabulated) one, as they appear in a plant label.
SLIP_MODEL_LABELS = {"exact": "exact forces", "quasi_static": "exact forces",
                     "scripted": "scripted slip"}
#: Keys that describe the controller, estimator, plant or scenario row of a comparison table,
#: or that do not change what is compared (a run's name and longest duration).
ROW_KEYS = ("controller.kind", "estimator.kind", "terrain.slope_deg", "seed", "name",
            "duration_s")
ESTIMATOR_ORDER = ("truth", "mocap", "ekf")
NO_ESTIMATE = "– (uses none)"
#: Units of the paper's gains: u_p = −k1 v0 l_e − k2|v0|θ_e − k3|v0|θ̇_e [rad/s], u_β likewise.
GAIN_UNITS = {"k1": "rad/m²", "k2": "1/m", "k3": "s/m", "k4": "1/s", "k5": "1/m", "k6": "s/m",
              "v_d_mps": "m/s", "s_ref": "–"}
#: A run counts as diverged when its RMS orientation error exceeds this [deg] ... (on the
#: realistic plant the law's runs that hold the path show 5-9 deg through the camera, those
#: that lose it 15 deg and more)
DIVERGED_ORIENTATION_DEG = 12.0
#: ... or it covered less than this fraction of the path.
DIVERGED_PATH_COMPLETED = 0.95
#: Most configurations drawn in one trace figure.
MAX_DRAWN_GROUPS = 8


def key_label(key: str) -> str:
    """An axis label for a config key, with its unit (``controller.gains.k1 [rad/m²]``)."""
    last = key.rsplit(".", 1)[-1]
    if key.startswith("controller.gains.") and last in GAIN_UNITS:
        return f"{last} [{GAIN_UNITS[last]}]"
    for suffix, unit in (("_deg", "deg"), ("_rad", "rad"), ("_mps", "m/s"), ("_radps", "rad/s"),
                         ("_Pa", "Pa"), ("_kg", "kg"), ("_s", "s"), ("_m", "m"), ("_N", "N")):
        if last.endswith(suffix):
            return f"{key[: -len(suffix)]} [{unit}]"
    return key


def plant_label(config: Mapping[str, Any]) -> str:
    """What the plant was: realistic or quasi-static (docs/design.md §8), the force model when it
    is not the tabulated one, and every simulator setting that differs from the defaults (step,
    initial-pose jitter and solver settings aside)."""
    from experiments.config import DEFAULTS, flatten_keys

    sim = config.get("sim", {})
    model = sim.get("slip_model", "tabulated")
    plant = sim.get("plant", "realistic")
    if model == "scripted":
        label = SLIP_MODEL_LABELS["scripted"]
    else:
        label = PLANT_LABELS.get(plant, str(plant))
        if model in SLIP_MODEL_LABELS:
            label += f" ({SLIP_MODEL_LABELS[model]})"
    ours, default = flatten_keys(sim), flatten_keys(DEFAULTS["sim"])
    skip = ("dt_s", "slip_model", "plant", "initial.", "equilibrium.")
    extra = [f"{k}={v}" for k, v in sorted(ours.items())
             if not k.startswith(skip) and default.get(k, object()) != v
             and not (isinstance(v, dict) and not v)]
    field = flatten_keys(config.get("terrain", {}).get("soil_field", {}))
    extra += [f"soil_field.{k}={v}" for k, v in sorted(field.items())]
    return label + (" + " + ", ".join(extra) if extra else "")


#: The slip EKF's sensors that a run adds to its standard set (IMU, wheel and steering
#: encoders, motor torques, the wheel-track camera), as ``sensors.config`` keys.
EKF_ADDED_SENSORS = (("visual_odometry", "visual odometry"), ("pose_fix", "pose fix"))
#: The standard set's sensors under ``sensors.config`` (the camera is ``sensors.imprint``).
EKF_STANDARD_SENSORS = (("imu", "IMU"), ("wheel_encoders", "wheel encoders"),
                        ("steering_encoders", "steering encoders"),
                        ("motor_torque", "motor torques"))


def estimator_label(config: Mapping[str, Any]) -> str:
    """What fed the controller: the estimator and, for the slip EKF, how its sensors differ
    from its standard set — ``"EKF + visual odometry"``, ``"EKF without imprint"``."""
    est = config.get("estimator", {})
    kind = est.get("kind", "truth")
    label = ESTIMATOR_LABELS.get(kind, kind)
    if kind != "ekf":
        return label
    sensors = config.get("sensors", {})
    suite = sensors.get("config", {})

    def on(key: str, default: bool) -> bool:
        return bool(suite.get(key, {}).get("enabled", default))

    ekf = est.get("ekf", {})
    added = [name for key, name in EKF_ADDED_SENSORS if on(key, False)]
    missing = [name for key, name in EKF_STANDARD_SENSORS if not on(key, True)]
    if not (sensors.get("imprint", {}).get("enabled", False) and ekf.get("use_imprint", True)):
        missing.append("imprint")
    if on("motor_torque", True) and not ekf.get("use_inversion", True):
        missing.append("inversion")
    label += "".join(f" + {a}" for a in added)
    if missing:
        label += (", without " if added else " without ") + ", ".join(missing)
    return label


def describe_row(config: Mapping[str, Any]) -> tuple[str, str, str]:
    """(controller, estimator, plant) labels of a run."""
    c = config["controller"]["kind"]
    est = NO_ESTIMATE if c == "none" else estimator_label(config)
    return CONTROLLER_LABELS.get(c, c), est, plant_label(config)


def is_diverged(metrics: Mapping[str, Any]) -> bool:
    """The divergence criterion of the reports: the run ended in a physical failure (tipped,
    stuck, …), or its RMS orientation error exceeds :data:`DIVERGED_ORIENTATION_DEG`, or it
    covered less than :data:`DIVERGED_PATH_COMPLETED` of the path."""
    from experiments.episode_end import PHYSICAL_FAILURES

    o = metrics.get("rms_orientation_deg")
    done = metrics.get("path_completed")
    return bool(metrics.get("end_reason") in PHYSICAL_FAILURES
                or (o is None or not np.isfinite(o) or o > DIVERGED_ORIENTATION_DEG)
                or (done is None or done < DIVERGED_PATH_COMPLETED))


@dataclass
class Results:
    """A results folder: the records of its batch, what varied, and its sweep spec if any."""

    out_dir: Path
    records: list[dict[str, Any]]
    varying: list[str]
    spec: dict[str, Any]

    @property
    def ok(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r.get("status") == "ok"]

    def value(self, rec: Mapping[str, Any], key: str) -> Any:
        from experiments.config import flatten_keys

        return flatten_keys(rec["config"]).get(key)

    def timeseries(self, rec: Mapping[str, Any]) -> dict[str, np.ndarray]:
        from experiments.storage import read_timeseries

        return read_timeseries(self.out_dir / "runs" / f"{rec['run_id']}.parquet")


def load_results(out_dir: str | Path) -> Results:
    """Read a folder written by ``slipctl run``, ``sweep`` or ``demo``."""
    from experiments.storage import read_record
    from slipctl.errors import ConfigError

    out = Path(out_dir)
    if not out.is_dir():
        raise ConfigError(f"{out} is not a results folder")
    runs = out / "runs"
    batch_file = out / "batch.json"
    if batch_file.exists():
        batch = json.loads(batch_file.read_text())
        ids, varying, cases = batch["run_ids"], list(batch["varying"]), batch.get("cases", {})
    elif runs.is_dir():
        ids = sorted(p.stem for p in runs.glob("*.json"))
        varying, cases = [], {}
    else:
        raise ConfigError(f"{out} holds no runs (no runs/ folder)")
    records = []
    for run_id in ids:
        path = runs / f"{run_id}.json"
        if path.exists():
            rec = read_record(path)
            rec["case"] = cases.get(run_id, rec.get("case", ""))
            records.append(rec)
    if not records:
        raise ConfigError(f"{out} holds no finished runs")
    if not varying:
        varying = sorted({k for r in records for k in r.get("varying", {})})
    spec_file = out / "sweep.json"
    spec = json.loads(spec_file.read_text()) if spec_file.exists() else {}
    return Results(out, records, varying, spec)


def _sampled_keys(res: Results) -> list[str]:
    sample = res.spec.get("sample") or {}
    return list(sample.get("bounds", {}))


def _comparison_row(rec: Mapping[str, Any]) -> tuple[str, ...]:
    return describe_row(rec["config"])


def extra_keys(res: Results,
               row: Callable[[Mapping[str, Any]], tuple[str, ...]] = _comparison_row) -> list[str]:
    """Varied keys that tell configurations apart beyond what names a table's row
    (sampled keys are not among them: their spread is what mean ± std summarise).

    A simulator key that the plant label names (docs/design.md §11.7) changes the label, so it
    splits no row and is left out; one it does not name (the step ``sim.dt_s``, the
    initial-pose jitter ``sim.initial.*``, the solver settings ``sim.equilibrium.*``) is kept,
    so runs that differ in it are never averaged or counted into one row.

    Parameters
    ----------
    res
        The results folder.
    row
        What names a run's row, from its record: by default the comparison's (controller,
        estimator, plant); the outcome tables add the case and the supervisor.

    Returns
    -------
    list of str
        The keys, in the order of ``res.varying``; each is a column of the table, and the runs
        of one row share its value (:func:`extra_values`).
    """
    sampled = set(_sampled_keys(res))
    return [k for k in res.varying
            if k not in ROW_KEYS and k not in sampled and _splits_a_row(res, k, row)]


def _splits_a_row(res: Results, key: str,
                  row: Callable[[Mapping[str, Any]], tuple[str, ...]]) -> bool:
    """Whether ``key`` takes more than one value among the runs of one row: a key that only
    comes with the estimator (the EKF's calibration time, its camera) says nothing the row's
    name does not."""
    values: dict[tuple[str, ...], set[str]] = {}
    for rec in res.ok or res.records:
        values.setdefault(row(rec), set()).add(_fmt_value(res.value(rec, key)))
    return any(len(v) > 1 for v in values.values())


def extra_values(res: Results, rec: Mapping[str, Any], extra: Sequence[str]) -> tuple[str, ...]:
    """The values of the ``extra`` keys (:func:`extra_keys`) of one run, as a table shows them.

    Parameters
    ----------
    res
        The results folder.
    rec
        One run's record.
    extra
        Dotted config keys.

    Returns
    -------
    tuple of str
        One formatted value per key; runs of one configuration have equal tuples.
    """
    return tuple(_fmt_value(res.value(rec, k)) for k in extra)


def value_label(key: str, value: str) -> str:
    """``k1=0.5``: a key's last part (without its unit) and a value, for labels and headers."""
    return f"{key_label(key).split(' [')[0].rsplit('.', 1)[-1]}={value}"


def group_label(res: Results, rec: Mapping[str, Any], extra: Sequence[str]) -> str:
    """The configuration a run belongs to: controller · estimator · plant, then what else
    varied (the seed and slope aside)."""
    parts = _named(describe_row(rec["config"])) + [
        value_label(k, v) for k, v in zip(extra, extra_values(res, rec, extra), strict=True)]
    return " · ".join(parts)


def _named(row: tuple[str, str, str]) -> list[str]:
    """Controller, estimator and plant for a label, without the estimator of a controller that
    uses none (a table's column says so; a legend need not)."""
    return [part for part in row if part != NO_ESTIMATE]


def setting_label(res: Results) -> str:
    """The controller · estimator · plant of a results folder's runs, for a figure's title
    (each different triple once, joined by ``;``)."""
    triples = dict.fromkeys(" · ".join(_named(describe_row(r["config"])))
                            for r in res.ok or res.records)
    return "; ".join(triples)


def _fmt_value(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


COMPARISON_METRICS = (("rms_distance_pct", "distance RMS [% of path]", 2),
                      ("final_distance_pct", "final distance [% of path]", 2),
                      ("rms_orientation_deg", "orientation RMS [deg]", 2),
                      ("final_orientation_deg", "final orientation [deg]", 2),
                      ("path_completed", "path done [%]", 0))


def comparison_rows(res: Results, metrics: Sequence[tuple[str, str, int]] = COMPARISON_METRICS,
                    records: Sequence[Mapping[str, Any]] | None = None
                    ) -> list[dict[str, Any]]:
    """Mean and std over seeds per (controller, estimator, plant, other varied values) and
    slope, plus an all-slopes row per configuration (slope ``None``).

    ``metrics`` are (key, label, digits) of the columns, ``records`` the runs (the finished
    ones by default)."""
    extra = extra_keys(res)
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for rec in res.ok if records is None else records:
        c, e, p = describe_row(rec["config"])
        ex = extra_values(res, rec, extra)
        for slope in (rec["config"]["terrain"]["slope_deg"], None):
            groups.setdefault((c, e, p, ex, slope), []).append(rec)
    rows = []
    for (c, e, p, ex, slope), recs in groups.items():
        n_slopes = len({r["config"]["terrain"]["slope_deg"] for r in recs})
        if slope is None and n_slopes < 2:
            continue
        row: dict[str, Any] = {"controller": c, "estimator": e, "plant": p,
                               **dict(zip(extra, ex, strict=True)),
                               "slope_deg": slope, "runs": len(recs),
                               "seeds": len({r["config"]["seed"] for r in recs})}
        for key, _, _ in metrics:
            vals = np.array([r["metrics"].get(key, np.nan) for r in recs], dtype=float)
            scale = 100.0 if key == "path_completed" else 1.0
            row[f"{key}_mean"] = scale * float(np.nanmean(vals)) if np.isfinite(vals).any() \
                else math.nan
            row[f"{key}_std"] = scale * float(np.nanstd(vals, ddof=1)) if np.isfinite(
                vals).sum() > 1 else math.nan
        reasons: dict[str, int] = {}
        for rec in recs:
            reason = str(rec["metrics"].get("end_reason") or "?")
            reasons[reason] = reasons.get(reason, 0) + 1
        row["ended"] = ", ".join(f"{k} {n}" for k, n in sorted(reasons.items()))
        rows.append(row)
    order = {"slip compensation": 0, "NMPC": 1, "no control": 2}
    est_order = {ESTIMATOR_LABELS[k]: i for i, k in enumerate(ESTIMATOR_ORDER)}
    rows.sort(key=lambda r: (order.get(r["controller"], 3), est_order.get(r["estimator"], 9),
                             r["estimator"], r["plant"],
                             tuple(str(r[k]) for k in extra),
                             math.inf if r["slope_deg"] is None else r["slope_deg"]))
    return rows


def _pm(mean: float, std: float, digits: int) -> str:
    if not np.isfinite(mean):
        return "–"
    if not np.isfinite(std):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _summary_lines(rows: Sequence[Mapping[str, Any]], extra: Sequence[str],
                   metrics: Sequence[tuple[str, str, int]], estimator_head: str,
                   estimator_of: Callable[[Mapping[str, Any]], str], ended: bool) -> list[str]:
    """Header, rule and one line per row of a comparison table (mean ± std over seeds; the
    all-slopes rows in bold), with an ``ended`` column if asked for."""
    head = ["controller", estimator_head, "plant", *[key_label(k) for k in extra],
            "slope [deg]", "runs (seeds)"] + [lab for _, lab, _ in metrics]
    head += ["ended"] if ended else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        slope = "all" if r["slope_deg"] is None else f"{r['slope_deg']:g}"
        cells = [r["controller"], estimator_of(r), r["plant"], *[str(r[k]) for k in extra],
                 slope, f"{r['runs']} ({r['seeds']})"]
        n_lead = len(cells)
        cells += [_pm(r[f"{k}_mean"], r[f"{k}_std"], d) for k, _, d in metrics]
        if r["slope_deg"] is None:
            cells = [f"**{c}**" if i >= n_lead else c for i, c in enumerate(cells)]
        if ended:
            cells.append(str(r.get("ended", "")))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def comparison_markdown(rows: Sequence[Mapping[str, Any]], extra: Sequence[str] = ()) -> str:
    """The Table II-style comparison (mean ± std over seeds), with [I Table II]'s averages."""
    lines = _summary_lines(rows, extra, COMPARISON_METRICS, "estimator",
                           lambda r: str(r["estimator"]), ended=True)
    for kind, label in (("paper", "slip compensation"), ("none", "no control")):
        p = PAPER_TABLE2_AVERAGES[kind]
        cells = [f"[I] {label}", "camera (motion capture)" if kind == "paper" else "–",
                 "test bed", *["" for _ in extra], "5, 7.5, 10", "6",
                 f"{p['rms_distance_pct']:.2f}", f"{p['final_distance_pct']:.2f}",
                 f"{p['rms_orientation_deg']:.2f}", f"{p['final_orientation_deg']:.2f}", "–", "–"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: Columns of the table "as the camera measured them": each error true and as measured.
CAMERA_METRICS = (("rms_distance_pct", "distance RMS [% of path]: true", 2),
                  ("measured_rms_distance_pct", "as the camera measured", 2),
                  ("rms_orientation_deg", "orientation RMS [deg]: true", 2),
                  ("measured_rms_orientation_deg", "as the camera measured", 2))


def camera_comparison_rows(res: Results) -> list[dict[str, Any]]:
    """The runs whose overhead camera (``estimator.kind = "mocap"``) ran beside them, each
    error true and as that camera measured it (:data:`CAMERA_METRICS`), grouped as
    :func:`comparison_rows` groups; no rows without such runs.

    [I Table II] is what the test bed's camera measured, so these are its like-for-like figures
    (docs/design.md §11.3). No control is steered by no estimate, but the camera runs beside it
    (it ends the run at the path's end) and measures its errors too."""
    recs = [r for r in res.ok if r["config"].get("estimator", {}).get("kind") == "mocap"]
    return comparison_rows(res, CAMERA_METRICS, recs) if recs else []


def camera_comparison_markdown(rows: Sequence[Mapping[str, Any]],
                               extra: Sequence[str] = ()) -> str:
    """:func:`camera_comparison_rows` as a table (mean ± std over seeds), with [I Table II]'s
    averages in the measured columns."""
    lines = _summary_lines(rows, extra, CAMERA_METRICS, "measured by",
                           lambda r: ESTIMATOR_LABELS["mocap"], ended=False)
    for kind, label in (("paper", "slip compensation"), ("none", "no control")):
        p = PAPER_TABLE2_AVERAGES[kind]
        cells = [f"[I] {label}", "camera (motion capture)", "test bed", *["" for _ in extra],
                 "5, 7.5, 10", "6", "–", f"{p['rms_distance_pct']:.2f}", "–",
                 f"{p['rms_orientation_deg']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _heatmap_keys(res: Results) -> tuple[str, str] | None:
    hint = res.spec.get("report", {}).get("heatmap")
    if isinstance(hint, list) and len(hint) == 2:
        return str(hint[0]), str(hint[1])
    numeric = []
    for k in res.varying:
        if k in ("seed", "terrain.slope_deg"):
            continue
        raw = [res.value(r, k) for r in res.records]
        if any(isinstance(v, (list, dict)) for v in raw):
            continue  # a list of faults and the like: not a heatmap axis
        vals = set(raw)
        if len(vals) >= 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                  for v in vals):
            numeric.append(k)
    return (numeric[0], numeric[1]) if len(numeric) == 2 else None


@dataclass
class Grid:
    """Runs of a two-key sweep on their grid: means over the seeds (and anything else)."""

    xkey: str
    ykey: str
    xs: list[float]
    ys: list[float]
    cells: dict[tuple[float, float], list[dict[str, Any]]]

    def mean(self, metric: str) -> np.ndarray:
        out = np.full((len(self.ys), len(self.xs)), np.nan)
        for (x, y), recs in self.cells.items():
            vals = [r["metrics"].get(metric, np.nan) for r in recs if r.get("status") == "ok"]
            vals = [v for v in vals if v is not None and np.isfinite(v)]
            if vals:
                out[self.ys.index(y), self.xs.index(x)] = float(np.mean(vals))
        return out

    def swept(self) -> np.ndarray:
        """Which cells hold a run: a grid of the keys' values need not be full (a sweep stopped
        early, a run left out for lacking a number)."""
        out = np.zeros((len(self.ys), len(self.xs)), dtype=bool)
        for x, y in self.cells:
            out[self.ys.index(y), self.xs.index(x)] = True
        return out

    def diverged(self) -> np.ndarray:
        out = np.zeros((len(self.ys), len(self.xs)), dtype=bool)
        for (x, y), recs in self.cells.items():
            out[self.ys.index(y), self.xs.index(x)] = any(
                r.get("status") != "ok" or is_diverged(r["metrics"]) for r in recs)
        return out

    def best(self, metric: str) -> tuple[float, float] | None:
        m = self.mean(metric)
        m[self.diverged()] = np.nan
        if not np.isfinite(m).any():
            return None
        j, i = np.unravel_index(np.nanargmin(m), m.shape)
        return self.xs[i], self.ys[j]


def heatmap_groups(res: Results, xkey: str, ykey: str) -> list[tuple[str, Results]]:
    """The runs of a two-key sweep split into the configurations the comparison table tells
    apart, one heatmap each (docs/design.md §11.7).

    A group is a controller · estimator · plant with the values of the other keys that split
    such a row (:func:`group_label`, the two heatmap keys aside) and, when the runs cover more
    than one slope and the slope is not a heatmap key, the slope. Returns (label, the group's
    runs) pairs in the order of their first run; a cell is then a mean over the seeds and
    sampled values of one configuration only.
    """
    extra = [k for k in extra_keys(res) if k not in (xkey, ykey)]
    slopes = {float(r["config"]["terrain"]["slope_deg"]) for r in res.records}
    by_slope = len(slopes) > 1 and "terrain.slope_deg" not in (xkey, ykey)
    groups: dict[str, list[dict[str, Any]]] = {}
    for rec in res.records:
        label = group_label(res, rec, extra)
        if by_slope:
            label += f" · slope {float(rec['config']['terrain']['slope_deg']):g}°"
        groups.setdefault(label, []).append(rec)
    return [(label, Results(res.out_dir, recs, res.varying, res.spec))
            for label, recs in groups.items()]


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def make_grid(res: Results, xkey: str, ykey: str) -> Grid:
    """The runs on the grid of ``xkey`` × ``ykey``; a run without a number for either key (a
    key its configuration does not give, or gives as text) is left out."""
    cells: dict[tuple[float, float], list[dict[str, Any]]] = {}
    for rec in res.records:
        x, y = res.value(rec, xkey), res.value(rec, ykey)
        if _is_number(x) and _is_number(y):
            cells.setdefault((float(x), float(y)), []).append(rec)
    xs = sorted({k[0] for k in cells})
    ys = sorted({k[1] for k in cells})
    return Grid(xkey, ykey, xs, ys, cells)


def plot_gain_heatmaps(grid: Grid, out_png: Path, title: str = "") -> Path:
    """Heatmaps of the RMS distance and orientation errors over the two swept keys (means
    over seeds), the best cell (lowest RMS distance error among runs that did not diverge)
    starred, diverged cells crossed."""
    from experiments import plots

    plt = plots._plt()
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 5.0))
    best = grid.best("rms_distance_pct")
    div = grid.diverged()
    for ax, (metric, label) in zip(axes, (("rms_distance_pct", "distance RMS [% of path]"),
                                          ("rms_orientation_deg", "orientation RMS [deg]")),
                                   strict=True):
        plots.draw_heatmap(ax, grid.xs, grid.ys, grid.mean(metric), label, best=best,
                           diverged=div)
        ax.set_xlabel(key_label(grid.xkey))
        ax.set_ylabel(key_label(grid.ykey))
        ax.set_title(label, fontsize=9)
    n = max(len(v) for v in grid.cells.values())
    fig.suptitle((title + "\n" if title else "") +
                 f"mean over {n} run(s) per cell; gold ★ best distance error, red × diverged (orientation "
                 f"RMS > {DIVERGED_ORIENTATION_DEG:g}° or < {100 * DIVERGED_PATH_COMPLETED:.0f} % "
                 f"of the path)", fontsize=9)
    fig.tight_layout()
    return plots.save(fig, out_png)


def operating_speed(recs: Sequence[Mapping[str, Any]]) -> float:
    """Median travel speed [m/s] of the runs that did not diverge (all runs if none):
    the covered path length over the run time."""
    def speed(r: Mapping[str, Any]) -> float:
        m = r["metrics"]
        return float(m["path_completed"] * r["config"]["path"]["length_m"] / m["duration_s"])

    ok = [r for r in recs if r.get("status") == "ok" and r["metrics"].get("duration_s")]
    calm = [r for r in ok if not is_diverged(r["metrics"])] or ok
    return float(np.median([speed(r) for r in calm]))


def stability_comparison(grid: Grid, res: Results, out_png: Path,
                         n_fine: int = 64, title: str = "",
                         setting: str | None = None) -> tuple[Path, dict[str, Any]]:
    """The linear stability map of the paper's law over (k1, k2) beside the simulated sweep.

    Left: the spectral radius of the linearised sampled loop (:mod:`experiments.stability`) at
    the runs' operating speed, with its unit contour (the predicted stability boundary).
    Right: the simulated RMS orientation error with the same contour and the diverged runs
    crossed. ``setting`` names the runs in the figure's title (by default
    :func:`setting_label`). Returns the figure and the counts of agreement, over the cells
    that hold a run.
    """
    from experiments import plots
    from experiments.config import GAINS, ROVER, build_params
    from experiments.stability import stability_map

    rec0 = res.ok[0] if res.ok else res.records[0]
    cfg = rec0["config"]
    gains = build_params(GAINS, cfg["controller"]["gains"], "controller.gains")
    rover = build_params(ROVER, cfg["rover"], "rover")
    period = float(cfg["control_period_s"])
    speed = operating_speed(res.records)
    keys = [grid.xkey.rsplit(".", 1)[-1], grid.ykey.rsplit(".", 1)[-1]]
    xe, xlog = plots._edges(grid.xs)
    ye, ylog = plots._edges(grid.ys)
    fx = np.geomspace(xe[0], xe[-1], n_fine) if xlog else np.linspace(xe[0], xe[-1], n_fine)
    fy = np.geomspace(ye[0], ye[-1], n_fine) if ylog else np.linspace(ye[0], ye[-1], n_fine)
    fx, fy = np.clip(fx, 0.0, None), np.clip(fy, 0.0, None)
    if keys == ["k1", "k2"]:
        radius = stability_map(fx, fy, gains, rover, speed, period)
        at_runs = stability_map(grid.xs, grid.ys, gains, rover, speed, period)
    else:
        radius = stability_map(fy, fx, gains, rover, speed, period).T
        at_runs = stability_map(grid.ys, grid.xs, gains, rover, speed, period).T
    plt = plots._plt()
    from matplotlib.colors import TwoSlopeNorm

    fig, axes = plt.subplots(1, 2, figsize=(12.0, 5.4))
    setting = setting_label(res) if setting is None else setting
    fig.suptitle(f"{title}: {setting}" if title else setting, fontsize=10)
    ax = axes[0]
    top = 2.0  # colours saturate above: how unstable matters less than where the boundary is
    norm = TwoSlopeNorm(vmin=min(float(radius.min()), 0.95), vcenter=1.0, vmax=top)
    mesh = ax.pcolormesh(fx, fy, np.minimum(radius, top), cmap="RdBu_r", norm=norm,
                         shading="nearest")
    ax.contour(fx, fy, radius, levels=[1.0], colors="k", linewidths=1.5)
    cb = fig.colorbar(mesh, ax=ax, fraction=0.046, pad=0.03, extend="max")
    cb.set_label("spectral radius of the linearised loop [–] (< 1: stable)", fontsize=8)
    ax.set_title(f"linear model: paper's law at V = {100 * speed:.2f} cm/s, T = {period:g} s\n"
                 f"black line: predicted stability boundary", fontsize=9)
    sim_o = grid.mean("rms_orientation_deg")
    div = grid.diverged()
    plots.draw_heatmap(axes[1], grid.xs, grid.ys, sim_o, "orientation RMS [deg]", diverged=div,
                       fmt="{:.1f}")
    axes[1].contour(fx, fy, radius, levels=[1.0], colors="k", linewidths=1.5, linestyles="--")
    axes[1].set_title("simulated sweep: orientation RMS error, red × diverged,\n"
                      "dashed: boundary predicted by the linear model", fontsize=9)
    for a in axes:
        if xlog:
            a.set_xscale("log")
        if ylog:
            a.set_yscale("log")
        a.set_xlim(xe[0], xe[-1])
        a.set_ylim(ye[0], ye[-1])
        a.set_xlabel(key_label(grid.xkey))
        a.set_ylabel(key_label(grid.ykey))
    fig.tight_layout()
    plots.save(fig, out_png)
    ran = grid.swept()  # a cell without a run agrees or disagrees with nothing
    stable, unstable = (at_runs < 1.0) & ran, ~(at_runs < 1.0) & ran
    counts = {"speed_mps": speed, "period_s": period,
              "stable_ok": int(np.sum(stable & ~div)), "stable_diverged": int(np.sum(stable & div)),
              "unstable_diverged": int(np.sum(unstable & div)),
              "unstable_ok": int(np.sum(unstable & ~div))}
    return out_png, counts


def _select_traces(res: Results, recs: Sequence[Mapping[str, Any]]) -> list[Any]:
    from experiments.plots import Trace

    extra = extra_keys(res)
    out = []
    for rec in recs:
        out.append(Trace(group_label(res, rec, extra), int(rec["config"]["seed"]),
                         float(rec["config"]["terrain"]["slope_deg"]), res.timeseries(rec)))
    return out


def _sweep_section(res: Results, keys: tuple[str, str], name: str, label: str, suffix: str,
                   named: bool) -> list[str]:
    """The Markdown and figures of one configuration of a two-key sweep: its heatmaps, best
    cell and, for the paper's law over k1 × k2, the linear stability map beside it.

    ``suffix`` tells the figures of several configurations apart; ``named`` puts ``label`` in
    the section headings (when there is more than one configuration).
    """
    out = res.out_dir
    grid = make_grid(res, *keys)
    heading = f": {label}" if named else ""
    if not grid.cells:
        return [f"## Sweep over {key_label(keys[0])} × {key_label(keys[1])}{heading}", "",
                f"No run has a number for both {keys[0]} and {keys[1]}: no heatmap.", ""]
    png = f"heatmaps{suffix}.png"
    plot_gain_heatmaps(grid, out / png, title=f"{name}: {label}")
    best = grid.best("rms_distance_pct")
    md = [f"## Sweep over {key_label(grid.xkey)} × {key_label(grid.ykey)}{heading}", "",
          f"![heatmaps]({png})", ""]
    if best is not None:
        m = grid.mean("rms_distance_pct")[grid.ys.index(best[1]), grid.xs.index(best[0])]
        o = grid.mean("rms_orientation_deg")[grid.ys.index(best[1]), grid.xs.index(best[0])]
        md += [f"Best (lowest mean RMS distance error among cells with no diverged run): "
               f"{key_label(grid.xkey)} = {best[0]:.4g}, {key_label(grid.ykey)} = "
               f"{best[1]:.4g}: distance RMS {m:.3f} % of the path, orientation RMS "
               f"{o:.2f}°.", ""]
    kinds = {r["config"]["controller"]["kind"] for r in res.records}
    if set(keys) == {"controller.gains.k1", "controller.gains.k2"} and kinds == {"paper"}:
        stab = f"stability{suffix}.png"
        _, c = stability_comparison(grid, res, out / stab, title=name, setting=label)
        md += [f"## Linear stability of the paper's law against the simulated sweep{heading}",
               "", f"![stability]({stab})", "",
               f"The paper's law linearised about the path (docs/design.md §11.6) at the "
               f"runs' median speed V = {100 * c['speed_mps']:.2f} cm/s and control period "
               f"T = {c['period_s']:g} s, the other gains as in the runs. At the swept "
               f"cells the model predicts {c['stable_ok'] + c['stable_diverged']} stable and "
               f"{c['unstable_ok'] + c['unstable_diverged']} unstable; in the simulation, "
               f"{c['stable_diverged']} of the predicted-stable cells diverged and "
               f"{c['unstable_ok']} of the predicted-unstable cells did not.", ""]
    return md


def write_report(out_dir: str | Path) -> Path:
    """Write ``report.md`` (and its PNG figures, ``comparison.csv``) into a results folder.

    Sections, each where the runs allow it: the Table II-style comparison (controller,
    estimator, plant × slope, mean ± std over seeds, [I Table II]'s averages below), motion
    traces as [I Fig. 8], error and slip time series, estimate against truth (runs whose time
    series has ``est_*`` columns and whose estimator is not the truth), heatmaps of a two-key
    sweep with the best cell marked and, when the keys are the paper's k1 and k2, the linear
    stability map beside the simulated sweep.
    """
    from experiments import plots
    from experiments.outcomes import report_sections
    from experiments.scenario import build_path
    from experiments.storage import atomic_write_text, write_csv

    res = load_results(out_dir)
    out = res.out_dir
    name = res.spec.get("name") or out.name
    ok, failed = res.ok, [r for r in res.records if r.get("status") != "ok"]
    md = [f"# Results: {name}", ""]
    if res.spec.get("description"):
        md += [res.spec["description"], ""]
    md += [f"{len(res.records)} runs in `{out}`: {len(ok)} ok, {len(failed)} failed. Varied: "
           + (", ".join(f"`{k}`" for k in res.varying) or "nothing") + ".", ""]
    for rec in failed[:10]:
        last = (rec.get("traceback") or "").strip().splitlines()[-1:] or ["?"]
        md.append(f"- run `{rec['run_id']}` failed: {last[0]}")
    if failed:
        md.append("")
    extra = extra_keys(res)
    # One colour per configuration for every figure, also those that draw only some of them.
    colors = plots.group_colors(group_label(res, r, extra) for r in ok)
    n_groups = len(colors)
    grid_keys = _heatmap_keys(res)
    if ok and n_groups <= 12 and grid_keys is None:
        rows = comparison_rows(res)
        over = "the seeds and sampled values" if _sampled_keys(res) else "the seeds"
        md += ["## Comparison (as [I Table II])", "",
               f"Mean ± standard deviation over {over} of each configuration; per slope and "
               "over all slopes (bold). Rows fed by the simulator's truth are ideal bounds, "
               "not what a rover would achieve. The last rows are [I Table II]'s averages "
               "(test bed, motion-capture camera, six runs over 5, 7.5 and 10°).", "",
               comparison_markdown(rows, extra)]
        write_csv(out / "comparison.csv", rows)
        md += ["(also as `comparison.csv`)", ""]
        camera = camera_comparison_rows(res)
        if camera:
            md += ["## As the camera measured them", "",
                   "The runs beside which the overhead camera ran (`mocap`), each error true "
                   "and as that camera measured it: its positions, and its velocities and "
                   "heading for the direction of travel, as [I]'s test bed measured the errors "
                   "of [I Table II] (docs/design.md §11.3). The last rows are [I]'s averages.",
                   "", camera_comparison_markdown(camera, extra)]
    slopes = sorted({float(r["config"]["terrain"]["slope_deg"]) for r in ok})
    if ok and n_groups <= 12 and grid_keys is None and len(slopes) >= 3:
        series: dict[tuple[str, str], dict[float, list[float]]] = {}
        for rec in ok:
            g = group_label(res, rec, extra)
            x = float(rec["config"]["terrain"]["slope_deg"])
            for metric, scale in (("rms_distance_pct", 1.0), ("rms_orientation_deg", 1.0),
                                  ("path_completed", 100.0)):
                v = rec["metrics"].get(metric)
                if v is not None and np.isfinite(v):
                    series.setdefault((g, metric), {}).setdefault(x, []).append(scale * v)
        plots.plot_metric_lines(series, [("rms_distance_pct", "distance RMS [% of path]"),
                                         ("rms_orientation_deg", "orientation RMS [deg]"),
                                         ("path_completed", "path done [%]")],
                                "slope [deg]", out / "by_slope.png",
                                title=f"{name}: mean ± std over the runs of each slope",
                                colors=colors)
        md += ["## Against the slope", "", "![by slope](by_slope.png)", ""]
    sampled = _sampled_keys(res)
    if ok and sampled:
        from experiments.config import flatten_keys

        log = list((res.spec.get("sample") or {}).get("log", []))
        for metric, label, png in (("rms_distance_pct", "distance RMS [% of path]",
                                    "sensitivity_distance.png"),
                                   ("rms_orientation_deg", "orientation RMS [deg]",
                                    "sensitivity_orientation.png")):
            pts: dict[str, list[tuple[int, float, float]]] = {}
            for rec in ok:
                flat = flatten_keys(rec["config"])
                y = rec["metrics"].get(metric)
                if y is None or not np.isfinite(y):
                    continue
                for i, k in enumerate(sampled):
                    xv: Any = flat.get(k, math.nan)
                    pts.setdefault(group_label(res, rec, extra), []).append((i, float(xv), y))
            plots.plot_sensitivity(pts, [(k, key_label(k)) for k in sampled], label,
                                   out / png, title=f"{name}: {label} against each sampled "
                                   f"parameter (one dot per run)", log_keys=log,
                                   colors=colors)
            md += [f"## {label} against the sampled parameters", "", f"![{metric}]({png})", ""]
    if ok and n_groups <= MAX_DRAWN_GROUPS and grid_keys is None:
        drawn = [r for r in ok
                 if float(r["config"]["terrain"]["slope_deg"]) in plots._pick_slopes(slopes, 4)]
        traces = _select_traces(res, drawn)
        path = build_path(ok[0]["config"])
        s = np.linspace(0.0, path.length_m, 200)
        path_xy = np.array([[p.x_m, p.y_m] for p in map(path.point_at, s)])
        plots.plot_traces(traces, path_xy, out / "motion_traces.png", title=f"{name}: motion "
                          f"of the CG (as [I Fig. 8])", colors=colors)
        plots.plot_time_series(traces, out / "time_series.png",
                               title=f"{name}: errors and slip against time", colors=colors)
        md += ["## Motion traces (as [I Fig. 8])", "", "![motion traces](motion_traces.png)", "",
               "## Errors and slip against time", "", "![time series](time_series.png)", ""]
        est = [t for t, r in zip(traces, drawn, strict=True)  # runs fed by an estimate
               if r["config"]["controller"]["kind"] != "none"
               and r["config"].get("estimator", {}).get("kind", "truth") != "truth"]
        top = max(t.slope_deg for t in est) if est else None
        est = [t for t in est if t.slope_deg == top]
        if est and plots.plot_estimates(est, out / "estimates.png",
                                        title=f"{name}: estimate − truth at {top:g}°",
                                        colors=colors):
            md += ["## Estimate against truth", "", f"Runs at the steepest slope ({top:g}°) "
                   "whose controller was fed by an estimator: the estimate's position error, "
                   "and estimate − truth of the slip angles and slip ratio where they are "
                   "defined and scored (docs/design.md §11.3).", "",
                   "![estimates](estimates.png)", ""]
    if grid_keys is not None:
        groups = heatmap_groups(res, *grid_keys)
        for i, (label, sub) in enumerate(groups, start=1):
            md += _sweep_section(sub, grid_keys, name, label,
                                 "" if len(groups) == 1 else f"_{i}", len(groups) > 1)
    md += report_sections(res)  # how the runs ended; outcomes when the spec asks for them
    if not ok:
        md += ["No run finished: nothing to tabulate or draw.", ""]
    path_md = out / "report.md"
    atomic_write_text(path_md, "\n".join(md))
    return path_md
