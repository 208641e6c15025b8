"""Tests of mjx_gait.study: finding a study's runs and its note.

Evaluating a study from the committed baseline (results/baseline) is tested in tests/test_evaluate.py,
where it reuses that file's compiled rollouts.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mjx_gait import evaluate as ev
from mjx_gait import results as results_lib
from mjx_gait import study
from mjx_gait.paper import Condition

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_find_study_skips_folders_without_runs(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "not_a_run").mkdir()
    base, runs = study.find_study([tmp_path / "missing", tmp_path / "empty", RESULTS])
    assert base == RESULTS and runs == {Condition(1.0): RESULTS / "baseline"}
    assert study.find_study([tmp_path / "empty"]) == (None, {})


def test_only_runs_that_differ_in_their_seed_suffix_pool_as_seeds(tmp_path, monkeypatch):
    import json

    # results/ holds three alpha-1 runs that are not seeds of one another: only the first counts.
    assert study.study_seed_runs(RESULTS)[Condition(1.0)] == [RESULTS / "baseline"]
    # Stand-in runs (a folder with a run config; the checkpoint reads stubbed): two seeds of alpha 0.5
    # pool, a later-named run of the same condition does not, and the group of the first name (the run
    # `study_runs` reports) counts.
    monkeypatch.setattr(study.checkpoint, "latest_metadata", lambda d: {"iteration": 3})
    monkeypatch.setattr(study.checkpoint, "read_run_config",
                        lambda d: json.loads((Path(d) / "run_config.json").read_text()))
    for name, alpha in (("weakness_0.50_seed0", 0.5), ("weakness_0.50_seed1", 0.5),
                        ("weakness_0.50_tuned", 0.5), ("exo_0.50_seed0", 0.5), ("weakness_0.25", 0.25),
                        ("weakness_0.25_seed1", 0.25)):
        (tmp_path / name).mkdir()
        exo = name.startswith("exo")
        (tmp_path / name / "run_config.json").write_text(json.dumps({"env": {"alpha": alpha, "exo": exo}}))
    found = study.study_seed_runs(tmp_path)
    assert found[Condition(0.5)] == [tmp_path / "weakness_0.50_seed0", tmp_path / "weakness_0.50_seed1"]
    assert found[Condition(0.5, exo=True)] == [tmp_path / "exo_0.50_seed0"]
    assert found[Condition(0.25)] == [tmp_path / "weakness_0.25", tmp_path / "weakness_0.25_seed1"]


def test_study_note_names_the_missing_conditions():
    runs = {Condition(1.0): RESULTS / "baseline"}
    note = study.study_note(RESULTS, runs, [Condition(1.0), Condition(0.5, exo=True)], [1.0, 0.5], "hi")
    assert note.splitlines()[0] == "hi"
    assert "alpha=1.00: " in note and "NOTE: no study checkpoint for alpha=0.50+exo" in note
    assert "alpha sweep runs the zero policy" not in note  # the alpha-1 run serves the sweep
    note = study.study_note(None, {}, [Condition(1.0)], [])
    assert "NOTE: no study checkpoint for alpha=1.00" in note and "sweep runs" not in note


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


def _condition_evaluation(cond, fell, speed, toe_off, si, r, source):
    result = dataclasses.replace(
        _blank_result(cond), speed=float(np.mean(speed)),
        metrics={"toe_off_pct": np.array(toe_off), "rom_si": np.array(si), "corr": np.array(r),
                 "stance_asym": np.array(0.0)})  # fmt: skip
    n = len(fell)
    per_env = {"fell": np.array(fell), "fall_time": np.where(fell, 2.0, np.nan), "diverged": np.zeros(n),
               "distance": np.array(speed) * 20.0, "seed": np.arange(n), "speed": np.array(speed)}
    return ev.ConditionEvaluation(result=result, per_env=per_env, curves=None, source=source)


def test_the_seed_summary_gives_every_seeds_falls_and_criteria(tmp_path):
    import json

    cond = Condition(0.5)
    walks = _condition_evaluation(cond, [False] * 4, [1.2, 1.1, 1.3, 1.2], [58.0, 57.0],
                                  [0.02, -0.05, 0.01], [0.99, 0.97, 0.96], "runs/weakness_0.50_seed0")
    falls = _condition_evaluation(cond, [True, False, True, False], [0.2, 0.9, 0.1, 0.8], [61.0, 54.0],
                                  [0.02, 0.15, -0.3], [0.99, 0.9, 0.8], "runs/weakness_0.50_seed1")
    md, js = study.write_seed_summary({cond: (walks, falls)}, tmp_path)
    import re

    def cells(line):  # markdown cells; "\|" is a pipe inside one
        return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line.strip("|"))]

    lines = md.read_text().splitlines()
    rows = [cells(line) for line in lines if line.startswith("| alpha")]
    header = cells(next(line for line in lines if line.startswith("| condition")))
    first, second = (dict(zip(header, row, strict=True)) for row in rows)
    assert first["run"] == "weakness_0.50_seed0" and first["falls"] == "0/4" and first["speed"] == "1.20"
    assert first["|SI| knee"] == "5.0" and first["r ankle"] == "0.960" and first["criteria met"] == "10/10"
    # 2 of 4 fell (50 % > 5 %); 0.50 m/s; right toe-off 54 < 55; knee 15 %, ankle 30 %; r 0.9 and 0.8.
    assert second["falls"] == "2/4*" and second["speed"] == "0.50*" and second["toe-off right"] == "54.0*"
    assert second["|SI| knee"] == "15.0*" and second["|SI| ankle"] == "30.0*" and second["r knee"] == "0.900*"
    assert second["criteria met"] == "3/10"  # toe-off left, SI hip and r hip
    data = json.loads(js.read_text())
    assert [s["source"] for s in data["alpha=0.50"]] == [f"runs/weakness_0.50_seed{i}" for i in (0, 1)]
    assert [s["fall_rate"] for s in data["alpha=0.50"]] == [0.0, 0.5]
    assert data["alpha=0.50"][1]["n_fallen"] == 2 and data["alpha=0.50"][1]["fall_time_mean"] == 2.0


def test_several_study_folders_give_each_condition_from_the_first_that_holds_it(tmp_path, monkeypatch):
    import json

    monkeypatch.setattr(study.checkpoint, "latest_metadata", lambda run_dir: {"iteration": 1})
    stage2, stage3 = tmp_path / "weakness", tmp_path / "exo"
    for base, name, alpha, exo in ((stage2, "weakness_0.50_seed0", 0.5, False),
                                   (stage2, "weakness_0.50_seed1", 0.5, False),
                                   (stage2, "weakness_0.25_seed0", 0.25, False),
                                   (stage3, "exo_0.50_seed0", 0.5, True),
                                   (stage3, "weakness_0.25_seed0", 0.25, False)):  # a later copy
        (base / name).mkdir(parents=True)
        (base / name / "run_config.json").write_text(json.dumps({"env": {"alpha": alpha, "exo": exo}}))
    merged = study.merged_seed_runs([stage2, stage3, RESULTS])
    assert merged[Condition(0.5)] == [stage2 / "weakness_0.50_seed0", stage2 / "weakness_0.50_seed1"]
    assert merged[Condition(0.25)] == [stage2 / "weakness_0.25_seed0"]
    assert merged[Condition(0.5, exo=True)] == [stage3 / "exo_0.50_seed0"]
    assert merged[Condition(1.0)] == [RESULTS / "baseline"]
    assert study.merged_seed_runs([stage3, stage2])[Condition(0.25)] == [stage3 / "weakness_0.25_seed0"]


def test_cli_study_names_the_missing_folder_among_several(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        ev.main(["--study", str(RESULTS), str(tmp_path / "nope"), "--output-dir", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"--study {tmp_path / 'nope'}: no such directory" in err


# Alpha 1 from the control (3 seeds, 172 iterations), 0.75 and 0.5 at 262, 0.25 from `grace25` (1009 + 180
# under the termination grace), 0.5 + exo from `exo_kl` at 252 (32 envs x 20 s, CPU; results/NOTES.md,
# 2026-12-25, thirty-second session).
STUDY_EVAL = RESULTS / "study" / "eval_cpu"


@pytest.mark.skipif(not STUDY_EVAL.is_dir(), reason="no committed study evaluation")
def test_the_committed_study_evaluation_and_which_of_the_papers_directions_hold():
    """Issue 13's check on the committed results: the directions recomputed from results.json and
    seeds.json (the mean over seeds, as directions.md states them)."""
    import json

    data = json.loads((STUDY_EVAL / "results.json").read_text())
    pooled = {Condition.parse(c["condition"]): c for c in data["conditions"]}
    seeds = json.loads((STUDY_EVAL / "seeds.json").read_text())
    assert sorted(seeds) == ["alpha=0.25", "alpha=0.50", "alpha=0.50+exo", "alpha=0.75", "alpha=1.00"]
    assert all(len(runs) == 3 for runs in seeds.values())
    assert all(e["n_envs"] == 32 and e["seconds"] == 20.0 for e in data["evaluations"])
    assert pooled[Condition(1.0)]["source"] == "results/study/control/weakness_1.00_seed0"
    assert pooled[Condition(0.25)]["source"] == "results/study/grace25/weakness_0.25_seed0"
    # Every condition walks the 20 s (<= 5 % fall): 0.25 and the exo each lose 1 env of 96 (1 %), both in
    # seed 1. At 0.25 the members at 1009 without the grace lost 1 / 3 / 3 (7 %), at 688 2 / 3 / 4.
    falls = {label: [s["n_fallen"] for s in runs] for label, runs in seeds.items()}
    assert falls == {"alpha=1.00": [0, 0, 0], "alpha=0.75": [0, 0, 0], "alpha=0.50": [0, 0, 0],
                     "alpha=0.25": [0, 1, 0], "alpha=0.50+exo": [0, 1, 0]}
    assert all(sum(f) / (3 * 32) <= 0.05 for f in falls.values())
    assert seeds["alpha=0.25"][1]["fall_time_mean"] < 2.0  # still in the first 2 s after the reset
    # The exo actor with its own rate learned to give less torque than it started with: the deterministic
    # actor's -1.7 to -2.6 N·m over the gait cycle on average (of 100), at most -11 N·m, so the exo rows
    # still compare mostly more training at alpha 0.5, not assistance.
    torque = [np.asarray(s["exo_torque_mean"], float) for s in seeds["alpha=0.50+exo"]]
    assert all(-3.0 < x.mean() < -1.5 and -12.0 < x.min() < -6.0 for x in torque)
    values = {Condition.parse(label): _seed_means(STUDY_EVAL, label)[1] for label in seeds}
    checked = {d["claim"]: d["holds"] for d in results_lib.check_directions(values)}
    assert checked == {
        "|ankle ROM SI| grows with weakness": True,  # 2.2, 3.3, 7.8, 9.8 %
        "ankle r falls with weakness": False,  # 0.993, 0.990, 0.984, 0.985
        "walking speed falls with weakness": False,  # 1.19, 0.86, 1.16, 0.90 m/s
        # left share 0.59, 0.55, 0.51, 0.56
        "peak force shifts to the left leg with weakness (left share of L + R)": False,
        "the exo at alpha 0.5 lowers |ankle ROM SI|": True,  # 7.8 -> 5.4 %
        "the exo at alpha 0.5 raises ankle r": False,  # 0.984 -> 0.983
    }
    assert abs(values[Condition(0.5, exo=True)]["ankle_r"] - values[Condition(0.5)]["ankle_r"]) < 2e-3
    words = {True: "holds", False: "does not hold", None: "not measured"}
    table = (STUDY_EVAL / "directions.md").read_text()
    for claim, holds in checked.items():
        row = next(line for line in table.splitlines() if f"| {claim} |" in line)
        ours = row.split(f"| {claim} |", 1)[1].split("|")[0].strip()  # the cell after the claim
        assert ours == words[holds], row


EXPLORE_EVAL = RESULTS / "exo_explore_eval_cpu"


def _seed_means(folder, label):
    """A committed evaluation's runs of `label` (seeds.json), the mean over them of each direction, and
    each run's own."""
    import json

    runs = json.loads((folder / "seeds.json").read_text())[label]
    each = [results_lib.direction_values(results_lib.ConditionResult.from_dict(s)) for s in runs]
    return runs, {k: float(np.mean([e[k] for e in each])) for k in each[0]}, each


