"""The training CLI: help, input validation (exit 2, one line naming the bad value), toy-env runs."""

import re

import pytest
from toy_env import ToyReachEnv

from mjx_gait import checkpoint, train

# The toy preset: 2 iterations of 8 envs x 16 steps.
FAST = ["--steps", "256", "--no-progress", "--checkpoint-every", "1"]


@pytest.fixture
def toy_env(monkeypatch):
    """Train on the toy env (same contract as the gait env, compiles in seconds)."""
    monkeypatch.setattr(train, "build_env", lambda env_config: ToyReachEnv(exo=env_config.exo))


def _exit_code(argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exit_info:
        train.main(argv)
    captured = capsys.readouterr()
    return exit_info.value.code, captured.out + captured.err


def test_help_mentions_every_flag(capsys):
    code, text = _exit_code(["--help"], capsys)
    assert code == 0
    flags = {s for action in train.build_parser()._actions for s in action.option_strings}
    assert {
        "--stage",
        "--alpha",
        "--exo",
        "--no-exo",
        "--init-checkpoint",
        "--study",
        "--preset",
        "--steps",
    } <= flags
    assert {
        "--num-envs",
        "--seed",
        "--output-dir",
        "--impl",
        "--checkpoint-every",
        "--resume",
        "--overwrite",
    } <= flags
    assert "--episode-length" in flags
    for flag in flags:
        assert re.search(rf"(^|[\s,\[]){re.escape(flag)}\b", text), flag


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--alpha", "1.5"], "argument --alpha: 1.5 is outside (0, 1]"),
        (["--alpha", "0"], "argument --alpha: 0 is outside (0, 1]"),
        (["--alpha", "strong"], "argument --alpha: 'strong' is not a number"),
        (["--steps", "-5"], "argument --steps: '-5' must be a positive integer"),
        (["--steps", "1.5"], "argument --steps: '1.5' must be a positive integer"),
        (["--num-envs", "0"], "argument --num-envs: '0' must be a positive integer"),
        (["--seed", "-1"], "argument --seed: '-1' must be >= 0"),
        (["--checkpoint-every", "0"], "argument --checkpoint-every: '0' must be a positive integer"),
        (["--stage", "healthy"], "argument --stage: invalid choice: 'healthy'"),
        (["--preset", "huge"], "argument --preset: invalid choice: 'huge'"),
        (["--impl", "cuda"], "argument --impl: invalid choice: 'cuda'"),
        (["--stage", "baseline", "--alpha", "0.5"], "stage 'baseline' trains the healthy model"),
        (["--exo"], "got alpha=1.0, exo=True"),
        (["--stage", "weakness"], "needs --init-checkpoint PATH"),
        (
            ["--stage", "exo", "--no-exo", "--init-checkpoint", "."],
            "stage 'exo' needs exo=True, got exo=False",
        ),
        (["--stage", "weakness", "--init-checkpoint", "."], "no checkpoint in"),
        (["--init-checkpoint", "/no/such/run"], "checkpoint '/no/such/run' does not exist"),
        (
            ["--ppo", "minibatch_size=48"],
            "minibatch_size=48 must divide num_envs * unroll_length = 8 * 16 = 128",
        ),
        (["--ppo", "learning_rate=-1"], "learning_rate=-1; must be > 0"),
        (["--ppo", "lerning_rate=1e-4"], "--ppo lerning_rate: no field 'lerning_rate'"),
        (["--ppo", "gamma"], "argument --ppo: 'gamma' is not FIELD=VALUE"),
        (["--env", "critic_obs=secret"],
         "critic_obs must be one of ('state', 'privileged', 'termination'), got 'secret'"),
        (["--env", "reward.qpos=-1"], "reward weight qpos must be >= 0, got -1"),
        (
            ["--episode-length", "20", "--env", "episode_length=30"],
            "--episode-length 20 and --env episode_length=30 differ; give one of them",
        ),
        (
            ["--ppo", "episode_length=20"],
            "--ppo episode_length: that field is now env.episode_length; set it with "
            "--env episode_length=VALUE",
        ),
        (
            ["--ppo", "critic_hidden_sizes=[8]"],
            "--ppo critic_hidden_sizes: that field is now ppo.network.critic_hidden_sizes; set it with "
            "--ppo network.critic_hidden_sizes=VALUE",
        ),
        (
            ["--env", "model.timestep=0.001"],
            "--env model.timestep: that field is now env.sim_dt; set it with --env sim_dt=VALUE",
        ),
        (["--ppo", 'network.activation="sigmoid"'], "activation='sigmoid'; allowed: ['elu', 'gelu', 'relu'"),
        (["--resume", "--overwrite"], "--resume and --overwrite exclude each other"),
        (["--study", "--alpha", "0.5"], "--study runs every stage itself; it takes no --alpha"),
        (["--transfer-steps", "100"], "--transfer-steps only applies to --study"),
        (["--devices", "0"], "argument --devices: '0' must be a positive integer or 'all'"),
        (["--devices", "two"], "argument --devices: 'two' must be a positive integer or 'all'"),
        (["--devices", "3"], "--devices 3: ppo.num_envs=8 is not divisible by 3; each device needs an equal"),
        (
            ["--num-envs", "6", "--ppo", "minibatch_size=3", "--devices", "2"],
            "--devices 2: ppo.minibatch_size=3 is not divisible by 2",
        ),
        (["--study", "--devices", "3"], "--devices 3: ppo.num_envs=8 is not divisible by 3"),
        # More devices than any test machine has; 64 divides the envs and the minibatch.
        (["--num-envs", "64", "--devices", "64"], "--devices 64: only "),
    ],
)
def test_bad_input_exits_2_naming_the_value(argv, fragment, capsys, tmp_path):
    code, text = _exit_code([*argv, "--output-dir", str(tmp_path / "run"), "--no-progress"], capsys)
    assert code == 2
    assert fragment in text, text
    assert "Traceback" not in text
    # One line of error after argparse's usage lines.
    assert len([line for line in text.splitlines() if "error:" in line]) == 1
    assert not (tmp_path / "run").exists()


