# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``colcon build`` and ``colcon test`` of this package (colcon from PyPI), checked for what
``ros2 run`` relies on and for a test run that really runs pytest.

The repository is linked into a throw-away workspace so that only this package is found; the
build and install trees go to the test's temporary folder, never into the repository.
"""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
from tests import REPO_ROOT  # noqa: E402

REPO = REPO_ROOT
PACKAGE = 'ccpr_ros'
COLCON = Path(sys.executable).with_name('colcon')


def console_scripts() -> set[str]:
    tree = ast.parse((REPO / 'setup.py').read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                and isinstance(node.targets[0], ast.Name) \
                and node.targets[0].id in ('NODES', 'TOOLS'):
            names |= set(ast.literal_eval(node.value))
    return names


def _colcon() -> str:
    if not COLCON.exists() and shutil.which('colcon') is None:
        pytest.skip('colcon is not installed (pip install colcon-core colcon-ros)')
    return str(COLCON if COLCON.exists() else shutil.which('colcon'))


def _colcon_env(ws: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith('COLCON')}
    env['COLCON_LOG_PATH'] = str(ws / 'log')
    return env


@pytest.fixture(scope='module')
def install(tmp_path_factory) -> Path:
    colcon = _colcon()
    ws = tmp_path_factory.mktemp('colcon_ws')
    (ws / 'src').mkdir()
    (ws / 'src' / PACKAGE).symlink_to(REPO, target_is_directory=True)
    result = subprocess.run(
        [colcon, 'build', '--base-paths', str(ws / 'src'), '--packages-select', PACKAGE,
         '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install'),
         '--event-handlers', 'console_direct-'],
        cwd=ws, env=_colcon_env(ws), capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, f'colcon build failed:\n{result.stdout}\n{result.stderr}'
    return ws / 'install'


def test_colcon_test_runs_pytest_and_reports_results(install):
    """``colcon test`` picks pytest (the test extras) and ``colcon test-result`` counts the
    tests it ran: a fast subset here (the kinematics tests of the core)."""
    colcon, ws = _colcon(), install.parent
    subset = ['tests/core/model/test_kinematics.py', '-q', '-p', 'no:cacheprovider']
    result = subprocess.run(
        [colcon, 'test', '--base-paths', str(ws / 'src'), '--packages-select', PACKAGE,
         '--build-base', str(ws / 'build'), '--install-base', str(install),
         '--event-handlers', 'console_direct+', '--pytest-args', *subset],
        cwd=ws, env=_colcon_env(ws), capture_output=True, text=True, timeout=300)
    output = result.stdout + result.stderr
    assert result.returncode == 0, f'colcon test failed:\n{output}'
    assert 'Ran 0 tests' not in output  # the unittest fallback of a package without test extras
    junit = ET.parse(ws / 'build' / PACKAGE / 'pytest.xml').getroot()
    suite = junit if junit.tag == 'testsuite' else junit.find('testsuite')
    counts = {k: int(suite.get(k)) for k in ('tests', 'failures', 'errors', 'skipped')}
    assert counts['tests'] >= 10 and counts['failures'] == counts['errors'] == 0, counts
    assert all(case.get('classname', '').startswith(f'{PACKAGE}.tests.core.model.test_kinematics')
               for case in suite.iter('testcase'))  # --junit-prefix: the package's own tests
    summary = subprocess.run(
        [colcon, 'test-result', '--test-result-base', str(ws / 'build' / PACKAGE)],
        cwd=ws, env=_colcon_env(ws), capture_output=True, text=True, timeout=60)
    found = re.search(r'Summary: (\d+) tests, (\d+) errors, (\d+) failures', summary.stdout)
    assert found, summary.stdout + summary.stderr
    assert int(found.group(1)) == counts['tests'] and found.group(2, 3) == ('0', '0')


def test_package_is_in_ament_index(install):
    marker = install / PACKAGE / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()
    assert (install / PACKAGE / 'share' / PACKAGE / 'package.xml').is_file()


def test_console_scripts_where_ros2_run_looks(install):
    lib = install / PACKAGE / 'lib' / PACKAGE
    scripts = console_scripts()
    assert {'sim_plant', 'pd_controller', 'ccpr_goto', 'ccpr_bringup'} <= scripts
    for name in sorted(scripts):
        path = lib / name
        assert path.is_file(), f'{name} is not installed in {lib}'
        assert os.access(path, os.X_OK), f'{path} is not executable'
        assert path.read_text().startswith('#!'), f'{path} has no interpreter line'


def test_config_and_launch_installed(install):
    share = install / PACKAGE / 'share' / PACKAGE
    assert (share / 'config' / 'ccpr.yaml').is_file()
    for source in sorted((REPO / 'config').glob('*.yaml')):
        assert (share / 'config' / source.name).is_file(), source.name
    for source in sorted((REPO / 'config' / 'scenarios').glob('*.yaml')):
        assert (share / 'config' / 'scenarios' / source.name).is_file(), source.name
    for source in sorted(p for p in (REPO / 'config').iterdir() if p.is_file()):
        assert (share / 'config' / source.name).is_file(), source.name  # layout, rviz, policy
    assert (share / 'LICENSE').is_file() and (share / 'CHANGELOG.rst').is_file()
    launch = sorted(p.name for p in (share / 'launch').glob('*.launch.py'))
    assert launch == ['ccpr.launch.py'], launch


def test_installed_package_imports(install):
    """The installed copy (not the editable source) is importable and finds its config."""
    site = next((install / PACKAGE / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ, PYTHONPATH=str(site),
               AMENT_PREFIX_PATH=str(install / PACKAGE))
    script = ('import ccpr_ros, ccpr_ros.core.rig.config as c;'
              'print(ccpr_ros.__file__); print(c.default_config_path())')
    result = subprocess.run([sys.executable, '-c', script], env=env,
                            capture_output=True, text=True, timeout=60, cwd='/')
    assert result.returncode == 0, result.stderr
    module, config = result.stdout.split()
    assert Path(module).is_relative_to(install), f'imported {module}, not the installed copy'
    assert Path(config).is_file()