@pytest.mark.skipif(not (EXPLORE_EVAL.is_dir() and STUDY_EVAL.is_dir()), reason="no committed evaluations")
def test_exo_explore_meets_both_exo_directions_while_giving_almost_no_torque():
    """`evaluate --study results/exo_explore --condition trained` (32 envs x 20 s, CPU), against the
    study's unassisted alpha 0.5 (results/NOTES.md, 2026-12-25): the exo directions hold, but its actor
    gives -0.9 to -2.6 N·m on average, so the rows differ mostly by 319 more iterations at alpha 0.5, which
    study.json's `noexo50` is there to measure."""
    runs, explore, _ = _seed_means(EXPLORE_EVAL, "alpha=0.50+exo")
    _, half, _ = _seed_means(STUDY_EVAL, "alpha=0.50")
    assert [r["source"] for r in runs] == [f"results/exo_explore/exo_0.50_seed{s}" for s in range(3)]
    assert [r["n_fallen"] for r in runs] == [0, 0, 0]
    assert explore["abs_ankle_si"] == pytest.approx(2.37, abs=0.01) and half["abs_ankle_si"] > 7.8
    assert 0.0 < explore["ankle_r"] - half["ankle_r"] < 3e-3  # 0.984 -> 0.985
    torque = [np.asarray(r["exo_torque_mean"], float) for r in runs]
    np.testing.assert_allclose([x.mean() for x in torque], [-2.61, -0.91, -1.73], atol=0.01)
    np.testing.assert_allclose([x.min() for x in torque], [-8.93, -3.88, -16.05], atol=0.01)


