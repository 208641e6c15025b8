"""Checkpoints, exact resume, transfer and the policy loader, on the cheap toy env."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import CurriculumToyEnv, ToyReachEnv

from mjx_gait import checkpoint, ppo, train
from mjx_gait import config as config_lib
from mjx_gait.env import EnvConfig

# 4 iterations of 8 envs x 16 steps; episodes of 50 steps, so some end inside every rollout.
TOY_PPO = dataclasses.replace(ppo.PRESETS["tiny"], num_timesteps=4 * 128)
# Full checkpoints (with the env state): the exact-resume tests below need them.
TOY_RUN = config_lib.RunConfig(
    env=EnvConfig(episode_length=50), ppo=TOY_PPO, checkpoint_every=2, checkpoint_env_state=True
)
COMPACT_RUN = dataclasses.replace(TOY_RUN, checkpoint_env_state=False)


def _leaves_equal(a, b) -> bool:
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(leaves_a) == len(leaves_b) and all(
        np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(x, y)
        for x, y in zip(leaves_a, leaves_b, strict=True)
    )


class _Killed(Exception):
    pass


def kill_after_3(iteration, metrics):
    """`on_iteration` that simulates a kill after iteration 3 (checkpoints every 2: iteration 3 is lost)."""
    if iteration == 3:
        raise _Killed


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same 4-iteration run twice: straight through, and killed after iteration 3 then resumed.

    With a checkpoint every 2 iterations the kill loses iteration 3, which the resume trains again.
    """
    root = tmp_path_factory.mktemp("runs")
    quiet = dict(progress=False, log=lambda _: None)
    straight = train.train_stage(TOY_RUN, root / "straight", env=ToyReachEnv(exo=False), **quiet)
    with pytest.raises(_Killed):
        train.train_stage(
            TOY_RUN, root / "killed", env=ToyReachEnv(exo=False), on_iteration=kill_after_3, **quiet
        )
    killed_steps = checkpoint.Checkpointer(root / "killed").all_steps()
    resumed = train.train_stage(TOY_RUN, root / "killed", resume=True, env=ToyReachEnv(exo=False), **quiet)
    return straight, resumed, killed_steps


def test_round_trip_restores_identical_pytree(tmp_path):
    env = ToyReachEnv(exo=True)
    init_fn, update_fn = ppo.make_ppo(env, TOY_PPO, episode_length=TOY_RUN.env.episode_length)
    # One update, so Adam's moments, the normalizer and the env state are all non-trivial.
    state, _ = update_fn(checkpoint.strong_types(init_fn(jax.random.PRNGKey(0))))
    config = config_lib.to_dict(TOY_RUN)
    saver = checkpoint.Checkpointer(tmp_path, keep=2)
    saver.save(state, config, {"note": "round trip"}, env_state=True)
    restored = saver.restore(jax.eval_shape(init_fn, jax.random.PRNGKey(1)))
    assert jax.tree.structure(restored) == jax.tree.structure(state)
    assert _leaves_equal(restored, state)
    assert int(restored.iteration) == 1 and int(restored.env_steps) == 128
    assert saver.read_json("config") == config
    metadata = saver.read_json("metadata")
    assert metadata["note"] == "round trip" and metadata["iteration"] == 1
    saver.close()
    # The run config survives JSON, nested dataclasses and tuples included.
    rebuilt = config_lib.run_config_from_dict(json.loads(json.dumps(config)))
    assert rebuilt == TOY_RUN


def test_run_config_json_round_trip_with_per_muscle_alpha():
    run = dataclasses.replace(
        TOY_RUN,
        stage="weakness",
        env=EnvConfig(alpha={"soleus_r": 0.5, "gastroc_r": 0.7}, episode_length=50),
        init_checkpoint="/somewhere/checkpoints/10",
    )
    assert config_lib.run_config_from_dict(json.loads(json.dumps(config_lib.to_dict(run)))) == run
    with pytest.raises(ValueError, match=r"unknown RunConfig field\(s\) \['colour'\]"):
        config_lib.run_config_from_dict({**config_lib.to_dict(run), "colour": "red"})


