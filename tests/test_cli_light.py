"""What both CLIs do before and around the heavy imports: argument errors without jax, import-time settings
made through hooks (XLA:CPU dispatch, the missing-warp lines), MuJoCo's warnings kept out of the output and
of MUJOCO_LOG.TXT, evaluate's --overwrite, the compilation cache, and the config type checks of --env/--ppo.

Subprocesses run with this checkout first on PYTHONPATH and a temporary folder as cwd, so what they print
and leave behind is what a user would see.
"""

import dataclasses
import functools
import gzip
import json
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

import mjx_gait
from mjx_gait import _cli, config, metrics, ppo, train
from mjx_gait import env as env_lib
from mjx_gait import evaluate as ev

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("jax", "jaxlib", "brax", "flax", "mujoco", "mujoco.mjx", "optax", "orbax")


def _python(args, cwd, extra_env=None, timeout=300) -> tuple[subprocess.CompletedProcess, float]:
    env = dict(os.environ)
    env.update({"PYTHONPATH": str(ROOT), **(extra_env or {})})
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    return proc, time.perf_counter() - t0


def test_cli_names_match_the_library():
    assert _cli.STAGES == config.STAGES
    assert _cli.IMPLS == env_lib.IMPLS
    assert _cli.PRESETS == tuple(sorted(ppo.PRESETS)) == tuple(sorted(config.PRESET_EPISODE_LENGTHS))
    assert _cli.POLICIES == tuple(sorted(ev.POLICIES))
    assert ev.parse_sweep is _cli.parse_sweep and train.build_parser is _cli.train_parser


def test_cli_defaults_are_read_from_the_dataclasses():
    defaults = config.RunConfig()
    args = _cli.train_parser().parse_args([])
    assert (args.stage, args.seed, args.checkpoint_every, args.keep_checkpoints) == (
        defaults.stage, defaults.seed, defaults.checkpoint_every, defaults.keep_checkpoints
    )
    assert args.full_checkpoints == defaults.checkpoint_env_state
    assert ppo.PRESETS[args.preset] == defaults.ppo
    # evaluate: None until the heavy side reads metrics.MetricsConfig.
    args = _cli.evaluate_parser().parse_args(["--policy", "zero", "--output-dir", "out"])
    assert args.steady_state is None


def test_evaluate_steady_state_defaults_to_the_metrics_config(tmp_path, monkeypatch, capsys):
    seen = []
    monkeypatch.setattr(ev, "_sources", lambda args, parser: [])
    monkeypatch.setattr(ev, "write_results", lambda *a, **k: seen.append(a) or {})
    monkeypatch.setattr(ev, "evaluate", lambda *a, **k: pytest.fail("no source, no evaluation"))
    assert ev.DEFAULT_METRICS == metrics.MetricsConfig()
    monkeypatch.setattr(ev, "DEFAULT_METRICS", metrics.MetricsConfig(steady_state_start=1.5))
    code, text = _exit(ev.main, ["--policy", "zero", "--seconds", "1", "--output-dir", str(tmp_path)], capsys)
    assert code == 2 and "--steady-state 1.5: must be >= 0 and below --seconds 1.0" in text
    assert ev.main(["--policy", "zero", "--seconds", "2", "--output-dir", str(tmp_path)]) == 0


def test_evaluate_min_swing_reaches_the_metrics_and_bad_values_are_refused(tmp_path, monkeypatch, capsys):
    seen = []
    timing = ev.EvalTiming(0.0, False, 1.0, 1.0, 1.0, 1, "cpu")

    def fake_evaluate(*args, metrics_config, **kwargs):
        seen.append(metrics_config)
        return types.SimpleNamespace(timing=timing, conditions=())

    monkeypatch.setattr(ev, "_sources", lambda args, parser: [("zero", "cfg", None, "zero")])
    monkeypatch.setattr(ev, "GaitEnv", lambda cfg: object())
    monkeypatch.setattr(ev, "POLICIES", {"zero": lambda env: None})
    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    monkeypatch.setattr(ev, "write_results", lambda *a, **k: {})
    base = ["--policy", "zero", "--seconds", "4", "--output-dir", str(tmp_path)]
    assert ev.main(base) == 0 and ev.main([*base, "--min-swing", "0"]) == 0
    assert [c.min_swing_time for c in seen] == [metrics.MetricsConfig().min_swing_time, 0.0]
    assert seen[1] == dataclasses.replace(seen[0], min_swing_time=0.0)
    for bad in ("-0.05", "nan", "0.3"):
        code, text = _exit(ev.main, [*base, "--min-swing", bad], capsys)
        assert code == 2 and f"--min-swing {float(bad)}: must be >= 0 and below 0.3 s" in text
    assert len(seen) == 2


