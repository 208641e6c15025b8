"""scripts/device_sweep.sh carries compiled programs between GPU machines: `follow` packs them for return,
`start` unpacks a carried pack where the next run's caches live. No training runs here (seconds)."""

import os
import subprocess
import sys
import tarfile
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "device_sweep.sh"
LIMIT = 15 * 1024 * 1024


def _run(tmp_path, *args, extra=None):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "WARP_CACHE_PATH")}
    env.update(ROOT=str(tmp_path / "root"), OUT=str(tmp_path / "out"), CACHE=str(tmp_path / "cache"),
               DEVCACHE=str(tmp_path / "carried"),
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}", **(extra or {}))
    (tmp_path / "root").mkdir(exist_ok=True)
    return subprocess.run(["bash", str(SCRIPT), *args], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=120)


def _members(tgz):
    with tarfile.open(tgz) as tar:
        return sorted(m.name.removeprefix("./") for m in tar.getmembers() if m.isfile())


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_follow_packs_each_cache_that_fits_a_returned_file(tmp_path):
    (tmp_path / "cache/jax/xla_gpu_per_fusion_autotune_cache_dir").mkdir(parents=True)
    (tmp_path / "cache/jax/jit_update_fn-abc-cache").write_bytes(b"x" * 1000)
    (tmp_path / "cache/jax/xla_gpu_per_fusion_autotune_cache_dir/entry").write_bytes(b"y")
    (tmp_path / "cache/warp").mkdir(parents=True)
    (tmp_path / "cache/warp/big").write_bytes(os.urandom(LIMIT + 1024))  # incompressible: over the limit

    result = _run(tmp_path, "follow", "0")

    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    assert _members(out / "cache_jax.tgz") == ["jit_update_fn-abc-cache",
                                              "xla_gpu_per_fusion_autotune_cache_dir/entry"]
    assert not (out / "cache_warp.tgz").exists()
    assert "cache_warp.tgz" in result.stdout and "too large to return" in result.stdout


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_start_unpacks_a_carried_cache_where_the_runs_look(tmp_path):
    # A pack as `follow` returns it, carried in DEVCACHE.
    (tmp_path / "cache/jax").mkdir(parents=True)
    (tmp_path / "cache/jax/jit_init_fn-def-cache").write_bytes(b"compiled")
    assert _run(tmp_path, "follow", "0").returncode == 0
    (tmp_path / "carried").mkdir()
    (tmp_path / "out/cache_jax.tgz").rename(tmp_path / "carried/cache_jax.tgz")
    (tmp_path / "cache/jax/jit_init_fn-def-cache").unlink()

    # The variants file does not exist, so the sweep it launches stops at once; the unpack comes first.
    result = _run(tmp_path, "start", str(tmp_path / "none.json"), "1", "t")

    assert (tmp_path / "cache/jax/jit_init_fn-def-cache").read_bytes() == b"compiled"
    assert f"{tmp_path / 'carried/cache_jax.tgz'} -> {tmp_path / 'cache/jax'}" in result.stdout


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_evaluate_runs_issue_12s_evaluation_on_each_checkpointed_run_and_packs_it(tmp_path):
    # A stand-in for `python3 -m mjx_gait.evaluate` that records its arguments and writes a Table 1; the
    # real evaluation is tests/test_evaluate.py's.
    fake = tmp_path / "fake_python"
    fake.write_text(textwrap.dedent(f"""\
        #!{sys.executable}
        import pathlib, sys
        args = sys.argv[1:]
        out = pathlib.Path(args[args.index("--output-dir") + 1])
        out.mkdir(parents=True, exist_ok=True)
        seconds = args[args.index("--seconds") + 1]
        (out / "table1.md").write_text(f"| a | b |\\n| 100% | ours (2/2 envs) | speed {{seconds}} |\\n")
        with open({str(tmp_path / 'calls')!r}, "a") as f:
            f.write(" ".join(args) + "\\n")
        target = args[args.index("--checkpoint" if "--checkpoint" in args else "--study") + 1]
        sys.exit(3 if "broken" in target else 0)
        """))
    fake.chmod(0o755)
    root = tmp_path / "root"
    for name, has_checkpoint in (("walks", True), ("fresh", False), ("broken", True)):
        (root / name / "checkpoints").mkdir(parents=True)
        if has_checkpoint:
            (root / name / "checkpoints" / "12").mkdir()
    # A batched variant (train --alphas 0.75 --seeds 2, and an exo member): evaluated as one study.
    for member in ("weakness_0.75_seed0", "weakness_0.75_seed1", "exo_0.50_seed0"):
        (root / "study" / member / "checkpoints" / "20").mkdir(parents=True)
        (root / "study" / member / "run_config.json").write_text("{}")

    result = _run(tmp_path, "evaluate", "7", extra={"PYTHON": str(fake), "EVAL": str(tmp_path / "eval")})

    assert result.returncode == 0, result.stderr
    calls = (tmp_path / "calls").read_text().splitlines()
    assert len(calls) == 3  # "fresh" has no checkpoint yet
    assert all("-m mjx_gait.evaluate" in c and "--n-envs 32 --seconds 7" in c for c in calls)
    study_call = [c for c in calls if "--study" in c]
    # Its conditions are the ones its members were trained at (tests/test_study.py: `--condition trained`).
    assert study_call == [f"-m mjx_gait.evaluate --study {root}/study/ --condition trained "
                          f"--n-envs 32 --seconds 7 --output-dir {tmp_path}/eval/study --overwrite"]
    assert _members(tmp_path / "out" / "eval_study.tgz") == ["study/table1.md"]
    assert _members(tmp_path / "out" / "eval_walks.tgz") == ["walks/table1.md"]
    assert not (tmp_path / "out" / "eval_broken.tgz").exists()
    assert "walks: | 100% | ours (2/2 envs) | speed 7 |" in result.stdout
    assert "broken: evaluation failed" in result.stdout


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_follow_packs_every_kept_checkpoint_of_a_run(tmp_path):
    # The latest and the --keep-every milestones, for benchmarks.trajectory on this side.
    run = tmp_path / "root" / "v"
    for step in (100, 200, 251):
        (run / "checkpoints" / str(step)).mkdir(parents=True)
        (run / "checkpoints" / str(step) / "params").write_text(str(step))
    (run / "checkpoints" / "251.orbax-checkpoint-tmp").mkdir()  # a save in progress: not a step
    (run / "run_config.json").write_text("{}")
    (run / "progress.csv").write_text("iteration\n251\n")

    result = _run(tmp_path, "follow", "0")

    assert result.returncode == 0, result.stderr
    assert _members(tmp_path / "out" / "v.tgz") == [
        "v/checkpoints/100/params", "v/checkpoints/200/params", "v/checkpoints/251/params",
        "v/progress.csv", "v/run_config.json"]


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_follow_packs_every_member_of_a_batched_variant(tmp_path):
    # train --alphas 0.75,0.5 writes one run per member under the variant's folder.
    study = tmp_path / "root" / "study"
    for member, steps in (("weakness_0.75_seed0", (100, 120)), ("weakness_0.50_seed0", (120,))):
        for step in steps:
            (study / member / "checkpoints" / str(step)).mkdir(parents=True)
            (study / member / "checkpoints" / str(step) / "params").write_text(member)
        (study / member / "run_config.json").write_text("{}")
        (study / member / "progress.csv").write_text("iteration\n120\n")
    (study / "notes").mkdir()  # not a run: left out

    result = _run(tmp_path, "follow", "0")

    assert result.returncode == 0, result.stderr
    assert _members(tmp_path / "out" / "study.tgz") == [
        "study/weakness_0.50_seed0/checkpoints/120/params", "study/weakness_0.50_seed0/progress.csv",
        "study/weakness_0.50_seed0/run_config.json", "study/weakness_0.75_seed0/checkpoints/100/params",
        "study/weakness_0.75_seed0/checkpoints/120/params", "study/weakness_0.75_seed0/progress.csv",
        "study/weakness_0.75_seed0/run_config.json"]
