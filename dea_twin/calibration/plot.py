"""The residual figure of a fit: per output, data and fit against the row (or t), and the
residual / sigma below it (matplotlib, Agg)."""

from __future__ import annotations

import numpy as np

from .data import FitData
from .fit import FitResult

UNITS = {'stroke': ('um', 1e6), 'capacitance': ('pF', 1e12), 'G_x': ('mm', 1e3),
         'G_y': ('mm', 1e3), 'theta': ('deg', 180 / np.pi)}


def residual_figure(data: FitData, result: FitResult, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = list(result.predicted)
    fig, axes = plt.subplots(2, len(names), figsize=(5 * len(names), 6), squeeze=False,
                             sharex='col')
    x = data.t if data.t is not None else np.arange(1, data.rows + 1)
    xlabel = 't [s]' if data.t is not None else 'row'
    for j, name in enumerate(names):
        unit, scale = UNITS[name]
        top, bottom = axes[0, j], axes[1, j]
        for i in range(data.taxels):
            line, = top.plot(x, data.outputs[name][:, i] * scale, '.', ms=4,
                             label=f'taxel {i + 1} data')
            top.plot(x, result.predicted[name][:, i] * scale, '-', color=line.get_color(), lw=1,
                     label=f'taxel {i + 1} fit')
            bottom.plot(x, result.residual_sigma[name][:, i], '.', ms=4, color=line.get_color())
        top.set_ylabel(f'{name} [{unit}]')
        top.legend(fontsize=7, ncol=2)
        bottom.axhline(0, color='k', lw=0.5)
        bottom.set_ylabel('residual / sigma')
        bottom.set_xlabel(xlabel)
    fig.suptitle(f'dea-twin fit: chi2_reduced {result.chi2_reduced:.3g}, '
                 f'identifiable {result.identifiable}')
    fig.tight_layout()
    fig.savefig(path, dpi=110, format='png')
    plt.close(fig)
