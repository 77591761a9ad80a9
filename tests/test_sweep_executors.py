"""One sweep, four executors, the same results; a killed sweep resumes without rerunning.

The sweep is a small version of a 200-run study (cases × slopes × Latin-hypercube samples of
a gain and the seed, 16 short runs). It runs in this process, on a pool of 2 workers, on a
2-worker Dask LocalCluster started by ``--local-cluster 2`` and on a scheduler at an address
(a LocalCluster the test starts once for the module, as a user would start a cluster): the
metrics tables, the files and every time series must agree exactly, except the metrics that
time the computer (:func:`experiments.batch.is_wall_clock`).
"""

import json
import os
import signal

import numpy as np
import pandas as pd
import pytest
from probe_runs import HANG_S, finished_runs, start, wait_for_runs, write_probe

from experiments.batch import is_wall_clock
from experiments.cli import main
from experiments.storage import read_timeseries

SPEC = '''
name = "small study"
[base]
duration_s = 1.0
[[axes]]
path = "terrain.slope_deg"
values = [5.0, 10.0]
[sample]
method = "lhs"
n = 4
seed = 11
[sample.bounds]
"controller.gains.k1" = [1.0, 50.0]
seed = [0, 10000]
[[cases]]
label = "law"
"controller.kind" = "paper"
[[cases]]
label = "none"
"controller.kind" = "none"
'''


@pytest.fixture(scope="module")
def scheduler():
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    yield cluster.scheduler_address
    cluster.close()


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory, scheduler):
    root = tmp_path_factory.mktemp("sweeps")
    spec = root / "study.toml"
    spec.write_text(SPEC)
    outs = {}
    for name, flags in (("serial", ["--workers", "1"]), ("pool", ["--workers", "2"]),
                        ("scheduler", ["--scheduler", scheduler]),
                        ("local_cluster", ["--local-cluster", "2"])):
        out = root / name
        assert main(["sweep", str(spec), "--out", str(out), "--quiet", *flags]) == 0, name
        outs[name] = out
    return outs


def table(out):
    return pd.read_parquet(out / "metrics.parquet")


def test_the_sweep_has_every_run(sweeps):
    t = table(sweeps["serial"])
    assert len(t) == 16 and set(t["status"]) == {"ok"}
    assert list(t["case"][:8]) == ["law"] * 8 and list(t["case"][8:]) == ["none"] * 8
    assert t["seed"].nunique() == 4 and t["controller.gains.k1"].nunique() == 4
    spec = json.loads((sweeps["serial"] / "sweep.json").read_text())
    assert spec["sample"]["method"] == "lhs" and spec["name"] == "small study"


@pytest.mark.parametrize("executor", ["pool", "scheduler", "local_cluster"])
def test_every_executor_gives_the_same_metrics_and_files(sweeps, executor):
    ref, other = table(sweeps["serial"]), table(sweeps[executor])
    assert list(other.columns) == list(ref.columns)
    same = [c for c in ref.columns if not is_wall_clock(c) and not c.startswith("version.")]
    assert "rms_distance_m" in same and "energy_J" in same and "config.seed" in same
    pd.testing.assert_frame_equal(other[same], ref[same], check_exact=True)
    files = sorted(p.name for p in (sweeps["serial"] / "runs").iterdir())
    assert sorted(p.name for p in (sweeps[executor] / "runs").iterdir()) == files
    for name in files:
        if name.endswith(".parquet"):
            a = read_timeseries(sweeps["serial"] / "runs" / name)
            b = read_timeseries(sweeps[executor] / "runs" / name)
            assert a.keys() == b.keys()
            for k in a:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{name}: {k}")


def test_a_killed_sweep_resumes_without_rerunning_finished_runs(tmp_path):
    probe = write_probe(tmp_path / "probe")
    spec = tmp_path / "slow.toml"
    spec.write_text('[base]\nduration_s = 1.0\n[[axes]]\npath = "seed"\n'
                    'values = [1, 2, 100, 101, 102, 103]\n')
    out = tmp_path / "out"
    args = ["sweep", str(spec), "--out", str(out), "--workers", "2", "--quiet"]
    proc = start(probe, *args)
    wait_for_runs(proc, out, 2)
    os.killpg(proc.pid, signal.SIGKILL)  # no cleanup at all, not even the metrics table
    proc.wait(HANG_S)
    done = {p.name: p.read_bytes() for p in (out / "runs").glob("*.json")}
    assert len(done) == 2 and finished_runs(out) == 2

    again = start(probe, *args, fast=True)
    stdout, stderr = again.communicate(timeout=HANG_S)
    assert again.returncode == 0, stderr
    assert "skipping 2 of 6 runs already done" in stdout
    for name, content in done.items():  # the finished runs were not run again
        assert (out / "runs" / name).read_bytes() == content
    t = table(out)
    assert sorted(t["seed"]) == [1, 2, 100, 101, 102, 103] and set(t["status"]) == {"ok"}


