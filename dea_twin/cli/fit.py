"""``dea-twin fit SCENE DATA --free NAMES --sigma OUT=S[,OUT=S] -o FITTED.yaml --report REPORT.json``.

Fits the free scene keys to a device's measurements (dea_twin/calibration): writes the
scene with the estimates (loads with ``load_scene``), a JSON report (estimates,
standard errors, correlations, reduced chi-square, identifiable, warnings) and, with
``--plot``, a figure of data, fit and residuals. Exit 0 with both files written, also
when the parameters are not identifiable (the warnings say which combination the data
leave free, on stderr too); exit 2 with one line for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys

from ..calibration import CalibrationError, is_recording, read_csv, read_recording
from ..calibration.fit import fit
from ..calibration.scene_file import scene_yaml
from ..model.text import shown
from .common import add_scene_arguments, check_replaceable, replacing, scene_from_args


def add_parser(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    p.add_argument('data', metavar='DATA', help='measurements: a CSV (voltage_i or activation_i, '
                   'stroke_i, capacitance_i, G_i_x, G_i_y, theta_i; optional t), or a bag '
                   'folder / .mcap recorded from the twin (dea-twin record)')
    p.add_argument('--free', required=True, metavar='NAMES',
                   help='scene keys to fit, comma-separated; key:per_taxel for one value per taxel')
    p.add_argument('--sigma', required=True, metavar='OUT=S[,OUT=S]',
                   help='noise standard deviation of each measured output [SI], e.g. '
                        'stroke=1e-7,capacitance=1e-14')
    p.add_argument('-o', '--output', required=True, metavar='FITTED.yaml',
                   help='the scene with the estimates in it')
    p.add_argument('--report', required=True, metavar='REPORT.json', help='the fit report')
    p.add_argument('--plot', metavar='PNG', help='data, fit and residual / sigma per output')


def parse_sigma(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in text.split(','):
        name, sep, value = item.partition('=')
        try:
            out[name.strip()] = float(value)
        except ValueError:
            sep = ''
        if not sep or not name.strip():
            raise CalibrationError(f'--sigma {shown(item)}: expected OUT=S, e.g. stroke=1e-7')
    return out


def run(args: argparse.Namespace) -> int:
    paths = [args.output, args.report] + ([args.plot] if args.plot else [])
    check_replaceable(*paths)                     # before the fit, not after it
    scene = scene_from_args(args)
    sigma = parse_sigma(args.sigma)
    data = (read_recording(args.data, scene, outputs=list(sigma)) if is_recording(args.data)
            else read_csv(args.data))
    result = fit(scene, data, args.free, sigma)
    with replacing(*paths) as tmps:
        with open(tmps[0], 'w') as f:
            f.write(scene_yaml(result.scene, f'fitted by dea-twin fit to {args.data}'))
        with open(tmps[1], 'w') as f:
            json.dump(result.report(), f, indent=1)
        if args.plot:
            from ..calibration.plot import residual_figure
            residual_figure(data, result, tmps[2])
    for name in result.names:
        print(f'{name:>24} = {result.estimates[name]:.6g} +- {result.std_errors[name]:.2g}')
    print(f'chi2_reduced = {result.chi2_reduced:.3g}, identifiable = {result.identifiable}, '
          f'{result.nfev} evaluations in {result.seconds:.2f} s -> {args.output}, {args.report}')
    for w in result.warnings:
        print(f'dea-twin fit: warning: {w}', file=sys.stderr)
    return 0
