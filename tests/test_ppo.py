"""Tests of mjx_gait's multi-agent PPO: losses vs hand/loop references, config checks, toy-env learning."""

import dataclasses
import functools
import json
import math
import os
import subprocess
import sys
import textwrap
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from brax.training.acme import running_statistics
from toy_env import CurriculumToyEnv, ToyReachEnv

from mjx_gait import losses, networks, ppo, wrappers
from mjx_gait.networks import gaussian_log_prob

TINY = ppo.PRESETS["tiny"]
TOY_EPISODE = 50  # the toy env has no config: its time limit is passed in (near-optimal return ~45)


def _gae_reference(rewards, values, bootstrap, terminations, truncations, truncation_values, gamma, lam):
    """SB3's loop: fold the truncation bootstrap into the reward, then plain GAE with dones."""
    rewards = rewards + gamma * truncation_values * truncations
    dones = np.maximum(terminations, truncations)
    num_steps, num_envs = rewards.shape
    advantages = np.zeros((num_steps, num_envs))
    for b in range(num_envs):
        last = 0.0
        for t in reversed(range(num_steps)):
            next_value = bootstrap[b] if t == num_steps - 1 else values[t + 1, b]
            not_done = 1.0 - dones[t, b]
            delta = rewards[t, b] + gamma * next_value * not_done - values[t, b]
            last = delta + gamma * lam * not_done * last
            advantages[t, b] = last
    return advantages, advantages + values


