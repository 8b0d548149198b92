"""``dea-twin recover BROKEN -o FIXED``: a killed recording rewritten as a complete rosbag2 bag.

BROKEN is a bag folder (with or without metadata.yaml) or a bare .mcap file,
for instance what ``dea-twin record`` leaves after SIGKILL or a full disk: no
summary, no footer. Every message of its complete chunks is written to FIXED
(a bag folder; a name ending in .mcap gives a bare file) with summary, indexes,
statistics, the rosbag2 metadata record and metadata.yaml, so ``ros2 bag``,
rosbags, mcap_ros2 and Foxglove read it. Exit 0 on success (the message says
whether the input was truncated, where its scan stopped, and which channels could
not be written again and were skipped); 2 on an error. ``--overwrite`` replaces only
a recording dea-twin wrote.
"""

from __future__ import annotations

import argparse
import sys


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument('broken', metavar='BROKEN', help='bag folder or .mcap file to recover')
    p.add_argument('-o', '--output', required=True, metavar='FIXED',
                   help='output bag folder (or FILE.mcap for a bare file)')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing output, only if it is a recording dea-twin wrote '
                        '(never a link, device, FIFO, or another file or folder)')
    p.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd',
                   help='chunk compression of the output (default zstd)')


def run(args: argparse.Namespace) -> int:
    from ..model.text import printable
    from ..recording.recover import recover
    r = recover(args.broken, args.output, overwrite=args.overwrite,
                compression=args.compression)
    print(f'dea-twin recover: {printable(r.message, 2000)}', file=sys.stderr)   # one line
    return 0
