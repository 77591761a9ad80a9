"""Exit status and messages of the ``slipctl`` commands (docs/design.md §11.7).

0 when every run succeeded; 1 when some run failed, each named on stderr with its run id and
the last line of its traceback; 2 for a usage or configuration error, one line naming the key
or value, before any run; 130 after a Ctrl-C, with the finished runs kept and the same command
resuming. Scripts that drive sweeps rely on these codes, so each command is held to them.
"""

import csv
import json
import sys

import pytest

TWO_SEEDS = "duration_s = 1.0\n[grid]\nseed = [1, 2]\n"
#: The demo at its smallest: one slope, one seed, 1 s per run (six runs, one per case).
SMALL_DEMO = ["--set", "duration_s=1.0", "--set", "grid.seed=[1]", "--set",
              "terrain.slope_deg=7.5"]


@pytest.fixture
def two_runs(tmp_path):
    """A plain config of two short runs (seeds 1 and 2); ``run`` and ``sweep`` both take it."""
    p = tmp_path / "two.toml"
    p.write_text(TWO_SEEDS)
    return p


def batch(command, config, out, *flags):
    """The arguments of a batch command that runs in this process, without a progress bar."""
    args = [command] + ([config] if command != "demo" else [])
    return [*args, "--out", out, "--workers", "1", "--quiet", *flags]


def records(out):
    """The stored run records of an output folder, by seed and case label."""
    recs = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    return {(r["seed"], r["case"]): r for r in recs}


def no_runs_written(out):
    return not (out / "runs").exists() or not any((out / "runs").iterdir())


# --- failed runs: exit 1, each named -------------------------------------------------------


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_failed_run_exits_1_and_is_named_by_its_id(cli, two_runs, tmp_path, seed_2_crashes,
                                                     command):
    seed_2_crashes("the wheel came off")
    out = tmp_path / "out"
    rc, printed, err = cli(*batch(command, two_runs, out))
    assert rc == 1
    done = records(out)
    assert done[(1, "")]["status"] == "ok" and done[(2, "")]["status"] == "error"
    assert err == [f"run {done[(2, '')]['run_id']} failed: RuntimeError: the wheel came off"]
    assert "1 of 2 runs ok" in printed


def test_a_sweep_with_report_writes_it_and_still_exits_1(cli, two_runs, tmp_path,
                                                         seed_2_crashes):
    # The report is written for what finished; the failed run is named in it and on stderr,
    # and the exit status still says that a run failed.
    seed_2_crashes("the wheel came off")
    out = tmp_path / "out"
    rc, printed, err = cli(*batch("sweep", two_runs, out, "--report"))
    assert rc == 1
    failed = records(out)[(2, "")]["run_id"]
    assert err == [f"run {failed} failed: RuntimeError: the wheel came off"]
    assert f"report: {out / 'report.md'}" in printed.splitlines()
    assert f"- run `{failed}` failed: RuntimeError: the wheel came off" in (
        out / "report.md").read_text().splitlines()


def test_a_demo_with_a_failed_case_tabulates_the_others_and_exits_1(cli, tmp_path, crash_runs):
    crash_runs("the solver gave up", lambda config: config["controller"]["kind"] == "nmpc")
    out = tmp_path / "demo"
    rc, _, err = cli(*batch("demo", None, out, *SMALL_DEMO))
    assert rc == 1
    done = records(out)
    nmpc = sorted(r["run_id"] for r in done.values() if r["config"]["controller"]["kind"] == "nmpc")
    assert len(done) == 6 and len(nmpc) == 2
    assert sorted(err) == [f"run {run_id} failed: RuntimeError: the solver gave up"
                           for run_id in nmpc]
    with (out / "table2.csv").open() as fh:
        assert sorted(r["controller"] for r in csv.DictReader(fh)) == [
            "no control", "slip compensation", "slip compensation", "slip compensation"]
    assert (out / "table2.md").exists() and (out / "report.md").exists()


def test_a_demo_where_no_run_finishes_exits_1_without_tables(cli, tmp_path, crash_runs):
    crash_runs("the solver gave up", lambda config: True)
    out = tmp_path / "demo"
    rc, _, err = cli(*batch("demo", None, out, *SMALL_DEMO))
    assert rc == 1
    ids = sorted(r["run_id"] for r in records(out).values())
    assert len(ids) == 6
    assert err[0] == "no run finished: nothing to tabulate"
    assert sorted(err[1:]) == [f"run {i} failed: RuntimeError: the solver gave up" for i in ids]
    assert not (out / "table2.md").exists() and not (out / "table2.csv").exists()


