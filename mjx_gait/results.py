"""Host records of an evaluation: per-condition results, the one pooling formula, Table 1 and its files.

Host code: numpy in, JSON / Markdown / CSV out; `mjx_gait.figures` plots these records and
`mjx_gait.evaluate` fills them. One `ConditionResult` per condition, built by `condition_result` from
per-env values and pooled curves, by `summarize_condition` from batched (over envs / seeds)
`mjx_gait.metrics` outputs, or by hand; `save_results` / `load_results` store them as JSON.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from mjx_gait.paper import CITATION, JOINTS, LEGS, TABLE1, WALKING_SPEED, Condition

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


def pool_mean_std(mean, std, n, axis: int = 0, xp=np):
    """Pool per-group means and population SDs with group sizes n into the mean and SD of all samples.

    mean, std [..., B, ...] along `axis`; n broadcasts against mean from the left (e.g. [B] or [B, 2]).
    Groups with n = 0 (or NaN mean / SD) are left out; NaN where none is left. xp is the array module:
    numpy on the host (float64), `jax.numpy` inside a jitted evaluation (the dtype of mean)."""
    mean, std = xp.asarray(mean), xp.asarray(std)
    if xp is np:
        mean, std = mean.astype(float), std.astype(float)
    n = xp.asarray(n).astype(mean.dtype)
    n = n.reshape(n.shape + (1,) * (mean.ndim - n.ndim))
    w = xp.where((n > 0) & xp.isfinite(mean) & xp.isfinite(std), n, 0.0)
    m = xp.where(w > 0, mean, 0.0)
    s = xp.where(w > 0, std, 0.0)
    total = w.sum(axis=axis)
    some = total > 0
    safe = xp.where(some, total, 1.0)
    pooled = (w * m).sum(axis=axis) / safe
    # Two-pass form of E[x^2] - E[x]^2: no cancellation in float32 for large forces with small spread.
    var = (w * (s**2 + (m - xp.expand_dims(pooled, axis)) ** 2)).sum(axis=axis) / safe
    return xp.where(some, pooled, xp.nan), xp.where(some, xp.sqrt(var), xp.nan)


def mean_sd(x, keep):
    """nanmean / population nanstd over axis 0 of the rows in keep; NaN (no warning) where none is left."""
    x = np.asarray(x, float)[np.asarray(keep, bool)]
    if x.shape[0] == 0:
        nan = np.full(x.shape[1:], np.nan)
        return nan, nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x, axis=0), np.nanstd(x, axis=0)


def condition_result(condition: Condition, per_env: Mapping[str, Any], curves) -> ConditionResult:
    """ConditionResult from per-env values [B, ...] (`GaitMetrics` fields incl. valid and n_cycles, and
    optionally speed) and curves already pooled over envs (an object with cycle_angles_mean / _std,
    stance_force_mean / _std and optionally exo_torque_mean / _std, e.g. `evaluate.PooledCurves`)."""
    valid = np.asarray(per_env["valid"], bool)
    stats = {name: mean_sd(per_env[name], valid) for name in METRIC_FIELDS}
    n_cycles = np.where(valid[:, None], np.asarray(per_env["n_cycles"], float), 0.0)
    peak_mean, peak_sd = pool_mean_std(per_env["peak_force_mean"], per_env["peak_force_std"], n_cycles)
    speed_mean = speed_sd = None
    if per_env.get("speed") is not None:
        s_mean, s_sd = mean_sd(np.broadcast_to(np.asarray(per_env["speed"], float), valid.shape), valid)
        speed_mean, speed_sd = float(s_mean), float(s_sd)
    f = lambda name: None if getattr(curves, name, None) is None else np.asarray(getattr(curves, name), float)  # noqa: E731
    return ConditionResult(
        condition=condition,
        n_envs=int(valid.shape[0]),
        n_valid=int(valid.sum()),
        metrics={k: v[0] for k, v in stats.items()},
        metrics_sd={k: v[1] for k, v in stats.items()},
        peak_force_mean=peak_mean,
        peak_force_sd=peak_sd,
        n_cycles=n_cycles.sum(axis=0),
        cycle_angles_mean=f("cycle_angles_mean"),
        cycle_angles_sd=f("cycle_angles_std"),
        stance_force_mean=f("stance_force_mean"),
        stance_force_sd=f("stance_force_std"),
        exo_torque_mean=f("exo_torque_mean"),
        exo_torque_sd=f("exo_torque_std"),
        speed=speed_mean,
        speed_sd=speed_sd,
    )


def summarize_condition(condition: Condition, metrics, curves, exo=None, speed=None) -> ConditionResult:
    """ConditionResult from `GaitMetrics` and `GaitCurves` batched over envs (leading axis B; an unbatched
    trace works too), an optional exo-torque `MeanStd` from `metrics.cycle_average` (batched the same way)
    and optional per-env speeds [B] (m/s): the per-env curves are pooled over the valid envs' cycles, then
    as `condition_result`. Jax arrays are accepted; everything ends as numpy."""
    unbatched = np.ndim(metrics.valid) == 0

    def arr(obj, name):
        value = np.asarray(getattr(obj, name), float)
        return value[None] if unbatched else value

    names = ("valid", "n_cycles", "peak_force_mean", "peak_force_std", *METRIC_FIELDS)
    per_env = {name: arr(metrics, name) for name in dict.fromkeys(names)}
    per_env["valid"] = per_env["valid"].astype(bool)
    per_env["speed"] = speed
    valid = per_env["valid"]
    n_cycles = np.where(valid[:, None], per_env["n_cycles"], 0.0)
    pooled = SimpleNamespace()
    for name in ("cycle_angles", "stance_force"):
        mean, sd = pool_mean_std(arr(curves, f"{name}_mean"), arr(curves, f"{name}_std"), n_cycles)
        setattr(pooled, f"{name}_mean", mean)
        setattr(pooled, f"{name}_std", sd)
    if exo is not None:
        exo_n = np.where(valid, arr(exo, "n"), 0.0)
        pooled.exo_torque_mean, pooled.exo_torque_std = pool_mean_std(
            arr(exo, "mean"), arr(exo, "std"), exo_n
        )
    return condition_result(condition, per_env, pooled)


def save_results(results: Iterable[ConditionResult], path) -> Path:
    """Write results as JSON (a list of `ConditionResult.to_dict()`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([r.to_dict() for r in as_list(results)], indent=1))
    return path


