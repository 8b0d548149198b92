"""``dea-twin run SCENE [--ros-args ...]``: the ROS 2 twin node on a scene file.

The scene is checked first (a bad file is a one-line error, before ROS starts),
then passed to the node as ``--params-file``; anything after ``--ros-args``
(remaps, ``-r __ns:=/left``, ``-p bias_stiffness:=1e4``) goes to ROS. DDS stays
on loopback: see :mod:`dea_twin.ros.env`.
"""

from __future__ import annotations

import argparse
import os

from ..model.scene import load_scene


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument('scene', metavar='SCENE', help='scene file (a ROS 2 parameters file)')
    p.epilog = 'ROS arguments follow --ros-args, e.g. --ros-args -r __ns:=/left'


def run(args: argparse.Namespace) -> int:
    from ..ros.env import ensure_loopback
    load_scene(args.scene)              # SceneError -> one-line error, exit 2
    ensure_loopback()                   # DdsEnvironmentError -> one-line error, exit 2
    from ..ros import twin_node
    ros = list(args.ros_args) or ['--ros-args']
    ros_args = ['dea-twin', ros[0], '--params-file', os.path.abspath(args.scene), *ros[1:]]
    return twin_node.main(ros_args)