# --- Ctrl-C: exit 130, finished runs kept, the same command resumes -------------------------


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_ctrl_c_exits_130_and_the_same_command_resumes(cli, two_runs, tmp_path, monkeypatch,
                                                       ctrl_c_on, command):
    ctrl_c_on(lambda config: config["seed"] == 2)
    out = tmp_path / "out"
    args = batch(command, two_runs, out)
    rc, printed, _ = cli(*args)
    assert rc == 130
    assert (f"interrupted: 1 of 2 runs done and kept in {out}; run the same command again to "
            f"resume") in printed.splitlines()
    assert "runs ok" not in printed
    assert [(seed, r["status"]) for (seed, _), r in records(out).items()] == [(1, "ok")]
    monkeypatch.undo()  # no Ctrl-C this time
    rc, printed, err = cli(*args)
    assert (rc, err) == (0, [])
    assert "skipping 1 of 2 runs already done" in printed and "2 of 2 runs ok" in printed


def test_ctrl_c_during_the_demo_exits_130_before_tabulating(cli, tmp_path, ctrl_c_on):
    # The cases run in the order of demo.toml: no control, the law on truth and on the
    # camera, then the NMPC on truth, which is interrupted.
    ctrl_c_on(lambda config: config["controller"]["kind"] == "nmpc")
    out = tmp_path / "demo"
    rc, printed, _ = cli(*batch("demo", None, out, *SMALL_DEMO))
    assert rc == 130
    assert (f"interrupted: 3 of 6 runs done and kept in {out}; run the same command again to "
            f"resume") in printed.splitlines()
    assert len(records(out)) == 3
    assert not (out / "table2.md").exists() and not (out / "report.md").exists()


def test_ctrl_c_before_any_run_exits_130(cli, two_runs, tmp_path, monkeypatch):
    import experiments.config

    def pressed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(experiments.config, "load_runs", pressed)
    rc, _, err = cli(*batch("run", two_runs, tmp_path / "out"))
    assert (rc, err) == (130, ["slipctl: interrupted"])


# --- usage and configuration errors: exit 2, one line, no run --------------------------------


@pytest.mark.parametrize("command", ["run", "sweep", "demo"])
@pytest.mark.parametrize(("setting", "expected"), [
    ("terrain.slop_deg=5", "slipctl: error: unknown key 'terrain.slop_deg' (did you mean "
                           "'slope_deg'?)"),
    ("terrain.slope_deg", "slipctl: error: --set expects key.path=value, got "
                          "'terrain.slope_deg'"),
    ("terrain..slope_deg=5", "slipctl: error: malformed key 'terrain..slope_deg'"),
    ("seed=-1", "slipctl: error: 'seed' = -1 is out of range: must be in [0, inf)"),
])
def test_a_bad_set_is_refused_by_every_batch_command(cli, two_runs, tmp_path, command, setting,
                                                     expected):
    out = tmp_path / "out"
    rc, _, err = cli(*batch(command, two_runs, out, "--set", setting))
    assert rc == 2 and len(err) == 1
    assert err[0].startswith(expected), err
    assert no_runs_written(out)


#: A scheduler address where nothing listens.
NOWHERE = ["--scheduler", "tcp://127.0.0.1:1"]
UNREACHABLE = [*NOWHERE, "--connect-timeout", "1"]


def test_a_bad_config_is_named_before_the_scheduler_is_contacted(cli, tmp_path):
    # Every run is built first, so the message is about the config, not about a cluster that
    # could not be reached (a value out of range is found by building the run, after the
    # file is read).
    p = tmp_path / "bad.toml"
    p.write_text("[rover]\nmass_kg = -1\n")
    rc, _, err = cli("sweep", p, "--out", tmp_path / "out", *UNREACHABLE)
    assert (rc, err) == (2, ["slipctl: error: 'rover': RoverParams.mass_kg = -1 is out of range: "
                             "must be in (0, inf)"])


