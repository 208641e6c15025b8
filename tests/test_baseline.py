"""The committed runs (trained on a GPU) load on the CPU: the walking baseline (results/baseline), the
checkpoint every committed fine-tune starts from (results/baseline_311) and the runs between them."""

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_gait import checkpoint, ppo
from mjx_gait import config as config_lib

RESULTS = Path(__file__).resolve().parents[1] / "results"
# Checkpoint 311, results/baseline until 2026-12-24: the root of every committed fine-tune (results/NOTES.md).
BASELINE = RESULTS / "baseline_311"
PRETRAIN = RESULTS / "baseline_paper_rules"  # its initialization (the paper's termination rules)


@pytest.mark.skipif(not BASELINE.is_dir(), reason="no committed baseline")
def test_committed_baseline_restores_on_this_host_and_acts(quick_compile):
    from mjx_gait.env import GaitEnv

    stored = checkpoint.restore_networks(BASELINE)  # verifies the stored checksums
    run = stored.run_config
    # Stored in the layout before issue 15 (tests/test_config.py): read into today's with the same values.
    assert run == config_lib.run_config_from_dict(json.loads((BASELINE / "run_config.json").read_text()))
    assert run.env.episode_length == 1000 and run.ppo.network.log_std_init == -1.0
    assert run.stage == "baseline" and run.env.alpha_value == 1.0 and not run.env.exo
    assert not run.checkpoint_env_state  # compact: it travels and fits in git
    assert stored.metadata["env_state"] is False
    rows = checkpoint.read_progress(BASELINE)
    # The log and the checkpoint agree: the curve ends at the checkpointed iteration.
    assert rows[-1]["iteration"] == stored.metadata["iteration"]
    assert rows[-1]["env_steps"] == stored.metadata["env_steps"]
    total = sum(p.stat().st_size for p in (BASELINE / "checkpoints").rglob("*") if p.is_file())
    assert total < 5 * 2**20
    env = GaitEnv(dataclasses.replace(run.env, impl="jax"))  # trained with warp on a GPU
    loaded = checkpoint.load_policy(BASELINE, env=env)
    obs = jax.jit(env.reset, compiler_options=quick_compile)(jax.random.PRNGKey(0)).obs  # conftest.py
    action = np.asarray(loaded.policy_fn(obs))
    assert action.shape == (env.action_size,) and np.all(np.abs(action) <= 1.0)
    # Trained, not fresh: its actions differ from those of the same networks at their initialization.
    fresh = ppo.make_networks(env, run.ppo).init(jax.random.PRNGKey(run.seed))
    fresh_action = np.asarray(ppo.make_policy(env, run.ppo)(fresh, stored.normalizer, obs))
    assert np.abs(action - fresh_action).max() > 0.1
    # The deviation it was trained under: episodes end 0.5 m off a 1.25 m/s pace (results/NOTES.md).
    assert run.env.max_pelvis_lag == 0.5


@pytest.mark.skipif(not PRETRAIN.is_dir(), reason="no committed pretraining run")
def test_the_baselines_initialization_restores_and_is_where_it_started():
    pretrain = checkpoint.restore_networks(PRETRAIN)  # verifies the stored checksums
    assert pretrain.run_config.env.max_pelvis_lag is None  # saved before the field existed: the default
    baseline = checkpoint.restore_networks(BASELINE)
    assert baseline.run_config.init_checkpoint.endswith(f"checkpoints/{pretrain.metadata['iteration']}")
    assert checkpoint.read_progress(PRETRAIN)[-1]["env_steps"] == pretrain.metadata["env_steps"]


ANYADAPT = RESULTS / "curriculum" / "anyadapt"  # the baseline, continued under the per-joint curriculum
# (results/NOTES.md): one level down, so that results/ as a study still finds the baseline as its alpha 1


# Its checkpoint 260, the curriculum's best evaluated one (0.80 rad; results/NOTES.md, 2026-12-21).
ANYADAPT_260 = RESULTS / "curriculum" / "anyadapt_260"


def _gaps_variant(name):
    return json.loads((RESULTS.parent / "benchmarks" / "sweeps" / "gaps.json").read_text())[name]


def _run_config(argv):
    from mjx_gait import _cli, train

    args = _cli.train_parser().parse_args(argv)
    return train._make_run_config(args, train._ppo_config(args, train.CLI_DEFAULT_STEPS.get(args.preset)),
                                  "baseline", 1.0, False, args.init_checkpoint)


def _resume_differences(variant, run_dir):
    """What a resume of run_dir with gaps.json's command line would refuse (it must build the stored
    config, or the GPU period's resume fails after the install); impl: the GPU machine's default (warp)."""
    requested = _run_config([*_gaps_variant(variant), "--impl", "warp", "--output-dir", "unused", "--resume"])
    return config_lib.resume_differences(json.loads((run_dir / "run_config.json").read_text()), requested)


# The baseline under the mirror-symmetry loss, the best evaluated policy (results/NOTES.md, 2026-12-21).
MIRROR = RESULTS / "curriculum" / "mirror003"


