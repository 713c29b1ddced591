# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The QoS profiles of every topic (doc/design.md, "Interfaces").

* State topics (``joint_states``, ``cable_states``, ``carrier_position``, ``planned_path``,
  ``markers``) are published RELIABLE, KEEP_LAST: every subscriber can choose its own QoS,
  because a reliable publisher serves reliable and best-effort subscribers alike.
* Control-loop subscriptions (``joint_states`` in pd_controller, ``motor_commands`` in the plant
  or driver, the setpoint topics) take only the newest sample: BEST_EFFORT, depth 1. A late
  sample is worth nothing to a loop; queueing it only adds latency.
* Motion commands (``carrier_goal``, ``carrier_setpoint``, ``winch_setpoint``,
  ``motor_commands``) are VOLATILE, never TRANSIENT_LOCAL: a node that restarts must not receive
  a stale command that was meant for a carrier somewhere else.
* ``~/goal_status`` is the only latched topic (TRANSIENT_LOCAL, depth 1): a tool that subscribes
  after sending a goal still learns whether it was refused. It carries no motion.
"""

from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

#: Publisher of a state topic: reliable, keep last 10.
STATE_PUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

#: Control-loop subscription: only the newest sample, best effort (compatible with STATE_PUB).
LOOP_SUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)

#: Publisher of a motion command: reliable, newest only, never latched.
COMMAND_PUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

#: Subscription to user goals: reliable so that a single goal is not lost, newest only.
GOAL_SUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

#: Subscription to a state topic outside the control loop (monitoring, tools).
STATE_SUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

#: Latched status for late joiners (goal status only; never a motion command).
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: ``/clock`` as rclpy's time source subscribes to it.
CLOCK_PUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

#: ``/diagnostics`` as diagnostic_updater publishes it.
DIAGNOSTICS_PUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
