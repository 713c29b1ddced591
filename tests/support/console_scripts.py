# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The console scripts ``setup.py`` declares, read from its source (``NODES`` and ``TOOLS``)."""

from __future__ import annotations

import ast

from tests import REPO_ROOT


def console_scripts() -> dict[str, str]:
    """``executable name -> 'module:function'`` of every console script."""
    tree = ast.parse((REPO_ROOT / 'setup.py').read_text())
    found: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                and isinstance(node.targets[0], ast.Name):
            if node.targets[0].id == 'NODES':
                found.update({name: f'ccpr_ros.nodes.{name}:main'
                              for name in ast.literal_eval(node.value)})
            elif node.targets[0].id == 'TOOLS':
                found.update(ast.literal_eval(node.value))
    return found
