"""Table 1 and Figs. 2-5 of Yuan, Androwis & Zhou from evaluated gait metrics; alpha-sweep and learning plots.

Host code: numpy in, PNG / Markdown / CSV out. Figures are built with matplotlib's object API on an Agg
canvas (no pyplot state, works headless) and returned, so notebooks display them.

Input format: one `ConditionResult` per condition, built by `summarize_condition` from batched (over envs /
seeds) `mjx_gait.metrics` outputs, or by hand; `save_results` / `load_results` store them as JSON.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mjx_gait.paper import CITATION, JOINTS, LEGS, TABLE1, WALKING_SPEED, Condition

LEG_COLORS = {"left": "tab:blue", "right": "tab:red"}
# Figs. 2 and 4: right solid, left dashed (the toe-off lines too).
LEG_STYLES = {"left": "--", "right": "-"}
METRIC_FIELDS = (
    "toe_off_pct",
    "stance_time",
    "cycle_time",
    "stance_ratio",
    "stance_asym",
    "rom",
    "rom_si",
    "corr",
    "peak_force_mean",
    "peak_force_std",
)


@dataclasses.dataclass(frozen=True)
class ConditionResult:
    """Evaluation summary of one condition over B envs / seeds (numpy; legs left, right; joints hip, knee,
    ankle; P resample points over 0..100 %).

    metrics / metrics_sd: mean / SD (ddof=0) over the valid envs of each float `GaitMetrics` field in
    `METRIC_FIELDS`, shapes as in `GaitMetrics` (fractions and rad; SI is a fraction here, % in the table).
    peak_force_mean / peak_force_sd [2]: N, pooled over every counted cycle of the valid envs (the paper's
    mean +- SD across gait cycles). Curves are pooled over cycles the same way:
    cycle_angles_* [2, 3, P] rad over the gait cycle; stance_force_* [2, P] N over stance;
    exo_torque_* [P] N m over the right gait cycle (negative = plantarflexion), None without an exo.
    speed / speed_sd: mean forward walking speed over envs, m/s, None when not measured."""

    condition: Condition
    n_envs: int
    n_valid: int
    metrics: dict[str, np.ndarray]
    metrics_sd: dict[str, np.ndarray]
    peak_force_mean: np.ndarray
    peak_force_sd: np.ndarray
    n_cycles: np.ndarray
    cycle_angles_mean: np.ndarray
    cycle_angles_sd: np.ndarray
    stance_force_mean: np.ndarray
    stance_force_sd: np.ndarray
    exo_torque_mean: np.ndarray | None = None
    exo_torque_sd: np.ndarray | None = None
    speed: float | None = None
    speed_sd: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"condition": self.condition.label}
        for field in dataclasses.fields(self)[1:]:
            value = getattr(self, field.name)
            if isinstance(value, dict):
                value = {k: np.asarray(v).tolist() for k, v in value.items()}
            elif isinstance(value, np.ndarray):
                value = value.tolist()
            out[field.name] = value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ConditionResult:
        kwargs: dict[str, Any] = {"condition": Condition.parse(data["condition"])}
        for field in dataclasses.fields(cls)[1:]:
            value = data.get(field.name)
            if field.name in ("metrics", "metrics_sd"):
                value = {k: np.asarray(v, float) for k, v in value.items()}
            elif isinstance(value, list):
                value = np.asarray(value, float)
            kwargs[field.name] = value
        return cls(**kwargs)


def pool_mean_std(mean, std, n, axis: int = 0):
    """Pool per-group means and population SDs with group sizes n into the mean and SD of all samples.

    mean, std [..., B, ...] along `axis`; n broadcasts against mean from the left (e.g. [B] or [B, 2]).
    Groups with n = 0 (or NaN mean) are left out; NaN when none is left."""
    mean, std = np.asarray(mean, float), np.asarray(std, float)
    n = np.asarray(n, float)
    n = n.reshape(n.shape + (1,) * (mean.ndim - n.ndim))
    w = np.where((n > 0) & np.isfinite(mean) & np.isfinite(std), n, 0.0)
    total = w.sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(w > 0, mean, 0.0)
        s = np.where(w > 0, std, 0.0)
        pooled = (w * m).sum(axis=axis) / total
        # E[x^2] of the union minus the squared pooled mean (population SDs pool exactly).
        var = (w * (s**2 + m**2)).sum(axis=axis) / total - pooled**2
    return pooled, np.sqrt(np.maximum(var, 0.0))


def _mean_sd(x: np.ndarray, keep: np.ndarray):
    """nanmean / nanstd over axis 0 of the rows in keep; NaN (no warning) where nothing is left."""
    x = np.asarray(x, float)[keep]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if x.shape[0] == 0:
            nan = np.full(x.shape[1:], np.nan)
            return nan, nan
        return np.nanmean(x, axis=0), np.nanstd(x, axis=0)


def summarize_condition(condition: Condition, metrics, curves, exo=None, speed=None) -> ConditionResult:
    """ConditionResult from `GaitMetrics` and `GaitCurves` batched over envs (leading axis B; an unbatched
    trace works too), an optional exo-torque `MeanStd` from `metrics.cycle_average` (batched the same way)
    and optional per-env speeds [B] (m/s). Jax arrays are accepted; everything ends as numpy."""
    unbatched = np.ndim(metrics.valid) == 0

    def arr(obj, name):
        value = np.asarray(getattr(obj, name), float)
        return value[None] if unbatched else value

    valid = arr(metrics, "valid").astype(bool)
    batch = valid.shape[0]
    stats = {name: _mean_sd(arr(metrics, name), valid) for name in METRIC_FIELDS}
    n_cycles = np.where(valid[:, None], arr(metrics, "n_cycles"), 0.0)  # [B, 2]
    peak_mean, peak_sd = pool_mean_std(
        arr(metrics, "peak_force_mean"), arr(metrics, "peak_force_std"), n_cycles
    )
    ca_mean, ca_sd = pool_mean_std(
        arr(curves, "cycle_angles_mean"), arr(curves, "cycle_angles_std"), n_cycles
    )
    sf_mean, sf_sd = pool_mean_std(
        arr(curves, "stance_force_mean"), arr(curves, "stance_force_std"), n_cycles
    )
    exo_mean = exo_sd = None
    if exo is not None:
        exo_n = np.where(valid, arr(exo, "n"), 0.0)
        exo_mean, exo_sd = pool_mean_std(arr(exo, "mean"), arr(exo, "std"), exo_n)
    speed_mean = speed_sd = None
    if speed is not None:
        s_mean, s_sd = _mean_sd(np.broadcast_to(np.asarray(speed, float), (batch,)), valid)
        speed_mean, speed_sd = float(s_mean), float(s_sd)
    return ConditionResult(
        condition=condition,
        n_envs=int(batch),
        n_valid=int(valid.sum()),
        metrics={k: v[0] for k, v in stats.items()},
        metrics_sd={k: v[1] for k, v in stats.items()},
        peak_force_mean=peak_mean,
        peak_force_sd=peak_sd,
        n_cycles=n_cycles.sum(axis=0),
        cycle_angles_mean=ca_mean,
        cycle_angles_sd=ca_sd,
        stance_force_mean=sf_mean,
        stance_force_sd=sf_sd,
        exo_torque_mean=exo_mean,
        exo_torque_sd=exo_sd,
        speed=speed_mean,
        speed_sd=speed_sd,
    )


def save_results(results: Iterable[ConditionResult], path) -> Path:
    """Write results as JSON (a list of `ConditionResult.to_dict()`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([r.to_dict() for r in _as_list(results)], indent=1))
    return path