def test_killed_and_resumed_run_equals_uninterrupted_run(runs):
    straight, resumed, killed_steps = runs
    # The killed run had saved iteration 2 only (iteration 3 was lost); the resume ran 3 and 4.
    assert killed_steps == [2]
    assert resumed.iterations_run == 2 and int(resumed.state.iteration) == 4
    # Bit-identical: params, Adam state, normalizer, env state (episodes in flight) and RNG.
    assert _leaves_equal(resumed.state, straight.state)
    np.testing.assert_equal(resumed.last_metrics, straight.last_metrics)
    # The log has each iteration once: the lost iteration 3 was dropped and logged again by the resume.
    rows = checkpoint.read_progress(resumed.run_dir)
    assert [row["iteration"] for row in rows] == [1, 2, 3, 4]
    straight_rows = checkpoint.read_progress(straight.run_dir)
    for key in ("env_steps", "rollout/reward", "loss/value", "env/reward/dist"):
        assert [r[key] for r in rows] == [r[key] for r in straight_rows], key
    assert [r["env_steps"] for r in rows] == [128, 256, 384, 512]
    # Every metric of update_fn is a column, the reward terms and per-agent losses included.
    assert {"wall_time_s", "steps_per_s", "env/reward/alive", "loss/policy/human", "episode/length"} <= set(
        rows[0]
    )
    metadata = checkpoint.latest_metadata(resumed.run_dir)
    assert metadata["finished"] is True and metadata["iteration"] == 4 and metadata["env_steps"] == 512


def test_resume_rejects_another_config_naming_the_fields(runs, tmp_path):
    straight, _, _ = runs
    other = dataclasses.replace(
        TOY_RUN,
        ppo=dataclasses.replace(TOY_PPO, learning_rate=1e-3),
        env=EnvConfig(episode_length=50, target_speed=1.0),
        checkpoint_every=3,
    )
    with pytest.raises(train.RunError) as error:
        train.train_stage(other, straight.run_dir, resume=True, env=ToyReachEnv(exo=False), progress=False)
    message = str(error.value)
    assert "ppo.learning_rate: stored 0.003, requested 0.001" in message
    assert "env.target_speed: stored 1.25, requested 1.0" in message
    # Bookkeeping fields may change on a resume.
    assert "checkpoint_every" not in message


def test_milestones_are_kept_beside_the_latest_checkpoints(tmp_path):
    # 4 iterations, a checkpoint after each, 1 latest kept plus every multiple of 3.
    run = dataclasses.replace(COMPACT_RUN, checkpoint_every=1, keep_checkpoints=1, keep_every=3)
    out = train.train_stage(run, tmp_path / "run", env=ToyReachEnv(exo=False), progress=False,
                            log=lambda _: None)
    assert checkpoint._steps(out.run_dir / checkpoint.CHECKPOINTS) == [3, 4]
    # A resume may change it (bookkeeping), and a milestone must be a step that is written.
    assert config_lib.resume_differences(config_lib.to_dict(run), COMPACT_RUN) == []
    with pytest.raises(ValueError, match=r"keep_every=5; must be None or a positive multiple of "
                                         r"checkpoint_every \(2\)"):
        dataclasses.replace(COMPACT_RUN, keep_every=5)


def test_a_run_saved_before_a_field_existed_resumes_at_its_default():
    stored = config_lib.to_dict(TOY_RUN)
    del stored["env"]["max_pelvis_lag"]  # as written before that field was added
    assert config_lib.resume_differences(stored, TOY_RUN) == []
    lagged = dataclasses.replace(TOY_RUN, env=dataclasses.replace(TOY_RUN.env, max_pelvis_lag=0.5))
    assert config_lib.resume_differences(stored, lagged) == [
        "env.max_pelvis_lag: stored None, requested 0.5"
    ]


def test_existing_run_is_never_overwritten_by_mistake(runs, tmp_path):
    straight, _, _ = runs
    with pytest.raises(train.RunError, match=r"already holds a run \(stage baseline, iteration 4/4\)"):
        train.train_stage(TOY_RUN, straight.run_dir, env=ToyReachEnv(exo=False), progress=False)
    (tmp_path / "notes.txt").write_text("not a run")
    with pytest.raises(train.RunError, match="holds no mjx_gait run; refusing"):
        train.train_stage(TOY_RUN, tmp_path, overwrite=True, env=ToyReachEnv(exo=False), progress=False)
    assert (tmp_path / "notes.txt").exists()
    # Resuming a finished run with the same config does nothing.
    again = train.train_stage(TOY_RUN, straight.run_dir, resume=True, progress=False, log=lambda _: None)
    assert again.state is None and again.iterations_run == 0