NOEXO_EVAL = RESULTS / "noexo50_eval_cpu"


EXO_SI, EXO_R = "the exo at alpha 0.5 lowers |ankle ROM SI|", "the exo at alpha 0.5 raises ankle r"


def _exo_against_its_twin(folder):
    """`folder`'s alpha-0.5 + exo runs against `noexo50`'s: the two exo directions on the seed means, and
    per seed whether the exo's |ankle SI| is lower and its ankle r higher."""
    _, exo, exo_seeds = _seed_means(folder, "alpha=0.50+exo")
    _, twin, twin_seeds = _seed_means(NOEXO_EVAL, "alpha=0.50")
    directions = results_lib.check_directions({Condition(0.5): twin, Condition(0.5, exo=True): exo})
    checked = {d["claim"]: d["holds"] for d in directions if d["claim"] in (EXO_SI, EXO_R)}
    pairs = list(zip(twin_seeds, exo_seeds, strict=True))
    return (checked, [e["abs_ankle_si"] < t["abs_ankle_si"] for t, e in pairs],
            [e["ankle_r"] > t["ankle_r"] for t, e in pairs])


@pytest.mark.skipif(not (EXPLORE_EVAL.is_dir() and NOEXO_EVAL.is_dir()), reason="no committed evaluations")
def test_against_its_twin_without_the_exo_exo_explore_meets_both_exo_directions():
    """`evaluate --study results/noexo50 --condition trained` (32 envs x 20 s, CPU; thirty-third session):
    the alpha-0.5 members trained on for 320 iterations under `exo_explore`'s rules without the exo, as long
    as `exo_explore` (319). Like with like, `exo_explore` lowers |ankle SI| (4.45 to 2.37 %; in 2 of 3 seeds)
    and raises ankle r (0.979 to 0.985; in 3 of 3), with an exo that gives -0.9 to -2.6 N·m on average.
    The seeds spread more than the gap (exo_explore's |SI| 0.1 to 5.3 %), so neither is shown yet."""
    runs, twin, twin_seeds = _seed_means(NOEXO_EVAL, "alpha=0.50")
    assert [r["source"] for r in runs] == [f"results/noexo50/weakness_0.50_seed{s}" for s in range(3)]
    assert [r["n_fallen"] for r in runs] == [0, 0, 0]
    assert twin["abs_ankle_si"] == pytest.approx(4.45, abs=0.01)
    assert twin["ankle_r"] == pytest.approx(0.979, abs=1e-3)
    checked, lower, higher = _exo_against_its_twin(EXPLORE_EVAL)
    assert checked == {EXO_SI: True, EXO_R: True}
    assert lower == [True, True, False] and higher == [True, True, True]
    # Seed 1 of the twin keeps every env up but walks at 0.38 m/s: the lag rule lets a slow policy go on.
    np.testing.assert_allclose([t["speed"] for t in twin_seeds], [1.23, 0.38, 1.29], atol=0.01)


