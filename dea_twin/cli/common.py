"""Pieces shared by the subcommands: scene arguments and their parsing."""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import stat
import warnings
from typing import Callable, Iterator

from ..model.errors import OutputError, SceneError
from ..model.scene import NODE_NAME, Scene
from ..model.text import shown
from ..scenefile import load_scene
from ..yamlio import parse_value


def quiet_numerics(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``run`` of a subcommand with numpy's, scipy's and matplotlib's warnings silenced.

    The CLI's stderr is one line: the error, if any. A RuntimeWarning (numpy's overflow,
    scipy's LinAlgWarning) or a UserWarning (matplotlib's 'Data has no positive values'
    for a gain of 0, scipy.signal's BadCoefficients) added lines before it (measured:
    ``bode --bias 0,0,0``, ``bode --fmin 1e-300 --fmax 1e300``). A result they would
    spoil is refused by its own check (a non-finite frequency response, for one).
    """
    @functools.wraps(run)
    def quiet(args: argparse.Namespace) -> int:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)
            warnings.simplefilter('ignore', UserWarning)
            return run(args)
    return quiet


def add_scene_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('scene', metavar='SCENE', help='scene file (ROS 2 parameters YAML)')
    p.add_argument('--set', dest='overrides', action='append', default=[], metavar='KEY=VALUE',
                   help='override a scene key; VALUE is YAML, e.g. --set taxels=5 or '
                        '--set spacer_radius=[0.002,0.0025,0.003] (repeatable)')
    p.add_argument('--node', default='/' + NODE_NAME, metavar='FULL_NAME',
                   help="the twin's full node name, which picks SCENE's node block as "
                        "'dea-twin run' does (default: %(default)s; e.g. /left/dea_twin)")


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep or not key:
            raise SceneError(f'--set {shown(item)}: expected KEY=VALUE')
        out[key.strip()] = parse_value(value)
    return out


def scene_from_args(args: argparse.Namespace) -> Scene:
    return load_scene(args.scene, node=getattr(args, 'node', '/' + NODE_NAME),
                      **parse_overrides(args.overrides))


def parse_list(text: str, name: str) -> list[float]:
    """'0,1,0' -> [0.0, 1.0, 0.0]; a one-line error naming the option otherwise."""
    try:
        return [float(x) for x in text.split(',')]
    except ValueError:
        from ..model.errors import CommandError
        raise CommandError(f'--{name} {shown(text)}: expected comma-separated numbers') from None


def output_dir(path: str) -> str:
    """Create the ``-o`` folder (and its parents) before any work; OutputError if it cannot be."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise OutputError(f'-o {shown(path)}: cannot create the folder: {e.strerror}') from None
    return path


def check_replaceable(*paths: str) -> None:
    """OutputError for an output that exists and is not a regular file (a directory, FIFO,
    device or symlink): never replaced. A command calls it before its work too."""
    for p in paths:
        if os.path.lexists(p) and not (os.path.isfile(p) and not os.path.islink(p)):
            kind = ('a symbolic link' if os.path.islink(p) else 'a directory' if os.path.isdir(p)
                    else 'a FIFO' if stat.S_ISFIFO(os.stat(p).st_mode) else 'a special file')
            raise OutputError(f'cannot write {shown(p)}: it is {kind}, not a regular file '
                              '(left as it is)')


@contextlib.contextmanager
def replacing(*paths: str) -> Iterator[list[str]]:
    """Temporary names for ``paths`` (same folder, same extension), each moved over its
    path only when all were written: a failed or interrupted run leaves the earlier
    outputs as they were and no partial file under an output's name. An output that
    exists and is not a regular file (a directory, FIFO, device or symlink) is refused
    before anything is written."""
    check_replaceable(*paths)
    tmps = [os.path.join(os.path.dirname(p), f'.{os.path.basename(p)}.{os.getpid()}.tmp'
                         f'{os.path.splitext(p)[1]}') for p in paths]
    try:
        yield tmps
        for tmp, path in zip(tmps, paths):
            os.replace(tmp, path)
    except OSError as e:
        name = (paths[tmps.index(e.filename)] if e.filename in tmps
                else e.filename if e.filename in paths else paths[0])
        raise OutputError(f'cannot write {shown(name)}: {e.strerror or e}') from None
    finally:
        for tmp in tmps:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
