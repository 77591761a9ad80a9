"""Helpers of the ROS 2 tests: a private domain and namespace per test, waiting on conditions."""

from __future__ import annotations

import os
import sys
import time
from itertools import count
from pathlib import Path

_salt = count()

SLIPCTL = str(Path(sys.executable).with_name("slipctl"))


def private_domain() -> tuple[int, str]:
    """A ROS domain id (1–100) and a namespace unlikely to be used by anything else running on
    this machine: discovery stays on localhost and topics under the namespace."""
    k = next(_salt)
    domain = 1 + (os.getpid() * 7 + k * 31) % 100
    return domain, f"/slipctl_test_{os.getpid()}_{k}"


def ros_env(domain: int, log_dir: Path) -> dict[str, str]:
    """Environment of a ROS process of the test."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED="1")
    return env


def ros_args(ns: str) -> list[str]:
    """Put a process under ``ns``, /clock included."""
    return ["--ros-args", "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"]


def wait_until(cond, spin, timeout_s: float, what: str) -> None:
    """Call ``spin()`` until ``cond()``; fail with ``what`` after ``timeout_s`` of wall time."""
    limit = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > limit:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        spin()
