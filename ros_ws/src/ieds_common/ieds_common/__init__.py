"""ieds_common: the base package of the IEDS HIL suite.

ROS-free modules: :mod:`~ieds_common.contract` (topics, types, QoS table),
:mod:`~ieds_common.cdr` (fixed-layout CDR for nodes and bags), :mod:`~ieds_common.environment`,
:mod:`~ieds_common.diagnostics`, :mod:`~ieds_common.paramfile`, :mod:`~ieds_common.lockstep`,
:mod:`~ieds_common.stats` and :mod:`~ieds_common.errors`. Only :mod:`~ieds_common.node`
imports rclpy.
"""

__version__ = "0.1.0"
