# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Guarded reading of the input files the project takes from its users.

Every YAML and CSV file the project reads (scenario files, ``ccpr.yaml`` and other ROS
parameter files, ``can_bus.yaml``, the drive profile and its EDS, the disturbance CSV) goes
through :func:`read_text_file`, which refuses, before reading a byte of content:

* anything that is not a regular file (``/dev/zero``, a FIFO, a folder): reading such a "file"
  need never end and would fill the memory;
* a file larger than its stated limit (:data:`MAX_YAML_BYTES` and friends): a scenario is a
  few kB, so a limit far above any real input costs nothing and bounds the memory;

and, after reading, content that is not text: a NUL byte or bytes that are not valid in the
expected encoding. :func:`load_yaml_file` adds the YAML parse, turning every parser failure
(including a nesting so deep that the parser recurses out of stack) into the same error.

Each error is a :class:`~ccpr_ros.core.rig.errors.ConfigError` whose message names the file, what it
was read as and the limit it broke.
"""

from __future__ import annotations

import os
from pathlib import Path
import stat
from typing import Any, Callable, Sequence

import yaml

from ccpr_ros.core.rig.errors import ConfigError, CcprError

MiB = 1 << 20
MAX_YAML_BYTES = 4 * MiB  # scenario and parameter files: the shipped ones are under 20 kB
MAX_CSV_BYTES = 256 * MiB  # a disturbance recording: an hour at 1 kHz is about 150 MB
MAX_EDS_BYTES = 8 * MiB  # the largest public EDS files are a few hundred kB

_KINDS = {
    stat.S_IFDIR: 'a folder', stat.S_IFCHR: 'a character device', stat.S_IFBLK: 'a block device',
    stat.S_IFIFO: 'a named pipe', stat.S_IFSOCK: 'a socket',
}


def _size_text(n: int) -> str:
    return f'{n / MiB:.1f} MiB' if n >= MiB else f'{n} bytes'


def read_text_file(path: str | Path, what: str, max_bytes: int = MAX_YAML_BYTES,
                   encodings: Sequence[str] = ('utf-8',),
                   error: Callable[[str], CcprError] = ConfigError) -> str:
    """The text of a user's input file, refused early if it is not a bounded text file.

    :param what: what the file is, for the message (``'scenario file'``).
    :param max_bytes: largest accepted size; a larger file is refused before it is read.
    :param encodings: tried in order; the first that decodes the whole file wins.
    :param error: the exception class raised (a :class:`CcprError`).
    :raises error: naming the file and the broken limit: missing or unreadable, not a regular
        file, over ``max_bytes``, holding a NUL byte, or not text in any of ``encodings``.
    """
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; the fstat below refuses it.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, 'O_CLOEXEC', 0))
    except OSError as exc:
        raise error(f'cannot read {what} {path}: {exc.strerror}') from exc
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = _KINDS.get(stat.S_IFMT(info.st_mode), 'not a regular file')
            raise error(f'{what} {path} is {kind}, not a regular file; give the path of a '
                        f'text file')
        if info.st_size > max_bytes:
            raise error(f'{what} {path} is {_size_text(info.st_size)}, over the limit of '
                        f'{_size_text(max_bytes)} for a {what}; is it the right file?')
        with os.fdopen(os.dup(fd), 'rb') as handle:
            # At most one byte past the limit: a file that grows while read stays bounded.
            data = handle.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise error(f'{what} {path} grew past the limit of {_size_text(max_bytes)} while read')
    nul = data.find(b'\0')
    if nul >= 0:
        raise error(f'{what} {path} is binary (a NUL byte at offset {nul}), not text')
    for encoding in encodings:
        try:
            return data.decode(encoding)
        except UnicodeDecodeError as exc:
            last = exc
    raise error(f'{what} {path} is not {" or ".join(encodings)} text (invalid byte at offset '
                f'{last.start}); is it a binary file?')


def load_yaml_file(path: str | Path, what: str, max_bytes: int = MAX_YAML_BYTES,
                   error: Callable[[str], CcprError] = ConfigError) -> Any:
    """The parsed YAML document of a guarded text file (:func:`read_text_file`).

    :raises error: for a bad file, or YAML that does not parse (with the parser's line and
        column), or nesting too deep to parse.
    """
    text = read_text_file(path, what, max_bytes, error=error)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f'{what} {path} is not valid YAML: {exc}') from exc
    except RecursionError:
        raise error(f'{what} {path} is nested too deeply to be a {what}') from None
