"""The ``slipctl`` command line: ``demo``, ``run``, ``sweep``, ``report``, ``imprint``, and the
ROS 2 commands ``ros-node``, ``ros-sim``, ``ros-play`` (optional extra ``ros``).

Exit status: 0 when every run succeeded, 1 when some run failed (each named with the last
line of its traceback), 2 for a usage or configuration error (one line, before any run),
130 after a Ctrl-C (finished runs are kept; the same command resumes).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from slipctl.errors import SlipctlError

EXIT_INTERRUPTED = 130
#: Modules of the ``experiments`` extra: a missing one means the extra is not installed.
EXTRAS = ("pandas", "pyarrow", "dask", "distributed", "tqdm")


class _Progress:
    """A tqdm bar (runs done, failures, ETA) on a terminal; nothing when quiet or piped."""

    def __init__(self, desc: str, quiet: bool = False) -> None:
        self.desc, self.quiet = desc, quiet
        self.bar: Any = None

    def __call__(self, done: int, total: int, failed: int = 0) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=self.desc, unit="run", file=sys.stderr,
                            initial=done, disable=self.quiet or not sys.stderr.isatty())
        self.bar.n = done
        self.bar.set_postfix(failed=failed, refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def packaged_config(name: str) -> Path:
    """Path of a configuration shipped in ``experiments/configs``."""
    return Path(str(resources.files("experiments") / "configs" / name))


def _default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be at least 1")
    return n


def _positive_seconds(text: str) -> float:
    try:
        s = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(s) and s > 0):
        raise argparse.ArgumentTypeError(f"{text} s must be positive and finite")
    return s


def _execute(specs: Sequence[Any], args: argparse.Namespace, desc: str,
             before_run: Callable[[Path], None] | None = None) -> Any:
    """Run a batch as the command line asks (prints how many runs are skipped).

    Every run is validated before the executor is started (so a bad config fails fast even
    with a cluster named), then ``before_run(out_dir)`` is called.
    """
    from experiments.batch import leave_on_sigint, prepare_batch, prepare_out_dir, run_batch
    from experiments.executors import make_executor

    batch = prepare_batch(specs)
    out = prepare_out_dir(args.out)
    ex = make_executor(args.workers, scheduler=getattr(args, "scheduler", None),
                       local_cluster=getattr(args, "local_cluster", None),
                       timeout_s=getattr(args, "connect_timeout", 10.0))
    bar = _Progress(desc, quiet=getattr(args, "quiet", False))
    try:
        if before_run is not None:
            before_run(out)
        if getattr(args, "scheduler", None) or getattr(args, "local_cluster", None):
            print(f"running on Dask at {getattr(ex, 'address', '?')} "
                  f"({ex.workers} workers)", flush=True)
        result = run_batch(batch, out, executor=ex, resume=not args.no_resume,
                           progress=bar, log=lambda line: print(line, flush=True))
    finally:
        bar.close()
        with leave_on_sigint():  # a Ctrl-C while a cluster shuts down leaves at once
            ex.close()
    return result


def _interrupted(result: Any) -> int:
    print(f"interrupted: {result.done} of {result.total} runs done and kept in "
          f"{result.out_dir}; run the same command again to resume", flush=True)
    return EXIT_INTERRUPTED


def cmd_run(args: argparse.Namespace) -> int:
    from experiments.config import load_runs

    result = _execute(load_runs(args.config, args.set), args, "runs")
    if result.interrupted:
        return _interrupted(result)
    print(f"{result.done - len(result.failed)} of {result.total} runs ok; metrics in "
          f"{result.out_dir / 'metrics.csv'}")
    return _report_failures(result.failed)


def cmd_demo(args: argparse.Namespace) -> int:
    import json

    from experiments.report import (
        camera_comparison_markdown,
        camera_comparison_rows,
        comparison_markdown,
        comparison_rows,
        extra_keys,
        load_results,
        run_table_columns,
        run_table_rows,
        write_report,
    )
    from experiments.storage import atomic_write_text, write_csv
    from experiments.sweep import load_sweep

    out = Path(args.out)
    spec = load_sweep(packaged_config("demo.toml"), args.set)
    specs = spec.runs()
    slopes = sorted({s.config["terrain"]["slope_deg"] for s in specs})
    seeds = sorted({s.config["seed"] for s in specs})

    def keep_spec(folder: Path) -> None:
        atomic_write_text(folder / "sweep.json", json.dumps(spec.describe(), indent=2,
                                                            default=str))
        print(f"Reproducing [I Table II]: {len(specs)} runs ({'; '.join(spec.labels)}; slopes "
              f"{', '.join(f'{x:g}' for x in slopes)} deg; seeds "
              f"{', '.join(map(str, seeds))}) into {folder}/", flush=True)

    result = _execute(specs, args, "demo", before_run=keep_spec)
    if result.interrupted:
        return _interrupted(result)
    if not any(r["status"] == "ok" for r in result.records):
        print("no run finished: nothing to tabulate", file=sys.stderr)
        return _report_failures(result.failed) or 1
    report = write_report(out)
    # The varied keys that tell runs apart beyond controller, estimator and plant are columns
    # of both tables, as in report.md (none for the demo as shipped).
    res = load_results(out)
    extra = extra_keys(res)
    md = comparison_markdown(comparison_rows(res), extra)
    atomic_write_text(out / "table2.md", md)
    write_csv(out / "table2.csv", run_table_rows(result.records, extra),
              first=run_table_columns(extra))
    print()
    print(md)
    written = [str(out / "table2.md")]
    camera = camera_comparison_rows(res)
    if camera:
        # [I Table II] is what [I]'s camera measured: the same errors read off this camera.
        camera_md = camera_comparison_markdown(camera, extra)
        atomic_write_text(out / "table2_camera.md", camera_md)
        written.append(str(out / "table2_camera.md"))
        print("The runs the overhead camera measured, each error true and as the camera "
              "measured it, as [I]'s test bed measured its errors:")
        print()
        print(camera_md)
    print(f"Wrote {report} (with its figures), {', '.join(written)}, {out / 'table2.csv'} "
          f"(one row per run), {out / 'metrics.csv'} and one time series per run in "
          f"{out / 'runs'}/")
    return _report_failures(result.failed)


def cmd_sweep(args: argparse.Namespace) -> int:
    import json

    from experiments.storage import atomic_write_text
    from experiments.sweep import load_sweep

    spec = load_sweep(args.spec, args.set)
    specs = spec.runs()

    def keep_spec(out: Path) -> None:
        atomic_write_text(out / "sweep.json", json.dumps(spec.describe(), indent=2, default=str))

    result = _execute(specs, args, spec.name, before_run=keep_spec)
    if result.interrupted:
        return _interrupted(result)
    print(f"{result.done - len(result.failed)} of {result.total} runs ok; metrics in "
          f"{result.out_dir / 'metrics.csv'} and metrics.parquet")
    if args.report:
        from experiments.report import write_report

        print(f"report: {write_report(result.out_dir)}")
    else:
        print(f"tables and plots: slipctl report {result.out_dir}")
    return _report_failures(result.failed)


def cmd_report(args: argparse.Namespace) -> int:
    from experiments.report import write_report

    md = write_report(Path(args.dir))
    print(f"wrote {md} and its figures in {md.parent}")
    return 0


def cmd_rescore(args: argparse.Namespace) -> int:
    from experiments.rescore import rescore_dir

    res = rescore_dir(Path(args.dir))
    changed = ", ".join(f"{k} ({n})" for k, n in sorted(res.changed.items())) or "none"
    print(f"rescored {res.rescored} runs in {args.dir}; metrics changed (in how many runs): "
          f"{changed}")
    if res.kept:
        print(f"kept {len(res.kept)} runs as they were (failed, or no time series): "
              f"{', '.join(res.kept)}")
    print(f"metrics in {Path(args.dir) / 'metrics.csv'} and metrics.parquet; "
          f"tables and plots: slipctl report {args.dir}")
    return 0


def _report_failures(failed: list[dict]) -> int:
    """Name each failed run with the last line of its traceback; exit status 1 if any."""
    for rec in failed:
        last = rec.get("traceback", "").strip().splitlines()[-1:] or ["?"]
        print(f"run {rec['run_id']} failed: {last[0]}", file=sys.stderr)
    return 1 if failed else 0


def _version() -> str:
    from importlib import metadata

    try:
        version = metadata.version("slipctl")
    except metadata.PackageNotFoundError:
        version = "(not installed)"
    return f"slipctl {version}"


# ROS 2 sub-commands: they live in the optional package slipctl_ros (extra "ros") and parse
# their own arguments; loaded only when run, so that everything else works without ROS.
ROS_COMMANDS = {
    "ros-node": ("node", "run the estimator and controller as a ROS 2 node on a rover's topics"),
    "ros-sim": ("sim_bridge", "run the simulator on the node's ROS 2 topics (lockstep or real "
                              "time, optionally recorded)"),
    "ros-play": ("bag", "play a recorded rosbag2 into a node"),
}


def run_ros_command(name: str, argv: Sequence[str]) -> int:
    import importlib

    try:
        module = importlib.import_module(f"slipctl_ros.{ROS_COMMANDS[name][0]}")
    except ImportError as exc:
        from slipctl_ros import ROS_MISSING

        print(f"slipctl: error: {ROS_MISSING} ({exc})", file=sys.stderr)
        return 2
    try:
        return int(module.run(list(argv)))
    except SlipctlError as exc:
        print(f"slipctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nslipctl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="slipctl",
        description="Slip-compensated path following for planetary rovers: run experiments.")
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                        help="override a config value (TOML syntax, e.g. terrain.slope_deg=7.5 or "
                             "'grid.seed=[1,2,3]'; quote keys holding dots: "
                             "'grid.\"terrain.slope_deg\"=[5,10]'); may be repeated")
        sp.add_argument("--workers", type=_positive_int, default=_default_workers(),
                        help="worker processes, at least 1 (default: %(default)s)")
        sp.add_argument("--no-resume", action="store_true",
                        help="rerun runs whose results already exist in the output directory")
        sp.add_argument("--quiet", action="store_true", help="no progress bar")

    d = sub.add_parser("demo", help="reproduce [I Table II] for every controller and estimator",
                       description="The main job: the paper's side-slope scenario (straight "
                                   "1.07 m path, slopes 5, 7.5, 10 deg, ten seeds) with no "
                                   "control, the paper's law fed by true slip, by the "
                                   "paper's camera and by the slip EKF, and the NMPC fed by "
                                   "true slip and by the EKF (experiments/configs/demo.toml)."
                                   " Prints a Table II-style table keyed by controller, "
                                   "estimator and plant and writes report.md with its figures, "
                                   "table2.md and table2.csv.")
    d.add_argument("--out", default="results/demo", help="output directory (default: %(default)s)")
    common(d)
    d.set_defaults(func=cmd_demo)

    r = sub.add_parser("run", help="run the runs of a TOML config",
                       description="Run every run of a TOML config (its [grid] expands to the "
                                   "cartesian product) and write DIR/metrics.csv and one time "
                                   "series per run in DIR/runs/.")
    r.add_argument("config", help="TOML config file")
    r.add_argument("--out", required=True, help="output directory")
    common(r)
    r.set_defaults(func=cmd_run)

    sw = sub.add_parser("sweep", help="run a sweep spec: axes, samples, cases",
                        description="Run every run of a sweep spec (a base config with [[axes]] "
                                    "crossed, [sample] points drawn by random or Latin-hypercube "
                                    "sampling, explicit [[cases]]; or a plain config with a "
                                    "[grid]) on a local process pool or a Dask cluster, and "
                                    "write DIR/metrics.csv, DIR/metrics.parquet and one time "
                                    "series per run in DIR/runs/. Rerunning resumes.")
    sw.add_argument("spec", help="sweep spec (TOML)")
    sw.add_argument("--out", required=True, help="output directory")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="run on the Dask scheduler at this address")
    where.add_argument("--local-cluster", type=_positive_int, metavar="N",
                       help="start a Dask LocalCluster of N single-threaded workers and run on it")
    sw.add_argument("--connect-timeout", type=_positive_seconds, default=10.0, metavar="SECONDS",
                    help="how long to try to reach the scheduler (default: %(default)s)")
    sw.add_argument("--report", action="store_true", help="write the report when done")
    common(sw)
    sw.set_defaults(func=cmd_sweep)

    rp = sub.add_parser("report", help="tables and plots of a results folder",
                        description="Write DIR/report.md with PNG figures: a Table II-style "
                                    "comparison (controller, estimator, plant × slope, mean ± "
                                    "std over seeds), motion traces, error and slip time series, "
                                    "estimate against truth, gain-sweep heatmaps with the "
                                    "linear stability map of the paper's law beside them.")
    rp.add_argument("dir", help="a folder written by slipctl run, sweep or demo")
    rp.set_defaults(func=cmd_report)

    rs = sub.add_parser("rescore", help="recompute the metrics of stored runs",
                        description="Recompute every metric that a run's time series "
                                    "determines (distance, orientation, estimate errors, NEES, "
                                    "slip summaries, energy) from the time series stored in "
                                    "DIR, with the installed code, keep the others (step "
                                    "times, fallbacks, rejections, how the run ended), and "
                                    "write the records and the metrics table again. Nothing "
                                    "is run.")
    rs.add_argument("dir", help="a folder written by slipctl run, sweep or demo")
    rs.set_defaults(func=cmd_rescore)

    from experiments import imprint_inspect

    i = sub.add_parser("imprint", help="render a wheel-track image and read slip from it",
                       description="Render the track of a lugged wheel at a given slip and side "
                                   "slip, run the trace-imprint pipeline on it, print truth and "
                                   "estimate and save every stage as PNG (like [T Fig. 15]).")
    imprint_inspect.add_arguments(i)
    i.set_defaults(func=imprint_inspect.run)
    for name, (_, summary) in ROS_COMMANDS.items():
        sub.add_parser(name, help=summary + f" (see slipctl {name} --help)", add_help=False)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    if args_in and args_in[0] in ROS_COMMANDS:
        return run_ros_command(args_in[0], args_in[1:])
    parser = build_parser()
    args = parser.parse_args(args_in)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return int(func(args))
    except SlipctlError as exc:
        print(f"slipctl: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        missing = (exc.name or "").split(".")[0]
        hint = (" Install the experiment tools with pip install 'slipctl[experiments]'."
                if missing in EXTRAS else "")
        print(f"slipctl: error: {exc}.{hint}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nslipctl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
