"""ForceMap.cached: keyed by parameters and grids, one file name, atomic writes, damaged files."""

import numpy as np
import pytest

from slipctl.force_map import ForceMap
from slipctl.params import SoilParams, WheelParams

WHEEL, SOIL = WheelParams.ding_wh2(lug_height_m=0.015), SoilParams.ding_simulant_wh2()
SMALL = dict(loads_N=np.geomspace(10.0, 150.0, 5), slips=np.linspace(-0.2, 0.6, 5),
             slip_angles_rad=np.radians(np.linspace(-30.0, 30.0, 5)))


def no_build(monkeypatch):
    """Make building a table fail, so a test can tell a map read from a file from a built one."""
    def fail(self):
        raise AssertionError("the map was built, not read from the cache")
    monkeypatch.setattr(ForceMap, "_build", fail)


def test_default_grids_are_not_served_a_cached_small_map(tmp_path):
    cache = tmp_path / "map.npz"
    small = ForceMap.cached(cache, WHEEL, SOIL, **SMALL)
    assert small.loads_N.size == 5
    default = ForceMap.cached(cache, WHEEL, SOIL)
    assert default.loads_N.size == 18 and default.slips.size == 29


def test_a_map_is_read_back_from_the_same_file_with_or_without_the_suffix(tmp_path, monkeypatch):
    first = ForceMap.cached(tmp_path / "forces", WHEEL, SOIL, **SMALL)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["forces.npz"]
    no_build(monkeypatch)
    for name in ("forces", "forces.npz"):
        again = ForceMap.cached(tmp_path / name, WHEEL, SOIL, **SMALL)
        np.testing.assert_array_equal(again.loads_N, first.loads_N)
        assert again.evaluate(60.0, 0.1).torque_Nm == first.evaluate(60.0, 0.1).torque_Nm


def test_other_parameters_rebuild(tmp_path):
    cache = tmp_path / "map.npz"
    ForceMap.cached(cache, WHEEL, SOIL, **SMALL)
    other = SoilParams.ding_simulant_wh1()
    fm = ForceMap.cached(cache, WHEEL, other, **SMALL)
    assert fm.soil == other
    ForceMap.from_file(cache, WHEEL, other)  # the file now holds the new map


@pytest.mark.parametrize("damage", [b"", b"not a zip file at all", "truncate"])
def test_a_damaged_file_is_rebuilt(tmp_path, damage):
    cache = tmp_path / "map.npz"
    ForceMap.cached(cache, WHEEL, SOIL, **SMALL)
    if damage == "truncate":
        cache.write_bytes(cache.read_bytes()[: cache.stat().st_size // 2])
    else:
        cache.write_bytes(damage)
    fm = ForceMap.cached(cache, WHEEL, SOIL, **SMALL)
    assert fm.loads_N.size == 5
    ForceMap.from_file(cache, WHEEL, SOIL)  # readable again


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    cache = tmp_path / "map.npz"
    ForceMap.cached(cache, WHEEL, SOIL, **SMALL)
    before = cache.read_bytes()

    def broken(fh, **arrays):
        fh.write(b"half a file")
        raise OSError("disk full")
    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        ForceMap.cached(cache, WHEEL, SOIL, loads_N=np.geomspace(10.0, 150.0, 6),
                        slips=SMALL["slips"], slip_angles_rad=SMALL["slip_angles_rad"])
    assert cache.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]
