"""The README's Python examples run as written and give what their comments say."""

import math
import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 6
    ns: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), ns)  # noqa: S102
    assert ns["info"].status == "ok" and ns["command"].steer_rad.shape == (4,)
    first: dict = {}  # later blocks reuse the first block's names
    exec(compile(blocks[0], str(README), "exec"), first)  # noqa: S102
    assert (abs(first["trimmed"].steer_rad - (first["command"].steer_rad - first["zero"]))
            < 1e-12).all()
    assert (first["trimmed"].omega_radps == first["command"].omega_radps).all()
    assert ns["checked"].status == "slip_check" and ns["checked"].supervisor.trigger == "slip_high"
    assert ns["est"].ok and abs(ns["est"].slip - 0.2) < 0.01
    assert ns["est"].cov.shape == (2, 2)
    assert ns["track"].ok and abs(ns["track"].slip - 0.2) < 0.01
    assert abs(math.degrees(ns["track"].side_slip_rad) - 10.0) < 0.5
    assert not ns["sol"].traction_lost and ns["sol"].vy_mps < 0  # drifts downhill
    assert ns["est_state"].cov.shape == (6, 6) and not ns["est_slip"].valid
    assert ns["est_slip"].reason == "wheel slip unknown: 1, 2, 3, 4"
