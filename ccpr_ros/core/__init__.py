# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The ROS-free CCPR core: kinematics, statics, trajectories, actuator, control, plants, scenarios.

Nothing under this package imports rclpy or a message package (a test enforces it); python-can
and canopen appear only in :mod:`ccpr_ros.core.drives`.
"""
