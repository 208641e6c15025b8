"""Conditions x seeds in one program (`mjx_gait.batched`, `python -m mjx_gait.train --alphas ... --seeds N`):
the parameters of separate runs, one ordinary run directory per member, resume and stops, bad input."""

import dataclasses
import json
import re
import shutil
import signal

import jax
import numpy as np
import pytest
from toy_env import ToyStrengthEnv

from mjx_gait import batched, checkpoint, ppo, study, train, train_batched
from mjx_gait.config import RunConfig
from mjx_gait.env import EnvConfig, make_env
from mjx_gait.paper import Condition

FAST = ["--no-progress", "--checkpoint-every", "1"]
ALPHAS, SEEDS = (0.75, 0.25), (0, 1)
WEAK = ["--stage", "weakness", "--steps", "384"]  # 3 iterations of the tiny preset's 8 envs x 16 steps


def _toy_build_env(env_config):
    return ToyStrengthEnv(exo=env_config.exo, alpha=env_config.alpha_value)


@pytest.fixture(scope="module")
def toy_env():
    """Train on the toy env at the config's strength (the gait env's contract, compiles in seconds)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train, "build_env", _toy_build_env)
        yield


@pytest.fixture(scope="module")
def baseline(toy_env, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("baseline") / "baseline"
    assert train.main([*FAST, "--steps", "256", "--output-dir", str(run_dir)]) == 0
    return run_dir


@pytest.fixture(scope="module")
def batched_dir(baseline, tmp_path_factory):
    """2 conditions x 2 seeds, 3 iterations, from the baseline, in one CLI call."""
    out = tmp_path_factory.mktemp("batched")
    argv = [*FAST, *WEAK, "--alphas", "0.75,0.25", "--seeds", "2", "--init-checkpoint", str(baseline)]
    assert train.main([*argv, "--output-dir", str(out)]) == 0
    return out


def _leaves(tree) -> dict[str, np.ndarray]:
    return {jax.tree_util.keystr(p): np.asarray(x) for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]}


def test_batched_run_matches_separate_runs(baseline, batched_dir, tmp_path):
    worst = 0.0
    kernels = {}
    for alpha in ALPHAS:
        for seed in SEEDS:
            name = f"weakness_{alpha:.2f}_seed{seed}"
            single = tmp_path / name
            argv = [
                *FAST,
                *WEAK,
                "--alpha",
                str(alpha),
                "--seed",
                str(seed),
                "--init-checkpoint",
                str(baseline),
            ]
            assert train.main([*argv, "--output-dir", str(single)]) == 0
            one, many = checkpoint.restore_networks(single), checkpoint.restore_networks(batched_dir / name)
            assert one.metadata["iteration"] == many.metadata["iteration"] == 3
            assert many.run_config == one.run_config
            theirs = _leaves(many.params)
            for key, value in _leaves(one.params).items():
                worst = max(worst, float(np.max(np.abs(value - theirs[key]))))
            # The running variance sums reach ~300: compared relative to their size.
            theirs = _leaves(many.normalizer)
            for key, value in _leaves(one.normalizer).items():
                np.testing.assert_allclose(value, theirs[key], rtol=1e-6, atol=1e-6, err_msg=key)
            rows = [checkpoint.read_progress(d) for d in (single, batched_dir / name)]
            np.testing.assert_allclose(
                [r["rollout/reward"] for r in rows[0]], [r["rollout/reward"] for r in rows[1]], rtol=1e-5
            )
            kernels[alpha, seed] = np.asarray(one.params["human"]["params"]["mlp"]["hidden_0"]["kernel"])
    # Measured on the 2-core CPU: 1.2e-7 (float32 rounding; parameters are of order 1).
    print(
        f"batched vs separate runs, 2 conditions x 2 seeds x 3 iterations: max |parameter difference| "
        f"{worst:.3g}"
    )
    assert worst < 1e-5
    # Every member trained differently: the strength and the seed both reach the updates.
    for a, b in [((0.75, 0), (0.25, 0)), ((0.75, 0), (0.75, 1))]:
        assert np.abs(kernels[a] - kernels[b]).max() > 1e-4


def test_each_member_can_start_from_its_own_seeds_run(batched_dir, tmp_path):
    # Stage 3's shape: seed k of the next stage from seed k of the last (`{seed}`, `{alpha}` in the path),
    # one program; each member equals a single run from its own source.
    spec = str(batched_dir / "weakness_{alpha}_seed{seed}")
    argv = [*FAST, "--stage", "weakness", "--steps", "128"]
    out = tmp_path / "batched"
    assert train.main([*argv, "--alphas", "0.25", "--seeds", "2", "--init-checkpoint", spec,
                       "--output-dir", str(out)]) == 0  # fmt: skip
    kernels = []
    for seed in SEEDS:
        source = batched_dir / f"weakness_0.25_seed{seed}"
        single = tmp_path / f"single{seed}"
        assert train.main([*argv, "--alpha", "0.25", "--seed", str(seed), "--init-checkpoint", str(source),
                           "--output-dir", str(single)]) == 0  # fmt: skip
        member = out / f"weakness_0.25_seed{seed}"
        assert checkpoint.read_run_config(member)["init_checkpoint"] == str(source / "checkpoints" / "3")
        one, many = checkpoint.restore_networks(single), checkpoint.restore_networks(member)
        theirs = _leaves(many.params)
        for key, value in _leaves(one.params).items():
            np.testing.assert_allclose(value, theirs[key], atol=1e-5, err_msg=key)
        kernels.append(theirs["['human']['params']['mlp']['hidden_0']['kernel']"])
    assert np.abs(kernels[0] - kernels[1]).max() > 1e-4  # two sources, two seeds: two members


def test_members_are_ordinary_run_directories(batched_dir, tmp_path):
    names = sorted(p.name for p in batched_dir.iterdir())
    assert names == [f"weakness_{a:.2f}_seed{s}" for a in (0.25, 0.75) for s in SEEDS]
    for name in names:
        stored = checkpoint.read_run_config(batched_dir / name)
        assert (stored["env"]["alpha"], stored["seed"]) == (float(name[9:13]), int(name[-1]))
        assert [r["iteration"] for r in checkpoint.read_progress(batched_dir / name)] == [1, 2, 3]
    # The study finder keys runs by condition: seed 0 of each (the first in name order).
    found = study.study_runs(batched_dir)
    assert found == {Condition(a): batched_dir / f"weakness_{a:.2f}_seed0" for a in ALPHAS}
    every = study.study_seed_runs(batched_dir)  # every seed, for Table 1 over seeds
    assert every == {Condition(a): [batched_dir / f"weakness_{a:.2f}_seed{s}" for s in SEEDS] for a in ALPHAS}
    # One member continues alone with the single-run CLI.
    member = tmp_path / "member"
    shutil.copytree(batched_dir / "weakness_0.75_seed1", member)
    source = checkpoint.read_run_config(member)["init_checkpoint"]
    argv = [*FAST, *WEAK, "--alpha", "0.75", "--seed", "1", "--init-checkpoint", source]
    assert train.main([*argv, "--steps", "512", "--resume", "--output-dir", str(member)]) == 0
    assert [r["iteration"] for r in checkpoint.read_progress(member)] == [1, 2, 3, 4]


def test_resume_continues_after_a_kill_during_a_save(batched_dir, baseline, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(batched_dir, out)
    argv = [*FAST, *WEAK, "--alphas", "0.75,0.25", "--seeds", "2", "--init-checkpoint", str(baseline)]
    code, text = _exit_code([*argv, "--output-dir", str(out)], capsys)
    assert code == 2 and "already holds a run (stage weakness, iteration 3/3); pass --resume" in text
    code, text = _exit_code([*argv, "--output-dir", str(out), "--resume", "--alphas", "0.75,0.5"], capsys)
    assert code == 2 and "no checkpoint in common" in text and "'weakness_0.50_seed0': None" in text

    # A kill while saving iteration 3 left it in one member only.
    for name in ("weakness_0.25_seed0", "weakness_0.25_seed1", "weakness_0.75_seed1"):
        shutil.rmtree(out / name / "checkpoints" / "3")
    assert train.main([*argv, "--output-dir", str(out), "--resume", "--steps", "512"]) == 0
    text = capsys.readouterr().out
    assert "deleting checkpoint 3, which not every member reached" in text
    assert "resuming 4 members at iteration 2/4 (compact checkpoints" in text
    for member in out.iterdir():
        assert [r["iteration"] for r in checkpoint.read_progress(member)] == [1, 2, 3, 4], member
        assert checkpoint.latest_metadata(member)["finished"]
    assert train.main([*argv, "--output-dir", str(out), "--resume", "--steps", "512"]) == 0
    assert "already finished (4 members at 4/4 iterations)" in capsys.readouterr().out


def test_resume_refuses_members_that_record_different_curricula(batched_dir, baseline, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(batched_dir, out)
    meta_path = out / "weakness_0.25_seed1" / "checkpoints" / "3" / "metadata" / "metadata"
    meta = json.loads(meta_path.read_text())
    meta["schedule"] = {"max_joint_error": 0.9}
    meta_path.write_text(json.dumps(meta))
    argv = [*FAST, *WEAK, "--alphas", "0.75,0.25", "--seeds", "2", "--init-checkpoint", str(baseline)]
    code, text = _exit_code([*argv, "--output-dir", str(out), "--resume", "--steps", "512"], capsys)
    assert code == 2, text
    assert "cannot resume iteration 3" in text and "record different curriculum values" in text
    assert "weakness_0.25_seed1: ['max_joint_error']" in text and "weakness_0.75_seed0: []" in text
    # Nothing was trained or written past the refused step.
    for member in out.iterdir():
        assert [r["iteration"] for r in checkpoint.read_progress(member)] == [1, 2, 3], member


def test_time_budget_and_signals_stop_every_member_with_a_checkpoint(baseline, tmp_path):
    run = RunConfig(
        stage="weakness",
        env=EnvConfig(alpha=0.75, episode_length=50),
        ppo=dataclasses.replace(ppo.PRESETS["tiny"], num_timesteps=384),
        init_checkpoint=str(baseline),
        checkpoint_every=5,
    )
    env = ToyStrengthEnv(exo=False)
    kwargs = dict(env=env, progress=False, log=lambda _: None)
    results = train_batched.train_members(run, ALPHAS, [3], tmp_path / "budget", max_minutes=1e-4, **kwargs)
    assert [r.stopped for r in results] == ["time budget"] * 2
    for r in results:  # stopped after iteration 1, checkpointed although checkpoint_every is 5
        assert r.iterations_run == 1 and r.checkpoint_path == r.run_dir / "checkpoints" / "1"

    def terminate(iteration, metrics):
        assert metrics["rollout/reward"].shape == (2,)
        signal.raise_signal(signal.SIGTERM)  # recorded; the loop stops before the next iteration

    run = dataclasses.replace(run, checkpoint_every=1)
    results = train_batched.train_members(
        run, ALPHAS, [3], tmp_path / "sig", on_iteration=terminate, **kwargs
    )
    assert [(r.stopped, r.iterations_run) for r in results] == [("SIGTERM", 1)] * 2
    assert all(checkpoint.latest_metadata(r.run_dir)["iteration"] == 1 for r in results)


def _exit_code(argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exit_info:
        train.main(argv)
    captured = capsys.readouterr()
    return exit_info.value.code, captured.out + captured.err


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--alphas", "1.5"], "argument --alphas: 1.5 is outside (0, 1]"),
        (["--alphas", "0"], "argument --alphas: 0 is outside (0, 1]"),
        (["--alphas", "0.5,weak"], "argument --alphas: 'weak' is not a number"),
        (["--alphas", ""], "argument --alphas: '' lists no alpha: give e.g. 0.75,0.5,0.25"),
        (["--alphas", "0.5,,0.25"], "argument --alphas: '0.5,,0.25' has an empty entry"),
        (["--alphas", "0.5,0.25,0.50"], "gives alpha 0.50 twice (0.5 and 0.50); list each condition once"),
        (["--alphas", "0.751,0.749"], "gives alpha 0.75 twice (0.751 and 0.749)"),
        (["--seeds", "0"], "argument --seeds: '0' must be a positive integer"),
        (["--seeds", "two"], "argument --seeds: 'two' is not a number"),
        (["--stage", "weakness", "--alphas", "0.5"], "--stage weakness needs --init-checkpoint PATH"),
        (["--alphas", "0.5", "--alpha", "0.5"], "--alpha and --alphas exclude each other"),
        (["--alphas", "0.75,0.5"], "--alphas 0.75,0.5: --stage baseline trains alpha 1 only"),
        (["--study", "--alphas", "0.5"], "--study runs every stage itself; it takes no --alphas"),
        (["--study", "--seeds", "3"], "--study runs every stage itself; it takes no --seeds"),
        (["--seeds", "2", "--devices", "2"], "--seeds trains every member on one device; got --devices 2"),
        (
            ["--alphas", "1", "--devices", "all"],
            "--alphas trains every member on one device; got --devices all",
        ),
        (["--seeds", "2", "--full-checkpoints", "--impl", "warp"], "--full-checkpoints with impl warp"),
        (
            ["--stage", "weakness", "--init-checkpoint", "runs/w_seed{seed}"],
            "--init-checkpoint runs/w_seed{seed}: {seed} and {alpha} name each member's source in a run "
            "with --alphas or --seeds",
        ),
        (
            ["--stage", "weakness", "--seeds", "2", "--init-checkpoint", "runs/w_{run}"],
            "--init-checkpoint runs/w_{run}: only {seed} and {alpha} may be filled in",
        ),
        (
            ["--stage", "weakness", "--seeds", "2", "--init-checkpoint", "nowhere/w_{alpha}_seed{seed}"],
            "nowhere/w_0.50_seed0' does not exist",
        ),
    ],
)
def test_bad_input_exits_2_naming_the_value(argv, fragment, capsys, tmp_path):
    code, text = _exit_code([*argv, "--output-dir", str(tmp_path / "out"), "--no-progress"], capsys)
    assert code == 2
    assert fragment in text, text
    assert "Traceback" not in text
    assert len([line for line in text.splitlines() if "error:" in line]) == 1
    assert not (tmp_path / "out").exists()


def test_member_grid_is_condition_major_and_checked():
    grid = batched.member_grid([0.75, 0.5], [4, 2])
    assert grid == [(0.75, 4), (0.75, 2), (0.5, 4), (0.5, 2)]
    keys = np.asarray(batched.member_keys(grid))
    np.testing.assert_array_equal(keys[1], np.asarray(jax.random.PRNGKey(2)))
    for alphas, seeds, fragment in [
        ([], [0], "alphas is empty"),
        ([1.2], [0], "alpha 1.2 is outside (0, 1]"),
        ([0.5, 0.501], [0], "alphas 0.5 and 0.501 are the same condition at two decimals"),
        ([0.5], [], "need at least one seed"),
        ([0.5], [1, 1], "seeds=[1, 1]"),
        ([0.5], [-1], "each an int >= 0"),
    ]:
        with pytest.raises(ValueError, match=re.escape(fragment)):
            batched.member_grid(alphas, seeds)


@pytest.mark.parametrize("impl", ["jax", "warp"])
def test_gait_env_members_step_with_their_own_strength(impl, exo_env, quick_compile):
    # The batched reset only (a whole gait-env iteration compiles for minutes on a CPU): the privileged
    # critic observation holds the strength scales of the model each env was reset with, which is the
    # model it steps with (one per env, `strength_randomization`). With impl="warp", a model batched
    # per member instead would give the envs of member m the strength of member (world index mod 3).
    if impl == "warp":
        pytest.importorskip("warp")
        exo_env = make_env(exo=True, impl="warp")
    config = dataclasses.replace(ppo.PRESETS["tiny"], num_envs=2, minibatch_size=8, unroll_length=4)
    grid = batched.member_grid([1.0, 0.5, 0.25], [0])
    init_fn, _ = batched.make_batched_ppo(exo_env, config, [a for a, _ in grid])
    keys = batched.member_keys(grid)
    state = init_fn.lower(keys).compile(compiler_options=quick_compile)(keys)  # tests/conftest.py
    critic = np.asarray(state.env_state.obs["critic"])
    assert critic.shape == (3, 2, 102)
    scales = critic[..., 75:101]  # after the 65-D state and the 10 reference angles
    expected = np.array([1.0, 0.5, 0.25])[:, None, None]
    np.testing.assert_allclose(scales[..., :13], np.broadcast_to(expected, (3, 2, 13)), rtol=1e-6)
    np.testing.assert_allclose(scales[..., 13:], 1.0, rtol=1e-6)
    # One seed: every member reset to the same poses, where the passive muscle forces (F_max x the
    # passive curve) of the right leg scale with the member's alpha and the left leg's do not.
    force = np.asarray(state.env_state.pipeline_state.actuator_force)[..., :26]
    assert np.count_nonzero(force[0, :, :13]) >= 4
    np.testing.assert_allclose(force[:, :, :13], expected * force[:1, :, :13], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(force[:, :, 13:], np.broadcast_to(force[:1, :, 13:], (3, 2, 13)), rtol=1e-6)