def load_results(path) -> list[ConditionResult]:
    return [ConditionResult.from_dict(d) for d in json.loads(Path(path).read_text())]


def _as_list(results) -> list[ConditionResult]:
    return list(results.values()) if isinstance(results, Mapping) else list(results)


def table1_rows(results) -> list[dict[str, Any]]:
    """Long-format rows (condition, quantity, unit, ours, ours_sd, paper, paper_sd, n_valid, n_envs) with
    our values in the paper's units (%, N, r, m/s); ours_sd is the SD across envs, except for peak force
    (SD across cycles, as in the paper). Paper cells are None where the paper reports nothing."""
    rows = []
    for res in _as_list(results):
        cond, m, sd = res.condition, res.metrics, res.metrics_sd
        paper = TABLE1.get(cond)

        def row(quantity, unit, ours, ours_sd, ref=None, ref_sd=None, cond=cond, res=res):
            rows.append(
                dict(
                    condition=cond.label,
                    alpha=cond.alpha,
                    exo=cond.exo,
                    quantity=quantity,
                    unit=unit,
                    ours=float(ours),
                    ours_sd=None if ours_sd is None else float(ours_sd),
                    paper=ref,
                    paper_sd=ref_sd,
                    n_valid=res.n_valid,
                    n_envs=res.n_envs,
                )
            )

        for i, leg in enumerate(LEGS):
            row(
                f"peak_force_{leg}",
                "N",
                res.peak_force_mean[i],
                res.peak_force_sd[i],
                paper and paper.peak_force_mean[i],
                paper and paper.peak_force_sd[i],
            )
        for i, leg in enumerate(LEGS):
            row(
                f"toe_off_{leg}",
                "%",
                m["toe_off_pct"][i],
                sd["toe_off_pct"][i],
                paper and paper.toe_off_pct[i],
            )
        for j in (2, 1, 0):  # the paper's column order: ankle, knee, hip
            joint = JOINTS[j]
            row(f"{joint}_si", "%", 100 * m["rom_si"][j], 100 * sd["rom_si"][j], paper and paper.si_pct[j])
            row(f"{joint}_r", "", m["corr"][j], sd["corr"][j], paper and paper.r[j])
        row("stance_asym", "%", 100 * m["stance_asym"], 100 * sd["stance_asym"])
        if res.speed is not None or cond in WALKING_SPEED:
            row(
                "speed",
                "m/s",
                np.nan if res.speed is None else res.speed,
                res.speed_sd,
                WALKING_SPEED.get(cond),
            )
    return rows


