"""Tests of mjx_gait.study: finding a study's runs, its note, and evaluating it from the committed baseline.

results/baseline is a real run (alpha 1, no exo), trained on a GPU; the end-to-end test evaluates its
networks on the CPU (the alpha sweep: the params as arguments of the compiled rollout), the zero policy
for the missing condition, and the files written.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mjx_gait import evaluate as ev
from mjx_gait import metrics, study
from mjx_gait import results as results_lib
from mjx_gait.paper import Condition

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_find_study_skips_folders_without_runs(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "not_a_run").mkdir()
    base, runs = study.find_study([tmp_path / "missing", tmp_path / "empty", RESULTS])
    assert base == RESULTS and runs == {Condition(1.0): RESULTS / "baseline"}
    assert study.find_study([tmp_path / "empty"]) == (None, {})


def test_study_note_names_the_missing_conditions():
    runs = {Condition(1.0): RESULTS / "baseline"}
    note = study.study_note(RESULTS, runs, [Condition(1.0), Condition(0.5, exo=True)], [1.0, 0.5], "hi")
    assert note.splitlines()[0] == "hi"
    assert "alpha=1.00: " in note and "NOTE: no study checkpoint for alpha=0.50+exo" in note
    assert "alpha sweep runs the zero policy" not in note  # the alpha-1 run serves the sweep
    note = study.study_note(None, {}, [Condition(1.0)], [])
    assert "NOTE: no study checkpoint for alpha=1.00" in note and "sweep runs" not in note


def test_evaluate_study_from_the_baseline(tmp_path):
    # Two compiled rollouts (each minutes on 2 CPU cores): the baseline's at two strengths (the sweep)
    # and the zero policy's for the condition without a run.
    runs = {Condition(1.0): RESULTS / "baseline"}
    conditions = [Condition(0.5)]
    lines = []
    evaluated = study.evaluate_study(
        runs, conditions, [1.0, 0.5], 2, 0.5, metrics_config=metrics.MetricsConfig(steady_state_start=0.0),
        impl="jax", log=lines.append,
    )  # fmt: skip
    assert [c.condition for c in evaluated.conditions] == conditions
    assert evaluated.sources == {Condition(0.5): "policy=zero"}
    assert [c.condition for c in evaluated.sweep] == [Condition(1.0), Condition(0.5)]
    assert all(np.isfinite(c.qpos).all() for c in evaluated.sweep)
    # The trained policy and the zero policy at the same strength and reset keys move differently.
    assert np.abs(evaluated.sweep[1].qpos - evaluated.get(Condition(0.5)).qpos).max() > 1e-3
    assert any("evaluating" in line for line in lines) and any("compile" in line for line in lines)
    written = study.write_study(evaluated, tmp_path)
    assert (tmp_path / "table1.md").is_file() and (tmp_path / "sweep" / "alpha_sweep.png").is_file()
    assert "sweep/table1.md" in written
    table = study.sources_table(evaluated)
    assert "policy=zero" in table


def test_cli_study_needs_a_folder(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        ev.main(["--study", str(tmp_path / "nope"), "--output-dir", str(tmp_path / "out")])
    assert exc.value.code == 2 and "--study" in capsys.readouterr().err


def test_every_seed_run_is_evaluated_once_into_the_seed_table(tmp_path, monkeypatch):
    # The wiring of training seeds (the evaluator itself is tested in test_evaluate.py): a second "seed"
    # of the baseline, a stand-in evaluator that records what it ran and returns a result per call.
    import shutil
    import types

    seed1 = tmp_path / "baseline_seed1"
    shutil.copytree(RESULTS / "baseline", seed1, ignore=shutil.ignore_patterns("*.png", "progress.csv"))
    calls = []

    def fake_evaluate(policy, env, n_envs, seconds, *, alphas, source, **kwargs):
        calls.append((source, tuple(alphas), n_envs, kwargs["seed"]))
        speed = 1.0 + 0.1 * len(calls)
        cond = Condition(alphas[0])
        result = dataclasses.replace(_blank_result(cond), speed=speed)
        timing = types.SimpleNamespace(compile_s=0.0, compile_cached=True, run_s=0.0, env_seconds_per_s=1.0,
                                       batch=n_envs, device="cpu")  # fmt: skip
        conditions = (types.SimpleNamespace(condition=cond, result=result),)
        return types.SimpleNamespace(conditions=conditions, timing=timing, n_envs=n_envs, seconds=seconds)

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    runs = {Condition(1.0): RESULTS / "baseline"}
    seed_runs = {Condition(1.0): [RESULTS / "baseline", seed1]}
    evaluated = study.evaluate_study(runs, [Condition(1.0)], [], 4, 1.0, seed=(0, 1), seed_runs=seed_runs,
                                     log=lambda _: None)  # fmt: skip
    assert calls == [(str(RESULTS / "baseline"), (1.0,), 4, (0, 1)), (str(seed1), (1.0,), 4, (0, 1))]
    assert [r.speed for r in evaluated.by_seed[Condition(1.0)]] == [1.1, 1.2]
    rows = {r["quantity"]: r for r in results_lib.seed_rows(evaluated.by_seed)}
    assert rows["speed"]["n"] == 2 and abs(rows["speed"]["mean"] - 1.15) < 1e-12


def _blank_result(cond):
    nan2, nan3 = np.full(2, np.nan), np.full(3, np.nan)
    metric = {"toe_off_pct": nan2, "rom_si": nan3, "corr": nan3, "stance_asym": np.array(np.nan)}
    curves = np.zeros((2, 3, 5))
    return results_lib.ConditionResult(
        condition=cond, n_envs=4, n_valid=4, metrics=metric, metrics_sd=metric, peak_force_mean=nan2,
        peak_force_sd=nan2, n_cycles=np.zeros(2), cycle_angles_mean=curves, cycle_angles_sd=curves,
        stance_force_mean=np.zeros((2, 5)), stance_force_sd=np.zeros((2, 5)),
    )  # fmt: skip