ASSIST_EVAL = RESULTS / "exo_assist_eval_cpu"


@pytest.mark.skipif(not (ASSIST_EVAL.is_dir() and NOEXO_EVAL.is_dir()), reason="no committed evaluations")
def test_after_the_imposed_push_fades_the_exo_gives_as_little_as_without_it():
    """`evaluate --study results/exo_assist --condition trained` (32 envs x 20 s, CPU; thirty-fourth
    session): `exo_explore` under a -20 N·m push-off held for 64 iterations and faded over 128. Against its
    twin `noexo50` both exo directions hold (|ankle SI| 4.45 to 2.41 %, lower in 3 of 3 seeds; ankle r 0.979
    to 0.984, higher in 2 of 3), but the deterministic exo gives -1.1 to -2.3 N·m on average, as
    `exo_explore`'s (-0.9 to -2.6): the push did not teach it to assist."""
    runs, assist, _ = _seed_means(ASSIST_EVAL, "alpha=0.50+exo")
    assert [r["source"] for r in runs] == [f"results/exo_assist/exo_0.50_seed{s}" for s in range(3)]
    assert [r["n_fallen"] for r in runs] == [0, 0, 0]
    assert assist["abs_ankle_si"] == pytest.approx(2.41, abs=0.01)
    assert assist["ankle_r"] == pytest.approx(0.984, abs=1e-3)
    checked, lower, higher = _exo_against_its_twin(ASSIST_EVAL)
    assert checked == {EXO_SI: True, EXO_R: True}
    assert lower == [True, True, True] and higher == [False, True, True]
    torque = [np.asarray(r["exo_torque_mean"], float) for r in runs]
    np.testing.assert_allclose([x.mean() for x in torque], [-2.27, -1.05, -1.72], atol=0.01)
    np.testing.assert_allclose([x.min() for x in torque], [-10.24, -4.82, -9.75], atol=0.01)


