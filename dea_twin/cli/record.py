"""``dea-twin record -o FILE.mcap [TOPIC ...]``: record ROS 2 topics to MCAP until SIGINT/SIGTERM.

Without topics, everything the twin node publishes and subscribes is recorded
(``--node`` names the twin, default ``/dea_twin``). The file uses the rosbag2
``ros2`` profile, so Foxglove and ``ros2 bag`` open it. Chunks close after
``--chunk-seconds`` or ``--chunk-bytes``, whichever comes first, and are flushed
at once: a kill -9 loses at most the open chunk.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from ..recording.errors import RecordingError


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument('-o', '--output', required=True, metavar='FILE.mcap', help='output file')
    p.add_argument('topics', nargs='*', metavar='TOPIC',
                   help='absolute topic names (default: every topic of the twin node)')
    p.add_argument('--node', default='/dea_twin',
                   help='fully qualified name of the twin node for the default topics '
                        '(default: /dea_twin)')
    p.add_argument('--chunk-seconds', type=float, default=0.5,
                   help='close a chunk after this many seconds (default 0.5)')
    p.add_argument('--chunk-bytes', type=int, default=256 * 1024,
                   help='close a chunk after this many bytes (default 262144)')
    p.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd')
    p.add_argument('--duration', type=float, default=None,
                   help='stop by itself after this many seconds')
    p.add_argument('--overwrite', action='store_true', help='replace an existing file')


def run(args: argparse.Namespace) -> int:
    from ..ros.env import ensure_loopback
    if not args.output.endswith('.mcap'):
        raise RecordingError(f"output '{args.output}' must end in .mcap")
    if os.path.exists(args.output) and not args.overwrite:
        raise RecordingError(f"output '{args.output}' exists (use --overwrite to replace it)")
    if args.duration is not None and not args.duration > 0:
        raise RecordingError(f'--duration {args.duration!r} must be > 0')
    for t in args.topics:
        if not t.startswith('/'):
            raise RecordingError(f"topic '{t}' is not an absolute name (start it with /)")
    ensure_loopback()

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ..recording import RecordingWriter
    from ..ros.recorder import RecorderNode, default_topics

    topics: dict[str, str | None]
    if args.topics:
        known = default_topics(args.node)
        topics = {t: known.get(t) for t in args.topics}
    else:
        topics = dict(default_topics(args.node))
    writer = RecordingWriter(args.output, chunk_seconds=args.chunk_seconds,
                             chunk_bytes=args.chunk_bytes, compression=args.compression)
    node = None
    t0 = time.monotonic()
    try:
        rclpy.init(args=['dea-twin', *args.ros_args])
        node = RecorderNode(writer, topics)
        print(f'dea-twin record: recording {len(topics)} topics to {args.output}',
              file=sys.stderr, flush=True)
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        writer.close()
        counts = dict(node.counts) if node is not None else {}
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    total = sum(counts.values())
    print(f'dea-twin record: {total} messages on {sum(1 for c in counts.values() if c)} topics '
          f'in {writer.chunks_closed + 1} chunks -> {args.output}', file=sys.stderr)
    return 0
