"""`python -m mjx_gait.train --devices`: the CLI on 2 forced CPU devices against the same runs on one.

The 2-device runs are a subprocess (the device count is fixed when JAX starts), the 1-device ones run in
this process meanwhile, all on the toy env. With one minibatch per epoch both see the same global batch
(`mjx_gait.distributed`'s docstring), so they must agree to float summation order; a checkpoint does not
depend on the device count, so one written on 2 devices resumes on 1.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from toy_env import CurriculumToyEnv

from mjx_gait import checkpoint, train

# 8 envs x 16 steps = 128 samples, one minibatch; 2 iterations, then resumed to a 3rd.
COMMON = ["--ppo", "minibatch_size=128", "--no-progress", "--checkpoint-every", "1"]
TWO, THREE = ["--steps", "256"], ["--steps", "384"]
TOLERANCE = 1e-5

_TWO_DEVICE_SCRIPT = textwrap.dedent(
    """
    import json, shutil, sys
    tests_dir, root = sys.argv[1:3]
    sys.path.insert(0, tests_dir)
    import jax
    from toy_env import CurriculumToyEnv
    from mjx_gait import train

    train.build_env = lambda c: CurriculumToyEnv(exo=c.exo)
    common, two, three = json.loads(sys.argv[3]), json.loads(sys.argv[4]), json.loads(sys.argv[5])
    codes = [train.main(["--devices", "all", *two, *common, "--output-dir", f"{root}/A"])]
    shutil.copytree(f"{root}/A", f"{root}/A_on_1")  # resumed on one device by the test
    # Compact resume: the fresh env state comes from the data-parallel init_fn.
    codes.append(train.main(["--devices", "2", *three, *common, "--resume", "--output-dir", f"{root}/A"]))
    full = ["--full-checkpoints", "--output-dir", f"{root}/F"]
    codes.append(train.main(["--devices", "2", *two, *common, *full]))
    # Transfer: networks restored onto one device, given to the data-parallel init_fn.
    weakness = ["--stage", "weakness", "--init-checkpoint", f"{root}/A", "--output-dir", f"{root}/W"]
    codes.append(train.main(["--devices", "2", "--steps", "128", *common, *weakness]))
    print(json.dumps({"devices": jax.device_count(), "codes": codes}))
    """
)


@pytest.fixture
def toy_env(monkeypatch):
    # An adaptive curriculum's values too must not depend on the device count (`_assert_same_curve`).
    monkeypatch.setattr(train, "build_env", lambda env_config: CurriculumToyEnv(exo=env_config.exo))


def _networks(run_dir: Path, iteration: int):
    return checkpoint.restore_networks(run_dir / "checkpoints" / str(iteration))


def _max_diff(got: Path, want: Path, iteration: int) -> dict[str, float]:
    """Max |difference| of the params and of the normalizer's mean and std between two runs' checkpoints."""
    a, b = _networks(got, iteration), _networks(want, iteration)
    # The global batch, not one device's share, counted by both.
    assert int(a.normalizer.count) == int(b.normalizer.count) >= iteration * 128
    trees = {"params": (a.params, b.params)}
    trees["normalizer"] = ((a.normalizer.mean, a.normalizer.std), (b.normalizer.mean, b.normalizer.std))
    diffs = {}
    for name, (x, y) in trees.items():
        leaves_x, leaves_y = _leaves(x), _leaves(y)
        assert len(leaves_x) == len(leaves_y)
        diffs[name] = max(float(np.max(np.abs(p - q))) for p, q in zip(leaves_x, leaves_y, strict=True))
    return diffs


def _leaves(tree) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(jax.device_get(tree))]


def _assert_same_curve(got: Path, want: Path) -> None:
    rows_got, rows_want = checkpoint.read_progress(got), checkpoint.read_progress(want)
    assert [r["iteration"] for r in rows_got] == [r["iteration"] for r in rows_want] == [1, 2, 3]
    for row_got, row_want in zip(rows_got, rows_want, strict=True):
        assert row_got.keys() == row_want.keys()
        for key in row_want.keys() - {"wall_time_s", "steps_per_s"}:
            # Gradient norms too: Adam and the clip would hide a gradient summed over devices.
            np.testing.assert_allclose(row_got[key], row_want[key], rtol=1e-4, atol=1e-5, err_msg=key)


def test_two_devices_match_one_and_their_checkpoints_resume_on_one(toy_env, tmp_path, capsys):
    flags = "--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0"
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    tests_dir = str(Path(__file__).parent)
    args = [tests_dir, str(tmp_path), json.dumps(COMMON), json.dumps(TWO), json.dumps(THREE)]
    proc = subprocess.Popen(
        [sys.executable, "-c", _TWO_DEVICE_SCRIPT, *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        # Meanwhile the same runs on this process's one device: compact, resumed; full, straight.
        reference, full_reference = tmp_path / "R", tmp_path / "RF"
        assert train.main([*TWO, *COMMON, "--output-dir", str(reference)]) == 0
        assert train.main([*THREE, *COMMON, "--resume", "--output-dir", str(reference)]) == 0
        assert train.main([*THREE, *COMMON, "--full-checkpoints", "--output-dir", str(full_reference)]) == 0
        weakness = ["--stage", "weakness", "--init-checkpoint", str(reference)]
        assert train.main(["--steps", "128", *COMMON, *weakness, "--output-dir", str(tmp_path / "W1")]) == 0
    finally:
        out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-3000:]
    assert json.loads(out.strip().splitlines()[-1]) == {"devices": 2, "codes": [0, 0, 0, 0]}
    assert out.count("data parallel: 4 envs on each of 2 cpu devices") == 4
    assert "resuming at iteration 2/3 (compact checkpoint" in out

    capsys.readouterr()
    # Checkpoints written on 2 devices, resumed here on 1: compact (fresh resets) and full (exact).
    two_on_one, full = tmp_path / "A_on_1", tmp_path / "F"
    assert train.main([*THREE, *COMMON, "--resume", "--output-dir", str(two_on_one)]) == 0
    assert train.main([*THREE, *COMMON, "--resume", "--output-dir", str(full)]) == 0
    log = capsys.readouterr().out
    assert "data parallel" not in log
    assert "resuming at iteration 2/3 (compact checkpoint" in log
    assert "resuming at iteration 2/3 (full checkpoint: exact continuation)" in log
    assert checkpoint.read_json_item(full / "checkpoints", 2, "metadata")["env_state"] is True

    diffs = {
        "2 devices, iteration 2": _max_diff(tmp_path / "A", reference, 2),
        "2 devices, compact resume on 2, iteration 3": _max_diff(tmp_path / "A", reference, 3),
        "2 devices, compact resume on 1, iteration 3": _max_diff(two_on_one, reference, 3),
        "2 devices full, iteration 2": _max_diff(full, full_reference, 2),
        "2 devices full, exact resume on 1, iteration 3": _max_diff(full, full_reference, 3),
        "2 devices, transfer, iteration 1": _max_diff(tmp_path / "W", tmp_path / "W1", 1),
    }
    print("max |difference| to one device:", json.dumps(diffs))
    assert max(d for both in diffs.values() for d in both.values()) < TOLERANCE, diffs
    for got, want in ((tmp_path / "A", reference), (two_on_one, reference), (full, full_reference)):
        _assert_same_curve(got, want)
    # A compact resume is not the straight run (fresh resets), so the comparison above can tell them apart.
    assert _max_diff(reference, full_reference, 3)["params"] > 100 * TOLERANCE