def load_results(path) -> list[ConditionResult]:
    return [ConditionResult.from_dict(d) for d in json.loads(Path(path).read_text())]


def as_list(results) -> list[ConditionResult]:
    """A list of results from a sequence or a {key: result} mapping."""
    return list(results.values()) if isinstance(results, Mapping) else list(results)


def table1_rows(results) -> list[dict[str, Any]]:
    """Long-format rows (condition, quantity, unit, ours, ours_sd, paper, paper_sd, n_valid, n_envs) with
    our values in the paper's units (%, N, r, m/s); ours_sd is the SD across envs, except for peak force
    (SD across cycles, as in the paper). Paper cells are None where the paper reports nothing."""
    rows = []
    for res in as_list(results):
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
    for res in as_list(results):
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


def seed_rows(
    by_seed: Mapping[Condition, Iterable[ConditionResult]], level: float = 0.95
) -> list[dict[str, Any]]:
    """Table 1 over training seeds: per condition and quantity (`table1_rows`), the mean over seeds of
    each seed's value (its mean over envs), the half-width of its `level` confidence interval (Student t
    with n - 1 degrees of freedom, times the SD over seeds / sqrt(n); None below 2 seeds), the SD over
    seeds, n (seeds with a finite value) and the paper's value. Seeds where a quantity is NaN (their
    envs fell before a gait cycle) are left out of that quantity and counted in `n_seeds`."""
    from scipy import stats

    rows = []
    for cond, results in by_seed.items():
        per_seed = [{row["quantity"]: row for row in table1_rows([r])} for r in results]
        for quantity in dict.fromkeys(q for one in per_seed for q in one):
            first = next(one[quantity] for one in per_seed if quantity in one)
            values = np.array([one[quantity]["ours"] if quantity in one else np.nan for one in per_seed])
            finite = values[np.isfinite(values)]
            n = int(finite.size)
            sd = float(np.std(finite, ddof=1)) if n >= 2 else None
            half = float(stats.t.ppf(0.5 + level / 2, n - 1) * sd / np.sqrt(n)) if n >= 2 else None
            rows.append(
                dict(
                    condition=cond.label,
                    quantity=first["quantity"],
                    unit=first["unit"],
                    mean=float(np.mean(finite)) if n else float("nan"),
                    ci_half_width=half,
                    sd_over_seeds=sd,
                    n=n,
                    n_seeds=len(per_seed),
                    paper=first["paper"],
                    level=level,
                )
            )
    return rows


