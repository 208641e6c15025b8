"""Find, evaluate and report a study: one checkpoint per paper condition (`python -m mjx_gait.train --study`).

Reached from `python -m mjx_gait.evaluate --study DIR` and from notebook 03 (`notebook_utils` keeps only
its display helpers). Conditions without a checkpoint are evaluated with the zero policy, so every table
row and figure exists (empty where that policy falls), and the study says so (`study_note`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np

from mjx_gait import checkpoint
from mjx_gait import evaluate as evaluate_lib
from mjx_gait import metrics as metrics_lib
from mjx_gait import results as results_lib
from mjx_gait.env import EnvConfig, GaitEnv
from mjx_gait.paper import Condition

STUDY_VARIABLE = "MJX_GAIT_STUDY_DIR"


def repo_root(start: str | os.PathLike | None = None) -> Path:
    """The mjx_gait checkout holding `start` (default: the working directory), else the working directory."""
    here = Path(start or os.getcwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / "pyproject.toml").is_file() and (folder / "mjx_gait").is_dir():
            return folder
    return here


def study_candidates() -> list[Path]:
    """Where a study is looked for: `$MJX_GAIT_STUDY_DIR` alone where it is set, else `results/study`,
    `results` and `runs/study` (the training CLI's `--study` default) of the repository."""
    given = os.environ.get(STUDY_VARIABLE)
    if given:
        return [Path(given).expanduser()]
    root = repo_root()
    return [root / "results" / "study", root / "results", root / "runs" / "study"]


def study_folders() -> list[Path]:
    """The folders a study is read from by default, in the order `merged_seed_runs` takes them:
    `$MJX_GAIT_STUDY_DIR` alone where it is set, else every subfolder of `results/study` (one per stage, in
    name order: `control`, `exo`, `weakness`), then `study_candidates()`; so alpha 1 comes from stage 2's
    control where it has run, else from `results/baseline`."""
    candidates = study_candidates()
    if os.environ.get(STUDY_VARIABLE):
        return candidates
    stages = candidates[0]
    found = sorted(p for p in stages.iterdir() if p.is_dir()) if stages.is_dir() else []
    return [*found, *candidates]


def find_study(paths: Sequence[str | os.PathLike] | None = None) -> tuple[Path | None, dict[Condition, Path]]:
    """The first of `paths` (default `study_candidates()`) holding run directories with a checkpoint, and
    its runs by condition (from each run's stored config: alpha and exo); (None, {}) where none does."""
    for base in [Path(p) for p in (paths if paths is not None else study_candidates())]:
        found = study_runs(base)
        if found:
            return base, found
    return None, {}


def study_seed_runs(base: Path) -> dict[Condition, list[Path]]:
    """Every run directory with a checkpoint directly under `base`, by condition, in name order: one per
    training seed (`train --alphas A,B --seeds N` writes `<stage>_<alpha>_seed<s>`). Runs pool as seeds of
    a condition only where their names differ in that `_seed<s>` suffix alone: of other runs of the same
    condition (results/ holds `baseline` and the `baseline_311` it grew from, both alpha 1), only the
    first name's group counts, so that unrelated runs never pass for seeds in Table 1's intervals."""
    found: dict[Condition, list[Path]] = {}
    if not Path(base).is_dir():
        return found
    for run_dir in sorted(p for p in Path(base).iterdir() if p.is_dir()):
        if not checkpoint.is_run_dir(run_dir) or checkpoint.latest_metadata(run_dir) is None:
            continue
        env = (checkpoint.read_run_config(run_dir) or {}).get("env", {})
        alpha = env.get("alpha")
        if isinstance(alpha, int | float):  # per-muscle weakness is not one of the paper's conditions
            found.setdefault(Condition(alpha, bool(env.get("exo"))), []).append(run_dir)
    return {cond: [r for r in runs if _seed_group(r) == _seed_group(runs[0])] for cond, runs in found.items()}


def merged_seed_runs(bases: Sequence[str | os.PathLike]) -> dict[Condition, list[Path]]:
    """`study_seed_runs` of several folders: each condition's runs from the first folder that holds it
    (stage 2's members in one, stage 3's in another, the baseline in a third)."""
    merged: dict[Condition, list[Path]] = {}
    for base in bases:
        for cond, runs in study_seed_runs(Path(base)).items():
            merged.setdefault(cond, runs)
    return merged


def _seed_group(run_dir: Path) -> str:
    return re.sub(r"_seed\d+$", "", run_dir.name)


def study_runs(base: Path) -> dict[Condition, Path]:
    """The first run directory (in name order) of each condition under `base` (`study_seed_runs`)."""
    return {cond: runs[0] for cond, runs in study_seed_runs(base).items()}


@dataclasses.dataclass(frozen=True)
class StudyEvaluation:
    """The study's conditions and the alpha sweep, evaluated.

    evaluations: one per evaluation call, holding only the paper's conditions (for `write_results`);
    sweep_evaluations: those of the sweep; sources: what policy each condition ran."""

    evaluations: tuple[evaluate_lib.Evaluation, ...]
    sweep_evaluations: tuple[evaluate_lib.Evaluation, ...]
    sources: dict[Condition, str]
    seed_evaluations: dict[Condition, tuple[evaluate_lib.ConditionEvaluation, ...]] = dataclasses.field(
        default_factory=dict
    )
    """Per condition with more than one training seed, every seed's evaluation (the first is the one in
    `evaluations`): `write_seed_summary`'s seeds.md/json, and `by_seed`."""

    @property
    def by_seed(self) -> dict[Condition, tuple[results_lib.ConditionResult, ...]]:
        """Every seed's result, per condition with several: `results.write_seed_table` turns them into
        Table 1 with confidence intervals."""
        return {cond: tuple(e.result for e in seeds) for cond, seeds in self.seed_evaluations.items()}

    @property
    def conditions(self) -> list[evaluate_lib.ConditionEvaluation]:
        return [c for ev in self.evaluations for c in ev.conditions]

    @property
    def sweep(self) -> list[evaluate_lib.ConditionEvaluation]:
        return [c for ev in self.sweep_evaluations for c in ev.conditions]

    def get(self, condition: Condition) -> evaluate_lib.ConditionEvaluation | None:
        return next((c for c in self.conditions if c.condition == condition), None)

    def model(self, condition: Condition) -> mujoco.MjModel | None:
        return next(
            (ev.mj_model for ev in self.evaluations for c in ev.conditions if c.condition == condition), None
        )


def evaluate_study(
    runs: Mapping[Condition, str | os.PathLike],
    conditions: Sequence[Condition],
    sweep: Sequence[float],
    n_envs: int,
    seconds: float,
    *,
    metrics_config: metrics_lib.MetricsConfig = evaluate_lib.DEFAULT_METRICS,
    seed: int | Sequence[int] = 0,
    record_frames: bool = True,
    impl: str | None = None,
    log: Callable[[str], None] = print,
    seed_runs: Mapping[Condition, Sequence[str | os.PathLike]] | None = None,
) -> StudyEvaluation:
    """Evaluate each of `conditions` with its run's checkpoint, or with the zero policy where `runs` has
    none, and the alpha `sweep` (the alpha-1 checkpoint, else the zero policy; none if sweep is empty).

    One env is built per (exo, stored env config) and each condition runs at its strength as a batched
    model parameter, so checkpoints of one layout (e.g. every unassisted strength) share one compiled
    rollout; the zero policy runs every unassisted strength it serves in one call and the exo ones in
    another. impl overrides the stored MJX implementation.

    `seed_runs[condition]` (e.g. `study_seed_runs`) lists every training seed's run of a condition; each
    one other than `runs[condition]` is evaluated the same way (same envs, reset keys and compiled
    rollout) into `StudyEvaluation.by_seed`."""
    envs: dict[EnvConfig, GaitEnv] = {}

    def env_for(config: EnvConfig) -> GaitEnv:
        # Strength is a batched argument of the rollout (`alphas`), so the env itself is at alpha 1.
        config = dataclasses.replace(config, alpha=1.0, **({"impl": impl} if impl else {}))
        if config not in envs:
            envs[config] = GaitEnv(config)
        return envs[config]

    def run(policy, env, alphas, source):
        ev = evaluate_lib.evaluate(
            policy, env, n_envs, seconds, alphas=alphas, seed=seed, metrics_config=metrics_config,
            record_frames=record_frames, source=source,
        )  # fmt: skip
        log(timing_line(ev))
        return ev

    evaluations, sweeps, sources, seed_evaluations = [], [], {}, {}
    for cond in conditions:
        if cond not in runs:
            continue
        networks = checkpoint.restore_networks(runs[cond])
        env = env_for(dataclasses.replace(networks.run_config.env, exo=cond.exo))
        log(f"{cond.label}: evaluating {runs[cond]}")
        loaded = checkpoint.policy_from_networks(networks, env)
        evaluations.append(run(loaded, env, [cond.alpha], str(runs[cond])))
        sources[cond] = str(runs[cond])
        others = [Path(p) for p in (seed_runs or {}).get(cond, ()) if Path(p) != Path(runs[cond])]
        if others:
            seeds = [evaluations[-1].conditions[0]]
            for other in others:
                log(f"{cond.label}: evaluating seed run {other}")
                loaded = checkpoint.policy_from_networks(checkpoint.restore_networks(other), env)
                seeds.append(run(loaded, env, [cond.alpha], str(other)).conditions[0])
            seed_evaluations[cond] = tuple(seeds)
    baseline = runs.get(Condition(1.0))
    if baseline is not None and len(sweep):
        networks = checkpoint.restore_networks(baseline)
        env = env_for(networks.run_config.env)
        log(f"sweep: evaluating {baseline} at alpha {list(sweep)}")
        sweeps.append(run(checkpoint.policy_from_networks(networks, env), env, list(sweep), str(baseline)))
    missing = [c for c in conditions if c not in runs]
    for exo in (False, True):
        wanted = [c for c in missing if c.exo == exo]
        alphas = {c.alpha for c in wanted}
        if not exo and baseline is None:
            alphas |= set(sweep)
        if not alphas:
            continue
        env = env_for(EnvConfig(exo=exo))
        what = "every muscle at excitation 0.5" + (", the exo at half torque" if exo else "")
        alphas = sorted(alphas, reverse=True)
        log(f"zero policy ({what}): alpha {alphas}")
        ev = run(evaluate_lib.zero_policy(env), env, alphas, "policy=zero")
        if not exo and baseline is None and len(sweep):
            sweeps.append(ev)
        keep = tuple(c for c in ev.conditions if c.condition in wanted)
        if keep:
            evaluations.append(dataclasses.replace(ev, conditions=keep))
            sources.update({c.condition: "policy=zero" for c in keep})
    order = {c: i for i, c in enumerate(conditions)}
    evaluations.sort(key=lambda ev: min(order[c.condition] for c in ev.conditions))
    return StudyEvaluation(tuple(evaluations), tuple(sweeps), sources, seed_evaluations)


def timing_line(ev: evaluate_lib.Evaluation) -> str:
    t = ev.timing
    cached = " (reused)" if t.compile_cached else ""
    return (
        f"  {t.batch} envs ({len(ev.conditions)} strengths x {ev.n_envs}) x {ev.seconds:g} s: compile "
        f"{t.compile_s:.1f} s{cached}, run {t.run_s:.1f} s ({t.env_seconds_per_s:.2f} simulated s per s, "
        f"{t.device})"
    )


def write_study(study: StudyEvaluation, out_dir, *, video: bool = False) -> dict[str, Path]:
    """`evaluate.write_results` of the conditions into out_dir (with table1_seeds.md/.csv where a
    condition has several training seeds, and directions.md: the paper's directions, ours and theirs) and
    of the sweep into out_dir/sweep."""
    out = Path(out_dir)
    written = evaluate_lib.write_results(study.evaluations, out, video=video) if study.evaluations else {}
    if study.by_seed:
        md, table = results_lib.write_seed_table(study.by_seed, out)
        written["table1_seeds.md"], written["table1_seeds.csv"] = md, table
    if study.seed_evaluations:
        written["seeds.md"], written["seeds.json"] = write_seed_summary(study.seed_evaluations, out)
    if study.conditions:
        written["directions.md"] = results_lib.write_directions(direction_values(study), out)
    if study.sweep_evaluations:
        swept = evaluate_lib.write_results(study.sweep_evaluations, out / "sweep", sweep=True)
        written.update({f"sweep/{k}": v for k, v in swept.items()})
    return written


def write_seed_summary(seed_evaluations, out_dir) -> tuple[Path, Path]:
    """seeds.json (every seed's `ConditionEvaluation.summary`, in seed order) and seeds.md: per condition
    and training seed its falls, speed and issue 12's gait criteria, so that "every condition walks" is
    checked seed by seed (Table 1's means over seeds would hide one seed that falls)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = {c.label: [e.summary() for e in seeds] for c, seeds in seed_evaluations.items()}
    json_path = out / "seeds.json"
    json_path.write_text(json.dumps(data, indent=1) + "\n")
    names = [name for name, _, _ in results_lib.BASELINE_CRITERIA]
    lines = [
        "# Every training seed",
        "",
        "Per condition and seed: valid envs, falls within the evaluation, mean speed and the gait measures "
        "of issue 12's healthy bar (* where outside it: falls <= 5 %, 1.0-1.4 m/s, toe-off 55-62 %, "
        "|SI| < 10 %, r > 0.95). Issue 13 asks every condition for the falls alone; weakness is expected "
        "to move the others.",
        "",
        "| condition | run | valid | falls | " + " | ".join(n.replace("|", "\\|") for n in names[1:])
        + " | criteria met |",
        "|" + "---|" * (len(names) + 4),
    ]
    for cond, seeds in seed_evaluations.items():
        for e in seeds:
            rows = results_lib.baseline_criteria(e.result, e.fall_rate)
            digits = {"speed": 2, "r": 3}  # the rest (toe-off, SI: %) to one decimal
            cells = [f"{r['value']:.{digits.get(r['criterion'].split()[0], 1)}f}" + ("" if r["met"] else "*")
                     for r in rows[1:]]
            falls = f"{e.n_fallen}/{e.result.n_envs}" + ("" if rows[0]["met"] else "*")
            met = f"{sum(r['met'] for r in rows)}/{len(rows)}"
            lines.append(f"| {cond.label} | {Path(e.source).name} | {e.result.n_valid}/{e.result.n_envs} | "
                         f"{falls} | " + " | ".join(cells) + f" | {met} |")
    md_path = out / "seeds.md"
    md_path.write_text("\n".join(lines) + "\n")
    return md_path, json_path


def direction_values(study: StudyEvaluation) -> dict[Condition, dict[str, float]]:
    """`results.direction_values` per condition: the mean over training seeds where there are several."""
    out = {}
    for c in study.conditions:
        seeds = study.by_seed.get(c.condition, (c.result,))
        each = [results_lib.direction_values(r) for r in seeds]
        out[c.condition] = {k: _finite_mean([e[k] for e in each]) for k in each[0]}
    return out


def _finite_mean(values) -> float:
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def study_note(
    study_dir: Path | str | None, runs: Mapping[Condition, Path], conditions: Sequence[Condition], sweep,
    header="",
) -> str:
    """What a study evaluation covers: the checkpoints found, and a clear note for conditions without one."""
    lines = [header] if header else []
    lines.append(f"conditions {', '.join(c.label for c in conditions)}; alpha sweep {list(sweep)}")
    if runs:
        lines.append(f"study checkpoints in {study_dir}:")
        lines += [f"  {c.label}: {runs[c]}" for c in sorted(runs)]
    missing = [c.label for c in conditions if c not in runs]
    if missing:
        searched = ", ".join(str(p) for p in study_folders()) if study_dir is None else str(study_dir)
        lines += [
            f"NOTE: no study checkpoint for {', '.join(missing)} (searched: {searched}).",
            "      The zero policy (every muscle at excitation 0.5, the exo at half torque) stands in",
            "      for them. It falls within a second, so their metrics and curves are empty (NaN, '-'):",
            "      these cells then show the evaluation pipeline, not the paper's results. Train the study",
            "      with `python -m mjx_gait.train --study --preset gpu`, then set MJX_GAIT_STUDY_DIR to it.",
        ]
    if Condition(1.0) not in runs and len(sweep):
        lines.append("NOTE: no alpha-1 checkpoint: the alpha sweep runs the zero policy too.")
    return "\n".join(lines)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    lines = ["| " + " | ".join(map(str, header)) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(str, row)) + " |" for row in rows]
    return "\n".join(lines)


def sources_table(study: StudyEvaluation) -> str:
    """Markdown: per condition, what ran and how many envs walked (stayed up with detectable cycles)."""
    rows = []
    for c in study.conditions:
        r = c.result
        rows.append(
            (
                c.condition.paper_label,
                study.sources.get(c.condition, "?"),
                f"{r.n_valid}/{r.n_envs}",
                f"{c.fall_rate:.2f}",
                "–" if r.speed is None or not np.isfinite(r.speed) else f"{r.speed:.2f}",
            )
        )
    return markdown_table(["condition", "policy", "valid envs", "fall rate", "speed [m/s]"], rows)


__all__ = [
    "STUDY_VARIABLE",
    "StudyEvaluation",
    "direction_values",
    "evaluate_study",
    "find_study",
    "markdown_table",
    "repo_root",
    "sources_table",
    "study_candidates",
    "study_note",
    "study_runs",
    "study_seed_runs",
    "timing_line",
    "write_study",
]