@pytest.mark.skipif(not MIRROR.is_dir(), reason="no committed mirror run")
def test_the_committed_mirror_run_restores_and_its_sweep_variant_resumes_it():
    stored = checkpoint.restore_networks(MIRROR)  # verifies the stored checksums
    run = stored.run_config
    baseline = checkpoint.restore_networks(BASELINE)
    assert run.init_checkpoint.endswith(f"baseline/checkpoints/{baseline.metadata['iteration']}")
    assert run.ppo.mirror_coef == 0.03 and run.ppo.desired_kl == 0.01 and run.env.termination == "rms"
    rows = checkpoint.read_progress(MIRROR)
    assert rows[-1]["iteration"] == stored.metadata["iteration"]
    assert rows[-1]["env_steps"] == stored.metadata["env_steps"]
    assert "loss/mirror/human" in rows[-1]
    # The loss did its work: the mirror term fell to under a fifth of where it started.
    assert rows[-1]["loss/mirror/human"] < 0.2 * rows[0]["loss/mirror/human"]
    total = sum(p.stat().st_size for p in (MIRROR / "checkpoints").rglob("*") if p.is_file())
    assert total < 5 * 2**20
    assert _resume_differences("mirror003", MIRROR) == []


# The mirror run under the per-joint curriculum (gaps.json's `mirroradapt`; results/NOTES.md, 2026-12-24).
MIRRORADAPT = RESULTS / "curriculum" / "mirroradapt"
# Its checkpoint 200, the best of its kept milestones (results/curriculum/mirroradapt_trajectory/).
MIRRORADAPT_200 = RESULTS / "curriculum" / "mirroradapt_200"
# The walking baseline: its checkpoint 1000, which meets issue 12's bar (tests/test_trajectory.py).
WALKING = RESULTS / "baseline"


@pytest.mark.parametrize("run_dir,source,variant,below", [
    (ANYADAPT, BASELINE, "anyadapt", 1.2), (ANYADAPT_260, BASELINE, "anyadapt", 1.2),
    (MIRRORADAPT, MIRROR, "mirroradapt", 1.0), (MIRRORADAPT_200, MIRROR, "mirroradapt", 1.0),
    (WALKING, MIRROR, "mirroradapt", 0.61),
], ids=["anyadapt", "anyadapt_260", "mirroradapt", "mirroradapt_200", "baseline"])
def test_the_committed_curriculum_runs_restore_and_their_sweep_variants_resume_them(run_dir, source, variant,
                                                                                     below):
    if not run_dir.is_dir():
        pytest.skip("no committed curriculum run")
    stored = checkpoint.restore_networks(run_dir)  # verifies the stored checksums
    start = checkpoint.restore_networks(source)
    init = stored.run_config.init_checkpoint
    # The sweep machine's copy of source (README: /tmp/init/baseline is baseline_311).
    name = "baseline" if source == BASELINE else source.name
    assert init.endswith(f"{name}/checkpoints/{start.metadata['iteration']}")
    assert stored.run_config.env.termination == "any" and stored.run_config.env.max_joint_error == 0.6
    rows = checkpoint.read_progress(run_dir)
    assert rows[-1]["iteration"] == stored.metadata["iteration"]
    assert rows[-1]["env_steps"] == stored.metadata["env_steps"]
    # Where the adaptive curriculum stood, so that a compact resume goes on from there (not from 1.2).
    tolerance = stored.metadata["schedule"]["max_joint_error"]
    assert 0.6 <= tolerance < below
    assert abs(rows[-1]["schedule/max_joint_error"] - tolerance) < 0.02  # the last rollout's, one step before
    total = sum(p.stat().st_size for p in (run_dir / "checkpoints").rglob("*") if p.is_file())
    assert total < 5 * 2**20
    if variant == "mirroradapt":
        assert stored.run_config.ppo.mirror_coef == 0.03
        assert rows[0]["schedule/max_joint_error"] == pytest.approx(1.2)  # tightened from its start
    # The next GPU period resumes it with gaps.json's variant (the folder copied to /tmp/sweep/<variant>;
    # scripts/device_sweep.sh adds --resume).
    assert _resume_differences(variant, run_dir) == []


@pytest.mark.skipif(not (WALKING.is_dir() and MIRRORADAPT.is_dir()), reason="no committed walking baseline")
def test_the_walking_baseline_is_the_curriculum_runs_checkpoint_1000_with_its_evaluation_and_video(
    quick_compile,
):
    from mjx_gait.env import GaitEnv

    stored = checkpoint.restore_networks(WALKING)
    assert (stored.metadata["iteration"], stored.metadata["env_steps"]) == (1000, 1000 * 4096 * 16)
    assert stored.run_config == checkpoint.restore_networks(MIRRORADAPT).run_config
    assert stored.run_config.stage == "baseline" and stored.run_config.env.alpha_value == 1.0
    # Its curve is the run's, cut at the checkpoint (the run went on to 1155).
    run_lines = (MIRRORADAPT / "progress.csv").read_text().splitlines()  # text: the first rows hold NaNs
    assert (WALKING / "progress.csv").read_text().splitlines() == run_lines[:1001] and len(run_lines) > 1001
    assert stored.metadata["schedule"]["max_joint_error"] == pytest.approx(0.6)  # at the floor from 584
    # It acts on the CPU (trained with warp on a GPU), and not as the run's later checkpoint does.
    env = GaitEnv(dataclasses.replace(stored.run_config.env, impl="jax"))
    obs = jax.jit(env.reset, compiler_options=quick_compile)(jax.random.PRNGKey(0)).obs  # conftest.py
    action = np.asarray(checkpoint.load_policy(WALKING, env=env).policy_fn(obs))
    later = np.asarray(checkpoint.load_policy(MIRRORADAPT, env=env).policy_fn(obs))
    assert np.all(np.abs(action) <= 1.0) and np.abs(action - later).max() > 1e-3
    video = WALKING / "video" / "video_alpha_1.00.mp4"
    assert video.is_file() and 0 < video.stat().st_size < 5 * 2**20
    # Issue 12's evaluation size (its criteria: tests/test_trajectory.py), on the CPU.
    evaluated = json.loads((WALKING / "eval_cpu" / "results.json").read_text())["evaluations"][0]
    assert (evaluated["n_envs"], evaluated["seconds"], evaluated["env_config"]["impl"]) == (32, 20.0, "jax")