def write_seed_table(by_seed: Mapping[Condition, Iterable[ConditionResult]], out_dir) -> tuple[Path, Path]:
    """table1_seeds.csv (`seed_rows`) and table1_seeds.md: every Table 1 quantity as mean ± 95 % CI over
    training seeds, beside the paper's single value (the paper reports no seeds)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = seed_rows(by_seed)
    csv_path = out_dir / "table1_seeds.csv"
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["condition"])
        writer.writeheader()
        for r in rows:
            writer.writerow({k: "" if v is None else v for k, v in r.items()})
    lines = [
        "# Table 1 over training seeds",
        "",
        "Ours: mean over seeds of each seed's mean over envs, ± the half-width of the 95 % confidence",
        f"interval (Student t, n - 1 degrees of freedom; n = seeds with a value). Paper: {CITATION}",
        "",
        "| Condition | Quantity | Ours (mean ± 95 % CI) | n seeds | Paper |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        unit = f" [{r['unit']}]" if r["unit"] else ""
        spec = ".3f" if r["quantity"].endswith("_r") else ".1f" if r["unit"] != "m/s" else ".2f"
        paper = "–" if r["paper"] is None else format(r["paper"], spec)
        ours = _fmt(r["mean"], spec, r["ci_half_width"])
        seeds = f"{r['n']}/{r['n_seeds']}"
        lines.append(f"| {r['condition']} | {r['quantity']}{unit} | {ours} | {seeds} | {paper} |")
    md_path = out_dir / "table1_seeds.md"
    md_path.write_text("\n".join(lines) + "\n")
    return md_path, csv_path


# The paper's directions (Sec. III, Table 1) that the study checks: (claim, quantity, sense). Unassisted
# conditions are ordered from strong to weak; "rises"/"falls" must hold between every neighbour.
WEAKNESS_DIRECTIONS = (
    ("|ankle ROM SI| grows with weakness", "abs_ankle_si", "rises"),
    ("ankle r falls with weakness", "ankle_r", "falls"),
    ("walking speed falls with weakness", "speed", "falls"),
    ("peak force shifts to the left leg with weakness (left share of L + R)", "left_force_share", "rises"),
)
EXO_DIRECTIONS = (
    ("the exo at alpha 0.5 lowers |ankle ROM SI|", "abs_ankle_si", "falls"),
    ("the exo at alpha 0.5 raises ankle r", "ankle_r", "rises"),
)


def direction_values(result: ConditionResult) -> dict[str, float]:
    """The quantities of the directions from one result: |ankle SI| (%), ankle r, speed (m/s), and the
    left leg's share of the summed peak forces."""
    left, right = (float(f) for f in result.peak_force_mean)
    return {
        "abs_ankle_si": abs(100.0 * float(result.metrics["rom_si"][2])),
        "ankle_r": float(result.metrics["corr"][2]),
        "speed": float("nan") if result.speed is None else float(result.speed),
        "left_force_share": left / (left + right),
    }


def paper_direction_values() -> dict[Condition, dict[str, float]]:
    """The same quantities from the paper's Table 1 and walking speeds (no speed for the exo row)."""
    out = {}
    for cond, row in TABLE1.items():
        left, right = row.peak_force_mean
        out[cond] = {
            "abs_ankle_si": abs(row.si_pct[2]),
            "ankle_r": row.r[2],
            "speed": WALKING_SPEED.get(cond, float("nan")),
            "left_force_share": left / (left + right),
        }
    return out


