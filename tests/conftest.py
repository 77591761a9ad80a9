import os
import signal
import time

import pytest
from hypothesis import HealthCheck, settings

# Machines running the suite are small and noisy: no per-example deadline. CI is derandomised
# so that a red run can be reproduced, with the default budget of examples per test (tests of
# slow targets take a fraction of it). To search far longer by hand (minutes):
#   HYPOTHESIS_PROFILE=thorough python -m pytest tests/test_properties.py
settings.register_profile("default", deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", parent=settings.get_profile("default"), derandomize=True)
settings.register_profile("thorough", parent=settings.get_profile("default"), max_examples=2000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if os.environ.get("CI")
                                                               else "default"))

# A suite started in the background by a non-interactive shell (`make test &`, nohup, some CI
# runners) inherits SIGINT ignored, and the batch runner deliberately leaves an ignored SIGINT
# alone (docs/design.md §11.4): the Ctrl-C tests would then test the launcher, not the code. Run
# them as from a terminal: a Python handler here, which the processes they start reset to the
# default on exec.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def cli(capsys):
    """Run one ``slipctl`` command in this process: call the fixture's value with the
    arguments; it returns the exit status (argparse's usage errors included), what the command
    printed on stdout and its non-blank stderr lines."""
    from experiments.cli import main

    def run(*argv):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse
            rc = exc.code
        out, err = capsys.readouterr()
        return rc, out, [line for line in err.splitlines() if line.strip()]

    return run


@pytest.fixture
def run_hook(monkeypatch):
    """Call ``hook(config)`` at the start of every in-process run whose configuration satisfies
    ``when(config)``: call the fixture's value with ``when`` and ``hook``. A hook that raises
    makes the run fail; the other runs run as usual."""
    import experiments.episode

    real = experiments.episode.run_episode

    def install(when, hook):
        def hooked_run(config):
            if when(config):
                hook(config)
            return real(config)

        monkeypatch.setattr(experiments.episode, "run_episode", hooked_run)

    return install


@pytest.fixture
def crash_runs(run_hook):
    """Make every in-process run whose configuration satisfies ``when(config)`` raise
    ``RuntimeError(message)``: call the fixture's value with the message and ``when``."""

    def install(message, when):
        def crash(config):
            raise RuntimeError(message)

        run_hook(when, crash)

    return install


@pytest.fixture
def seed_2_crashes(crash_runs):
    """Make every in-process run of seed 2 raise ``RuntimeError(message)``: call the fixture's
    value with the message. The other seeds run as usual."""
    return lambda message: crash_runs(message, lambda config: config["seed"] == 2)


@pytest.fixture
def ctrl_c_on(run_hook):
    """Press Ctrl-C in every in-process run whose configuration satisfies ``when(config)``:
    the run sends SIGINT to this process and waits until the batch's handler interrupts it."""

    def press(config):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)  # the handler interrupts this sleep

    return lambda when: run_hook(when, press)