@pytest.mark.parametrize(
    "module, argv, fragment",
    [
        ("mjx_gait.train", ["--seed", "-1"], "argument --seed: '-1' must be >= 0"),
        ("mjx_gait.train", ["--devices", "0"], "argument --devices: '0' must be a positive integer or 'all'"),
        ("mjx_gait.train", ["--stage", "exo"], "--stage exo needs --init-checkpoint PATH"),
        ("mjx_gait.train", ["--init-checkpoint", "/no/such/run"], "checkpoint '/no/such/run' does not exist"),
        ("mjx_gait.evaluate", ["--policy", "zero", "--n-envs", "0", "--output-dir", "out"], "--n-envs 0"),
    ],
)
def test_argument_errors_come_before_the_heavy_imports(module, argv, fragment, tmp_path):
    proc, seconds = _python(["-m", module, *argv], tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert fragment in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()
    # The same check in one process: nothing heavy was imported (a heavy import takes 5-20 s here).
    main = "train_main" if module.endswith("train") else "evaluate_main"
    script = (
        "import sys\nfrom mjx_gait import _cli\n"
        f"try:\n    _cli.{main}({argv!r})\nexcept SystemExit as e:\n    print('exit', e.code)\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    )
    proc, _ = _python(["-c", script], tmp_path)
    assert proc.stdout.split("\n")[:2] == ["exit 2", "[]"], proc.stdout + proc.stderr
    assert seconds < 5.0, f"{seconds:.1f} s to an argument error"


def test_import_mjx_gait_is_light_and_keeps_its_api(tmp_path):
    script = (
        "import sys, mjx_gait\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
        "print(callable(mjx_gait.build_model), callable(mjx_gait.make_env), mjx_gait.__version__)"
    )
    proc, _ = _python(["-c", script], tmp_path)
    assert proc.stdout.splitlines() == ["[]", f"True True {mjx_gait.__version__}"], proc.stderr


def _import_in_a_fresh_process(script, env, unset, tmp_path):
    """`script` (which imports mjx_gait) in a new interpreter, with `unset` removed from this one's env."""
    base = {k: v for k, v in os.environ.items() if k not in unset}
    return subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True,
                          env={**base, "PYTHONPATH": str(ROOT), **env}, timeout=120)


@pytest.mark.parametrize(
    "env, expected",
    [
        ({}, "1"),  # jaxlib 0.10.x here: one pool thread (issue 18)
        ({"PJRT_NPROC": "3"}, "3"),  # the user's choice is kept
        ({"JAX_PLATFORMS": "cuda"}, "None"),  # an accelerator client: not sized
    ],
)
def test_import_sizes_the_cpu_pool_on_the_deadlocking_jaxlibs(env, expected, tmp_path):
    if not (0, 10, 0) <= mjx_gait._jaxlib_version() < (0, 11, 1):
        expected = env.get("PJRT_NPROC", "None")
    script = "import os, sys, mjx_gait\nprint(os.environ.get('PJRT_NPROC'), 'jaxlib' in sys.modules)"
    proc = _import_in_a_fresh_process(script, env, ("PJRT_NPROC", "NPROC", "JAX_PLATFORMS"), tmp_path)
    assert proc.stdout.split() == [expected, "False"], proc.stderr


@pytest.mark.parametrize(
    "env, expected",
    [
        ({}, "--xla_cpu_use_fusion_emitters=false"),  # jaxlib 0.10.x, CPU only: the faster emitters
        ({"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
         "--xla_force_host_platform_device_count=2 --xla_cpu_use_fusion_emitters=false"),  # appended
        ({"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"}, "--xla_cpu_use_fusion_emitters=true"),  # kept
        ({"JAX_PLATFORMS": "cuda"}, ""),  # an accelerator client: untouched
    ],
)
def test_import_picks_the_cpu_emitters_only_where_the_flag_is_known(env, expected, tmp_path):
    if not (0, 10, 0) <= mjx_gait._jaxlib_version() < (0, 11, 0):
        expected = env.get("XLA_FLAGS", "")
    script = "import os, mjx_gait\nprint(repr(os.environ.get('XLA_FLAGS', '')))"
    proc = _import_in_a_fresh_process(script, env, ("XLA_FLAGS", "JAX_PLATFORMS"), tmp_path)
    assert proc.stdout.strip() == repr(expected), proc.stderr


_BUILD = """
import logging, sys
{block}
import mjx_gait
m = mjx_gait.build_model(exo=True)
import mjx_gait.env, mujoco
print("nu", m.nu, "handler restored", mujoco.get_mju_user_warning() is None)
"""


def test_model_build_without_warp_prints_nothing_and_leaves_no_log(tmp_path):
    # warp-lang absent (as in a plain install; this venv has it for the warp tests).
    proc, _ = _python(["-c", _BUILD.format(block="sys.modules['warp'] = None")], tmp_path)
    assert proc.returncode == 0, proc.stderr
    output = proc.stdout + proc.stderr
    assert proc.stdout.strip() == "nu 27 handler restored True", output
    for noise in ("Failed to import", "empty prefix", "WARNING"):
        assert noise not in output, output
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()

    # The lines are at debug level, for whoever asks for them.
    block = (
        "sys.modules['warp'] = None\nlogging.basicConfig(level=logging.DEBUG, format='%(name)s: %(message)s')"
    )
    proc, _ = _python(["-c", _BUILD.format(block=block)], tmp_path)
    assert "mjx_gait._import_hooks: Failed to import warp:" in proc.stderr
    assert "mjx_gait.model: MuJoCo: Attaching a spec with an empty prefix" in proc.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_a_broken_warp_install_still_reports_itself(tmp_path):
    broken = tmp_path / "site" / "warp"
    broken.mkdir(parents=True)
    (broken / "__init__.py").write_text("raise ImportError('broken warp for this test')\n")
    env = {"PYTHONPATH": f"{tmp_path / 'site'}{os.pathsep}{ROOT}"}
    proc, _ = _python(["-c", "import mjx_gait, mujoco.mjx"], tmp_path, env)
    assert "Failed to import warp: broken warp for this test" in proc.stdout


def test_mujoco_warnings_while_building_are_logged_not_written(tmp_path, monkeypatch, caplog):
    import mujoco

    from mjx_gait import model

    monkeypatch.chdir(tmp_path)
    parent, child = mujoco.MjSpec(), mujoco.MjSpec()
    child.worldbody.add_body(name="b")
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><freejoint/><geom size='1'/></body></worldbody></mujoco>"
    )
    d = mujoco.MjData(m)
    d.qpos[0] = float("nan")
    with caplog.at_level("DEBUG", logger="mjx_gait.model"), model.mujoco_warnings_logged():
        parent.attach(child, prefix="", frame=parent.worldbody.add_frame())  # expected: debug
        mujoco.mj_checkPos(m, d)  # any other: warning
    records = [(r.levelname, r.getMessage()) for r in caplog.records]
    assert records[0][0] == "DEBUG" and "empty prefix" in records[0][1], records
    assert records[1][0] == "WARNING" and "QPOS" in records[1][1], records
    assert mujoco.get_mju_user_warning() is None and not (tmp_path / "MUJOCO_LOG.TXT").exists()


def _exit(main, argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as info:
        main(argv)
    captured = capsys.readouterr()
    return info.value.code, captured.out + captured.err


def test_evaluate_refuses_a_folder_with_results_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "eval"
    out.mkdir()
    (out / "results.json").write_text('{"mine": 1}')
    (out / "per_env.npz").write_bytes(b"old")
    code, text = _exit(ev.main, ["--policy", "zero", "--output-dir", str(out)], capsys)
    assert code == 2 and "Traceback" not in text
    assert (
        f"output directory {str(out)!r} already holds evaluation results (per_env.npz, results.json)" in text
    )
    assert "pass --overwrite to replace them" in text
    assert (out / "results.json").read_text() == '{"mine": 1}'

    (tmp_path / "file").write_text("x")
    code, text = _exit(ev.main, ["--policy", "zero", "--output-dir", str(tmp_path / "file")], capsys)
    assert code == 2 and "is a file" in text


def test_remove_results_deletes_only_what_an_evaluation_writes(tmp_path):
    names = ["results.json", "conditions.json", "per_env.npz", "table1.md", "table1.csv",
             "fig2_joint_angles.png", "fig5_exo_torque_alpha_0.50_exo.png", "alpha_sweep.png",
             "video_alpha_1.00.mp4", "video_alpha_0.50.gif"]  # fmt: skip
    for name in [*names, "notes.txt", "my_fig.png"]:
        (tmp_path / name).write_text("x")
    (tmp_path / "fig9_dir.png").mkdir()
    assert _cli.existing_results(tmp_path) == sorted(names)
    _cli.remove_results(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig9_dir.png", "my_fig.png", "notes.txt"]


_CACHE = """
from mjx_gait import _cli
import jax
{before}
_cli.enable_compilation_cache()
print(jax.config.jax_compilation_cache_dir)
"""


def test_enable_compilation_cache(tmp_path):
    env = {"JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache")}
    proc, _ = _python(["-c", _CACHE.format(before="")], tmp_path, env)
    assert proc.stdout.strip() == str(tmp_path / "cache"), proc.stderr
    # A cache set already (by a test suite, a notebook) is kept.
    before = f"jax.config.update('jax_compilation_cache_dir', {str(tmp_path / 'mine')!r})"
    proc, _ = _python(["-c", _CACHE.format(before=before)], tmp_path, env)
    assert proc.stdout.strip() == str(tmp_path / "mine"), proc.stderr


_STOP_AT_EVALUATE = """
import sys, jax
import mjx_gait.evaluate as ev

def stop(*args, **kwargs):
    print("cache", jax.config.jax_compilation_cache_dir)
    sys.exit(0)

ev.evaluate = stop
ev.main(["--policy", "zero", "--output-dir", {out!r}])
"""


def test_evaluate_uses_the_compilation_cache(tmp_path):
    # Stop at the first evaluation, after the env is built: the cache must be set by then.
    script = _STOP_AT_EVALUATE.format(out=str(tmp_path / "out"))
    proc, _ = _python(["-c", script], tmp_path, {"JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache")})
    assert proc.stdout.strip().splitlines()[-1] == f"cache {tmp_path / 'cache'}", proc.stdout + proc.stderr


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (
            ["--env", "target_speed=fast"],
            "invalid env config: target_speed='fast': expected number, got string",
        ),
        (["--env", "exo=1"], "exo=1: expected true or false, got integer"),
        (["--env", "episode_length=true"], "episode_length=True: expected integer, got true/false"),
        (["--env", "reward.qpos=high"], "reward.qpos='high': expected number, got string"),
        (
            ["--env", 'reward.qpos_joint_weights=[1, "a"]'],
            "reward.qpos_joint_weights[1]='a': expected number",
        ),
        (["--env", "reward=3"], "reward=3: expected RewardConfig object, got integer"),
        (["--env", "reference=3"], "reference=3: expected string or null, got integer"),
        (["--env", "alpha=weak"], "alpha='weak': expected number or [[string, number], ...], got string"),
        (["--ppo", "num_epochs=2.5"], "invalid PPO config: num_epochs=2.5: expected integer, got number"),
        (["--ppo", "anneal_learning_rate=1"], "anneal_learning_rate=1: expected true or false, got integer"),
        (["--ppo", "max_grad_norm=big"], "max_grad_norm='big': expected number or null, got string"),
        (
            ["--ppo", "network.critic_hidden_sizes=64"],
            "network.critic_hidden_sizes=64: expected [integer, ...], got integer",
        ),
        (
            ["--ppo", 'network.actor_hidden_sizes={"human": [64, "x"]}'],
            "network.actor_hidden_sizes.human[1]='x': expected integer",
        ),
        (["--ppo", "network=3"], "network=3: expected NetworkConfig object, got integer"),
    ],
)
def test_override_types_are_named(argv, fragment, tmp_path, capsys):
    code, text = _exit(train.main, [*argv, "--output-dir", str(tmp_path / "run"), "--no-progress"], capsys)
    assert code == 2 and fragment in text, text
    assert "Traceback" not in text and not (tmp_path / "run").exists()


