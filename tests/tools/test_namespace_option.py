# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Every tool that takes ``--namespace`` refuses a namespace rcl cannot parse, before start."""

import importlib
import random
import string

import pytest

from ccpr_ros.ros import graph

#: each tool's ``main`` and the arguments it needs besides ``--namespace`` (the live view's
#: takes the whole command line, program name first)
TOOLS = {'bringup': ['sim'], 'ctl': ['status'], 'demo': [], 'goto': ['1.2', '0.9', '-0.9'],
         'live_view': ['ccpr_foxglove'], 'record': ['bag'], 'replay': ['bag']}


@pytest.mark.parametrize('tool', sorted(TOOLS))
@pytest.mark.parametrize('namespace', ['a b', 'ünï'])
def test_every_tool_refuses_a_namespace_rcl_cannot_parse(tool, namespace, capsys):
    pytest.importorskip('rclpy')
    module = importlib.import_module(f'ccpr_ros.tools.{tool}')
    with pytest.raises(SystemExit) as stop:
        module.main([*TOOLS[tool], '--namespace', namespace])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f'argument --namespace: namespace {namespace!r} is not a ROS namespace' in err, err


def test_the_check_follows_rcl_rules():
    pytest.importorskip('rclpy')
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace
    rng = random.Random(22)
    alphabet = string.ascii_letters[:6] + '019_/ .ü-~{}'
    cases = ['ccpr', '/', '', 'rig_a/ccpr', '_x', 'x_', 'a/1b', 'a/', '//a', '~', 'a{b}']
    cases += [''.join(rng.choice(alphabet) for _ in range(rng.randint(1, 12)))
              for _ in range(2000)]
    for namespace in cases:
        ns = graph.normalized_namespace(namespace)
        try:
            rcl_takes = validate_namespace(ns)
        except InvalidNamespaceException:
            rcl_takes = False
        ours = graph.namespace_problem(namespace) is None
        if '__' in ns:
            assert not ours, namespace  # stricter than rcl: rcl's reserved tokens
        else:
            assert ours == rcl_takes, (namespace, ours, rcl_takes)


def test_a_namespace_too_long_for_the_graph_names_is_refused():
    longest = 'a' * (graph.NAMESPACE_MAX - 1)
    assert graph.namespace_problem(longest) is None
    problem = graph.namespace_problem(longest + 'a')
    assert f'at most {graph.NAMESPACE_MAX}' in problem
    # the longest graph name below the longest namespace still fits rcl's topic names
    assert len(f'/{longest}/trajectory_generator/set_parameters_atomically') \
        <= graph.TOPIC_NAME_MAX
