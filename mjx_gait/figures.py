"""Figs. 2-5 of Yuan, Androwis & Zhou from evaluated gait metrics; alpha-sweep and learning plots.

Host code: `mjx_gait.results.ConditionResult` records in, PNG out. Figures are built with matplotlib's
object API on an Agg canvas (no pyplot state, works headless) and returned, so notebooks display them.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mjx_gait.paper import JOINTS, LEGS, TABLE1
from mjx_gait.results import ConditionResult, as_list

LEG_COLORS = {"left": "tab:blue", "right": "tab:red"}
# Figs. 2 and 4: right solid, left dashed (the toe-off lines too).
LEG_STYLES = {"left": "--", "right": "-"}


def _new_figure(nrows: int, ncols: int, panel_size=(3.2, 2.4), **subplot_kw):
    fig = Figure(figsize=(panel_size[0] * ncols, panel_size[1] * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **subplot_kw)
    return fig, axes


def save_png(fig, path, dpi: int) -> Path:
    """`fig` as a 256-colour palette PNG: line plots lose nothing visible and about two thirds of their
    bytes, which every committed figure costs each GPU call (the working tree travels with it)."""
    from PIL import Image  # matplotlib's own dependency

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    buffer.seek(0)
    quantize_png(Image.open(buffer), path)
    return path


def quantize_png(image, path) -> None:
    """Write `image` (a PIL image) to `path` as an optimized PNG of at most 256 colours."""
    from PIL import Image

    image.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(path, "PNG", optimize=True)


def _finish(fig: Figure, path, dpi: int) -> Figure:
    if path is not None:
        save_png(fig, path, dpi)
    return fig


def _band(ax, x, mean, sd, color, style="-", label=None):
    ax.plot(x, mean, style, color=color, lw=1.5, label=label)
    ax.fill_between(x, mean - sd, mean + sd, color=color, alpha=0.2, lw=0)


def plot_joint_angles(results: Sequence[ConditionResult], path=None, dpi: int = 150) -> Figure:
    """Fig. 2 (and Fig. 4): hip, knee, ankle angles (deg) over the gait cycle, mean ± 1 SD, right solid,
    left dashed, toe-off lines in the same styles; one row per condition."""
    results = as_list(results)
    fig, axes = _new_figure(len(results), len(JOINTS))
    for row, res in zip(axes, results, strict=True):
        x = np.linspace(0.0, 100.0, res.cycle_angles_mean.shape[-1])
        for j, (ax, joint) in enumerate(zip(row, JOINTS, strict=True)):
            for i in (1, 0):  # right first so the dashed left line stays visible on top
                leg = LEGS[i]
                mean = np.degrees(res.cycle_angles_mean[i, j])
                sd = np.degrees(res.cycle_angles_sd[i, j])
                _band(ax, x, mean, sd, LEG_COLORS[leg], LEG_STYLES[leg], label=leg)
                toe_off = res.metrics["toe_off_pct"][i]
                if np.isfinite(toe_off):
                    ax.axvline(toe_off, color=LEG_COLORS[leg], ls=LEG_STYLES[leg], lw=0.8)
            ax.set_title(f"{res.condition.short_label}: {joint}", fontsize=9)
            ax.set_xlim(0, 100)
            if j == 0:
                ax.set_ylabel("angle [deg]")
        row[0].legend(fontsize=7, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("gait cycle [%]")
    return _finish(fig, path, dpi)


def plot_exo_comparison(
    without: ConditionResult, with_exo: ConditionResult, path=None, dpi: int = 150
) -> Figure:
    """Fig. 4: joint angles at the same alpha without (top row) and with (bottom row) the exoskeleton."""
    return plot_joint_angles([without, with_exo], path, dpi)


def plot_stance_force(results: Sequence[ConditionResult], path=None, dpi: int = 150) -> Figure:
    """Fig. 3: vertical contact force over stance per foot, mean ± 1 SD (blue left, red right)."""
    results = as_list(results)
    fig, axes = _new_figure(1, len(results), sharey=True)
    for ax, res in zip(axes[0], results, strict=True):
        x = np.linspace(0.0, 100.0, res.stance_force_mean.shape[-1])
        for i, leg in enumerate(LEGS):
            _band(ax, x, res.stance_force_mean[i], res.stance_force_sd[i], LEG_COLORS[leg], label=leg)
        ax.set_title(res.condition.short_label, fontsize=9)
        ax.set_xlim(0, 100)
        ax.set_xlabel("stance [%]")
    axes[0, 0].set_ylabel("vertical contact force [N]")
    axes[0, 0].legend(fontsize=7)
    return _finish(fig, path, dpi)


def plot_exo_torque(result: ConditionResult, path=None, dpi: int = 150) -> Figure:
    """Fig. 5: mean exo torque over the right gait cycle ± 1 SD with the right toe-off line."""
    if result.exo_torque_mean is None:
        raise ValueError(f"{result.condition.label} has no exo torque")
    fig, axes = _new_figure(1, 1, panel_size=(4.5, 3.0))
    ax = axes[0, 0]
    x = np.linspace(0.0, 100.0, result.exo_torque_mean.shape[-1])
    _band(ax, x, result.exo_torque_mean, result.exo_torque_sd, LEG_COLORS["right"], label="exo torque")
    toe_off = result.metrics["toe_off_pct"][1]
    if np.isfinite(toe_off):
        ax.axvline(toe_off, color="k", lw=0.8, label="right toe-off")
    ax.axhline(0.0, color="0.6", lw=0.5)
    ax.set_xlim(0, 100)
    ax.set_xlabel("right gait cycle [%]")
    ax.set_ylabel("ankle torque [N m]\n(+ dorsi / − plantar)")
    ax.set_title(result.condition.short_label, fontsize=9)
    ax.legend(fontsize=7)
    return _finish(fig, path, dpi)


def plot_alpha_sweep(results: Sequence[ConditionResult], path=None, dpi: int = 150) -> Figure:
    """ROM SI, r and toe-off vs alpha: ours (lines, ± SD over envs) and the paper's (open markers); exo
    conditions as stars at their alpha."""
    results = as_list(results)
    plain = sorted((r for r in results if not r.condition.exo), key=lambda r: r.condition.alpha)
    exo = [r for r in results if r.condition.exo]
    fig, axes = _new_figure(1, 3, panel_size=(3.4, 2.8))
    ax_si, ax_r, ax_to = axes[0]
    colors = {"hip": "tab:green", "knee": "tab:orange", "ankle": "tab:purple"}
    alphas = np.array([r.condition.alpha for r in plain])
    panels = [
        (ax_si, "rom_si", 100.0, "si_pct", "ROM SI [%]"),
        (ax_r, "corr", 1.0, "r", "r (stance)"),
    ]
    for ax, name, scale, paper_name, ylabel in panels:
        for j, joint in enumerate(JOINTS):
            c = colors[joint]
            if plain:
                y = np.array([scale * r.metrics[name][j] for r in plain])
                e = np.array([scale * r.metrics_sd[name][j] for r in plain])
                ax.errorbar(alphas, y, e, color=c, marker="o", ms=3, capsize=2, label=joint)
            ref = [
                (r.condition.alpha, getattr(TABLE1[r.condition], paper_name)[j])
                for r in plain
                if r.condition in TABLE1
            ]
            if ref:
                ax.plot(*zip(*ref, strict=True), ls=":", marker="s", mfc="none", color=c)
            for r in exo:
                ax.plot(r.condition.alpha, scale * r.metrics[name][j], marker="*", ms=9, color=c, ls="none")
        ax.set_xlabel("alpha (right-leg strength)")
        ax.set_ylabel(ylabel)
    ax_si.axhline(0.0, color="0.6", lw=0.5)
    ax_si.legend(fontsize=7)
    for i, leg in enumerate(LEGS):
        c = LEG_COLORS[leg]
        if plain:
            y = np.array([r.metrics["toe_off_pct"][i] for r in plain])
            e = np.array([r.metrics_sd["toe_off_pct"][i] for r in plain])
            ax_to.errorbar(alphas, y, e, color=c, marker="o", ms=3, capsize=2, ls=LEG_STYLES[leg], label=leg)
        ref = [
            (r.condition.alpha, TABLE1[r.condition].toe_off_pct[i]) for r in plain if r.condition in TABLE1
        ]
        if ref:
            ax_to.plot(*zip(*ref, strict=True), ls=":", marker="s", mfc="none", color=c)
        for r in exo:
            ax_to.plot(r.condition.alpha, r.metrics["toe_off_pct"][i], marker="*", ms=9, color=c, ls="none")
    ax_to.set_xlabel("alpha (right-leg strength)")
    ax_to.set_ylabel("toe-off [% gait cycle]")
    ax_to.legend(fontsize=7, title="ours: line, paper: □, exo: ★", title_fontsize=6)
    return _finish(fig, path, dpi)


def _read_history(history) -> list[Mapping[str, Any]]:
    if isinstance(history, str | Path):
        with Path(history).open(newline="") as f:
            return list(csv.DictReader(f))
    return list(history)


def _column(rows, key) -> np.ndarray:
    out = []
    for row in rows:
        value = row.get(key, "")
        out.append(float(value) if value not in ("", None) else np.nan)
    return np.asarray(out, float)


def plot_learning_curves(
    history,
    path=None,
    x_key: str = "env_steps",
    y_keys: Sequence[str] = ("reward", "episode_length"),
    dpi: int = 150,
) -> Figure:
    """One panel per y_key vs x_key. history: a list of dicts (one per log step), a CSV path with those
    columns, or a mapping label -> either of them for several runs. Missing values are skipped."""
    runs = history if isinstance(history, Mapping) else {"": history}
    fig, axes = _new_figure(1, len(y_keys), panel_size=(3.6, 2.6))
    for label, run in runs.items():
        rows = _read_history(run)
        x = _column(rows, x_key)
        for ax, key in zip(axes[0], y_keys, strict=True):
            y = _column(rows, key)
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.any():
                ax.plot(x[ok], y[ok], lw=1.2, label=label or None)
    for ax, key in zip(axes[0], y_keys, strict=True):
        ax.set_xlabel(x_key.replace("_", " "))
        ax.set_ylabel(key.replace("_", " "))
    if len(runs) > 1:
        axes[0, 0].legend(fontsize=7)
    return _finish(fig, path, dpi)


__all__ = [
    "plot_alpha_sweep",
    "plot_exo_comparison",
    "plot_exo_torque",
    "plot_joint_angles",
    "plot_learning_curves",
    "plot_stance_force",
]