def test_overrides_of_the_right_type_are_accepted():
    base = config.to_dict(env_lib.EnvConfig())
    cfg = config.from_dict(
        env_lib.EnvConfig,
        {**base, "target_speed": 1, "episode_length": 3e2, "alpha": {"soleus_r": 0.5}, "reference": None},
    )
    assert cfg.target_speed == 1
    assert cfg.episode_length == 300 and isinstance(cfg.episode_length, int)
    assert cfg.alpha == (("soleus_r", 0.5),)
    tiny = config.to_dict(ppo.PRESETS["tiny"])
    ppo_cfg = config.from_dict(
        ppo.PPOConfig,
        {**tiny, "max_grad_norm": None, "network": {**tiny["network"], "critic_hidden_sizes": [8]}},
    )
    assert ppo_cfg.max_grad_norm is None and ppo_cfg.network.critic_hidden_sizes == (8,)


def test_resume_into_an_empty_folder_says_it_starts_a_new_run(tmp_path, capsys, monkeypatch):
    calls = []
    done = types.SimpleNamespace(stopped=None)  # what main reads of a StageResult
    monkeypatch.setattr(train, "train_stage",
                        lambda run, run_dir, **kw: calls.append((Path(run_dir), kw)) or done)
    new = tmp_path / "new"
    assert train.main(["--resume", "--no-progress", "--output-dir", str(new)]) == 0
    assert f"{new}: --resume found no run there; starting a new run" in capsys.readouterr().out
    assert calls[0][0] == new and calls[0][1]["resume"] is True

    held = tmp_path / "held"
    held.mkdir()
    (held / "run_config.json").write_text(json.dumps({}))
    assert train.main(["--resume", "--no-progress", "--output-dir", str(held)]) == 0
    assert "starting a new run" not in capsys.readouterr().out


