# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The last stage before the motors: the safety supervisor, its envelope, braking and plausibility checks."""
