"""Issue 12's criteria (results.baseline_criteria) and benchmarks.trajectory's choice along a run."""

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from mjx_gait import results

ROOT = Path(__file__).resolve().parents[1]
MIRROR = ROOT / "results" / "curriculum" / "mirror003"
EVAL_CPU = ROOT / "results" / "curriculum" / "mirror003_eval_cpu" / "results.json"
ANYADAPT_CPU = ROOT / "results" / "curriculum" / "anyadapt_eval_cpu" / "results.json"
MIRRORADAPT_CPU = ROOT / "results" / "curriculum" / "mirroradapt_342_eval_cpu" / "results.json"
# The walking baseline (mirroradapt's checkpoint 1000) and the two later checkpoints it was chosen over.
BASELINE_CPU = ROOT / "results" / "baseline" / "eval_cpu" / "results.json"
BASELINE_GPU = ROOT / "results" / "baseline" / "eval" / "results.json"  # issue 12's, on an H100
LATER_CPU = {1100: ROOT / "results" / "curriculum" / "mirroradapt_1100_eval_cpu" / "results.json",
             1155: ROOT / "results" / "curriculum" / "mirroradapt_eval_cpu" / "results.json"}
MIRRORADAPT_200_CPU = ROOT / "results" / "curriculum" / "mirroradapt_200" / "eval_cpu" / "results.json"


def _committed(path=EVAL_CPU):
    """A committed CPU evaluation (mirror003's by default): its ConditionResult and fall rate."""
    data = json.loads(path.read_text())["conditions"][0]
    return results.ConditionResult.from_dict(data), data["fall_rate"]


def _as_in_table1(rows):
    """Speed, toe-off L / R, |SI| hip / knee / ankle and r hip / knee / ankle as table1.md rounds them."""
    return (round(rows["speed"]["value"], 2),
            [round(rows[f"toe-off {leg}"]["value"], 1) for leg in ("left", "right")],
            [round(rows[f"|SI| {j}"]["value"], 1) for j in ("hip", "knee", "ankle")],
            [round(rows[f"r {j}"]["value"], 3) for j in ("hip", "knee", "ankle")])


@pytest.mark.skipif(not EVAL_CPU.is_file(), reason="no committed evaluation")
def test_criteria_of_the_committed_evaluation_by_hand():
    result, fall_rate = _committed()
    rows = {r["criterion"]: r for r in results.baseline_criteria(result, fall_rate)}
    assert list(rows) == ["fall rate", "speed", "toe-off left", "toe-off right", "|SI| hip", "|SI| knee",
                          "|SI| ankle", "r hip", "r knee", "r ankle"]
    m = result.metrics
    # table1.md of the same evaluation: toe-off 59.5 / 59.8, SI ankle -9.6, knee +13.5, hip -1.2 %,
    # r 0.905 / 0.879 / 0.997 (ankle, knee, hip), 1.33 m/s, no falls.
    assert rows["fall rate"]["value"] == 0.0 and rows["fall rate"]["met"]
    assert round(rows["speed"]["value"], 2) == 1.33 and rows["speed"]["met"]
    assert round(rows["toe-off left"]["value"], 1) == 59.5
    assert round(rows["toe-off right"]["value"], 1) == 59.8
    assert round(rows["|SI| knee"]["value"], 1) == 13.5 and not rows["|SI| knee"]["met"]
    assert rows["|SI| knee"]["shortfall"] == pytest.approx((100 * abs(m["rom_si"][1]) - 10) / 10)
    assert round(rows["|SI| ankle"]["value"], 1) == 9.6 and rows["|SI| ankle"]["met"]
    assert rows["|SI| hip"]["met"] and rows["r hip"]["met"]
    assert rows["r knee"]["shortfall"] == pytest.approx((0.95 - m["corr"][1]) / 0.05)
    assert round(rows["r ankle"]["value"], 3) == 0.905 and not rows["r ankle"]["met"]
    from benchmarks import trajectory

    met, shortfall = trajectory.score(list(rows.values()))
    assert met == 7
    assert shortfall == pytest.approx(rows["|SI| knee"]["shortfall"] + rows["r knee"]["shortfall"]
                                      + rows["r ankle"]["shortfall"])


