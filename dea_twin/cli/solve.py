"""``dea-twin solve``: the reference state (c) and one commanded state of a scene."""

from __future__ import annotations

import argparse
import json
import sys

from ..model.twin import State, Twin
from .common import add_scene_arguments, parse_list, scene_from_args


def add_parser(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    cmd = p.add_mutually_exclusive_group()
    cmd.add_argument('--activation', metavar='A1,A2,...', help='activation of each taxel, in [0, 1]')
    cmd.add_argument('--voltage', metavar='V1,V2,...', help='voltage of each taxel [V]')
    p.add_argument('--json', action='store_true', help='print one JSON object')


def state_record(state: State) -> dict:
    """The JSON form of a state: solver flags and, per taxel, G, theta, stroke, capacitance."""
    return {
        'converged': bool(state.converged), 'stable': bool(state.stable),
        'iterations': int(state.iterations), 'residual': float(state.residual),
        'status': int(state.status), 'status_name': state.status.name, 'message': state.message,
        'physical': bool(state.physical), 'violations': list(state.violations),
        'taxels': [{'G': [float(g[0]), float(g[1])], 'theta': float(t), 'stroke': float(s),
                    'capacitance': float(c)}
                   for g, t, s, c in zip(state.G, state.theta, state.stroke, state.capacitance)],
    }


def format_table(state: State, title: str) -> str:
    flags = (f'converged={state.converged} stable={state.stable} physical={state.physical} '
             f'iterations={state.iterations} residual={state.residual:.2e} N  '
             f'solve {state.solve_time * 1e3:.2f} ms')
    lines = [f'{title}: {flags}',
             f"{'taxel':>5} {'G_x [mm]':>10} {'G_y [mm]':>10} {'theta [deg]':>12} "
             f"{'stroke [µm]':>12} {'C [pF]':>9}"]
    for i, (g, t, s, c) in enumerate(zip(state.G, state.theta, state.stroke, state.capacitance)):
        lines.append(f'{i + 1:>5} {g[0] * 1e3:>10.4f} {g[1] * 1e3:>10.4f} '
                     f'{t * 57.29577951308232:>12.4f} {s * 1e6:>12.4f} {c * 1e12:>9.3f}')
    lines += [f'  not physical: {v}' for v in state.violations]
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    scene = scene_from_args(args)
    twin = Twin(scene)
    if args.voltage is not None:
        state = twin.update(voltage=parse_list(args.voltage, 'voltage'))
    elif args.activation is not None:
        state = twin.update(activation=parse_list(args.activation, 'activation'))
    else:
        state = twin.reference
    if args.json:
        print(json.dumps(state_record(state)))
    else:
        print(format_table(twin.reference, 'reference state (c)'))
        if state is not twin.reference:
            print()
            print(format_table(state, 'commanded state (d)'))
    if not state.ok:
        print(f'dea-twin solve: error: not a verified equilibrium: {state.message}',
              file=sys.stderr)
        return 1
    bad = [s for s in (twin.reference, state) if not s.physical]
    if bad:
        v = bad[0].violations
        print(f'dea-twin solve: error: not a physical state ({len(v)} violations): {v[0]}',
              file=sys.stderr)
        return 1
    return 0