@pytest.mark.parametrize("variant,source", [("adaptmirror", ANYADAPT), ("mirroradapt", MIRROR)])
def test_the_next_periods_variants_start_from_the_committed_runs(variant, source):
    """gaps.json's `adaptmirror` (the curriculum run plus the mirror loss) and `mirroradapt` (the mirror
    run plus the per-joint curriculum) build from the committed runs, with the source's networks."""
    from mjx_gait import train
    from mjx_gait.env import GaitEnv

    if not source.is_dir():
        pytest.skip("no committed source run")
    argv = _gaps_variant(variant)
    argv[argv.index("--init-checkpoint") + 1] = str(source)
    run = _run_config([*argv, "--output-dir", "unused"])
    assert run.ppo.mirror_coef == 0.03 and run.env.termination == "any" and run.env.max_joint_error == 0.6
    # mirroradapt starts its curriculum at 1.2 rad; adaptmirror keeps the tolerance its source reached.
    assert run.env.max_joint_error_start == (1.2 if variant == "mirroradapt" else None)
    messages = []
    params, normalizer = train._transfer(run, GaitEnv(run.env), messages.append)
    stored = checkpoint.restore_networks(source)
    for net in ("human", "critic"):  # tree.map also checks that the structures match
        jax.tree.map(np.testing.assert_array_equal, params[net], stored.params[net])
    jax.tree.map(np.testing.assert_array_equal, normalizer.mean, stored.normalizer.mean)


@pytest.mark.skipif(not ANYADAPT.is_dir(), reason="no committed curriculum run")
def test_the_lag_critic_variant_starts_from_the_curriculum_run_computing_what_it_did():
    """gaps.json's `lagcritic` widens the committed run's critic by the termination inputs: at its start
    the actor is the source's and the critic gives the source's values, whatever the new inputs hold."""
    from mjx_gait import train
    from mjx_gait.env import GaitEnv

    argv = _gaps_variant("lagcritic")
    argv[argv.index("--init-checkpoint") + 1] = str(ANYADAPT)
    run = _run_config([*argv, "--output-dir", "unused"])
    assert run.env.critic_obs == "termination"
    env = GaitEnv(run.env)
    messages = []
    params, normalizer = train._transfer(run, env, messages.append)
    assert "new critic inputs with zero weights (the networks compute what they did): termination" in (
        messages[-1])
    source = checkpoint.restore_networks(ANYADAPT)
    np.testing.assert_array_equal(np.asarray(params["human"]["params"]["mlp"]["hidden_0"]["kernel"]),
                                  np.asarray(source.params["human"]["params"]["mlp"]["hidden_0"]["kernel"]))
    rng = np.random.default_rng(0)
    narrow = rng.normal(size=(16, env.observation_size["critic"][0] - 3)).astype(np.float32)
    wide = np.concatenate([narrow, rng.normal(size=(16, 3)).astype(np.float32) * 5.0], axis=1)
    critic, clip = ppo.make_networks(env, run.ppo).critic, run.ppo.obs_clip
    before = critic.apply(source.params["critic"], _normalized(source.normalizer, narrow, clip))
    after = critic.apply(params["critic"], _normalized(normalizer, wide, clip))
    np.testing.assert_allclose(np.asarray(after), np.asarray(before), rtol=1e-5, atol=1e-5)
    # The run's fresh networks take them (init_fn's shape check).
    nets = ppo.make_networks(env, run.ppo)
    ppo._override_params(nets.init(jax.random.PRNGKey(0)), params)
    assert params["critic"]["params"]["mlp"]["hidden_0"]["kernel"].shape[0] == 105


def _normalized(normalizer, critic_obs, clip):
    from brax.training.acme import running_statistics

    one = running_statistics.RunningStatisticsState(
        count=normalizer.count, mean=normalizer.mean["critic"], std=normalizer.std["critic"],
        summed_variance=normalizer.summed_variance["critic"])
    return running_statistics.normalize(critic_obs, one, max_abs_value=clip)


