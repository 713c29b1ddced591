# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The ROS adapters: wire format, conversions, QoS, parameters, diagnostics, supervision, TF, markers, lifecycle, graph, bags."""
