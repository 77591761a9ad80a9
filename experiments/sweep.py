"""Sweep specifications: a base run configuration, axes, samples and explicit cases.

A sweep spec is a TOML file::

    name = "gain_sweep"                  # optional label
    description = "..."                  # optional
    base = "table2.toml"                 # a run config, relative to this file ...
    # [base]                             # ... or inline: a run config table
    [set]                                # optional: values laid over the base (as --set)
    duration_s = 60.0
    [[axes]]                             # cartesian product of all axes
    path = "controller.gains.k1"
    values = [5.0, 20.0]                 # or geomspace = [1, 1000, 7] / linspace = [0, 20, 5]
    [sample]                             # optional: sampled points, crossed with the axes
    method = "lhs"                       # "random" or "lhs" (scipy.stats.qmc.LatinHypercube)
    n = 20
    seed = 0
    log = ["soil.shear_modulus_m"]       # optional: sample these uniformly in log
    [sample.bounds]
    "soil.cohesion_Pa" = [100.0, 800.0]
    [[cases]]                            # optional: explicit combinations, crossed with the axes
    label = "paper law, camera"          # optional
    "controller.kind" = "paper"
    "estimator.kind" = "mocap"
    [report]                             # optional hints for `slipctl report`
    heatmap = ["controller.gains.k1", "controller.gains.k2"]  # two keys the sweep varies
    outcomes = { max_distance_m = 0.3 }  # classify runs (experiments.outcomes)

A plain run config (no ``base``, ``axes``, ``sample`` or ``cases``) is a sweep too: its ``[grid]``
gives the axes. A base config's own ``[grid]`` becomes the first axes, except over a key that
the spec sweeps itself (its ``[[axes]]`` or ``[set]`` win) or that every case sets: there the
cases say which values to run (so a spec can take ``table2.toml``,
whose grid crosses both controllers, and list its own controller and estimator pairs).
A key that ``[set]`` or ``--set`` gives a value has it in every run: an axis, a sampled bound or
a case's value over the same key gives way (docs/design.md §11.5).

Runs are, in this order, every case × every combination of the axes (the last varies fastest) ×
every sampled point. Each run's randomness comes from its resolved configuration only (its
``seed``, given, swept or sampled), never from where or in which order it runs.

Checks, all before any run: unknown keys (of the spec, of the paths, of the cases, of
``[report]``), empty axes, malformed samples, heatmap keys that are not two different numeric
config values the sweep varies, and sample bounds: each end of a bound is put into the base
configuration and built as a run would be (:func:`experiments.scenario.check_config`), so a bound outside the
parameter's valid range is refused with that range named. Integer bounds (both ends integers,
or an integer key such as ``seed``) sample integers, both ends included.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.config import (
    DEFAULTS,
    Leaf,
    RunSpec,
    _schema_at,
    _suggest,
    check_keys,
    deep_merge,
    expand_product,
    flatten_keys,
    load_toml,
    normalise_key,
    override_keys,
    parse_override,
    resolve_paths,
    resolve_value,
    set_dotted,
)
from slipctl.errors import ConfigError

SPEC_KEYS = ("name", "description", "base", "set", "axes", "sample", "cases", "report")
AXIS_KEYS = ("path", "values", "linspace", "geomspace")
SAMPLE_KEYS = ("method", "n", "seed", "bounds", "log")
REPORT_KEYS = ("heatmap", "outcomes")
METHODS = ("random", "lhs")


@dataclass(frozen=True)
class Sample:
    """Sampled points over ``bounds`` (dotted key → (low, high))."""

    method: str
    n: int
    seed: int
    bounds: dict[str, tuple[float, float]]
    log: tuple[str, ...] = ()
    integer: tuple[str, ...] = ()

    def points(self) -> list[dict[str, Any]]:
        """The sampled points, each a table of dotted key → value (reproducible from ``seed``)."""
        from scipy.stats import qmc

        keys = list(self.bounds)
        if self.method == "lhs":
            u = qmc.LatinHypercube(d=len(keys), seed=np.random.default_rng(self.seed)).random(self.n)
        else:
            u = np.random.default_rng(self.seed).random((self.n, len(keys)))
        out = []
        for row in u:
            point: dict[str, Any] = {}
            for k, x in zip(keys, row, strict=True):
                lo, hi = self.bounds[k]
                if k in self.integer:
                    point[k] = int(min(math.floor(lo + x * (hi - lo + 1)), hi))
                elif k in self.log:
                    point[k] = float(math.exp(math.log(lo) + x * (math.log(hi) - math.log(lo))))
                else:
                    point[k] = float(lo + x * (hi - lo))
            out.append(point)
        return out


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep: the resolved base configuration and what varies."""

    name: str
    base: dict[str, Any]
    axes: list[tuple[str, list[Any]]]
    cases: list[dict[str, Any]] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    sample: Sample | None = None
    report: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    def runs(self) -> list[RunSpec]:
        """Every run of the sweep (cases × axes × sampled points)."""
        points = self.sample.points() if self.sample else [{}]
        cases = self.cases or [{}]
        labels = self.labels or [""]
        runs = []
        for case, label in zip(cases, labels, strict=True):
            for spec in expand_product(self.base, self.axes, [case], points):
                runs.append(RunSpec(spec.config, spec.varying, case=label))
        return runs

    def describe(self) -> dict[str, Any]:
        """A JSON-able summary (written beside the results for the report)."""
        return {"name": self.name, "description": self.description,
                "axes": [{"path": p, "values": v} for p, v in self.axes],
                "cases": [dict(c, label=lab) for c, lab in zip(self.cases, self.labels,
                                                               strict=True)],
                "sample": None if self.sample is None else {
                    "method": self.sample.method, "n": self.sample.n, "seed": self.sample.seed,
                    "bounds": {k: list(v) for k, v in self.sample.bounds.items()},
                    "log": list(self.sample.log)},
                "report": self.report}


