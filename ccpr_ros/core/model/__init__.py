# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The physics of the rig: kinematics, statics, the actuator, the plants and their kernels, disturbances, the workspace, frames."""
