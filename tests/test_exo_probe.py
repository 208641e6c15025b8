"""benchmarks.exo_probe's arguments (the probe itself is a CPU minute per torque: results/NOTES.md)."""

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import exo_probe

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_torques_parse_and_bad_ones_are_named():
    assert exo_probe.parse_torques("0,-10,-25.5") == [0.0, -10.0, -25.5]
    with pytest.raises(SystemExit, match=r"--torques \[10.0\]: the exo gives plantarflexion only"):
        exo_probe.parse_torques("0,10")
    with pytest.raises(SystemExit, match="--torques '0,x': give comma-separated"):
        exo_probe.parse_torques("0,x")


def test_a_human_only_policy_drives_the_exo_env_with_the_exo_at_zero_torque():
    from mjx_gait.env import make_env

    env = make_env(exo=True)
    muscles = jnp.linspace(-1.0, 1.0, 26).reshape(1, 26) * jnp.ones((3, 1))
    seen = {}

    def human(params, normalizer, obs, key=None, deterministic=True):
        seen.update(params=params, deterministic=deterministic)
        return muscles

    action = exo_probe.with_exo(human, env)("p", None, {}, None, False)
    assert action.shape == (3, env.action_size) == (3, 27)
    np.testing.assert_array_equal(action[:, env.agent_actions["human"]], muscles)
    np.testing.assert_array_equal(action[:, env.agent_actions["exo"]], 1.0)  # ctrl (1 - 1) / 2 = 0 N·m
    assert seen == {"params": "p", "deterministic": False}


EXO_KL = RESULTS / "study" / "exo_kl" / "exo_0.50_seed0"


@pytest.mark.skipif(not EXO_KL.is_dir(), reason="no committed stage-3 runs")
def test_the_grace_replaces_the_runs_own_and_a_bad_one_is_named():
    from benchmarks import termination

    _, config, env, _, _ = termination.checkpoint_policy(EXO_KL, "jax", termination_grace=33.0)
    assert config.termination_grace == env.config.termination_grace == 33.0
    stored = termination.checkpoint_policy(EXO_KL, "jax")[1]
    assert stored.termination_grace == 0.0 and dataclasses.replace(stored, termination_grace=33.0) == config
    with pytest.raises(ValueError, match=r"termination_grace must be in \[0, 33.3+\) s .* got 40.0"):
        exo_probe.probe(EXO_KL, [0.0], grace=40.0)


def test_the_phase_is_read_back_from_the_observations_cos_and_sin():
    phase = np.array([0.0, 0.1, 0.5, 0.75, 0.999])
    obs = np.zeros((len(phase), 65), np.float32)
    obs[:, 63], obs[:, 64] = np.cos(2 * np.pi * phase), np.sin(2 * np.pi * phase)
    np.testing.assert_allclose(np.asarray(exo_probe.phase_of(jnp.asarray(obs))), phase, atol=1e-5)


def test_an_unknown_profile_is_named():
    with pytest.raises(SystemExit, match="--profile 'ramp': choose one of constant, pushoff"):
        exo_probe.probe(RESULTS / "baseline", [0.0], profile="ramp")