SWEEP_FILES = sorted((ROOT / "benchmarks" / "sweeps").glob("*.json"))


@pytest.mark.parametrize("path", SWEEP_FILES, ids=lambda p: p.name)
def test_committed_sweep_variants_build_their_configs(path):
    """Every variant of a committed sweep is a valid train command line: its --env/--ppo fields exist and
    take their values (a typo would otherwise surface only on the GPU machine, after the install)."""
    variants = json.loads(path.read_text())
    assert variants and all(isinstance(v, list) for v in variants.values())
    for name, argv in variants.items():
        args = _cli.train_parser().parse_args([*argv, "--output-dir", "unused"])
        alpha, exo = train.STAGE_DEFAULTS[args.stage]  # the variant's own stage (the exo's needs exo=True)
        alpha = (args.alphas or [alpha if args.alpha is None else args.alpha])[0]
        exo = exo if args.exo is None else args.exo
        ppo_config = train._ppo_config(args, steps=args.steps)
        run = train._make_run_config(args, ppo_config, args.stage, alpha, exo, args.init_checkpoint)
        for section, overrides in ((run.env, args.env), (run.ppo, args.ppo)):
            for field, value in overrides:  # dotted names (reward.qpos) reach nested configs
                got = functools.reduce(getattr, field.split("."), section)
                value = tuple(value) if isinstance(value, list) else value  # configs hold tuples
                assert got == value, (path.name, name, field)


