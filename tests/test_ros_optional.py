"""ROS 2 is optional: without it slipctl imports, the rest of the suite runs and the ROS
commands say how to install it; with it, nothing outside slipctl_ros loads rclpy."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Makes every ROS 2 package look absent, as in a Python without the extra "ros".
BLOCK = """
import sys
class _NoRos:
    ROS = ("rclpy", "rosbags", "rosidl_runtime_py", "builtin_interfaces", "std_msgs",
           "geometry_msgs", "nav_msgs", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs")
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in self.ROS:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, _NoRos())
"""


def _python(code, **kw):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=300, **kw)


def test_nothing_but_the_ros_modules_loads_rclpy():
    code = ("import sys, slipctl, estimation, sim, experiments.cli, experiments.scenario, "
            "slipctl_ros, slipctl_ros.settings, slipctl_ros.core; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosbags')))")
    out = _python(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_without_ros_slipctl_works_and_the_ros_commands_explain():
    code = BLOCK + (
        "import slipctl\n"
        "from slipctl.controllers import SlipCompensationController\n"
        "from experiments.cli import main\n"
        "rc = main(['ros-node', '--help'])\n"
        "print('rc', rc)\n")
    out = _python(code)
    assert out.returncode == 0, out.stderr
    assert "rc 2" in out.stdout
    assert "pip install 'slipctl[ros]'" in out.stderr


def test_without_ros_the_ros_tests_skip_and_the_others_pass():
    tests = sorted(str(p) for p in (ROOT / "tests").glob("test_ros_*.py")
                   if p.name != "test_ros_optional.py")
    args = ["-o", "addopts=", "-q", "-p", "no:cacheprovider", *tests]
    code = BLOCK + f"import pytest, sys\nsys.exit(pytest.main({args!r}))\n"
    out = _python(code)
    assert out.returncode == 0, out.stdout + out.stderr
    summary = out.stdout.strip().splitlines()[-1]
    print(summary)
    assert "skipped" in summary and "failed" not in summary and "error" not in summary, summary
