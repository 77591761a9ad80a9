"""Helpers for tests that run ``slipctl`` in a subprocess with slow or fatal runs.

:data:`PROBE` is written as ``sitecustomize.py`` into a folder put first on the subprocess's
``PYTHONPATH``; every Python process started from there (the command and its worker processes,
whatever start method the pool uses) then wraps ``run_episode`` by seed:

- seed 3: the worker calls ``os._exit(3)``; seed 4: the worker SIGKILLs itself;
- seeds >= 100: the run sleeps for two minutes, unless SLIPCTL_PROBE_FAST is set.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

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

#: Longest wait for anything in these tests: only a hang gets near it.
HANG_S = 60


def write_probe(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sitecustomize.py").write_text(PROBE)
    return folder


def start(probe: Path, *args: str, fast: bool = False) -> subprocess.Popen:
    """``python -m experiments.cli ARGS`` in its own process group, with the probe."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(probe), *filter(None, [os.environ.get("PYTHONPATH")])]))
    # Temporary files of the batch (its executor's marks of started runs) go beside the probe,
    # inside the test's own directory: a batch killed with SIGKILL cannot remove them.
    env["TMPDIR"] = str(probe.parent)
    env.pop("SLIPCTL_PROBE_FAST", None)
    if fast:
        env["SLIPCTL_PROBE_FAST"] = "1"
    return subprocess.Popen([sys.executable, "-m", "experiments.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def finished_runs(out: Path) -> int:
    runs = out / "runs"
    return len(list(runs.glob("*.json"))) if runs.exists() else 0


def wait_for_runs(proc: subprocess.Popen, out: Path, n: int) -> None:
    deadline = time.monotonic() + HANG_S
    while finished_runs(out) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "runs did not finish"
        time.sleep(0.05)


def group_gone(pgid: int) -> bool:
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False
