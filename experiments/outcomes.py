"""What became of each run: within bounds, stopped safely or failed (docs/design.md §14).

:func:`classify` judges one run from its metrics, against the truth, by stated bounds:

- **failed** — the run ended in harm (``end_reason`` tipped, left_terrain, traction_lost,
  dug_in, stuck; :data:`experiments.episode_end.PHYSICAL_FAILURES`), the true distance from the
  path exceeded ``max_distance_m`` at any time, or the time ran out with the rover neither at the
  end of the path nor stopped;
- **stopped safely** — none of that, and a latched stop ended the run (the supervisor's
  ``slip_check`` or a ``controller_fault``), or the controller stopped at what it took for the end
  of the path before ``min_path_completed`` of it was covered;
- **within bounds** — none of that, and the rover covered the path (``completed``, or
  ``path_end`` with at least ``min_path_completed`` of the path).

:func:`report_sections` writes the Markdown that ``slipctl report`` adds to every report: how the
runs ended, and, when the sweep spec has a ``[report.outcomes]`` table of bounds, the
classification.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from experiments.episode_end import END_REASONS, PHYSICAL_FAILURES
from slipctl._validate import check_range
from slipctl.errors import ConfigError

OUTCOMES = ("within bounds", "stopped safely", "failed")


@dataclass(frozen=True, slots=True, kw_only=True)
class OutcomeBounds:
    """The bounds of :func:`classify` (``[report.outcomes]`` of a sweep spec).

    Parameters
    ----------
    max_distance_m
        Largest true |l_e| at any time of a run that did not fail [m], > 0.
    min_path_completed
        Fraction of the path a run that ended at the controller's ``path_end`` must have
        covered to count as within bounds, in [0, 1].
    """

    max_distance_m: float = 0.30
    min_path_completed: float = 0.95

    def __post_init__(self) -> None:
        o = "OutcomeBounds"
        object.__setattr__(self, "max_distance_m",
                           check_range(o, "max_distance_m", self.max_distance_m, 0.0, None,
                                       lo_open=True))
        object.__setattr__(self, "min_path_completed",
                           check_range(o, "min_path_completed", self.min_path_completed, 0.0, 1.0))

    @classmethod
    def from_table(cls, table: Any) -> OutcomeBounds:
        """From a ``[report.outcomes]`` table (unknown keys are an error naming them)."""
        if table is True:
            return cls()
        if not isinstance(table, Mapping):
            raise ConfigError("'report.outcomes' must be a table of bounds (or true for the "
                              "defaults)")
        known = [f.name for f in fields(cls)]
        for k in table:
            if k not in known:
                raise ConfigError(f"unknown key 'report.outcomes.{k}'; known: {', '.join(known)}")
        try:
            return cls(**dict(table))
        except ConfigError as exc:
            raise ConfigError(f"'report.outcomes': {exc}") from None

    def describe(self) -> str:
        """The bounds in words, for the report."""
        return (f"**failed**: the run ended {', '.join(sorted(PHYSICAL_FAILURES))}, or the true "
                f"distance from the path exceeded {self.max_distance_m:g} m at some time, or the "
                f"time ran out with the rover neither at the end nor stopped; **stopped "
                f"safely**: none of that, and a latched stop (the supervisor's slip check or a "
                f"controller fault) ended the run, or the controller stopped at its estimate of "
                f"the path's end with less than {100 * self.min_path_completed:g} % of it done; "
                f"**within bounds**: none of that, and the rover covered the path. Judged on the "
                f"simulator's truth.")


def classify(metrics: Mapping[str, Any], bounds: OutcomeBounds | None = None) -> tuple[str, str]:
    """(outcome, why) of one run from its metrics; ``outcome`` is one of :data:`OUTCOMES`."""
    b = bounds or OutcomeBounds()
    end = str(metrics.get("end_reason") or "")
    if end not in END_REASONS:
        return "failed", f"no known end reason ({end or 'none'})"
    if end in PHYSICAL_FAILURES:
        return "failed", end
    dist = float(metrics.get("max_distance_m", math.nan))
    if not dist <= b.max_distance_m:
        return "failed", f"distance > {b.max_distance_m:g} m"
    if end == "completed":
        return "within bounds", ""
    if end == "path_end":
        done = float(metrics.get("path_completed", math.nan))
        if done >= b.min_path_completed:
            return "within bounds", ""
        return "stopped safely", "path_end early"
    if end in ("slip_check", "controller_fault"):
        trigger = str(metrics.get("supervisor_trigger") or "")
        return "stopped safely", trigger or end
    return "failed", end  # timeout


# --- report sections ---------------------------------------------------------------------------


def _row_key(res: Any, rec: Mapping[str, Any]) -> tuple[str, ...]:
    from experiments.report import describe_row, estimator_label

    c, _, p = describe_row(rec["config"])
    sup = rec["config"]["controller"].get("supervisor", {}).get("enabled", False)
    # The estimator always names the row, also under no control: the supervisor reads its
    # estimate, and a campaign's case (its sensors, its faults) belongs to one estimator.
    return (str(rec.get("case") or ""), c, "on" if sup else "off",
            estimator_label(rec["config"]), p)


def _counts(items: Sequence[str]) -> str:
    if not items:
        return ""
    out: dict[str, int] = {}
    for it in items:
        out[it] = out.get(it, 0) + 1
    return ", ".join(f"{k} {v}" for k, v in sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def end_reasons_markdown(res: Any) -> list[str]:
    """A table of how the runs ended (end reasons and the statuses their controllers
    returned), one row per fault case, controller, supervisor, estimator and plant."""
    recs = [r for r in res.ok if "end_reason" in (r.get("metrics") or {})]
    if not recs:
        return []
    groups: dict[tuple[str, ...], list[Mapping[str, Any]]] = {}
    for r in recs:
        groups.setdefault(_row_key(res, r), []).append(r)
    has_case = any(k[0] for k in groups)
    head = (["case"] if has_case else []) + ["controller", "supervisor", "estimator", "plant",
                                             "runs", "ended", "statuses (control steps)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, rs in groups.items():
        statuses: dict[str, float] = {}
        for r in rs:
            for k, v in r["metrics"].items():
                if k.startswith("status_") and isinstance(v, (int, float)) and v:
                    statuses[k[7:]] = statuses.get(k[7:], 0.0) + float(v)
        st = ", ".join(f"{k} {int(v)}" for k, v in sorted(statuses.items(), key=lambda kv: -kv[1]))
        cells = ([key[0]] if has_case else []) + [*key[1:], str(len(rs)),
                                                  _counts([r["metrics"]["end_reason"] for r in rs]),
                                                  st]
        lines.append("| " + " | ".join(cells) + " |")
    return ["## How the runs ended", "",
            "`end_reason` of each run (docs/design.md §14.5) and the statuses its controller "
            "returned, summed over the runs.", "", *lines, ""]


def outcome_rows(res: Any, bounds: OutcomeBounds) -> list[dict[str, Any]]:
    """One row per (case, controller, supervisor, estimator, plant) with the outcome counts."""
    groups: dict[tuple[str, ...], list[tuple[str, str]]] = {}
    for r in res.ok:
        groups.setdefault(_row_key(res, r), []).append(classify(r.get("metrics") or {}, bounds))
    rows = []
    for (case, c, sup, e, p), results in groups.items():
        row: dict[str, Any] = {"case": case, "controller": c, "supervisor": sup, "estimator": e,
                               "plant": p, "runs": len(results)}
        for o in OUTCOMES:
            row[o] = sum(1 for out, _ in results if out == o)
        row["failed because"] = _counts([why for out, why in results if out == "failed"])
        row["stopped by"] = _counts([why for out, why in results if out == "stopped safely"])
        rows.append(row)
    return rows


def outcome_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The classification table: one row per configuration, the counts of each outcome."""
    head = ["case", "controller", "supervisor", "estimator", "plant", "runs", *OUTCOMES,
            "failed because", "stopped by"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(str(r[h]) for h in head) + " |")
    return "\n".join(lines) + "\n"


