"""Measurement data for a fit: commands and measured outputs per row, from a CSV file.

Columns (SI units), i = 1..N:

- the command: ``voltage_i`` [V] or ``activation_i`` [-] (one kind, every taxel);
- outputs, any of: ``stroke_i`` [m], ``capacitance_i`` [F], ``G_i_x``, ``G_i_y`` [m],
  ``theta_i`` [rad];
- optionally ``t`` [s]: then the rows are a time series from the reference state at
  rest, each row's command held until the next row and its outputs measured at its
  time; without it every row is a steady state.

Read with bounded memory and time: at most :data:`MAX_ROWS` rows and
:data:`MAX_BYTES` bytes (a static row costs a solve per residual evaluation, ~20 us at
N = 3: a fit over more rows than that is a study, not a calibration).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import stat
from dataclasses import dataclass

import numpy as np

from ..model.text import shown
from .errors import DataError

MAX_ROWS = 100_000
MAX_BYTES = 64 * 2**20
OUTPUTS = ('stroke', 'capacitance', 'G_x', 'G_y', 'theta')
"""The outputs a fit can compare, as :class:`FitData.outputs` names them."""
COMMANDS = ('voltage', 'activation')
_COLUMN = re.compile(r'^(?:(voltage|activation|stroke|capacitance|theta)_(\d+)|G_(\d+)_([xy]))$')


@dataclass(frozen=True)
class FitData:
    """Commands and measurements of one device.

    command: 'voltage' or 'activation'; commands: (T, N); outputs: name -> (T, N), names
    from :data:`OUTPUTS`; t: (T,) [s], increasing, or None for steady-state rows;
    source: where it came from (for messages); initial: (N,) the command held from t = 0
    to the first row of a time series (None: 0; a recording's first step has one)."""

    command: str
    commands: np.ndarray
    outputs: dict[str, np.ndarray]
    t: np.ndarray | None = None
    source: str = 'data'
    initial: np.ndarray | None = None

    @property
    def rows(self) -> int:
        return self.commands.shape[0]

    @property
    def taxels(self) -> int:
        return self.commands.shape[1]

    def __post_init__(self) -> None:
        if self.command not in COMMANDS:
            raise DataError(f'{self.source}: command kind {self.command!r} must be one of {COMMANDS}')
        c = np.asarray(self.commands, dtype=float)
        if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] < 1:
            raise DataError(f'{self.source}: commands must be (rows, taxels), got shape {c.shape}')
        if not self.outputs:
            raise DataError(f'{self.source}: no measured output (columns {", ".join(OUTPUTS)})')
        for name, y in self.outputs.items():
            if name not in OUTPUTS:
                raise DataError(f'{self.source}: unknown output {name!r} (known: {", ".join(OUTPUTS)})')
            if np.shape(y) != c.shape:
                raise DataError(f'{self.source}: output {name!r} has shape {np.shape(y)}, '
                                f'the commands {c.shape}')
        if self.t is not None:
            t = np.asarray(self.t, dtype=float)
            if t.shape != (c.shape[0],) or not np.all(np.diff(t) > 0) or t[0] < 0:
                raise DataError(f'{self.source}: column t must rise strictly from t >= 0 [s]')
        if self.initial is not None:
            if self.t is None:
                raise DataError(f'{self.source}: a start command needs a time series (t)')
            u0 = np.asarray(self.initial, dtype=float)
            if u0.shape != (c.shape[1],) or not np.all(np.isfinite(u0)):
                raise DataError(f'{self.source}: the start command must be {c.shape[1]} finite '
                                f'numbers, got shape {u0.shape}')


