"""Reference-path following controllers behind one protocol (:class:`Controller`).

The model-predictive controller is imported on first use (``slipctl.controllers.NMPCController``
or ``from slipctl.controllers import NMPCController``): its module brings in the force balance
and SciPy's interpolation, which would make ``import slipctl.controllers`` several times slower
for rover software that only needs the paper's law (docs/design.md §14).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from slipctl.controllers.base import Controller
from slipctl.controllers.no_control import NoControl
from slipctl.controllers.paper import SlipCompensationController
from slipctl.controllers.supervisor import SafetySupervisor, SupervisorLimits

if TYPE_CHECKING:
    from slipctl.controllers.nmpc import NMPCController, NMPCOptions, NMPCWeights

_LAZY = {"NMPCController": "slipctl.controllers.nmpc", "NMPCOptions": "slipctl.controllers.nmpc",
         "NMPCWeights": "slipctl.controllers.nmpc"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = ["Controller", "NMPCController", "NMPCOptions", "NMPCWeights", "NoControl",
           "SafetySupervisor", "SlipCompensationController", "SupervisorLimits"]
