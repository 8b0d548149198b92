"""``ros2msg`` schemas: the .msg text of a type followed by every dependency, as rosbag2 does.

The layout is rosbag2_storage_mcap's (``MessageDefinitionCache::get_full_text``)::

    <text of pkg/msg/Root.msg>
    ================================================================================
    MSG: pkg/Dep
    <text of pkg/msg/Dep.msg>
    ...

Dependencies are taken depth-first, each once, in sorted order within a file
(rosbag2 keeps them in a std::set). The .msg files are looked up as
``<prefix>/share/<pkg>/msg/<Name>.msg`` for each prefix of AMENT_PREFIX_PATH
(or the ``search_path`` given).
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Iterable

from .errors import RecordingError

MSG_SEPARATOR = '=' * 80 + '\n'
PRIMITIVE_TYPES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8',
                             'int16', 'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string',
                             'wstring'})
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_TYPE_NAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$')


def split_type(type_name: str) -> tuple[str, str]:
    """'pkg/msg/Name' or 'pkg/Name' -> ('pkg', 'Name'); RecordingError otherwise."""
    if not isinstance(type_name, str):
        raise RecordingError(f'message type {type_name!r} is not a string')
    m = _TYPE_NAME.match(type_name)
    if not m:
        raise RecordingError(f"message type '{type_name}' is not of the form pkg/msg/Name")
    return m.group(1), m.group(2)


def default_search_path() -> list[Path]:
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) for p in prefixes]


def find_msg_file(package: str, name: str, search_path: Iterable[Path] | None = None) -> Path:
    paths = list(default_search_path() if search_path is None else search_path)
    for prefix in paths:
        cand = Path(prefix) / 'share' / package / 'msg' / f'{name}.msg'
        if cand.is_file():
            return cand
    raise RecordingError(f"no .msg file for '{package}/msg/{name}' under "
                         f"{', '.join(str(p) for p in paths) or 'no prefix'}")


def dependencies(text: str, package: str) -> list[str]:
    """The non-primitive field types of a .msg text, as sorted 'pkg/Name' strings."""
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in PRIMITIVE_TYPES:
            continue
        deps.add(t if '/' in t else f'{package}/{t}')
    return sorted(deps)


def message_definition(type_name: str, search_path: Iterable[Path] | None = None) -> str:
    """The full ``ros2msg`` schema text of ``type_name`` (e.g. 'std_msgs/msg/Float64MultiArray')."""
    paths = list(default_search_path() if search_path is None else search_path)
    seen: set[str] = set()

    def append(type_: str) -> str:
        pkg, name = split_type(type_)
        text = find_msg_file(pkg, name, paths).read_text(encoding='utf-8')
        out = text
        for dep in dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + MSG_SEPARATOR + f'MSG: {dep}\n' + append(dep)
        return out

    return append(type_name)


def parse_definition(text: str) -> dict[str, str]:
    """Split a ``ros2msg`` schema back into {'' (root) or 'pkg/Name': text}.

    Raises RecordingError when a block header is not 'MSG: pkg/Name'.
    """
    blocks = text.split('\n' + MSG_SEPARATOR)
    out = {'': blocks[0]}
    for block in blocks[1:]:
        header, _, body = block.partition('\n')
        if not header.startswith('MSG: '):
            raise RecordingError(f'schema block header {header!r} is not "MSG: pkg/Name"')
        name = header[5:].strip()
        split_type(name)
        out[name] = body
    return out