def test_runs_resumes_and_refuses_to_overwrite(toy_env, capsys, tmp_path):
    run_dir = tmp_path / "baseline"
    assert train.main([*FAST, "--output-dir", str(run_dir)]) == 0
    rows = checkpoint.read_progress(run_dir)
    assert [row["iteration"] for row in rows] == [1, 2]
    assert checkpoint.resolve_checkpoint(run_dir) == (run_dir / "checkpoints", 2)
    capsys.readouterr()

    code, text = _exit_code([*FAST, "--output-dir", str(run_dir)], capsys)
    assert code == 2 and "already holds a run (stage baseline, iteration 2/2); pass --resume" in text

    code, text = _exit_code(
        [*FAST, "--output-dir", str(run_dir), "--resume", "--ppo", "num_epochs=3"], capsys
    )
    assert code == 2 and "differing fields: ppo.num_epochs: stored 2, requested 3" in text

    # --resume with more steps extends the run; the log continues.
    assert train.main([*FAST, "--output-dir", str(run_dir), "--resume", "--steps", "384"]) == 0
    assert [row["iteration"] for row in checkpoint.read_progress(run_dir)] == [1, 2, 3]

    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "thesis.tex").write_text("keep me")
    code, text = _exit_code([*FAST, "--output-dir", str(tmp_path / "elsewhere"), "--overwrite"], capsys)
    assert code == 2 and "holds no mjx_gait run; refusing" in text
    assert (tmp_path / "elsewhere" / "thesis.tex").exists()

    assert train.main([*FAST, "--output-dir", str(run_dir), "--overwrite"]) == 0
    assert [row["iteration"] for row in checkpoint.read_progress(run_dir)] == [1, 2]


