"""Measurement data for a fit from a recording of the twin's topics (a bag folder or MCAP).

What is read (any namespace: the last name of a topic counts):

- the commands: ``.../voltage`` or ``.../activation`` (``std_msgs/Float64MultiArray``,
  one kind), at their log times (a command carries no stamp);
- the outputs: ``.../strokes_stamped`` and ``.../capacitance_stamped``
  (``sensor_msgs/JointState``, the values as ``position``) at their header stamps, the
  twin's own clock; a recording older than those topics has ``.../strokes`` and
  ``.../capacitance`` (``Float64MultiArray``) at their log times, enough for steady states.

How rows are made, by the fit's scene (the same scene the fit starts from):

- ``dynamics: static``: steady-state rows, one per command: the command and the last
  state recorded after it and before the next command (a command with no state after it
  gives no row).
- a twin in time: a time series, one row per recorded step, t from the twin's start at
  rest (the step before the first recorded one ends at t = 0, so a recording must start
  before the first command). The command acting on each step:
  - ``lockstep: true``: exact, one step per command message, the k-th command acts on
    the k-th step (the node's contract, docs/ROS.md), so the k-th recorded state is step
    k and its stamp must be k time steps after the twin's start;
  - in real time, by arrival: a command acts on the first step whose state was logged
    after it. The node takes a command at its next step, so this is off by at most the
    steps of one batch (one step at real_time_factor 1 on an idle machine): fit a
    time series from a lockstep recording where the timing matters.

The messages are decoded by :mod:`dea_twin.recording.samples` (the ``rosbags`` type store
for Jazzy: pure Python, no ROS environment needed; the project's truncation-tolerant
reader), whose RecordingError becomes a DataError naming the recording.
"""

from __future__ import annotations

import os

import numpy as np

from ..model.text import printable
from ..recording.errors import RecordingError
from ..recording.samples import COMMANDS, F64, OUTPUTS, Sample, preferred, read_samples
from .data import MAX_ROWS, FitData
from .errors import DataError

# the recorded output (recording.samples.OUTPUTS) -> its FitData output name
FIT_OUTPUTS = {'strokes': 'stroke', 'capacitance': 'capacitance'}
# two stamps of one step [ns]: the node stamps epoch + round(t * 1e9)
STAMP_SLACK_NS = 2


def is_recording(path: str | os.PathLike) -> bool:
    """True for a bag folder or an ``.mcap`` file (else DATA is a CSV)."""
    p = os.fspath(path)
    return os.path.isdir(p) or p.lower().endswith('.mcap')


def _samples(path: str) -> tuple[dict[str, list[Sample]], dict[tuple[str, bool], list[Sample]],
                                 str]:
    """(commands by kind, outputs by (quantity, stamped), source); at most 4 MAX_ROWS
    messages (a fit reads at most a recording of that size)."""
    source = printable(os.fspath(path), 120)
    try:
        recorded = read_samples(path, COMMANDS + OUTPUTS, limit=4 * MAX_ROWS)
    except RecordingError as e:
        raise DataError(f'{source}: {e}') from None
    commands = {q: recorded[q, False] for q in COMMANDS if (q, False) in recorded}
    outputs = {k: v for k, v in recorded.items() if k[0] in OUTPUTS}
    return commands, outputs, source


def _command_kind(commands: dict[str, list[Sample]], source: str) -> str:
    kinds = sorted(commands)
    if not kinds:
        raise DataError(f'{source}: no command recorded (topics .../voltage or .../activation, '
                        f'{F64})')
    if len(kinds) > 1:
        raise DataError(f'{source}: both voltage and activation commands recorded; '
                        'a fit reads one kind')
    return kinds[0]


def _output_series(outputs: dict[tuple[str, bool], list[Sample]], source: str,
                   stamped_only: bool) -> dict[str, list[Sample]]:
    """FitData output name -> samples in time order: the stamped topic where recorded."""
    chosen = preferred(outputs, stamped_only=stamped_only)
    out = {FIT_OUTPUTS[q]: chosen[q][1] for q in OUTPUTS if q in chosen}
    if not out:
        what = ('.../strokes_stamped or .../capacitance_stamped (JointState: a twin in time '
                'needs its stamps)' if stamped_only else
                '.../strokes(_stamped) or .../capacitance(_stamped)')
        raise DataError(f'{source}: no output recorded ({what})')
    return out


def _values(samples: list[Sample], n: int, what: str, source: str) -> np.ndarray:
    bad = next((k for k, s in enumerate(samples) if len(s.values) != n), None)
    if bad is not None:
        raise DataError(f'{source}: {what} message {bad + 1} has {len(samples[bad].values)} values, '
                        f'the scene {n} taxels')
    arr = np.array([s.values for s in samples], dtype=float).reshape(len(samples), n)
    if not np.all(np.isfinite(arr)):
        k = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
        raise DataError(f'{source}: {what} message {k + 1} is not finite')
    return arr


