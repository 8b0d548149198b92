"""The summary of a study: yield against a spec, histograms and scatter plots (PNG).

A spec is one or more conditions ``COLUMN OP NUMBER`` (OP one of >=, <=, >, <),
joined by commas, e.g. ``'stroke_2>=5e-6'`` or ``'stroke_*>=2e-6, capacitance_1<=1e-10'``
(``*`` matches every taxel). A row passes when its state is verified (``ok``), not
flagged unphysical, and meets every condition. The yield of a command is the share of
scenes whose row passes, with its 95 % Wilson interval (scipy.stats.binomtest); the
last line counts the scenes that pass under every command.

Figures, in the results directory: ``summary_hist.png`` (the spec's columns, or the
strokes, one row per command) and ``summary_scatter_<command>.png`` (those columns
against the variables most rank-correlated with them, pass and fail in two colours).
"""

from __future__ import annotations

import fnmatch
import os
import re
from dataclasses import dataclass, field

import numpy as np

from ..model.text import shown
from .errors import StudyError
from .output import atomic_write, read_results, regular_size

_SPEC = re.compile(r'^\s*([A-Za-z_][\w*]*)\s*(>=|<=|>|<)\s*([-+0-9.eE]+)\s*$')
_OPS = {'>=': np.greater_equal, '<=': np.less_equal, '>': np.greater, '<': np.less}
# figure sizes: at most this many columns of interest / variables per figure
MAX_PANELS = 6


@dataclass(frozen=True)
class Spec:
    """One condition: column (a name or an fnmatch pattern) OP threshold (SI units)."""

    column: str
    op: str
    threshold: float

    def __str__(self) -> str:
        return f'{self.column}{self.op}{self.threshold:g}'


@dataclass(frozen=True)
class CommandYield:
    """Yield of one command (``command`` None: every command at once)."""

    command: int | None
    label: str
    scenes: int
    ok: int
    unphysical: int
    passed: int
    ci: tuple[float, float]

    @property
    def fraction(self) -> float:
        return self.passed / self.scenes if self.scenes else float('nan')


@dataclass(frozen=True)
class Summary:
    directory: str
    specs: tuple[Spec, ...]
    yields: tuple[CommandYield, ...]
    figures: tuple[str, ...] = field(default=())
    study_file: str = ''

    def text(self) -> str:
        spec = ', '.join(map(str, self.specs)) or 'ok (no spec)'
        lines = [f'study {self.study_file}: {self.yields[-1].scenes} scenes; spec: {spec}',
                 f"{'command':<34} {'scenes':>7} {'ok':>7} {'unphys.':>7} {'pass':>7} "
                 f"{'yield':>7}  95 % interval"]
        for y in self.yields:
            lines.append(f'{y.label:<34} {y.scenes:>7} {y.ok:>7} {y.unphysical:>7} {y.passed:>7} '
                         f'{100 * y.fraction:>6.2f}%  [{100 * y.ci[0]:.2f}%, {100 * y.ci[1]:.2f}%]')
        if self.figures:
            lines.append('figures: ' + ', '.join(self.figures))
        return '\n'.join(lines)


def parse_spec(texts: list[str] | str | None) -> tuple[Spec, ...]:
    """'stroke_2>=5e-6, theta_1<0.1' (or a list of such) -> Specs; StudyError otherwise."""
    if texts is None:
        return ()
    if isinstance(texts, str):
        texts = [texts]
    out = []
    for text in texts:
        for part in text.split(','):
            m = _SPEC.match(part)
            if not m:
                raise StudyError(f"spec {shown(part.strip())}: expected COLUMN OP NUMBER with "
                                 "OP one of >=, <=, >, < (e.g. 'stroke_2>=5e-6')")
            try:
                threshold = float(m.group(3))
            except ValueError:
                raise StudyError(f'spec {shown(part.strip())}: {shown(m.group(3))} is not a '
                                 'number') from None
            out.append(Spec(m.group(1), m.group(2), threshold))
    return tuple(out)


