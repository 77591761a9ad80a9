"""Rover software imports the controllers: that import stays light (docs/design.md §2, §14)."""

import json
import subprocess
import sys

FORBIDDEN = {"matplotlib", "pandas", "dask", "cv2", "sim", "estimation", "experiments"}
BOUND_S = 1.0

CODE = ("import sys, time, json; t0 = time.perf_counter(); import slipctl, slipctl.controllers; "
        "t = time.perf_counter() - t0; print(json.dumps([t, sorted(sys.modules)]))")


def _fresh_import() -> tuple[float, set[str]]:
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, check=True)
    t, modules = json.loads(out.stdout)
    return t, {m.split(".")[0] for m in modules}


def test_importing_the_controllers_loads_nothing_heavy_and_is_fast():
    # Measured inside a fresh interpreter (its start-up excluded). The machine may be busy, so
    # the best of up to three runs counts: a busy machine slows a run, nothing makes one faster.
    times = []
    for _ in range(3):
        t, modules = _fresh_import()
        assert not modules & FORBIDDEN, f"imports {sorted(modules & FORBIDDEN)}"
        times.append(t)
        if t < BOUND_S:
            break
    assert min(times) < BOUND_S, f"import took {min(times):.2f} s at best ({times})"