# `evaluate --checkpoint results/<variant>/exo_0.50_seed{s} --exo-off` (32 envs x 20 s each, CPU; the
# thirty-fourth session): the same human actors with the exo on the leg but unpowered. Per variant: the
# torque-on evaluation, falls, |ankle SI| % and speed per seed with the torque off.
EXO_OFF = {
    "exo_assist": (ASSIST_EVAL, [1, 0, 0], [1.75, 3.23, 3.36], [0.98, 0.72, 0.91]),
    "exo_explore": (EXPLORE_EVAL, [0, 0, 0], [0.93, 0.51, 7.11], [1.11, 1.22, 0.59]),
}


def _exo_off_runs(off_eval, run_dir):
    """The three seeds of an `evaluate --exo-off` folder (seed<s>/results.json): each run, checked to be
    `run_dir`'s seed with the exo's torque 0 at every phase, and its direction values."""
    import json

    runs, values = [], []
    for seed in range(3):
        doc = json.loads((off_eval / f"seed{seed}" / "results.json").read_text())
        (settings,), (run,) = doc["evaluations"], doc["conditions"]
        assert settings["exo_off"] is True
        assert run["source"] == f"{run_dir}/exo_0.50_seed{seed} (exo off)"
        assert np.abs(np.asarray(run["exo_torque_mean"], float)).max() == 0.0  # no torque at any phase
        runs.append(run)
        values.append(results_lib.direction_values(results_lib.ConditionResult.from_dict(run)))
    return runs, values


