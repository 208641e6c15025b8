"""benchmarks.value_inputs: how much of the return a critic's inputs can explain (pure parts, by hand)."""

import numpy as np
import pytest

from benchmarks import value_inputs


def test_discounted_returns_stop_at_the_end_of_each_episode():
    # 4 steps, 2 envs, gamma 0.5. Env 0 ends on step 1: its returns count rewards 0 and 1 only; env 1
    # never ends inside the window.
    rewards = np.array([[1.0, 1.0], [2.0, 0.0], [4.0, 0.0], [8.0, 8.0]])
    dones = np.array([[0, 0], [1, 0], [0, 0], [0, 0]], float)
    returns = value_inputs.discounted_returns(rewards, dones, 0.5)
    np.testing.assert_allclose(returns[:, 0], [1 + 0.5 * 2, 2, 4 + 0.5 * 8, 8])
    np.testing.assert_allclose(returns[:, 1], [1 + 0.125 * 8, 0.25 * 8, 0.5 * 8, 8])


def test_ridge_finds_the_input_that_explains_the_target_on_held_out_rows():
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(400, 5))
    lag = rng.normal(size=400)
    target = 3.0 * lag + 0.1 * rng.normal(size=400)
    test = np.arange(400) % 4 == 0
    without = value_inputs.ridge_explained_variance(noise, target, test)
    with_lag = value_inputs.ridge_explained_variance(np.column_stack([noise, lag]), target, test)
    assert without < 0.05 and with_lag > 0.99
    assert value_inputs.explained_variance(target, target) == 1.0
    assert value_inputs.explained_variance(target, np.full_like(target, target.mean())) == pytest.approx(0.0)


def test_markdown_lists_every_predictor():
    result = {"checkpoint": "c", "n_envs": 4, "seconds": 1.0, "episodes_ended": 3, "states": 10,
              "gamma": 0.99, "reward_scaling": 10.0, "critic_obs": "privileged",
              "critic_explained_variance": 0.06,
              "ridge_held_out_explained_variance": {"critic inputs": -0.04, "+ pelvis lag": 0.45},
              "corr_return": {"pelvis lag": -0.57, "tolerance": None}}
    text = value_inputs.markdown(result)
    assert "| the checkpoint's critic (privileged inputs) | 0.060 |" in text
    assert "| ridge on + pelvis lag (held-out envs) | 0.450 |" in text and "pelvis lag -0.57" in text
    assert "tolerance - (constant)" in text


BASELINE = __import__("pathlib").Path(__file__).resolve().parents[1] / "results" / "baseline_311"


@pytest.mark.skipif(not BASELINE.is_dir(), reason="no committed baseline")
def test_measure_keeps_exact_returns_only_and_credits_the_input_that_explains_them(monkeypatch):
    # A stand-in rollout (no physics): 8 envs, 40 steps, each of envs 0-5 ends on step 30, envs 6-7 never.
    # The reward is constant, so a state's return is fixed by its steps to go, which the stand-in puts in
    # the pelvis-lag input; the critic's own inputs are noise.
    from benchmarks import termination

    T, B = 40, 8
    rng = np.random.default_rng(1)

    def rollout(env, policy, params, normalizer, n_envs, n_steps, seed, stochastic, record, schedule=None):
        assert (n_envs, n_steps, stochastic) == (B, T, True)
        assert params["critic"]["params"]["mlp"]["hidden_0"]["kernel"].shape[0] == 105  # widened
        critic = rng.normal(size=(T, B, 105)).astype(np.float32)
        critic[:, :, 102] = (29 - np.arange(T))[:, None]  # recorded after step t: before action t + 1
        done = np.zeros((T, B))
        done[30, :6] = 1.0
        alive = np.ones((T, B), bool)
        alive[31:, :6] = False
        return {"critic": critic, "reward": np.full((T, B), 0.01), "done": done}, alive

    monkeypatch.setattr(termination, "policy_rollout", rollout)
    result = value_inputs.measure(BASELINE, n_envs=B, seconds=T / 30)
    assert result["episodes_ended"] == 6 and result["states"] == 6 * 30  # states 1-30 of envs 0-5
    ev = result["ridge_held_out_explained_variance"]
    assert ev["+ pelvis lag"] > 0.95 and ev["critic inputs"] < 0.5  # the return is near linear in it
    assert result["corr_return"]["pelvis lag"] > 0.99 and result["corr_return"]["rule error"] is not None