def test_load_policy_is_the_deterministic_trained_policy(runs):
    straight, _, _ = runs
    env = ToyReachEnv(exo=False)
    loaded = checkpoint.load_policy(straight.run_dir, env=env)
    policy_fn, params, normalizer, env_config, ppo_config = loaded
    assert env_config == TOY_RUN.env and ppo_config == TOY_PPO
    assert _leaves_equal(params, straight.state.params) and _leaves_equal(
        normalizer, straight.state.normalizer
    )
    obs = straight.state.env_state.obs
    expected = ppo.make_policy(env, TOY_PPO)(straight.state.params, straight.state.normalizer, obs)
    action = policy_fn(obs)
    assert action.shape == (TOY_PPO.num_envs, 3)
    np.testing.assert_array_equal(action, expected)
    np.testing.assert_array_equal(policy_fn(obs), action)
    # A single (unbatched) observation works too.
    np.testing.assert_allclose(policy_fn(jax.tree.map(lambda x: x[0], obs)), action[0], atol=1e-6)
    # An env of another layout is refused with the differing shapes.
    with pytest.raises(
        checkpoint.CheckpointError, match=r"\['human'\].*stored \(16, 3\), env needs \(16, 4\)"
    ):
        checkpoint.load_policy(straight.run_dir, env=_HumanOnlyWithMoreActions())


class _HumanOnlyWithMoreActions(ToyReachEnv):
    def __init__(self):
        super().__init__(exo=False)

    @property
    def action_size(self) -> int:
        return 4

    @property
    def agent_actions(self):
        return {"human": np.arange(4)}


def test_transfer_copies_human_critic_normalizer_and_adds_fresh_exo(runs, tmp_path):
    straight, _, _ = runs
    exo_run = dataclasses.replace(
        TOY_RUN,
        stage="exo",
        env=EnvConfig(exo=True, alpha=0.5, episode_length=50),
        ppo=dataclasses.replace(TOY_PPO, num_timesteps=128),
        init_checkpoint=str(straight.run_dir),
    )
    messages = []
    env = ToyReachEnv(exo=True)
    result = train.train_stage(exo_run, tmp_path / "exo", env=env, progress=False, log=messages.append)
    assert any(
        "critic, human and the observation normalizer copied" in m and "newly initialized: exo" in m
        and "constant in the source passed through unscaled: critic" in m
        for m in messages
    ), messages
    # One iteration later the transferred networks moved from their source, so check the start instead:
    init_fn, _ = ppo.make_ppo(env, exo_run.ppo, episode_length=exo_run.env.episode_length)
    fresh = init_fn(jax.random.PRNGKey(exo_run.seed))
    source = checkpoint.restore_networks(straight.run_dir)
    started = init_fn(
        jax.random.PRNGKey(exo_run.seed),
        params={"human": source.params["human"], "critic": source.params["critic"]},
        normalizer=source.normalizer,
    )
    assert _leaves_equal(started.params["exo"], fresh.params["exo"])
    assert _leaves_equal(started.params["human"], straight.state.params["human"])
    assert int(result.state.iteration) == 1 and int(result.state.env_steps) == 128
    # The normalizer continued from stage 1's statistics (count 4 x 128 samples + 128 new).
    assert int(result.state.normalizer.count) == 5 * 128


class _WiderCritic(ToyReachEnv):
    """The exo toy env with a 9-D critic observation (one extra feature)."""

    @property
    def observation_size(self):
        return {"state": (4,), "critic": (9,)}

    def _obs(self, p):
        obs = super()._obs(p)
        return {**obs, "critic": jnp.concatenate([obs["critic"], p[:1]])}


def test_transfer_with_another_critic_input_size_is_a_clear_error(runs, tmp_path):
    straight, _, _ = runs
    exo_run = dataclasses.replace(
        TOY_RUN,
        stage="exo",
        env=EnvConfig(exo=True, alpha=0.5, episode_length=50),
        init_checkpoint=str(straight.run_dir),
    )
    with pytest.raises(
        train.RunError, match=r"--init-checkpoint .*'critic'.*shape \(8, 16\), expected \(9, 16\)"
    ):
        train.train_stage(
            exo_run, tmp_path / "exo", env=_WiderCritic(exo=True), progress=False, log=lambda _: None
        )
    relu = dataclasses.replace(TOY_PPO.network, activation="relu")
    built_differently = dataclasses.replace(exo_run, ppo=dataclasses.replace(TOY_PPO, network=relu))
    with pytest.raises(train.RunError, match=r"ppo.network.activation: stored 'tanh', this run 'relu'"):
        train.train_stage(
            built_differently,
            tmp_path / "relu",
            env=ToyReachEnv(exo=True),
            progress=False,
            log=lambda _: None,
        )


