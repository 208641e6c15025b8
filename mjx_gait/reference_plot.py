"""Plot of a reference fitted to a recording (`reference_import.ReferenceFit`): strides, mean +- SD, fit.

Host code: matplotlib's object API on an Agg canvas (no pyplot state, works headless), as `figures.py`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mjx_gait import figures


def plot_reference_fit(fit, path: str | Path | None = None, dpi: int = 120) -> Figure:
    """One panel per channel of `fit` (joints, then pelvis angles), in degrees over % of the stride.

    Thin grey: each used stride; band: ensemble mean +- SD; red: the Fourier fit. A joint the file lacks
    (held at 0) is marked in its title. Written to `path` (PNG) if given; the figure is returned.
    """
    pct = 100.0 * fit.phase
    curves, mean, sd, fitted = (np.degrees(x) for x in (fit.curves, fit.mean, fit.sd, fit.fit))
    rms = fit.fit_rms
    ncols = 5
    nrows = math.ceil(len(fit.channels) / ncols)
    fig = Figure(figsize=(3.0 * ncols, 2.3 * nrows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for i, name in enumerate(fit.channels):
        ax = axes[i]
        for stride in curves[:, :, i]:
            ax.plot(pct, stride, color="0.6", lw=0.6)
        ax.fill_between(pct, mean[:, i] - sd[:, i], mean[:, i] + sd[:, i], color="tab:blue", alpha=0.25, lw=0)
        ax.plot(pct, mean[:, i], color="tab:blue", lw=1.2, label="mean +- SD")
        ax.plot(pct, fitted[:, i], color="tab:red", lw=1.0, ls="--", label="fit")
        filled = " (not in file: 0)" if name in fit.filled_joints else ""
        ax.set_title(f"{name}{filled}\nfit RMS {math.degrees(rms[name]):.2f} deg", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xlim(0, 100)
        if i % ncols == 0:
            ax.set_ylabel("deg", fontsize=8)
        if i >= len(fit.channels) - ncols:
            ax.set_xlabel(
                "% stride from right heel strike"
                if fit.phase_origin == "right heel strike"
                else "% stride from span start",
                fontsize=8,
            )
    for ax in axes[len(fit.channels) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7, loc="best")
    s = fit.strides
    fig.suptitle(
        f"{Path(fit.source).name}: {int(s.used.sum())} stride(s), "
        f"period {float(fit.reference.period):.3f} s, "
        f"speed {float(fit.reference.speed):.2f} m/s ({fit.speed_source}), convention "
        f"{fit.options['convention']!r}",
        fontsize=9,
    )
    if path is not None:
        figures.save_png(fig, path, dpi)
    return fig
