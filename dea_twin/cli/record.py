"""``dea-twin record -o DIR [TOPIC ...]``: ROS 2 topics into a rosbag2 bag until SIGINT/SIGTERM.

``-o DIR`` writes a bag folder as Jazzy's ``ros2 bag record -s mcap`` does:
``DIR/metadata.yaml`` and ``DIR/DIR_0.mcap``; ``ros2 bag info DIR`` and the
``rosbags`` library read it as it is. ``-o FILE.mcap`` still writes a bare MCAP
file (the same records, no metadata.yaml). An existing output is refused unless
``--overwrite``.

Without topics, everything the twin node publishes and subscribes is recorded
(``--node`` names the twin, default ``/dea_twin``). Chunks close after
``--chunk-seconds`` or ``--chunk-bytes``, whichever comes first, and are flushed
at once: a kill -9 loses at most the open chunk (``dea-twin recover`` completes
such a bag). A full disk ends the recording with a one-line error (exit 2),
leaving the file readable up to its last closed chunk.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time

from ..recording.errors import RecordingError, RecordingWriteError

MAX_CHUNK_BYTES = 1 << 30       # 1 GiB


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument('-o', '--output', required=True, metavar='DIR',
                   help='output bag folder (DIR/metadata.yaml, DIR/DIR_0.mcap); '
                        'a name ending in .mcap writes a bare MCAP file instead')
    p.add_argument('topics', nargs='*', metavar='TOPIC',
                   help='absolute topic names (default: every topic of the twin node)')
    p.add_argument('--node', default='/dea_twin',
                   help='fully qualified name of the twin node for the default topics '
                        '(default: /dea_twin)')
    p.add_argument('--chunk-seconds', type=float, default=0.5,
                   help='close a chunk after this many seconds (default 0.5)')
    p.add_argument('--chunk-bytes', type=int, default=256 * 1024,
                   help='close a chunk after this many bytes (default 262144)')
    p.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd',
                   help='chunk compression (default zstd)')
    p.add_argument('--duration', type=float, default=None,
                   help='stop by itself after this many seconds')
    p.add_argument('--overwrite', action='store_true',
                   help='replace an existing output, only if it is a recording dea-twin wrote '
                        '(never a link, device, FIFO, or another file or folder)')


def check_arguments(args: argparse.Namespace) -> None:
    """Refuse bad options and names before anything is created or replaced (and before
    rclpy is imported: loading rcl runs its own RMW check, which :func:`ensure_loopback`
    must come before)."""
    from ..model.errors import SceneError
    from ..model.text import shown
    from ..scenefile import full_node_name
    if args.duration is not None and not args.duration > 0:
        raise RecordingError(f'--duration {args.duration!r} must be > 0')
    if not 0 < args.chunk_seconds < math.inf:
        raise RecordingError(f'--chunk-seconds {args.chunk_seconds!r} must be a number > 0')
    if not 0 < args.chunk_bytes <= MAX_CHUNK_BYTES:
        raise RecordingError(f'--chunk-bytes {args.chunk_bytes} must be in [1, '
                             f'{MAX_CHUNK_BYTES}] (a chunk is held in memory until it closes)')
    if not args.output:
        raise RecordingError('-o needs a folder or FILE.mcap name')
    try:
        args.node = full_node_name(args.node)
    except SceneError as e:
        raise RecordingError(f'--node: {e}') from None
    for t in args.topics:
        if not t.startswith('/'):
            raise RecordingError(f'topic {shown(t, 80)} is not an absolute name '
                                 '(start it with /)')


def check_ros_names(args: argparse.Namespace) -> None:
    """rcl's refusals of the topic names and ``--ros-args``, on one line (after the DDS guard)."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    from ..model.text import shown
    from ..ros.params import check_with_rcl
    for t in args.topics:
        try:
            validate_full_topic_name(t)
        except InvalidTopicNameException as e:
            why = str(e).splitlines()[0].partition(': ')[2].rstrip(':')
            raise RecordingError(f'topic {shown(t, 80)} is not a ROS topic name: {why}') from None
    if args.ros_args:
        check_with_rcl(['dea-twin', *args.ros_args])


def run(args: argparse.Namespace) -> int:
    from ..recording import check_output, prepare_output
    from ..ros.env import ensure_loopback
    check_arguments(args)
    bare = args.output.endswith('.mcap')
    check_output(args.output, args.overwrite)      # nothing is changed before every check
    ensure_loopback()
    check_ros_names(args)
    prepare_output(args.output, args.overwrite)
    if hasattr(signal, 'SIGXFSZ'):
        # Past RLIMIT_FSIZE the kernel sends SIGXFSZ, which kills by default; ignored,
        # the write fails with EFBIG and ends the recording like a full disk.
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ..recording import BagWriter, RecordingWriter
    from ..ros.recorder import RecorderNode, default_topics

    topics: dict[str, str | None]
    if args.topics:
        known = default_topics(args.node)
        topics = {t: known.get(t) for t in args.topics}
    else:
        topics = dict(default_topics(args.node))
    kw = {'chunk_seconds': args.chunk_seconds, 'chunk_bytes': args.chunk_bytes,
          'compression': args.compression}
    writer = RecordingWriter(args.output, **kw) if bare else BagWriter(args.output, **kw)
    node = None
    failed: RecordingError | None = None
    t0 = time.monotonic()
    try:
        rclpy.init(args=['dea-twin', *args.ros_args])
        # Without topics: the twin's default topics, and whatever the twin node has on the
        # graph (a remapped topic under its remapped name).
        node = RecorderNode(writer, topics, follow=None if args.topics else args.node)
        print(f'dea-twin record: recording {len(topics)} topics to {args.output}',
              file=sys.stderr, flush=True)
        while rclpy.ok():
            try:
                rclpy.spin_once(node, timeout_sec=0.1)
            except Exception:
                # SIGINT/SIGTERM shut the context down between rclpy.ok() and the wait
                # set's creation: rcl raises RCLError ("the given context is not valid")
                # instead of ExternalShutdownException. A requested stop, not a crash
                # (seen once in ~20 runs of test_recording_round_trip[SIGTERM]).
                if rclpy.ok():
                    raise
                break
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RecordingWriteError as e:
        failed = e
    finally:
        try:
            writer.close()
        except RecordingError as e:         # disk full at the end, metadata.yaml unwritable
            failed = failed or e
        counts = dict(node.counts) if node is not None else {}
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if failed is not None:
        raise failed
    total = sum(counts.values())
    print(f'dea-twin record: {total} messages on {sum(1 for c in counts.values() if c)} topics '
          f'in {writer.chunks_closed} chunks -> {args.output}', file=sys.stderr)
    return 0
