"""``dea-twin study``: a Monte Carlo, Latin hypercube or grid study on Dask, to Parquet.

    dea-twin study STUDY.yaml -o DIR [--workers N | --scheduler ADDRESS] [--chunk-size K]
    dea-twin study --summary DIR [--spec 'stroke_2>=5e-6']

A rerun into the same DIR resumes: chunks already written are skipped; a changed study
is refused. The study file is described in dea_twin/study/spec.py.
"""

from __future__ import annotations

import argparse
import os
import sys


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument('study', nargs='?', metavar='STUDY.yaml', help='the study file')
    p.add_argument('-o', '--output', metavar='DIR',
                   help='results directory (DIR/part-XXXXX.parquet, one per chunk)')
    p.add_argument('--workers', type=int, default=None, metavar='N',
                   help='LocalCluster worker processes, 1 thread each (default: one per core; '
                        '0: no Dask, solve in this process)')
    p.add_argument('--scheduler', metavar='ADDRESS',
                   help='run on this running Dask scheduler (e.g. tcp://10.0.0.5:8786) instead '
                        'of a LocalCluster; its workers need dea_twin installed')
    p.add_argument('--chunk-size', type=int, default=None, metavar='K',
                   help='scenes per task (default: from the study, or ~2000 / N)')
    p.add_argument('--max-chunks', type=int, default=None, metavar='M',
                   help='compute at most M chunks this run, then stop with exit status 1 '
                        '(rerun to resume)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('--summary', metavar='DIR',
                   help='summarise the results in DIR: yield against --spec, and '
                        'DIR/summary_*.png histograms and scatter plots')
    p.add_argument('--spec', action='append', default=[], metavar='COND',
                   help="pass condition, e.g. 'stroke_2>=5e-6' or 'stroke_*>=2e-6,theta_1<0.1' "
                        '(repeatable; with --summary)')
    p.add_argument('--no-plots', action='store_true', help='with --summary: no figures')


def run(args: argparse.Namespace) -> int:
    from ..study import StudyError, load_study, run_study, summarize
    if args.summary is not None:
        if args.study is not None or args.output is not None:
            raise StudyError('--summary DIR takes no study file and no -o')
        print(summarize(args.summary, args.spec, plots=not args.no_plots).text())
        return 0
    if args.study is None or args.output is None:
        raise StudyError('give a study file and -o DIR (or --summary DIR)')
    if args.spec:
        raise StudyError('--spec goes with --summary DIR')
    most = 4 * (os.cpu_count() or 1)       # a LocalCluster of more only thrashes
    if args.workers is not None and not 0 <= args.workers <= most:
        raise StudyError(f'--workers {args.workers}: must be in [0, {most}] '
                         '(4 per core of this machine)')
    if args.workers is not None and args.scheduler is not None:
        raise StudyError('give --workers (a LocalCluster) or --scheduler, not both')
    if args.chunk_size is not None and args.chunk_size < 1:
        raise StudyError(f'--chunk-size {args.chunk_size}: must be >= 1')
    if args.max_chunks is not None and args.max_chunks < 0:
        raise StudyError(f'--max-chunks {args.max_chunks}: must be >= 0')
    study = load_study(args.study)
    report = run_study(study, args.output, workers=args.workers, scheduler=args.scheduler,
                       chunk_size=args.chunk_size, progress=not args.no_progress,
                       max_chunks=args.max_chunks)
    print(f'{args.study}: {report.scenes} scenes x {len(study.commands)} commands in '
          f'{report.chunks} chunks of {report.chunk_size}: {len(report.computed)} computed, '
          f'{len(report.skipped)} already written; {report.rows_ok} of {report.rows} rows ok '
          f'({report.elapsed:.1f} s) -> {args.output}')
    if report.recomputed:
        first, why = next(iter(report.recomputed.items()))
        more = len(report.recomputed) - 1
        print(f'computed again {len(report.recomputed)} part(s) that failed their check: '
              f'chunk {first} ({why})' + (f' and {more} more' if more else ''), file=sys.stderr)
    if report.message:
        print(report.message, file=sys.stderr)
    return report.status
