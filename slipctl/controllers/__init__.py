"""Reference-path following controllers behind one protocol (:class:`Controller`)."""

from slipctl.controllers.base import Controller
from slipctl.controllers.nmpc import NMPCController, NMPCOptions, NMPCWeights
from slipctl.controllers.no_control import NoControl
from slipctl.controllers.paper import SlipCompensationController

__all__ = ["Controller", "NMPCController", "NMPCOptions", "NMPCWeights", "NoControl",
           "SlipCompensationController"]