@pytest.mark.skipif(not ANYADAPT_CPU.is_file(), reason="no committed evaluation")
def test_criteria_of_a_gait_short_of_the_other_side_by_hand():
    # anyadapt 1299's table1.md: toe-off 60.3 / 50.5 (right short of 55), SI hip +22.0 (over 10), knee
    # -7.0, ankle +4.4 %, r 0.896 / 0.834 / 0.806 (hip, knee, ankle), 1.20 m/s, no falls.
    result, fall_rate = _committed(ANYADAPT_CPU)
    rows = {r["criterion"]: r for r in results.baseline_criteria(result, fall_rate)}
    assert [c for c, r in rows.items() if r["met"]] == ["fall rate", "speed", "toe-off left", "|SI| knee",
                                                          "|SI| ankle"]
    assert rows["toe-off right"]["shortfall"] == pytest.approx(55.0 - 50.544, abs=1e-3)
    assert rows["|SI| hip"]["shortfall"] == pytest.approx((21.961 - 10) / 10, abs=1e-3)
    assert rows["r ankle"]["shortfall"] == pytest.approx((0.95 - 0.8059) / 0.05, abs=1e-3)
    from benchmarks import trajectory

    met, shortfall = trajectory.score(list(rows.values()))
    assert met == 5 and shortfall == pytest.approx(4.456 + 1.196 + 1.076 + 2.323 + 2.882, abs=5e-3)
    # Against mirror003's evaluation (7 met), the choice is mirror003 whatever the order.
    mirror = trajectory.score(results.baseline_criteria(*_committed()))
    entries = [dict(iteration=1, met=met, shortfall=shortfall), dict(iteration=2, met=mirror[0],
                                                                      shortfall=mirror[1])]
    assert trajectory.best(entries)["iteration"] == trajectory.best(entries[::-1])["iteration"] == 2


@pytest.mark.skipif(not MIRRORADAPT_CPU.is_file(), reason="no committed evaluation")
def test_criteria_of_the_latest_mirroradapt_checkpoint_by_hand():
    # mirroradapt 342's table1.md: toe-off 58.1 / 57.7, SI hip -1.6, knee +12.0, ankle -2.5 %, r 0.993 /
    # 0.974 / 0.897 (hip, knee, ankle), 1.27 m/s, no falls: only the knee's SI and the ankle's r short.
    result, fall_rate = _committed(MIRRORADAPT_CPU)
    rows = {r["criterion"]: r for r in results.baseline_criteria(result, fall_rate)}
    assert [c for c, r in rows.items() if not r["met"]] == ["|SI| knee", "r ankle"]
    assert rows["|SI| knee"]["shortfall"] == pytest.approx((11.989 - 10) / 10, abs=1e-3)
    assert rows["r ankle"]["shortfall"] == pytest.approx((0.95 - 0.8972) / 0.05, abs=1e-3)
    assert round(rows["r knee"]["value"], 3) == 0.974  # mirror003's was 0.879
    from benchmarks import trajectory

    met, shortfall = trajectory.score(list(rows.values()))
    assert met == 8 and shortfall == pytest.approx(0.1989 + 1.0564, abs=1e-3)
    mirror = trajectory.score(results.baseline_criteria(*_committed()))
    entries = [dict(iteration=1, met=mirror[0], shortfall=mirror[1]), dict(iteration=2, met=met,
                                                                          shortfall=shortfall)]
    assert trajectory.best(entries)["iteration"] == trajectory.best(entries[::-1])["iteration"] == 2


@pytest.mark.skipif(not (MIRRORADAPT_200_CPU.is_file() and MIRRORADAPT_CPU.is_file()),
                    reason="no committed evaluation")
def test_the_milestone_short_of_the_bar_by_the_knees_r_alone():
    # mirroradapt 200's table1.md: toe-off 58.0 / 57.2, SI hip -0.2, knee -3.7, ankle +0.5 %, r 0.998 /
    # 0.925 / 0.975 (hip, knee, ankle), 1.33 m/s, no falls.
    result, fall_rate = _committed(MIRRORADAPT_200_CPU)
    rows = {r["criterion"]: r for r in results.baseline_criteria(result, fall_rate)}
    assert [c for c, r in rows.items() if not r["met"]] == ["r knee"]
    assert rows["r knee"]["shortfall"] == pytest.approx((0.95 - 0.9254) / 0.05, abs=1e-3)
    from benchmarks import trajectory

    met, shortfall = trajectory.score(list(rows.values()))
    assert met == 9
    latest = trajectory.score(results.baseline_criteria(*_committed(MIRRORADAPT_CPU)))
    entries = [dict(iteration=200, met=met, shortfall=shortfall),
               dict(iteration=342, met=latest[0], shortfall=latest[1])]
    assert trajectory.best(entries)["iteration"] == trajectory.best(entries[::-1])["iteration"] == 200