def check_directions(values: Mapping[Condition, Mapping[str, float]]) -> list[dict[str, Any]]:
    """Each direction: claim, holds (True/False; None where a condition or value it needs is missing or
    NaN) and the values it compared, as [(condition label, value), ...]."""
    out = []
    weak = sorted((c for c in values if not c.exo), key=lambda c: -c.alpha)
    for claim, key, sense in WEAKNESS_DIRECTIONS:
        pairs = [(c.label, float(values[c][key])) for c in weak]
        out.append(dict(claim=claim, holds=_monotone([v for _, v in pairs], sense), values=pairs))
    base, exo = Condition(0.5), Condition(0.5, exo=True)
    for claim, key, sense in EXO_DIRECTIONS:
        pairs = [(c.label, float(values[c][key])) for c in (base, exo) if c in values]
        holds = _monotone([v for _, v in pairs], sense) if len(pairs) == 2 else None
        out.append(dict(claim=claim, holds=holds, values=pairs))
    return out


def _monotone(series: list[float], sense: str) -> bool | None:
    if len(series) < 2 or not np.all(np.isfinite(series)):
        return None
    steps = np.diff(series)
    return bool(np.all(steps > 0) if sense == "rises" else np.all(steps < 0))


def write_directions(values: Mapping[Condition, Mapping[str, float]], out_dir) -> Path:
    """directions.md: each of the paper's directions, whether ours holds (with the numbers), and whether
    the paper's own Table 1 does."""
    paper = {d["claim"]: d for d in check_directions(paper_direction_values())}
    word = {True: "holds", False: "does not hold", None: "not measured"}
    lines = [
        "# The paper's directions",
        "",
        f"Ours against {CITATION}",
        "",
        "| Direction | Ours | Values (ours) | Paper |",
        "|---|---|---|---|",
    ]
    for d in check_directions(values):
        shown = ", ".join(f"{label} {v:.3g}" for label, v in d["values"])
        theirs = word[paper[d["claim"]]["holds"]]
        lines.append(f"| {d['claim']} | {word[d['holds']]} | {shown or '–'} | {theirs} |")
    path = Path(out_dir) / "directions.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


# Issue 12's bar for the walking baseline (alpha 1): (criterion, target range, scale of one unit of
# shortfall). The scale makes shortfalls comparable: 5 points of falls, 0.1 m/s, 1 point of toe-off,
# 10 points of SI, 0.05 of r.
BASELINE_CRITERIA = (
    ("fall rate", (0.0, 0.05), 0.05),
    ("speed", (1.0, 1.4), 0.1),
    *((f"toe-off {leg}", (55.0, 62.0), 1.0) for leg in LEGS),
    *((f"|SI| {joint}", (0.0, 10.0), 10.0) for joint in JOINTS),
    *((f"r {joint}", (0.95, 1.0), 0.05) for joint in JOINTS),
)


def baseline_criteria(result: ConditionResult, fall_rate: float) -> list[dict[str, Any]]:
    """Issue 12's criteria for one evaluation (fall rate 0-1, toe-off and SI in %): per criterion its
    value, target, whether it is met, and the shortfall outside the target in units of its scale (0 when
    met; NaN values, e.g. no valid env, count as unmet with an infinite shortfall)."""
    m = result.metrics
    values = [fall_rate, np.nan if result.speed is None else result.speed,
              *(m["toe_off_pct"][i] for i in range(len(LEGS))),
              *(abs(100 * m["rom_si"][j]) for j in range(len(JOINTS))),
              *(m["corr"][j] for j in range(len(JOINTS)))]
    rows = []
    for (name, (low, high), scale), value in zip(BASELINE_CRITERIA, values, strict=True):
        value = float(value)
        gap = np.inf if not np.isfinite(value) else max(low - value, value - high, 0.0) / scale
        rows.append(dict(criterion=name, value=value, target=[low, high], met=gap == 0.0, shortfall=gap))
    return rows


__all__ = [
    "BASELINE_CRITERIA",
    "EXO_DIRECTIONS",
    "METRIC_FIELDS",
    "WEAKNESS_DIRECTIONS",
    "ConditionResult",
    "as_list",
    "baseline_criteria",
    "check_directions",
    "direction_values",
    "condition_result",
    "load_results",
    "mean_sd",
    "paper_direction_values",
    "pool_mean_std",
    "save_results",
    "seed_rows",
    "summarize_condition",
    "table1_rows",
    "write_directions",
    "write_seed_table",
    "write_table1",
]