def test_unreadable_init_checkpoint_exits_2(toy_env, capsys, tmp_path):
    broken = tmp_path / "broken" / "checkpoints" / "5"
    broken.mkdir(parents=True)
    (broken / "params").write_text("not a checkpoint")
    code, text = _exit_code(
        [*FAST, "--stage", "weakness", "--init-checkpoint", str(broken), "--output-dir", str(tmp_path / "w")],
        capsys,
    )
    assert code == 2 and "is damaged" in text and str(broken) in text and "Traceback" not in text


def test_study_runs_every_stage_and_skips_finished_ones_on_rerun(toy_env, capsys, tmp_path):
    study_dir = tmp_path / "study"
    argv = ["--study", *FAST, "--transfer-steps", "128", "--output-dir", str(study_dir)]
    assert train.main(argv) == 0
    out = capsys.readouterr().out
    stages = ["baseline", "weakness_0.75", "weakness_0.50", "weakness_0.25", "exo_0.50"]
    for name in stages:
        metadata = checkpoint.latest_metadata(study_dir / name)
        assert metadata["finished"], name
    assert checkpoint.latest_metadata(study_dir / "baseline")["iteration"] == 2
    assert checkpoint.latest_metadata(study_dir / "exo_0.50")["iteration"] == 1
    # Each transfer names its source; the exo stage starts from weakness 0.5 with a fresh exo actor.
    assert out.count(f"transfer from {study_dir / 'baseline' / 'checkpoints' / '2'}") == 3
    assert f"transfer from {study_dir / 'weakness_0.50' / 'checkpoints' / '1'}" in out
    assert "newly initialized: exo" in out
    assert set(checkpoint.restore_networks(study_dir / "exo_0.50").params) == {"human", "exo", "critic"}

    assert train.main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("already finished") == len(stages)


_TOY_CLI = (
    "import sys; sys.path.insert(0, {tests!r}); from toy_env import ToyReachEnv; from mjx_gait import train; "
    "train.build_env = lambda c: ToyReachEnv(exo=c.exo); sys.exit(train.main(sys.argv[1:]))"
)


