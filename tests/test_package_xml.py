# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""package.xml as rosdep and the ROS tools read it: every dependency key resolves on Ubuntu
Noble / Jazzy (rosdistro's rosdep/base.yaml, rosdep/python.yaml and jazzy/distribution.yaml,
read from ../shared/data/rosdistro), every import of the installed package is declared (or
pinned in requirements-ros.txt when it has no key), and nothing unused is declared."""

from __future__ import annotations

import ast
import functools
from pathlib import Path
import re
import sys
import xml.etree.ElementTree as ET

import pytest
import yaml
from tests import REPO_ROOT  # noqa: E402

REPO = REPO_ROOT
ROSDISTRO = REPO.parent / 'shared' / 'data' / 'rosdistro'
DEPEND_TAGS = ('depend', 'build_depend', 'build_export_depend', 'buildtool_depend',
               'exec_depend', 'test_depend', 'doc_depend')
#: Python modules that are not ROS packages: the key that installs each, or None when it has no
#: key and requirements-ros.txt installs it (by its PyPI name).
THIRD_PARTY = {
    'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib',
    'numba': 'python3-numba', 'tqdm': 'python3-tqdm', 'can': 'python3-can',
    'canopen': 'canopen-pip', 'mcap': 'mcap-ros2-support', 'mcap_ros2': 'mcap-ros2-support',
    'ruckig': None, 'foxglove': None, 'lz4': None,
}
PYPI_NAME = {'ruckig': 'ruckig', 'foxglove': 'foxglove-sdk', 'lz4': 'lz4'}
#: Imported only by an optional feature (imported where used, with a clear error when absent):
#: the module and its PyPI name, which requirements-cluster.txt pins.
OPTIONAL = {'dask': 'dask'}


def declared(tags=DEPEND_TAGS) -> dict[str, str]:
    """``{key: tag}`` of package.xml."""
    root = ET.parse(REPO / 'package.xml').getroot()
    return {element.text.strip(): element.tag for tag in tags for element in root.iter(tag)}


@functools.lru_cache(maxsize=None)
def _rosdistro() -> tuple[dict, dict]:
    if not ROSDISTRO.is_dir():
        pytest.skip(f'{ROSDISTRO} is absent (the rosdistro snapshot lives in ../shared)')
    rosdep: dict = {}
    for name in ('rosdep_base.yaml', 'rosdep_python.yaml'):
        rosdep.update(yaml.safe_load((ROSDISTRO / name).read_text()))
    distribution = yaml.safe_load((ROSDISTRO / 'jazzy_distribution.yaml').read_text())
    return rosdep, distribution['repositories']


def _noble_rule(rule) -> bool:
    """Whether a rosdep rule installs something on Ubuntu Noble (apt list or pip packages)."""
    if rule is None:
        return False
    if isinstance(rule, list):
        return bool(rule)
    if isinstance(rule, dict):
        if 'pip' in rule or 'apt' in rule or 'packages' in rule:
            return True
        if 'noble' in rule:
            return _noble_rule(rule['noble'])
        return _noble_rule(rule.get('*'))
    return False


def resolves(key: str) -> str:
    """How ``key`` resolves on Jazzy / Noble: 'jazzy package', 'rosdep' or '' (it does not)."""
    rosdep, repositories = _rosdistro()
    for repo_name, repo in repositories.items():
        release = repo.get('release') or {}
        if key in release.get('packages', [repo_name] if release else []):
            return 'jazzy package'
    entry = rosdep.get(key)
    if isinstance(entry, dict) and (_noble_rule(entry.get('ubuntu'))
                                    or _noble_rule(entry.get('*'))):
        return 'rosdep'
    return ''


def test_every_key_resolves_on_noble_jazzy():
    keys = declared()
    assert len(keys) >= 20
    unresolved = {key: tag for key, tag in keys.items() if not resolves(key)}
    assert not unresolved, f'keys with no Jazzy package and no rosdep rule for Noble: {unresolved}'
    # The keys issue 11 found wrong are gone, the ones rosdistro has are used.
    assert not {'python3-canopen-pip', 'python3-ruckig-pip', 'python3-mcap-ros2-support-pip'} & \
        set(keys)
    assert resolves('canopen-pip') == resolves('mcap-ros2-support') == 'rosdep'
    assert resolves('rcl_interfaces') == 'jazzy package'


def test_the_resolver_refuses_what_rosdep_would():
    assert resolves('python3-ruckig-pip') == ''  # no such key
    assert resolves('python3-canopen-pip') == ''
    assert resolves('rclpy') == 'jazzy package'
    assert resolves('python3-numpy') == 'rosdep'


def _imports(paths) -> set[str]:
    found: set[str] = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {alias.name.split('.')[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split('.')[0])
    return found - set(sys.stdlib_module_names) - {'ccpr_ros', '__future__'}


def _installed_imports() -> set[str]:
    return _imports([*(REPO / 'ccpr_ros').rglob('*.py'), *(REPO / 'launch').glob('*.py')])


def _requirements_ros(name: str = 'requirements-ros.txt') -> set[str]:
    lines = (REPO / name).read_text().splitlines()
    return {re.split(r'[=<>~\[ ]', line.strip())[0].lower() for line in lines
            if line.strip() and not line.startswith('#')}


def test_every_import_of_the_installed_package_is_declared():
    exec_keys = set(declared(('depend', 'exec_depend')))
    pip_only = _requirements_ros()
    optional = _requirements_ros('requirements-cluster.txt')
    missing = []
    for module in sorted(_installed_imports()):
        if module in OPTIONAL:
            ok = OPTIONAL[module] in optional
        elif module in THIRD_PARTY:
            key = THIRD_PARTY[module]
            ok = key in exec_keys if key else PYPI_NAME[module] in pip_only
        else:  # a ROS package: its import name is its package name
            ok = module in exec_keys
        if not ok:
            missing.append(module)
    assert not missing, f'imported but not declared in package.xml / requirements-ros.txt: ' \
                        f'{missing}'


def test_nothing_unused_is_declared():
    imported = _installed_imports()
    used_keys = {THIRD_PARTY.get(module, module) for module in imported}
    unused = set(declared(('depend', 'exec_depend'))) - used_keys
    assert not unused, f'declared but not imported by ccpr_ros/ or launch/: {unused}'
    assert 'python3-scipy' not in declared()  # only scripts/ use scipy
