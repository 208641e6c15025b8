"""Tests of mjx_gait.study: finding a study's runs, its note, and evaluating it from the committed baseline.

results/baseline is a real run (alpha 1, no exo), trained on a GPU; the end-to-end test evaluates its
networks on the CPU (the alpha sweep: the params as arguments of the compiled rollout), the zero policy
for the missing condition, and the files written.
"""

from pathlib import Path

import numpy as np
import pytest

from mjx_gait import evaluate as ev
from mjx_gait import metrics, study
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