def _fmt(value, spec: str, sd=None, sd_spec: str | None = None) -> str:
    if value is None or not np.isfinite(value):
        return "–"
    text = format(value, spec)
    if sd is not None and np.isfinite(sd):
        text += "±" + format(sd, sd_spec or spec.lstrip("+"))
    return text


def write_table1(results, out_dir) -> tuple[Path, Path]:
    """Write table1.md (the paper's layout, our row above the paper's) and table1.csv (`table1_rows`)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = table1_rows(results)
    csv_path = out_dir / "table1.csv"
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["condition"])
        writer.writeheader()
        for r in rows:
            writer.writerow({k: "" if v is None else v for k, v in r.items()})

    by_cond: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        by_cond.setdefault(r["condition"], {})[r["quantity"]] = r
    lines = [
        "# Table 1: summary metrics per condition",
        "",
        f"Ours (mean±SD over valid envs; peak force ±SD over gait cycles) vs. {CITATION}",
        "SI: (ROM_L - ROM_R) / mean ROM, stance phase; r: Pearson r of the mean left/right stance curves.",
        "",
        "| Condition | Source | Peak force L / R [N] | Toe-off L / R [%] | Ankle (SI %, r) | Knee (SI %, r) "
        "| Hip (SI %, r) | Stance asym [%] | Speed [m/s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for res in _as_list(results):
        q = by_cond[res.condition.label]
        source = f"ours ({res.n_valid}/{res.n_envs} envs)"
        for src in ("ours", "paper"):

            def cell(name, spec, with_sd=False, q=q, src=src):
                r = q.get(name)
                if r is None:
                    return "–"
                return _fmt(r[src], spec, r[f"{src}_sd"] if with_sd else None)

            toe_spec = ".1f" if src == "ours" else ".0f"
            cells = [
                f"{cell('peak_force_left', '.1f', True)} / {cell('peak_force_right', '.1f', True)}",
                f"{cell('toe_off_left', toe_spec)} / {cell('toe_off_right', toe_spec)}",
                *(f"{cell(j + '_si', '+.1f')}, {cell(j + '_r', '.3f')}" for j in ("ankle", "knee", "hip")),
                cell("stance_asym", "+.1f"),
                cell("speed", ".2f"),
            ]
            label = res.condition.paper_label if src == "ours" else ""
            lines.append(f"| {label} | {source if src == 'ours' else 'paper'} | " + " | ".join(cells) + " |")
    md_path = out_dir / "table1.md"
    md_path.write_text("\n".join(lines) + "\n")
    return md_path, csv_path


def _new_figure(nrows: int, ncols: int, panel_size=(3.2, 2.4), **subplot_kw):
    fig = Figure(figsize=(panel_size[0] * ncols, panel_size[1] * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **subplot_kw)
    return fig, axes


def _finish(fig: Figure, path, dpi: int) -> Figure:
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    return fig


def _band(ax, x, mean, sd, color, style="-", label=None):
    ax.plot(x, mean, style, color=color, lw=1.5, label=label)
    ax.fill_between(x, mean - sd, mean + sd, color=color, alpha=0.2, lw=0)


def plot_joint_angles(results: Sequence[ConditionResult], path=None, dpi: int = 150) -> Figure:
    """Fig. 2 (and Fig. 4): hip, knee, ankle angles (deg) over the gait cycle, mean ± 1 SD, right solid,
    left dashed, toe-off lines in the same styles; one row per condition."""
    results = _as_list(results)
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
    results = _as_list(results)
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
    results = _as_list(results)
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
    "METRIC_FIELDS",
    "ConditionResult",
    "load_results",
    "plot_alpha_sweep",
    "plot_exo_comparison",
    "plot_exo_torque",
    "plot_joint_angles",
    "plot_learning_curves",
    "plot_stance_force",
    "pool_mean_std",
    "save_results",
    "summarize_condition",
    "table1_rows",
    "write_table1",
]
