"""A tiny PPO run on the gait env (CPU): human + exo at alpha 0.5 learn, and a resumed run continues exactly.

What a few thousand env steps can show. The random initial policy (excitations ~ N(0, 1), clipped) falls
in about 0.6 s. Fixed policies on 16 envs over 36 steps (exo env, alpha 0.5) give episode returns of
0.28 (random human and exo), 0.20 (exo at full plantarflexion torque), 0.33 (exo off); the reward does
rise with training, but slowly: the GPU preset gains +7% episode return in 2e6 env steps
(benchmarks/results/h100_2026-12-13_gpu_preset_curve.jsonl), while its reward per step falls (longer
episodes reach the worse-tracked steps). In this test's 5120 steps the return moves less than its
iteration-to-iteration noise (about +-0.02 of 0.28), so it is not asserted. What does change robustly:
the critic fits the returns (value loss / 100, explained variance from < 0 to ~0.5), and the 1-D exo
actor, whose clipped ratio lets it move fast, cuts its exploration noise (std 1.0 -> 0.66), which
avoids the full-torque excursions that end episodes early.
"""

import dataclasses
import faulthandler
import shutil

import jax
import numpy as np
import pytest

from mjx_gait import checkpoint, ppo, train
from mjx_gait.config import RunConfig
from mjx_gait.env import EnvConfig

ITERATIONS = 20
RESUME_FROM = 16
GAIT_PPO = dataclasses.replace(
    ppo.PRESETS["tiny"],
    num_envs=16,
    unroll_length=16,
    minibatch_size=128,
    num_epochs=10,
    learning_rate=3e-3,
    clip_epsilon=0.2,
    num_timesteps=ITERATIONS * 16 * 16,
)
RUN = RunConfig(
    stage="exo",
    env=EnvConfig(exo=True, alpha=0.5, episode_length=50),
    ppo=GAIT_PPO,
    checkpoint_every=RESUME_FROM,
    keep_checkpoints=5,
    checkpoint_env_state=True,  # the exact-resume test below needs the env state
)
# A wedged XLA:CPU (issue 18: jaxlib 0.10's LAPACK pool deadlock, now avoided on import) must end the
# session with a traceback rather than hang CI.
WATCHDOG_S = 1800


@pytest.fixture(scope="module")
def gait_run(tmp_path_factory):
    # Lowered from empty tracing caches, as in a fresh process: the resumed run below lowers to the same
    # program and finds it in the persistent compilation cache (see `_as_in_a_fresh_process`).
    _as_in_a_fresh_process()
    faulthandler.dump_traceback_later(WATCHDOG_S, exit=True)
    try:
        result = train.train_stage(RUN, tmp_path_factory.mktemp("gait") / "exo", progress=False)
    finally:
        faulthandler.cancel_dump_traceback_later()
    print(
        f"gait env, {GAIT_PPO.num_envs} envs: init {result.init_s:.1f} s, compile {result.compile_s:.1f} s, "
        f"{result.env_steps_per_s:.1f} env steps/s over {result.iterations_run} iterations"
    )
    return result


def _as_in_a_fresh_process() -> None:
    """Empty JAX's tracing caches. A program traced after others in one process can lower to other text
    (jax reuses the jaxprs of small jitted helpers it traced before, which changes how many functions the
    module holds and so their numbering), hence another persistent-cache key; a resume after a kill is a
    fresh process, whose key is the original run's."""
    jax.clear_caches()


def _mean(rows, key, window: slice) -> float:
    return float(np.mean([row[key] for row in rows[window]]))


def test_human_and_exo_learn_on_the_gait_env(gait_run):
    rows = checkpoint.read_progress(gait_run.run_dir)
    assert [int(r["iteration"]) for r in rows] == list(range(1, ITERATIONS + 1))
    assert [int(r["env_steps"]) for r in rows] == [256 * i for i in range(1, ITERATIONS + 1)]
    first, early, late = slice(0, 2), slice(0, 3), slice(-4, None)
    for key in (
        "episode/return",
        "loss/value",
        "value/explained_variance",
        "action_std/exo",
        "action_std/human",
    ):
        print(f"{key}: first 3 iterations {_mean(rows, key, early):.4f}, last 4 {_mean(rows, key, late):.4f}")
    # Measured: value loss 0.29 -> 0.002, explained variance -0.93 -> 0.47, exo std 1.0 -> 0.66,
    # human std 0.997 -> 0.979 (26-D: the clip keeps each step small).
    assert _mean(rows, "loss/value", late) < _mean(rows, "loss/value", first) / 10
    assert _mean(rows, "value/explained_variance", early) < 0
    assert _mean(rows, "value/explained_variance", late) > 0.2
    assert rows[-1]["action_std/exo"] < 0.85
    assert _mean(rows, "action_std/human", late) < _mean(rows, "action_std/human", early)
    # Both agents trained on one advantage; every reward term, the exo torque and the knee stop are logged.
    assert {"loss/policy/human", "loss/policy/exo", "approx_kl/exo", "env/exo_torque"} <= set(rows[0])
    logged = {"env/reward/qpos", "env/reward/qvel", "env/reward/ee", "env/reward/delta_a", "env/knee_stop"}
    assert logged <= set(rows[0])
    assert all(0 <= row["env/knee_stop"] <= 1 for row in rows)
    assert all(row["env/nan"] == 0 for row in rows)
    assert all(-100 < row["env/exo_torque"] < 0 for row in rows)  # plantarflexion only, N·m


def test_resume_on_the_gait_env_is_exact(gait_run, tmp_path):
    # A copy of the run, as if killed after the checkpoint at RESUME_FROM: the last ones are lost.
    copy = tmp_path / "resumed"
    shutil.copytree(gait_run.run_dir, copy)
    shutil.rmtree(copy / checkpoint.CHECKPOINTS / str(ITERATIONS))
    _as_in_a_fresh_process()  # the training iteration comes from the compilation cache, as after a kill
    faulthandler.dump_traceback_later(WATCHDOG_S, exit=True)
    try:
        resumed = train.train_stage(RUN, copy, resume=True, progress=False)
    finally:
        faulthandler.cancel_dump_traceback_later()
    assert resumed.iterations_run == ITERATIONS - RESUME_FROM
    # Bit-identical: the mjx.Data of every env in flight and the RNG were restored.
    for name in ("params", "opt_state", "normalizer", "env_state", "rng", "env_steps"):
        a, b = getattr(resumed.state, name), getattr(gait_run.state, name)
        assert all(
            np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
        ), name
    rows, original = checkpoint.read_progress(copy), checkpoint.read_progress(gait_run.run_dir)
    assert [r["iteration"] for r in rows] == [r["iteration"] for r in original]
    assert [r["loss/value"] for r in rows] == [r["loss/value"] for r in original]
