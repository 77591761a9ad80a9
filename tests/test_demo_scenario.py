"""The paper's scenario: the slip-compensation law beats no control on every slope of the demo."""

import pytest

from experiments.cli import packaged_config
from experiments.config import load_runs
from experiments.episode import run_episode


@pytest.mark.parametrize("slope", [5.0, 7.5, 10.0])
def test_paper_law_has_lower_rms_distance_error_than_no_control(slope):
    specs = load_runs(packaged_config("table2.toml"), [f"terrain.slope_deg={slope}", "seed=1"])
    by = {s.config["controller"]["kind"]: run_episode(s.config).metrics for s in specs}
    assert by["paper"]["rms_distance_m"] < by["none"]["rms_distance_m"]
    assert by["paper"]["path_completed"] == 1.0
    # No control drifts downhill by several percent of the path.
    assert by["none"]["rms_distance_pct"] > 2.0


def test_energy_proxy_sums_wheel_power():
    specs = load_runs(packaged_config("table2.toml"), ["terrain.slope_deg=5.0", "seed=1",
                                                       "controller.kind='none'", "duration_s=5.0"])
    res = run_episode(specs[0].config)
    ts = res.timeseries
    by_hand = sum(abs(ts[f"torque{w}_Nm"][k] * ts[f"omega{w}_radps"][k]) * 0.1
                  for w in (1, 2, 3, 4) for k in range(1, len(ts["t_s"])))
    assert res.metrics["energy_J"] > 0
    assert abs(res.metrics["energy_J"] - by_hand) < 1e-9 * by_hand