def test_resolve_checkpoint(runs, tmp_path):
    straight, _, _ = runs
    checkpoints = straight.run_dir / checkpoint.CHECKPOINTS
    assert checkpoint.resolve_checkpoint(straight.run_dir) == (checkpoints, 4)
    assert checkpoint.resolve_checkpoint(checkpoints) == (checkpoints, 4)
    assert checkpoint.resolve_checkpoint(checkpoints / "2") == (checkpoints, 2)
    with pytest.raises(checkpoint.CheckpointError, match="does not exist"):
        checkpoint.resolve_checkpoint(tmp_path / "nowhere")
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint in"):
        checkpoint.resolve_checkpoint(tmp_path)
    # A save killed midway leaves a temporary folder, which is not a checkpoint.
    partial = tmp_path / "run" / checkpoint.CHECKPOINTS
    partial.mkdir(parents=True)
    (partial / "6.orbax-checkpoint-tmp-1234").mkdir()
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint in"):
        checkpoint.resolve_checkpoint(tmp_path / "run")


def _one_update_state(exo: bool = True):
    env = ToyReachEnv(exo=exo)
    init_fn, update_fn = ppo.make_ppo(env, TOY_PPO, episode_length=TOY_RUN.env.episode_length)
    state, _ = update_fn(checkpoint.strong_types(init_fn(jax.random.PRNGKey(0))))
    return init_fn, state


def _files(step_dir):
    return {p.relative_to(step_dir): p.stat().st_size for p in step_dir.rglob("*") if p.is_file()}


def test_compact_checkpoint_round_trip_leaves_out_the_env_state(tmp_path):
    init_fn, state = _one_update_state()
    full = checkpoint.Checkpointer(tmp_path / "full")
    full.save(state, config_lib.to_dict(TOY_RUN), {}, env_state=True)
    compact = checkpoint.Checkpointer(tmp_path / "compact")
    compact.save(state, config_lib.to_dict(COMPACT_RUN), {}, env_state=False)
    restored = compact.restore(jax.eval_shape(init_fn, jax.random.PRNGKey(1)))
    assert restored.env_state is None
    for name in ("params", "opt_state", "normalizer", "rng", "iteration", "env_steps"):
        assert _leaves_equal(getattr(restored, name), getattr(state, name)), name
    assert compact.read_json("metadata")["env_state"] is False
    assert sorted(compact.read_json("metadata")["checksums"]) == ["loop", "normalizer", "opt_state", "params"]
    compact_files = _files(tmp_path / "compact" / "checkpoints" / "1")
    full_files = _files(tmp_path / "full" / "checkpoints" / "1")
    assert not any(str(p).startswith("env_state") for p in compact_files)
    assert any(str(p).startswith("env_state") for p in full_files)
    # The networks of a compact checkpoint are what transfer and evaluation read.
    networks = checkpoint.restore_networks(tmp_path / "compact")
    assert _leaves_equal(networks.params, state.params)
    compact.close()
    full.close()


def test_the_kl_adapted_learning_rate_survives_a_checkpoint_and_older_ones_get_the_configured(tmp_path):
    init_fn, state = _one_update_state()
    state = state.replace(learning_rate=jnp.asarray(1.234e-4, jnp.float32))
    saver = checkpoint.Checkpointer(tmp_path)
    saver.save(state, config_lib.to_dict(COMPACT_RUN), {}, env_state=False)
    template = jax.eval_shape(init_fn, jax.random.PRNGKey(1))
    assert saver.restore(template).learning_rate == np.float32(1.234e-4)
    # A checkpoint written before the rate was saved: the run's configured one.
    (meta_file,) = (tmp_path / "checkpoints" / "1" / "metadata").glob("*metadata*")
    meta = json.loads(meta_file.read_text())
    del meta["learning_rate"]
    meta_file.write_text(json.dumps(meta))
    saver.close()
    restored = checkpoint.Checkpointer(tmp_path).restore(template)
    assert restored.learning_rate == np.float32(TOY_PPO.learning_rate)