class _DeadWorker:
    """A dead worker whose exit code shows up only after ``late`` reads, as when the pool's
    management thread reaps it first."""

    def __init__(self, late: int, code: int | None = -9) -> None:
        self.late, self.code, self.joins = late, code, 0

    def join(self, timeout=None):
        self.joins += 1

    @property
    def exitcode(self):
        if self.late > 0:
            self.late -= 1
            return None
        return self.code


def test_exit_code_of_a_worker_reaped_by_another_thread_is_awaited():
    from experiments.executors import _exit_code, _exit_text

    worker = _DeadWorker(late=3)
    assert _exit_text(_exit_code(worker)) == "killed by SIGKILL"
    assert worker.joins == 4


def test_exit_code_that_never_shows_up_is_unknown():
    from experiments.executors import _exit_code, _exit_text

    assert _exit_text(_exit_code(_DeadWorker(late=10**9), timeout_s=0.1)) == "exit code unknown"
    assert _exit_text(3) == "exit code 3"


@pytest.mark.parametrize("port", ["0", "65536", "x"])
def test_scheduler_ports_outside_1_to_65535_are_refused(port):
    from experiments.executors import _check_address
    from slipctl.errors import ConfigError

    _check_address("tcp://host:65535")
    with pytest.raises(ConfigError, match="port in 1-65535"):
        _check_address(f"tcp://host:{port}")


# --- the executors' own contract (experiments/executors.py, module docstring) ----------------


@pytest.fixture(params=["serial", "pool", "dask"])
def executor(request):
    """Each executor: this process, a pool of 2 workers, the module's Dask scheduler."""
    from experiments.executors import DaskExecutor, LocalPoolExecutor, SerialExecutor

    if request.param == "serial":
        ex = SerialExecutor()
    elif request.param == "pool":
        ex = LocalPoolExecutor(2)
    else:
        ex = DaskExecutor(request.getfixturevalue("scheduler"))
    yield ex
    ex.close()


def test_every_executor_reports_an_item_that_raises_as_failed_with_its_traceback(executor):
    # A batch stores what is reported: an item that raises must come back as a failure (its
    # traceback's last line names the error), neither lost nor reported as a result.
    import math
    import threading

    reported = []
    done = executor.run(math.sqrt, [("a", 4.0), ("b", -1.0), ("c", 9.0)],
                        lambda key, ok, value: reported.append((key, ok, value)),
                        threading.Event())
    assert done is True
    by_key = {key: (ok, value) for key, ok, value in reported}
    assert len(reported) == 3 and by_key["a"] == (True, 2.0) and by_key["c"] == (True, 3.0)
    ok, text = by_key["b"]
    assert ok is False and text.strip().splitlines()[-1] == "ValueError: math domain error"


def test_every_executor_stops_without_reporting_when_asked(executor):
    # A Ctrl-C sets the stop flag: run must give up (False, so the batch says interrupted)
    # rather than wait for the items and report them.
    import threading
    import time

    stop = threading.Event()
    stop.set()
    reported = []
    done = executor.run(time.sleep, [("a", 0.3), ("b", 0.3), ("c", 0.3)],
                        lambda *outcome: reported.append(outcome), stop)
    assert done is False and reported == []


def test_a_local_cluster_is_shut_down_on_close():
    # --local-cluster starts worker processes here; closing the executor must end them, or a
    # finished sweep leaves them running.
    import multiprocessing

    from experiments.executors import DaskExecutor

    before = set(multiprocessing.active_children())
    ex = DaskExecutor(local_workers=1)
    assert set(multiprocessing.active_children()) - before, "no worker process started"
    ex.close()
    assert set(multiprocessing.active_children()) - before == set()


@pytest.mark.parametrize("timeout_s", [0.0, -1.0, float("nan"), float("inf")])
def test_a_connect_timeout_that_is_no_length_of_time_is_refused(timeout_s):
    from experiments.executors import make_executor
    from slipctl.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^--connect-timeout .* s must be positive and finite$"):
        make_executor(scheduler="tcp://127.0.0.1:1", timeout_s=timeout_s)