def test_an_output_path_that_is_a_file_is_named_before_the_scheduler_is_contacted(
        cli, two_runs, tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("")
    rc, _, err = cli("sweep", two_runs, "--out", taken, *UNREACHABLE)
    assert (rc, err) == (2, [f"slipctl: error: output path {taken} is a file, not a folder"])


@pytest.mark.parametrize(("flags", "expected"), [
    ([*NOWHERE, "--local-cluster", "1"],
     "argument --local-cluster: not allowed with argument --scheduler"),
    (["--local-cluster", "0"], "argument --local-cluster: 0 must be at least 1"),
    # A time-out that is no length of time: Dask fails on it with a traceback (nan, inf, a
    # negative number) or gives up at once (0), after every run was validated.
    ([*NOWHERE, "--connect-timeout", "soon"],
     "argument --connect-timeout: 'soon' is not a number"),
    *[([*NOWHERE, "--connect-timeout", seconds],
       f"argument --connect-timeout: {seconds} s must be positive and finite")
      for seconds in ("0", "-1", "nan", "inf")],
])
def test_bad_executor_flags_are_usage_errors(cli, two_runs, tmp_path, flags, expected):
    out = tmp_path / "out"
    rc, _, err = cli("sweep", two_runs, "--out", out, "--quiet", *flags)
    assert rc == 2 and err[-1] == f"slipctl sweep: error: {expected}"
    assert no_runs_written(out)


def test_a_missing_extra_is_named_with_how_to_install_it(cli, two_runs, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if pandas were not installed
    out = tmp_path / "out"
    rc, _, err = cli(*batch("run", two_runs, out))
    assert rc == 2 and len(err) == 1
    assert err[0].startswith("slipctl: error: ") and "pandas" in err[0]
    assert err[0].endswith(" Install the experiment tools with pip install "
                           "'slipctl[experiments]'.")
    assert no_runs_written(out)


def test_a_missing_module_of_no_extra_gets_no_install_hint(cli, two_runs, tmp_path,
                                                           monkeypatch):
    import experiments.config

    def broken(*args, **kwargs):
        raise ModuleNotFoundError("No module named 'cv3'", name="cv3")

    monkeypatch.setattr(experiments.config, "load_runs", broken)
    rc, _, err = cli(*batch("run", two_runs, tmp_path / "out"))
    assert (rc, err) == (2, ["slipctl: error: No module named 'cv3'."])


@pytest.mark.parametrize("command", ["ros-node", "ros-sim"])
def test_a_ros_command_with_an_unknown_parameter_exits_2(cli, tmp_path, command):
    pytest.importorskip("rclpy")
    one_run = tmp_path / "one.toml"
    one_run.write_text("duration_s = 1.0\n")
    args = [command] + ([one_run] if command == "ros-sim" else [])  # ros-sim takes a run config
    rc, _, err = cli(*args, "--set", "ros.nope=1")
    assert rc == 2 and len(err) == 1
    assert err[0].startswith("slipctl: error: unknown key 'ros.nope'")


def test_a_ctrl_c_in_a_ros_command_exits_130(cli, monkeypatch):
    pytest.importorskip("rclpy")
    import slipctl_ros.node

    def pressed(argv):
        raise KeyboardInterrupt

    monkeypatch.setattr(slipctl_ros.node, "run", pressed)
    rc, _, err = cli("ros-node")
    assert (rc, err) == (130, ["slipctl: interrupted"])


# --- the executor ------------------------------------------------------------------------


class CountedExecutor:
    """The in-process executor, counting how often it is closed; ``fail`` makes ``run`` raise
    as an executor does when it loses its cluster."""

    name, workers = "counted", 1

    def __init__(self, fail=False):
        from experiments.executors import SerialExecutor

        self.inner, self.fail, self.closed = SerialExecutor(), fail, 0

    def run(self, fn, items, on_done, stop):
        if self.fail:
            raise RuntimeError("lost the cluster")
        return self.inner.run(fn, items, on_done, stop)

    def close(self):
        self.closed += 1


@pytest.mark.parametrize("fail", [False, True])
def test_the_executor_is_closed_after_the_batch_even_when_it_fails(cli, two_runs, tmp_path,
                                                                   monkeypatch, fail):
    # A LocalCluster started by --local-cluster lives until it is closed: it must be, whatever
    # happens to the batch.
    import experiments.executors

    ex = CountedExecutor(fail)
    monkeypatch.setattr(experiments.executors, "make_executor", lambda *a, **k: ex)
    if fail:
        with pytest.raises(RuntimeError, match="lost the cluster"):
            cli(*batch("sweep", two_runs, tmp_path / "out"))
    else:
        assert cli(*batch("sweep", two_runs, tmp_path / "out"))[0] == 0
    assert ex.closed == 1
