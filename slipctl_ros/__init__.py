"""ROS 2 glue for slipctl: a node holding an estimator and a controller, and a simulator bridge.

Nothing in ``slipctl``, ``estimation``, ``sim`` or ``experiments`` imports this package, and
importing it does not import ROS: the modules that need ``rclpy`` (:mod:`slipctl_ros.convert`,
:mod:`slipctl_ros.node`, :mod:`slipctl_ros.sim_bridge`, :mod:`slipctl_ros.bag`) load it
themselves. The ROS 2 wheels come with the optional extra ``ros``
(``pip install 'slipctl[ros]'``). docs/integration.md is the user's guide (topics, frames,
units, timing) and docs/design.md §12 the design.

- :mod:`slipctl_ros.settings` — the node's parameters (the ``[ros]`` table) and the loading of a
  TOML or ROS parameter file into them and into a run configuration.
- :mod:`slipctl_ros.core` — everything the node decides, without ROS: message buffering by time
  stamp, stale and silent topics, rejection counts, control ticks, the stop fallback,
  diagnostics.
- :mod:`slipctl_ros.convert` — ROS messages to and from :mod:`slipctl.messages`,
  :class:`~slipctl.types.VehicleState`, :class:`~slipctl.types.WheelCommand` and paths.
- :mod:`slipctl_ros.node` — ``slipctl ros-node``; :mod:`slipctl_ros.sim_bridge` —
  ``slipctl ros-sim``; :mod:`slipctl_ros.bag` — recording and ``slipctl ros-play``.
"""

#: What to tell a user whose Python has no ROS 2.
ROS_MISSING = ("ROS 2 is not installed in this Python: install the extra with "
               "pip install 'slipctl[ros]' (docs/integration.md)")