@pytest.mark.parametrize("variant", sorted(EXO_OFF))
def test_with_its_torque_off_an_exo_runs_human_keeps_most_of_the_gap_to_the_twin(variant):
    """|ankle SI| with the torque off: 2.78 % (`exo_assist`; 2.41 with it) and 2.85 (`exo_explore`; 2.37),
    against the twin `noexo50`'s 4.45; ankle r 0.985 and 0.987 off, 0.984 and 0.985 on, 0.979 for the
    twin. Most of the exo rows' gap to `noexo50` is the human trained beside the exo, not its torque."""

    on_eval, falls, si, speed = EXO_OFF[variant]
    off_eval = RESULTS / f"{variant}_exo_off_eval_cpu"
    if not (off_eval.is_dir() and on_eval.is_dir() and NOEXO_EVAL.is_dir()):
        pytest.skip("no committed evaluations")
    _, on, _ = _seed_means(on_eval, "alpha=0.50+exo")
    _, twin, _ = _seed_means(NOEXO_EVAL, "alpha=0.50")
    runs, off = _exo_off_runs(off_eval, f"results/{variant}")
    assert [r["n_fallen"] for r in runs] == falls
    mean = {k: float(np.mean([o[k] for o in off])) for k in off[0]}
    np.testing.assert_allclose([o["abs_ankle_si"] for o in off], si, atol=0.01)
    np.testing.assert_allclose([o["speed"] for o in off], speed, atol=0.01)
    # The torque lowers the seed-mean |SI| a little; without it the gap to the twin mostly stays.
    assert on["abs_ankle_si"] < mean["abs_ankle_si"] < twin["abs_ankle_si"]
    assert twin["abs_ankle_si"] - mean["abs_ankle_si"] > 2 * (mean["abs_ankle_si"] - on["abs_ankle_si"])
    assert twin["ankle_r"] < on["ankle_r"] <= mean["ankle_r"] + 1e-9


def test_table1s_exo_row_is_more_symmetric_with_its_torque_off():
    """`exo_kl` (Table 1's exo row) with the exo's command held at 0: |ankle SI| 2.90 / 3.15 / 5.97 %
    (4.01) against 7.14 / 3.79 / 5.39 (5.44) with its torque, ankle r 0.986 against 0.983; alpha 0.5
    without the exo 7.82 %, 0.984. The row's |SI| gain over alpha 0.5 is not the torque's. Seed 0 steps in
    place with the torque off (-0.01 m/s; 0.69 with it)."""

    off_eval = RESULTS / "exo_kl_exo_off_eval_cpu"
    if not (off_eval.is_dir() and STUDY_EVAL.is_dir()):
        pytest.skip("no committed evaluations")
    _, on, _ = _seed_means(STUDY_EVAL, "alpha=0.50+exo")
    _, base, _ = _seed_means(STUDY_EVAL, "alpha=0.50")
    runs, off = _exo_off_runs(off_eval, "results/study/exo_kl")
    assert [r["n_fallen"] for r in runs] == [0, 1, 0]
    np.testing.assert_allclose([o["abs_ankle_si"] for o in off], [2.90, 3.15, 5.97], atol=0.01)
    np.testing.assert_allclose([o["speed"] for o in off], [-0.01, 1.30, 0.90], atol=0.01)
    mean = {k: float(np.mean([o[k] for o in off])) for k in off[0]}
    assert mean["abs_ankle_si"] < on["abs_ankle_si"] < base["abs_ankle_si"]
    assert on["ankle_r"] < base["ankle_r"] < mean["ankle_r"]