def test_one_rate_per_parameter_group_survives_a_checkpoint_and_another_shape_is_refused(tmp_path):
    # ppo.kl_per_agent: a rate for each actor and the critic (ppo.rate_groups).
    init_fn, state = _one_update_state()
    rates = jnp.asarray([1e-4, 2.5e-3, 3e-5], jnp.float32)
    saver = checkpoint.Checkpointer(tmp_path)
    saver.save(state.replace(learning_rate=rates), config_lib.to_dict(COMPACT_RUN), {}, env_state=False)
    template = jax.eval_shape(init_fn, jax.random.PRNGKey(1))
    per_group = template.replace(learning_rate=jax.ShapeDtypeStruct((3,), jnp.float32))
    np.testing.assert_array_equal(saver.restore(per_group).learning_rate, rates)
    with pytest.raises(checkpoint.CheckpointError,
                       match=r"its learning rate .* has shape \(3,\), this run's \(\)"):
        saver.restore(template)
    saver.close()


def test_resume_from_compact_checkpoint_continues_counters_and_curve(tmp_path):
    quiet = dict(progress=False, log=lambda _: None)
    straight = train.train_stage(COMPACT_RUN, tmp_path / "straight", env=ToyReachEnv(exo=False), **quiet)
    with pytest.raises(_Killed):
        train.train_stage(COMPACT_RUN, tmp_path / "killed", env=ToyReachEnv(exo=False),
                          on_iteration=kill_after_3, **quiet)
    messages = []
    resumed = train.train_stage(COMPACT_RUN, tmp_path / "killed", resume=True, env=ToyReachEnv(exo=False),
                                progress=False, log=messages.append)
    assert any("compact checkpoint: every env restarts from a fresh reset" in m for m in messages), messages
    assert resumed.iterations_run == 2 and int(resumed.state.iteration) == 4
    assert int(resumed.state.env_steps) == 512
    rows = checkpoint.read_progress(resumed.run_dir)
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert [r["env_steps"] for r in rows] == [128, 256, 384, 512]
    straight_rows = checkpoint.read_progress(straight.run_dir)
    # Up to the restored checkpoint (iteration 2) the curve is the uninterrupted one ...
    assert [r["rollout/reward"] for r in rows[:2]] == [r["rollout/reward"] for r in straight_rows[:2]]
    # ... after it the envs started from fresh resets: same networks, other episodes, so other numbers.
    assert rows[2]["rollout/reward"] != straight_rows[2]["rollout/reward"]
    assert not _leaves_equal(resumed.state.params, straight.state.params)
    # The Adam state and normalizer were carried over: the normalizer saw all 4 rollouts.
    assert int(resumed.state.normalizer.count) == 4 * 128


def test_progress_log_widens_for_a_metric_that_a_resumed_run_adds(tmp_path):
    path = tmp_path / "progress.csv"
    log = checkpoint.ProgressLog(path)
    for i in (1, 2):
        log.write({"iteration": i, "env_steps": 10 * i, "a": 0.5 * i})
    resumed = checkpoint.ProgressLog(path, from_iteration=2)
    resumed.write({"iteration": 3, "env_steps": 30, "a": 1.5, "new": 7.0})
    resumed.write({"iteration": 4, "env_steps": 40, "new": 8.0})
    rows = checkpoint.read_progress(path)
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert [r["a"] for r in rows][:3] == [0.5, 1.0, 1.5] and math.isnan(rows[3]["a"])
    assert math.isnan(rows[0]["new"]) and math.isnan(rows[1]["new"]) and rows[2]["new"] == 7.0
    assert rows[3]["new"] == 8.0


