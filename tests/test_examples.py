"""The examples of docs/integration.md run as written and print what the guide shows."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
GUIDE = ROOT / "docs" / "integration.md"
CC = shutil.which("cc") or shutil.which("gcc")


def test_rover_loop_prints_what_the_guide_shows():
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "rover_loop.py")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() in GUIDE.read_text(), "docs/integration.md shows another output"
    lines = out.stdout.strip().splitlines()
    assert lines[-1] == "rejected fixes: 1"  # the broken frame
    # Every wheel steered uphill (to the left) against the 8° downhill slide, and the lateral
    # error held within 3 mm.
    last = lines[-2].split("|")
    assert all(6.0 < float(d) < 10.0 for d in last[2].split())
    assert abs(float(last[1].split()[1])) < 0.003


def test_the_guides_parameter_files_load(tmp_path):
    """The TOML and YAML parameter files of the guide are valid, every key known."""
    from slipctl_ros.settings import load_node_config

    text = GUIDE.read_text()
    toml = text.split("```toml\n")[1].split("```")[0]
    (tmp_path / "rover.toml").write_text(toml)
    cfg = load_node_config(tmp_path / "rover.toml")
    assert cfg.run["estimator"]["kind"] == "mocap" and cfg.control_every == 5
    pytest.importorskip("yaml")
    yaml = text.split("```yaml\n")[1].split("```")[0]
    (tmp_path / "rover.yaml").write_text(yaml)
    cfg = load_node_config(tmp_path / "rover.yaml", node_name="slipctl")
    assert cfg.ros.wheel_signs == (1.0, 1.0, -1.0, -1.0)


@pytest.mark.skipif(CC is None, reason="needs a C compiler")
def test_the_c_driver_runs_the_exported_nmpc_and_gives_the_python_command(tmp_path):
    from slipctl.controllers import NMPCController, NMPCOptions
    from slipctl.params import RoverParams
    from slipctl.path import StraightPath
    from slipctl.types import SlipState, VehicleState

    rover = RoverParams.ishigami_testbed()
    # A short horizon keeps the generated C small enough to compile in seconds.
    nmpc = NMPCController(rover, NMPCOptions(solver="sqp-rti", qp_solver="qrqp", horizon=5))
    path = StraightPath((0.0, 0.0), 0.0, 3.0)
    cmd, info = nmpc.step(VehicleState(0.3, -0.02, 0.02, 0.045, -0.004),
                          SlipState(np.full(4, 0.18), np.full(4, -0.12), -0.15), path, 1.0)
    assert info.status == "ok"
    src = nmpc.export_c(tmp_path / "c")
    layout = (tmp_path / "c" / "layout.txt").read_text()
    stride = int(layout.split("stage stride ")[1].split()[0])
    exe = tmp_path / "nmpc_embed"
    subprocess.run([CC, "-O0", "-I", str(src.parent), str(ROOT / "examples" / "nmpc_embed.c"),
                    str(src), "-lm", "-o", str(exe)], check=True, capture_output=True,
                   timeout=600)
    args = nmpc.solver_inputs()
    blob = np.concatenate([np.asarray(args[k], float).ravel()
                           for k in ("x0", "p", "lbx", "ubx", "lbg", "ubg")])
    blob.astype("<f8").tofile(tmp_path / "inputs.bin")
    run = subprocess.run([str(exe), str(tmp_path / "inputs.bin"), str(tmp_path / "cmd.bin"),
                          str(stride)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    c_cmd = np.fromfile(tmp_path / "cmd.bin", dtype="<f8")
    lim = rover.steer_limit_rad
    np.testing.assert_allclose(np.clip(c_cmd[:4], -lim, lim), cmd.steer_rad, atol=1e-8)
    np.testing.assert_allclose(c_cmd[4:], cmd.omega_radps, atol=1e-8)