def _unknown(where: str, data: Mapping[str, Any], known: Sequence[str]) -> None:
    for k in data:
        if k not in known:
            raise ConfigError(f"unknown key '{where}{k}'{_suggest(k, known)}; known keys"
                              f"{' of ' + repr(where[:-1]) if where else ''}: {', '.join(known)}")


def _check_path(key: str, where: str) -> str:
    if not isinstance(key, str) or not key:
        raise ConfigError(f"{where}: 'path' must be a dotted config key, got {key!r}")
    path = normalise_key(key)
    try:
        node = _schema_at(path.split("."))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    if isinstance(node, dict) or (node is not None and not isinstance(node, Leaf)):
        raise ConfigError(f"{where}: '{path}' is a table, not a value")
    return path


def _axis(i: int, item: Any) -> tuple[str, list[Any]]:
    where = f"axes[{i}]"
    if not isinstance(item, Mapping):
        raise ConfigError(f"{where} must be a table with 'path' and 'values'")
    _unknown(f"{where}.", item, AXIS_KEYS)
    if "path" not in item:
        raise ConfigError(f"{where} has no 'path'")
    path = _check_path(item["path"], where)
    given = [k for k in ("values", "linspace", "geomspace") if k in item]
    if len(given) != 1:
        raise ConfigError(f"{where} ('{path}') needs exactly one of 'values', 'linspace', "
                          f"'geomspace'")
    kind = given[0]
    raw = item[kind]
    if kind == "values":
        if not isinstance(raw, list) or not raw:
            raise ConfigError(f"{where} ('{path}'): 'values' must be a non-empty list")
        return path, list(raw)
    ok = (isinstance(raw, list) and len(raw) == 3 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in raw)
        and isinstance(raw[2], int) and raw[2] >= 1)
    if not ok:
        raise ConfigError(f"{where} ('{path}'): '{kind}' must be [start, stop, count] with a "
                          f"whole count >= 1, got {raw!r}")
    a, b, n = float(raw[0]), float(raw[1]), int(raw[2])
    if kind == "geomspace" and (a <= 0.0 or b <= 0.0):
        raise ConfigError(f"{where} ('{path}'): 'geomspace' needs start and stop > 0, got {raw!r}")
    grid = np.geomspace(a, b, n) if kind == "geomspace" else np.linspace(a, b, n)
    return path, [float(f"{x:.12g}") for x in grid]


