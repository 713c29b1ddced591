# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The shipped viewer configs: config/foxglove_layout.json is what ``ccpr_foxglove
--write-layout`` writes (so the two cannot drift), and config/ccpr.rviz shows the same topics in
the rig's frame. That a running graph offers every topic the layout reads is checked against a
real graph in tests/integration/test_live_view.py."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from ccpr_ros.core.rig.config import load_rig
from tests import REPO_ROOT  # noqa: E402

REPO = REPO_ROOT


def layout_topics(document: dict) -> dict[str, set[str]]:
    """The topics a Foxglove layout reads and publishes: ``{'read': ..., 'publish': ...}``."""
    read, publish = set(), set()

    def walk(node):
        if isinstance(node, dict):
            config = node.get('config') or {}
            kind = node.get('panelType')
            if kind == 'ThreeDee':
                read.update(config.get('topics', {}))
                publish.add(config['publish']['pointTopic'])
            elif kind == 'Plot':
                read.update(path['value'].split('.')[0] for path in config['paths'])
            elif kind == 'Publish':
                publish.add(config['topicName'])
            elif kind == 'DiagnosticsSummary':
                read.add(config['topicToRender'])
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)
    walk(document)
    return {'read': read, 'publish': publish}


def test_shipped_layout_is_the_generated_one():
    live_view = pytest.importorskip('ccpr_ros.tools.live_view')
    shipped = (REPO / 'config' / 'foxglove_layout.json').read_text()
    assert shipped == live_view.layout_json('ccpr'), \
        'config/foxglove_layout.json is stale: ccpr_foxglove --write-layout it'
    topics = layout_topics(json.loads(shipped))
    assert topics['read'] == {'/ccpr/markers', '/ccpr/planned_path', '/ccpr/tracking_error',
                              '/ccpr/motor_commands', '/ccpr/cable_states', '/diagnostics'}
    assert topics['publish'] == {'/ccpr/clicked_point', '/ccpr/carrier_goal'}
    assert {f'/ccpr/{name}' for name in live_view.CLIENT_TOPICS} == topics['publish']


def test_rviz_config_shows_the_rig_in_its_frame():
    config = yaml.safe_load((REPO / 'config' / 'ccpr.rviz').read_text())
    manager = config['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == load_rig().world_frame
    displays = {d['Class']: d for d in manager['Displays']}
    assert displays['rviz_default_plugins/MarkerArray']['Topic']['Value'] == '/ccpr/markers'
    assert displays['rviz_default_plugins/Path']['Topic']['Value'] == '/ccpr/planned_path'
    tools = {t['Class']: t for t in manager['Tools']}
    assert tools['rviz_default_plugins/PublishPoint']['Topic']['Value'] == '/ccpr/clicked_point'
