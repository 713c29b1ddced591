# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Message schemas as rosbag2 stores them: a type's full ``ros2msg`` definition, and its class.

A definition is the type's ``.msg`` text, then every type it uses after an 80-``=`` line and
``MSG: pkg/Type``, so Foxglove, ``ros2 bag``, :mod:`mcap_ros2` and ``rosbags`` read a bag without
the message packages. The ``.msg`` files come from the ament prefixes (or this interpreter's).
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
import re
import sys

DELIMITER = '=' * 80
PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'})
# rosbag2_storage_mcap's message_definition_cache: the first word of a line is a field's type.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')


def _share_dirs() -> list[Path]:
    """Where ``share/<pkg>/msg/*.msg`` live: the ament prefixes, then this interpreter's prefix."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes += [Path(sys.prefix), Path(sys.base_prefix), Path('/opt/ros/jazzy')]
    return [p / 'share' for p in prefixes]


def _split_type(name: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``(pkg, Type)``."""
    parts = name.split('/')
    if len(parts) not in (2, 3):
        raise ValueError(f'message type {name!r} is not pkg/msg/Type or pkg/Type')
    return parts[0], parts[-1]


def _share_file(package: str, kind: str, name: str) -> Path:
    for share in _share_dirs():
        path = share / package / kind / name
        if path.is_file():
            return path
    raise FileNotFoundError(
        f'no {package}/{kind}/{name} under any of {[str(s) for s in _share_dirs()]}')


def _dependencies(text: str, package: str) -> set[str]:
    """The message types a ``.msg`` text uses, as written (``pkg/Type``; bare names in
    ``package``; the old bare ``Header`` is ``std_msgs/Header``)."""
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in PRIMITIVES:
            continue
        if '/' not in name:
            name = 'std_msgs/Header' if name == 'Header' else f'{package}/{name}'
        found.add(name)
    return found


def message_definition(type_name: str) -> str:
    """Complete ``ros2msg`` definition of ``type_name`` (e.g. ``sensor_msgs/msg/JointState``).

    Byte for byte what rosbag2's MCAP plugin stores: the type's ``.msg`` file, then for each type
    it uses (in sorted order, depth first, each once) a newline, the 80-``=`` delimiter,
    ``MSG: pkg/Type`` and that type's definition.

    :raises FileNotFoundError: if a ``.msg`` file is not installed.
    """
    seen: set[str] = set()

    def full_text(name: str) -> str:
        package, short = _split_type(name)
        text = _share_file(package, 'msg', f'{short}.msg').read_text()
        for dep in sorted(_dependencies(text, package)):
            if dep not in seen:
                seen.add(dep)
                text += f'\n{DELIMITER}\nMSG: {dep}\n' + full_text(dep)
        return text

    return full_text(type_name)


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type``."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)
