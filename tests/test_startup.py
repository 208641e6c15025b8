"""benchmarks.startup: the tabulation by hand, the arguments, and the committed 0.25 rows."""

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import startup

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_falls_are_binned_by_start_phase_and_timed_against_the_own_episode():
    # 4 envs, 5 control steps of 0.1 s. Env 1 falls at step 3 after its own episode ended at step 2; env 3
    # ends by its own rules and never falls; envs 0 and 2 walk.
    fell = np.zeros((5, 4), bool)
    fell[2:, 1] = True
    alive = np.ones((5, 4), bool)
    alive[2:, 1] = False
    alive[4:, 3] = False
    out = startup.summarize([0.05, 0.18, 0.99, 1.30], fell, alive, 0.1)
    assert out["falls"] == 1 and out["envs"] == 4
    assert out["falls_by_start_eighth"] == [0, 1, 0, 0, 0, 0, 0, 0]
    assert out["envs_by_start_eighth"] == [1, 1, 1, 0, 0, 0, 0, 1]  # 1.30 wraps to 0.30
    assert out["fallers"] == [{"start_phase": 0.18, "fell_s": 0.3, "own_episode_ended_s": 0.2}]
    assert out["ended_by_own_rules_without_falling"] == 1
    # With the lag flags, which rule ended each faller's own episode: here the joint rule (no lag flag at
    # its last step, step 2), then the same env with the lag rule flagged there.
    lag_off = np.zeros((5, 4), bool)
    assert startup.summarize([0.05, 0.18, 0.99, 1.30], fell, alive, 0.1, lag_off)["fallers"][0]["ended_by"] \
        == "joint"
    lag_off[1, 1] = True
    assert startup.summarize([0.05, 0.18, 0.99, 1.30], fell, alive, 0.1, lag_off)["fallers"][0]["ended_by"] \
        == "lag"
    # Env 0 falls at step 4 inside its own episode: the fall ended it.
    fell[3:, 0] = True
    alive[4:, 0] = False
    out = startup.summarize([0.05, 0.18, 0.99, 1.30], fell, alive, 0.1, lag_off)
    assert [f["ended_by"] for f in out["fallers"]] == ["fall", "lag"]
    # Env 2 falls at the last step: its own episode ends there too.
    fell[4, 2] = True
    out = startup.summarize([0.05, 0.18, 0.99, 1.30], fell, alive, 0.1, lag_off)
    assert [f["ended_by"] for f in out["fallers"]] == ["fall", "lag", "fall"]
    with pytest.raises(ValueError, match=r"need start_phase \[B\], fell and alive \[T, B\]"):
        startup.summarize([0.1], fell, alive, 0.1)


def test_bad_arguments_are_named(tmp_path, capsys):
    with pytest.raises(SystemExit):
        startup.main(["--checkpoint", str(tmp_path / "nope")])
    assert f"--checkpoint {tmp_path / 'nope'}: no such run directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        startup.main(["--checkpoint", str(tmp_path), "--n-envs", "0"])
    assert "--n-envs 0 and --seconds 3.0: need >= 1 env and > 0 s" in capsys.readouterr().err


STARTUP = RESULTS / "study" / "startup_cpu"


@pytest.mark.skipif(not STARTUP.is_dir(), reason="no committed startup rows")
def test_the_025_policies_fall_only_from_starts_in_early_right_stance():
    """`python -m benchmarks.startup` of each 0.25 seed at 1009, 128 envs x 3 s (CPU; results/NOTES.md,
    2026-12-25): 2 / 3 / 1 of 128 fall (1.6 % in all; the evaluation's 32 envs gave 1 / 3 / 3), every one
    from a start between 13 and 17 % of the cycle (phase 0 = right heel strike), and in every one the env's
    own rules had ended its episode first, 0.4 to 1.7 s before the fall: the joint rule every time."""
    rows = [json.loads((STARTUP / f"weakness_0.25_seed{s}.json").read_text()) for s in range(3)]
    assert [r["falls"] for r in rows] == [2, 3, 1] and all(r["envs"] == 128 for r in rows)
    fallers = [f for r in rows for f in r["fallers"]]
    assert all(0.13 < f["start_phase"] < 0.17 for f in fallers)
    assert all(0.3 < f["fell_s"] - f["own_episode_ended_s"] < 1.8 for f in fallers)
    assert {f["ended_by"] for f in fallers} == {"joint"}  # the joint tolerance, never the lag rule
    assert all(r["falls_by_start_eighth"][1] == r["falls"] for r in rows)