def test_study_folders_put_results_study_stages_before_the_baseline(tmp_path, monkeypatch):
    import json

    monkeypatch.delenv(study.STUDY_VARIABLE, raising=False)
    monkeypatch.setattr(study, "repo_root", lambda start=None: tmp_path)
    monkeypatch.setattr(study.checkpoint, "latest_metadata", lambda run_dir: {"iteration": 1})
    assert study.study_folders() == [tmp_path / "results" / "study", tmp_path / "results",
                                     tmp_path / "runs" / "study"]
    runs = (("results/baseline", 1.0, False), ("results/study/control/weakness_1.00_seed0", 1.0, False),
            ("results/study/control/weakness_1.00_seed1", 1.0, False),
            ("results/study/weakness/weakness_0.50_seed0", 0.5, False),
            ("results/study/exo/exo_0.50_seed0", 0.5, True))
    for name, alpha, exo in runs:
        (tmp_path / name).mkdir(parents=True)
        (tmp_path / name / "run_config.json").write_text(json.dumps({"env": {"alpha": alpha, "exo": exo}}))
    (tmp_path / "results" / "study" / "eval_cpu").mkdir()  # an evaluation's folder: no runs, no harm
    stages = tmp_path / "results" / "study"
    assert study.study_folders()[:4] == [stages / "control", stages / "eval_cpu", stages / "exo",
                                         stages / "weakness"]
    merged = study.merged_seed_runs(study.study_folders())
    assert merged[Condition(1.0)] == [stages / "control" / "weakness_1.00_seed0",
                                      stages / "control" / "weakness_1.00_seed1"]
    assert merged[Condition(0.5)] == [stages / "weakness" / "weakness_0.50_seed0"]
    assert merged[Condition(0.5, exo=True)] == [stages / "exo" / "exo_0.50_seed0"]
    monkeypatch.setenv(study.STUDY_VARIABLE, str(stages / "exo"))
    assert study.study_folders() == [stages / "exo"]


@pytest.mark.skipif(not (RESULTS / "study" / "grace25").is_dir(), reason="no committed study")
def test_the_committed_study_takes_025_from_grace25_and_the_rest_from_their_stages(monkeypatch):
    """What notebook 03 and a plain `evaluate --study` of results/study read: `grace25` comes before
    `weakness` in name order, so alpha 0.25 is the grace runs and the 1009 members stay their source."""
    monkeypatch.delenv(study.STUDY_VARIABLE, raising=False)
    merged = study.merged_seed_runs(study.study_folders())
    stages = RESULTS / "study"
    expect = {Condition(1.0): ("control", "weakness_1.00"), Condition(0.75): ("weakness", "weakness_0.75"),
              Condition(0.5): ("weakness", "weakness_0.50"), Condition(0.25): ("grace25", "weakness_0.25"),
              Condition(0.5, exo=True): ("exo_kl", "exo_0.50")}
    assert {c: merged[c] for c in expect} == {
        c: [stages / folder / f"{name}_seed{s}" for s in range(3)] for c, (folder, name) in expect.items()}


