"""``dea-twin simulate``: the time response of a scene to a held command (CSV and a figure)."""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys

import numpy as np

from ..model.errors import CommandError
from ..model.response import check_output_count
from ..model.twin import Twin
from .common import (add_scene_arguments, output_dir, parse_list, replacing, scene_from_args)


def add_parser(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    cmd = p.add_mutually_exclusive_group(required=True)
    cmd.add_argument('--activation', metavar='A1,A2,...', help='activation of each taxel, in [0, 1]')
    cmd.add_argument('--voltage', metavar='V1,V2,...', help='voltage of each taxel [V]')
    p.add_argument('--duration', type=float, required=True, metavar='T',
                   help='simulated time [s] after the command')
    p.add_argument('--samples', type=int, default=501, metavar='K',
                   help='output times, evenly spaced over [0, T] (default 501)')
    p.add_argument('--rtol', type=float, default=None,
                   help="relative error target of the strokes (default: the scene's "
                        'dynamics_rtol)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('-o', '--output', required=True, metavar='DIR',
                   help='writes DIR/simulate.csv and DIR/simulate.png')


def write_csv(path: str, traj, hardware: bool = False) -> None:
    """The trajectory as CSV; hardware (a scene with MODEL.md 12's terms): also the
    amplifier output and the measured capacitance and stroke of each taxel."""
    N = traj.stroke.shape[1]
    cols = (['t'] + [f'stroke{i + 1}' for i in range(N)] + [f'voltage{i + 1}' for i in range(N)]
            + [f'current{i + 1}' for i in range(N)] + [f'capacitance{i + 1}' for i in range(N)]
            + ['kinetic', 'potential', 'dissipated', 'work', 'energy_residual'])
    if hardware:
        cols += ([f'amplifier{i + 1}' for i in range(N)]
                 + [f'measured_capacitance{i + 1}' for i in range(N)]
                 + [f'measured_stroke{i + 1}' for i in range(N)])
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(cols)
        for k in range(len(traj.t)):
            row = [traj.t[k], *traj.stroke[k], *traj.voltage[k], *traj.current[k],
                   *traj.capacitance[k], traj.kinetic[k], traj.potential[k],
                   traj.dissipated[k], traj.work[k], traj.energy_residual[k]]
            if hardware:
                row += [*traj.amplifier_output[k], *traj.measured_capacitance[k],
                        *traj.measured_stroke[k]]
            w.writerow([f'{x:.12g}' for x in row])


def event_text(e) -> str:
    """One Event in words: 'short of taxel 1 at t = 0.004 s'."""
    return f'{e.kind} of taxel {e.taxel} at t = {e.time:.9g} s'


def plot(path: str, traj, title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True, constrained_layout=True)
    t = traj.t * 1e3
    N = traj.stroke.shape[1]
    for i in range(N):
        axes[0].plot(t, traj.stroke[:, i] * 1e6, label=f'taxel {i + 1}')
        axes[1].plot(t, traj.voltage[:, i], label=f'taxel {i + 1}')
        axes[2].plot(t, traj.current[:, i] * 1e6, label=f'taxel {i + 1}')
    axes[0].set_ylabel('stroke [µm]')
    axes[1].set_ylabel('DE voltage $v_i$ [V]')
    axes[2].set_ylabel('current [µA]')
    axes[2].set_xlabel('t [ms]')
    if traj.event_time is not None:
        for ax in axes:
            ax.axvline(traj.event_time * 1e3, color='r', ls='--', lw=1)
    for e in traj.events:              # faults, breakdowns (MODEL.md 12), marked and named
        for ax in axes:
            ax.axvline(e.time * 1e3, color='k', ls=':', lw=1)
        axes[0].annotate(f'{e.kind}:{e.taxel}', (e.time * 1e3, 1.0), xycoords=('data',
                         'axes fraction'), fontsize='small', rotation=90, va='top',
                         ha='right')
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if N <= 10:
        axes[0].legend(loc='best', fontsize='small')
    axes[0].set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if not (args.duration > 0 and np.isfinite(args.duration)):
        raise CommandError(f'--duration {args.duration!r}: must be a finite number > 0')
    if args.samples < 2:
        raise CommandError(f'--samples {args.samples!r}: must be >= 2')
    scene = scene_from_args(args)
    twin = Twin(scene)
    check_output_count(args.samples, twin.system.n, '--samples')   # before the times exist
    t = np.linspace(0.0, args.duration, args.samples)
    kw = ({'voltage': parse_list(args.voltage, 'voltage')} if args.voltage is not None
          else {'activation': parse_list(args.activation, 'activation')})
    output_dir(args.output)
    traj = twin.simulate(t, rtol=args.rtol, **kw)
    csv_path = os.path.join(args.output, 'simulate.csv')
    png_path = os.path.join(args.output, 'simulate.png')
    with replacing(csv_path, png_path) as (csv_tmp, png_tmp):
        write_csv(csv_tmp, traj, twin.hardware.active)
        plot(png_tmp, traj, f'{traj.level} response, rtol {traj.rtol:g}')
    record = {'ok': bool(traj.ok), 'status': int(traj.status), 'message': traj.message,
              'level': traj.level, 'event_time': traj.event_time,
              'event_taxel': traj.event_taxel, 'steps': traj.steps, 'rejected': traj.rejected,
              'wall_time': traj.wall_time, 't_end': float(traj.t[-1]) if len(traj.t) else None,
              'final_stroke': traj.stroke[-1].tolist() if len(traj.t) else None,
              'events': [{'time': e.time, 'taxel': e.taxel, 'kind': e.kind}
                         for e in twin.events],
              'csv': csv_path, 'png': png_path}
    if args.json:
        print(json.dumps(record))
    else:
        print(f'{traj.level} response: {traj.message}; {traj.steps} steps '
              f'({traj.rejected} rejected) in {traj.wall_time * 1e3:.2f} ms '
              f'-> {csv_path}, {png_path}')
        if len(traj.t):
            print('final strokes [µm]: ' + ', '.join(f'{s * 1e6:.4f}' for s in traj.stroke[-1]))
        for e in twin.events:
            print('event: ' + event_text(e))
    if not traj.ok:
        print(f'dea-twin simulate: error: {traj.message}', file=sys.stderr)
        return 1
    return 0
