"""``make demo``: the main job on the built-in default scene.

1. Solves the paper's nominal three-taxel scene (config/three_taxel.yaml): the
   reference state (c), then each taxel fully activated in turn, and prints the table.
2. The time response of config/three_taxel_dynamic.yaml: its lowest modes and a
   50 ms step response (Twin.modes, Twin.simulate).
3. Runs the paper's three parameter studies and writes out/<study>.csv and .png.
4. Runs two live ROS 2 sessions (twin node, scripted controller, recorder) on loopback,
   when the ROS side is installed: the static twin, then a recorded step response of
   the twin in time (out/demo, out/step: rosbag2 bag folders, and their plots).
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

from .cli.solve import format_table
from .scenefile import load_scene
from .model import warmup
from .model.studies import STUDIES
from .model.twin import Twin

ROOT = pathlib.Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / 'config' / 'three_taxel.yaml'
DYNAMIC_SCENE = ROOT / 'config' / 'three_taxel_dynamic.yaml'


def time_response() -> str:
    """The time response of config/three_taxel_dynamic.yaml: its lowest modes and a 50 ms
    4000 V step on taxel 1 (Twin.modes and Twin.simulate), as a few lines of text."""
    import numpy as np
    scene = load_scene(DYNAMIC_SCENE)
    twin = Twin(scene)
    f = twin.modes().frequencies[:3]
    traj = twin.simulate(np.linspace(0.0, 0.05, 501), voltage=[4000.0, 0.0, 0.0])
    s1 = traj.stroke[:, 0] * 1e6
    settled = twin.update(voltage=[4000.0, 0.0, 0.0]).stroke[0] * 1e6
    return '\n'.join([
        f'== {DYNAMIC_SCENE.relative_to(ROOT)}: the time response (MODEL.md section 10)',
        f"lowest modes: {', '.join(f'{x:.1f}' for x in f)} Hz",
        f'4000 V step on taxel 1: {traj.message}; taxel 1 stroke peaks at {s1.max():.3f} um '
        f'(t = {traj.t[int(np.argmax(s1))] * 1e3:.1f} ms), {s1[-1]:.3f} um at 50 ms, '
        f'{settled:.3f} um settled (the static equilibrium)'])


def main(argv: list[str] | None = None) -> int:
    from .cli import main as cli_main

    out = ROOT / 'out'
    out.mkdir(exist_ok=True)
    warmed = warmup.warm()
    print(f'compiled code ready in {warmed.total:.1f} s (numba, cache {warmed.cache}); '
          'the solve times below do not include it')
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
    print(time_response())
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
