"""``dea-twin plot BAG -o FILE.png``: commands, strokes and capacitance over time.

BAG is a rosbag2 bag folder or a bare MCAP file (also a truncated one).

Topics are found by their last name component (``.../activation``,
``.../voltage``, ``.../strokes``, ``.../capacitance``, and the stamped
``.../strokes_stamped``, ``.../capacitance_stamped``), so a namespaced or
remapped twin plots too. Messages are decoded with
``rclpy.serialization.deserialize_message``.

**Which time.** A stamped topic (a ``sensor_msgs/JointState`` with the values as
``position``) is plotted against its header stamps: the twin's own clock, the simulated
time of each step (ROS time, or /clock when that is the twin's source). It is preferred
to the unstamped topic of the same quantity when both were recorded. An unstamped topic
(a ``Float64MultiArray``: the commands, and the states of a twin older than the stamped
topics) is plotted against its log time, the recorder's receive time, which on a loaded
machine bunches and delays the steps (issue 19: a 106.8 Hz ringing read as a 15 Hz
wobble). Each panel says which of the two it shows, and so does the x axis; each time
base starts at its own first message.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import stat
import sys
from collections import defaultdict
from typing import Iterator, NamedTuple

import numpy as np

from ..recording.errors import RecordingError
from ..model.text import printable
from ..recording.reader import RecordedMessage, iter_messages
from .common import replacing

F64 = 'std_msgs/msg/Float64MultiArray'
JOINT_STATE = 'sensor_msgs/msg/JointState'
STAMPED_SUFFIX = '_stamped'
HEADER_TIME = 'header stamp (the twin\'s clock)'
LOG_TIME = 'log time (received)'
# Lines drawn per panel: matplotlib takes ~1 ms per line and legend entry, so a recording
# of a 200 000-taxel twin took minutes (and the values of every taxel were kept); the
# first MAX_TAXELS_PLOTTED taxels are drawn and the panel says how many there are.
MAX_TAXELS_PLOTTED = 16

PANELS = (('activation', 'activation command', '', 1.0),
          ('voltage', 'voltage command', 'V', 1.0),
          ('strokes', 'stroke', 'µm', 1e6),
          ('capacitance', 'capacitance', 'pF', 1e12))


class Series(NamedTuple):
    """One quantity over time: t [s] (M,) from its time base's first message, values (M, n)
    of the first n <= MAX_TAXELS_PLOTTED taxels (SI units), of ``taxels`` in all, and the
    time base (HEADER_TIME or LOG_TIME). A tuple, so ``t, values = series[:2]`` reads."""

    t: np.ndarray
    values: np.ndarray
    taxels: int
    time: str


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument('file', metavar='BAG', help='bag folder or .mcap file')
    p.add_argument('-o', '--output', required=True, metavar='FILE.png')


def read_series(path: str) -> dict[str, Series]:
    """{'activation'|'voltage'|'strokes'|'capacitance': Series}; for each quantity its
    stamped topic (header stamps) when the recording has one, else its unstamped topic
    (log times).

    RecordingError naming the topic and message when a payload is not valid CDR of its
    type (rclpy raises RMWError and its type support prints to fd 2: both kept off).
    """
    from ..ros.recorder import message_class

    keys = {p[0] for p in PANELS}
    classes = {F64: message_class(F64), JOINT_STATE: message_class(JOINT_STATE)}
    rows: dict[tuple[str, bool], list[tuple[int, list[float], int]]] = defaultdict(list)
    with _quiet_stderr():
        for m in iter_messages(path):
            name = m.output_name
            stamped = name.endswith(STAMPED_SUFFIX) and m.type == JOINT_STATE
            key = name[:-len(STAMPED_SUFFIX)] if stamped else name
            if key not in keys or not (stamped or m.type == F64):
                continue
            msg = _decode(m, classes[m.type], len(rows[key, stamped]))
            if stamped:
                t, values = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.position
            else:
                t, values = m.log_time_ns, msg.data
            rows[key, stamped].append((t, list(values[:MAX_TAXELS_PLOTTED]), len(values)))
    chosen = {key: stamped for key, stamped in sorted(rows)}      # True (stamped) sorts last
    t0 = {stamped: min(r[0] for k, s in chosen.items() if s == stamped for r in rows[k, s])
          for stamped in set(chosen.values())}
    return {key: _series(rows[key, stamped], t0[stamped], stamped)
            for key, stamped in chosen.items()}


def _series(rows: list[tuple[int, list[float], int]], t0: int, stamped: bool) -> Series:
    """The rows (time [ns], values, taxels) of one topic as a Series, in time order."""
    rows = sorted(rows, key=lambda r: r[0])          # stamps may arrive out of order
    n = max(len(r[1]) for r in rows)
    v = np.full((len(rows), n), np.nan)
    for i, (_, vals, _) in enumerate(rows):
        v[i, :len(vals)] = vals
    t = np.array([(r[0] - t0) / 1e9 for r in rows])
    return Series(t, v, max(r[2] for r in rows), HEADER_TIME if stamped else LOG_TIME)


def _decode(m: RecordedMessage, cls: type, index: int) -> object:
    """One recorded message as ``cls``; RecordingError when its CDR does not decode."""
    from rclpy.serialization import deserialize_message
    try:
        return deserialize_message(m.data, cls)
    except RuntimeError as e:           # rclpy's RMWError: not CDR of this type
        why = ' '.join(str(e).split(',')[0].split())
        raise RecordingError(f'message {index + 1} on {printable(m.topic, 120)} (log time '
                             f'{m.log_time_ns} ns) is not a valid {m.type} ({why})') from None


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """File descriptor 2 sent to /dev/null while rosidl's C type support decodes (it prints
    "sequence size exceeds remaining buffer" there before rclpy raises), so a bad message
    gives the CLI's one error line only. Python's own sys.stderr is flushed first."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 2)
        finally:
            os.close(null)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def run(args: argparse.Namespace) -> int:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    if not args.output.endswith('.png'):
        raise RecordingError(f"output '{args.output}' must end in .png")
    parent = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(parent) or os.path.isdir(args.output):
        raise RecordingError(f"cannot write '{args.output}': "
                             + ('it is a folder' if os.path.isdir(args.output)
                                else f"folder '{parent}' does not exist"))
    if os.path.lexists(args.output) and not stat.S_ISREG(os.lstat(args.output).st_mode):
        raise RecordingError(f'output {printable(args.output, 200)} exists and is not a regular '
                             'file (a link, device or FIFO); not replacing it')
    series = read_series(args.file)
    if not series:
        raise RecordingError(f"'{args.file}' holds no activation, voltage, strokes or "
                             'capacitance messages')
    panels = [p for p in PANELS if p[0] in series]
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(8, 2.2 * len(panels) + 0.6),
                             squeeze=False)
    t_end = max(float(s.t[-1]) for s in series.values())
    for ax, (key, title, unit, scale) in zip(axes[:, 0], panels):
        _panel(ax, series[key], t_end, title, unit, scale)
    if axes[0, 0].get_legend_handles_labels()[0]:
        axes[0, 0].legend(loc='upper right', fontsize='small', ncol=3)
    times = sorted({s.time for s in series.values()})
    axes[-1, 0].set_xlabel('time since the first message [s], by ' + ' / '.join(
        f'{t} ({", ".join(k for k in series if series[k].time == t)})' for t in times),
        fontsize='small' if len(times) > 1 else None)
    fig.suptitle(printable(os.path.basename(os.path.normpath(args.file)), 80))
    fig.tight_layout()
    with replacing(args.output) as (tmp,):      # whole or not at all; no earlier file lost
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    base = {HEADER_TIME: 'header stamp', LOG_TIME: 'log time'}
    shown = ', '.join(f'{p[0]} ({base[series[p[0]].time]})' for p in panels)
    print(f'dea-twin plot: {shown} -> {args.output}')
    return 0


def _panel(ax, s: Series, t_end: float, title: str, unit: str, scale: float) -> None:
    """One quantity as step lines, one per taxel (the first MAX_TAXELS_PLOTTED), held to
    ``t_end`` [s]; the panel names its time base and, when cut, how many taxels there are."""
    t, v = s.t, s.values
    if t[-1] < t_end:      # a command holds until the next one: draw it to the end
        t, v = np.append(t, t_end), np.vstack([v, v[-1:]])
    with np.errstate(over='ignore', invalid='ignore'):      # 1e308 m in µm: inf, not drawn
        scaled = v * scale
    for j in range(v.shape[1]):
        ax.step(t, scaled[:, j], where='post', label=f'taxel {j + 1}')
    ax.set_ylabel(f'{title}\n[{unit}]' if unit else title)
    cut = (f'; taxels 1-{v.shape[1]} of {s.taxels}' if s.taxels > v.shape[1] else '')
    ax.set_title(f'by {s.time}{cut}', fontsize='small', loc='right')
    ax.grid(True, alpha=0.3)
