"""``dea-twin run SCENE [--ros-args ...]``: the ROS 2 twin node on a scene file.

SCENE means "this twin is SCENE", whatever name or namespace the node ends with:
the ROS arguments are read first for the node's final full name (``-r __ns:=/left``,
``-r __node:=twin2``), SCENE's node block is picked for that name as
:func:`dea_twin.scenefile.select_block` says, and ``-p KEY:=VALUE`` of a scene key
is validated with it. The node then gets a parameters file written here from the
validated values (one ``/**`` block, every value typed as its key wants), never
SCENE itself: rcl's YAML parser reads what ``load_scene`` accepted, and nothing
else (:func:`dea_twin.ros.params.node_arguments`; an extra ``--params-file`` is
read the same way). Any other ROS argument goes to ROS as given, after rcl has
checked it. DDS stays on loopback: see :mod:`dea_twin.ros.env`.

A bad scene, parameter or ROS argument is one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument('scene', metavar='SCENE', help='scene file (a ROS 2 parameters file)')
    p.epilog = 'ROS arguments follow --ros-args, e.g. --ros-args -r __ns:=/left'
    p.add_argument('--foxglove', nargs='?', const=8765, type=int, default=None, metavar='PORT',
                   help='also serve the twin to Foxglove on ws://127.0.0.1:PORT (default 8765)')


def run(args: argparse.Namespace) -> int:
    from ..ros.env import ensure_loopback
    # DDS first (DdsEnvironmentError -> one line, exit 2): reading the ROS arguments
    # below loads rcl, whose own checks of the environment would speak first.
    ensure_loopback()
    from ..ros.params import node_arguments
    # The scene, every -p of a scene key and every --params-file, validated before ROS
    # starts (SceneError, ArgumentError -> one line, exit 2); the node gets them back as
    # one parameters file written from the validated values.
    with node_arguments(['dea-twin', *args.ros_args], scene=args.scene) as (argv, _):
        if args.foxglove is not None:   # dea_twin.ros.foxglove; stopped at exit
            from ..ros.foxglove import serve_in_background
            serve_in_background(args.foxglove, list(args.ros_args))
        from ..ros import twin_node
        return twin_node.main(argv)