def _number(text: str, row: int, column: str, source: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise DataError(f'{source}: row {row}, column {column!r}: {text[:40]!r} is not a '
                        'number') from None
    if not math.isfinite(x):
        raise DataError(f'{source}: row {row}, column {column!r}: {text[:40]!r} is not a '
                        'finite number (a missing measurement: drop the row)')
    return x


def _layout(header: list[str], source: str) -> tuple[str, int, dict[str, list[int]], int | None]:
    """(command kind, N, output name -> column index per taxel, index of t) of a header."""
    found: dict[str, dict[int, int]] = {}
    t_col = None
    for j, raw in enumerate(header):
        name = raw.strip()
        if name == 't':
            t_col = j
            continue
        m = _COLUMN.match(name)
        if m is None:
            raise DataError(f'{source}: unknown column {shown(name, 60)} (expected t, voltage_i or '
                            'activation_i, stroke_i, capacitance_i, G_i_x, G_i_y, theta_i)')
        kind, i = (m.group(1), m.group(2)) if m.group(1) else (f'G_{m.group(4)}', m.group(3))
        slot = found.setdefault(kind, {})
        if int(i) in slot:
            raise DataError(f'{source}: column {name!r} appears twice')
        slot[int(i)] = j
    kinds = [k for k in COMMANDS if k in found]
    if len(kinds) != 1:
        raise DataError(f'{source}: needs the command as voltage_i or activation_i columns '
                        f'(one kind), found {kinds or "neither"}')
    n = len(found[kinds[0]])
    for kind, slot in found.items():
        if sorted(slot) != list(range(1, n + 1)):
            raise DataError(f'{source}: columns of {kind!r} are for taxels {sorted(slot)}, '
                            f'the command for 1..{n}')
    columns = {k: [found[k][i] for i in range(1, n + 1)] for k in found if k not in COMMANDS}
    return kinds[0], n, {'command': [found[kinds[0]][i] for i in range(1, n + 1)], **columns}, t_col


def _open_regular(path: str) -> io.TextIOBase:
    try:
        st = os.stat(path)
    except OSError as e:
        raise DataError(f'data file {path!r}: {e.strerror}') from None
    if not stat.S_ISREG(st.st_mode):
        raise DataError(f'data file {path!r} is not a regular file')
    if st.st_size > MAX_BYTES:
        raise DataError(f'data file {path!r} has {st.st_size} bytes, more than {MAX_BYTES} '
                        f'(at most {MAX_ROWS} rows)')
    try:
        return open(path, newline='', encoding='utf-8')
    except OSError as e:
        raise DataError(f'data file {path!r}: {e.strerror}') from None


def read_csv(path: str | os.PathLike) -> FitData:
    """The :class:`FitData` of a CSV file (module docstring); DataError naming the row and
    column of the first problem."""
    path = os.fspath(path)
    source = f'data file {path!r}'
    with _open_regular(path) as f:
        try:
            reader = csv.reader(f)
            header = next(reader, None)
            if not header:
                raise DataError(f'{source} is empty')
            kind, n, layout, t_col = _layout(header, source)
            rows = []
            for number, cells in enumerate(reader, start=2):
                if not cells or all(not c.strip() for c in cells):
                    continue
                if len(rows) >= MAX_ROWS:
                    raise DataError(f'{source} has more than {MAX_ROWS} rows')
                if len(cells) != len(header):
                    raise DataError(f'{source}: row {number} has {len(cells)} cells, the header '
                                    f'{len(header)}')
                rows.append([_number(c, number, header[j].strip(), source)
                             for j, c in enumerate(cells)])
        except UnicodeDecodeError:
            raise DataError(f'{source} is not UTF-8 text') from None
        except csv.Error as e:
            raise DataError(f'{source}: {e}') from None
    if not rows:
        raise DataError(f'{source} has a header but no rows')
    a = np.array(rows)
    outputs = {name: a[:, cols] for name, cols in layout.items() if name != 'command'}
    return FitData(kind, a[:, layout['command']], outputs,
                   None if t_col is None else a[:, t_col], source)


def write_csv(path: str | os.PathLike, data: FitData) -> None:
    """Write ``data`` in the layout :func:`read_csv` reads (round trip). DataError for data
    with a nonzero start command (a CSV series starts at rest with 0: it has no place)."""
    if data.initial is not None and np.any(np.asarray(data.initial) != 0):
        raise DataError(f'{data.source}: a CSV holds no start command; this time series '
                        'starts with a nonzero one')
    n = data.taxels
    names = ([] if data.t is None else ['t']) + [f'{data.command}_{i}' for i in range(1, n + 1)]
    blocks = [] if data.t is None else [data.t[:, None]]
    blocks.append(data.commands)
    for name, y in data.outputs.items():
        names += ([f'G_{i}_{name[-1]}' for i in range(1, n + 1)] if name.startswith('G_')
                  else [f'{name}_{i}' for i in range(1, n + 1)])
        blocks.append(y)
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(names)
        for row in np.hstack(blocks):
            w.writerow([repr(float(x)) for x in row])