def test_sweep_only_runs_the_named_variants_and_names_an_unknown_one(tmp_path, monkeypatch):
    from benchmarks import sweep

    variants = tmp_path / "v.json"
    variants.write_text(json.dumps({"a": ["--preset", "tiny"], "b": ["--seed", "1"], "c": []}))
    calls = []
    monkeypatch.setattr(sweep.subprocess, "call", lambda command, **kw: calls.append(command) or 0)
    root = tmp_path / "root"
    assert sweep.main(["run", "--variants", str(variants), "--root", str(root), "--only", "c,a"]) == 0
    assert [c[c.index("--output-dir") + 1] for c in calls] == [str(root / "c"), str(root / "a")]
    assert calls[1][calls[1].index("mjx_gait.train") + 1 :][:2] == ["--preset", "tiny"]
    # collect/plot read the root's own list: what ran there, this call and earlier ones.
    assert list(json.loads((root / "variants.json").read_text())) == ["c", "a"]
    assert sweep.main(["run", "--variants", str(variants), "--root", str(root), "--only", "b"]) == 0
    assert calls[-1][calls[-1].index("--output-dir") + 1] == str(root / "b") and len(calls) == 3
    assert list(json.loads((root / "variants.json").read_text())) == ["c", "a", "b"]
    with pytest.raises(SystemExit) as exc:
        sweep.main(["run", "--variants", str(variants), "--root", str(root), "--only", "a,anyadapt"])
    assert "does not hold ('anyadapt'); it holds a, b, c" in str(exc.value)
    with pytest.raises(SystemExit, match="--only ',' names no variant; it holds a, b, c"):
        sweep.main(["run", "--variants", str(variants), "--root", str(root), "--only", ","])
    assert len(calls) == 3  # a refused call trains nothing
    # Milestones for benchmarks.trajectory: every 100 iterations by default, 0 for none, and only where
    # checkpoints are written.
    assert calls[0][calls[0].index("--keep-every") + 1] == "100"
    assert sweep.main(["run", "--variants", str(variants), "--root", str(root), "--only", "b",
                       "--keep-every", "0"]) == 0
    assert "--keep-every" not in calls[-1]
    with pytest.raises(SystemExit, match=r"--keep-every 30: must be 0 or a positive multiple of "
                                         r"--checkpoint-every \(20\)"):
        sweep.main(["run", "--variants", str(variants), "--root", str(root), "--keep-every", "30"])
    assert len(calls) == 4


