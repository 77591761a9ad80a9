"""``controller.kind = "nmpc"`` through the configuration and an episode."""

from __future__ import annotations

import pytest

from experiments.config import expand
from experiments.episode import run_episode
from experiments.scenario import build_controller, build_nmpc_options, build_scenario
from slipctl.controllers import NMPCController
from slipctl.errors import ConfigError


def test_nmpc_options_from_the_config() -> None:
    cfg = expand({"controller": {"kind": "nmpc",
                                 "nmpc": {"solver": "ipopt", "horizon": 12,
                                          "weights": {"lateral": 5.0},
                                          "fallback_gains": {"k1": 3.0}},
                                 "gains": {"k2": 1.5}},
                  "control_period_s": 0.4})[0].config
    opts = build_nmpc_options(cfg)
    assert (opts.solver, opts.horizon, opts.dt_s) == ("ipopt", 12, 0.4)
    assert opts.weights.lateral == 5.0
    assert opts.fallback_gains.k1 == 3.0 and opts.fallback_gains.k2 == 1.5
    assert opts.fallback_slip_angles == "per_wheel"  # the paper's law unless asked otherwise
    assert opts.suboptimal_tol == 0.0  # a solve at its iteration limit falls back by default
    tol = expand({"controller": {"kind": "nmpc", "nmpc": {"suboptimal_tol": 1e-3}}})[0].config
    assert build_nmpc_options(tol).suboptimal_tol == 1e-3
    assert isinstance(build_controller(build_scenario(cfg)), NMPCController)


@pytest.mark.parametrize("bad, match", [
    ({"solver": "snopt"}, "solver"),
    ({"horizon": 1}, "horizon"),
    ({"weights": {"lateral": -1.0}}, "lateral"),
    ({"wheel_rate_cap": "yes"}, "wheel_rate_cap"),
    ({"slow_on_slip": 1}, "slow_on_slip"),
    ({"fallback_slip_angles": "per_axle"}, "fallback_slip_angles"),
    ({"suboptimal_tol": -1e-3}, "suboptimal_tol"),
])
def test_bad_nmpc_options_are_named(bad: dict, match: str) -> None:
    cfg = expand({"controller": {"kind": "nmpc", "nmpc": bad}})[0].config
    with pytest.raises(ConfigError, match=match):
        build_nmpc_options(cfg)


def test_unknown_nmpc_key_is_rejected() -> None:
    with pytest.raises(ConfigError, match="horizn"):
        expand({"controller": {"nmpc": {"horizn": 10}}})


def test_nmpc_episode_reports_solve_times() -> None:
    # No time budget: a loaded machine must not turn solves into fallbacks here.
    cfg = expand({"controller": {"kind": "nmpc", "nmpc": {"time_budget_s": 60.0}},
                  "terrain": {"slope_deg": 7.5}, "duration_s": 6.0, "seed": 2})[0].config
    m = run_episode(cfg).metrics
    assert m["fallback_frac"] == 0.0
    assert 0.0 < m["solve_time_median_ms"] <= m["solve_time_p99_ms"]
    assert m["rms_distance_m"] < 0.01


@pytest.mark.parametrize("key", ["omega_max_radps", "steer_rate_limit_radps"])
def test_nmpc_limits_above_the_rovers_are_refused_before_the_run(key: str) -> None:
    cfg = expand({"controller": {"kind": "nmpc", "nmpc": {key: 10.0}}})[0].config
    with pytest.raises(ConfigError, match=rf"NMPCOptions.{key} = 10 is out of range.*rover's"):
        build_controller(build_scenario(cfg))


def test_the_nmpc_assumes_the_terrains_slope_unless_told_otherwise() -> None:
    cfg = expand({"controller": {"kind": "nmpc"},
                  "terrain": {"slope_deg": 12.5, "downhill_deg": 30.0}})[0].config
    opts = build_nmpc_options(cfg)
    assert (opts.slope_deg, opts.downhill_deg) == (12.5, 30.0)
    cfg = expand({"controller": {"kind": "nmpc", "nmpc": {"downhill_deg": -45.0}},
                  "terrain": {"slope_deg": 12.5, "downhill_deg": 30.0}})[0].config
    assert build_nmpc_options(cfg).downhill_deg == -45.0
