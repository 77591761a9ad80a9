"""Sweep specs: axes, samples, cases, and every bad spec refused before a run, by name."""

import numpy as np
import pytest

from experiments.cli import main
from experiments.sweep import Sample, load_sweep, parse_sweep
from slipctl.errors import ConfigError

HEATMAP = ('[base]\nduration_s = 1.0\n[report]\nheatmap = {}\n'
           '[[axes]]\npath = "controller.gains.k1"\nvalues = [5.0, 20.0]\n'
           '[[axes]]\npath = "controller.gains.k2"\nvalues = [1.0, 4.0]\n')


def spec(tmp_path, text, name="sweep.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_axes_cases_and_samples_cross_in_order(tmp_path):
    s = load_sweep(spec(tmp_path, '''
name = "probe"
[base]
duration_s = 2.0
[base.terrain]
slope_deg = 7.0
[[axes]]
path = "terrain.slope_deg"
values = [5.0, 10.0]
[[axes]]
path = "controller.gains.k1"
geomspace = [1.0, 100.0, 3]
[sample]
method = "lhs"
n = 2
seed = 3
[sample.bounds]
seed = [0, 9]
[[cases]]
label = "law"
"controller.kind" = "paper"
[[cases]]
controller.kind = "none"
'''))
    runs = s.runs()
    assert len(runs) == 2 * 2 * 3 * 2
    assert [r.case for r in runs[:12]] == ["law"] * 12 and runs[12].case == ""
    assert [r.config["controller"]["kind"] for r in runs] == ["paper"] * 12 + ["none"] * 12
    assert [(r.varying["terrain.slope_deg"], r.varying["controller.gains.k1"])
            for r in runs[:12:2]] == [(5.0, 1.0), (5.0, 10.0), (5.0, 100.0),
                                      (10.0, 1.0), (10.0, 10.0), (10.0, 100.0)]
    seeds = [r.config["seed"] for r in runs[:2]]
    assert all(isinstance(x, int) and 0 <= x <= 9 for x in seeds)
    # the same two sampled points under every case and axis combination
    assert all([r.config["seed"] for r in runs[i:i + 2]] == seeds for i in range(0, 24, 2))
    assert all(r.config["duration_s"] == 2.0 for r in runs)


def test_latin_hypercube_puts_one_point_in_each_stratum():
    # LHS over n strata per dimension: every interval [k/n, (k+1)/n) of each bound holds one point.
    n = 10
    points = Sample("lhs", n, 42, {"controller.gains.k1": (0.0, 10.0),
                                   "terrain.slope_deg": (0.0, 20.0)}).points()
    for key, hi in (("controller.gains.k1", 10.0), ("terrain.slope_deg", 20.0)):
        strata = sorted(int(p[key] / (hi / n)) for p in points)
        assert strata == list(range(n))
    again = Sample("lhs", n, 42, {"controller.gains.k1": (0.0, 10.0),
                                  "terrain.slope_deg": (0.0, 20.0)}).points()
    assert again == points


def test_random_and_log_and_integer_samples():
    pts = Sample("random", 200, 1, {"soil.cohesion_Pa": (10.0, 1000.0), "seed": (1, 3)},
                 log=("soil.cohesion_Pa",), integer=("seed",)).points()
    c = np.array([p["soil.cohesion_Pa"] for p in pts])
    assert c.min() >= 10.0 and c.max() <= 1000.0
    # uniform in log: about half the points below the geometric mean 100
    assert 0.35 < np.mean(c < 100.0) < 0.65
    assert {p["seed"] for p in pts} == {1, 2, 3}



def test_a_bound_with_a_fractional_end_samples_real_numbers(tmp_path):
    s = load_sweep(spec(tmp_path, '[sample]\nmethod = "random"\nn = 50\n[sample.bounds]\n'
                                  '"soil.cohesion_Pa" = [100, 800.5]\n'))
    assert s.sample.integer == ()
    values = [p["soil.cohesion_Pa"] for p in s.sample.points()]
    assert all(isinstance(v, float) and 100.0 <= v <= 800.5 for v in values)
    assert any(v != int(v) for v in values)


def test_a_linspace_of_one_value_is_its_start(tmp_path):
    s = load_sweep(spec(tmp_path, '[[axes]]\npath = "terrain.slope_deg"\nlinspace = [2.0, 5.0, 1]\n'))
    assert s.axes == [("terrain.slope_deg", [2.0])]


def test_the_description_names_the_log_scaled_keys(tmp_path):
    s = load_sweep(spec(tmp_path, '[sample]\nn = 2\nlog = ["soil.cohesion_Pa"]\n[sample.bounds]\n'
                                  '"soil.cohesion_Pa" = [100.0, 800.0]\n'))
    assert s.describe()["sample"] == {"method": "lhs", "n": 2, "seed": 0,
                                      "bounds": {"soil.cohesion_Pa": [100.0, 800.0]},
                                      "log": ["soil.cohesion_Pa"]}

def test_a_plain_run_config_is_a_sweep_of_its_grid(tmp_path):
    s = load_sweep(spec(tmp_path, 'duration_s = 1.0\n[grid]\nseed = [1, 2, 3]\n'))
    assert [r.config["seed"] for r in s.runs()] == [1, 2, 3]


def test_base_file_is_taken_from_the_spec_folder_and_its_grid_becomes_axes(tmp_path):
    (tmp_path / "sub").mkdir()
    spec(tmp_path / "sub", 'duration_s = 1.0\n[grid]\nseed = [1, 2]\n', "base.toml")
    s = load_sweep(spec(tmp_path, 'base = "sub/base.toml"\n[[axes]]\npath = "terrain.slope_deg"\n'
                                  'values = [3.0]\n'))
    assert s.axes == [("seed", [1, 2]), ("terrain.slope_deg", [3.0])]
    assert len(s.runs()) == 2


@pytest.mark.parametrize(("text", "match"), [
    ('bse = "x.toml"\n[[axes]]\npath = "seed"\nvalues = [1]\n',
     r"unknown key 'bse' \(did you mean 'base'\?\)"),
    ('[[axes]]\npath = "terrain.slop_deg"\nvalues = [1.0]\n',
     r"axes\[0\]: unknown key 'terrain.slop_deg' \(did you mean 'slope_deg'\?\)"),
    ('[[axes]]\npath = "seed"\nvalues = []\n', r"axes\[0\] \('seed'\): 'values' must be a "
                                               r"non-empty list"),
    ('[[axes]]\npath = "seed"\n', r"axes\[0\] \('seed'\) needs exactly one of"),
    ('[[axes]]\npath = "seed"\nvalues = [1]\nstep = 2\n', r"unknown key 'axes\[0\].step'"),
    ('[[axes]]\npath = "terrain"\nvalues = [1]\n', r"'terrain' is a table, not a value"),
    ('[[axes]]\npath = "controller.gains.k1"\ngeomspace = [0.0, 10.0, 3]\n',
     r"'geomspace' needs start and stop > 0"),
    ('[sample]\nn = 4\n[sample.bounds]\n"controller.gains.k1" = [-5.0, 10.0]\n',
     r"'sample.bounds' 'controller.gains.k1' = \[-5.0, 10.0\]: its low end is not valid: "
     r"'controller.gains': PaperGains.k1 = -5 is out of range: must be in \[0, 1e\+06\]"),
    ('[sample]\nn = 4\n[sample.bounds]\n"terrain.slope_deg" = [10.0, 75.0]\n',
     r"its high end is not valid: 'terrain.slope_deg' = 75.0 is out of range: must be in \[0, 60\]"),
    ('[sample]\nn = 4\n[sample.bounds]\n"rover.mass_kg" = [5.0, 1.0]\n', r"low must be below high"),
    ('[sample]\nn = 4\n[sample.bounds]\n"rover.mass_kg" = [5.0, 5.0]\n', r"low must be below high"),
    ('[sample]\nn = 4\nlog = ["soil.cohesion_Pa"]\n[sample.bounds]\n"soil.cohesion_Pa" = [0.0, 800.0]\n',
     r"'sample.bounds' 'soil.cohesion_Pa' = \[0.0, 800.0\]: a log-scaled bound must be > 0"),
    ('[sample]\nn = 4\nlog = ["soil.cohesion_Pa"]\n[sample.bounds]\n"soil.cohesion_Pa" = [10, 800]\n',
     r"'soil.cohesion_Pa' = \[10, 800\]: 'sample.log' names it, but it is sampled as integers "
     r"\(integer bounds; write them as floats"),
    ('[sample]\nn = 4\nlog = ["seed"]\n[sample.bounds]\nseed = [1, 100]\n',
     r"'seed' = \[1, 100\]: 'sample.log' names it, but it is sampled as integers \(an integer key\)"),
    ('[sample]\nn = 0\n[sample.bounds]\nseed = [1, 2]\n', r"'sample.n' = 0 must be"),
    ('[sample]\nmethod = "sobol"\nn = 2\n[sample.bounds]\nseed = [1, 2]\n',
     r"'sample.method' = 'sobol' is not one of: 'random', 'lhs'"),
    ('[sample]\nn = 2\n', r"'sample.bounds' must be a non-empty table"),
    ('[sample]\nn = 2\nlog = ["seed"]\n[sample.bounds]\n"rover.mass_kg" = [1.0, 2.0]\n',
     r"'sample.log' names 'seed', which has no bounds"),
    ('[[cases]]\n"controller.kind" = "pid"\n', r"'controller.kind' = 'pid' is not one of"),
    ('[[cases]]\n"controller.knd" = "paper"\n', r"cases\[0\]: unknown key 'controller.knd'"),
    ('[[axes]]\npath = "seed"\nvalues = [1]\n[[cases]]\nseed = 3\n',
     r"cases\[0\] sets 'seed', which an axis sweeps"),
    ('[[axes]]\npath = "seed"\nvalues = [1]\n[[axes]]\npath = "seed"\nvalues = [2]\n',
     r"'seed' is swept by two axes"),
    ('[report]\nheatmp = 1\n[[axes]]\npath = "seed"\nvalues = [1]\n', r"unknown key 'report.heatmp'"),
    # the report's hints: only those the report reads, heatmap keys that the sweep varies
    *[(f'[report]\n{key} = {value}\n[[axes]]\npath = "seed"\nvalues = [1]\n',
       rf"^unknown key 'report.{key}'.*known keys of 'report': heatmap, outcomes$")
      for key, value in (("title", '"x"'), ("metric", '"rms_distance_pct"'),
                         ("stability_map", "true"))],
    (HEATMAP.format('["controller.gains.k1", "controller.gain.k2"]'),
     r"^report.heatmap: unknown key 'controller.gain.k2' \(did you mean 'gains'\?\)$"),
    (HEATMAP.format('["controller.gains.k1"]'),
     r"^'report.heatmap' must be a list of two different config keys, got \['controller"),
    (HEATMAP.format('["controller.gains.k1", "controller.gains.k1"]'),
     r"^'report.heatmap' must be a list of two different config keys"),
    (HEATMAP.format('"controller.gains.k1"'), r"^'report.heatmap' must be a list of two"),
    (HEATMAP.format('["controller.gains.k1", "controller.gains"]'),
     r"^report.heatmap: 'controller.gains' is a table, not a value$"),
    (HEATMAP.format('["controller.gains.k1", "controller.gains.k3"]'),
     r"^'report.heatmap' names 'controller.gains.k3', which no axis, sampled bound or case of "
     r"the sweep varies$"),
    (HEATMAP.format('["controller.gains.k1", "controller.kind"]')
     + '[[cases]]\n"controller.kind" = "paper"\n[[cases]]\n"controller.kind" = "none"\n',
     r"^'report.heatmap' names 'controller.kind', whose values are not all numbers: 'paper'$"),
    ('base = "missing.toml"\n[[axes]]\npath = "seed"\nvalues = [1]\n', r"config file not found"),
])
def test_bad_specs_name_the_problem(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        s = load_sweep(spec(tmp_path, text))
        from experiments.batch import prepare_batch

        prepare_batch(s.runs())  # value checks of the cases happen when runs are built


def test_bad_specs_fail_before_any_run_on_the_command_line(tmp_path, capsys):
    p = spec(tmp_path, '[[axes]]\npath = "controller.gains.k2"\nvalues = [1.0, -3.0]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run 2 of 2 (controller.gains.k2 = -3.0)" in err[0]
    assert "PaperGains.k2 = -3 is out of range" in err[0]
    assert not (out / "runs").exists() or not any((out / "runs").iterdir())


@pytest.mark.parametrize(("address", "match"), [
    ("localhost:8786", r"is not a Dask scheduler address: expected tcp://host:port"),
    ("http://localhost:8786", r"is not a Dask scheduler address: expected tcp://host:port"),
    ("tcp://localhost", r"expected tcp://host:port with a port in 1-65535"),
    ("tcp://127.0.0.1:1", r"cannot reach the Dask scheduler at tcp://127.0.0.1:1"),
])
def test_unknown_or_unreachable_scheduler_fails_before_any_run(tmp_path, capsys, address, match):
    import re

    p = spec(tmp_path, 'duration_s = 1.0\n[grid]\nseed = [1, 2]\n')
    out = tmp_path / "out"
    rc = main(["sweep", str(p), "--out", str(out), "--scheduler", address,
               "--connect-timeout", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and re.search(match, err[0]), err
    assert not any((out / "runs").iterdir())


def test_spec_and_run_config_overrides(tmp_path):
    p = spec(tmp_path, '[base]\nduration_s = 1.0\n[[axes]]\npath = "seed"\nvalues = [1, 2]\n')
    s = load_sweep(p, ["terrain.slope_deg=3.0", "grid.seed=[7]"])
    assert [(r.config["seed"], r.config["terrain"]["slope_deg"]) for r in s.runs()] == [(7, 3.0)]
    with pytest.raises(ConfigError, match="unknown key 'terrain.slop'"):
        parse_sweep({"base": {}, "axes": []}, tmp_path, ["terrain.slop=1"])


def test_cases_replace_a_base_grid_axis_they_all_set(tmp_path):
    spec(tmp_path, 'duration_s = 1.0\n[grid]\n"controller.kind" = ["none", "paper"]\n'
                   'seed = [1, 2]\n', "base.toml")
    s = load_sweep(spec(tmp_path, 'base = "base.toml"\n'
                                  '[[cases]]\n"controller.kind" = "paper"\n"estimator.kind" = "mocap"\n'
                                  '[[cases]]\n"controller.kind" = "nmpc"\n'))
    assert s.axes == [("seed", [1, 2])]
    assert [(r.config["controller"]["kind"], r.config["estimator"]["kind"], r.config["seed"])
            for r in s.runs()] == [("paper", "mocap", 1), ("paper", "mocap", 2),
                                   ("nmpc", "truth", 1), ("nmpc", "truth", 2)]
    # a key only some cases set cannot be swept by the base grid as well
    with pytest.raises(ConfigError, match=r"cases\[1\] sets 'controller.kind', which an axis"):
        load_sweep(spec(tmp_path, 'base = "base.toml"\n[[cases]]\n"estimator.kind" = "mocap"\n'
                                  '[[cases]]\n"controller.kind" = "nmpc"\n', "bad.toml"))


def test_set_lays_values_over_the_base(tmp_path):
    spec(tmp_path, 'duration_s = 9.0\n[grid]\nseed = [1, 2]\n"terrain.slope_deg" = [1.0, 2.0]\n',
         "base.toml")
    s = load_sweep(spec(tmp_path, 'base = "base.toml"\n[set]\nduration_s = 3.0\n'
                                  '"terrain.slope_deg" = 4.0\n'))
    assert s.axes == [("seed", [1, 2])]
    assert {(r.config["duration_s"], r.config["terrain"]["slope_deg"]) for r in s.runs()} == {
        (3.0, 4.0)}
    with pytest.raises(ConfigError, match=r"set: unknown key 'duration'"):
        load_sweep(spec(tmp_path, 'base = "base.toml"\n[set]\nduration = 3.0\n', "bad.toml"))


def test_spec_axes_replace_the_base_grid_over_the_same_key(tmp_path):
    spec(tmp_path, 'duration_s = 1.0\n[grid]\nseed = [1, 2]\n"terrain.slope_deg" = [5.0]\n',
         "base.toml")
    s = load_sweep(spec(tmp_path, 'base = "base.toml"\n[[axes]]\npath = "seed"\nvalues = [7]\n'))
    assert s.axes == [("terrain.slope_deg", [5.0]), ("seed", [7])]


def test_a_sampled_key_replaces_the_base_grid_over_it(tmp_path):
    spec(tmp_path, 'duration_s = 1.0\n[grid]\nseed = [1, 2]\n"terrain.slope_deg" = [5.0]\n',
         "base.toml")
    s = load_sweep(spec(tmp_path, 'base = "base.toml"\n[sample]\nn = 3\n[sample.bounds]\n'
                                  'seed = [10, 1000]\n'))
    assert s.axes == [("terrain.slope_deg", [5.0])]
    seeds = [r.config["seed"] for r in s.runs()]
    assert len(seeds) == 3 and all(10 <= x <= 1000 for x in seeds)
    # a spec's own axis over a sampled key is still a clash
    with pytest.raises(ConfigError, match="'sample.bounds' samples 'seed', which an axis"):
        load_sweep(spec(tmp_path, 'base = "base.toml"\n[[axes]]\npath = "seed"\n'
                                  'values = [7]\n[sample]\nn = 3\n[sample.bounds]\n'
                                  'seed = [10, 1000]\n', "clash.toml"))


def test_validating_a_sweep_builds_no_force_table(monkeypatch):
    # Every run of a batch is built before the first starts; a table per soil (seconds each)
    # would make a soil sweep wait minutes. Tables are built on first use, in the workers.
    import slipctl.force_balance
    import slipctl.force_map
    from experiments.batch import prepare_batch
    from experiments.cli import packaged_config

    def refuse(*args, **kwargs):
        raise AssertionError("a force table was built while validating")

    monkeypatch.setattr(slipctl.force_balance.TabulatedForces, "force_map", refuse)
    monkeypatch.setattr(slipctl.force_map.ForceMap, "__init__", refuse)
    batch = prepare_batch(load_sweep(packaged_config("soil_sweep.toml")).runs())
    assert len(batch.tasks) == 48


@pytest.mark.parametrize("name", ["gain_sweep.toml", "slope_sweep.toml", "soil_sweep.toml",
                                  "ekf_vo.toml"])
def test_shipped_sweeps_have_the_run_count_their_header_states(name):
    # The header of each shipped spec ends its description with "... = N runs": a change of
    # the base config (its grid of seeds, say) must not silently multiply a sweep.
    import re

    from experiments.cli import packaged_config

    path = packaged_config(name)
    header = " ".join(line.lstrip("# ") for line in path.read_text().splitlines()
                      if line.startswith("#"))
    stated = re.search(r"= (\d+) runs", header)
    assert stated, name
    assert len(load_sweep(path).runs()) == int(stated.group(1))


def test_the_visual_odometry_sweep_feeds_the_ekf_its_camera():
    # The shipped spec's runs are the EKF's with visual odometry, named so in their rows; on a
    # short 10° run the camera makes the filter's slips better than the same run without it.
    from experiments.cli import packaged_config
    from experiments.config import expand
    from experiments.episode import run_episode
    from experiments.report import describe_row

    runs = load_sweep(packaged_config("ekf_vo.toml")).runs()
    assert {describe_row(r.config)[:2] for r in runs} == {
        ("slip compensation", "EKF + visual odometry"), ("NMPC", "EKF + visual odometry")}
    law = next(r.config for r in runs if r.config["controller"]["kind"] == "paper"
               and r.config["terrain"]["slope_deg"] == 10.0 and r.config["seed"] == 1)
    short = ["duration_s=15.0"]
    (with_vo,) = expand(law, short)
    (without,) = expand(law, [*short, "sensors.config.visual_odometry.enabled=false"])
    assert describe_row(without.config)[1] == "EKF"
    m_vo, m_no = (run_episode(s.config).metrics for s in (with_vo, without))
    assert m_vo["slip_ratio_rmse"] < m_no["slip_ratio_rmse"]
    assert m_vo["slip_angle_rmse_deg"] < m_no["slip_angle_rmse_deg"]


SAMPLED_SOILS = '''
[base]
duration_s = 1.0
[sample]
n = 6
seed = 4
log = ["soil.shear_modulus_m"]
[sample.bounds]
"soil.cohesion_Pa" = [100.0, 800.0]
"soil.friction_angle_deg" = [25.0, 40.0]
"soil.shear_modulus_m" = [0.005, 0.025]
'''


def test_set_on_the_command_line_wins_over_a_sampled_bound(tmp_path):
    # docs/design.md §11.1: --set overrides any value. The bound over its key is dropped; the
    # other keys are still sampled, as many points as before.
    p = spec(tmp_path, SAMPLED_SOILS)
    free = load_sweep(p).runs()
    runs = load_sweep(p, ["soil.cohesion_Pa=500.0", "soil.shear_modulus_m=0.01"]).runs()
    assert len(runs) == 6
    assert {r.config["soil"]["cohesion_Pa"] for r in runs} == {500.0}
    assert {r.config["soil"]["shear_modulus_m"] for r in runs} == {0.01}
    assert all("soil.cohesion_Pa" not in r.varying for r in runs)
    frictions = [r.config["soil"]["friction_angle_deg"] for r in runs]
    assert len(set(frictions)) == 6 and all(25.0 <= f <= 40.0 for f in frictions)
    s = load_sweep(p, ["soil.cohesion_Pa=500.0", "soil.shear_modulus_m=0.01"])
    assert list(s.sample.bounds) == ["soil.friction_angle_deg"] and s.sample.log == ()
    assert list(s.describe()["sample"]["bounds"]) == ["soil.friction_angle_deg"]
    assert len({r.config["soil"]["cohesion_Pa"] for r in free}) == 6


def test_set_in_the_spec_wins_over_a_sampled_bound(tmp_path):
    # A sample left without a bound is no sample: one run with the value [set] gives.
    p = spec(tmp_path, '[base]\nduration_s = 1.0\n[set]\nseed = 5\n[sample]\nn = 3\n'
                       '[sample.bounds]\nseed = [10, 1000]\n')
    s = load_sweep(p)
    assert s.sample is None
    assert [r.config["seed"] for r in s.runs()] == [5]


CASES = '''
[base]
duration_s = 1.0
[[axes]]
path = "seed"
values = [1, 2]
[[cases]]
label = "law, camera"
"controller.kind" = "paper"
"estimator.kind" = "mocap"
[[cases]]
label = "law, truth"
"controller.kind" = "paper"
"estimator.kind" = "truth"
[[cases]]
label = "NMPC"
"controller.kind" = "nmpc"
'''


def test_set_wins_over_the_value_a_case_gives(tmp_path):
    p = spec(tmp_path, CASES)
    runs = load_sweep(p, ["estimator.kind=ekf"]).runs()
    assert [(r.case, r.config["controller"]["kind"], r.config["estimator"]["kind"])
            for r in runs] == [("law, camera", "paper", "ekf")] * 2 + [
        ("law, truth", "paper", "ekf")] * 2 + [("NMPC", "nmpc", "ekf")] * 2
    assert all("estimator.kind" not in r.varying for r in runs)
    # [set] in the spec itself wins in the same way
    p = spec(tmp_path, CASES.replace("[base]\n", '[set]\n"estimator.kind" = "ekf"\n[base]\n'),
             "with_set.toml")
    assert {r.config["estimator"]["kind"] for r in load_sweep(p).runs()} == {"ekf"}


def test_a_table_given_with_set_is_merged_and_wins_over_what_it_sets(tmp_path):
    p = spec(tmp_path, '[base]\nduration_s = 1.0\n[[axes]]\npath = "terrain.slope_deg"\n'
                       'values = [3.0, 6.0]\n[[cases]]\n"terrain.downhill_deg" = -80.0\n'
                       '"controller.kind" = "none"\n')
    runs = load_sweep(p, ["terrain={slope_deg=5.0, undulation_m=0.001}"]).runs()
    assert len(runs) == 1
    t = runs[0].config["terrain"]
    assert (t["slope_deg"], t["undulation_m"], t["downhill_deg"], t["cell_m"]) == (
        5.0, 0.001, -80.0, 0.05)
    assert runs[0].config["controller"]["kind"] == "none"
    runs = load_sweep(p, ["terrain={downhill_deg=-70.0}"]).runs()
    assert [(r.config["terrain"]["slope_deg"], r.config["terrain"]["downhill_deg"])
            for r in runs] == [(3.0, -70.0), (6.0, -70.0)]


def test_heatmap_keys_that_a_sample_or_the_cases_vary_are_accepted(tmp_path):
    s = load_sweep(spec(tmp_path, '[report]\nheatmap = ["controller.gains.k1", '
                                  '"controller.gains.\\"k2\\""]\n[sample]\nn = 2\n'
                                  '[sample.bounds]\n"controller.gains.k1" = [1.0, 9.0]\n'
                                  '[[cases]]\n"controller.gains.k2" = 1.0\n'
                                  '[[cases]]\n"controller.gains.k2" = 3\n'))
    assert s.report["heatmap"] == ["controller.gains.k1", "controller.gains.k2"]
    assert len(s.runs()) == 4


def test_a_bad_heatmap_hint_fails_before_any_run_on_the_command_line(tmp_path, capsys):
    p = spec(tmp_path, HEATMAP.format('["controller.gains.k1", "controller.gain.k2"]'))
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--report"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["slipctl: error: report.heatmap: unknown key 'controller.gain.k2' "
                   "(did you mean 'gains'?)"]
    assert not (out / "runs").exists() or not any((out / "runs").iterdir())


HEIGHTMAP_BASE = ('duration_s = 1.0\n[terrain]\nkind = "heightmap"\n'
                  'origin_xy_m = [-1.0, -1.5]\ncell_m = 0.05\n')


@pytest.mark.parametrize("text", [
    'base = "base.toml"\n[set]\n"terrain.heightmap_file" = "hm.npy"\n',
    'base = "base.toml"\n[[cases]]\nlabel = "flat"\n"terrain.heightmap_file" = "hm.npy"\n',
    'base = "base.toml"\n[[axes]]\npath = "terrain.heightmap_file"\nvalues = ["hm.npy"]\n',
    '[base]\nduration_s = 1.0\n[base.terrain]\nkind = "heightmap"\norigin_xy_m = [-1.0, -1.5]\n'
    'cell_m = 0.05\n[set]\nterrain = { heightmap_file = "hm.npy" }\n',
])
def test_file_paths_in_a_spec_are_taken_from_its_folder(tmp_path, monkeypatch, text):
    # docs/design.md §11.1: a relative file path is taken from the folder of the file that
    # names it, whatever the current folder; the batch then finds and hashes the file.
    from experiments.batch import prepare_batch

    folder = tmp_path / "specs"
    folder.mkdir()
    np.save(folder / "hm.npy", np.zeros((60, 60)))
    spec(folder, HEIGHTMAP_BASE, "base.toml")
    p = spec(folder, text)
    monkeypatch.chdir(tmp_path)
    (run,) = load_sweep(p).runs()
    assert run.config["terrain"]["heightmap_file"] == str((folder / "hm.npy").resolve())
    (task,) = prepare_batch([run]).tasks
    assert list(task.files) == [str((folder / "hm.npy").resolve())]


def test_file_paths_given_on_the_command_line_are_taken_from_the_current_folder(tmp_path,
                                                                                monkeypatch):
    folder = tmp_path / "specs"
    folder.mkdir()
    spec(folder, HEIGHTMAP_BASE, "base.toml")
    p = spec(folder, 'base = "base.toml"\n[set]\n"terrain.heightmap_file" = "hm.npy"\n')
    monkeypatch.chdir(tmp_path)
    here = str((tmp_path / "other.npy").resolve())
    for item in ("terrain.heightmap_file=other.npy", "terrain={heightmap_file='other.npy'}",
                 "grid.'terrain.heightmap_file'=['other.npy']"):
        (run,) = load_sweep(p, [item]).runs()
        assert run.config["terrain"]["heightmap_file"] == here, item
