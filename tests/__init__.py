# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The test suite; its folders mirror the package (``tests/core/model`` tests
``ccpr_ros/core/model``, and so on)."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
