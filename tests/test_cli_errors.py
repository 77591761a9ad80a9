"""Mistakes a user makes on the command line: one line naming the problem, exit 2, no run."""

import pathlib

import pytest

from experiments.cli import main

SHORT = 'duration_s = 1.0\n[grid]\nseed = [1, 2]\n'


@pytest.fixture
def config_file(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT)
    return p


def no_runs_written(out):
    return not (out / "runs").exists() or not any((out / "runs").iterdir())


@pytest.mark.parametrize(("settings", "expected"), [
    # presets
    (["rover.preset='curiosity'"], "'rover.preset' = 'curiosity' is not one of: 'ishigami_testbed'"),
    (["controller.gains.preset='table9'"], "'controller.gains.preset' = 'table9' is not one of"),
    # fields of parameter tables, with the valid range
    (["rover.mass_kg=-1"], "RoverParams.mass_kg = -1 is out of range: must be in (0, inf)"),
    (["soil.friction_angle_deg=95"], "'soil'"),
    (["controller.gains.k1=-2"], "k1 = -2 is out of range"),
    # nested tables in lists
    (["faults.stuck_wheels=[{wheel = 7, t_start_s = 1.0, t_end_s = 2.0}]"],
     "'faults.stuck_wheels[0]': StuckWheel.wheel = 7 is out of range: must be an integer in [1, 4]"),
    (["faults.stuck_wheels=[{whel = 1, t_start_s = 1.0, t_end_s = 2.0}]"],
     "unknown key 'faults.stuck_wheels[0].whel'"),
    (["terrain.patches=[{radius_m = -1.0, center_xy_m = [0.0, 0.0]}]"], "terrain.patches[0]"),
    # one bad value among good grid values: found before the first run
    (["grid.'sim.dt_s'=[0.1, 0.0]"], "'sim.dt_s' = 0.0 is out of range: must be in (0, 1]"),
    (["grid.'rover.mass_kg'=[13.5, -1.0]"], "RoverParams.mass_kg = -1 is out of range"),
    # periods the simulator's step does not divide
    (["control_period_s=0.25"],
     "'control_period_s' = 0.25 must be a whole multiple (>= 1) of 'sim.dt_s' = 0.1"),
    (["grid.'estimator.calibration_s'=[5.0, 2.55]"],
     "run 2 of 4 (seed = 1, estimator.calibration_s = 2.55): 'estimator.calibration_s' = 2.55 "
     "must be a whole multiple of 'sim.dt_s' = 0.1"),
])
def test_every_run_is_validated_before_any_starts(tmp_path, cli, config_file, settings,
                                                  expected):
    out = tmp_path / "out"
    args = ["run", str(config_file), "--out", str(out), "--workers", "1"]
    for s in settings:
        args += ["--set", s]
    rc, _, err = cli(*args)
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("slipctl: error: ")
    assert expected in err[0]
    assert no_runs_written(out)
    assert not (out / "metrics.csv").exists()


def test_the_failing_run_of_a_grid_is_named(tmp_path, cli, config_file):
    rc, _, err = cli("run", str(config_file), "--out", str(tmp_path / "o"),
                     "--set", "grid.'rover.mass_kg'=[13.5, -1.0]")
    assert rc == 2 and "run 2 of 4 (seed = 1, rover.mass_kg = -1.0)" in err[0]


def test_a_height_map_file_that_is_missing_is_reported_before_any_run(tmp_path, cli):
    p = tmp_path / "hm.toml"
    p.write_text('[terrain]\nkind = "heightmap"\nheightmap_file = "nowhere.npy"\n')
    rc, _, err = cli("run", str(p), "--out", str(tmp_path / "o"))
    assert rc == 2 and len(err) == 1
    assert f"'terrain.heightmap_file' = '{tmp_path / 'nowhere.npy'}' cannot be read" in err[0]


def test_output_path_that_is_a_file(tmp_path, cli, config_file):
    target = tmp_path / "taken"
    target.write_text("")
    rc, _, err = cli("run", str(config_file), "--out", str(target))
    assert rc == 2 and err == [f"slipctl: error: output path {target} is a file, not a folder"]


def test_config_path_that_is_a_folder(tmp_path, cli):
    rc, _, err = cli("run", str(tmp_path), "--out", str(tmp_path / "o"))
    assert rc == 2 and err == [f"slipctl: error: config path {tmp_path} is a folder, not a TOML file"]


def test_unreadable_config_file(tmp_path, cli, config_file, monkeypatch):
    # (chmod cannot make a file unreadable for root, so the refusal is simulated)
    real_open = pathlib.Path.open

    def guarded(self, *args, **kwargs):
        if str(self) == str(config_file):
            raise PermissionError(13, "Permission denied", str(self))
        return real_open(self, *args, **kwargs)

    monkeypatch.setattr(pathlib.Path, "open", guarded)
    rc, _, err = cli("run", str(config_file), "--out", str(tmp_path / "o"))
    assert rc == 2
    assert err == [f"slipctl: error: config file {config_file} cannot be read: Permission denied"]