def test_sweep_summary_is_the_mean_of_the_last_ten_iterations_with_dashes_for_missing_columns(tmp_path):
    from benchmarks import sweep

    # 12 iterations: the window is iterations 3-12, so a column equal to the iteration has mean 7.5.
    cols = ("iteration", "env_steps", "episode/length", "env/knee_stop", "schedule/max_joint_error",
            "steps_per_s")
    lines = [",".join(cols)]
    lines += [f"{i},{i * 1000},{i},{0.1 * i},{1.2 - 0.01 * i},{100 * i}" for i in range(1, 13)]
    (tmp_path / "curric.csv").write_text("\n".join(lines) + "\n")
    older = [",".join(cols[:3])] + [f"{i},{i * 1000},{2 * i}" for i in range(1, 13)]
    (tmp_path / "older.csv").write_text("\n".join(older) + "\n")
    sweep.plot(tmp_path)
    table = [[c.strip() for c in line.strip("|").split("|")]
             for line in (tmp_path / "summary.md").read_text().splitlines() if line.startswith("| ")]
    header, rows = table[0], {row[0]: row for row in table[1:]}
    curric = dict(zip(header, rows["curric"], strict=True))
    assert curric["iterations"] == "12" and curric["env steps"] == "0.0M"
    assert curric["episode length"] == "7.5" and curric["knee stop"] == "0.750"
    assert curric["tolerance (rad)"] == f"{1.2 - 0.075:.3f}" and curric["steps/s"] == "750"
    older = dict(zip(header, rows["older"], strict=True))
    assert older["episode length"] == "15.0"
    assert older["knee stop"] == older["tolerance (rad)"] == older["reward/step"] == "-"


