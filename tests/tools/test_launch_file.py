# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""The launch file, checked without ``launch``/``launch_ros`` (no wheels exist for them).

``launch/ccpr.launch.py`` is parsed, then evaluated against tiny stand-in modules put into
``sys.modules``: they record every action and resolve ``FindPackageShare('ccpr_ros')`` to the
source tree, whose ``config/`` and ``launch/`` folders are installed as they are to
``share/ccpr_ros``. Its ``OpaqueFunction`` is then run with the launch arguments of each case,
as ``ros2 launch`` would, and what it builds is compared with the processes ``ccpr_bringup``
starts for the same options: executables in start order, namespace, remappings, parameter files
in order, parameter overrides, log level, the recorder. Both read ``ccpr_ros.ros.graph``; this
checks that neither adds or drops anything on the way to the processes. Also checked: what
``ros2 launch`` would trip on (an executable ``setup.py`` does not install, a parameter file
that does not exist, an undeclared ``LaunchConfiguration``), that every graph node shuts the
launch down when it exits (the recorder does not), and that ROS arguments go through
``ros_arguments=``, not ``arguments=['--ros-args', ...]``.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path
import sys
import types

import pytest

from ccpr_ros.ros import graph
from ccpr_ros.tools import bringup
from tests import REPO_ROOT  # noqa: E402

REPO = REPO_ROOT
LAUNCH_FILE = REPO / 'launch' / 'ccpr.launch.py'
OVERRIDES = '/proc/self/fd/99'  # bringup's in-memory overrides file, as its nodes see it


class Recorder:
    """What one evaluation of the launch file created."""

    def __init__(self) -> None:
        self.actions: list = []
        self.arguments: dict[str, 'DeclareLaunchArgument'] = {}
        self.configurations: set[str] = set()
        self.packages: set[str] = set()


RECORDER = Recorder()


class Context:
    def __init__(self, configurations: dict[str, str]) -> None:
        self.launch_configurations = configurations


def perform(value, context: Context) -> str:
    return value.perform(context) if hasattr(value, 'perform') else str(value)


class LaunchConfiguration:
    def __init__(self, name, default=None):
        RECORDER.configurations.add(name)
        self.name = name

    def perform(self, context: Context) -> str:
        return context.launch_configurations[self.name]


class FindPackageShare:
    def __init__(self, package):
        RECORDER.packages.add(package)
        self.package = package

    def perform(self, context: Context) -> str:
        # The source tree mirrors share/<package> for config/ and launch/ (see setup.py).
        return str(REPO if self.package == 'ccpr_ros' else Path('/nonexistent') / self.package)


class PathJoinSubstitution:
    def __init__(self, parts):
        self.parts = list(parts)

    def perform(self, context: Context) -> str:
        return str(Path(*(perform(part, context) for part in self.parts)))


class Action:
    def __init__(self, **kwargs):
        self.kwargs = kwargs
        RECORDER.actions.append(self)


class DeclareLaunchArgument(Action):
    def __init__(self, name, default_value=None, description=None, choices=None):
        super().__init__(name=name, default_value=default_value, description=description,
                         choices=choices)
        self.name, self.default_value = name, default_value
        self.description, self.choices = description, choices
        RECORDER.arguments[name] = self


class Node(Action):
    pass


class ExecuteProcess(Action):
    pass


class OpaqueFunction(Action):
    def __init__(self, function):
        super().__init__(function=function)
        self.function = function


class RegisterEventHandler(Action):
    def __init__(self, event_handler):
        super().__init__(event_handler=event_handler)
        self.event_handler = event_handler


class OnProcessExit:
    def __init__(self, target_action, on_exit):
        self.target_action, self.on_exit = target_action, on_exit


class Shutdown(Action):
    def __init__(self, reason=''):
        super().__init__(reason=reason)
        self.reason = reason


class LifecycleNode(Node):
    def __init__(self, **kwargs):
        super().__init__(lifecycle=True, **kwargs)


class EmitEvent(Action):
    pass