def _study_members(variant: str, output_dir: Path | str, init: str | None = None, *, impl: str = "warp",
                   resume: bool = True):
    """study.json's `variant` as `train` would build it into `output_dir`: (run dirs, member configs)."""
    from mjx_gait import _cli, train_batched

    argv = json.loads((RESULTS.parent / "benchmarks" / "sweeps" / "study.json").read_text())[variant]
    if init is not None:  # on the GPU machine /tmp/init/...; a resume ignores the path
        argv[argv.index("--init-checkpoint") + 1] = init
    parser = _cli.train_parser()
    args = parser.parse_args([*argv, "--impl", impl, "--output-dir", str(output_dir),
                              *(["--resume"] if resume else [])])
    _cli.check_train_args(parser, args)
    run, alphas, seeds = train_batched.config_from_args(args)
    members = train_batched.member_configs(run, alphas, seeds)
    return [Path(output_dir) / train_batched.member_name(m) for m in members], members


@pytest.mark.skipif(not WALKING.is_dir(), reason="no committed walking baseline")
@pytest.mark.parametrize("variant,n_seeds,num_envs,alphas", [
    ("weakness", 3, 2048, (0.75, 0.5, 0.25)), ("weakness1", 1, 4096, (0.75, 0.5, 0.25)),
    ("control", 3, 2048, (1.0,)),
])
def test_the_study_variants_start_stage_2_from_the_walking_baseline(variant, n_seeds, num_envs, alphas):
    """benchmarks/sweeps/study.json: one program for alpha 0.75, 0.5 and 0.25 (x seeds), every member from
    results/baseline's networks, under the per-joint curriculum restarted at 1.2 rad; `control`, the same
    protocol at alpha 1 (alpha 1's seeds, with the weak conditions' extra training)."""
    from mjx_gait import train, train_batched
    from mjx_gait.env import GaitEnv

    _, members = _study_members(variant, "unused", str(WALKING), impl="jax", resume=False)
    assert [(m.env.alpha_value, m.seed) for m in members] == [(a, s) for a in alphas for s in range(n_seeds)]
    assert [train_batched.member_name(m) for m in members][:1] == [f"weakness_{alphas[0]:.2f}_seed0"]
    first = members[0]
    assert first.stage == "weakness" and not first.env.exo and first.ppo.mirror_coef == 0.0
    assert first.ppo.num_envs == num_envs and first.env.termination == "any"
    assert (first.env.max_joint_error_start, first.env.max_joint_error) == (1.2, 0.6)
    params, normalizer = train._transfer(members[-1], GaitEnv(members[-1].env), lambda message: None)
    stored = checkpoint.restore_networks(WALKING)
    for net in ("human", "critic"):
        jax.tree.map(np.testing.assert_array_equal, params[net], stored.params[net])
    jax.tree.map(np.testing.assert_array_equal, normalizer.mean, stored.normalizer.mean)


# Stage 2, study.json's `weakness` (results/NOTES.md, 2026-12-24): 262 iterations of all nine members, then
# `weakness25` took the alpha-0.25 members on alone to 434 (eighth period), 688 (ninth, on an H100) and
# 1009 (tenth, on an H100).
STUDY_WEAKNESS = RESULTS / "study" / "weakness"
STAGE_2_STEPS = {0.75: 262, 0.5: 262, 0.25: 1009}


@pytest.mark.skipif(not STUDY_WEAKNESS.is_dir(), reason="no committed stage-2 runs")
def test_the_committed_stage_2_members_restore_and_study_json_resumes_them():
    from mjx_gait import train, train_batched
    from mjx_gait.train import RunError

    dirs, members = _study_members("weakness25", STUDY_WEAKNESS, str(WALKING))
    assert [d.name for d in dirs] == [f"weakness_0.25_seed{s}" for s in range(3)]
    for d, member in zip(dirs, members, strict=True):
        assert train.check_run_dir(d, member, resume=True, overwrite=False)  # a resume would accept it
    assert train_batched._common_step(dirs) == 1009
    # `weakness` (all nine) no longer resumes: its members share no step, and the error says which.
    dirs, members = _study_members("weakness", STUDY_WEAKNESS, str(WALKING))
    with pytest.raises(RunError, match="no checkpoint in common.*'weakness_0.25_seed0': 1009"):
        train_batched._common_step(dirs)
    assert sorted(d.name for d in STUDY_WEAKNESS.iterdir()) == sorted(d.name for d in dirs)
    walking = checkpoint.restore_networks(WALKING).params["human"]
    moved = {}
    for d, member in zip(dirs, members, strict=True):
        stored = checkpoint.restore_networks(d)  # verifies the stored checksums
        step = STAGE_2_STEPS[member.env.alpha_value]
        assert (stored.metadata["iteration"], stored.metadata["env_steps"]) == (step, step * 2048 * 16)
        assert stored.run_config.env.alpha_value == member.env.alpha_value
        assert stored.run_config.init_checkpoint.endswith("/baseline/checkpoints/1000")
        rows = checkpoint.read_progress(d)
        assert [r["iteration"] for r in rows] == list(range(1, step + 1))
        # Fine-tuned: every member moved off the baseline's networks, and no two seeds are the same.
        moved[d.name] = jax.tree.leaves(stored.params["human"])[0]
        assert np.abs(moved[d.name] - jax.tree.leaves(walking)[0]).max() > 1e-3
    assert len({float(np.asarray(v).sum()) for v in moved.values()}) == len(moved)
    # The curriculum reached its 0.6 rad floor at alpha 0.75; at 0.25 the episodes passed its 150-step
    # threshold only after iteration 300 (at 688 the tolerance was 0.62-0.65), and it reached the floor
    # at iterations 805 / 818 / 858.
    tolerance = {d.name: checkpoint.restore_networks(d).metadata["schedule"]["max_joint_error"] for d in dirs}
    assert all(tolerance[f"weakness_{a}_seed{s}"] == pytest.approx(0.6) for s in range(3)
               for a in ("0.75", "0.25"))
    rows = checkpoint.read_progress(STUDY_WEAKNESS / "weakness_0.25_seed0")
    assert rows[299]["schedule/max_joint_error"] == pytest.approx(1.2)
    floor = [next(r["iteration"] for r in checkpoint.read_progress(STUDY_WEAKNESS / f"weakness_0.25_seed{s}")
                  if r["schedule/max_joint_error"] < 0.6 + 1e-6) for s in range(3)]
    assert floor == [805, 818, 858]


