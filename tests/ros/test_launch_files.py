# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The launch files, checked without ``launch``/``launch_ros`` (no wheels exist for them).

Each ``launch/*.launch.py`` is parsed, then evaluated against tiny stand-in modules put into
``sys.modules``: they record every ``Node(...)`` and ``DeclareLaunchArgument(...)`` and resolve
``FindPackageShare('ccpr_ros')`` to the source tree, whose ``config/`` and ``launch/`` folders are
installed as they are to ``share/ccpr_ros``. The checks are what ``ros2 launch`` would trip on:
an executable that ``setup.py`` does not install, a parameter file that does not exist, a
``LaunchConfiguration`` nobody declares.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path
import sys
import types

import pytest

REPO = Path(__file__).resolve().parents[2]
LAUNCH_DIR = REPO / 'launch'
LAUNCH_FILES = sorted(LAUNCH_DIR.glob('*.launch.py'))
USUAL_ARGUMENTS = {'params_file', 'namespace', 'use_sim_time', 'log_level'}


class Recorder:
    """What one evaluation of a launch file created."""

    def __init__(self) -> None:
        self.nodes: list[dict] = []
        self.arguments: dict[str, dict] = {}
        self.configurations: set[str] = set()
        self.packages: set[str] = set()


class LaunchConfiguration:
    def __init__(self, name, default=None):
        RECORDER.configurations.add(name)
        self.name = name

    def __repr__(self) -> str:
        return f'LaunchConfiguration({self.name!r})'


class FindPackageShare:
    def __init__(self, package):
        RECORDER.packages.add(package)
        self.package = package

    def resolve(self) -> Path:
        # The source tree mirrors share/<package> for config/ and launch/ (see setup.py).
        return REPO if self.package == 'ccpr_ros' else Path('/nonexistent') / self.package


class PathJoinSubstitution:
    def __init__(self, parts):
        self.parts = list(parts)

    def resolve(self) -> Path:
        path = Path()
        for part in self.parts:
            path = path / (part.resolve() if hasattr(part, 'resolve') else Path(part))
        return path


class DeclareLaunchArgument:
    def __init__(self, name, default_value=None, description=None, choices=None, **kwargs):
        RECORDER.arguments[name] = {'default_value': default_value,
                                    'description': description, 'choices': choices}


class Node:
    def __init__(self, **kwargs):
        RECORDER.nodes.append(kwargs)


class LifecycleNode(Node):
    def __init__(self, **kwargs):
        super().__init__(lifecycle=True, **kwargs)


class _Recorded:
    """EmitEvent, RegisterEventHandler, ChangeState, OnStateTransition: kept as given."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchDescription(list):
    pass


class _Condition:
    def __init__(self, expression):
        self.expression = expression


RECORDER = Recorder()


def stand_in_modules() -> dict[str, types.ModuleType]:
    def module(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        return mod

    return {
        'launch': module('launch', LaunchDescription=LaunchDescription),
        'launch.actions': module('launch.actions', DeclareLaunchArgument=DeclareLaunchArgument,
                                 EmitEvent=_Recorded, RegisterEventHandler=_Recorded),
        'launch.events': module('launch.events', matches_action=lambda action: action),
        'launch.substitutions': module(
            'launch.substitutions', LaunchConfiguration=LaunchConfiguration,
            PathJoinSubstitution=PathJoinSubstitution),
        'launch.conditions': module('launch.conditions', IfCondition=_Condition,
                                    UnlessCondition=_Condition),
        'launch_ros': module('launch_ros'),
        'launch_ros.actions': module('launch_ros.actions', Node=Node,
                                     LifecycleNode=LifecycleNode),
        'launch_ros.event_handlers': module('launch_ros.event_handlers',
                                            OnStateTransition=_Recorded),
        'launch_ros.events': module('launch_ros.events'),
        'launch_ros.events.lifecycle': module('launch_ros.events.lifecycle',
                                              ChangeState=_Recorded),
        'launch_ros.substitutions': module('launch_ros.substitutions',
                                           FindPackageShare=FindPackageShare),
    }


def evaluate(path: Path, monkeypatch) -> tuple[Recorder, object]:
    global RECORDER
    RECORDER = Recorder()
    for name, mod in stand_in_modules().items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location(path.name.replace('.', '_'), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    return RECORDER, description


def console_scripts() -> set[str]:
    """Names of the console scripts setup.py installs (read statically, setup() is not run)."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                and isinstance(node.targets[0], ast.Name) and node.targets[0].id in ('NODES',
                                                                                    'TOOLS'):
            value = ast.literal_eval(node.value)
            names |= set(value)
    assert names, 'no NODES/TOOLS found in setup.py'
    return names


def node_parameter_files(node: dict) -> list[Path]:
    files = []
    for entry in node.get('parameters', []):
        if isinstance(entry, dict):
            continue
        if isinstance(entry, LaunchConfiguration):
            default = RECORDER.arguments[entry.name]['default_value']
            files.append(default.resolve() if hasattr(default, 'resolve') else Path(default))
        elif hasattr(entry, 'resolve'):
            files.append(entry.resolve())
        else:
            files.append(Path(entry))
    return files


def test_both_launch_files_exist():
    assert {p.name for p in LAUNCH_FILES} >= {'sim.launch.py', 'hardware.launch.py'}


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_parses_and_has_entry_point(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    functions = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)]
    assert 'generate_launch_description' in functions
    assert path.read_text().startswith('# Copyright 2026 The ccpr_ros authors.')


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_nodes_arguments_and_files(path: Path, monkeypatch):
    recorder, description = evaluate(path, monkeypatch)
    assert isinstance(description, LaunchDescription)
    assert recorder.nodes, 'no Node(...) in the launch file'

    scripts = console_scripts()
    for node in recorder.nodes:
        assert node['package'] == 'ccpr_ros'
        assert node['executable'] in scripts, \
            f"{node['executable']} is not a console script of setup.py ({sorted(scripts)})"
        assert node.get('namespace') is not None
        for file in node_parameter_files(node):
            assert file.is_file(), f"{node['executable']}: parameter file {file} does not exist"
            assert file.parent == REPO / 'config', f'{file} is not installed from config/'

    undeclared = recorder.configurations - set(recorder.arguments)
    assert not undeclared, f'LaunchConfiguration used but never declared: {sorted(undeclared)}'
    assert USUAL_ARGUMENTS <= set(recorder.arguments)
    for name, argument in recorder.arguments.items():
        assert argument['description'], f'argument {name} has no description'
        assert argument['default_value'] is not None, f'argument {name} has no default'
    assert recorder.arguments['namespace']['default_value'] == 'ccpr'
    assert recorder.packages <= {'ccpr_ros'}


def test_sim_graph(monkeypatch):
    recorder, _ = evaluate(LAUNCH_DIR / 'sim.launch.py', monkeypatch)
    executables = sorted(n['executable'] for n in recorder.nodes)
    assert executables == sorted(['trajectory_generator', 'inverse_kinematics',
                                  'pd_controller', 'sim_plant'])
    assert recorder.arguments['model']['default_value'] in ('elastic', 'paper')
    sim = next(n for n in recorder.nodes if n['executable'] == 'sim_plant')
    overrides = [e for e in sim['parameters'] if isinstance(e, dict)]
    assert any(isinstance(o.get('plant.model'), LaunchConfiguration) for o in overrides)


def test_hardware_graph(monkeypatch):
    recorder, _ = evaluate(LAUNCH_DIR / 'hardware.launch.py', monkeypatch)
    executables = sorted(n['executable'] for n in recorder.nodes)
    assert executables == sorted(['trajectory_generator', 'inverse_kinematics',
                                  'pd_controller', 'can_driver'])
    driver = next(n for n in recorder.nodes if n['executable'] == 'can_driver')
    names = {f.name for f in node_parameter_files(driver)}
    assert names == {'ccpr.yaml', 'can_bus.yaml'}
    # a managed node: configured at start, activated once inactive
    assert driver.get('lifecycle')
    from lifecycle_msgs.msg import Transition
    _, description = evaluate(LAUNCH_DIR / 'hardware.launch.py', monkeypatch)
    events = [e for e in description if isinstance(e, _Recorded)]
    emitted = [e.kwargs['event'].kwargs['transition_id'] for e in events if 'event' in e.kwargs]
    assert emitted == [Transition.TRANSITION_CONFIGURE]
    handler = next(e.args[0] for e in events if e.args)
    assert handler.kwargs['goal_state'] == 'inactive'
    then = handler.kwargs['entities'][0].kwargs['event'].kwargs['transition_id']
    assert then == Transition.TRANSITION_ACTIVATE
