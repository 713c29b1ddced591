# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The core stays ROS-free (doc/design.md, "Architecture"): no rclpy, launch, ament, rosidl or
messages.

Two checks: a static scan of every ``import`` under ``ccpr_ros/core/`` (catches imports inside
functions too), and a fresh interpreter that imports every core module and then looks for rclpy
in ``sys.modules`` (catches an indirect import through a third-party package).
"""

from __future__ import annotations

import ast
import json
import os
from pathlib import Path
import subprocess
import sys

import pytest
from tests import REPO_ROOT  # noqa: E402

REPO = REPO_ROOT
CORE = REPO / 'ccpr_ros' / 'core'
CAN_LAYER = CORE / 'drives'

# Top-level package names that only exist on a ROS machine or in the ROS wheels.
ROS_PACKAGES = ('rclpy', 'rcl', 'rmw', 'rcutils', 'rosidl', 'ament', 'launch', 'tf2',
                'message_filters', 'builtin_interfaces', 'rosgraph_msgs', 'rcl_interfaces',
                'type_description_interfaces', 'unique_identifier_msgs', 'common_interfaces')
ROS_SUFFIXES = ('_msgs', '_srvs', '_interfaces', '_actions')
CAN_PACKAGES = ('can', 'canopen')


def core_files() -> list[Path]:
    return sorted(CORE.rglob('*.py'))


def imported_roots(path: Path) -> list[tuple[int, str]]:
    """Every absolute module imported by ``path`` (top-level name), with its line number."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute)):
            # importlib.import_module('rclpy') / __import__('rclpy') with a literal name.
            name = node.func.id if isinstance(node.func, ast.Name) else node.func.attr
            if name in ('import_module', '__import__') and node.args \
                    and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value))
    return found


def is_ros(module: str) -> bool:
    root = module.split('.')[0]
    return (root in ROS_PACKAGES or root.startswith(('launch', 'ament', 'rosidl', 'rclpy'))
            or root.endswith(ROS_SUFFIXES))


def test_core_has_files():
    files = core_files()
    assert CORE / 'rig' / 'config.py' in files and len(files) >= 3, files


@pytest.mark.parametrize('path', core_files(), ids=lambda p: str(p.relative_to(CORE)))
def test_no_ros_imports(path: Path):
    bad = [f'{path.relative_to(REPO)}:{line}: import {mod}'
           for line, mod in imported_roots(path) if is_ros(mod)]
    assert not bad, 'the core must not import ROS packages:\n' + '\n'.join(bad)


@pytest.mark.parametrize('path', core_files(), ids=lambda p: str(p.relative_to(CORE)))
def test_can_libraries_only_in_can_layer(path: Path):
    if CAN_LAYER in path.parents:
        return
    bad = [f'{path.relative_to(REPO)}:{line}: import {mod}'
           for line, mod in imported_roots(path) if mod.split('.')[0] in CAN_PACKAGES]
    assert not bad, 'python-can/canopen belong in ccpr_ros/core/drives/ only:\n' + '\n'.join(bad)


def test_checker_catches_ros_imports():
    """The scan itself is sound: it flags the imports it must flag and passes plain ones."""
    for mod in ('rclpy', 'rclpy.node', 'sensor_msgs.msg', 'std_srvs.srv', 'launch_ros.actions',
                'ament_index_python', 'rosidl_runtime_py', 'rcl_interfaces.msg',
                'example_interfaces'):
        assert is_ros(mod), mod
    for mod in ('numpy', 'scipy.linalg', 'ccpr_ros.core.model.kinematics', 'yaml', 'ruckig',
                'msgspec'):
        assert not is_ros(mod), mod


def test_importing_core_leaves_rclpy_out():
    modules = sorted('.'.join(p.relative_to(REPO).with_suffix('').parts).removesuffix('.__init__')
                     for p in core_files())
    script = (
        'import importlib, json, sys\n'
        f'mods = {modules!r}\n'
        'for m in mods:\n'
        '    importlib.import_module(m)\n'
        "ros = sorted(k for k in sys.modules if k.split('.')[0] in ('rclpy', 'rosidl_parser',\n"
        "             'rpyutils', 'launch', 'launch_ros') or k.split('.')[0].endswith('_msgs'))\n"
        'print(json.dumps(ros))\n'
    )
    result = subprocess.run([sys.executable, '-c', script], cwd=REPO, capture_output=True,
                            text=True, timeout=120, env={**os.environ, 'MPLBACKEND': 'Agg'})
    assert result.returncode == 0, result.stderr
    loaded = json.loads(result.stdout.strip().splitlines()[-1])
    assert loaded == [], f'importing the core pulled in ROS modules: {loaded}'


def test_no_import_cycle_in_the_package():
    """No module of ccpr_ros imports, directly or through others, a module that imports it."""
    package = REPO / 'ccpr_ros'
    names = {'.'.join(p.relative_to(REPO).with_suffix('').parts).removesuffix('.__init__'): p
             for p in package.rglob('*.py')}
    graph = {}
    for name, path in names.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        deps = set()
        for node in ast.walk(tree):  # deferred imports too: a cycle hidden in a function is one
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                submodules = {f'{node.module}.{a.name}' for a in node.names} & names.keys()
                # `from package import submodule` needs the submodule, not the whole package
                deps.update(submodules if len(submodules) == len(node.names) else
                            submodules | {node.module})
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[name] = {d for d in deps if d in names and d != name}
    cycles, state = [], {}

    def visit(node, stack):
        state[node] = 'open'
        for dep in graph[node]:
            if state.get(dep) == 'open':
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, stack + [dep])
        state[node] = 'done'

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert not cycles, 'import cycles:\n' + '\n'.join(' -> '.join(c) for c in cycles)