@pytest.mark.parametrize("given_truncation_values", [True, False])
def test_gae_matches_python_loop(given_truncation_values):
    rng = np.random.default_rng(0)
    shape = (9, 6)
    rewards, values, truncation_values = (rng.normal(size=shape) for _ in range(3))
    bootstrap = rng.normal(size=shape[1])
    # Exclusive flags, as brax's EpisodeWrapper sets them; both kinds of episode end appear.
    ends = rng.uniform(size=shape)
    terminations = (ends < 0.15).astype(np.float64)
    truncations = ((ends >= 0.15) & (ends < 0.3)).astype(np.float64)
    assert terminations.sum() > 0 and truncations.sum() > 0
    if not given_truncation_values:
        truncation_values = values  # the documented default: V(s_t) of the truncated step
    advantages, targets = losses.compute_gae(
        jnp.asarray(rewards, jnp.float32),
        jnp.asarray(values, jnp.float32),
        jnp.asarray(bootstrap, jnp.float32),
        jnp.asarray(terminations, jnp.float32),
        jnp.asarray(truncations, jnp.float32),
        gamma=0.97,
        gae_lambda=0.9,
        truncation_values=jnp.asarray(truncation_values, jnp.float32) if given_truncation_values else None,
    )
    want_advantages, want_targets = _gae_reference(
        rewards, values, bootstrap, terminations, truncations, truncation_values, 0.97, 0.9
    )
    np.testing.assert_allclose(advantages, want_advantages, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(targets, want_targets, rtol=1e-5, atol=1e-5)


def test_gae_truncation_bootstraps_instead_of_zeroing():
    # One env, two steps, gamma 0.5, lambda 1. Step 0 is truncated with V(final obs) = 4:
    #   A_0 = r_0 + 0.5 * 4 - V_0 = 1 + 2 - 1 = 2 (no trace from step 1 across the episode end);
    #   A_1 = r_1 + 0.5 * bootstrap - V_1 = 1 + 0.5 * 6 - 2 = 2.
    advantages, targets = losses.compute_gae(
        jnp.array([[1.0], [1.0]]),
        jnp.array([[1.0], [2.0]]),
        jnp.array([6.0]),
        jnp.zeros((2, 1)),
        jnp.array([[1.0], [0.0]]),
        gamma=0.5,
        gae_lambda=1.0,
        truncation_values=jnp.array([[4.0], [0.0]]),
    )
    np.testing.assert_allclose(advantages[:, 0], [2.0, 2.0])
    np.testing.assert_allclose(targets[:, 0], [3.0, 4.0])


def test_clipped_surrogate_hand_computed():
    # eps = 0.2; per sample min(r A, clip(r, 0.8, 1.2) A):
    #   r 1.3, A  2: min(2.6, 2.4)   =  2.4   (clipped)
    #   r 0.5, A  2: min(1.0, 1.6)   =  1.0   (outside the range, but min keeps the unclipped term)
    #   r 0.5, A -1: min(-0.5, -0.8) = -0.8   (clipped)
    #   r 1.1, A -1: min(-1.1, -1.1) = -1.1   (inside)
    # loss = -(2.4 + 1.0 - 0.8 - 1.1) / 4 = -0.375; clip fraction = 3/4 (|r - 1| > 0.2 for r 1.3, 0.5, 0.5).
    # approx KL = mean((r - 1) - log r)
    #   = ((0.3 - log 1.3) + 2 (-0.5 - log 0.5) + (0.1 - log 1.1)) / 4 = (0.037636 + 0.386294 + 0.004690) / 4.
    ratios = jnp.array([1.3, 0.5, 0.5, 1.1])
    advantages = jnp.array([2.0, 2.0, -1.0, -1.0])
    old_log_prob = jnp.array([0.1, -0.2, 0.3, -0.4])
    loss, stats = losses.compute_policy_loss(old_log_prob + jnp.log(ratios), old_log_prob, advantages, 0.2)
    np.testing.assert_allclose(loss, -0.375, atol=1e-6)
    np.testing.assert_allclose(stats["clip_fraction"], 0.75)
    kl = ((0.3 - math.log(1.3)) + 2 * (-0.5 - math.log(0.5)) + (0.1 - math.log(1.1))) / 4
    np.testing.assert_allclose(stats["approx_kl"], kl, rtol=1e-5)
    np.testing.assert_allclose(kl, (0.037636 + 0.386294 + 0.004690) / 4, atol=1e-6)


def test_value_loss_and_total_hand_computed():
    values, old_values, targets = jnp.array([1.0, 2.0]), jnp.array([0.5, 2.5]), jnp.array([2.0, 1.0])
    # Unclipped: mean((2 - 1)^2, (1 - 2)^2) = 1.
    np.testing.assert_allclose(losses.compute_value_loss(values, old_values, targets), 1.0)
    # SB3 clip 0.2 clips the prediction: 0.5 + 0.2 = 0.7 and 2.5 - 0.2 = 2.3, so mean(1.3^2, 1.3^2) = 1.69.
    np.testing.assert_allclose(losses.compute_value_loss(values, old_values, targets, 0.2), 1.69, rtol=1e-6)
    # Total: ratios 1 (policy loss -mean(A) = -0.5 for A = [0, 1] per agent), entropies 2 and 3,
    # value loss 1: 0.5 * 1 + (-0.5 - 0.1 * 2) + (-0.5 - 0.1 * 3) = -1.0.
    zeros = jnp.zeros(2)
    total, metrics = losses.compute_ppo_loss(
        {"human": zeros, "exo": zeros},
        {"human": zeros, "exo": zeros},
        {"human": jnp.full(2, 2.0), "exo": jnp.full(2, 3.0)},
        values,
        old_values,
        jnp.array([0.0, 1.0]),
        targets,
        clip_epsilon=0.2,
        value_clip_epsilon=None,
        entropy_coef=0.1,
        value_coef=0.5,
    )
    np.testing.assert_allclose(total, -1.0, atol=1e-6)
    np.testing.assert_allclose(metrics["loss/policy/exo"], -0.5)
    np.testing.assert_allclose(metrics["entropy/exo"], 3.0)


def _random_batch(env, config, num=64, seed=0):
    rng = np.random.default_rng(seed)
    layout = ppo.agent_layout(env)
    sizes = env.observation_size
    f32 = lambda *shape: jnp.asarray(rng.normal(size=shape), jnp.float32)  # noqa: E731
    return ppo.PPOBatch(
        observation={key: f32(num, *sizes[key]) for key in ("state", "critic")},
        raw_action={name: f32(num, idx.size) for name, idx in layout.items()},
        log_prob={name: f32(num) - 3.0 for name in layout},
        value=f32(num),
        advantage=f32(num),
        value_target=f32(num),
    )


def test_actors_get_gradients_only_from_their_own_ratio_with_shared_advantages():
    env = ToyReachEnv(exo=True)
    ppo_networks = ppo.make_networks(env, TINY)
    params = ppo_networks.init(jax.random.PRNGKey(1))
    batch = _random_batch(env, TINY)
    normalizer = running_statistics.init_state({"state": jnp.zeros(4), "critic": jnp.zeros(8)})
    loss_fn = ppo.make_loss_fn(ppo_networks, TINY)
    terms = ("loss/policy/human", "loss/policy/exo", "loss/value")

    @jax.jit
    def probe(params, batch):
        term = lambda p, b, name: loss_fn(p, b, normalizer)[1][name]  # noqa: E731
        grad_norms = {
            name: {net: optax.tree.norm(g) for net, g in jax.grad(term)(params, batch, name).items()}
            for name in terms
        }
        advantage_grads = {name: jax.grad(term, argnums=1)(params, batch, name).advantage for name in terms}
        # Reference: each agent's surrogate on its own log-probs with the one normalized advantage array.
        shared = losses.normalize_advantages(batch.advantage)
        obs = running_statistics.normalize(batch.observation, normalizer, max_abs_value=TINY.obs_clip)
        reference = {}
        for agent, actor in ppo_networks.actors.items():
            mean, log_std = actor.apply(params[agent], obs["state"])
            log_prob = gaussian_log_prob(batch.raw_action[agent], mean, log_std)
            reference[agent], _ = losses.compute_policy_loss(
                log_prob, batch.log_prob[agent], shared, TINY.clip_epsilon
            )
        return grad_norms, advantage_grads, reference, loss_fn(params, batch, normalizer)[1]

    grad_norms, advantage_grads, reference, metrics = jax.device_get(probe(params, batch))
    human, exo, value = (grad_norms[name] for name in terms)
    assert human["human"] > 0 and human["exo"] == 0.0 and human["critic"] == 0.0
    assert exo["exo"] > 0 and exo["human"] == 0.0 and exo["critic"] == 0.0
    assert value["critic"] > 0 and value["human"] == 0.0 and value["exo"] == 0.0
    for agent in ("human", "exo"):
        np.testing.assert_allclose(metrics[f"loss/policy/{agent}"], reference[agent], rtol=1e-6)
        assert np.abs(advantage_grads[f"loss/policy/{agent}"]).sum() > 0
    np.testing.assert_array_equal(advantage_grads["loss/value"], 0.0)


@pytest.mark.parametrize(
    "overrides, fragment",
    [
        ({"num_envs": 0}, "num_envs=0; must be a positive int"),
        ({"unroll_length": 2.5}, "unroll_length=2.5; must be a positive int"),
        ({"num_epochs": True}, "num_epochs=True; must be a positive int"),
        ({"gamma": 0.0}, r"gamma=0.0; must satisfy 0 < gamma <= 1"),
        ({"gamma": 1.5}, r"gamma=1.5; must satisfy 0 < gamma <= 1"),
        ({"gae_lambda": -0.1}, r"gae_lambda=-0.1"),
        ({"learning_rate": 0.0}, r"learning_rate=0.0; must be > 0"),
        ({"max_grad_norm": -1.0}, r"max_grad_norm=-1.0; must be > 0 or None"),
        ({"entropy_coef": -0.01}, r"entropy_coef=-0.01; must be >= 0"),
        ({"minibatch_size": 48}, r"minibatch_size=48 must divide num_envs \* unroll_length = 8 \* 16 = 128"),
        ({"policy_obs_key": ""}, r"policy_obs_key=''"),
        ({"network": {"activation": "relu"}}, r"network must be a networks.NetworkConfig, got dict"),
        ({"desired_kl": 0.0}, r"desired_kl=0.0; must be > 0 or None"),
        (
            {"desired_kl": 0.01, "max_learning_rate": 1e-3},
            r"min_learning_rate=1e-05, learning_rate=0.003, max_learning_rate=0.001; with desired_kl they "
            r"must satisfy 0 < min_learning_rate <= learning_rate <= max_learning_rate",
        ),
        (
            {"desired_kl": 0.01, "anneal_learning_rate": True},
            r"anneal_learning_rate=True and desired_kl set: choose one learning-rate rule",
        ),
        ({"kl_per_agent": True}, r"kl_per_agent=True needs desired_kl"),
        ({"kl_per_agent": 1, "desired_kl": 0.01}, r"kl_per_agent=1; must be true or false"),
    ],
)
def test_config_validation_names_the_bad_value(overrides, fragment):
    with pytest.raises(ValueError, match=fragment):
        dataclasses.replace(TINY, **overrides)


@pytest.mark.parametrize(
    "overrides, fragment",
    [
        (
            {"activation": "sigmoid"},
            r"activation='sigmoid'; allowed: \['elu', 'gelu', 'relu', 'swish', 'tanh'\]",
        ),
        (
            {"critic_hidden_sizes": (16, 0)},
            r"critic_hidden_sizes=\(16, 0\); must be a tuple of positive ints, e.g. \(64, 64\)",
        ),
        ({"critic_hidden_sizes": 64}, r"critic_hidden_sizes=64; must be a tuple of positive ints"),
        (
            {"actor_hidden_sizes": {"human": (8, -1)}},
            r"actor_hidden_sizes\['human'\]=\(8, -1\); must be a tuple of positive ints",
        ),
        ({"actor_hidden_sizes": {"human": (8, True)}}, r"actor_hidden_sizes\['human'\]=\(8, True\)"),
        (
            {"actor_hidden_sizes": {}},
            r"actor_hidden_sizes=\{\}; must map agent names to layer widths, e.g. \{'human'",
        ),
        (
            {"actor_hidden_sizes": {"human": (8,), "critic": (8,)}},
            r"agent 'critic': that name is the shared critic's",
        ),
        ({"log_std_init": float("nan")}, r"log_std_init=nan; must be a finite number"),
        ({"log_std_init": "low"}, r"log_std_init='low'; must be a finite number"),
        ({"squash_mean": 1}, r"squash_mean=1; must be true or false"),
    ],
)
def test_network_config_validation_names_the_bad_value_and_what_is_allowed(overrides, fragment):
    with pytest.raises(ValueError, match=fragment):
        networks.NetworkConfig(**overrides)
    with pytest.raises(ValueError, match=fragment):
        dataclasses.replace(TINY.network, **overrides)


def test_network_config_is_frozen_and_nested_in_ppo():
    net = networks.NetworkConfig()
    assert net.actor_hidden_sizes == {"human": (64, 64), "exo": (32, 8)}
    assert net.critic_hidden_sizes == (64, 64)
    assert ppo.PPOConfig().network == net
    assert ppo.PRESETS["walk"].network == networks.NetworkConfig(
        log_std_init=-1.0, initial_mean={"exo": 0.95}, agent_log_std_init={"exo": -2.0}
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        net.activation = "relu"
    for name in ("actor_hidden_sizes", "critic_hidden_sizes", "activation", "log_std_init", "squash_mean"):
        assert not hasattr(TINY, name), name
    # Built from the nested config: the tiny preset's 16-wide layers.
    nets = ppo.make_networks(ToyReachEnv(exo=True), TINY)
    params = nets.init(jax.random.PRNGKey(0))
    assert params["human"]["params"]["mlp"]["hidden_0"]["kernel"].shape == (4, 16)
    assert params["critic"]["params"]["mlp"]["hidden_1"]["kernel"].shape == (16, 16)


def test_the_time_limit_has_one_source():
    """PPO has no episode_length of its own: it takes the env config's, or the caller's for an env
    without a config; a different one for an env with a config is refused."""
    assert "episode_length" not in {f.name for f in dataclasses.fields(ppo.PPOConfig)}
    with pytest.raises(TypeError, match="episode_length"):
        ppo.PPOConfig(episode_length=50)
    toy = ToyReachEnv(exo=True)
    with pytest.raises(ValueError, match="ToyReachEnv has no config.episode_length: pass episode_length"):
        ppo.make_ppo(toy, TINY)

    class Configured(ToyReachEnv):
        config = types.SimpleNamespace(episode_length=7)  # as a GaitEnv's EnvConfig

    env = Configured(exo=True)
    assert wrappers.episode_length_of(env) == wrappers.episode_length_of(env, 7) == 7
    with pytest.raises(ValueError, match=r"episode_length=20, but the env's config.episode_length is 7"):
        ppo.make_ppo(env, TINY, episode_length=20)
    with pytest.raises(ValueError, match=r"episode_length=20, but the env's config.episode_length is 7"):
        wrappers.wrap_for_training(env, 20)
    # The wrapped env truncates at the config's 7 steps.
    init_fn, update_fn = ppo.make_ppo(env, TINY)
    state, metrics = jax.jit(update_fn)(init_fn(jax.random.PRNGKey(0)))
    assert int(state.env_state.info["steps"].max()) <= 7
    assert float(metrics["rollout/truncation_rate"]) > 0


def test_presets():
    paper = ppo.PRESETS["paper"]
    assert (paper.gamma, paper.gae_lambda, paper.learning_rate, paper.clip_epsilon) == (
        0.99,
        0.95,
        5e-5,
        0.15,
    )
    assert (paper.num_envs, paper.unroll_length, paper.minibatch_size, paper.num_epochs) == (
        32,
        2048,
        16384,
        20,
    )
    assert (paper.entropy_coef, paper.value_coef, paper.max_grad_norm) == (0.0, 0.5, 0.5)
    assert paper.batch_size == 65536 and paper.num_minibatches == 4
    assert paper.num_iterations == math.ceil(4e8 / 65536)
    gpu = ppo.PRESETS["gpu"]
    assert gpu.num_envs == 4096 and gpu.batch_size % gpu.minibatch_size == 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.num_envs = 1


def test_agent_layout_must_partition_the_action():
    class Overlapping(ToyReachEnv):
        agent_actions = {"human": np.arange(3), "exo": np.array([2])}

    with pytest.raises(ValueError, match=r"indices owned by 0 agents: \[3\], by several: \[2\]"):
        ppo.agent_layout(Overlapping())


def test_adapt_learning_rate_follows_the_kl_rule():
    rule = functools.partial(ppo.adapt_learning_rate, desired_kl=0.01, lower=1e-5, upper=1e-2)
    np.testing.assert_allclose(float(rule(1e-3, 0.03)), 1e-3 / 1.5, rtol=1e-6)  # above 2x: slower
    np.testing.assert_allclose(float(rule(1e-3, 0.004)), 1e-3 * 1.5, rtol=1e-6)  # below 0.5x: faster
    for kl in (0.005, 0.01, 0.02):  # the band's edges included: unchanged
        assert float(rule(1e-3, kl)) == np.float32(1e-3)
    assert float(rule(1.2e-5, 0.03)) == np.float32(1e-5) and float(rule(8e-3, 0.0)) == np.float32(1e-2)


@pytest.mark.parametrize(
    "desired_kl, expected",
    [
        # Every minibatch's KL is far above 2 x 1e-12, except the first one's: it is measured at the
        # rollout's own params (ratio 1, KL 0), so it speeds up. Per iteration of 4 minibatches x 2 epochs:
        # x1.5, then /1.5 seven times; the third iteration ends on the floor 1e-5.
        (1e-12, [3e-3 / 1.5**6, 3e-3 / 1.5**12, 1e-5]),
        # Every KL is far below half of 1e6: x1.5 at each of the 8 steps, then up to the cap of 1.0.
        (1e6, [3e-3 * 1.5**8, 1.0]),
    ],
)
def test_kl_adapted_learning_rate_carries_across_iterations(desired_kl, expected):
    config = dataclasses.replace(TINY, desired_kl=desired_kl, max_learning_rate=1.0)
    init_fn, update_fn = ppo.make_ppo(ToyReachEnv(exo=True), config, episode_length=TOY_EPISODE)
    state = init_fn(jax.random.PRNGKey(0))
    assert float(state.learning_rate) == np.float32(3e-3)
    for want in expected:
        state, metrics = update_fn(state)
        np.testing.assert_allclose(float(state.learning_rate), want, rtol=1e-5)
        assert float(metrics["learning_rate"]) == float(state.learning_rate)


def test_kl_per_agent_holds_each_actor_to_its_own_kl():
    config = dataclasses.replace(TINY, desired_kl=0.01, max_learning_rate=1.0, kl_per_agent=True)
    init_fn, update_fn = ppo.make_ppo(ToyReachEnv(exo=True), config, episode_length=TOY_EPISODE)
    state = init_fn(jax.random.PRNGKey(0))
    groups = ppo.rate_groups(ppo.make_networks(ToyReachEnv(exo=True), config))
    assert groups == ("human", "exo", "critic")
    np.testing.assert_array_equal(state.learning_rate, np.full(3, 3e-3, np.float32))
    for _ in range(3):
        state, metrics = update_fn(state)
        rates = dict(zip(groups, np.asarray(state.learning_rate), strict=True))
        assert float(metrics["learning_rate"]) == rates["critic"]
        assert {a: float(metrics[f"learning_rate/{a}"]) for a in ("human", "exo")} == {
            a: float(rates[a]) for a in ("human", "exo")}
        # The critic takes the rule on the largest KL: by induction never above either actor's rate.
        assert rates["critic"] <= min(rates["human"], rates["exo"])
    # The toy's 1-D exo moves less per step than the 3-D human, so its own rate rose past the human's.
    assert rates["exo"] > 2 * rates["human"]


def test_kl_per_agent_with_one_actor_is_the_shared_rate():
    def run(per_agent):
        config = dataclasses.replace(TINY, desired_kl=0.01, max_learning_rate=1.0, kl_per_agent=per_agent)
        init_fn, update_fn = ppo.make_ppo(ToyReachEnv(exo=False), config, episode_length=TOY_EPISODE)
        state = init_fn(jax.random.PRNGKey(0))
        for _ in range(2):
            state, _ = update_fn(state)
        return state

    shared, per_agent = run(False), run(True)
    np.testing.assert_array_equal(per_agent.learning_rate, np.full(2, shared.learning_rate))
    jax.tree.map(np.testing.assert_array_equal, per_agent.params, shared.params)


def test_fixed_learning_rate_is_left_alone():
    init_fn, update_fn = ppo.make_ppo(ToyReachEnv(exo=True), TINY, episode_length=TOY_EPISODE)
    state, _ = update_fn(init_fn(jax.random.PRNGKey(0)))
    assert float(state.learning_rate) == np.float32(TINY.learning_rate)


def _returns(metrics) -> np.ndarray:
    return np.asarray(metrics["episode/return"], np.float64)


def test_two_agents_learn_toy_env_and_vmap_over_seeds():
    config = dataclasses.replace(TINY, num_envs=16, minibatch_size=64)
    init_fn, update_fn = ppo.make_ppo(ToyReachEnv(exo=True), config, episode_length=TOY_EPISODE)
    states = jax.vmap(init_fn)(jax.random.split(jax.random.PRNGKey(0), 2))
    update = jax.jit(jax.vmap(update_fn))
    history = []
    for _ in range(40):
        states, metrics = update(states)
        history.append(_returns(metrics))
    history = np.stack(history)  # [iteration, seed]; nan where no episode ended
    early, late = np.nanmean(history[:3], axis=0), np.nanmean(history[-5:], axis=0)
    print(f"two agents, return per seed: first 3 iterations {early}, last 5 {late}")
    # A random policy earns ~5-10 per episode (episodes end early); near-optimal is ~45 of 50.
    assert np.all(late > early + 20.0) and np.all(late > 35.0)
    assert not np.allclose(
        states.params["exo"]["params"]["log_std"][0], states.params["exo"]["params"]["log_std"][1]
    )
    np.testing.assert_array_equal(states.iteration, [40, 40])
    assert int(jax.tree.map(lambda x: x[0], states.env_steps)) == 40 * config.env_steps_per_iteration
    for key in (
        "loss/policy/human",
        "loss/policy/exo",
        "entropy/exo",
        "approx_kl/human",
        "clip_fraction/exo",
        "loss/value",
        "env/reward/dist",
        "env/reward/alive",
        "episode/length",
        "rollout/reward",
        "learning_rate",
    ):
        assert metrics[key].shape == (2,), key
    np.testing.assert_allclose(metrics["env/reward/alive"], 1.0)
    np.testing.assert_allclose(metrics["learning_rate"], config.learning_rate)


def _equal(a, b) -> bool:
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(leaves_a) == len(leaves_b) and all(
        bool(jnp.array_equal(x, y)) for x, y in zip(leaves_a, leaves_b, strict=True)
    )


@pytest.fixture(scope="module")
def human_only_run():
    """Stage-1 analogue: the human alone on the toy env, 40 iterations in one compiled `make_train` scan."""
    train = jax.jit(
        ppo.make_train(ToyReachEnv(exo=False), TINY, num_iterations=40, episode_length=TOY_EPISODE)
    )
    state, metrics = train(jax.random.PRNGKey(3))
    return state, np.asarray(metrics["episode/return"]), jax.tree.map(lambda x: x[-1], metrics)


def test_single_agent_learns_toy_env(human_only_run):
    state, history, metrics = human_only_run
    early, late = np.nanmean(history[:3]), np.nanmean(history[-5:])
    print(f"human only, return: first 3 iterations {early:.1f}, last 5 {late:.1f}")
    assert late > early + 20.0 and late > 35.0
    assert set(state.params) == {"human", "critic"}
    assert "loss/policy/exo" not in metrics


def test_transfer_init_keeps_given_networks_and_adds_fresh_exo(human_only_run):
    stage1, _, _ = human_only_run
    env = ToyReachEnv(exo=True)
    init_fn, _ = ppo.make_ppo(env, TINY, episode_length=TOY_EPISODE)
    rng = jax.random.PRNGKey(7)
    fresh = init_fn(rng)
    transferred = init_fn(
        rng,
        params={"human": stage1.params["human"], "critic": stage1.params["critic"]},
        normalizer=stage1.normalizer,
    )
    assert _equal(transferred.params["human"], stage1.params["human"])
    assert _equal(transferred.params["critic"], stage1.params["critic"])
    assert _equal(transferred.params["exo"], fresh.params["exo"])
    assert _equal(transferred.normalizer, stage1.normalizer)
    # The transferred human acts as in stage 1; the new exo starts near 0 (small output-layer init).
    stage1_policy = ppo.make_policy(ToyReachEnv(exo=False), TINY)
    policy = ppo.make_policy(env, TINY)

    @jax.jit
    def act(obs):
        return (
            stage1_policy(stage1.params, stage1.normalizer, obs),
            policy(transferred.params, transferred.normalizer, obs),
            policy(
                transferred.params, transferred.normalizer, obs, jax.random.PRNGKey(0), deterministic=False
            ),
        )

    stage1_action, action, sampled = act(stage1.env_state.obs)
    assert action.shape == (TINY.num_envs, 4) and stage1_action.shape == (TINY.num_envs, 3)
    np.testing.assert_allclose(action[:, :3], stage1_action, atol=1e-6)
    assert float(jnp.max(jnp.abs(action[:, 3]))) < 0.1
    assert float(jnp.max(jnp.abs(sampled))) <= 1.0 and not np.allclose(sampled, action)
    with pytest.raises(ValueError, match="needs an rng"):
        policy(transferred.params, transferred.normalizer, stage1.env_state.obs, deterministic=False)


def test_transfer_init_rejects_mismatched_shapes():
    env = ToyReachEnv(exo=True)
    init_fn, _ = ppo.make_ppo(env, TINY, episode_length=TOY_EPISODE)
    rng = jax.random.PRNGKey(0)
    # The critic reads 8 inputs; an actor's params read 4.
    wrong_input = ppo.make_networks(env, dataclasses.replace(TINY, policy_obs_key="critic")).init(rng)
    with pytest.raises(
        ValueError, match=r"init params for 'human'.*have shape \(8, 16\), expected \(4, 16\)"
    ):
        init_fn(rng, params={"human": wrong_input["human"]})
    with pytest.raises(ValueError, match=r"unknown network 'prosthesis'"):
        init_fn(rng, params={"prosthesis": wrong_input["human"]})
    small = running_statistics.init_state({"state": jnp.zeros(3), "critic": jnp.zeros(8)})
    with pytest.raises(
        ValueError, match=r"normalizer statistics for obs 'state' have shape \(3,\).*shape \(4,\)"
    ):
        init_fn(rng, normalizer=small)


_DATA_PARALLEL_SCRIPT = textwrap.dedent(
    """
    import dataclasses, functools, json, sys
    sys.path.insert(0, sys.argv[1])
    import jax, jax.numpy as jnp
    from jax.sharding import NamedSharding, PartitionSpec as P
    from toy_env import ToyReachEnv
    from mjx_gait import ppo

    # One minibatch per epoch, so 1 and 2 devices see the same global minibatch.
    config = dataclasses.replace(ppo.PRESETS["tiny"], minibatch_size=128)
    init_fn, update_fn = ppo.make_ppo(ToyReachEnv(exo=True), config, episode_length=50)
    mesh = jax.make_mesh((2,), ("d",))
    specs = ppo.TrainState(params=P(), opt_state=P(), normalizer=P(), env_state=P("d"), rng=P(),
                           iteration=P(), env_steps=P(), learning_rate=P())
    sharded_update = jax.jit(jax.shard_map(functools.partial(update_fn, axis_name="d"), mesh=mesh,
                                           in_specs=(specs,), out_specs=(specs, P())))
    one = init_fn(jax.random.PRNGKey(0))
    two = jax.device_put(one, jax.tree.map(lambda s: NamedSharding(mesh, s), specs,
                                           is_leaf=lambda x: isinstance(x, P)))
    for _ in range(3):
        one, metrics_one = update_fn(one)
        two, metrics_two = sharded_update(two)
    def diff(a, b):
        return max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    print(json.dumps({
        "devices": jax.device_count(),
        "params": diff(one.params, two.params),
        "normalizer": diff((one.normalizer.mean, one.normalizer.std),
                           (two.normalizer.mean, two.normalizer.std)),
        "count": [int(one.normalizer.count), int(two.normalizer.count)],
        "env_steps": [int(one.env_steps), int(two.env_steps)],
        "metrics": {k: [float(metrics_one[k]), float(metrics_two[k])] for k in metrics_one},
    }))
    """
)


def test_data_parallel_two_devices_match_one():
    # Two CPU devices; XLA's backend optimizations off, which halves the compile time of this check.
    flags = "--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0"
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    tests_dir = os.path.dirname(os.path.abspath(__file__))
    result = subprocess.run(
        [sys.executable, "-c", _DATA_PARALLEL_SCRIPT, tests_dir],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["devices"] == 2
    assert report["params"] < 1e-5 and report["normalizer"] < 1e-5, report
    assert report["count"][0] == report["count"][1] == 3 * 128
    assert report["env_steps"][0] == report["env_steps"][1] == 3 * 128
    # Gradient norms too: Adam and the clip would hide a gradient summed (not averaged) over devices.
    for key, (one, two) in report["metrics"].items():
        np.testing.assert_allclose(two, one, rtol=1e-4, atol=1e-5, err_msg=key)


def test_release_constant_features_passes_new_values_through_unscaled():
    # Stage 1: feature 0 varies, feature 1 (a strength scale) is always 1.
    rng = np.random.default_rng(0)
    batch = np.stack([rng.normal(3.0, 2.0, 512), np.ones(512)], axis=1).astype(np.float32)
    state = running_statistics.init_state({"critic": jnp.zeros(2)})
    state = running_statistics.update(state, {"critic": jnp.asarray(batch)})
    stage2 = {"critic": jnp.array([5.0, 0.5])}  # right leg at alpha 0.5
    before = running_statistics.normalize(stage2, state, max_abs_value=5.0)["critic"]
    assert float(before[1]) == -5.0  # (0.5 - 1) / 1e-6, clipped: the failure being fixed
    released, counts = ppo.release_constant_features(state)
    assert counts == {"critic": 1}
    after = running_statistics.normalize(stage2, released, max_abs_value=5.0)["critic"]
    np.testing.assert_allclose(float(after[1]), 0.5, rtol=1e-6)
    np.testing.assert_allclose(float(after[0]), (5.0 - batch[:, 0].mean()) / batch[:, 0].std(), rtol=1e-3)
    # Later updates keep it finite and near unscaled (std from summed_variance / count = 1).
    updated = running_statistics.update(released, {"critic": jnp.asarray(batch * [1.0, 0.5])})
    assert 0.5 < float(updated.std["critic"][1]) <= 1.0


def _clipped_normal_mean(mu: float, sigma: float) -> float:
    """E[clip(N(mu, sigma), -1, 1)] by hand: mu less the mass pushed back from above 1, plus from below -1."""
    from math import erf, exp, pi, sqrt

    pdf = lambda z: exp(-0.5 * z * z) / sqrt(2 * pi)  # noqa: E731
    tail = lambda z: 0.5 * (1 - erf(z / sqrt(2)))  # noqa: E731  P(Z > z)
    above = lambda d: sigma * (pdf(d) - d * tail(d))  # noqa: E731  E[max(X - edge, 0)], d = distance / sigma
    return mu - above((1 - mu) / sigma) + above((1 + mu) / sigma)


@pytest.mark.parametrize(("preset", "mu", "sigma"), [("walk", 0.95, math.exp(-2.0)), ("paper", 0.0, 1.0)])
def test_a_fresh_exo_actor_starts_where_its_preset_says(exo_env, preset, mu, sigma):
    # walk: mean action 0.95, std e^-2 -> E[clip] 0.9174 -> ctrl (a - 1) / 2 = -0.041 -> -4.1 N·m;
    # paper (SB3/MyoAssist's init): mean 0, std 1 -> ctrl -0.5 -> -50 N·m, assistance imposed.
    config = ppo.PRESETS[preset]
    layout = ppo.agent_layout(exo_env)
    params = ppo.make_networks(exo_env, config).init(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (4096, *exo_env.observation_size["state"]))
    nets = ppo.make_networks(exo_env, config)
    mean, log_std = nets.actors["exo"].apply(params["exo"], obs)
    np.testing.assert_allclose(np.asarray(mean), mu, atol=0.03)  # the head kernel starts small, not 0
    np.testing.assert_allclose(np.exp(np.asarray(log_std)), sigma, rtol=1e-6)
    human_mean, _ = nets.actors["human"].apply(params["human"], obs)
    assert np.abs(np.asarray(human_mean)).max() < 0.05  # the human actor keeps SB3's mean-0 start
    raw = networks.gaussian_sample(jax.random.PRNGKey(2), jnp.repeat(mean, 8, axis=0), log_std)
    action = jnp.zeros((raw.shape[0], exo_env.action_size)).at[:, layout["exo"]].set(raw)
    torque = jax.vmap(exo_env._ctrl)(networks.postprocess_action(action))[:, exo_env._exo_id] * 100.0
    expected = 100.0 * (_clipped_normal_mean(mu, sigma) - 1.0) / 2.0
    standard_error = float(np.std(torque)) / math.sqrt(torque.size)
    measured = float(np.mean(torque))
    assert abs(measured - expected) < 4 * standard_error + 0.1, (measured, expected)
    assert (expected > -4.2 and expected < -4.0) if preset == "walk" else abs(expected + 50.0) < 1e-9


def test_initial_means_and_log_stds_are_checked():
    with pytest.raises(ValueError, match=r"initial_mean\['exo'\]=1.0; must be a number in \(-1, 1\)"):
        networks.NetworkConfig(initial_mean={"exo": 1.0})
    message = r"agent_log_std_init\['critic'\]=0.0; must be a finite number for an agent of "
    with pytest.raises(ValueError, match=message + r"actor_hidden_sizes \(\['exo', 'human'\]\)"):
        networks.NetworkConfig(agent_log_std_init={"critic": 0.0})
    with pytest.raises(ValueError, match=r"initial_mean\['exoo'\]=0.9"):
        networks.NetworkConfig(initial_mean={"exoo": 0.9})
    with pytest.raises(ValueError, match=r"initial_mean=0.5; must map agent names"):
        networks.NetworkConfig(initial_mean=0.5)
    with pytest.raises(ValueError, match=r"agent\(s\) \['exoo'\], not among \['human'\]"):
        networks.make_ppo_networks(4, 4, {"human": 2}, {"human": (8,)}, (8,), initial_mean={"exoo": 0.5})


class _ScheduledToyEnv(ToyReachEnv):
    """ToyReachEnv whose info carries a value set by training (`training_schedule`), copied into the
    step metrics so that the rollout shows what the env saw."""

    def reset(self, rng):
        state = super().reset(rng)
        return state.replace(info={**state.info, "seen": jnp.zeros(())},
                             metrics={**state.metrics, "seen": jnp.zeros(())})

    def step(self, state, action):
        out = super().step(state, action)
        return out.replace(metrics={**out.metrics, "seen": state.info["seen"]})

    def training_schedule(self, env_steps):
        return {"seen": env_steps / 1000.0}


def test_training_schedule_reaches_every_env_step_of_the_rollout():
    init_fn, update_fn = ppo.make_ppo(_ScheduledToyEnv(exo=True), TINY, episode_length=TOY_EPISODE)
    state = init_fn(jax.random.PRNGKey(0))
    per_iteration = TINY.env_steps_per_iteration
    for k in range(3):
        state, metrics = update_fn(state)
        # Set before the rollout, from the env steps taken before it: every step of rollout k saw it.
        expected = k * per_iteration / 1000.0
        assert float(metrics["env/seen"]) == pytest.approx(expected, rel=1e-6)
        assert float(metrics["schedule/seen"]) == pytest.approx(expected, rel=1e-6)
        np.testing.assert_allclose(np.asarray(state.env_state.info["seen"]), expected, rtol=1e-6)
    # An env without a schedule logs none.
    plain_init, plain_update = ppo.make_ppo(ToyReachEnv(exo=True), TINY, episode_length=TOY_EPISODE)
    assert not any(k.startswith("schedule/") for k in plain_update(plain_init(jax.random.PRNGKey(0)))[1])


def test_adaptive_schedule_moves_after_each_rollout_from_its_termination_rate():
    init_fn, update_fn = ppo.make_ppo(CurriculumToyEnv(exo=True), TINY, episode_length=TOY_EPISODE)
    state = init_fn(jax.random.PRNGKey(0))
    per_iteration = TINY.env_steps_per_iteration
    expected, rates = 0.0, []
    for _ in range(3):
        state, metrics = update_fn(state)
        # The rollout ran with the value left by the previous one, and hands on its own.
        assert float(metrics["env/stage"]) == pytest.approx(expected, rel=1e-5, abs=1e-7)
        assert float(metrics["schedule/stage"]) == pytest.approx(expected, rel=1e-5, abs=1e-7)
        rates.append(float(metrics["rollout/termination_rate"]))
        expected += rates[-1] + per_iteration / 1000.0
        np.testing.assert_allclose(np.asarray(state.env_state.info["stage"]), expected, rtol=1e-5)
    assert max(rates) > 0  # episodes ended, so the rate that was handed on is not trivially 0


def test_widen_inputs_keeps_what_the_networks_compute_and_refuses_to_drop_inputs():
    # A critic and an actor of 5 inputs ("a" 2, "b" 3) widened to a layout that puts a new "n" (2) between
    # them and a new "z" (1) at the end of the critic's input.
    source = {"state": (("a", 2), ("b", 3)), "critic": (("a", 2), ("b", 3))}
    layout = {"state": source["state"], "critic": (("a", 2), ("n", 2), ("b", 3), ("z", 1))}
    critic = networks.Critic(hidden_sizes=(8,))
    actor = networks.GaussianActor(action_size=2, hidden_sizes=(8,))
    k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(0), 4)
    params = {"critic": critic.init(k1, jnp.zeros((1, 5))), "human": actor.init(k2, jnp.zeros((1, 5)))}
    data = jax.random.normal(k3, (64, 5)) * 3.0 + 1.0
    stats = running_statistics.init_state({"state": jnp.zeros(5), "critic": jnp.zeros(5)})
    stats = running_statistics.update(stats, {"state": data, "critic": data})
    wide_params, wide_stats, added = ppo.widen_inputs(
        params, stats, source, layout, {"human": "state", "critic": "critic"})
    assert added == {"critic": ["n", "z"]}
    np.testing.assert_array_equal(np.asarray(wide_stats.mean["state"]), np.asarray(stats.mean["state"]))
    new = np.array([2, 3, 7])
    np.testing.assert_array_equal(np.asarray(wide_stats.mean["critic"])[new], 0.0)
    np.testing.assert_allclose(np.asarray(wide_stats.std["critic"])[new], 1.0, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(wide_stats.std["critic"])[[0, 1, 4, 5, 6]],
                                  np.asarray(stats.std["critic"]))
    # Same values on the source's inputs, whatever the new ones hold.
    extra = jax.random.normal(k4, (64, 3)) * 10.0
    wide = jnp.concatenate([data[:, :2], extra[:, :2], data[:, 2:], extra[:, 2:]], axis=1)
    def value(p, stats_, obs):
        one = running_statistics.RunningStatisticsState(
            count=stats_.count, mean=stats_.mean["critic"], summed_variance=stats_.summed_variance["critic"],
            std=stats_.std["critic"])
        return critic.apply(p["critic"], running_statistics.normalize(obs, one))

    before, after = value(params, stats, data), value(wide_params, wide_stats, wide)
    np.testing.assert_allclose(np.asarray(after), np.asarray(before), rtol=1e-5, atol=1e-6)
    assert np.abs(np.asarray(before)).max() > 1e-3
    assert wide_params["human"] is params["human"]
    # The source's own layout is a no-op; dropping or resizing a segment is refused by name.
    assert ppo.widen_inputs(params, stats, source, source, {"critic": "critic"})[2] == {}
    with pytest.raises(ValueError, match=r"obs 'critic': the source observes 'b' \(3\), which this run's"):
        ppo.widen_inputs(params, stats, source, {**layout, "critic": (("a", 2), ("z", 3))}, {})
    with pytest.raises(ValueError, match=r"segment 'b' has 3 features in the source, 4 here"):
        ppo.widen_inputs(params, stats, source, {**layout, "critic": (("a", 2), ("b", 4))}, {})
