# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The per-winch control law (eq. 20), its model feedforward, and the gains that keep the sampled loop stable."""
