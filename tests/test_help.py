# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Every console script of setup.py answers ``--help`` at once without starting anything (no
node joins the graph, no bus is opened), and refuses a bad flag with one line and exit code 2."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from tests.support.console_scripts import console_scripts

SCRIPTS = console_scripts()
#: [s] a --help that takes longer has started something (Python and rclpy start-up included)
HELP_BOUND = 20.0


def _run(module: str, *argv: str) -> subprocess.CompletedProcess:
    env = {**os.environ, 'MPLBACKEND': 'Agg'}
    return subprocess.run([sys.executable, '-m', module, *argv], env=env, capture_output=True,
                          text=True, timeout=60)


@pytest.fixture(scope='module')
def graph_watch():
    """A node that lists the graph: a --help must not add a node to it."""
    rclpy = pytest.importorskip('rclpy')
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'helpwatch_{os.getpid()}', context=context)
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('name', sorted(SCRIPTS))
def test_help_answers_at_once_and_starts_nothing(name, graph_watch):
    module = SCRIPTS[name].split(':')[0]
    before = set(graph_watch.get_node_names_and_namespaces())
    started = time.monotonic()
    result = _run(module, '--help')
    took = time.monotonic() - started
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.startswith('usage:'), result.stdout[:500]
    assert took < HELP_BOUND, f'{name} --help took {took:.1f} s'
    assert 'Traceback' not in result.stderr
    # nothing joined the graph meanwhile (a started node would still be announced)
    assert set(graph_watch.get_node_names_and_namespaces()) <= before


@pytest.mark.parametrize('name', sorted(SCRIPTS))
def test_a_bad_flag_is_refused_with_one_line(name):
    module = SCRIPTS[name].split(':')[0]
    result = _run(module, '--no-such-flag')
    assert result.returncode == 2, (result.stdout + result.stderr)[-2000:]
    assert 'Traceback' not in result.stderr, result.stderr[-2000:]
    # argparse's usage, then one line (a tool with a required argument names that one first)
    assert result.stderr.strip().splitlines()[-1].startswith(f'{name}: error:'), \
        result.stderr[-2000:]


def test_node_help_names_purpose_parameters_and_ros_arguments():
    result = _run('ccpr_ros.nodes.sim_plant', '--help')
    text = result.stdout
    assert 'simulated rig' in text  # the module docstring's first paragraph
    assert 'initial_position' in text and 'section /**/sim_plant' in text
    assert '-r __ns:=' in text and '--params-file' in text and '-r __node:=' in text
    driver = _run('ccpr_ros.nodes.can_driver', '-h').stdout
    assert 'can.* keys' in driver
    bad = _run('ccpr_ros.nodes.can_driver', '--ros-args', '-r')
    assert bad.returncode == 2 and 'bad ROS arguments' in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr
