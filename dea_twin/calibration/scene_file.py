"""A scene as a scene file: the YAML that ``load_scene`` reads back to the same Scene."""

from __future__ import annotations

import numpy as np
import yaml

from ..model.scene import KEYS, NODE_NAME, Scene


def scene_yaml(scene: Scene, comment: str = '') -> str:
    """Every key of ``scene`` (left-out derived keys stay out) under ``dea_twin:
    ros__parameters:``; floats written exactly (repr), per-taxel keys as lists."""
    params = {}
    for key in KEYS:
        v = scene.n if key.name == 'taxels' else getattr(scene, key.name)
        if v is None:
            continue
        if isinstance(v, np.ndarray):
            v = [float(x) for x in v]
        elif isinstance(v, (np.floating, float)):
            v = float(v)
        elif isinstance(v, (np.integer,)):
            v = int(v)
        params[key.name] = v
    head = ''.join(f'# {line}\n' for line in comment.splitlines())
    return head + yaml.safe_dump({NODE_NAME: {'ros__parameters': params}}, sort_keys=False,
                                 default_flow_style=None, width=100)
