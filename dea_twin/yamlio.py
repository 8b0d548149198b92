"""The hardened YAML reading of dea_twin: every YAML file or value any tool reads (a
scene or ROS 2 parameters file, ``--set key=value`` and ``-p``, a study file, a bag's
metadata.yaml and QoS profiles) goes through :func:`read_yaml` or :func:`parse_value`.

It refuses what a scene never needs and an attacker would use: anchors and aliases
(the alias bomb), merge keys, duplicate keys, keys that are not text, deep nesting,
big or non-UTF-8 files, integers past Python's int-string limit; it reads numbers as
rcl_yaml_param_parser does ('1.0e7' is a double, base 60 is text). Anything refused is
a :class:`~dea_twin.model.errors.SceneError` of one line naming the file or value and
the line. Outside :mod:`dea_twin.model` so the physics imports no YAML: the scene is
built from the mappings read here (:mod:`dea_twin.scenefile`).
"""

from __future__ import annotations

import os
import re
import stat
from typing import Any

import yaml

from .model.errors import SceneError
from .model.text import kind_of, one_line, shown

# One reading for every path (load_scene, the CLI's --set, `dea-twin run`, which hands
# the node a params file it writes itself: dea_twin/ros/params.py).
MAX_FILE_BYTES = 1 << 20    # a scene is a few kB; a list for N = 100 000 taxels fits
MAX_DEPTH = 32              # nested mappings and lists (a scene needs 6)
MAX_INT_DIGITS = 4300       # Python's default int-string limit (sys.int_info)

_BaseLoader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)   # libyaml when there


class _Refused(Exception):
    """Raised inside the loader; :func:`_load_yaml` turns it into a SceneError."""


class _Loader(_BaseLoader):
    """YAML 1.1 safe loader that reads floats as ROS does: '1e4' and '1.0e7' are numbers.

    PyYAML follows YAML 1.1, where an exponent needs a sign and a dot ('1.0e+7'),
    so it would read '1.0e7' as a string; rcl_yaml_param_parser reads a double.
    Mappings refuse duplicate keys, keys that are not text and merge keys ('<<').
    """

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        if not isinstance(node, yaml.MappingNode):
            raise _Refused(f'expected a mapping at line {node.start_mark.line + 1}')
        out: dict[str, Any] = {}
        lines: dict[str, int] = {}
        for key_node, value_node in node.value:
            line = key_node.start_mark.line + 1
            if key_node.tag == 'tag:yaml.org,2002:merge':
                raise _Refused(f"merge keys ('<<') are not accepted (line {line})")
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                raise _Refused(f'key {shown(key)} at line {line} is {kind_of(key)}, not a name '
                               '(names are text; quote it if you mean it)')
            if key in out:
                raise _Refused(f'duplicate key {shown(key)} at line {line} (first at line '
                               f'{lines[key]})')
            out[key], lines[key] = self.construct_object(value_node, deep=deep), line
        return out

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int | str:
        """An integer as rcl_yaml_param_parser reads one, in bounded time.

        YAML 1.1 base 60 ('1:40' -> 100) is text, as rcl reads it (strtol and strtod
        both stop at ':', so rcl's value is the string '1:40'; a number key then
        refuses it as not a number). More than MAX_INT_DIGITS digits is refused here,
        naming the line: Python's int-string limit (4300 digits) would raise a
        ValueError, and such a value is beyond every bound of a scene key anyway.
        """
        text = self.construct_scalar(node)
        if ':' in text:
            return text
        body = text.lstrip('+-').replace('_', '')
        digits = len(body[2:] if body[:2] in ('0x', '0b') else body)
        if digits > MAX_INT_DIGITS:
            raise _Refused(f'an integer of {digits} digits at line {node.start_mark.line + 1} '
                           f'is longer than {MAX_INT_DIGITS} digits')
        return super().construct_yaml_int(node)

    def construct_yaml_float(self, node: yaml.ScalarNode) -> float | str:
        """A float; YAML 1.1 base 60 ('1:30.5') is text, as rcl reads it (see above)."""
        text = self.construct_scalar(node)
        return text if ':' in text else super().construct_yaml_float(node)


_Loader.add_constructor('tag:yaml.org,2002:int', _Loader.construct_yaml_int)
_Loader.add_constructor('tag:yaml.org,2002:float', _Loader.construct_yaml_float)


_Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'''^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$''', re.X),
    list('-+0123456789.'))


def _check_events(text: str) -> None:
    """Refuse anchors, aliases and nesting beyond MAX_DEPTH from the event stream,
    before anything is built (so an alias bomb costs a scan, not its expansion)."""
    depth = 0
    for event in yaml.parse(text, Loader=_BaseLoader):
        line = event.start_mark.line + 1
        if isinstance(event, yaml.AliasEvent) or getattr(event, 'anchor', None) is not None:
            raise _Refused(f'anchors and aliases (&name, *name) are not accepted (line {line})')
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                raise _Refused(f'nested deeper than {MAX_DEPTH} levels (line {line})')
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1


def _load_yaml(text: str, what: str) -> Any:
    """Parse ``text`` with the checks above; SceneError('{what}: ...') on anything wrong."""
    try:
        _check_events(text)
        loader = _Loader(text)
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except _Refused as e:
        raise SceneError(f'{what}: {e}') from None
    except yaml.YAMLError as e:
        raise SceneError(f'{what} is not valid YAML: {one_line(e, 300)}') from None
    except RecursionError:      # not reached with MAX_DEPTH, kept as a guard
        raise SceneError(f'{what}: nested too deeply') from None
    except UnicodeEncodeError as e:     # a command-line value with bytes that are not UTF-8
        raise SceneError(f'{what} is not UTF-8 text: {e.reason} at character {e.start}') from None


def parse_value(text: str) -> Any:
    """One YAML value as a scene file would read it (for ``--set key=value``, ``-p``)."""
    if len(text) > MAX_FILE_BYTES:
        raise SceneError(f'value of {len(text)} characters is longer than a scene file may be '
                         f'({MAX_FILE_BYTES} bytes)')
    return _load_yaml(text, f'value {shown(text)}')


def read_yaml(path: str | os.PathLike, kind: str = 'file') -> Any:
    """Any YAML file (a study, a launch config) with the reading of scene files: the
    same limits and refusals, SceneError naming ``kind`` and the path."""
    return read_yaml_document(path, kind)[1]


def read_yaml_document(path: str | os.PathLike, kind: str = 'file') -> tuple[str, Any]:
    """:func:`read_yaml`, also returning the text it read (for a digest of the file)."""
    path = check_path(path, kind)
    text = _read_text(path, kind)
    return text, _load_yaml(text, f'{kind} {shown(path)}')


def check_path(path: Any, kind: str) -> str | bytes:
    """``os.fspath(path)``; SceneError when ``path`` is not a path (an int, a list)."""
    try:
        return os.fspath(path)
    except TypeError:
        raise SceneError(f'{kind} path {shown(path)} ({kind_of(path)}) is not a path') from None


def _read_text(path: str, kind: str = 'scene file') -> str:
    """The text of a scene file: a regular file of at most MAX_FILE_BYTES, UTF-8."""
    label = f'{kind} {shown(path)}'
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise SceneError(f'{label} not found') from None
    except OSError as e:
        raise SceneError(f'{label}: {e.strerror}') from None
    if stat.S_ISDIR(st.st_mode):
        raise SceneError(f'{label} is a directory')
    if not stat.S_ISREG(st.st_mode):
        raise SceneError(f'{label} is not a regular file')
    try:
        with open(path, 'rb') as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise SceneError(f'{label}: {e.strerror}') from None
    if len(data) > MAX_FILE_BYTES:
        raise SceneError(f'{label} is larger than {MAX_FILE_BYTES} bytes (1 MiB): '
                         f'{max(st.st_size, len(data))} bytes; a scene is a few kB')
    if data[:2] in (b'\xff\xfe', b'\xfe\xff'):
        raise SceneError(f'{label} is UTF-16 or UTF-32 text (it starts with a byte-order '
                         'mark); save it as UTF-8')
    if b'\x00' in data:
        raise SceneError(f'{label} is not text: a NUL byte at offset {data.index(0)} '
                         '(a binary file, or UTF-16 without a byte-order mark)')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as e:
        raise SceneError(f'{label} is not UTF-8 text: byte 0x{data[e.start]:02x} at offset '
                         f'{e.start}') from None
    return text[1:] if text.startswith('\ufeff') else text