# The alpha-1 control, study.json's `control`: stage 2's protocol at full strength, three seeds from the
# baseline (eighth period, 172 iterations on an H200).
STUDY_CONTROL = RESULTS / "study" / "control"


@pytest.mark.skipif(not STUDY_CONTROL.is_dir(), reason="no committed control runs")
def test_the_committed_alpha_1_control_restores_and_study_json_resumes_it():
    from mjx_gait import train, train_batched

    dirs, members = _study_members("control", STUDY_CONTROL, str(WALKING))
    assert sorted(d.name for d in STUDY_CONTROL.iterdir()) == [f"weakness_1.00_seed{s}" for s in range(3)]
    for d, member in zip(dirs, members, strict=True):
        assert train.check_run_dir(d, member, resume=True, overwrite=False)
    assert train_batched._common_step(dirs) == 172
    walking = checkpoint.restore_networks(WALKING)
    for d in dirs:
        stored = checkpoint.restore_networks(d)
        assert stored.run_config.env.alpha_value == 1.0 and not stored.run_config.env.exo
        assert stored.run_config.init_checkpoint.endswith("/baseline/checkpoints/1000")
        before, after = (jax.tree.leaves(n.params["human"])[0] for n in (walking, stored))
        assert np.abs(np.asarray(after) - np.asarray(before)).max() > 1e-3
        # The restarted curriculum at stage 2's pace, (0.6 - 1.2) / 8M per env step, after 172 x 32768.
        assert stored.metadata["schedule"]["max_joint_error"] == pytest.approx(1.2 - 0.6 * 172 * 32768 / 8e6,
                                                                                abs=0.02)


@pytest.mark.skipif(not STUDY_WEAKNESS.is_dir(), reason="no committed stage-2 runs")
@pytest.mark.parametrize("variant", ["exo", "exo_kl", "exo_explore", "exo_effort", "exo_assist"])
def test_the_exo_variant_starts_stage_3_from_each_seeds_alpha_half_member(variant):
    """study.json's `exo`: seed k of stage 3 from seed k of the committed alpha-0.5 members
    (/tmp/init/weakness: a copy of results/study/weakness), its human actor copied, the exo actor new and
    near zero torque, the curriculum from 0.7 rad at stage 2's pace. `exo_kl` is the same with one
    KL-adapted learning rate per actor (ppo.kl_per_agent); `exo_explore` is `exo_kl` with the exo's initial
    exploration std e^-1 (0.37) instead of e^-2: its mean still starts near zero torque."""
    from mjx_gait import train, train_batched
    from mjx_gait.env import GaitEnv

    _, members = _study_members(variant, "unused", str(STUDY_WEAKNESS / "weakness_0.50_seed{seed}"),
                                impl="jax", resume=False)
    assert [train_batched.member_name(m) for m in members] == [f"exo_0.50_seed{s}" for s in range(3)]
    weakness = json.loads((STUDY_WEAKNESS / "weakness_0.50_seed0" / "run_config.json").read_text())["env"]
    for seed, member in enumerate(members):
        assert member.env.exo and member.env.alpha_value == 0.5 and member.stage == "exo"
        assert member.ppo.kl_per_agent == (variant != "exo") and member.ppo.desired_kl == 0.01
        assert member.init_checkpoint.endswith(f"weakness_0.50_seed{seed}/checkpoints/262")
        # Stage 2's pace, (0.6 - 1.2) / 8M per env step, over the shorter span 0.7 -> 0.6.
        pace = (member.env.max_joint_error - member.env.max_joint_error_start) / member.env.curriculum_steps
        assert pace == pytest.approx((weakness["max_joint_error"] - weakness["max_joint_error_start"])
                                     / weakness["curriculum_steps"], rel=1e-6)
        env = GaitEnv(member.env)
        params, normalizer = train._transfer(member, env, lambda message: None)
        source = checkpoint.restore_networks(STUDY_WEAKNESS / f"weakness_0.50_seed{seed}")
        jax.tree.map(np.testing.assert_array_equal, params["human"], source.params["human"])
        assert "exo" not in params  # newly initialized by the run
    # The fresh exo actor: the walk preset's, about -4 N·m on average (tests/test_ppo.py derives it).
    net = members[0].ppo.network
    std = -1.0 if variant in ("exo_explore", "exo_effort", "exo_assist") else -2.0
    assert net.initial_mean == {"exo": 0.95} and net.agent_log_std_init == {"exo": std}
    assert net.log_std_init == -1.0  # the human's, as in every other stage