def _columns_of(spec: Spec, table) -> list[str]:
    """The numeric columns the spec names; StudyError when there is none, or when it
    names a text column (e.g. 'message')."""
    names = table.column_names
    cols = [n for n in names if fnmatch.fnmatchcase(n, spec.column)]
    if not cols:
        raise StudyError(f"spec '{spec}': no column '{spec.column}' in the results "
                         f"(columns: {', '.join(names)})")
    numeric = [n for n in names if _is_numeric(table.schema.field(n).type)]
    for n in cols:
        if n not in numeric:
            raise StudyError(f"spec '{spec}': column '{n}' holds {table.schema.field(n).type} "
                             f"values, not numbers (numeric columns: {', '.join(numeric)})")
    return cols


def _is_numeric(t) -> bool:
    import pyarrow as pa
    return pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)


def _as_float(table, name: str) -> np.ndarray:
    """(rows,) a numeric column as floats, NaN where null (bool: 0 / 1)."""
    import pyarrow as pa
    return table.column(name).cast(pa.float64()).to_numpy(zero_copy_only=False)


def _wilson(k: int, n: int) -> tuple[float, float]:
    if n == 0:
        return float('nan'), float('nan')
    from scipy.stats import binomtest
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method='wilson')
    return float(ci.low), float(ci.high)


def summarize(directory: str, specs: list[str] | str | tuple[Spec, ...] | None = None,
              plots: bool = True) -> Summary:
    """Yield against the spec per command (and over all commands), figures in directory."""
    table, meta = read_results(directory)
    if specs and isinstance(next(iter(specs)) if not isinstance(specs, str) else specs, Spec):
        parsed = tuple(specs)
    else:
        parsed = parse_spec(specs)
    names = table.column_names
    data = {n: table.column(n).to_numpy(zero_copy_only=False) for n in names}
    labels = meta['commands']
    command = data['command'].astype(int)
    scene = data['scene'].astype(int)
    ok = data['ok'].astype(bool)
    unphysical = (_as_float(table, 'physical') == 0 if 'physical' in names
                  else np.zeros_like(ok))        # null (not ok) is NaN: not unphysical
    passed = ok & ~unphysical
    spec_cols: list[str] = []
    for s in parsed:
        for col in _columns_of(s, table):
            x = _as_float(table, col)
            with np.errstate(invalid='ignore'):
                passed &= _OPS[s.op](x, s.threshold)
            spec_cols.append(col)
    yields = []
    commands = sorted(set(command.tolist()))
    for c in commands:
        sel = command == c
        k, n = int(passed[sel].sum()), int(sel.sum())
        label = f'{c}: {labels[c]}' if 0 <= c < len(labels) else str(c)
        yields.append(CommandYield(c, label, n, int(ok[sel].sum()), int(unphysical[sel].sum()),
                                   k, _wilson(k, n)))
    scenes = np.unique(scene)
    # a scene passes when every one of its commands does
    all_pass = np.ones(scenes.size, bool)
    all_ok = np.ones(scenes.size, bool)
    any_unphys = np.zeros(scenes.size, bool)
    pos = np.searchsorted(scenes, scene)
    np.logical_and.at(all_pass, pos, passed)
    np.logical_and.at(all_ok, pos, ok)
    np.logical_or.at(any_unphys, pos, unphysical)
    k = int(all_pass.sum())
    yields.append(CommandYield(None, 'every command', int(scenes.size), int(all_ok.sum()),
                               int(any_unphys.sum()), k, _wilson(k, int(scenes.size))))
    figures: tuple[str, ...] = ()
    if plots:
        interest = list(dict.fromkeys(spec_cols)) or [n for n in names if n.startswith('stroke_')]
        variables = _by_influence(data, meta['variables'],
                                  interest[0] if interest else None, ok)
        # the first MAX_PANELS commands too: a figure row per command of a study of a
        # thousand commands took minutes and gigabytes
        figures = _plot(directory, data, interest[:MAX_PANELS], variables[:MAX_PANELS], parsed,
                        commands[:MAX_PANELS], labels, passed)
    return Summary(directory, parsed, tuple(yields), figures, meta.get('study_file', ''))


