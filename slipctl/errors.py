"""The small exception hierarchy of slipctl.

Caller errors (bad parameters, wrong shapes, unknown config keys) raise these. Code inside a
control loop never raises for a numerical failure: it reports a status instead.
"""

from __future__ import annotations


class SlipctlError(Exception):
    """Base class of every error slipctl raises on purpose."""


class ConfigError(SlipctlError, ValueError):
    """A parameter or configuration value is missing, unknown or out of its valid range.

    The message names the field (as a dotted path where there is one), the value given and
    the range that would have been accepted.
    """


class ShapeError(SlipctlError, ValueError):
    """An array argument has the wrong shape or dtype."""