def test_compact_resume_carries_an_adaptive_curriculum_on(tmp_path):
    quiet = dict(progress=False, log=lambda _: None)
    with pytest.raises(_Killed):
        train.train_stage(COMPACT_RUN, tmp_path / "run", env=CurriculumToyEnv(exo=False),
                          on_iteration=kill_after_3, **quiet)
    rows = checkpoint.read_progress(tmp_path / "run")
    after_2 = rows[0]["rollout/termination_rate"] + rows[1]["rollout/termination_rate"] + 0.256
    # The checkpoint of iteration 2 records where the curriculum stood; its fresh resets hold 0 ...
    recorded = checkpoint.Checkpointer(tmp_path / "run").read_json("metadata")["schedule"]
    assert recorded == {"stage": pytest.approx(after_2, rel=1e-6)}
    train.train_stage(COMPACT_RUN, tmp_path / "run", resume=True, env=CurriculumToyEnv(exo=False),
                      **quiet)
    # ... and the resumed rollouts go on from it.
    rows = checkpoint.read_progress(tmp_path / "run")
    assert len(rows) == 4
    stage = 0.0
    for row in rows:
        assert row["env/stage"] == pytest.approx(stage, rel=1e-5, abs=1e-7)
        assert row["schedule/stage"] == pytest.approx(stage, rel=1e-5, abs=1e-7)
        stage += 0.128 + row["rollout/termination_rate"]  # 128 env steps an iteration
    with pytest.raises(ValueError, match=r"curriculum value 'lesson' that this env does not hold"):
        ppo.with_schedule(_one_update_state()[1].env_state, {"lesson": 1.0})
    # Vmapped members (train_batched) record and get back one value each.
    env = CurriculumToyEnv(exo=False)
    one = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    members = ppo.with_schedule(jax.tree.map(lambda *x: jnp.stack(x), one, one), {"stage": [1.0, 2.0]})
    np.testing.assert_array_equal(np.asarray(members.info["stage"]), [[1.0] * 3, [2.0] * 3])
    assert ppo.schedule_values(env, members, members=2) == {"stage": [1.0, 2.0]}
    assert ppo.schedule_values(env, one) == {"stage": 0.0}