@pytest.mark.skipif(not (BASELINE_CPU.is_file() and all(p.is_file() for p in LATER_CPU.values())),
                    reason="no committed evaluation")
def test_the_walking_baseline_meets_every_criterion_and_is_the_best_of_the_late_checkpoints():
    # results/baseline/eval_cpu/table1.md: toe-off 58.5 / 58.6, SI hip -2.6, knee +2.5, ankle -0.2 %,
    # r 0.996 / 0.989 / 0.991 (hip, knee, ankle), 1.20 m/s, 32 of 32 envs valid.
    result, fall_rate = _committed(BASELINE_CPU)
    rows = {r["criterion"]: r for r in results.baseline_criteria(result, fall_rate)}
    assert all(r["met"] and r["shortfall"] == 0.0 for r in rows.values())
    assert _as_in_table1(rows) == (1.20, [58.5, 58.6], [2.6, 2.5, 0.2], [0.996, 0.989, 0.991])
    # The pooled figures against the per-env arrays written beside them: no env fell, and the speed is
    # the mean of the 32 envs' own (two of them slowed to about 0.6 m/s).
    per_env = np.load(BASELINE_CPU.parent / "per_env.npz")
    speed, fell = per_env["alpha=1.00/speed"], per_env["alpha=1.00/fell"]
    assert speed.shape == (32,) and not fell.any() and fall_rate == 0.0
    assert rows["speed"]["value"] == pytest.approx(speed.mean(), rel=1e-5)
    assert (speed < 0.7).sum() == 2
    from benchmarks import trajectory

    # 1100 meets the bar too, but later (its speed, 1.01 m/s, is at the edge); 1155 slowed to 0.70 m/s.
    scores = {1000: trajectory.score(list(rows.values()))}
    scores |= {i: trajectory.score(results.baseline_criteria(*_committed(p))) for i, p in LATER_CPU.items()}
    assert scores[1000] == scores[1100] == (10, 0.0)
    assert scores[1155][0] == 9 and scores[1155][1] == pytest.approx((1.0 - 0.7041) / 0.1, abs=1e-3)
    entries = [dict(iteration=i, met=m, shortfall=s) for i, (m, s) in scores.items()]
    assert trajectory.best(entries)["iteration"] == trajectory.best(entries[::-1])["iteration"] == 1000


@pytest.mark.skipif(not (BASELINE_GPU.is_file() and BASELINE_CPU.is_file()), reason="no committed evaluation")
def test_the_walking_baseline_meets_every_criterion_on_the_gpu_as_on_the_cpu():
    # Issue 12's "done when": the same evaluation on the GPU (impl warp). results/baseline/eval/table1.md:
    # toe-off 58.4 / 58.7, SI hip -2.6, knee +1.7, ankle -0.0 %, r 0.996 / 0.990 / 0.992, 1.17 m/s,
    # 32 of 32 envs valid.
    evaluated = json.loads(BASELINE_GPU.read_text())["evaluations"][0]
    assert (evaluated["n_envs"], evaluated["seconds"], evaluated["env_config"]["impl"]) == (32, 20.0, "warp")
    assert evaluated["timing"]["device"].startswith("gpu:NVIDIA H100")
    result, fall_rate = _committed(BASELINE_GPU)
    rows = {r["criterion"]: r for r in results.baseline_criteria(result, fall_rate)}
    assert all(r["met"] and r["shortfall"] == 0.0 for r in rows.values())
    assert _as_in_table1(rows) == (1.17, [58.4, 58.7], [2.6, 1.7, 0.0], [0.996, 0.990, 0.992])
    per_env = np.load(BASELINE_GPU.parent / "per_env.npz")
    speed = per_env["alpha=1.00/speed"]
    assert speed.shape == (32,) and not per_env["alpha=1.00/fell"].any()
    assert rows["speed"]["value"] == pytest.approx(speed.mean(), rel=1e-5)
    # The two implementations agree on the pooled gait within a point of every SI and toe-off (the same
    # seeds; warp against jax, both float32); env 9 slows to about 0.6 m/s on both.
    cpu = {r["criterion"]: r["value"] for r in results.baseline_criteria(*_committed(BASELINE_CPU))}
    for name, value in cpu.items():
        tolerance = 0.05 if name == "speed" else 0.01 if name.startswith("r ") else 1.0
        assert abs(rows[name]["value"] - value) <= tolerance, (name, rows[name]["value"], value)
    cpu_speed = np.load(BASELINE_CPU.parent / "per_env.npz")["alpha=1.00/speed"]
    assert speed[9] < 0.7 and cpu_speed[9] < 0.7