def _toy_cli(*argv):
    import subprocess
    import sys
    from pathlib import Path

    code = _TOY_CLI.format(tests=str(Path(__file__).parent))
    return subprocess.Popen([sys.executable, "-c", code, *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_signal_stops_after_the_iteration_with_a_checkpoint_that_resumes(signame, tmp_path):
    import signal
    import time

    run_dir = tmp_path / "run"
    # 10M env steps: far more than the test lets it run; checkpoints only every 1000 iterations.
    proc = _toy_cli("--steps", "1e7", "--no-progress", "--checkpoint-every", "1000",
                    "--output-dir", str(run_dir))
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if (run_dir / checkpoint.PROGRESS_CSV).is_file() and len(checkpoint.read_progress(run_dir)) >= 3:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()[0]
    proc.send_signal(getattr(signal, signame))
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + getattr(signal, signame), out
    assert f"stopped ({signame})" in out and "plus --resume" in out and "Traceback" not in out
    directory, step = checkpoint.resolve_checkpoint(run_dir)
    rows = checkpoint.read_progress(run_dir)
    assert step == rows[-1]["iteration"] >= 3  # the checkpoint is of the last logged iteration
    # Resume to two more iterations and finish normally.
    target = int(rows[-1]["env_steps"]) + 2 * 128
    proc = _toy_cli("--steps", str(target), "--no-progress", "--output-dir", str(run_dir), "--resume")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    assert "resuming at iteration" in out
    assert [r["iteration"] for r in checkpoint.read_progress(run_dir)] == list(range(1, step + 3))


def test_time_budget_stops_with_a_checkpoint_and_exit_3(toy_env, capsys, tmp_path):
    run_dir = tmp_path / "run"
    # A budget that ends after the first iteration (the toy compiles in seconds, iterates in ms).
    code = train.main(["--steps", "1e7", "--no-progress", "--checkpoint-every", "1000", "--max-minutes",
                       "0.0001", "--output-dir", str(run_dir)])
    text = capsys.readouterr().out
    assert code == train.EXIT_TIME_BUDGET == 3
    assert "stopped (time budget) at iteration 1/" in text
    assert checkpoint.resolve_checkpoint(run_dir)[1] == 1
    code, text = _exit_code(["--max-minutes", "0", "--output-dir", str(run_dir)], capsys)
    assert code == 2 and "'0' must be a positive number" in text


def test_failed_transfer_or_resume_changes_nothing_on_disk(toy_env, capsys, tmp_path):
    base = tmp_path / "baseline"
    assert train.main([*FAST, "--output-dir", str(base)]) == 0
    capsys.readouterr()
    # A transfer that cannot work (networks built differently) fails before the run folder exists,
    # so the same command fails the same way again instead of meeting a stub run.
    exo = tmp_path / "exo"
    argv = [*FAST, "--stage", "exo", "--init-checkpoint", str(base), "--ppo", "network.activation=\"relu\"",
            "--output-dir", str(exo)]
    for _ in range(2):
        code, text = _exit_code(argv, capsys)
        assert code == 2 and "ppo.network.activation: stored 'tanh', this run 'relu'" in text
        assert not exo.exists()
    # A refused resume leaves the stored run config byte for byte.
    stored = (base / checkpoint.RUN_CONFIG).read_bytes()
    code, text = _exit_code([*FAST, "--output-dir", str(base), "--resume", "--ppo", "num_epochs=3"], capsys)
    assert code == 2 and "differing fields" in text
    assert (base / checkpoint.RUN_CONFIG).read_bytes() == stored


def test_diverging_training_stops_and_keeps_the_last_good_checkpoint(toy_env, capsys, monkeypatch, tmp_path):
    import jax
    import jax.numpy as jnp

    from mjx_gait import ppo

    real = ppo.make_ppo

    def poisoned(env, config, *args, **kwargs):
        init_fn, update_fn = real(env, config, *args, **kwargs)

        def update(state):
            state, metrics = update_fn(state)
            bad = state.iteration >= 3  # the third iteration leaves NaN parameters
            params = jax.tree.map(lambda x: jnp.where(bad, jnp.nan, x), state.params)
            return state.replace(params=params), metrics

        return init_fn, jax.jit(update)

    monkeypatch.setattr(train.ppo, "make_ppo", poisoned)
    run_dir = tmp_path / "run"
    code = train.main(["--steps", "640", "--no-progress", "--checkpoint-every", "2",
                       "--output-dir", str(run_dir)])
    err = capsys.readouterr().err
    assert code == 1
    assert "training diverged at iteration 3: the parameters not finite" in err
    assert "last good checkpoint is" in err and "checkpoints/2" in err and "Traceback" not in err
    assert checkpoint.resolve_checkpoint(run_dir)[1] == 2
    assert [r["iteration"] for r in checkpoint.read_progress(run_dir)] == [1, 2]


def test_time_budget_does_not_count_the_compiling_iteration(tmp_path):
    """The first iteration's compile time must not set the margin the budget keeps for the next ones:
    with a 1 s first iteration, 0.05 s later ones and a 3 s budget, the loop runs to within a few later
    iterations of the budget (counting the compile, it would stop 1.5 s early)."""
    import time

    from tqdm import tqdm

    calls = []

    def update(state):
        time.sleep(1.0 if not calls else 0.05)
        calls.append(state)
        return state + 1, {}

    started = time.perf_counter()
    state, iteration, _, _, stopped = train.run_iterations(
        update, 0, iteration=0, total=10_000, checkpoint_every=10_000, started=started, max_minutes=3.0 / 60,
        bar=tqdm(disable=True), bar_steps=1, host_metrics=dict, check=lambda s, m, i: None,
        record=lambda s, i, m, e: None, save=lambda s, finished: None, on_iteration=None)
    took = time.perf_counter() - started
    assert stopped == "time budget" and state == iteration == len(calls)
    assert 2.5 < took < 3.1, took  # counting the compile: 1.5 s
