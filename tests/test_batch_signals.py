"""The batch under real signals, on the command line's default executor (a pool of 2 workers).

Each test starts ``slipctl run`` in its own process group, as a terminal would, and sends
SIGINT to the whole group (what Ctrl-C does). Runs are made slow or fatal by a
``sitecustomize`` module on the subprocess's path that wraps ``run_episode`` by seed (it is
imported by every Python process started from there, so it works whatever start method the
pool uses):

- seed 3: the worker calls ``os._exit(3)``; seed 4: the worker SIGKILLs itself;
- seeds >= 100: the run sleeps for two minutes, unless SLIPCTL_PROBE_FAST is set.

Timeouts below only catch a hang; a batch that waited for its running runs would need minutes.
"""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

PROBE = '''
import os, signal, time
import experiments.episode as _episode

_real = _episode.run_episode


def _probe(config):
    seed = config["seed"]
    if seed == 3:
        os._exit(3)
    if seed == 4:
        os.kill(os.getpid(), signal.SIGKILL)
    if seed >= 100 and not os.environ.get("SLIPCTL_PROBE_FAST"):
        time.sleep(120)
    return _real(config)


_episode.run_episode = _probe
'''

HANG_S = 60


@pytest.fixture
def probe(tmp_path):
    d = tmp_path / "probe"
    d.mkdir()
    (d / "sitecustomize.py").write_text(PROBE)
    return d


def start(probe, config, out, *, fast=False):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(probe), *filter(None, [os.environ.get("PYTHONPATH")])]))
    env.pop("SLIPCTL_PROBE_FAST", None)
    if fast:
        env["SLIPCTL_PROBE_FAST"] = "1"
    cmd = [sys.executable, "-m", "experiments.cli", "run", str(config), "--out", str(out),
           "--workers", "2"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def finished_runs(out: Path) -> int:
    runs = out / "runs"
    return len(list(runs.glob("*.json"))) if runs.exists() else 0


def wait_for_runs(proc, out, n):
    deadline = time.monotonic() + HANG_S
    while finished_runs(out) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "runs did not finish"
        time.sleep(0.05)


def group_gone(pgid):
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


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

    again = start(probe, config, out, fast=True)
    stdout, stderr = again.communicate(timeout=HANG_S)
    assert again.returncode == 0, stderr
    assert "skipping 2 of 8 runs already done" in stdout
    assert "8 of 8 runs ok" in stdout
    assert len(metrics(out)) == 8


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