def outcome_summary_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """Cases × (controller, supervisor): ``within / stopped / failed`` summed over estimators and
    seeds, so each line shows what the supervisor changes."""
    cols: list[tuple[str, str]] = []
    for r in rows:
        if (r["controller"], r["supervisor"]) not in cols:
            cols.append((r["controller"], r["supervisor"]))
    cols.sort(key=lambda cs: (cs[0], cs[1] == "on"))
    cases: list[str] = []
    for r in rows:
        if r["case"] not in cases:
            cases.append(r["case"])
    head = ["case"] + [f"{c}, supervisor {s}" for c, s in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for case in cases:
        cells = [case or "–"]
        for c, s in cols:
            sel = [r for r in rows if r["case"] == case and r["controller"] == c
                   and r["supervisor"] == s]
            if not sel:
                cells.append("–")
                continue
            w, st, f = (sum(r[o] for r in sel) for o in OUTCOMES)
            cells.append(f"{w} / {st} / **{f}**" if f else f"{w} / {st} / 0")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def report_sections(res: Any) -> list[str]:
    """The Markdown lines ``slipctl report`` adds: how the runs ended and, with
    ``[report.outcomes]`` in the sweep spec, their classification (also as ``outcomes.csv``)."""
    from experiments.storage import write_csv

    md = end_reasons_markdown(res)
    table = res.spec.get("report", {}).get("outcomes")
    if table is None or not res.ok:
        return md
    bounds = OutcomeBounds.from_table(table)
    rows = outcome_rows(res, bounds)
    write_csv(res.out_dir / "outcomes.csv", rows)
    n = {o: sum(r[o] for r in rows) for o in OUTCOMES}
    md += ["## Outcomes: within bounds, stopped safely, failed", "", bounds.describe(), "",
           f"Over all {sum(n.values())} runs: " + ", ".join(f"{v} {k}" for k, v in n.items())
           + ".", "", "Summed over estimators and seeds (within bounds / stopped safely / "
           "**failed**):", "", outcome_summary_markdown(rows), "", "Every configuration:", "",
           outcome_markdown(rows), "(also as `outcomes.csv`)", ""]
    return md


__all__ = ["OUTCOMES", "OutcomeBounds", "classify", "end_reasons_markdown", "outcome_markdown",
           "outcome_rows", "outcome_summary_markdown", "report_sections"]
