"""``dea-twin trace``: follow an equilibrium branch over a parameter, through folds."""

from __future__ import annotations

import argparse
import csv
import math
import os

from ..model.command import Command
from ..model.continuation import trace
from ..model.errors import ArgumentError
from ..model.text import shown
from ..plots import plot_branch
from .common import (add_scene_arguments, output_dir, parse_list, replacing, scene_from_args)

STEP = (1e-6, 1.0)          # arclength step; the whole range is about unit arclength
MAX_POINTS = (2, 10_000)    # points of one trace (a point is a few Newton solves)
COMMAND_RANGE = 1e6         # |FROM|, |TO| of a 'voltage:i' [V] or 'activation:i' trace


def add_parser(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    p.add_argument('param', metavar='PARAM',
                   help="'voltage:i' or 'activation:i' (taxel i), a scene key such as "
                        "'bias_stiffness', or 'key:i' for one taxel's value")
    p.add_argument('start', type=float, metavar='FROM')
    p.add_argument('stop', type=float, metavar='TO')
    p.add_argument('-o', '--output', required=True, metavar='DIR',
                   help='writes DIR/trace.csv and DIR/trace.png')
    p.add_argument('--activation', metavar='A1,A2,...',
                   help='the command of the other taxels (default: none active)')
    p.add_argument('--step', type=float, default=0.02,
                   help=f'arclength step, in [{STEP[0]:g}, {STEP[1]:g}] (default 0.02)')
    p.add_argument('--max-points', type=int, default=400,
                   help=f'at most this many points, in [{MAX_POINTS[0]}, {MAX_POINTS[1]}] '
                        '(default 400)')


def check_arguments(args: argparse.Namespace) -> None:
    """Refuse a step, point count or command range the trace cannot use, before any work."""
    if not STEP[0] <= args.step <= STEP[1]:
        raise ArgumentError(f'--step {args.step!r} must be in [{STEP[0]:g}, {STEP[1]:g}]')
    if not MAX_POINTS[0] <= args.max_points <= MAX_POINTS[1]:
        raise ArgumentError(f'--max-points {args.max_points} must be in '
                            f'[{MAX_POINTS[0]}, {MAX_POINTS[1]}]')
    if len(args.param) > 80:
        raise ArgumentError(f"parameter {shown(args.param, 80)}: not 'voltage:i', "
                            "'activation:i' or a numeric scene key")
    if args.param.partition(':')[0] in ('voltage', 'activation'):
        for name, x in (('FROM', args.start), ('TO', args.stop)):
            if math.isfinite(x) and not abs(x) <= COMMAND_RANGE:
                raise ArgumentError(f'{name} {x!r} of {args.param}: must be within '
                                    f'+/-{COMMAND_RANGE:g}')


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    scene = scene_from_args(args)
    base = (None if args.activation is None else
            Command.of(scene, activation=parse_list(args.activation, 'activation')).activation)
    output_dir(args.output)
    branch = trace(scene, args.param, args.start, args.stop, base_activation=base,
                   step=args.step, max_points=args.max_points)
    n = scene.n
    with replacing(os.path.join(args.output, 'trace.csv'),
                   os.path.join(args.output, 'trace.png')) as (csv_tmp, png_tmp):
        with open(csv_tmp, 'w', newline='') as f:
            w = csv.writer(f)
            w.writerow([branch.param, 'stable', 'min_eigenvalue',
                        *[f'G{i + 1}y' for i in range(n)], *[f'theta{i + 1}' for i in range(n)]])
            for k in range(branch.lam.size):
                w.writerow([f'{branch.lam[k]:.12g}', int(branch.stable[k]),
                            f'{branch.min_eigenvalue[k]:.6g}',
                            *[f'{v:.12g}' for v in branch.G[k, :, 1]],
                            *[f'{v:.12g}' for v in branch.theta[k]]])
        plot_branch(branch, png_tmp)
    print(f'{branch.lam.size} points, {branch.param} from {branch.lam[0]:g} to '
          f'{branch.lam[-1]:g}; stable throughout: {bool(branch.stable.all())}')
    for e in branch.events:
        print(f'  {e.kind} at {branch.param} = {e.lam:.6g}: {e.note}')
    return 0
