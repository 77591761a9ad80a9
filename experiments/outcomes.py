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


def _row_key(rec: Mapping[str, Any]) -> tuple[str, ...]:
    from experiments.report import describe_row, estimator_label

    c, _, p = describe_row(rec["config"])
    sup = rec["config"]["controller"].get("supervisor", {}).get("enabled", False)
    # The estimator always names the row, also under no control: the supervisor reads its
    # estimate, and a campaign's case (its sensors, its faults) belongs to one estimator.
    return (str(rec.get("case") or ""), c, "on" if sup else "off",
            estimator_label(rec["config"]), p)


def group_runs(res: Any, recs: Sequence[Mapping[str, Any]]
               ) -> tuple[list[str], dict[tuple[tuple[str, ...], tuple[str, ...]],
                                         list[Mapping[str, Any]]]]:
    """The runs of each row of the outcome tables, kept apart as the comparison table keeps
    its rows (:func:`experiments.report.extra_keys`).

    Parameters
    ----------
    res
        The results folder (:class:`experiments.report.Results`).
    recs
        The records to group, of ``res``.

    Returns
    -------
    extra : list of str
        The varied keys that tell runs of one (case, controller, supervisor, estimator, plant)
        apart, the seed, the slope and sampled keys aside; a column each.
    groups : dict
        ((case, controller, supervisor, estimator, plant), the ``extra`` values) → the runs of
        that row, in the order of their first run.
    """
    from experiments.report import extra_keys, extra_values

    extra = extra_keys(res, _row_key)
    groups: dict[tuple[tuple[str, ...], tuple[str, ...]], list[Mapping[str, Any]]] = {}
    for r in recs:
        groups.setdefault((_row_key(r), extra_values(res, r, extra)), []).append(r)
    return extra, groups


def _counts(items: Sequence[str]) -> str:
    if not items:
        return ""
    out: dict[str, int] = {}
    for it in items:
        out[it] = out.get(it, 0) + 1
    return ", ".join(f"{k} {v}" for k, v in sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def end_reasons_markdown(res: Any) -> list[str]:
    """A table of how the runs ended (end reasons and the statuses their controllers
    returned), one row per fault case, controller, supervisor, estimator, plant and the values
    of the other varied keys that tell such runs apart (:func:`group_runs`)."""
    from experiments.report import key_label

    recs = [r for r in res.ok if "end_reason" in (r.get("metrics") or {})]
    if not recs:
        return []
    extra, groups = group_runs(res, recs)
    has_case = any(k[0] for k, _ in groups)
    head = (["case"] if has_case else []) + ["controller", "supervisor", "estimator", "plant",
                                             *[key_label(k) for k in extra],
                                             "runs", "ended", "statuses (control steps)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (key, ex), rs in groups.items():
        statuses: dict[str, float] = {}
        for r in rs:
            for k, v in r["metrics"].items():
                if k.startswith("status_") and isinstance(v, (int, float)) and v:
                    statuses[k[7:]] = statuses.get(k[7:], 0.0) + float(v)
        st = ", ".join(f"{k} {int(v)}" for k, v in sorted(statuses.items(), key=lambda kv: -kv[1]))
        cells = ([key[0]] if has_case else []) + [*key[1:], *ex, str(len(rs)),
                                                  _counts([r["metrics"]["end_reason"] for r in rs]),
                                                  st]
        lines.append("| " + " | ".join(cells) + " |")
    return ["## How the runs ended", "",
            "`end_reason` of each run (docs/design.md §14.5) and the statuses its controller "
            "returned, summed over the runs.", "", *lines, ""]


def outcome_rows(res: Any, bounds: OutcomeBounds) -> list[dict[str, Any]]:
    """One row per (case, controller, supervisor, estimator, plant) and values of the other
    varied keys that tell such runs apart (:func:`group_runs`, a column each, named by the
    dotted key), with the outcome counts."""
    extra, groups = group_runs(res, res.ok)
    rows = []
    for ((case, c, sup, e, p), ex), recs in groups.items():
        results = [classify(r.get("metrics") or {}, bounds) for r in recs]
        row: dict[str, Any] = {"case": case, "controller": c, "supervisor": sup, "estimator": e,
                               "plant": p, **dict(zip(extra, ex, strict=True)),
                               "runs": len(results)}
        for o in OUTCOMES:
            row[o] = sum(1 for out, _ in results if out == o)
        row["failed because"] = _counts([why for out, why in results if out == "failed"])
        row["stopped by"] = _counts([why for out, why in results if out == "stopped safely"])
        rows.append(row)
    return rows


def outcome_markdown(rows: Sequence[Mapping[str, Any]], extra: Sequence[str] = ()) -> str:
    """The classification table: one row per configuration, the counts of each outcome.

    Parameters
    ----------
    rows
        From :func:`outcome_rows`.
    extra
        The varied keys that are columns of ``rows`` (:func:`group_runs`), shown after the
        plant.

    Returns
    -------
    str
        The Markdown table.
    """
    from experiments.report import key_label

    keys = ["case", "controller", "supervisor", "estimator", "plant", *extra, "runs", *OUTCOMES,
            "failed because", "stopped by"]
    head = [key_label(k) if k in extra else k for k in keys]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(str(r[k]) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def outcome_summary_markdown(rows: Sequence[Mapping[str, Any]], extra: Sequence[str] = ()) -> str:
    """Cases × (controller, supervisor): ``within / stopped / failed`` summed over estimators and
    seeds, so each line shows what the supervisor changes.

    Parameters
    ----------
    rows
        From :func:`outcome_rows`.
    extra
        The varied keys that are columns of ``rows`` (:func:`group_runs`): each value of them
        has columns of its own, never summed with another's.

    Returns
    -------
    str
        The Markdown table.
    """
    from experiments.report import value_label

    def col(r: Mapping[str, Any]) -> tuple[str, str, tuple[str, ...]]:
        return r["controller"], r["supervisor"], tuple(str(r[k]) for k in extra)

    cols: list[tuple[str, str, tuple[str, ...]]] = []
    for r in rows:
        if col(r) not in cols:
            cols.append(col(r))
    cols.sort(key=lambda cse: (cse[0], cse[2], cse[1] == "on"))
    cases: list[str] = []
    for r in rows:
        if r["case"] not in cases:
            cases.append(r["case"])
    head = ["case"] + [", ".join([f"{c}, supervisor {s}",
                                  *[value_label(k, v) for k, v in zip(extra, ex, strict=True)]])
                       for c, s, ex in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for case in cases:
        cells = [case or "–"]
        for cs in cols:
            sel = [r for r in rows if r["case"] == case and col(r) == cs]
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
    from experiments.report import extra_keys

    rows = outcome_rows(res, bounds)
    extra = extra_keys(res, _row_key)  # the columns outcome_rows keyed its rows by
    write_csv(res.out_dir / "outcomes.csv", rows)
    n = {o: sum(r[o] for r in rows) for o in OUTCOMES}
    md += ["## Outcomes: within bounds, stopped safely, failed", "", bounds.describe(), "",
           f"Over all {sum(n.values())} runs: " + ", ".join(f"{v} {k}" for k, v in n.items())
           + ".", "", "Summed over estimators and seeds (within bounds / stopped safely / "
           "**failed**):", "", outcome_summary_markdown(rows, extra), "", "Every configuration:",
           "", outcome_markdown(rows, extra), "(also as `outcomes.csv`)", ""]
    return md


__all__ = ["OUTCOMES", "OutcomeBounds", "classify", "end_reasons_markdown", "group_runs",
           "outcome_markdown", "outcome_rows", "outcome_summary_markdown", "report_sections"]
