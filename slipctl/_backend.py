"""One set of math operations for NumPy arrays and CasADi symbols.

The kinematics and slip definitions are written once and evaluated both numerically (simulator,
EKF, paper's law) and symbolically (NMPC, EKF Jacobians). Each function asks :func:`ops` for the
namespace that fits its arguments. NumPy inputs broadcast as usual; CasADi inputs are column
vectors (one row per wheel) or scalars.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def is_symbolic(*args: Any) -> bool:
    """True if any argument is a CasADi SX, MX or DM object."""
    for a in args:  # a plain loop: this runs in every numerical call of the shared models
        if isinstance(a, _CASADI_TYPES):
            return True
    return False


def _np_const(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=float)


def _ca_const(x: Any) -> Any:
    if isinstance(x, _CASADI_TYPES):
        return x
    arr = np.asarray(x, dtype=float)
    return ca.DM(arr.reshape(-1, 1)) if arr.ndim == 1 else ca.DM(arr)


NUMPY = SimpleNamespace(
    name="numpy",
    sin=np.sin, cos=np.cos, tan=np.tan, atan=np.arctan, atan2=np.arctan2, asin=np.arcsin,
    sqrt=np.sqrt, abs=np.abs, exp=np.exp, log=np.log, tanh=np.tanh, hypot=np.hypot,
    where=np.where, fmax=np.maximum, fmin=np.minimum,
    const=_np_const,
)

CASADI = SimpleNamespace(
    name="casadi",
    sin=ca.sin, cos=ca.cos, tan=ca.tan, atan=ca.atan, atan2=ca.atan2, asin=ca.asin,
    sqrt=ca.sqrt, abs=ca.fabs, exp=ca.exp, log=ca.log, tanh=ca.tanh,
    hypot=lambda a, b: ca.sqrt(a * a + b * b),
    where=ca.if_else, fmax=ca.fmax, fmin=ca.fmin,
    const=_ca_const,
)


def ops(*args: Any) -> SimpleNamespace:
    """The operation namespace for the given arguments: CasADi if any is symbolic, else NumPy."""
    return CASADI if is_symbolic(*args) else NUMPY


def clip(o: SimpleNamespace, x: Any, lo: Any, hi: Any) -> Any:
    """Clip ``x`` to ``[lo, hi]`` with the backend ``o``."""
    return o.fmin(o.fmax(x, lo), hi)


def sign_nonneg(o: SimpleNamespace, x: Any) -> Any:
    """+1 where ``x >= 0``, −1 elsewhere (no zero, unlike ``sign``)."""
    return o.where(x >= 0, 1.0, -1.0)
