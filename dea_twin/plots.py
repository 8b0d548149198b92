"""Figures (matplotlib, Agg backend): the parameter studies laid out like the paper's Figs. 3-5,
and traced branches."""

from __future__ import annotations

import os


from .model.studies import StudyResult


def _figure(rows: int, cols: int, size):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt, *plt.subplots(rows, cols, figsize=size, squeeze=False, constrained_layout=True)


def plot_study(result: StudyResult, path: str | os.PathLike) -> None:
    """Steady G_iy (left) and stroke (right), one row per activated taxel; log axes where the
    range is (the study's own axis, and strokes spanning more than two decades)."""
    plt, fig, axes = _figure(len(result.activated), 2, (10, 3.4 * len(result.activated)))
    x = result.values
    n = result.steady.shape[1]
    for row, taxel in enumerate(result.activated):
        left, right = axes[row]
        for i in range(n):
            left.plot(x, result.steady[:, i] * 1e3, marker='o', ms=3, label=f'$G_{{{i + 1}y}}$')
            right.plot(x, result.stroke[row, :, i] * 1e6, marker='o', ms=3,
                       label=f'taxel {i + 1}')
        left.set_ylabel('steady $G_{iy}$ [mm]')
        right.set_ylabel('stroke $|G_{iy}^{(d)} - G_{iy}^{(c)}|$ [µm]')
        positive = result.stroke[row][result.stroke[row] > 0]
        if positive.size and positive.max() / positive.min() > 100:
            right.set_yscale('log')
        for ax in (left, right):
            if result.study.log:
                ax.set_xscale('log')
            ax.set_xlabel(result.study.label)
            ax.grid(True, which='both', alpha=0.3)
            ax.legend(fontsize=8)
        left.set_title(f'DEA {taxel} activated: steady state (c)')
        right.set_title(f'DEA {taxel} activated: stroke')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_branch(branch, path: str) -> None:
    """G_iy over the traced parameter, stable solid and unstable dashed, events marked."""
    import numpy as np
    plt, fig, axes = _figure(1, 1, (8, 4.5))
    ax = axes[0][0]
    n = branch.G.shape[1]
    for i in range(n):
        y = branch.G[:, i, 1] * 1e3
        color = f'C{i}'
        stable = np.where(branch.stable, y, np.nan)
        unstable = np.where(~branch.stable, y, np.nan)
        ax.plot(branch.lam, stable, '-', color=color, label=f'$G_{{{i + 1}y}}$ stable')
        ax.plot(branch.lam, unstable, '--', color=color, label=f'$G_{{{i + 1}y}}$ unstable')
    for e in branch.events:
        if np.isfinite(e.lam):
            ax.axvline(e.lam, color='k', lw=0.8, ls=':')
            ax.annotate(e.kind, (e.lam, ax.get_ylim()[1]), rotation=90, va='top', fontsize=8)
    ax.set_xlabel(branch.param)
    ax.set_ylabel('$G_{iy}$ [mm]')
    ax.set_title(f'equilibrium branch over {branch.param} (solid: stable, dashed: unstable)')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_stroke_voltage(curves: dict, voltages, driven: int, path: str) -> None:
    """Strokes [m] of every taxel against the voltage on DEA ``driven`` [V], one panel per
    (coupling, law) of ``curves`` ({(coupling, law): (V, N)}): couplings in rows, laws in
    columns (dea_twin/bench/electromechanics.py)."""
    couplings = list(dict.fromkeys(c for c, _ in curves))
    laws = list(dict.fromkeys(law for _, law in curves))
    plt, fig, axes = _figure(len(couplings), len(laws), (12, 6.5))
    for r, coupling in enumerate(couplings):
        for c, law in enumerate(laws):
            ax = axes[r][c]
            s = curves[coupling, law]
            for i in range(s.shape[1]):
                ax.plot(voltages, s[:, i] * 1e6, marker='o', ms=2.5, label=f'taxel {i + 1}')
            ax.set_title(f'{coupling}, {law}', fontsize=10)
            ax.set_xlabel(f'voltage on DEA {driven} [V]')
            ax.set_ylabel('stroke $G_{iy} - G_{iy}^{(c)}$ [µm]')
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle('Stroke against voltage: the 20 % rule (top) and the Maxwell coupling '
                 '(bottom)')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pull_in(p: dict, path: str) -> None:
    """A traced Maxwell voltage branch of DEA 2 (``p``: dea_twin/bench/electromechanics.py's
    pull_in(): branch, v [V], stroke [m], v_limit [V], pull, v_break [V], e_b [V/m]):
    stroke against voltage, stable solid and unstable dashed, the pull-in marked, and the
    breakdown limit E = E_b (the voltage at which each stable state's field reaches E_b)
    drawn with the point where the branch meets it."""
    import numpy as np
    plt, fig, axes = _figure(1, 1, (8, 4.8))
    ax = axes[0][0]
    b, v, y = p['branch'], p['v'], p['stroke'] * 1e6
    ax.plot(v, np.where(b.stable, y, np.nan), '-', color='C1', label='DEA 2, stable')
    ax.plot(v, np.where(~b.stable, y, np.nan), '--', color='C1', label='DEA 2, unstable')
    ax.plot(np.where(b.stable, p['v_limit'], np.nan), y, '-', color='C3', lw=1,
            label=f"breakdown limit E = E_b ({p['e_b'] / 1e6:g} V/µm)")
    if p['pull'] is not None:
        k = int(np.argmin(np.abs(v - p['pull'].lam) + np.where(b.stable, 0, np.inf)))
        ax.plot([p['pull'].lam], [y[k]], 'ko')
        ax.annotate(f"pull-in {p['pull'].lam:.5g} V", (p['pull'].lam, y[k]),
                    textcoords='offset points', xytext=(-120, -4), fontsize=9)
    if np.isfinite(p['v_break']):
        yb = np.interp(p['v_break'], v[b.stable], y[b.stable])
        ax.plot([p['v_break']], [yb], 'x', color='C3', ms=8)
        ax.annotate(f"breakdown {p['v_break']:.5g} V", (p['v_break'], yb),
                    textcoords='offset points', xytext=(8, 10), fontsize=9, color='C3')
    top = np.nanmax(np.where(b.stable, y, np.nan))
    ax.set_ylim(-0.05 * top, 1.15 * top)
    ax.set_xlim(0, 1.1 * np.nanmax(np.where(b.stable, v, np.nan)))
    ax.set_xlabel('voltage on DEA 2 [V]')
    ax.set_ylabel('stroke of DEA 2 [µm]')
    ax.set_title('Soft-bias scene, electromechanics maxwell: the voltage branch folds')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='upper left')
    fig.savefig(path, dpi=110)
    plt.close(fig)
