"""Imports run one way (docs/design.md §2): checked in fresh interpreters."""

import json
import subprocess
import sys

import pytest

# The ROS 2 glue (slipctl_ros) is imported by nothing else, and nothing else loads ROS.
ROS = {"slipctl_ros", "rclpy", "rosbags"}
FORBIDDEN = {
    "slipctl": {"sim", "estimation", "experiments", "matplotlib", "pandas", "dask", "cv2"} | ROS,
    "sim": {"estimation", "experiments"} | ROS,
    "estimation": {"sim", "experiments"} | ROS,
    "experiments": ROS,
}


def loaded_modules(package: str) -> set[str]:
    code = (f"import sys, json, importlib, pkgutil; import {package}; "
            f"[importlib.import_module(m.name) for m in pkgutil.walk_packages({package}.__path__, "
            f"'{package}.')]; print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return {m.split(".")[0] for m in json.loads(out.stdout)}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_does_not_import_what_it_must_not(package):
    bad = loaded_modules(package) & FORBIDDEN[package]
    assert not bad, f"{package} imports {sorted(bad)}"
