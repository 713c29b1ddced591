# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Settings for every test process, and the shared fixtures.

DDS must stay on this host and parallel test runs must not hear each other, so the discovery
range and a domain id derived from the process id are set here, before anything initialises
rclpy. The fixtures live in ``tests/support``: ``ros`` (an rclpy context with a probe node) and
``bench`` / ``make_bench`` (the canopen stack on a python-can virtual bus).
"""

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 200 + 20)

pytest_plugins = ('tests.support.ros_harness', 'tests.support.can_bench')
