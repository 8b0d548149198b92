"""``dea-twin bode``: the frequency response voltage -> stroke of one taxel from ``linearize``,
checked against simulated sines (zero-order hold, as a controller would drive it)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import os

import numpy as np

from ..model.errors import CommandError
from ..model.twin import Twin
from .common import (add_scene_arguments, output_dir, parse_list, replacing, scene_from_args)

SETTLE = 0.3            # [s] simulated per checked frequency, at least (the transient's decay)
PER_CYCLE = 40          # held samples per cycle of a checked sine
# A check at f takes PER_CYCLE max(12, f SETTLE) advance() calls (~0.4 ms each, measured:
# 5000 Hz, 60 000 calls, took 26 s), so f is capped at MAX_CHECK_HZ (24 000 calls, ~10 s)
# and the count of checks at MAX_CHECKS: a bode run checks for ~80 s at most.
MAX_CHECK_HZ = 2000.0
MAX_CHECKS = 8


def add_parser(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    p.add_argument('--taxel', type=int, required=True, metavar='I',
                   help='the taxel driven and observed (1-based)')
    p.add_argument('--bias', metavar='V1,V2,...',
                   help='the voltages linearised about [V] (default: half of '
                        'full_activation_voltage on every taxel; the gain is 0 at 0 V)')
    p.add_argument('--fmin', type=float, default=1.0, help='lowest frequency [Hz] (1)')
    p.add_argument('--fmax', type=float, default=5000.0, help='highest frequency [Hz] (5000)')
    p.add_argument('--check', metavar='F1,F2,...', default='20,150',
                   help="frequencies [Hz] checked against simulated sines ('' for none)")
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('-o', '--output', required=True, metavar='DIR',
                   help='writes DIR/bode.csv and DIR/bode.png')


def frequency_response(ss, i: int, f: np.ndarray) -> np.ndarray:
    """C (j w I - A)^-1 B + D of input i to output i at f (K,) [Hz] (complex, (K,))."""
    A, b, c, d = ss.A, ss.B[:, i], ss.C[i], ss.D[i, i]
    eye = np.eye(A.shape[0])
    return np.array([c @ np.linalg.solve(2j * np.pi * fk * eye - A, b) + d for fk in f])


def check_frequencies(text: str) -> list[float]:
    """The --check frequencies [Hz]: at most MAX_CHECKS, each finite in (0, MAX_CHECK_HZ];
    CommandError naming the value otherwise ('' is none)."""
    freqs = parse_list(text, 'check') if text else []
    if len(freqs) > MAX_CHECKS:
        raise CommandError(f'--check: {len(freqs)} frequencies, at most {MAX_CHECKS} '
                           f'(each simulates {SETTLE:g} s or more)')
    for fc in freqs:
        if not (math.isfinite(fc) and 0 < fc <= MAX_CHECK_HZ):
            raise CommandError(f'--check {fc!r} Hz: must be in (0, {MAX_CHECK_HZ:g}] Hz (a check '
                               f'simulates {PER_CYCLE} samples per cycle for {SETTLE:g} s)')
    return freqs


def simulated_gain(twin: Twin, taxel: int, u0: np.ndarray, f: float, amplitude: float,
                   settle: float = SETTLE, per_cycle: int = PER_CYCLE) -> complex:
    """The complex gain stroke / voltage of taxel ``taxel`` (0-based) at f [Hz] from a sine
    held at per_cycle samples per cycle (each sample the sine at the middle of its hold,
    so the hold's half-sample lag is taken out), fitted over the last half of at least
    ``settle`` seconds (and 12 cycles), after the start's transient has decayed.
    f in (0, MAX_CHECK_HZ] (:func:`check_frequencies`)."""
    cycles = max(12, int(np.ceil(f * settle)))
    dt = 1.0 / (f * per_cycle)
    start = twin.state
    ys, ts = [], []
    for k in range(cycles * per_cycle):
        u = u0.copy()
        u[taxel] += amplitude * np.sin(2 * np.pi * f * (k + 0.5) * dt)
        st = twin.advance(dt, voltage=u)
        if not st.ok:
            raise CommandError(f'sine at {f:g} Hz: {st.message}')
        ys.append(st.stroke[taxel])
        ts.append((k + 1) * dt)
    twin.state = start
    t, y = np.array(ts), np.array(ys)
    keep = t > t[-1] / 2
    X = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(X[keep], y[keep], rcond=None)
    return complex(a, b) / amplitude       # y = Im{G e^{i w t}} amp = amp (Re G sin + Im G cos)


def run(args: argparse.Namespace) -> int:
    scene = scene_from_args(args)
    N = scene.n
    if not 1 <= args.taxel <= N:
        raise CommandError(f'--taxel {args.taxel}: the scene has taxels 1..{N}')
    if not (0 < args.fmin < args.fmax and math.isfinite(args.fmax)):
        raise CommandError(f'--fmin {args.fmin!r}, --fmax {args.fmax!r}: need 0 < fmin < fmax, '
                           'finite')
    freqs = check_frequencies(args.check)
    i = args.taxel - 1
    u0 = (np.array(parse_list(args.bias, 'bias')) if args.bias
          else np.full(N, 0.5 * scene.full_activation_voltage))
    twin = Twin(scene)
    st = twin.update(voltage=u0)
    if not st.ok:
        raise CommandError(f'--bias: the state is not solved: {st.message}')
    ss = twin.linearize()
    f = np.logspace(np.log10(args.fmin), np.log10(args.fmax), 400)
    H = frequency_response(ss, i, f)
    if not np.all(np.isfinite(H)):
        raise CommandError(f'the frequency response of taxel {args.taxel} is not finite '
                           f'(the linearisation at the bias is singular)')
    output_dir(args.output)
    checks = []
    for fc in freqs:
        lin = complex(frequency_response(ss, i, np.array([fc]))[0])
        sim = simulated_gain(twin, i, u0, fc, 0.01 * max(u0[i], 1.0))
        checks.append({'f': fc, 'linear': [abs(lin), float(np.angle(lin, deg=True))],
                       'simulated': [abs(sim), float(np.angle(sim, deg=True))],
                       'magnitude_error': abs(abs(sim) / abs(lin) - 1),
                       'phase_error_deg': float(np.angle(sim / lin, deg=True))})
    csv_path = os.path.join(args.output, 'bode.csv')
    png_path = os.path.join(args.output, 'bode.png')
    with replacing(csv_path, png_path) as (csv_tmp, png_tmp):
        write_outputs(csv_tmp, png_tmp, f, H, checks, args.taxel)
    if args.json:
        print(json.dumps({'taxel': args.taxel, 'dc_gain': float(abs(H[0])), 'checks': checks,
                          'csv': csv_path, 'png': png_path}))
    else:
        print(f'taxel {args.taxel}: |G| at {f[0]:g} Hz = {abs(H[0]) * 1e9:.4g} nm/V '
              f'-> {csv_path}, {png_path}')
        for c in checks:
            print(f"  {c['f']:g} Hz: linear {c['linear'][0] * 1e9:.4g} nm/V "
                  f"{c['linear'][1]:.2f} deg, simulated {c['simulated'][0] * 1e9:.4g} nm/V "
                  f"{c['simulated'][1]:.2f} deg")
    return 0


def write_outputs(csv_path: str, png_path: str, f: np.ndarray, H: np.ndarray, checks: list,
                  taxel: int) -> None:
    """bode.csv (f [Hz], |G| [m/V], phase [deg]) and bode.png of the response H at f (K,)."""
    with open(csv_path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['f', 'magnitude', 'phase_deg'])
        for fk, hk in zip(f, H):
            w.writerow([f'{fk:.10g}', f'{abs(hk):.10g}', f'{np.angle(hk, deg=True):.10g}'])
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    a1.loglog(f, np.abs(H) * 1e9, label='linearize')
    a2.semilogx(f, np.unwrap(np.angle(H)) * 180 / np.pi)
    for c in checks:
        a1.loglog(c['f'], c['simulated'][0] * 1e9, 'o', color='C1')
        a2.semilogx(c['f'], c['simulated'][1], 'o', color='C1')
    if checks:
        a1.plot([], [], 'o', color='C1', label='simulated sine')
    a1.set_ylabel(f'|stroke{taxel} / v{taxel}| [nm/V]')
    a2.set_ylabel('phase [deg]')
    a2.set_xlabel('f [Hz]')
    a1.legend()
    for ax in (a1, a2):
        ax.grid(True, which='both', alpha=0.3)
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
