import os

from hypothesis import HealthCheck, settings

# Machines running the suite are small and noisy: no per-example deadline. CI is derandomised
# so that a red run can be reproduced.
settings.register_profile("default", deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", parent=settings.get_profile("default"), derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")
