# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ccpr_ros: ROS 2 bindings of a ROS-free model of the four-cable camera robot (CCPR).

Importing this package must not import rclpy: ``ccpr_ros.core`` is usable as a plain library.
"""
