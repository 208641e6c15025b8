"""scripts/device_sweep.sh carries compiled programs between GPU machines: `follow` packs them for return,
`start` unpacks a carried pack where the next run's caches live. No training runs here (seconds)."""

import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "device_sweep.sh"
LIMIT = 15 * 1024 * 1024


def _run(tmp_path, *args):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "WARP_CACHE_PATH")}
    env.update(ROOT=str(tmp_path / "root"), OUT=str(tmp_path / "out"), CACHE=str(tmp_path / "cache"),
               DEVCACHE=str(tmp_path / "carried"),
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}")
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