def _is_int_key(path: str) -> bool:
    node = _schema_at(path.split("."))
    return isinstance(node, Leaf) and node.types == (int,)


def _sample(data: Any, base: dict[str, Any], fixed: Iterable[str] = ()) -> Sample | None:
    """The ``[sample]`` table, checked; bounds over a key in ``fixed`` (a key ``[set]`` or
    ``--set`` gives a value) are dropped, and a sample left without bounds is none."""
    fixed = set(fixed)
    if not isinstance(data, Mapping):
        raise ConfigError("'sample' must be a table")
    _unknown("sample.", data, SAMPLE_KEYS)
    method = data.get("method", "lhs")
    if method not in METHODS:
        raise ConfigError(f"'sample.method' = {method!r} is not one of: "
                          f"{', '.join(map(repr, METHODS))}")
    n = data.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"'sample.n' = {n!r} must be a whole number >= 1")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"'sample.seed' = {seed!r} must be a whole number >= 0")
    raw = data.get("bounds")
    if not isinstance(raw, Mapping) or not raw:
        raise ConfigError("'sample.bounds' must be a non-empty table of key = [low, high]")
    log = data.get("log", [])
    if not isinstance(log, list):
        raise ConfigError("'sample.log' must be a list of keys")
    log = [normalise_key(k) for k in log]
    bounds: dict[str, tuple[float, float]] = {}
    integer = []
    dropped = set()
    for key, b in flatten_keys(raw).items():
        path = _check_path(key, f"sample.bounds '{key}'")
        if path in fixed:  # the override wins (docs/design.md §11.5)
            dropped.add(path)
            continue
        where = f"'sample.bounds' '{path}' = {b!r}"
        if not (isinstance(b, list) and len(b) == 2 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in b)):
            raise ConfigError(f"{where} must be [low, high] (two finite numbers)")
        lo, hi = b
        if not lo < hi:
            raise ConfigError(f"{where}: low must be below high")
        if path in log and lo <= 0:
            raise ConfigError(f"{where}: a log-scaled bound must be > 0")
        is_int = _is_int_key(path) or (isinstance(lo, int) and isinstance(hi, int))
        if is_int and path in log:
            # Integer sampling would ignore the log scale without a word.
            hint = ("an integer key" if _is_int_key(path)
                    else "integer bounds; write them as floats, e.g. [1.0, 100.0]")
            raise ConfigError(f"{where}: 'sample.log' names it, but it is sampled as integers "
                              f"({hint}); log scaling is for real-valued keys")
        if is_int:
            integer.append(path)
        for end, value in (("low", lo), ("high", hi)):
            _check_value(base, path, int(value) if is_int else float(value),
                         f"{where}: its {end} end")
        bounds[path] = (lo, hi)
    log = [k for k in log if k not in dropped]
    for k in log:
        if k not in bounds:
            raise ConfigError(f"'sample.log' names '{k}', which has no bounds")
    if not bounds:
        return None
    return Sample(method, n, seed, bounds, tuple(log), tuple(integer))


def _check_value(base: dict[str, Any], path: str, value: Any, where: str) -> None:
    """Build a run of ``base`` with ``path = value``; a ConfigError names ``where``."""
    from experiments.scenario import check_config

    cfg = copy.deepcopy(base)
    try:
        set_dotted(cfg, path, value)
        check_keys(cfg)
        check_config(cfg)
    except ConfigError as exc:
        raise ConfigError(f"{where} is not valid: {exc}") from None


