"""Reference-path following controllers behind one protocol (:class:`Controller`)."""

from slipctl.controllers.base import Controller
from slipctl.controllers.no_control import NoControl
from slipctl.controllers.paper import SlipCompensationController
from slipctl.controllers.supervisor import SafetySupervisor, SupervisorLimits

__all__ = ["Controller", "NoControl", "SafetySupervisor", "SlipCompensationController",
           "SupervisorLimits"]
