"""``make demo``: the main job on the built-in default scene.

1. Solves the paper's nominal three-taxel scene (config/three_taxel.yaml): the
   reference state (c), then each taxel fully activated in turn, and prints the table.
2. Runs the paper's three parameter studies and writes out/<study>.csv and .png.
3. Runs a live ROS 2 session (twin node, scripted controller, MCAP recorder) on
   loopback, when the ROS side is installed.
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

from .cli.solve import format_table
from .model.scene import load_scene
from .model.studies import STUDIES
from .model.twin import Twin

ROOT = pathlib.Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / 'config' / 'three_taxel.yaml'


def main(argv: list[str] | None = None) -> int:
    from .cli import main as cli_main

    out = ROOT / 'out'
    out.mkdir(exist_ok=True)
    scene = load_scene(DEFAULT_SCENE)
    twin = Twin(scene)
    print(f'== {DEFAULT_SCENE.relative_to(ROOT)}: N = {scene.n}, {9 * scene.n - 2} coordinates')
    print(format_table(twin.reference, 'reference state (c)'))
    for i in range(scene.n):
        command = [0.0] * scene.n
        command[i] = 1.0
        print()
        print(format_table(twin.update(activation=command), f'DEA {i + 1} activated (d)'))
    print()
    for study in STUDIES:
        code = cli_main(['sweep', study, str(DEFAULT_SCENE), '-o', str(out)])
        if code:
            return code
    if importlib.util.find_spec('dea_twin.ros.demo') is not None:
        from .ros.demo import run_session
        print()
        return run_session(out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
