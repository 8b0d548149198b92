"""The ``dea-twin`` command line: one module per subcommand, each with ``add_parser`` and ``run``.

Subcommand modules are imported only when chosen, so ``dea-twin solve`` never
imports rclpy and starts fast.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys

from ..model.errors import DeaTwinError
from ..model.text import one_line, shown, shown_text
from .common import quiet_numerics

# name -> (module under dea_twin.cli, one-line help)
COMMANDS = {
    'solve': ('solve', 'solve the reference and one commanded state of a scene'),
    'sweep': ('sweep', "run one of the paper's parameter studies (CSV and figure)"),
    'study': ('study', 'run a Monte Carlo or grid study on Dask (Parquet), or summarise one'),
    'trace': ('trace', 'follow an equilibrium branch over a parameter, through folds'),
    'run': ('run', 'run the ROS 2 twin node on a scene'),
    'record': ('record', 'record ROS 2 topics to a rosbag2 bag folder (MCAP)'),
    'recover': ('recover', 'rewrite a killed recording as a complete rosbag2 bag'),
    'inspect': ('inspect', 'summarise an MCAP recording (also a truncated one)'),
    'plot': ('plot', 'plot commands, strokes and capacitance from an MCAP recording'),
    'bench': ('bench', 'run the benchmarks and write docs/BENCHMARKS.md'),
    'urdf': ('urdf', 'write a URDF (robot_description) of a scene for ros2_control'),
    'simulate': ('simulate', 'the time response of a scene to a held command (CSV and figure)'),
    'modes': ('modes', 'the undamped modes of a scene (table and mode-shape figure)'),
    'bode': ('bode', 'frequency response voltage -> stroke from the linearisation (checked)'),
    'fit': ('fit', 'fit scene keys to measurements of a device (estimates, errors, identifiability)'),
    'warmup': ('warmup', 'compile every kernel into the cache once (run after an install)'),
}


class _Parser(argparse.ArgumentParser):
    """argparse with the project's error form: one line on stderr, exit status 2."""

    def error(self, message: str):
        # argparse quotes some values raw ('unrecognized arguments: ...'): one line, bounded
        message = message.replace('\r', '\\r').replace('\n', '\\n')
        message = shown_text(message, 300)
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def build_parser(argv: list[str]) -> tuple[argparse.ArgumentParser, object | None]:
    parser = _Parser(prog='dea-twin', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    chosen = next((a for a in argv if not a.startswith('-')), None)
    module = None
    for name, (mod_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(f'{__name__}.{mod_name}')
            module.add_parser(p)
    return parser, module


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``dea-twin``; returns the exit code.

    Whatever goes wrong ends in one line on stderr: a DeaTwinError (exit 2), no memory
    or an output that cannot be written (stdout on a full disk: exit 2), a reader of
    stdout that stopped early (exit 141, silently, as SIGPIPE would).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    prog = 'dea-twin ' + shown_text(next((a for a in argv if not a.startswith('-')), ''), 80)
    if (getattr(sys.stdout, 'encoding', None) or 'utf-8').lower().replace('-', '') != 'utf8':
        with contextlib.suppress(AttributeError, ValueError):   # ascii: '\\xb5m' for 'µm'
            sys.stdout.reconfigure(errors='backslashreplace')
    try:
        code = _main(argv)
        if sys.stdout is not None:      # None: started with stdout closed
            sys.stdout.flush()          # a full disk behind stdout shows here, not at exit
        return code
    except BrokenPipeError:
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except MemoryError:
        print(f'{prog.strip()}: error: out of memory (a smaller scene, or more memory)',
              file=sys.stderr)
        return 2
    except OSError as e:                # stdout on a full disk, a library that cannot load
        text = one_line(f'{e.strerror or e}', 300)
        where = f' ({e.filename!r})' if e.filename else ''
        print(f'{prog.strip()}: error: {text}{where}', file=sys.stderr)
        return 2


def _main(argv: list[str]) -> int:
    parser, module = build_parser(argv)
    if module is None:
        chosen = next((a for a in argv if not a.startswith('-')), None)
        if chosen is not None:
            print(f"dea-twin: error: unknown command {shown(chosen, 80)} "
                  f"(commands: {', '.join(COMMANDS)})", file=sys.stderr)
            return 2
        if argv and argv[0] in ('-h', '--help'):
            parser.print_help()
            return 0
        what = f'unknown option {shown(argv[0], 80)}' if argv else 'no command given'
        print(f"dea-twin: error: {what} (commands: {', '.join(COMMANDS)}; "
              'see dea-twin --help)', file=sys.stderr)
        return 2
    # Everything after --ros-args belongs to ROS, not to argparse.
    ros_args: list[str] = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros_args = argv[:i], argv[i:]
    args = parser.parse_args(argv)
    args.ros_args = ros_args
    try:
        return int(quiet_numerics(module.run)(args) or 0)
    except DeaTwinError as e:
        text = str(e).replace('\r', '\\r').replace('\n', '\\n')     # one line, always
        print(f'dea-twin {args.command}: error: {text}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
