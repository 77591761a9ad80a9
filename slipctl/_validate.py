"""Range checks shared by the parameter dataclasses (one message format everywhere)."""

from __future__ import annotations

import math
import numbers
from typing import Any

from slipctl.errors import ConfigError


def _fmt(x: float) -> str:
    return f"{x:g}"


def _short(value: Any) -> str:
    """``repr(value)``, shortened in the middle if long (an integer of hundreds of digits)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:18]}...{text[-18:]} ({len(text)} characters)"


def check_range(
    owner: str,
    name: str,
    value: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Return ``value`` as a float if it is finite and inside the range, else raise.

    The message reads e.g. ``WheelParams.radius_m = -0.1 is out of range: must be in (0, inf)``.
    An integer too large to be a float is refused with the same message format (docs/design.md
    §3.5), not with the ``OverflowError`` of its conversion.
    """
    lo_txt = "-inf" if lo is None else _fmt(lo)
    hi_txt = "inf" if hi is None else _fmt(hi)
    rng = f"{'(' if lo_open or lo is None else '['}{lo_txt}, {hi_txt}{')' if hi_open or hi is None else ']'}"
    where = f"{owner}.{name}"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} = {value!r} is not a number: must be in {rng}") from None
    except OverflowError:  # e.g. an integer beyond the float range
        raise ConfigError(f"{where} = {_short(value)} is not finite: must be in {rng}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{where} = {v!r} is not finite: must be in {rng}")
    ok = True
    if lo is not None:
        ok &= v > lo if lo_open else v >= lo
    if hi is not None:
        ok &= v < hi if hi_open else v <= hi
    if not ok:
        raise ConfigError(f"{where} = {_fmt(v)} is out of range: must be in {rng}")
    return v


def keep_in_range(
    obj: Any,
    owner: str,
    name: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Check the field ``name`` of the frozen dataclass ``obj`` with :func:`check_range` and
    store the float it returns: a config keeps the value it was checked as, not the raw input
    (a number given as a string stays no string)."""
    v = check_range(owner, name, getattr(obj, name), lo, hi, lo_open=lo_open, hi_open=hi_open)
    object.__setattr__(obj, name, v)
    return v


def check_int(owner: str, name: str, value: Any, lo: int, hi: int | None = None) -> int:
    """Return ``value`` as an ``int`` if it is an integer in ``[lo, hi]``, else raise
    :class:`ConfigError`.

    Integers are Python and NumPy integers (a sweep grid built with NumPy gives ``np.int64``)
    and floats with an integral value; booleans are not integers here.
    """
    where = f"{owner}.{name}"
    hi_txt = "inf" if hi is None else str(hi)
    # numbers.Integral holds the NumPy integers but not np.bool_; bool is excluded by name.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ConfigError(f"{where} = {value!r} is not an integer: must be in [{lo}, {hi_txt}]")
    value = int(value)
    if value < lo or (hi is not None and value > hi):
        raise ConfigError(f"{where} = {_short(value)} is out of range: must be an integer in "
                          f"[{lo}, {hi_txt}]")
    return value
