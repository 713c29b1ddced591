# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The rig as configured: ``config/ccpr.yaml`` typed once, guarded input files, errors, process plumbing."""
