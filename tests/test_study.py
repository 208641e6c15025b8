"""Tests of mjx_gait.study: finding a study's runs, its note, and evaluating it from the committed baseline.

results/baseline is a real run (alpha 1, no exo). Its arrays were saved on a GPU and orbax will not restore
them on a CPU-only machine, so the end-to-end test restores fresh networks of its stored config instead;
the rest is the study path: one env, the params as arguments of the compiled rollout, the zero policy
for the missing condition, the files written.
"""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics

from mjx_gait import checkpoint, config, metrics, ppo, study
from mjx_gait import evaluate as ev
from mjx_gait.env import GaitEnv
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


def _fresh_networks(path):
    """What `checkpoint.restore_networks(path)` gives, with freshly initialized weights of its config."""
    run_config = config.run_config_from_dict(checkpoint.read_run_config(Path(path)))
    env = GaitEnv(dataclasses.replace(run_config.env, impl="jax"))
    params = ppo.make_networks(env, run_config.ppo).init(jax.random.PRNGKey(0))
    sizes = {k: v[0] for k, v in env.observation_size.items()}
    normalizer = running_statistics.init_state({k: jnp.zeros((n,)) for k, n in sizes.items()})
    return checkpoint.NetworksCheckpoint(params, normalizer, run_config, {}, Path(path))


def test_evaluate_study_from_the_baseline_config(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "restore_networks", _fresh_networks)
    runs = {Condition(1.0): RESULTS / "baseline"}
    conditions = [Condition(1.0), Condition(0.5)]
    lines = []
    evaluated = study.evaluate_study(
        runs, conditions, [1.0, 0.5], 2, 0.5, metrics_config=metrics.MetricsConfig(steady_state_start=0.0),
        impl="jax", log=lines.append,
    )  # fmt: skip
    assert [c.condition for c in evaluated.conditions] == conditions
    assert evaluated.sources == {Condition(1.0): str(RESULTS / "baseline"), Condition(0.5): "policy=zero"}
    assert [c.condition for c in evaluated.sweep] == [Condition(1.0), Condition(0.5)]
    # Alpha 1 of the sweep (another program: two strengths) walks as alpha 1 alone: same keys, same
    # params; only float32 rounding of the other batching may differ.
    alone, swept = evaluated.get(Condition(1.0)), evaluated.sweep[0]
    np.testing.assert_allclose(swept.qpos, alone.qpos, atol=1e-3)
    assert np.abs(swept.qpos - evaluated.get(Condition(0.5)).qpos).max() > 1e-3  # zero policy differs
    assert any("evaluating" in line for line in lines) and any("compile" in line for line in lines)
    written = study.write_study(evaluated, tmp_path)
    assert (tmp_path / "table1.md").is_file() and (tmp_path / "sweep" / "alpha_sweep.png").is_file()
    assert "sweep/table1.md" in written
    table = study.sources_table(evaluated)
    assert "policy=zero" in table and "baseline" in table


def test_cli_study_needs_a_folder(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        ev.main(["--study", str(tmp_path / "nope"), "--output-dir", str(tmp_path / "out")])
    assert exc.value.code == 2 and "--study" in capsys.readouterr().err