def test_cli_study_condition_trained_takes_the_conditions_its_folders_hold(tmp_path, monkeypatch, capsys):
    import json

    monkeypatch.setattr(study.checkpoint, "latest_metadata", lambda run_dir: {"iteration": 1})
    for name, alpha, exo in (("weakness_0.25_seed0", 0.25, False), ("exo_0.50_seed0", 0.5, True),
                             ("weakness_0.75_seed0", 0.75, False), ("weakness_0.75_seed1", 0.75, False)):
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / "run_config.json").write_text(json.dumps({"env": {"alpha": alpha,
                                                                                     "exo": exo}}))
    seen = {}

    def fake_evaluate_study(runs, conditions, sweep, n_envs, seconds, **kw):
        seen.update(conditions=conditions, seed_runs=kw["seed_runs"])
        raise SystemExit(0)  # the evaluation itself is tests/test_evaluate.py's

    monkeypatch.setattr(study, "evaluate_study", fake_evaluate_study)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        ev.main(["--study", str(tmp_path / "runs"), "--condition", "trained", "--output-dir", str(out)])
    assert exc.value.code == 0
    assert seen["conditions"] == [Condition(0.75), Condition(0.5, exo=True), Condition(0.25)]
    assert len(seen["seed_runs"][Condition(0.75)]) == 2
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit) as exc:
        ev.main(["--study", str(tmp_path / "empty"), "--condition", "trained", "--output-dir", str(out)])
    assert f"--condition trained: no run with a checkpoint in --study {tmp_path / 'empty'}" in str(exc.value)
    with pytest.raises(SystemExit) as exc:
        ev.main(["--policy", "zero", "--condition", "trained", "--output-dir", str(out)])
    assert exc.value.code == 2 and "--condition trained: only with --study" in capsys.readouterr().err


SWEEPS = {1.0: RESULTS / "baseline" / "alpha_sweep_cpu",
          **{a: RESULTS / "study" / "alpha_sweep_cpu" / f"weakness_{a:.2f}_seed0" for a in (0.75, 0.5, 0.25)}}


@pytest.mark.skipif(not all(p.is_dir() for p in SWEEPS.values()), reason="no committed alpha sweeps")
def test_the_committed_alpha_sweeps_show_each_policy_fitted_to_its_own_strength():
    """`evaluate --checkpoint RUN --sweep 1.0:0.15:-0.05 --n-envs 8 --seconds 10` of the baseline and of
    seed 0 of each weakness level (results/NOTES.md): falls out of 8 per strength."""
    import json

    falls = {}
    for trained, folder in SWEEPS.items():
        rows = json.loads((folder / "results.json").read_text())["conditions"]
        falls[trained] = {Condition.parse(r["condition"]).alpha: r["n_fallen"] for r in rows}
        assert sorted(falls[trained]) == pytest.approx([0.2 + 0.05 * i for i in range(17)])
        assert all(r["n_envs"] == 8 for r in rows)

    def lowest_without_falls(trained):
        """The lowest strength down to which no env falls at any step from the policy's own."""
        steps = sorted((a for a in falls[trained] if a <= trained + 1e-9), reverse=True)
        up = [a for i, a in enumerate(steps) if all(falls[trained][b] == 0 for b in steps[: i + 1])]
        return min(up) if up else None

    # Every policy keeps every env up at its own strength, and the range it walks in moves down with the
    # strength it was trained at (0.8, 0.7, 0.5, 0.25).
    assert [lowest_without_falls(a) for a in SWEEPS] == pytest.approx([0.8, 0.7, 0.5, 0.25])
    # The 0.25 of record (`grace25`, 1009 + 180) keeps every env up from 0.45 down to 0.25 and loses 2 / 2 /
    # 1 / 2 at 0.50-0.65 and 7-8 from 0.70 up (the 1009 members: none from 0.50 down to 0.30, 1 at 0.25, 2
    # at 0.55, 6 at 0.60, all from 0.65 up; at 688 1 from 0.50 down; at 434 1 from 0.40 down).
    assert [falls[0.25][a] for a in (0.65, 0.6, 0.55, 0.5)] == [2, 1, 2, 2]
    assert all(falls[0.25][a] >= 7 for a in falls[0.25] if a >= 0.7 - 1e-9)
    # Fitted, not merely more robust: the policies trained at 0.5 and 0.25 fall at full strength.
    assert falls[0.5][1.0] >= 4 and falls[0.25][1.0] == 8 and falls[1.0][1.0] == 0
    # At 0.2 every policy falls in all 8 envs (the 1009 members kept 1 up, at 434 4).
    assert [falls[a][0.2] for a in (1.0, 0.75, 0.5, 0.25)] == [8, 8, 8, 8]
    source = json.loads((SWEEPS[0.25] / "results.json").read_text())["conditions"][0]["source"]
    assert source == "results/study/grace25/weakness_0.25_seed0"