def _flip_bytes(path, count=200):
    data = bytearray(path.read_bytes())
    for i in range(min(count, len(data))):
        data[len(data) // 2 - count // 2 + i] ^= 0xFF
    path.write_bytes(bytes(data))


def test_flipped_bytes_in_a_checkpoint_are_refused_naming_the_item(tmp_path):
    init_fn, state = _one_update_state()
    saver = checkpoint.Checkpointer(tmp_path)
    saver.save(state, config_lib.to_dict(COMPACT_RUN), {}, env_state=False)
    step_dir = tmp_path / "checkpoints" / "1"
    # Every data file of the params item (orbax keeps copies in more than one folder): flipped bytes
    # change stored weights or break a file's encoding; either way no restore may go through silently.
    targets = [p for p in (step_dir / "params").rglob("*") if p.is_file() and p.parent.name == "d"]
    assert targets
    for target in targets:
        _flip_bytes(target)
    with pytest.raises(checkpoint.CheckpointError, match=r"checkpoints/1'.*damaged"):
        saver.restore(jax.eval_shape(init_fn, jax.random.PRNGKey(1)))
    with pytest.raises(checkpoint.CheckpointError, match=r"checkpoints/1'"):
        checkpoint.restore_networks(tmp_path)
    saver.close()


def test_checksum_detects_a_changed_value_and_ignores_the_container_type():
    tree = {"a": np.arange(4, dtype=np.float32), "b": {"c": np.ones((2, 2))}}
    changed = {"a": np.arange(4, dtype=np.float32), "b": {"c": np.ones((2, 2)) * (1 + 1e-15)}}
    assert checkpoint.checksum(tree) == checkpoint.checksum({"b": {"c": np.ones((2, 2))},
                                                             "a": np.arange(4, dtype=np.float32)})
    assert checkpoint.checksum(tree) != checkpoint.checksum(changed)
    assert checkpoint.checksum(tree) != checkpoint.checksum({**tree, "a": tree["a"].astype(np.float64)})
    _, state = _one_update_state()
    as_dict = {"mean": state.normalizer.mean, "std": state.normalizer.std,
               "count": {"hi": state.normalizer.count.hi, "lo": state.normalizer.count.lo},
               "summed_variance": state.normalizer.summed_variance, "std_eps": state.normalizer.std_eps}
    assert checkpoint.checksum(state.normalizer) == checkpoint.checksum(as_dict)
    with pytest.raises(checkpoint.CheckpointError, match=r"'/x'.*item 'params' does not match"):
        checkpoint.verify_checksums({"params": tree}, {"checksums": {"params": "0" * 64}}, "/x")


def test_garbled_checkpoint_metadata_is_a_clear_error(tmp_path, capsys):
    init_fn, state = _one_update_state(exo=False)
    saver = checkpoint.Checkpointer(tmp_path)
    saver.save(state, config_lib.to_dict(COMPACT_RUN), {"env_steps": 128}, env_state=False)
    saver.close()
    metadata = next((tmp_path / "checkpoints" / "1" / "metadata").rglob("metadata"))
    metadata.write_text('{"iteration": 1, "env_ste')
    with pytest.raises(checkpoint.CheckpointError, match=r"checkpoints/1'.* is damaged: its 'metadata'"):
        checkpoint.latest_metadata(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        train.main(["--steps", "256", "--no-progress", "--output-dir", str(tmp_path)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "is damaged: its 'metadata'" in err and "Traceback" not in err


def test_truncated_checkpoint_file_is_reported_as_damaged(tmp_path):
    init_fn, state = _one_update_state()
    saver = checkpoint.Checkpointer(tmp_path)
    saver.save(state, config_lib.to_dict(COMPACT_RUN), {}, env_state=False)
    step_dir = tmp_path / "checkpoints" / "1"
    for target in (p for p in (step_dir / "params").rglob("*") if p.is_file() and p.parent.name == "d"):
        target.write_bytes(target.read_bytes()[: target.stat().st_size // 3])
    for restore in (lambda: saver.restore(jax.eval_shape(init_fn, jax.random.PRNGKey(1))),
                    lambda: checkpoint.restore_networks(tmp_path)):
        with pytest.raises(checkpoint.CheckpointError) as error:
            restore()
        assert "checkpoints/1' is damaged" in str(error.value)
        assert "another version" not in str(error.value)
    saver.close()


_QUIET_SCRIPT = """
import json, logging, sys
from pathlib import Path

import absl.logging  # noqa: F401  (the absl logger as orbax logs to it)

absl_logger = logging.getLogger("absl")
before = [type(f).__name__ for f in absl_logger.filters]
from mjx_gait import checkpoint  # noqa: E402
after_import = [type(f).__name__ for f in absl_logger.filters]


class Kept(logging.Handler):
    def __init__(self):
        super().__init__()
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def read_only_messages():
    return [m for m in kept.messages if "read only" in m or "read_only" in m]


kept = Kept()
absl_logger.addHandler(kept)
root = Path(sys.argv[1])
# What the filter hides: orbax's warnings on a read-only manager, not yet quiet after the import.
(root / "probe").mkdir()
checkpoint.ocp.CheckpointManager(root / "probe", options=checkpoint.ocp.CheckpointManagerOptions(
    read_only=True)).close()
probe = read_only_messages()
kept.messages.clear()

sys.path.insert(0, sys.argv[2])
import jax  # noqa: E402
from toy_env import ToyReachEnv  # noqa: E402
from mjx_gait import config as config_lib, ppo  # noqa: E402

run = config_lib.RunConfig(ppo=ppo.PRESETS["tiny"])
init_fn, _ = ppo.make_ppo(ToyReachEnv(exo=False), run.ppo, episode_length=50)
saver = checkpoint.Checkpointer(root / "run")
saver.save(checkpoint.strong_types(init_fn(jax.random.PRNGKey(0))), config_lib.to_dict(run), {})
saver.close()
loaded = [checkpoint.restore_networks(root / "run").metadata["iteration"] for _ in range(2)]
print(json.dumps(dict(before=before, after_import=after_import, probe=probe, during=read_only_messages(),
                      after_load=[type(f).__name__ for f in absl_logger.filters], loaded=loaded)))
"""


def test_import_leaves_logging_alone_and_loads_stay_quiet(tmp_path):
    # In a fresh interpreter: importing mjx_gait.checkpoint adds no logging filter; its first checkpoint
    # manager adds one (once, however many follow), which hides orbax's read-only warnings on every load.
    # Run from the repository root: `python -c` imports the mjx_gait found there first.
    tests_dir = Path(__file__).parent
    proc = subprocess.run([sys.executable, "-c", _QUIET_SCRIPT, str(tmp_path), str(tests_dir)],
                          cwd=tests_dir.parent, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["after_import"] == out["before"]
    assert "_QuietReadOnly" not in out["before"]
    assert any(m.startswith("CheckpointManagerOptions.read_only=True") for m in out["probe"]), out["probe"]
    assert any("is read only" in m for m in out["probe"]), out["probe"]
    assert out["during"] == []
    assert out["after_load"] == out["before"] + ["_QuietReadOnly"]
    assert out["loaded"] == [0, 0]
