"""A tiny PPO run on the gait env (CPU): the mean reward goes up, and a resumed run continues it exactly.

The random initial policy (every muscle excitation ~ N(0, 1), clipped) falls in about 0.6 s. Measured
with fixed policies on 16 envs over 36 steps: reward per step 0.0153 for that policy, 0.0169 for the
constant mean action (ctrl 0.5) and 0.0176 for ctrl 0.25; so lowering the exploration noise and the
mean excitation, which PPO finds first, is worth about +10% reward per step.
"""

import dataclasses
import shutil

import jax
import numpy as np
import pytest

from mjx_gait import checkpoint, ppo, train
from mjx_gait.config import RunConfig
from mjx_gait.env import EnvConfig

ITERATIONS = 24
RESUME_FROM = 20
GAIT_PPO = dataclasses.replace(
    ppo.PRESETS["tiny"],
    num_envs=16,
    unroll_length=16,
    minibatch_size=128,
    num_epochs=10,
    learning_rate=3e-3,
    gamma=0.95,
    gae_lambda=0.8,
    clip_epsilon=0.2,
    num_timesteps=ITERATIONS * 16 * 16,
)
RUN = RunConfig(env=EnvConfig(episode_length=50), ppo=GAIT_PPO, checkpoint_every=RESUME_FROM, keep_checkpoints=10)


@pytest.fixture(scope="module")
def gait_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("gait") / "baseline"
    result = train.train_stage(RUN, run_dir, progress=False)
    print(
        f"gait env, {GAIT_PPO.num_envs} envs: init {result.init_s:.1f} s, compile {result.compile_s:.1f} s, "
        f"{result.env_steps_per_s:.1f} env steps/s over {result.iterations_run} iterations"
    )
    return result


def _mean(rows, key, sl):
    return float(np.nanmean([row[key] for row in rows[sl]]))


def test_reward_goes_up(gait_run):
    rows = checkpoint.read_progress(gait_run.run_dir)
    assert [int(r["iteration"]) for r in rows] == list(range(1, ITERATIONS + 1))
    # Iteration 1 starts every env on the reference, its reward per step is biased high (and only short
    # episodes end in it), so the early window is iterations 2-4.
    early, late = slice(1, 4), slice(-4, None)
    for key in ("rollout/reward", "episode/return", "episode/length", "action_std/human"):
        print(f"{key}: iterations 2-4 {_mean(rows, key, early):.4f}, last 4 {_mean(rows, key, late):.4f}")
    assert _mean(rows, "rollout/reward", late) > 1.05 * _mean(rows, "rollout/reward", early)
    assert _mean(rows, "action_std/human", late) < _mean(rows, "action_std/human", early)
    # Every reward term is logged.
    assert {"env/reward/qpos", "env/reward/qvel", "env/reward/ee", "env/reward/delta_a"} <= set(rows[0])


def test_resume_on_gait_env_is_exact(gait_run, tmp_path):
    # Resume a copy of the run from its checkpoint at RESUME_FROM, as if killed just after it.
    copy = tmp_path / "resumed"
    shutil.copytree(gait_run.run_dir, copy)
    shutil.rmtree(copy / checkpoint.CHECKPOINTS / str(ITERATIONS))
    resumed = train.train_stage(RUN, copy, resume=True, progress=False)
    assert resumed.iterations_run == ITERATIONS - RESUME_FROM
    for name in ("params", "opt_state", "normalizer", "env_state", "rng"):
        a, b = getattr(resumed.state, name), getattr(gait_run.state, name)
        assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)), name
    rows, original = checkpoint.read_progress(copy), checkpoint.read_progress(gait_run.run_dir)
    assert [r["rollout/reward"] for r in rows] == [r["rollout/reward"] for r in original]
