"""The scene file: a ROS 2 parameters file, its node blocks, the block a node of a given
full name gets (as rclpy picks it), and :func:`load_scene`, the scene built from it.

    scene = dea_twin.load_scene('config/three_taxel.yaml', node='/left/dea_twin')

The file is read once, here, for every path (``load_scene``, ``dea-twin solve``,
``dea-twin run``) with the reading of :mod:`dea_twin.yamlio`: at most MAX_FILE_BYTES of
UTF-8, no anchors, aliases, merge keys, duplicate or non-text keys, at most MAX_DEPTH
levels deep. The node block is picked for the twin's full node name as
:func:`select_block` says; :meth:`dea_twin.model.scene.Scene.from_params` validates
what it holds against the KEYS table.
"""

from __future__ import annotations

import os
import re
from typing import Any

from .model.errors import SceneError
from .model.scene import NODE_NAME, Scene
from .model.text import kind_of, shown
from .yamlio import check_path, read_yaml

_NAME_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


def full_node_name(node: str) -> str:
    """'/ns/name' from 'name', '/name' or '/ns/name'; SceneError when it is not a ROS name."""
    if not isinstance(node, str):
        raise SceneError(f'node name {shown(node)} is not text')
    name = node if node.startswith('/') else '/' + node
    tokens = name[1:].split('/')
    if not all(_NAME_TOKEN.fullmatch(t) for t in tokens):
        raise SceneError(f'node name {shown(node)} is not a ROS node name '
                         "(tokens of letters, digits and '_', separated by '/')")
    return name


def block_pattern(block: str) -> re.Pattern:
    """rclpy's match of a params-file node name against a node's full name: a leading
    '/' is added, '/*' matches one token and '/**' any number (rclpy/src/rclpy/node.cpp,
    _populate_node_parameters_from_rcl_params)."""
    name = block if block.startswith('/') else '/' + block
    out, i = [], 0
    while i < len(name):
        if name.startswith('/**', i):
            out.append('(/[A-Za-z0-9_]+)*')
            i += 3
        elif name.startswith('/*', i):
            out.append('(/[A-Za-z0-9_]+)')
            i += 2
        else:
            out.append(re.escape(name[i]))
            i += 1
    return re.compile(''.join(out))


def node_blocks(doc: Any, what: str) -> list[tuple[str, dict[str, Any]]]:
    """The (node name, ros__parameters) blocks of a parameters file, in file order.

    Nested names join with '/', as rcl_yaml_param_parser joins them: ``left:`` /
    ``dea_twin:`` is node ``left/dea_twin``.
    """
    if doc is None:
        raise SceneError(f'{what} is empty')
    if not isinstance(doc, dict):
        raise SceneError(f"{what}: expected a mapping of node names to 'ros__parameters', "
                         f'got {kind_of(doc)}')
    blocks: list[tuple[str, dict[str, Any]]] = []

    def walk(prefix: str, mapping: dict[str, Any]) -> None:
        for key, value in mapping.items():
            if key == 'ros__parameters':
                if not prefix:
                    raise SceneError(f"{what}: 'ros__parameters' must be under a node name")
                if not isinstance(value, dict):
                    raise SceneError(f"{what}: node {shown(prefix)} has no 'ros__parameters' "
                                     f'mapping (it is {kind_of(value)})')
                blocks.append((prefix, value))
                continue
            name = f'{prefix}/{key}' if prefix and not prefix.endswith('/') else prefix + key
            if not isinstance(value, dict) or not value:
                raise SceneError(f"{what}: node {shown(name)} has no 'ros__parameters' mapping")
            walk(name, value)

    walk('', doc)
    return blocks


def select_block(blocks: list[tuple[str, dict[str, Any]]], node: str,
                 what: str, required: bool = True) -> dict[str, Any]:
    """The parameters a node of full name ``node`` gets from ``blocks``.

    Every block whose name matches the full name applies, wildcard blocks first and
    specific ones over them (rclpy merges in file order; this reading does not let a
    later '/**' undo a specific block). A file of one block applies to the twin
    whatever its namespace, so long as the block names it: its last token is
    'dea_twin' or the node's own name, or it is a wildcard. SceneError when none applies
    (``required``), else {} (a shared parameters file with no block for this node).
    """
    fqn = full_node_name(node)
    if not blocks and not required:
        return {}
    if not blocks:
        raise SceneError(f"{what}: no node block (a mapping 'NAME: ros__parameters: ...')")
    matching = [(b, p) for b, p in blocks if block_pattern(b).fullmatch(fqn)]
    if not matching and len(blocks) == 1:
        last = blocks[0][0].rstrip('/').rsplit('/', 1)[-1]
        if '*' in blocks[0][0] or last in (NODE_NAME, fqn.rsplit('/', 1)[-1]):
            matching = blocks
    if not matching and not required:
        return {}
    if not matching:
        found = ', '.join(shown(b, 60) for b, _ in blocks[:10]) + (
            f' and {len(blocks) - 10} more' if len(blocks) > 10 else '')
        raise SceneError(f"{what}: no node block applies to node '{fqn}' (blocks found: "
                         f"{found}); key the scene by 'dea_twin', '{fqn}' or '/**'")
    params: dict[str, Any] = {}
    for _, p in sorted(matching, key=lambda bp: '*' not in bp[0]):     # stable: file order
        params.update(p)
    return params


def read_params_file(path: str | os.PathLike, node: str = '/' + NODE_NAME,
                     required: bool = True) -> dict[str, Any]:
    """The ``ros__parameters`` that node ``node`` (its full name after remapping, e.g.
    '/left/dea_twin') gets from a ROS 2 parameters file; see :func:`select_block`.

    The file is read with the checks of :mod:`dea_twin.yamlio`: at most MAX_FILE_BYTES of UTF-8,
    no anchors, aliases, duplicate or non-text keys, at most MAX_DEPTH levels deep.
    """
    path = check_path(path, 'scene file')
    what = f'scene file {shown(path)}'
    return select_block(node_blocks(read_yaml(path, 'scene file'), what), node, what, required)


def load_scene(path: str | os.PathLike | None = None, node: str = '/' + NODE_NAME,
               **overrides: Any) -> Scene:
    """Load and validate a scene file; keyword overrides apply on top of it.

    ``node`` is the twin's full node name (after any ``__ns`` / ``__node`` remap): it
    picks the file's node block as :func:`select_block` says. ``load_scene()`` with no
    path gives the paper's nominal three-taxel scene. Raises :class:`SceneError` on
    any invalid input.
    """
    if path is None:
        return Scene.from_params({}, **overrides)
    return Scene.from_params(read_params_file(path, node), source=os.fspath(path), **overrides)
