# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""``config/sros2_policy.xml`` against the graph table: every node of the graph has an enclave
``/ccpr/<node>`` of its own; every internal topic is published by exactly the nodes
``ccpr_ros.ros.graph.TOPIC_SOURCES`` names; every topic of the Interfaces table of
doc/design.md is in the policy; and no node publishes a topic it has no business on (checked
against the table's "from" column)."""

from __future__ import annotations

from pathlib import Path
import re
import xml.etree.ElementTree as ElementTree

from ccpr_ros.ros import graph

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / 'config' / 'sros2_policy.xml'
NAMESPACE = '/ccpr'
#: what every node may publish besides its own topics (logging, parameters, its diagnostics)
INFRASTRUCTURE = {'/rosout', '/parameter_events', '/diagnostics'}


def _resolve(name: str, node: str) -> str:
    if name.startswith('/'):
        return name
    if name.startswith('~/'):
        return f'{NAMESPACE}/{node}/{name[2:]}'
    return f'{NAMESPACE}/{name}'


def _policy() -> dict[str, dict[str, set[str]]]:
    """``{enclave path: {'publish'|'subscribe'|'reply'|'request': fully qualified names}}``."""
    root = ElementTree.parse(POLICY).getroot()
    assert root.tag == 'policy' and root.get('version') == '0.2.0'
    enclaves = {}
    for enclave in root.iter('enclave'):
        rules = {'publish': set(), 'subscribe': set(), 'reply': set(), 'request': set(),
                 'nodes': set()}
        for profile in enclave.iter('profile'):
            assert profile.get('ns') == NAMESPACE
            node = profile.get('node')
            rules['nodes'].add(node)
            for group in profile:
                for kind in ('publish', 'subscribe', 'reply', 'request'):
                    if group.get(kind) == 'ALLOW':
                        rules[kind] |= {_resolve(item.text.strip(), node) for item in group}
                    assert group.get(kind) in (None, 'ALLOW'), 'the policy allows, never denies'
        enclaves[enclave.get('path')] = rules
    return enclaves


def _graph_nodes() -> set[str]:
    return (set(graph.PLANTS.values()) | set(graph.CONTROL_NODES) | set(graph.OPERATOR_NODES)
            | {graph.JOY_NODE})


def _interface_names() -> list[str]:
    """The names of the Interfaces table of doc/design.md."""
    text = (ROOT / 'doc' / 'design.md').read_text()
    section = text.split('## Interfaces', 1)[1].split('\n## ', 1)[0]
    names = []
    for row in re.findall(r'^\| `([^|]+?)` \|([^|]*)\|', section, re.M):
        if 'not a ROS topic' in row[1]:
            continue
        names += re.findall(r'[~/\w]+', row[0].replace('`', ' ').replace(',', ' '))
    return names


def test_every_node_of_the_graph_has_an_enclave_of_its_own():
    enclaves = _policy()
    for node in _graph_nodes():
        assert f'{NAMESPACE}/{node}' in enclaves, node
        assert enclaves[f'{NAMESPACE}/{node}']['nodes'] == {node}
    # and the tools that talk to the graph
    assert {'/ccpr/operator', '/ccpr/ccpr_bringup', '/ccpr/ccpr_foxglove',
            '/ccpr/recorder'} <= set(enclaves)


def test_each_internal_topic_has_exactly_the_publishers_of_the_graph_table():
    enclaves = _policy()
    for topic, sources in graph.TOPIC_SOURCES.items():
        if topic == '/diagnostics':  # a publisher per node (each its own status)
            continue
        name = _resolve(topic, '')
        publishers = {path.rsplit('/', 1)[1] for path, rules in enclaves.items()
                      if name in rules['publish']}
        assert publishers == set(sources), (topic, publishers)


def test_every_topic_and_service_of_the_interfaces_table_is_in_the_policy():
    enclaves = _policy()
    names = _interface_names()
    assert len(names) >= 25, names
    everything = set().union(*(r['publish'] | r['subscribe'] | r['reply'] | r['request']
                               for r in enclaves.values()))
    for name in names:
        if name == 'clicked_point':  # read by a live view that sends goals: none here
            assert all('/ccpr/clicked_point' not in r['subscribe'] for r in enclaves.values())
        elif name.startswith('~/'):  # a node's own: answered by some node
            assert any(n.endswith(name[1:]) for n in everything), name
        elif name == '/clock':  # in the graph's namespace (-r /clock:=/<ns>/clock)
            assert f'{NAMESPACE}/clock' in everything
        else:
            assert _resolve(name, '') in everything, name


def test_the_loop_topics_are_published_by_no_tool():
    enclaves = _policy()
    loop = {_resolve(t, '') for t in graph.TOPIC_SOURCES if t != '/diagnostics'}
    for path in ('/ccpr/operator', '/ccpr/ccpr_bringup', '/ccpr/ccpr_foxglove',
                 '/ccpr/recorder'):
        assert not enclaves[path]['publish'] & loop, path
    # the live view and the recorder only read: nothing they publish reaches a node
    for path in ('/ccpr/ccpr_foxglove', '/ccpr/recorder'):
        assert enclaves[path]['publish'] <= INFRASTRUCTURE, enclaves[path]['publish']
    # the operator's commands reach the trajectory generator and look_at only
    commands = enclaves['/ccpr/operator']['publish'] - INFRASTRUCTURE
    assert commands == {'/ccpr/carrier_goal', '/ccpr/carrier_path', '/ccpr/cmd_vel',
                        '/ccpr/camera_target'}