@pytest.mark.skipif(not EVAL_CPU.is_file(), reason="no committed evaluation")
def test_criteria_on_either_side_of_a_target_and_without_a_measurement():
    result, _ = _committed()
    result.metrics["toe_off_pct"] = np.array([54.0, 63.5])  # 1 point under, 1.5 over 55-62
    result = dataclasses.replace(result, speed=None)
    rows = {r["criterion"]: r for r in results.baseline_criteria(result, 0.0625)}
    assert rows["toe-off left"]["shortfall"] == pytest.approx(1.0)
    assert rows["toe-off right"]["shortfall"] == pytest.approx(1.5)
    assert rows["fall rate"]["shortfall"] == pytest.approx(0.0125 / 0.05) and not rows["fall rate"]["met"]
    assert math.isnan(rows["speed"]["value"]) and rows["speed"]["shortfall"] == math.inf
    assert not rows["speed"]["met"]


def test_best_is_most_criteria_met_then_smallest_shortfall_then_earliest():
    from benchmarks import trajectory

    entries = [dict(iteration=100, met=6, shortfall=0.5), dict(iteration=200, met=7, shortfall=3.0),
               dict(iteration=300, met=7, shortfall=1.0), dict(iteration=400, met=7, shortfall=1.0)]
    assert trajectory.best(entries)["iteration"] == 300


@pytest.mark.skipif(not (MIRROR.is_dir() and EVAL_CPU.is_file()), reason="no committed run")
def test_trajectory_scores_each_kept_checkpoint_and_names_missing_ones(tmp_path, monkeypatch):
    """Over a run with two kept steps (copies of the committed checkpoint), with a stand-in evaluation
    that makes step 251 walk slower: each is scored, the best chosen, the files written."""
    from benchmarks import trajectory
    from mjx_gait import evaluate

    run = tmp_path / "run"
    shutil.copytree(MIRROR, run)
    shutil.copytree(run / "checkpoints" / "251", run / "checkpoints" / "100")
    result, _ = _committed()
    seen = []

    class _Timing:
        compile_s, run_s = 1.0, 2.0

    def fake_evaluate(policy, env, n_envs, seconds, seed=0, source=""):
        seen.append((source, n_envs, seconds, env.config.impl))
        res = dataclasses.replace(result, speed=0.7) if source.endswith("@251") else result
        condition = type("C", (), {"result": res, "fall_rate": 0.0})()
        return type("E", (), {"conditions": [condition], "timing": _Timing()})()

    monkeypatch.setattr(evaluate, "evaluate", fake_evaluate)
    assert trajectory.main([str(run), "--n-envs", "3", "--seconds", "5", "--impl", "jax",
                            "--out", str(tmp_path / "out")]) == 0
    assert seen == [(f"{run}@100", 3, 5.0, "jax"), (f"{run}@251", 3, 5.0, "jax")]
    out = json.loads((tmp_path / "out" / "trajectory.json").read_text())
    assert [(e["iteration"], e["met"]) for e in out["entries"]] == [(100, 7), (251, 6)]
    assert out["best"] == 100
    assert out["entries"][1]["criteria"][1]["shortfall"] == pytest.approx(3.0)  # 0.3 m/s under 1.0
    table = (tmp_path / "out" / "trajectory.md").read_text()
    assert "| 251 | 16.4M | 6/10 |" in table and "*0.70*" in table and "\\|SI\\| knee" in table
    with pytest.raises(SystemExit):
        trajectory.main([str(run), "--steps", "100,150"])
    assert len(seen) == 2


def test_trajectory_refuses_bad_arguments_naming_them(tmp_path, capsys):
    from benchmarks import trajectory

    for argv, message in [
        ([str(tmp_path / "none")], "no such folder"),
        ([str(tmp_path), "--seconds", "2"], "--seconds 2.0: need >= 1 env and more than the 2 s"),
        ([str(tmp_path), "--steps", "1,x"], "'1,x': expected iterations like 100,200"),
        ([str(tmp_path)], "no checkpoints in"),
    ]:
        with pytest.raises(SystemExit):
            trajectory.main(argv)
        assert message in capsys.readouterr().err