def _steady(kind: str, cmds: list[Sample], outs: dict[str, list[Sample]], n: int,
            source: str) -> FitData:
    """One row per command: the last state logged after it and before the next one."""
    cmds = sorted(cmds, key=lambda s: s.log_ns)
    logs = np.array([c.log_ns for c in cmds] + [2**62], dtype=np.int64)
    found = {}
    for name, samples in outs.items():
        samples = sorted(samples, key=lambda s: s.log_ns)
        at = np.array([s.log_ns for s in samples], dtype=np.int64)
        last = np.searchsorted(at, logs[1:], side='left') - 1    # last one before the next
        ok = (last >= 0) & (at[np.maximum(last, 0)] > logs[:-1])  # ... and after this one
        found[name] = (samples, last, ok)
    rows = np.flatnonzero(np.logical_and.reduce([ok for _, _, ok in found.values()]))
    if not rows.size:
        raise DataError(f'{source}: no state recorded after a command')
    commands = _values([cmds[k] for k in rows], n, kind, source)
    outputs = {name: _values([samples[last[k]] for k in rows], n, name, source)
               for name, (samples, last, _) in found.items()}
    return FitData(kind, commands, outputs, None, source)


def _in_time(kind: str, cmds: list[Sample], outs: dict[str, list[Sample]], n: int,
             time_step: float, lockstep: bool, source: str) -> FitData:
    """One row per recorded step (module docstring)."""
    for name, samples in outs.items():
        if np.any(np.diff([s.time_ns for s in samples]) <= 0):
            raise DataError(f'{source}: a stamp of the {name} repeats (two twins, or a reset, in '
                            'one recording?)')
    steps = next(iter(outs.values()))
    stamps = np.array([s.time_ns for s in steps], dtype=np.int64)
    for samples in outs.values():               # the steps every output has
        stamps = np.intersect1d(stamps, [s.time_ns for s in samples])
    kept = set(stamps.tolist())
    steps = [s for s in steps if s.time_ns in kept]
    dt_ns = int(round(time_step * 1e9))
    cmds = sorted(cmds, key=lambda s: s.log_ns)
    zero = Sample(0, 0, np.zeros(n), n)
    if lockstep:
        # one step per command message: the j-th message acts on step j; a node publishes
        # its start's state (step 0, t = 0) too, when the recorder was up to hear it
        at_start = len(cmds) == len(stamps) - 1
        if len(cmds) < len(stamps) - 1:
            raise DataError(f'{source}: {len(stamps)} states but {len(cmds)} commands recorded '
                            '(lockstep: one step per command; the recording must hold them all)')
        index = np.arange(len(stamps)) + (0 if at_start else 1)
        start = stamps[0] - index[0] * dt_ns
        off = np.abs(stamps - (start + index * dt_ns)) > STAMP_SLACK_NS
        if np.any(off):
            k = int(np.flatnonzero(off)[0])
            raise DataError(f'{source}: state {k + 1} is stamped {(stamps[k] - start) / 1e9:.9g} s '
                            f'after the start, not {index[k] * time_step:.9g} s: the recording '
                            "misses steps (or the scene's time_step is not the recorded twin's)")
        following = [cmds[min(j, len(cmds) - 1)] for j in index]   # acting on step j + 1
        initial = None if at_start else cmds[0]
    else:
        # by arrival: the newest command logged before the step's state (module docstring);
        # rest before the first recorded step changes nothing, so t starts one step before it
        start = stamps[0] - dt_ns
        acting, j = [], -1
        logs = [c.log_ns for c in cmds]
        for s in steps:
            while j + 1 < len(cmds) and logs[j + 1] < s.log_ns:
                j += 1
            acting.append(cmds[j] if j >= 0 else zero)
        following, initial = acting[1:] + acting[-1:], acting[0]
    # a row's command is held on (t_k, t_k+1]: the one acting on the next step; the first
    # recorded step's own command is held from t = 0 (FitData.initial)
    outputs = {name: _values([s for s in samples if s.time_ns in kept], n, name, source)
               for name, samples in outs.items()}
    return FitData(kind, _values(following, n, kind, source), outputs, (stamps - start) / 1e9,
                   source, initial=None if initial is None else _values([initial], n, kind, source)[0])


def read_recording(path: str | os.PathLike, scene, outputs=None) -> FitData:
    """The fit data of a recording (module docstring), rows made for ``scene`` (its taxels,
    dynamics, time_step and lockstep); ``outputs``: the output names to keep ('stroke',
    'capacitance'; None: every one recorded; a recording holds what the node published,
    so the fit's sigmas choose). DataError naming the problem otherwise."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise DataError(f'{printable(p, 120)}: no such bag folder or MCAP file')
    commands, recorded, source = _samples(p)
    kind = _command_kind(commands, source)
    dynamic = scene.dynamics != 'static'
    outs = _output_series(recorded, source, stamped_only=dynamic)
    if outputs is not None:
        missing = [k for k in outputs if k not in outs]
        if missing:
            raise DataError(f'{source}: no {", ".join(map(str, missing))} recorded (it has '
                            f'{", ".join(outs)})')
        outs = {k: v for k, v in outs.items() if k in set(outputs)}
    if dynamic:
        return _in_time(kind, commands[kind], outs, scene.n, float(scene.time_step),
                        bool(scene.lockstep), source)
    return _steady(kind, commands[kind], outs, scene.n, source)
