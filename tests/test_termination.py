"""benchmarks.termination: where a checkpoint's gait would end under tighter rules."""

from pathlib import Path

import jax
import numpy as np
import pytest

from benchmarks import termination

BASELINE = Path(__file__).resolve().parents[1] / "results" / "baseline_311"


def test_first_exceedance_by_hand():
    # 4 steps, 3 envs, 2 joints. Env 0 exceeds 0.5 on its joint 1 at step 2; env 1's own episode ended
    # after step 1 (alive only at 0, 1), so its later excess does not count; env 2 never exceeds.
    errors = np.zeros((4, 3, 2))
    errors[2, 0, 1] = 0.6
    errors[3, 1, :] = 0.9
    errors[:, 2, :] = 0.3
    alive = np.array([[1, 1, 1], [1, 1, 1], [1, 0, 1], [1, 0, 1]], bool)
    np.testing.assert_array_equal(termination.first_exceedance(errors, alive, 0.5, "any"), [3, 2, 4])
    # RMS of (0, 0.6) is 0.424: ends env 0 at 0.4, not at 0.5; env 2's RMS is 0.3.
    np.testing.assert_array_equal(termination.first_exceedance(errors, alive, 0.5, "rms"), [4, 2, 4])
    np.testing.assert_array_equal(termination.first_exceedance(errors, alive, 0.4, "rms"), [3, 2, 4])
    np.testing.assert_array_equal(termination.first_exceedance(errors, alive, 0.25, "rms"), [3, 2, 1])
    assert termination.culprits(errors, alive, 0.5, ("hip", "knee")) == ["knee", None, None]
    with pytest.raises(ValueError, match="rule must be one of .*got 'max'"):
        termination.first_exceedance(errors, alive, 0.5, "max")
    with pytest.raises(ValueError, match=r"tolerance must be > 0 rad, got -1"):
        termination.first_exceedance(errors, alive, -1, "any")


def test_bad_tolerances_are_named():
    with pytest.raises(SystemExit, match=r"--any '1.0,x'.*comma-separated"):
        termination.main(["--checkpoint", str(BASELINE), "--any", "1.0,x"])
    with pytest.raises(SystemExit, match=r"--rms '0.5,0'.*must be > 0 rad, got \[0.0\]"):
        termination.main(["--checkpoint", str(BASELINE), "--rms", "0.5,0"])


def _rollout_errors(compiler_options, **kwargs):
    # Both modes are one program (the mode is traced); from empty tracing caches both lower to the same
    # text, so the second finds the first's executable in the persistent compilation cache (~1 min on CPU).
    jax.clear_caches()
    # At LLVM -O0 (tests/conftest.py): three control steps, the compile is the cost.
    return termination.rollout_errors(
        BASELINE, n_envs=2, seconds=0.1, compiler_options=compiler_options, **kwargs
    )


@pytest.fixture(scope="module")
def deterministic(quick_compile):
    return _rollout_errors(quick_compile)


@pytest.mark.skipif(not BASELINE.is_dir(), reason="no committed baseline")
@pytest.mark.parametrize("stochastic", [False, True])
def test_rollout_errors_are_the_envs_own_measure(stochastic, deterministic, quick_compile):
    out = _rollout_errors(quick_compile, stochastic=True) if stochastic else deterministic
    errors, alive = out["errors"], out["alive"]
    assert errors.shape == (3, 2, 10) and alive[0].all()
    assert out["config"].termination == "rms"  # the baseline's own rule: its metric is their RMS
    rms = np.sqrt(np.mean(errors**2, -1))
    np.testing.assert_allclose(rms[alive], out["joint_error"][alive], rtol=1e-5, atol=1e-6)
    summary = termination.summarize(out, [1.0], [0.4])
    assert [r["rule"] for r in summary["rules"]] == ["any", "rms"]
    assert "| any | 1.00 |" in termination.markdown(summary, "results/baseline_311")
    if stochastic:  # the same resets (same seed), sampled actions: other errors
        assert np.abs(deterministic["errors"] - errors).max() > 1e-3


@pytest.mark.skipif(not BASELINE.is_dir(), reason="no committed baseline")
def test_a_curriculum_checkpoint_is_judged_under_the_tolerance_it_was_trained_with_last(
    tmp_path, quick_compile
):
    import json
    import shutil

    run = tmp_path / "run"
    shutil.copytree(BASELINE, run)
    (step_dir,) = (run / "checkpoints").iterdir()
    config_file, metadata_file = step_dir / "config" / "metadata", step_dir / "metadata" / "metadata"
    config = json.loads(config_file.read_text())
    config["env"].update(max_joint_error_start=0.6, max_joint_error=0.5, curriculum_steps=1000)
    config_file.write_text(json.dumps(config))
    metadata = json.loads(metadata_file.read_text())
    # Where training left it: tighter than any error of a step, so every episode ends on its first.
    metadata_file.write_text(json.dumps({**metadata, "schedule": {"max_joint_error": 1e-3}}))
    out = termination.rollout_errors(run, n_envs=2, seconds=0.1, compiler_options=quick_compile)
    assert out["config"].max_joint_error == pytest.approx(1e-3)
    np.testing.assert_array_equal(out["alive"], [[True, True], [False, False], [False, False]])
