"""The NMPC's opt-in JIT build (``NMPCOptions.jit``): same answer, clear errors, cached apart."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile

import numpy as np
import pytest
from numpy.testing import assert_allclose

from experiments.config import expand
from experiments.scenario import build_nmpc_options
from slipctl.controllers import NMPCController, NMPCOptions
from slipctl.controllers import nmpc as nmpc_mod
from slipctl.errors import ConfigError
from slipctl.params import RoverParams
from slipctl.path import StraightPath
from slipctl.types import SlipState, VehicleState

ROVER = RoverParams.ishigami_testbed()
PATH = StraightPath((0.0, 0.0), 0.0, 3.0)
SLIP = SlipState(slip_ratio=[0.18, 0.17, 0.19, 0.18], slip_angle_rad=[-0.12, -0.11, -0.12, -0.13],
                 vehicle_slip_angle_rad=-0.2)
STATE = VehicleState(x_m=0.3, y_m=-0.02, yaw_rad=0.02, vx_mps=0.045, vy_mps=-0.005)
CC = shutil.which("cc") or shutil.which("gcc")
# A short horizon and no optimisation keep the generated C small and its compilation short.
SMALL = dict(horizon=5, time_budget_s=60.0)


@pytest.mark.skipif(CC is None or sys.platform == "win32", reason="needs a C compiler")
def test_jit_build_gives_the_plain_first_command(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    # The build writes its C file into a temporary directory of its own and removes it: neither
    # the working directory nor the temporary directory keep anything.
    work, tmp = tmp_path / "work", tmp_path / "tmp"
    work.mkdir()
    tmp.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    jit = NMPCController(ROVER, NMPCOptions(jit=True, jit_flags=("-O0",), **SMALL))
    assert os.getcwd() == str(work)
    assert list(work.iterdir()) == [] and list(tmp.iterdir()) == []
    plain = NMPCController(ROVER, NMPCOptions(**SMALL))
    # Two builds of one problem, kept side by side in the cache.
    assert jit.structure != plain.structure and jit._pb is not plain._pb
    assert jit.structure.jit and not plain.structure.jit
    a, info_a = jit.step(STATE, SLIP, PATH, 1.0)
    b, info_b = plain.step(STATE, SLIP, PATH, 1.0)
    assert info_a.status == info_b.status == "ok"
    # The same problem solved to the solver's tolerance (tol 1e-6 on a scaled problem).
    assert_allclose(a.steer_rad, b.steer_rad, atol=1e-6)
    assert_allclose(a.omega_radps, b.omega_radps, atol=1e-6)


def test_missing_compiler_is_a_config_error(monkeypatch) -> None:  # noqa: ANN001
    with pytest.raises(ConfigError, match=r"NMPCOptions\.jit.*'no-such-cc-1234'"):
        NMPCController(ROVER, NMPCOptions(jit=True, jit_compiler="no-such-cc-1234", **SMALL))
    # With no compiler named, cc and then gcc are looked up on PATH.
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(ConfigError, match=r"NMPCOptions\.jit.*'cc' or 'gcc'"):
        NMPCController(ROVER, NMPCOptions(jit=True, **SMALL))


@pytest.mark.skipif(shutil.which("false") is None, reason="needs the POSIX 'false' command")
def test_failed_compilation_is_a_config_error(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    before = nmpc_mod.build_count()
    # 'false' exists and fails like a compiler that rejects the code.
    with pytest.raises(ConfigError, match=r"NMPCOptions\.jit.*failed.*Compilation failed"):
        NMPCController(ROVER, NMPCOptions(jit=True, jit_compiler="false", horizon=3))
    assert nmpc_mod.build_count() == before  # nothing half-built is cached
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("field, value", [
    ("jit", "yes"), ("jit", 1), ("jit", None),
    ("jit_flags", "-O1"), ("jit_flags", ("O1",)), ("jit_flags", ("-O1; rm x",)),
    ("jit_compiler", "gcc -v"), ("jit_compiler", 3),
])
def test_bad_jit_options_are_named(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=rf"NMPCOptions\.{field}"):
        NMPCOptions(**{field: value})


def test_jit_options_from_the_config() -> None:
    cfg = expand({"controller": {"kind": "nmpc",
                                 "nmpc": {"jit": True, "jit_flags": ["-O2", "-march=native"]}}})
    opts = build_nmpc_options(cfg[0].config)
    assert opts.jit is True and opts.jit_flags == ("-O2", "-march=native")
    assert build_nmpc_options(expand({"controller": {"kind": "nmpc"}})[0].config).jit is False
    bad = expand({"controller": {"kind": "nmpc", "nmpc": {"jit": "true"}}})[0].config
    with pytest.raises(ConfigError, match=r"controller\.nmpc.*jit"):
        build_nmpc_options(bad)


def test_plain_builds_ignore_the_jit_settings() -> None:
    a = NMPCController(ROVER, NMPCOptions(**SMALL))
    b = NMPCController(ROVER, NMPCOptions(jit_flags=("-O3",), jit_compiler="no-such-cc-1234",
                                          **SMALL))
    assert a.structure == b.structure and a._pb is b._pb
    assert np.array_equal(a.step(STATE, SLIP, PATH, 1.0)[0].steer_rad,
                          b.step(STATE, SLIP, PATH, 1.0)[0].steer_rad)
