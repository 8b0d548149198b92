"""``dea-twin warmup``: compile every kernel once, into numba's cache, so no later process does.

Run by ``make``'s set-up step; run it once after a pip or colcon install (as the user
who will run the twin, or as the installer while the package folder is still writable:
dea_twin/model/jitcache.py says where the cache goes). A second run loads the cache and
takes a second or two.
"""

from __future__ import annotations

import argparse
import json

from ..model import jitcache, warmup


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument('--path', action='append', choices=[name for name, _ in warmup.PATHS],
                   help='warm only this path (repeatable; default: all)')
    p.add_argument('--keep', action='store_true',
                   help="keep the caches of older versions of the source (default: removed)")
    p.add_argument('--json', action='store_true', help='print one JSON object')


def run(args: argparse.Namespace) -> int:
    done = warmup.warm(args.path)
    pruned = [] if args.keep or done.cache is None else jitcache.prune(done.cache)
    if args.json:
        print(json.dumps({'seconds': dict(done.seconds), 'total': done.total, 'cache': done.cache,
                          'pruned': pruned}))
    else:
        each = ', '.join(f'{name} {s:.1f} s' for name, s in done.seconds)
        print(f'compiled code ready in {done.total:.1f} s ({each}); cache: {done.cache}'
              + (f'; {len(pruned)} older cache(s) removed' if pruned else ''))
    return 0
