import os
import signal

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
def seed_2_crashes(monkeypatch):
    """Make every in-process run of seed 2 raise ``RuntimeError(message)``: call the fixture's
    value with the message. The other seeds run as usual."""
    import experiments.episode

    real = experiments.episode.run_episode

    def install(message):
        def crash_on_seed_2(config):
            if config["seed"] == 2:
                raise RuntimeError(message)
            return real(config)

        monkeypatch.setattr(experiments.episode, "run_episode", crash_on_seed_2)

    return install