def _by_influence(data, variables: list[str], target: str | None, ok) -> list[str]:
    """Numeric variable columns first, by |Spearman rank correlation| with the target
    column over the verified rows (the scatter plots show the first MAX_PANELS)."""
    from scipy.stats import spearmanr
    if target is None or len(variables) <= MAX_PANELS:
        return variables
    y = np.asarray(data[target], dtype=float)

    def score(v):
        x = data[v]
        sel = ok & np.isfinite(y)
        if x.dtype.kind not in 'fiu' or sel.sum() < 3 or np.ptp(x[sel]) == 0:
            return 0.0
        r = spearmanr(x[sel], y[sel]).statistic
        return abs(float(r)) if np.isfinite(r) else 0.0

    return sorted(variables, key=lambda v: -score(v))


def _plot(directory, data, interest, variables, specs, commands, labels, passed) -> tuple[str, ...]:
    """summary_hist.png (a row per command) and summary_scatter_<k>.png per command."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    if not interest:
        return ()
    command = data['command'].astype(int)
    ok = data['ok'].astype(bool)
    paths = []

    def thresholds(col):
        return [s.threshold for s in specs if fnmatch.fnmatchcase(col, s.column)]

    fig, axes = plt.subplots(len(commands), len(interest), squeeze=False,
                             figsize=(3.2 * len(interest), 2.6 * len(commands)),
                             constrained_layout=True)
    for r, c in enumerate(commands):
        sel = (command == c) & ok
        for j, col in enumerate(interest):
            ax = axes[r][j]
            x = np.asarray(data[col], dtype=float)[sel]
            x = x[np.isfinite(x)]
            if x.size:
                ax.hist(x, bins=min(50, max(5, int(np.sqrt(x.size)))), color='tab:blue')
            for t in thresholds(col):
                ax.axvline(t, color='tab:red', ls='--', lw=1)
            ax.set_xlabel(col)
            if j == 0:
                ax.set_ylabel(f'command {c}\ncount')
            ax.grid(True, alpha=0.3)
    fig.suptitle(f'{os.path.basename(os.path.abspath(directory))}: verified states (ok)')
    path = os.path.join(directory, 'summary_hist.png')
    _save(fig, path)
    paths.append(path)

    if variables:
        for c in commands:
            sel = command == c
            fig, axes = plt.subplots(len(interest), len(variables), squeeze=False,
                                     figsize=(3.0 * len(variables), 2.6 * len(interest)),
                                     constrained_layout=True)
            for i, col in enumerate(interest):
                y = np.asarray(data[col], dtype=float)
                for j, var in enumerate(variables):
                    ax = axes[i][j]
                    x = data[var]
                    if x.dtype.kind not in 'fiub':
                        x = np.unique(x, return_inverse=True)[1]
                    x = np.asarray(x, dtype=float)
                    good, bad = sel & passed, sel & ~passed & ok
                    ax.scatter(x[good], y[good], s=4, color='tab:blue', label='pass')
                    ax.scatter(x[bad], y[bad], s=4, color='tab:red', label='fail')
                    for t in thresholds(col):
                        ax.axhline(t, color='tab:red', ls='--', lw=1)
                    xs = x[sel & np.isfinite(x)]
                    if xs.size and xs.min() > 0 and xs.max() > 100 * xs.min():
                        ax.set_xscale('log')
                    if i == len(interest) - 1:
                        ax.set_xlabel(var)
                    if j == 0:
                        ax.set_ylabel(col)
                    ax.grid(True, alpha=0.3)
            axes[0][0].legend(fontsize=7, markerscale=2)
            label = labels[c] if 0 <= c < len(labels) else str(c)
            fig.suptitle(f'command {c}: {label}')
            path = os.path.join(directory, f'summary_scatter_{c}.png')
            _save(fig, path)
            paths.append(path)
    return tuple(paths)


def _save(fig, path: str) -> None:
    """``fig`` to ``path`` whole or not at all (output.atomic_write), closed. A path
    that holds something other than a regular file is refused, never replaced."""
    import matplotlib.pyplot as plt
    try:
        regular_size(path, 'figure')
        atomic_write(path, lambda f: fig.savefig(f, dpi=90, format='png'))
    except OSError as e:
        raise StudyError(f"cannot write '{path}': {e.strerror or e}") from None
    finally:
        plt.close(fig)