@pytest.mark.skipif(not STUDY_WEAKNESS.is_dir(), reason="no committed stage-2 runs")
@pytest.mark.parametrize("variant,twin,effort", [("exo_explore", "noexo50", 0.0),
                                                 ("exo_effort", "effort50", 0.1)])
def test_each_stage_3_variant_has_a_twin_without_the_exo(variant, twin, effort):
    """study.json's `noexo50` trains the alpha-0.5 members on as `exo_explore` does, without the exo, so that
    the exo's rows compare with as much more training at 0.5 (until now they compared with none).
    `exo_effort` (`exo_explore` under the reward plus MyoAssist's activation penalty) and `effort50` are the
    same pair under a reward that pays for taking load off the muscles."""
    from mjx_gait import train
    from mjx_gait.env import GaitEnv

    init = str(STUDY_WEAKNESS / "weakness_0.50_seed{seed}")
    (_, with_exo), (dirs, without) = (_study_members(v, "unused", init, impl="jax", resume=False)
                                      for v in (variant, twin))
    assert [d.name for d in dirs] == [f"weakness_0.50_seed{s}" for s in range(3)]
    for seed, (a, b) in enumerate(zip(with_exo, without, strict=True)):
        assert a.env.reward.effort == b.env.reward.effort == effort
        assert a.env.exo and not b.env.exo and b.env.alpha_value == 0.5
        assert dataclasses.replace(a.env, exo=False) == b.env
        assert a.init_checkpoint == b.init_checkpoint
        assert b.init_checkpoint.endswith(f"weakness_0.50_seed{seed}/checkpoints/262")
        assert dataclasses.replace(a.ppo, kl_per_agent=False, network=b.ppo.network) == b.ppo
        # The control continues every network of its source, the human's included.
        params, _ = train._transfer(b, GaitEnv(b.env), lambda message: None)
        source = checkpoint.restore_networks(STUDY_WEAKNESS / f"weakness_0.50_seed{seed}")
        jax.tree.map(np.testing.assert_array_equal, params["human"], source.params["human"])


@pytest.mark.skipif(not STUDY_WEAKNESS.is_dir(), reason="no committed stage-2 runs")
@pytest.mark.parametrize("plain,variant,twin", [("exo_explore", "exo_assist", "noexo50"),
                                                ("exo_effort", "exo_assist_effort", "effort50")])
def test_exo_assist_is_exo_explore_under_an_imposed_push_that_fades(plain, variant, twin):
    """study.json's `exo_assist` (thirty-fourth session): `exo_explore` with a -20 N·m push-off imposed on
    the exo's command for its first 2,097,152 env steps (64 iterations), faded out over the next 4,194,304
    (128), then 128 iterations on the exo actor's own: the same length as `exo_explore` and `noexo50`,
    which stay its twins. `exo_assist_effort` is the same push on `exo_effort` (the reward plus MyoAssist's
    activation penalty), with `effort50` its twin: assist x effort, each cell 320 iterations."""
    init = str(STUDY_WEAKNESS / "weakness_0.50_seed{seed}")
    (_, explore), (_, assist), (_, without) = (_study_members(v, "unused", init, impl="jax", resume=False)
                                               for v in (plain, variant, twin))
    assert {m.ppo.num_timesteps for m in without} == {10485760}
    for a, b in zip(explore, assist, strict=True):
        assert (b.env.assist_peak, b.env.assist_hold, b.env.assist_fade) == (-20.0, 64 * 32768, 128 * 32768)
        assert dataclasses.replace(b.env, assist_peak=0.0, assist_hold=0, assist_fade=0) == a.env
        assert dataclasses.replace(b, env=a.env) == a
        assert b.ppo.num_timesteps == 320 * 32768 == 10485760


