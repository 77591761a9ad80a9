"""C export of the NMPC's solver: it compiles with the system C compiler and agrees."""

from __future__ import annotations

import shutil
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from slipctl.controllers import NMPCController, NMPCOptions
from slipctl.params import RoverParams
from slipctl.path import StraightPath
from slipctl.types import SlipState, VehicleState

CC = shutil.which("gcc") or shutil.which("cc")


@pytest.mark.skipif(CC is None or sys.platform == "win32", reason="needs a C compiler")
def test_exported_c_compiles_and_gives_the_same_first_command(tmp_path) -> None:  # noqa: ANN001
    rover = RoverParams.ishigami_testbed()
    c = NMPCController(rover, NMPCOptions(solver="sqp-rti", qp_solver="qrqp", horizon=10,
                                          time_budget_s=60.0))  # no timing in the test
    path = StraightPath((0.0, 0.0), 0.0, 3.0)
    slip = SlipState(np.full(4, 0.18), np.full(4, -0.12), -0.15)
    cmd, info = c.step(VehicleState(0.3, -0.02, 0.02, 0.045, -0.004), slip, path, 1.0)
    assert info.status == "ok"
    src = c.export_c(tmp_path)
    lib = tmp_path / "nmpc_solver.so"
    subprocess.run([CC, "-O2", "-fPIC", "-shared", str(src), "-o", str(lib), "-lm"], check=True,
                   capture_output=True)
    f = ca.external("nmpc_solver", str(lib))
    args = c.solver_inputs()
    out = f(x0=args["x0"], p=args["p"], lbx=args["lbx"], ubx=args["ubx"], lbg=args["lbg"],
            ubg=args["ubg"])
    w = np.array(out["x"]).ravel()
    nx, stride = 15, c._pb.stride
    np.testing.assert_allclose(np.clip(w[stride + 3:stride + 7], -rover.steer_limit_rad,
                                       rover.steer_limit_rad), cmd.steer_rad, atol=1e-8)
    np.testing.assert_allclose(w[nx + 4:nx + 8], cmd.omega_radps, atol=1e-8)
