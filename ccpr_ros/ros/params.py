# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Declare every node parameter from the core's spec tables and validate it with the core.

One table describes each key: :data:`ccpr_ros.core.rig.config.PARAMETERS` for the rig (the ``/**``
section of ``config/ccpr.yaml``) and :data:`ccpr_ros.ros.node_settings.NODE_PARAMETERS` for the
few per-node settings (``/**/<node>:`` sections). Defaults are read from the shipped
``ccpr.yaml``, so a node started with no parameter file runs the shipped rig; a file given with
``--ros-args --params-file F`` overrides them. Values are checked by the core
(:func:`~ccpr_ros.core.rig.config.rig_from_params`), so a bad value is refused with the same message
in a node, in a test and in ``ccpr_scenario``.
"""

from __future__ import annotations

import array
import functools
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                 SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ccpr_ros.core.rig.config import (default_config_path, flatten, ParamSpec, read_parameter_file,
                                      Rig, rig_from_params, SPEC_BY_KEY, PARAMETERS)
from ccpr_ros.core.rig.errors import ConfigError
from ccpr_ros.core.rig.files import load_yaml_file
from ccpr_ros.ros.node_settings import check_spec_value, NODE_PARAMETERS, rig_keys

_ROS_TYPES = {
    'float': Parameter.Type.DOUBLE,
    'int': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL,
    'str': Parameter.Type.STRING,
    'float_list': Parameter.Type.DOUBLE_ARRAY,
    'int_list': Parameter.Type.INTEGER_ARRAY,
    'str_list': Parameter.Type.STRING_ARRAY,
}
#: The open side of a one-sided range: FloatingPointRange needs two ends, and infinity is what
#: ROS tools write there (generate_parameter_library's rclpy code for gt/lt bounds), so
#: ``ros2 param describe`` shows ``Max value: inf`` rather than 1.79769e+308. rclpy checks
#: ``min < value < max``; infinity itself is then refused by the core (values must be finite).
_OPEN = math.inf


@functools.lru_cache(maxsize=None)
def _shipped_sections(path: str) -> dict[str, dict[str, Any]]:
    """The sections of a parameter file, by node name (``'/**'`` for the wildcard)."""
    document = load_yaml_file(path, 'parameter file')
    sections: dict[str, dict[str, Any]] = {}
    for name, body in (document or {}).items():
        if isinstance(body, Mapping) and isinstance(body.get('ros__parameters'), Mapping):
            # '/**/sim_plant', '/sim_plant' and 'sim_plant' all name the node sim_plant.
            key = name if name == '/**' else name.rsplit('/', 1)[-1]
            sections.setdefault(key, {}).update(flatten(body['ros__parameters']))
    return sections


def file_sections(path: str | Path) -> dict[str, dict[str, Any]]:
    """Flat parameters of every section of a parameter file, by node name (``'/**'`` too).

    :raises ConfigError: if the file cannot be read.
    """
    return {name: dict(values) for name, values in _shipped_sections(str(path)).items()}


def shipped_rig_defaults() -> dict[str, Any]:
    """Flat ``/**`` parameters of the shipped ``ccpr.yaml`` (the defaults of every node)."""
    return dict(read_parameter_file(default_config_path()))


def shipped_node_defaults(node_name: str) -> dict[str, Any]:
    """Flat parameters of the shipped ``ccpr.yaml`` section of one node."""
    return dict(_shipped_sections(str(default_config_path())).get(node_name, {}))


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """A ``ParameterDescriptor`` for one spec: description with bounds, range, read_only."""
    text = spec.description
    if spec.choices:
        text += f"; one of {', '.join(spec.choices)}"
    if spec.length is not None:
        text += f'; {spec.length} elements'
    if spec.positive:
        text += '; > 0'
    desc = ParameterDescriptor(description=text, read_only=not spec.live)
    if spec.kind == 'float' and (spec.low is not None or spec.high is not None or spec.positive):
        low = spec.low if spec.low is not None else (0.0 if spec.positive else -_OPEN)
        high = spec.high if spec.high is not None else _OPEN
        desc.floating_point_range = [FloatingPointRange(from_value=low, to_value=high)]
    if spec.kind == 'int' and spec.low is not None and spec.high is not None:
        desc.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                           step=1)]
    if spec.kind in ('float', 'float_list') and spec.low is not None:
        upper = f', <= {spec.high}' if spec.high is not None else ''
        desc.additional_constraints = f'>= {spec.low}{upper}'
    return desc


def python_value(value: Any) -> Any:
    """A parameter value as plain Python (``array.array`` from rclpy becomes a list)."""
    if isinstance(value, array.array):
        return value.tolist()
    return value


def _declare(node: Node, specs: Iterable[ParamSpec], defaults: Mapping[str, Any],
             where: str) -> dict[str, Any]:
    """Declare each spec with its default and return the values the node ended up with."""
    values: dict[str, Any] = {}
    for spec in specs:
        if spec.key not in defaults:
            raise ConfigError(f'{spec.key} has no default in {where}')
        default = defaults[spec.key]
        if spec.kind == 'float' and isinstance(default, int) and not isinstance(default, bool):
            default = float(default)
        if spec.kind == 'float_list':
            default = [float(v) for v in default]
        # An empty list default would be typed BYTE_ARRAY by rclpy: declare the type instead.
        initial = _ROS_TYPES[spec.kind] if isinstance(default, list) and not default else default
        try:
            parameter = node.declare_parameter(spec.key, initial, descriptor(spec))
        except InvalidParameterTypeException:
            given = _override(node, spec.key)
            hint = ' (write numbers with a decimal point, e.g. 5.0)' if 'float' in spec.kind \
                else ''
            raise ConfigError(f'{spec.key} must be of type {_ROS_TYPES[spec.kind].name}'
                              f'{hint}, got {given!r}') from None
        except InvalidParameterValueException as exc:
            given = _override(node, spec.key)
            check_spec_value(spec, given)  # raises the core's message for an out-of-range value
            raise ConfigError(f'{spec.key}: bad value {given!r}: '
                              f'{exc.args[0] if exc.args else exc}') from None
        value = python_value(parameter.value)
        values[spec.key] = default if value is None else value
    return values


def _override(node: Node, name: str) -> Any:
    """The value a parameter file or override tried to give ``name`` (for error messages)."""
    overrides = getattr(node, '_parameter_overrides', {})
    return python_value(overrides[name].value) if name in overrides else None


def declare_table(node: Node, specs: Iterable[ParamSpec], defaults: Mapping[str, Any],
                  where: str) -> dict[str, Any]:
    """Declare the parameters of a spec table (e.g. the CAN bus's) with defaults from ``where``;
    return the values the node ended up with (checked by the table's owner).

    :raises ConfigError: naming the bad key.
    """
    return _declare(node, specs, defaults, where)


def declare_rig(node: Node, node_name: str | None = None) -> Rig:
    """Declare the rig parameters ``node_name`` uses (:data:`~ccpr_ros.ros.node_settings.
    NODE_RIG_KEYS`; every key for a plant node or ``None``) and build the validated
    :class:`Rig`. The rig is the whole rig all the same: a key the node does not declare takes
    what the parameter files give it for this node, else the shipped default, so every node
    validates, and computes with, the same rig.

    :raises ConfigError: naming the bad key (the node must then refuse to start).
    """
    defaults = shipped_rig_defaults()
    declared = set(rig_keys(node_name, SPEC_BY_KEY)) if node_name else set(SPEC_BY_KEY)
    values = _declare(node, [spec for spec in PARAMETERS if spec.key in declared], defaults,
                      str(default_config_path()))
    overrides = getattr(node, '_parameter_overrides', {})
    for key in SPEC_BY_KEY.keys() - declared:
        values[key] = python_value(overrides[key].value) if key in overrides else defaults[key]
    return rig_from_params(values)


def declare_node_settings(node: Node, node_name: str) -> dict[str, Any]:
    """Declare the per-node settings of ``node_name``; return the raw values for the core.

    :raises ConfigError: naming the bad key.
    """
    return _declare(node, NODE_PARAMETERS[node_name], shipped_node_defaults(node_name),
                    f'the {node_name} section of {default_config_path()}')


def live_rig_update(rig: Rig, parameters: Iterable[Parameter]) -> Rig:
    """The rig after a run-time parameter change, or :class:`ConfigError` if it is refused.

    Only keys marked ``live`` in :data:`PARAMETERS` may change; ``use_sim_time`` is read-only
    after start (a clock switched under a running loop freezes its watchdogs); parameters this
    package does not own pass through untouched. The whole new rig is validated by the core, so
    a change is refused with the same message as a bad file and the node keeps the old value.
    """
    changes = {}
    for parameter in parameters:
        if parameter.name == 'use_sim_time':
            raise ConfigError('use_sim_time is read-only after start: restart the node (with '
                              '-p use_sim_time:=true) to change its clock')
        spec = SPEC_BY_KEY.get(parameter.name)
        if spec is None:
            continue
        if not spec.live:
            raise ConfigError(f'{parameter.name} is read-only while the node runs')
        value = python_value(parameter.value)
        if spec.kind == 'float' and isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f'{parameter.name} must be finite, got {value}')
        changes[parameter.name] = value
    return rig.replace(changes) if changes else rig


def refuse(reason: str) -> SetParametersResult:
    """An unsuccessful ``SetParametersResult`` with the reason (the old value stays)."""
    return SetParametersResult(successful=False, reason=reason)


def accept() -> SetParametersResult:
    """A successful ``SetParametersResult``."""
    return SetParametersResult(successful=True)
