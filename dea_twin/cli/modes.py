"""``dea-twin modes``: the undamped modes of a scene at its reference (or a commanded) state."""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from ..model.twin import Twin
from .common import (add_scene_arguments, output_dir, parse_list, replacing, scene_from_args)


def add_parser(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    cmd = p.add_mutually_exclusive_group()
    cmd.add_argument('--activation', metavar='A1,A2,...', help='about the state of this command')
    cmd.add_argument('--voltage', metavar='V1,V2,...', help='about the state of this command [V]')
    p.add_argument('--count', type=int, default=12, help='how many of the lowest modes (12)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('-o', '--output', metavar='DIR', help='also write DIR/modes.png (shapes)')


def plot_shapes(path: str, twin, modes, count: int = 6) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    geo = twin.geometry
    q = twin.state.q
    k = min(count, modes.shapes.shape[1])
    fig, axes = plt.subplots(k, 1, figsize=(9, 1.7 * k), sharex=True, constrained_layout=True)
    axes = np.atleast_1d(axes)

    def chain(p):
        pts = []
        for i in range(len(p.G)):
            pts += [p.A[i], p.B[i], p.C[i], p.D[i], p.E[i], p.F[i]]
        return np.array(pts)

    base = chain(geo.points(q))
    for j in range(k):
        phi = modes.shapes[:, j]
        arc = np.abs(phi).copy()                        # rotations as the arc r theta
        arc[4::9] *= twin.scene.spacer_radius
        amp = 0.15 * float(np.mean(twin.scene.de_length)) / max(np.max(arc), 1e-300)
        moved = chain(geo.points(q + amp * phi))
        ax = axes[j]
        ax.plot(base[:, 0] * 1e3, base[:, 1] * 1e3, color='0.7', lw=1)
        ax.plot(moved[:, 0] * 1e3, moved[:, 1] * 1e3, color='C0', lw=1.5)
        ax.set_ylabel('y [mm]')
        ax.set_title(f'mode {j + 1}: {modes.frequencies[j]:.2f} Hz', fontsize='small')
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('x [mm]')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    twin = Twin(scene_from_args(args))
    if args.voltage is not None:
        twin.update(voltage=parse_list(args.voltage, 'voltage'))
    elif args.activation is not None:
        twin.update(activation=parse_list(args.activation, 'activation'))
    if args.output:
        output_dir(args.output)
    m = twin.modes(count=args.count)        # CommandError for --count 0 or -1
    png = None
    if args.output:
        png = os.path.join(args.output, 'modes.png')
        with replacing(png) as (tmp,):
            plot_shapes(tmp, twin, m)
    if args.json:
        print(json.dumps({'ok': bool(m.ok), 'message': m.message,
                          'frequencies': [float(f) for f in m.frequencies], 'png': png}))
    else:
        print(f"{'mode':>4} {'f [Hz]':>12}")
        for j, f in enumerate(m.frequencies):
            print(f'{j + 1:>4} {f:>12.3f}')
        if png:
            print(f'-> {png}')
    return 0 if m.ok else 1
