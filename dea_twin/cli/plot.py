"""``dea-twin plot BAG -o FILE.png``: commands, strokes and capacitance over time.

BAG is a rosbag2 bag folder or a bare MCAP file (also a truncated one).

Topics are found by their last name component (``.../activation``,
``.../voltage``, ``.../strokes``, ``.../capacitance``, and the stamped
``.../strokes_stamped``, ``.../capacitance_stamped``), so a namespaced or
remapped twin plots too; the measured outputs of MODEL.md 12 (``.../measured/strokes``,
``.../measured/capacitance`` and their stamped ``.../measured/joint_states``,
``.../measured/capacitance_stamped``) are drawn dashed beside the exact ones, in the
same colour per taxel. The messages are decoded by :mod:`dea_twin.recording.samples`
(the ``rosbags`` type store; a payload that is not valid CDR of its type is refused
with one line naming the topic and the message).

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
import os
import stat
from typing import NamedTuple

import numpy as np

from ..model.text import printable
from ..recording.errors import RecordingError
from ..recording.samples import QUANTITIES, Sample, preferred, read_samples
from .common import replacing

HEADER_TIME = 'header stamp (the twin\'s clock)'
LOG_TIME = 'log time (received)'
MEASURED_PREFIX = 'measured/'   # the measured form of a panel's quantity: MEASURED_PREFIX + key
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
    """{quantity: Series} for the quantities of recording.samples.QUANTITIES recorded
    ('activation', 'voltage', 'strokes', 'capacitance', 'measured/strokes',
    'measured/capacitance', in that order); for each its stamped topic (header stamps)
    when the recording has one, else its unstamped topic (log times).

    RecordingError naming the topic and message when a payload is not valid CDR of its type.
    """
    chosen = preferred(read_samples(path, max_values=MAX_TAXELS_PLOTTED))
    t0 = {stamped: min(s.time_ns for st, samples in chosen.values() if st == stamped
                       for s in samples)
          for stamped in {st for st, _ in chosen.values()}}
    return {q: _series(chosen[q][1], t0[chosen[q][0]], chosen[q][0])
            for q in QUANTITIES if q in chosen}


def _series(samples: list[Sample], t0: int, stamped: bool) -> Series:
    """The samples of one topic (in time order) as a Series, t from ``t0`` [ns]."""
    n = max(len(s.values) for s in samples)
    v = np.full((len(samples), n), np.nan)
    for i, s in enumerate(samples):
        v[i, :len(s.values)] = s.values
    t = np.array([(s.time_ns - t0) / 1e9 for s in samples])
    return Series(t, v, max(s.taxels for s in samples), HEADER_TIME if stamped else LOG_TIME)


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
    panels = [p for p in PANELS if p[0] in series or MEASURED_PREFIX + p[0] in series]
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(8, 2.2 * len(panels) + 0.6),
                             squeeze=False)
    t_end = max(float(s.t[-1]) for s in series.values())
    for ax, (key, title, unit, scale) in zip(axes[:, 0], panels):
        _panel(ax, series.get(key), series.get(MEASURED_PREFIX + key), t_end, title, unit, scale)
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
    shown = ', '.join(f'{k} ({base[s.time]})' for k, s in series.items())
    print(f'dea-twin plot: {shown} -> {args.output}')
    return 0


def _panel(ax, exact: Series | None, measured: Series | None, t_end: float, title: str,
           unit: str, scale: float) -> None:
    """One quantity as step lines, one per taxel (the first MAX_TAXELS_PLOTTED), held to
    ``t_end`` [s]: the exact values solid, the measured ones (MODEL.md 12) dashed in the
    same colour; the panel names the time base and, when cut, how many taxels there are."""
    notes = []
    for s, style in ((exact, '-'), (measured, '--')):
        if s is None:
            continue
        t, v = s.t, s.values
        if t[-1] < t_end:      # a command holds until the next one: draw it to the end
            t, v = np.append(t, t_end), np.vstack([v, v[-1:]])
        with np.errstate(over='ignore', invalid='ignore'):      # 1e308 m in µm: inf, not drawn
            scaled = v * scale
        labelled = s is exact or exact is None          # one legend entry per taxel
        for j in range(v.shape[1]):
            ax.step(t, scaled[:, j], where='post', color=f'C{j % 10}', linestyle=style,
                    label=f'taxel {j + 1}' if labelled else None)
        cut = (f'; taxels 1-{v.shape[1]} of {s.taxels}' if s.taxels > v.shape[1] else '')
        notes.append(f'{"dashed: measured, " if s is measured else ""}by {s.time}{cut}')
    ax.set_ylabel(f'{title}\n[{unit}]' if unit else title)
    ax.set_title('; '.join(notes), fontsize='small', loc='right')
    ax.grid(True, alpha=0.3)