@pytest.mark.skipif(not STUDY_WEAKNESS.is_dir(), reason="no committed stage-2 runs")
def test_grace25_trains_each_025_member_on_with_the_termination_grace():
    """study.json's `grace25` (thirty-second session): each seed's committed 0.25 member trained on under its
    own rules plus a 2 s termination grace after each reset (`EnvConfig.termination_grace`), the curriculum
    restarted from 0.7 rad at stage 2's pace as `noexo50`'s. Every network of the source goes on."""
    from mjx_gait import train
    from mjx_gait.env import GaitEnv

    init = str(STUDY_WEAKNESS / "weakness_0.25_seed{seed}")
    (_, twin), (dirs, members) = (_study_members(v, "unused", init, impl="jax", resume=False)
                                  for v in ("noexo50", "grace25"))
    assert [d.name for d in dirs] == [f"weakness_0.25_seed{s}" for s in range(3)]
    for seed, (member, other) in enumerate(zip(members, twin, strict=True)):
        assert member.env.alpha_value == 0.25 and not member.env.exo and member.env.termination_grace == 2.0
        assert dataclasses.replace(member.env, alpha=0.5, termination_grace=0.0) == other.env
        # noexo50 stops at exo_explore's length (320 iterations); grace25 has the preset's budget.
        assert dataclasses.replace(member.ppo, num_timesteps=other.ppo.num_timesteps) == other.ppo
        assert other.ppo.num_timesteps == 320 * 2048 * 16
        assert member.init_checkpoint.endswith(f"weakness_0.25_seed{seed}/checkpoints/1009")
        params, _ = train._transfer(member, GaitEnv(member.env), lambda message: None)
        source = checkpoint.restore_networks(STUDY_WEAKNESS / f"weakness_0.25_seed{seed}")
        jax.tree.map(np.testing.assert_array_equal, params, source.params)


# Stage 3: study.json's `exo` (results/NOTES.md, 2026-12-24, twenty-eighth and -ninth sessions; one
# learning rate for both actors), `exo_kl` (thirtieth; a KL-adapted rate per actor) and `exo_explore`
# (thirty-first; `exo_kl` with the exo's initial std 0.37), each from the alpha-0.5 members. `exo_kl` is the
# study's stage 3 (results/study/); the other two stay beside it to compare.
STUDY_STAGE_3 = {
    "exo": (RESULTS / "exo_one_rate", 198),
    "exo_kl": (RESULTS / "study" / "exo_kl", 252),
    "exo_explore": (RESULTS / "exo_explore", 319),
    "exo_effort": (RESULTS / "exo_effort", 178),  # thirty-second session, H200
    "exo_assist": (RESULTS / "exo_assist", 320),  # thirty-fourth session, H100
}


@pytest.mark.parametrize("variant", sorted(STUDY_STAGE_3))
def test_the_committed_stage_3_members_restore_and_study_json_resumes_them(variant):
    from mjx_gait import train, train_batched

    folder, latest = STUDY_STAGE_3[variant]
    if not folder.is_dir():
        pytest.skip(f"no committed {variant} runs")
    # The members are pinned to their source's latest step, so the source must exist here.
    dirs, members = _study_members(variant, folder, init=str(STUDY_WEAKNESS / "weakness_0.50_seed{seed}"))
    assert sorted(d.name for d in folder.iterdir()) == sorted(d.name for d in dirs)
    for d, member in zip(dirs, members, strict=True):
        assert train.check_run_dir(d, member, resume=True, overwrite=False)
    step = train_batched._common_step(dirs)
    assert step == latest
    for seed, d in enumerate(dirs):
        stored = checkpoint.restore_networks(d)
        assert (stored.metadata["iteration"], stored.metadata["env_steps"]) == (step, step * 2048 * 16)
        assert stored.run_config.env.exo and stored.run_config.env.alpha_value == 0.5
        assert stored.run_config.ppo.kl_per_agent == (variant != "exo")
        source_dir = STUDY_WEAKNESS / f"weakness_0.50_seed{seed}"
        assert stored.run_config.init_checkpoint.endswith(f"weakness_0.50_seed{seed}/checkpoints/262")
        source = checkpoint.restore_networks(source_dir)
        # Trained jointly: the human actor moved off its stage-2 source, and an exo actor exists.
        human, before = jax.tree.leaves(stored.params["human"])[0], jax.tree.leaves(source.params["human"])[0]
        assert np.abs(np.asarray(human) - np.asarray(before)).max() > 1e-4
        assert "exo" in stored.params and "exo" not in source.params
        # The curriculum went on from 0.7 rad at stage 2's pace to its 0.6 floor.
        assert stored.metadata["schedule"]["max_joint_error"] == pytest.approx(0.6)
        # Little torque every way: the env's mean exo torque (N·m, of 100) in the last rows, against -4.1
        # for the fresh actor. With one rate it drifted (to -6.2 / -4.5 / -4.1); with its own rate the exo
        # learned to give less (-3.3 / -3.6 / -3.4); from the wider start (-7.3 to -7.7 over the first
        # five iterations) it came back to as little (-3.9 / -3.1 / -4.1), its std from 0.36 to 0.09-0.13.
        rows = checkpoint.read_progress(d)
        torque = [r["env/exo_torque"] for r in rows[-5:]]
        first = np.mean([r["env/exo_torque"] for r in rows[:5]])
        if variant == "exo":
            assert all(-7.0 < t < -3.5 for t in torque)
            assert np.mean(torque) < np.mean([r["env/exo_torque"] for r in rows[95:105]])
        elif variant in ("exo_explore", "exo_effort"):
            # Paid for the load it takes off the muscles (exo_effort), the exo still came back to as little:
            # -7.3 to -7.7 N·m over the first five iterations, -2.8 to -3.4 over the last five.
            assert first < -7.0 and all(-4.5 < t < -2.8 for t in torque) and np.mean(torque) > first + 3.0
            assert rows[0]["action_std/exo"] > 0.34 and rows[-1]["action_std/exo"] < 0.13
            if variant == "exo_effort":  # -dt x mean a^2 (unweighted) over the last five iterations
                assert all(-0.0111 < r["env/reward/effort"] < -0.0105 for r in rows[-5:])
        elif variant == "exo_assist":
            # The -20 N·m push-off (-3 N·m over the cycle) at full weight for iterations 1-65 (rollouts
            # from env step 0 to 2,097,152), faded linearly to none at iteration 193 (6,291,456); the env's
            # exo torque (push plus actor) -11.6 to -11.9 N·m at the first iteration, -3.0 to -4.2 over the
            # last five.
            weight = [r["schedule/assist"] for r in rows]
            assert weight[:65] == [1.0] * 65 and weight[192:] == [0.0] * (latest - 192)
            steps = np.array([r["iteration"] - 1 for r in rows[65:192]]) * 2048 * 16
            np.testing.assert_allclose(weight[65:192], 1 - (steps - 2097152) / 4194304, atol=1e-6)
            assert stored.metadata["schedule"]["assist"] == 0.0
            assert first < -9.0 and all(-4.5 < t < -2.8 for t in torque)
        else:
            assert all(-4.0 < t < -3.0 for t in torque) and np.mean(torque) > first + 0.15
            # Its own rate: at the 1e-2 cap in the checkpoint, where the human's is at most 1.2e-4.
            human_rate, exo_rate, critic_rate = stored.metadata["learning_rate"]
            assert exo_rate == pytest.approx(1e-2) and human_rate < 1.2e-4 and critic_rate <= human_rate