class _Recorded:
    """ChangeState, OnStateTransition: kept as given."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchDescription(list):
    pass


def stand_in_modules() -> dict[str, types.ModuleType]:
    def module(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        return mod

    return {
        'launch': module('launch', LaunchDescription=LaunchDescription),
        'launch.actions': module(
            'launch.actions', DeclareLaunchArgument=DeclareLaunchArgument,
            ExecuteProcess=ExecuteProcess, OpaqueFunction=OpaqueFunction,
            RegisterEventHandler=RegisterEventHandler, Shutdown=Shutdown, EmitEvent=EmitEvent),
        'launch.events': module('launch.events', matches_action=lambda action: action),
        'launch.event_handlers': module('launch.event_handlers', OnProcessExit=OnProcessExit),
        'launch.substitutions': module(
            'launch.substitutions', LaunchConfiguration=LaunchConfiguration,
            PathJoinSubstitution=PathJoinSubstitution),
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


class Launched:
    """The description and what its OpaqueFunction built for some launch arguments."""

    def __init__(self, description, actions, context) -> None:
        self.description, self.actions, self.context = description, actions, context
        self.nodes = [a for a in actions if isinstance(a, Node)]
        self.processes = [a for a in actions if isinstance(a, ExecuteProcess)]
        self.handlers = [a.event_handler for a in actions if isinstance(a, RegisterEventHandler)
                         and isinstance(a.event_handler, OnProcessExit)]


def launch(monkeypatch, **given: str) -> Launched:
    """Evaluate the launch file as ``ros2 launch ccpr_ros ccpr.launch.py key:=value ...``."""
    global RECORDER
    RECORDER = Recorder()
    for name, mod in stand_in_modules().items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location('ccpr_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    unknown = set(given) - set(RECORDER.arguments)
    assert not unknown, f'not launch arguments: {sorted(unknown)}'
    context = Context({})
    for name, argument in RECORDER.arguments.items():
        text = given.get(name, perform(argument.default_value, context))
        if argument.choices is not None:
            assert text in argument.choices, f'{name}:={text} is not one of {argument.choices}'
        context.launch_configurations[name] = text
    opaque = [e for e in description if isinstance(e, OpaqueFunction)]
    assert len(opaque) == 1
    actions = opaque[0].function(context)
    return Launched(description, actions, context)


def launch_plan(launched: Launched) -> list[dict]:
    """What each launched node process gets, in launch order."""
    plan = []
    for node in launched.nodes:
        kwargs = node.kwargs
        files = [Path(p) for p in kwargs['parameters'] if isinstance(p, str)]
        dicts = [p for p in kwargs['parameters'] if isinstance(p, dict)]
        assert len(dicts) <= 1 and all(isinstance(p, (str, dict)) for p in kwargs['parameters'])
        assert kwargs['name'] == kwargs['executable']
        plan.append({
            'executable': kwargs['executable'], 'namespace': kwargs['namespace'],
            'remappings': [tuple(r) for r in kwargs['remappings']], 'files': files,
            'parameters': dicts[0] if dicts else {},
            'log_level': _option(kwargs['ros_arguments'], '--log-level')})
    return plan


def _option(arguments: list[str], flag: str) -> str:
    return arguments[arguments.index(flag) + 1]


def bringup_plan(argv: list[str]) -> list[dict]:
    """What each node process ``ccpr_bringup argv`` starts gets, in start order."""
    args = bringup.parse_args(argv)
    nodes = bringup.graph_nodes(args)
    sections = graph.overrides_document(nodes)
    plan = []
    for node in nodes:
        command = bringup.node_command(args, node, OVERRIDES)
        assert command[1:3] == ['-m', f'ccpr_ros.nodes.{node.name}']
        ros = command[command.index('--ros-args') + 1:]
        remaps = [tuple(ros[i + 1].split(':=')) for i, x in enumerate(ros) if x == '-r']
        files = [ros[i + 1] for i, x in enumerate(ros) if x == '--params-file']
        assert files[-1] == OVERRIDES  # the overrides come last, so they win
        namespace = [target for source, target in remaps if source == '__ns']
        assert len(namespace) == 1
        plan.append({
            'executable': node.name, 'namespace': namespace[0],
            'remappings': [r for r in remaps if r[0] != '__ns'],
            'files': [Path(f) for f in files[:-1]],
            'parameters': sections.get(f'/**/{node.name}', {}).get('ros__parameters', {}),
            'log_level': _option(ros, '--log-level')})
    return plan


CASES = {
    # id: (launch arguments, ccpr_bringup arguments)
    'sim': ({}, ['sim']),
    'sim-lockstep-paper': ({'lockstep': 'true', 'model': 'paper', 'namespace': 'rig2'},
                           ['sim', '--lockstep', '--model', 'paper', '--namespace', 'rig2']),
    'sim-real-time-factor': ({'real_time_factor': '2.5', 'log_level': 'debug'},
                             ['sim', '--real-time-factor', '2.5', '--log-level', 'debug']),
    'sim_can': ({'mode': 'sim_can'}, ['sim_can']),
    'sim_can-lockstep': ({'mode': 'sim_can', 'lockstep': 'true', 'namespace': '/a/b/'},
                         ['sim_can', '--lockstep', '--namespace', '/a/b/']),
    'hardware': ({'mode': 'hardware', 'model': 'elastic'},
                 ['hardware', '--model', 'elastic']),
    'sim-joy': ({'joy': 'true'}, ['sim', '--joy']),
    'sim-lockstep-joy': ({'lockstep': 'true', 'joy': 'true', 'namespace': 'rig3'},
                         ['sim', '--lockstep', '--joy', '--namespace', 'rig3']),
}


@pytest.mark.parametrize('case', CASES, ids=list(CASES))
def test_launch_file_and_bringup_start_the_same_graph(case, monkeypatch):
    given, argv = CASES[case]
    launched = launch(monkeypatch, **given)
    ours, theirs = launch_plan(launched), bringup_plan(argv)
    assert ours == theirs
    # And it is the graph of the table, which the other tests run.
    args = bringup.parse_args(argv)
    # look_at always, teleop_joy with joy:=true / --joy only, after the control nodes
    operators = ['look_at', *(['teleop_joy'] if args.joy else [])]
    assert [p['executable'] for p in ours] == [graph.PLANTS[args.mode], *graph.CONTROL_NODES,
                                               *operators]
    clock = [p['remappings'] for p in ours]
    on_sim_clock = graph.sim_clock(args.lockstep, args.real_time_factor)
    expected = [('/clock', graph.clock_topic(args.namespace))] if on_sim_clock else []
    assert clock == [expected] * len(ours)  # teleop_joy stamps cmd_vel on the graph's clock
    sim_time = [p['parameters'].get('use_sim_time', False) for p in ours]
    assert sim_time == [False, *[on_sim_clock] * (len(ours) - 1)]
    assert ours[0]['parameters'].get('lockstep', False) == args.lockstep
    shipped = {f.name for p in ours for f in p['files'] if f.parent == REPO / 'config'}
    assert shipped == ({'ccpr.yaml', 'can_bus.yaml'} if args.mode != 'sim' else {'ccpr.yaml'})


def test_the_example_clock_remap():
    nodes = graph.graph_nodes('sim', 'rig2', lockstep=True)
    assert all(n.remappings == (('/clock', '/rig2/clock'),) for n in nodes)
    assert graph.graph_nodes('sim', 'rig2')[0].remappings == ()
    assert graph.clock_topic('/') == '/clock' and graph.clock_topic('/a/b/') == '/a/b/clock'


def test_every_motion_node_shuts_the_launch_down_and_the_others_do_not(monkeypatch,
                                                                        tmp_path):
    """The plant, controller, inverse kinematics and planner shut the launch down when they
    exit; look_at, teleop_joy and the recorder do not (ccpr_bringup: named, the graph runs on)."""
    folder = str(tmp_path / 'bag')
    launched = launch(monkeypatch, mode='hardware', record=folder, joy='true')
    targets = {id(h.target_action): h for h in launched.handlers}
    critical = [n for n in launched.nodes if n.kwargs['executable'] not in
                ('look_at', 'teleop_joy')]
    assert [n.kwargs['executable'] for n in critical] == ['can_driver', *graph.CONTROL_NODES]
    assert len(launched.nodes) == len(critical) + 2
    for node in critical:
        handler = targets.pop(id(node))
        reply = handler.on_exit(types.SimpleNamespace(returncode=3), launched.context)
        assert [type(a) for a in reply] == [Shutdown]
        assert reply[0].reason == f"{node.kwargs['executable']} exited with code 3"
    assert not targets, 'an exit handler for something that is not a motion node'
    assert {n.name for n in graph.graph_nodes('sim', joy=True) if not n.critical} == {
        'look_at', 'teleop_joy'}
    # The recorder: the same command as ccpr_bringup --record, started first, not critical.
    (recorder,) = launched.processes
    assert recorder.kwargs['cmd'] == [sys.executable, '-m', 'ccpr_ros.ros.bag.recorder', folder]
    assert launched.actions.index(recorder) < launched.actions.index(launched.nodes[0])
    args = bringup.parse_args(['hardware', '--record', folder])
    clock = graph.clock_topic(args.namespace) if graph.sim_clock(
        args.lockstep, args.real_time_factor) else None
    command = [sys.executable, *graph.recorder_arguments(args.record, clock)]
    assert command == recorder.kwargs['cmd']
    assert not launch(monkeypatch).processes  # record:= empty: no recorder


def test_ros_arguments_not_arguments(monkeypatch):
    for mode in graph.MODES:
        for node in launch(monkeypatch, mode=mode).nodes:
            assert 'arguments' not in node.kwargs, 'ROS arguments go to ros_arguments='
            assert '--ros-args' not in node.kwargs['ros_arguments']  # launch_ros adds it
            # namespace= and remappings= carry those: nothing launch_ros does not know of
            assert not {'-r', '--remap', '-p', '--param'} & set(node.kwargs['ros_arguments'])
    tree = ast.parse(LAUNCH_FILE.read_text())
    assert not [k for k in ast.walk(tree) if isinstance(k, ast.keyword) and k.arg == 'arguments']
    assert not [c for c in ast.walk(tree)
                if isinstance(c, ast.Constant) and c.value == '--ros-args']


@pytest.mark.parametrize('given, message', [
    ({'mode': 'hardware', 'real_time_factor': '2'}, 'real_time_factor applies to mode sim only'),
    ({'mode': 'sim_can', 'real_time_factor': '2'}, 'real_time_factor applies to mode sim only'),
    ({'real_time_factor': 'fast'}, "real_time_factor must be a number, got 'fast'"),
    ({'real_time_factor': '-1'}, 'real_time_factor must be > 0, got -1.0'),
])
def test_bad_combinations_are_refused_with_the_bringup_message(given, message, monkeypatch):
    with pytest.raises(ValueError, match=message):
        launch(monkeypatch, **given)


def test_bringup_refuses_the_same_combinations(capsys):
    for argv, message in ((['hardware', '--real-time-factor', '2'], 'mode sim only'),
                          (['sim_can', '--real-time-factor', '2'], 'mode sim only'),
                          (['sim', '--real-time-factor', '0'], 'must be > 0')):
        with pytest.raises(SystemExit):
            bringup.parse_args(argv)
        assert message in capsys.readouterr().err


def test_parses_and_has_entry_point():
    tree = ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))
    functions = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)]
    assert 'generate_launch_description' in functions
    assert LAUNCH_FILE.read_text().startswith('# Copyright 2026 The ccpr_ros authors.')
    assert sorted(p.name for p in LAUNCH_FILE.parent.iterdir()
                  if p.suffix == '.py') == ['ccpr.launch.py'], 'one launch file'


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


@pytest.mark.parametrize('mode', graph.MODES)
def test_nodes_arguments_and_files(mode, monkeypatch):
    launched = launch(monkeypatch, mode=mode)
    assert isinstance(launched.description, LaunchDescription)
    scripts = console_scripts()
    for node in launched.nodes:
        kwargs = node.kwargs
        assert kwargs['package'] == 'ccpr_ros'
        assert kwargs['executable'] in scripts, \
            f"{kwargs['executable']} is not a console script of setup.py ({sorted(scripts)})"
        # name and namespace given: launch_ros then writes the parameter dictionary under the
        # node's full name, which wins over the params_file's /**/<node> sections
        assert kwargs['name'] and kwargs['namespace'] == '/ccpr'
        for file in (Path(p) for p in kwargs['parameters'] if isinstance(p, str)):
            assert file.is_file(), f"{kwargs['executable']}: parameter file {file} is missing"
            assert file.parent == REPO / 'config', f'{file} is not installed from config/'
    undeclared = RECORDER.configurations - set(RECORDER.arguments)
    assert not undeclared, f'LaunchConfiguration used but never declared: {sorted(undeclared)}'
    assert {'mode', 'model', 'lockstep', 'namespace', 'params_file', 'record',
            'log_level', 'joy'} <= set(RECORDER.arguments)
    assert RECORDER.arguments['joy'].default_value == 'false'  # no gamepad: no teleop_joy
    for name, argument in RECORDER.arguments.items():
        assert argument.description, f'argument {name} has no description'
        assert argument.default_value is not None, f'argument {name} has no default'
    assert RECORDER.arguments['namespace'].default_value == 'ccpr'
    assert RECORDER.packages <= {'ccpr_ros'}


def test_the_driver_is_a_managed_node_configured_then_activated(monkeypatch):
    """can_driver is a lifecycle node: the launch file configures it at start and activates it
    once it is inactive, as ccpr_bringup does (ccpr_ros.ros.lifecycle)."""
    from lifecycle_msgs.msg import Transition
    launched = launch(monkeypatch, mode='hardware')
    driver = next(n for n in launched.nodes if n.kwargs['executable'] == 'can_driver')
    assert driver.kwargs.get('lifecycle') and 'can_driver' in graph.MANAGED
    emitted = [a for a in RECORDER.actions if isinstance(a, EmitEvent)]
    transitions = [e.kwargs['event'].kwargs['transition_id'] for e in emitted]
    assert transitions[-1] == Transition.TRANSITION_CONFIGURE
    handlers = [a.event_handler for a in RECORDER.actions if isinstance(a, RegisterEventHandler)
                and isinstance(a.event_handler, _Recorded)]
    (handler,) = handlers
    assert handler.kwargs['target_lifecycle_node'] is driver
    assert handler.kwargs['goal_state'] == 'inactive'
    then = handler.kwargs['entities'][0].kwargs['event'].kwargs['transition_id']
    assert then == Transition.TRANSITION_ACTIVATE
    for mode in ('sim', 'sim_can'):
        launched = launch(monkeypatch, mode=mode)
        assert not any(n.kwargs.get('lifecycle') for n in launched.nodes), mode