def _case(i: int, item: Any) -> tuple[dict[str, Any], str]:
    where = f"cases[{i}]"
    if not isinstance(item, Mapping):
        raise ConfigError(f"{where} must be a table of key = value")
    item = dict(item)
    label = item.pop("label", "")
    if not isinstance(label, str):
        raise ConfigError(f"{where}.label must be a string")
    case: dict[str, Any] = {}
    for key, value in flatten_keys(item).items():
        path = _check_path(key, where)
        case[path] = value
    if not case:
        raise ConfigError(f"{where} sets nothing")
    return case, label


def parse_sweep(data: Mapping[str, Any], base_dir: str | Path,
                overrides: Iterable[str] = ()) -> SweepSpec:
    """Parse and check a sweep spec (a table read from TOML in ``base_dir``)."""
    data = dict(data)
    is_spec = any(k in data for k in ("base", "axes", "sample", "cases"))
    if is_spec:
        _unknown("", data, SPEC_KEYS)
        raw_base = data.get("base", {})
        if isinstance(raw_base, str):
            path = Path(base_dir) / raw_base
            base_data = resolve_paths(load_toml(path), path.resolve().parent)
        elif isinstance(raw_base, Mapping):
            base_data = resolve_paths(raw_base, base_dir)
        else:
            raise ConfigError(f"'base' must be a file name or a table, got {raw_base!r}")
        name = data.get("name", "sweep")
        description = data.get("description", "")
    else:
        base_data = resolve_paths(data, base_dir)
        name = data.get("name", "sweep")
        description = ""
    base_data = dict(base_data)
    grid = base_data.pop("grid", {}) or {}
    if not isinstance(grid, Mapping):
        raise ConfigError("'grid' must be a table of key = [values]")
    check_keys(base_data)
    base = deep_merge(DEFAULTS, base_data)
    axes: list[tuple[str, list[Any]]] = []
    base_axes = set(flatten_keys(grid))  # axes from the base config's own grid
    for key, values in flatten_keys(grid).items():
        axes.append(_axis(len(axes), {"path": key, "values": values}))
    raw_axes = data.get("axes", []) if is_spec else []
    if not isinstance(raw_axes, list):
        raise ConfigError("'axes' must be a list of tables ([[axes]])")
    for item in raw_axes:
        key, values = _axis(len(axes), item)
        values = [resolve_value(key, v, base_dir) for v in values]  # files beside the spec
        if key in base_axes:  # the spec's own axis replaces the base config's grid over it
            base_axes.discard(key)
            axes = [(p, v) for p, v in axes if p != key]
        axes.append((key, values))
    raw_set = data.get("set", {}) if is_spec else {}
    if not isinstance(raw_set, Mapping):
        raise ConfigError("'set' must be a table of key = value")
    # Keys [set] and --set give a value: they win over the base, its grid, the spec's axes,
    # sampled bounds and cases (docs/design.md §11.5).
    fixed: set[str] = set()
    for key, value in flatten_keys(raw_set).items():
        _check_path(key, "set")
        base_axes.discard(key)
        axes = [(p, v) for p, v in axes if p != key]
        set_dotted(base, key, resolve_value(key, value, base_dir))
        fixed.add(key)
    for item in overrides:
        key, value = parse_override(item)
        base_axes.discard(key[5:] if key.startswith("grid.") else key)
        # A file named on the command line is taken from the current folder.
        if key.startswith("grid."):
            axes = [(p, v) for p, v in axes if p != key[5:]]
            grid_key, values = _axis(len(axes), {"path": key[5:], "values": value if isinstance(
                value, list) else [value]})
            axes.append((grid_key, [resolve_value(grid_key, v) for v in values]))
            fixed.discard(key[5:])  # the command line's axis replaces a value [set] gave
            continue
        set_dotted(base, key, resolve_value(key, value))
        keys = override_keys(key, value)  # a table value sets the keys it holds
        base_axes.difference_update(keys)
        axes = [(p, v) for p, v in axes if p != key and p not in keys]
        fixed.update(keys)
    check_keys(base)
    seen: set[str] = set()
    for p, _ in axes:
        if p in seen:
            raise ConfigError(f"'{p}' is swept by two axes")
        seen.add(p)
    cases, labels = [], []
    raw_cases = data.get("cases", []) if is_spec else []
    if not isinstance(raw_cases, list):
        raise ConfigError("'cases' must be a list of tables ([[cases]])")
    for i, item in enumerate(raw_cases):
        case, label = _case(i, item)
        cases.append({k: resolve_value(k, v, base_dir)  # files beside the spec
                      for k, v in case.items() if k not in fixed})  # an override wins
        labels.append(label)
    if cases:
        # A key every case sets replaces a base-config grid axis over it (the cases list its
        # values); a key only some cases set cannot also be swept.
        in_all = set.intersection(*(set(c) for c in cases))
        axes = [(p, v) for p, v in axes if not (p in base_axes and p in in_all)]
        seen = {p for p, _ in axes}
        for i, case in enumerate(cases):
            clash = sorted(set(case) & seen)
            if clash:
                raise ConfigError(f"cases[{i}] sets '{clash[0]}', which an axis sweeps")
    sample = _sample(data["sample"], base, fixed) if is_spec and "sample" in data else None
    if sample is not None:
        # A sampled key replaces a base-config grid axis over it, as a spec axis does.
        axes = [(p, v) for p, v in axes if not (p in base_axes and p in sample.bounds)]
        seen = {p for p, _ in axes}
        clash = sorted(set(sample.bounds) & (seen | {k for c in cases for k in c}))
        if clash:
            raise ConfigError(f"'sample.bounds' samples '{clash[0]}', which an axis or case sets")
    report = data.get("report", {}) if is_spec else {}
    if not isinstance(report, Mapping):
        raise ConfigError("'report' must be a table")
    _unknown("report.", report, REPORT_KEYS)
    report = dict(report)
    if "heatmap" in report:
        report["heatmap"] = _heatmap(report["heatmap"], axes, sample, cases)
    if "outcomes" in report:
        from experiments.outcomes import OutcomeBounds

        OutcomeBounds.from_table(report["outcomes"])  # bad bounds fail before any run
    return SweepSpec(str(name), base, axes, cases, labels, sample, dict(report), str(description))


