"""The batch under real signals, on the command line's default executor (a pool of 2 workers).

Each test starts ``slipctl run`` in its own process group, as a terminal would, and sends
SIGINT to the whole group (what Ctrl-C does). Runs are made slow or fatal by seed
(``probe_runs``). Timeouts only catch a hang; a batch that waited for its running runs would
need minutes.
"""

import csv
import os
import signal
import time

import pytest
from probe_runs import HANG_S, finished_runs, group_gone, wait_for_runs, write_probe
from probe_runs import start as start_cli


@pytest.fixture
def probe(tmp_path):
    return write_probe(tmp_path / "probe")


def start(probe, config, out, *, fast=False):
    return start_cli(probe, "run", str(config), "--out", str(out), "--workers", "2", fast=fast)


def metrics(out):
    with (out / "metrics.csv").open() as fh:
        return list(csv.DictReader(fh))


def write_config(tmp_path, seeds):
    p = tmp_path / "batch.toml"
    p.write_text(f"duration_s = 1.0\n[grid]\nseed = {seeds}\n")
    return p


def test_first_ctrl_c_keeps_finished_runs_and_the_same_command_resumes(tmp_path, probe):
    config = write_config(tmp_path, [1, 2, 100, 101, 102, 103, 104, 105])
    out = tmp_path / "out"
    proc = start(probe, config, out)
    wait_for_runs(proc, out, 2)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 130
    assert "Traceback" not in stderr
    lines = [line for line in stdout.splitlines() if line.startswith("interrupted")]
    assert lines == [f"interrupted: 2 of 8 runs done and kept in {out}; run the same command "
                     f"again to resume"]
    assert group_gone(proc.pid), "worker processes left behind"
    done = metrics(out)
    assert sorted(r["seed"] for r in done) == ["1", "2"] and {r["status"] for r in done} == {"ok"}
    assert finished_runs(out) == 2
    # The executor's marks of started runs are removed on an interrupt as on success.
    assert not list(tmp_path.glob("slipctl-started-*"))

    again = start(probe, config, out, fast=True)
    stdout, stderr = again.communicate(timeout=HANG_S)
    assert again.returncode == 0, stderr
    assert "skipping 2 of 8 runs already done" in stdout
    assert "8 of 8 runs ok" in stdout
    assert len(metrics(out)) == 8
    assert not list(tmp_path.glob("slipctl-started-*"))


def test_a_second_ctrl_c_never_hangs(tmp_path, probe):
    config = write_config(tmp_path, [1, 100, 101, 102])
    out = tmp_path / "out"
    proc = start(probe, config, out)
    wait_for_runs(proc, out, 1)
    os.killpg(proc.pid, signal.SIGINT)
    time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 130
    assert "Traceback" not in stderr
    assert group_gone(proc.pid)
    assert finished_runs(out) == 1


def test_a_worker_that_dies_fails_its_run_and_the_rest_go_on(tmp_path, probe):
    config = write_config(tmp_path, [1, 2, 3, 4, 5, 6, 7])
    out = tmp_path / "out"
    proc = start(probe, config, out)
    stdout, stderr = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 1, stderr
    by_seed = {r["seed"]: r for r in metrics(out)}
    assert sorted(by_seed) == ["1", "2", "3", "4", "5", "6", "7"]
    assert {s for s, r in by_seed.items() if r["status"] == "ok"} == {"1", "2", "5", "6", "7"}
    assert by_seed["3"]["error"] == "the worker process running this run died (exit code 3)"
    assert by_seed["4"]["error"] == "the worker process running this run died (killed by SIGKILL)"
    assert "5 of 7 runs ok" in stdout
    assert stderr.count("failed: the worker process running this run died") == 2


def test_ctrl_c_in_this_process_keeps_finished_runs_and_restores_the_handler(tmp_path,
                                                                              ctrl_c_on):
    # --workers 1 runs here: a SIGINT during the third run interrupts it; the two before are
    # kept, the handler a caller had is back afterwards (a library must not leave its own).
    from experiments.batch import run_batch
    from experiments.config import expand

    ctrl_c_on(lambda config: config["seed"] == 3)
    before = signal.getsignal(signal.SIGINT)
    result = run_batch(expand({"duration_s": 1.0, "grid": {"seed": [1, 2, 3, 4]}}), tmp_path)
    assert result.interrupted and result.done == 2
    assert signal.getsignal(signal.SIGINT) is before
    assert [r["seed"] for r in metrics(tmp_path)] == ["1", "2"]