# Trained on from a stage-2 member without the exo (H200): `noexo50`, the twin of the exo runs at 0.5
# (180 iterations in the thirty-second session, on to study.json's 320 in the thirty-third), and `grace25`,
# the 0.25 members under a termination grace (180, thirty-second).
STUDY_TWINS = {
    "noexo50": (RESULTS / "noexo50", "weakness_0.50", 262, 0.0, (88, 90, 102), 320),
    "grace25": (RESULTS / "study" / "grace25", "weakness_0.25", 1009, 2.0, (42, 42, 42), 180),
}


@pytest.mark.parametrize("variant", sorted(STUDY_TWINS))
def test_the_committed_runs_trained_on_from_stage_2_restore_and_study_json_resumes_them(variant):
    from mjx_gait import train, train_batched

    folder, member_name, source_step, grace, floor, latest = STUDY_TWINS[variant]
    if not folder.is_dir():
        pytest.skip(f"no committed {variant} runs")
    dirs, members = _study_members(variant, folder, init=str(STUDY_WEAKNESS / (member_name + "_seed{seed}")))
    assert sorted(d.name for d in folder.iterdir()) == [f"{member_name}_seed{s}" for s in range(3)]
    for d, member in zip(dirs, members, strict=True):
        assert train.check_run_dir(d, member, resume=True, overwrite=False)
    assert train_batched._common_step(dirs) == latest
    for seed, d in enumerate(dirs):
        stored = checkpoint.restore_networks(d)
        assert (stored.metadata["iteration"], stored.metadata["env_steps"]) == (latest, latest * 2048 * 16)
        assert len(checkpoint.read_progress(d)) == latest  # one row per iteration across the resume
        assert not stored.run_config.env.exo and stored.run_config.env.termination_grace == grace
        source_ckpt = f"{member_name}_seed{seed}/checkpoints/{source_step}"
        assert stored.run_config.init_checkpoint.endswith(source_ckpt)
        source = checkpoint.restore_networks(STUDY_WEAKNESS / f"{member_name}_seed{seed}")
        human, before = jax.tree.leaves(stored.params["human"])[0], jax.tree.leaves(source.params["human"])[0]
        assert np.abs(np.asarray(human) - np.asarray(before)).max() > 1e-4
        # The restarted curriculum, 0.7 rad at stage 2's pace, reached its 0.6 floor at these iterations.
        rows = checkpoint.read_progress(d)
        assert rows[0]["schedule/max_joint_error"] == pytest.approx(0.7, abs=1e-3)
        assert next(r["iteration"] for r in rows if r["schedule/max_joint_error"] < 0.6 + 1e-6) == floor[seed]
        assert stored.metadata["schedule"]["max_joint_error"] == pytest.approx(0.6)


def test_with_its_own_rate_the_exo_actor_moves_fifty_times_as_far_each_iteration():
    """The diagnosis behind `exo_kl` (README "The study"): under one shared rate the exo's policy barely
    changed per iteration (mean approx. KL 6e-5 to 1.3e-4); with its own KL-adapted rate, 5.6e-3 to 8.0e-3."""
    kl = {}
    for variant, (folder, _) in STUDY_STAGE_3.items():
        if not folder.is_dir():
            pytest.skip(f"no committed {variant} runs")
        kl[variant] = [np.mean([r["approx_kl/exo"] for r in checkpoint.read_progress(d)])
                       for d in sorted(folder.iterdir())]
    assert max(kl["exo"]) < 2e-4 and min(kl["exo_kl"]) > 40 * max(kl["exo"])
    assert np.mean(kl["exo_kl"]) > 50 * np.mean(kl["exo"])  # 80 times over the three seeds
