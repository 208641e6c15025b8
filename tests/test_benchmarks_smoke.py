"""Smoke tests of the benchmark harness that compile no MJX (seconds): flags, budget, JSON lines, native."""

import json
import sys

import mujoco
import numpy as np
import pytest

from benchmarks import _common, native, physics, train
from benchmarks import evaluate as bench_evaluate
from mjx_gait import model as model_lib


def test_parse_variants_types_and_validation():
    variants = physics.parse_variants(
        "default; iterations=1,ls_iterations=4 ;cone=elliptic;leg_collisions=true"
    )
    assert variants == [
        {},
        {"iterations": 1, "ls_iterations": 4},
        {"cone": "elliptic"},
        {"leg_collisions": True},
    ]
    with pytest.raises(SystemExit, match="timestep"):
        physics.parse_variants("timestep=0.001")
    with pytest.raises(ValueError, match="cone"):
        physics.parse_variants("cone=round")


def test_budget_predicts_linear_growth():
    budget = _common.Budget(max_seconds=100.0)
    assert budget.reason_to_stop(1) is None
    budget.record(batch=4, compile_s=10.0, run_s=5.0, per_call_s=0.1)
    # Next at 16: 10 s compile + 5 s x (16 / 4) = 30 s, fits in 100 s.
    assert budget.reason_to_stop(16) is None
    # Next at 80: 10 + 5 x 20 = 110 s > 100 s.
    assert "predicted" in budget.reason_to_stop(80)
    slow = _common.Budget(max_call_seconds=0.05)
    slow.record(batch=4, compile_s=0.0, run_s=0.0, per_call_s=0.1)
    assert "--max-call-seconds" in slow.reason_to_stop(8)


def test_emit_appends_json_with_device_and_versions(tmp_path):
    out = tmp_path / "r.jsonl"
    _common.emit({"benchmark": "x", "batch_size": 2, "rate": np.float32(1.5)}, str(out))
    _common.emit({"benchmark": "y"}, str(out))
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["benchmark"] for r in lines] == ["x", "y"]
    assert lines[0]["rate"] == 1.5 and lines[0]["platform"] == "cpu"
    assert {"jax", "jaxlib", "mujoco", "mujoco_mjx"} <= set(lines[0]["versions"])


def test_train_skips_without_ppo(tmp_path, monkeypatch):
    import mjx_gait

    # `from mjx_gait import ppo` then raises ImportError, as before the trainer existed.
    monkeypatch.setitem(sys.modules, "mjx_gait.ppo", None)
    monkeypatch.delattr(mjx_gait, "ppo", raising=False)
    record = train.run(train.build_parser().parse_args(["--out", str(tmp_path / "t.jsonl")]))
    assert record["status"] == "skipped" and "not importable" in record["reason"]


def test_native_one_process_counts_steps(tmp_path):
    m = model_lib.build_model(exo=True)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    # qpos0 is a valid (if not standing) start; the harness only needs finite states.
    starts = _common.StartStates(d.qpos[None].copy(), d.qvel[None].copy(), d.act[None].copy(), np.zeros(1))
    args = native.build_parser().parse_args(
        ["--processes", "1", "--steps", "3", "--repeats", "2", "--out", str(tmp_path / "n.jsonl")]
    )
    record = native.run(args, starts=starts)
    # 3 control steps x 40 substeps in one process.
    assert record["control_steps_per_process"] == [3]
    assert record["physics_steps_per_s"] == pytest.approx(max(record["round_physics_steps_per_s"]), abs=0.1)


def test_evaluate_rows_count_envs_seeds_and_conditions():
    import types

    timing = types.SimpleNamespace(batch=4 * 3 * 32, compile_s=50.0, compile_cached=False, run_s=12.0,
                                   env_seconds=4 * 3 * 32 * 20.0, env_seconds_per_s=4 * 3 * 32 * 20.0 / 12.0)
    cfg = types.SimpleNamespace(ctrl_dt=1 / 30, impl="warp")
    conds = [types.SimpleNamespace(fall_rate=f) for f in (0.0, 0.0, 1 / 96, 0.5)]
    ev = types.SimpleNamespace(timing=timing, seconds=20.0, env_config=cfg, conditions=conds)
    args = bench_evaluate.build_parser().parse_args(["--n-envs", "32", "--seeds", "3"])
    row = bench_evaluate._row("alphas", "checkpoint", ev, args)
    # 384 envs x 600 control steps in 12 s; 7,680 env-seconds in 12 s.
    assert row["control_steps_per_s"] == pytest.approx(384 * 600 / 12.0)
    assert row["env_seconds_per_s"] == pytest.approx(640.0)
    assert row["conditions"] == 4 and row["batch_size"] == 384 and row["fall_rate"][2] == 0.0104


@pytest.mark.parametrize("argv, fragment", [
    (["--n-envs", "0"], "--n-envs must be a positive integer, got 0"),
    (["--seeds", "-1"], "--seeds must be a positive integer, got -1"),
    (["--seconds", "nan"], "--seconds must be a positive number of simulated seconds, got nan"),
    (["--checkpoint", "/no/such/run"], "--checkpoint '/no/such/run' does not exist"),
])
def test_evaluate_benchmark_refuses_bad_input(argv, fragment, capsys):
    with pytest.raises(SystemExit) as exc:
        bench_evaluate.main(argv)
    assert exc.value.code == 2 and fragment in capsys.readouterr().err