def test_binary_config_file(tmp_path, cli):
    p = tmp_path / "image.toml"
    p.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    rc, _, err = cli("run", str(p), "--out", str(tmp_path / "o"))
    assert rc == 2 and len(err) == 1 and "not a text file" in err[0]


@pytest.mark.parametrize("workers", ["0", "-3", "two"])
def test_workers_below_one_are_refused(tmp_path, cli, config_file, workers):
    rc, _, err = cli("run", str(config_file), "--out", str(tmp_path / "o"),
                     "--workers", workers)
    assert rc == 2 and "argument --workers" in err[-1]
    assert no_runs_written(tmp_path / "o")


def test_version(capsys):
    from importlib import metadata

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"slipctl {metadata.version('slipctl')}"


def test_demo_with_a_bad_override_reports_the_override(tmp_path, cli):
    out = tmp_path / "demo"
    rc, _, err = cli("demo", "--out", str(out), "--set", "rover.mass_kg=-1")
    assert rc == 2 and len(err) == 1
    assert "RoverParams.mass_kg = -1 is out of range" in err[0]
    assert no_runs_written(out)


@pytest.mark.parametrize("key", ['grid."terrain.slope_deg"', "grid.'terrain.slope_deg'",
                                 "grid.terrain.slope_deg"])
def test_quoted_dotted_grid_keys(tmp_path, cli, config_file, key):
    import csv

    out = tmp_path / "o"
    rc, _, _ = cli("run", str(config_file), "--out", str(out), "--workers", "1",
                   "--set", f"{key}=[4.0, 6.0]", "--set", "grid.seed=[1]")
    assert rc == 0
    with (out / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["terrain.slope_deg"]) for r in rows] == [4.0, 6.0]


@pytest.mark.parametrize(("flags", "expected"), [
    (["--side-slip-deg", "95"], "--side-slip-deg 95 is out of range: must be in [-60, 60] deg"),
    (["--tilt-deg", "89"], "--tilt-deg 89 is out of range: must be in (-60, 60) deg"),
    (["--sinkage-mm", "-3"], "--sinkage-mm -3 is out of range: must be in [0, "),
    (["--slip", "2"], "--slip 2 is out of range: must be in [-0.5, 0.95]"),
])
def test_imprint_errors_speak_in_the_units_of_the_flags(tmp_path, cli, flags, expected):
    rc, _, err = cli("imprint", *flags, "--out", str(tmp_path / "imp"))
    assert rc == 2 and len(err) == 1 and expected in err[0]
    assert "_rad" not in err[0] and "_m " not in err[0]
    if flags[0] == "--sinkage-mm":  # half the Wh2 rim radius, 157.35 mm / 2, in mm
        assert f"{0.5 * 157.35:.4g}] mm" in err[0]
    assert not (tmp_path / "imp").exists()


def test_imprint_out_that_is_a_file(tmp_path, cli):
    target = tmp_path / "f"
    target.write_text("")
    rc, _, err = cli("imprint", "--out", str(target))
    assert rc == 2 and err == [f"slipctl: error: --out {target} is a file, not a folder"]


def test_a_table_on_the_command_line_runs_or_is_refused_in_one_line(tmp_path, cli,
                                                                    config_file):
    import json

    out = tmp_path / "out"
    rc, _, err = cli("run", str(config_file), "--out", str(out), "--workers", "1",
                     "--quiet", "--set", "grid.seed=[1]", "--set", "duration_s=0.5",
                     "--set", "terrain={slope_deg=5.0}")
    assert (rc, err) == (0, [])
    (rec,) = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    assert rec["status"] == "ok"
    assert rec["config"]["terrain"]["slope_deg"] == 5.0
    assert rec["config"]["terrain"]["downhill_deg"] == -90.0
    rc, _, err = cli("run", str(config_file), "--out", str(tmp_path / "bad"),
                     "--set", "sim={initial=1}")
    assert rc == 2 and err == ["slipctl: error: 'sim.initial' must be a table, got 1"]
    assert no_runs_written(tmp_path / "bad")


def test_a_single_run_error_is_not_prefixed_with_a_run_number(tmp_path, cli):
    p = tmp_path / "one.toml"
    p.write_text("duration_s = 1.0\n[rover]\nmass_kg = -1\n")
    rc, _, err = cli("run", str(p), "--out", str(tmp_path / "out"), "--workers", "1")
    assert rc == 2
    assert err == ["slipctl: error: 'rover': RoverParams.mass_kg = -1 is out of range: must be in "
                   "(0, inf)"]
