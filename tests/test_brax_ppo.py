"""With exo=False the env trains unchanged under Brax's own PPO (a real client of the brax Env API)."""

import functools

import jax
import numpy as np
from brax.envs.fast import Fast


def test_brax_ppo_trains_on_gait_env():
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    from mjx_gait import make_env
    from mjx_gait.compat import enable_brax_training

    enable_brax_training()
    env = make_env(exo=False, episode_length=20)
    make_policy, params, _ = ppo.train(
        environment=env,
        num_timesteps=128,
        episode_length=20,
        num_envs=4,
        batch_size=4,
        num_minibatches=2,
        unroll_length=8,
        num_updates_per_batch=1,
        num_evals=0,  # no evaluator: one compiled env step fewer on the CI machine
        # brax still resets its evaluator's envs once (num_evals=0 never steps them): brax's trivial test
        # env stands in, sparing a compile of the gait env's reset (about 17 s on 2 CPU cores).
        eval_env=Fast(),
        seed=0,
        normalize_observations=True,
        network_factory=functools.partial(
            ppo_networks.make_ppo_networks, policy_obs_key="state", value_obs_key="critic"
        ),
    )
    normalizer = params[0]
    assert int(normalizer.count) >= 32  # observations from the rollouts went through brax
    policy = make_policy(params, deterministic=True)
    # The normalizer's running mean of the observations the rollouts produced: an observation dict of
    # the env's own layout and values, without compiling another reset of the gait env.
    obs = jax.tree.map(np.asarray, normalizer.mean)
    assert {k: v.shape for k, v in obs.items()} == {k: tuple(s) for k, s in env.observation_size.items()}
    assert all(np.isfinite(v).all() and np.abs(v).max() > 0 for v in obs.values())
    action, _ = policy(jax.tree.map(lambda x: x[None], obs), jax.random.PRNGKey(1))
    assert action.shape == (1, 26) and np.isfinite(np.asarray(action)).all()