def _heatmap(raw: Any, axes: Sequence[tuple[str, Sequence[Any]]], sample: Sample | None,
             cases: Sequence[Mapping[str, Any]]) -> list[str]:
    """The ``report.heatmap`` keys, checked: two different config values that the sweep varies
    (an axis, a sampled bound or a case sets them) and whose values are numbers."""
    if not (isinstance(raw, list) and len(raw) == 2 and all(isinstance(k, str) for k in raw)):
        raise ConfigError(f"'report.heatmap' must be a list of two different config keys, "
                          f"got {raw!r}")
    keys = [_check_path(k, "report.heatmap") for k in raw]
    if keys[0] == keys[1]:
        raise ConfigError(f"'report.heatmap' must be a list of two different config keys, "
                          f"got {raw!r}")
    for key in keys:
        values = [v for p, vs in axes if p == key for v in vs]
        values += [c[key] for c in cases if key in c]
        if not values and not (sample is not None and key in sample.bounds):
            raise ConfigError(f"'report.heatmap' names '{key}', which no axis, sampled bound "
                              f"or case of the sweep varies")
        bad = [v for v in values if isinstance(v, bool) or not isinstance(v, (int, float))]
        if bad:
            raise ConfigError(f"'report.heatmap' names '{key}', whose values are not all "
                              f"numbers: {bad[0]!r}")
    return keys


def load_sweep(path: str | Path, overrides: Iterable[str] = ()) -> SweepSpec:
    """Read and check a sweep spec (or a plain run config) from a TOML file."""
    p = Path(path)
    return parse_sweep(load_toml(p), p.resolve().parent, overrides)