def test_sweep_collect_gives_a_batched_variant_one_curve_per_member_run(tmp_path):
    from benchmarks import sweep

    root = tmp_path / "root"
    (root / "single").mkdir(parents=True)
    (root / "single" / "run_config.json").write_text("{}")
    (root / "single" / "progress.csv").write_text("iteration,env_steps,episode/length\n1,100,5\n2,200,6\n")
    for member, length in (("weakness_0.75_seed0", 7), ("weakness_0.25_seed1", 3)):
        run = root / "batched" / member
        run.mkdir(parents=True)
        (run / "run_config.json").write_text(json.dumps({"member": member}))
        (run / "progress.csv").write_text(f"iteration,env_steps,episode/length\n1,100,{length}\n")
    (root / "batched" / "stray").mkdir()  # no run_config.json: not a member run
    (root / "variants.json").write_text(json.dumps({"single": [], "batched": ["--seeds", "2"]}))
    collected = tmp_path / "out"
    collected.mkdir()
    (collected / "single.csv").write_text("iteration\n1\n")  # an earlier collect's plain copy
    out = sweep.main(
        ["collect", "--root", str(root), "--name", "t", "--device", "cpu", "--out", str(collected)]
    )
    assert out == 0
    assert sorted(p.name for p in collected.glob("*.csv*")) == [
        "batched--weakness_0.25_seed1.csv.gz",
        "batched--weakness_0.75_seed0.csv.gz",
        "single.csv.gz",
    ]
    assert json.loads((collected / "batched--weakness_0.75_seed0.run_config.json").read_text()) == {
        "member": "weakness_0.75_seed0"}
    assert json.loads((collected / "sweep.json").read_text())["iterations"] == {
        "single": 2, "batched--weakness_0.25_seed1": 1, "batched--weakness_0.75_seed0": 1}
    rows = {line.split("|")[1].strip() for line in (collected / "summary.md").read_text().splitlines()
            if line.startswith("| ") and "---" not in line}
    assert {"single", "batched--weakness_0.75_seed0", "batched--weakness_0.25_seed1"} <= rows


def test_sweep_collect_gzips_each_curve_byte_for_byte_and_reproducibly(tmp_path):
    from benchmarks import sweep

    root = tmp_path / "root"
    (root / "v").mkdir(parents=True)
    progress = root / "v" / "progress.csv"
    progress.write_bytes(b"iteration,env_steps,episode/length\r\n1,100,5\n2,200,nan\n3,300,7.25\n")
    (root / "variants.json").write_text(json.dumps({"v": []}))
    for out in ("a", "b"):
        sweep.main(
            ["collect", "--root", str(root), "--name", "t", "--device", "cpu", "--out", str(tmp_path / out)]
        )
    assert gzip.decompress((tmp_path / "a" / "v.csv.gz").read_bytes()) == progress.read_bytes()
    # mtime=0 and no file name in the header: the same curve gives the same bytes.
    assert (tmp_path / "a" / "v.csv.gz").read_bytes() == (tmp_path / "b" / "v.csv.gz").read_bytes()
    assert not (tmp_path / "a" / "v.csv").exists()
    assert repr(sweep.read_csv(tmp_path / "a" / "v.csv.gz")) == repr(sweep.read_csv(progress))  # nan != nan


def test_sweep_plot_reads_a_folder_of_gzipped_and_plain_curves(tmp_path):
    from benchmarks import sweep

    def curve(length):
        return "iteration,env_steps,episode/length\n" + "".join(
            f"{i},{i * 1000},{length}\n" for i in range(1, 13)
        )

    (tmp_path / "old.csv").write_text(curve(4))  # a folder collected before the gzip
    (tmp_path / "new.csv.gz").write_bytes(gzip.compress(curve(9).encode(), mtime=0))
    (tmp_path / "new.run_config.json").write_text("{}")
    assert list(sweep.curve_files(tmp_path)) == ["new", "old"]  # the stem of x.csv.gz is x
    assert sweep.plot(tmp_path) == tmp_path / "overlay.png"
    rows = {
        r[0]: r
        for r in (
            [c.strip() for c in line.strip("|").split("|")]
            for line in (tmp_path / "summary.md").read_text().splitlines()
            if line.startswith("| ") and "---" not in line
        )
    }
    assert rows["old"][3] == "4.0" and rows["new"][3] == "9.0"  # episode length
    assert set(rows) == {"variant", "old", "new"}
    (tmp_path / "old.csv.gz").write_bytes(gzip.compress(curve(4).encode(), mtime=0))
    with pytest.raises(SystemExit, match="holds curve 'old' twice"):
        sweep.plot(tmp_path)
