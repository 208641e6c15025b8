"""PPO math as pure functions: GAE, the clipped surrogate, the value loss, and their multi-agent sum.

References: Schulman et al. 2017 (PPO), Schulman et al. 2016 (GAE); Brax `brax/training/agents/ppo/losses.py`;
SB3 `stable_baselines3/ppo/ppo.py` and `common/buffers.py` (loss definitions, truncation bootstrap,
per-minibatch advantage normalization, approx-KL and clip-fraction statistics).
"""

from collections.abc import Mapping

import jax
import jax.numpy as jnp


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    bootstrap_value: jax.Array,
    terminations: jax.Array,
    truncations: jax.Array,
    *,
    gamma: float,
    gae_lambda: float,
    truncation_values: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Generalized advantage estimation on time-major data.

    Args:
      rewards: `[T, B]` reward of the transition taken at step t.
      values: `[T, B]` V(s_t).
      bootstrap_value: `[B]` V(s_T), the state after the last step.
      terminations: `[T, B]` 1.0 where step t ended the episode by termination (no bootstrap).
      truncations: `[T, B]` 1.0 where step t ended the episode by a time limit: the trace is cut, but the
        return is bootstrapped with `truncation_values[t]` instead of being zeroed (as in SB3, unlike
        Brax which drops truncated steps from the loss).
      gamma: discount.
      gae_lambda: GAE lambda.
      truncation_values: `[T, B]` V(final state of step t) where step t was truncated. Defaults to
        `values` (V(s_t), the RSL-RL approximation when the pre-reset observation is unavailable).

    Returns:
      `(advantages [T, B], value_targets [T, B])`, value targets are the lambda-returns `A + V`.
      Both carry no gradient.
    """
    if truncation_values is None:
        truncation_values = values
    next_values = jnp.concatenate([values[1:], bootstrap_value[None]], axis=0)
    next_values = jnp.where(truncations > 0, truncation_values, next_values)
    deltas = rewards + gamma * (1.0 - terminations) * next_values - values
    # The lambda-trace never crosses an episode boundary, whichever way the episode ended.
    continues = 1.0 - jnp.clip(terminations + truncations, 0.0, 1.0)

    def backward(advantage_next, inputs):
        delta, cont = inputs
        advantage = delta + gamma * gae_lambda * cont * advantage_next
        return advantage, advantage

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(bootstrap_value), (deltas, continues), reverse=True)
    advantages = jax.lax.stop_gradient(advantages)
    return advantages, jax.lax.stop_gradient(advantages + values)


def normalize_advantages(advantages: jax.Array, axis_name: str | None = None, eps: float = 1e-8) -> jax.Array:
    """`(A - mean) / (std + eps)` over all elements (SB3, per minibatch).

    Under data parallelism (`axis_name` set) mean and std are those of the global minibatch.
    """
    mean = jnp.mean(advantages)
    mean_sq = jnp.mean(advantages**2)
    if axis_name is not None:
        mean, mean_sq = jax.lax.pmean((mean, mean_sq), axis_name)
    std = jnp.sqrt(jnp.maximum(mean_sq - mean**2, 0.0))
    return (advantages - mean) / (std + eps)


def compute_policy_loss(
    log_prob: jax.Array, old_log_prob: jax.Array, advantages: jax.Array, clip_epsilon: float
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Clipped surrogate `-mean(min(r A, clip(r, 1-eps, 1+eps) A))`, `r = exp(log_prob - old_log_prob)`.

    All inputs `[N]`. Returns the loss and `{"approx_kl", "clip_fraction"}` (SB3 definitions:
    `mean((r - 1) - log r)` and `mean(|r - 1| > eps)`).
    """
    log_ratio = log_prob - old_log_prob
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(
        ratio * advantages, jnp.clip(ratio, 1.0 - clip_epsilon, 1.0 + clip_epsilon) * advantages
    )
    stats = {
        "approx_kl": jax.lax.stop_gradient(jnp.mean((ratio - 1.0) - log_ratio)),
        "clip_fraction": jax.lax.stop_gradient(
            jnp.mean((jnp.abs(ratio - 1.0) > clip_epsilon).astype(jnp.float32))
        ),
    }
    return -jnp.mean(surrogate), stats


def compute_value_loss(
    values: jax.Array, old_values: jax.Array, value_targets: jax.Array, clip_epsilon: float | None = None
) -> jax.Array:
    """`mean((target - V)^2)` (SB3's `F.mse_loss`, no 1/2).

    With `clip_epsilon`, V is first clipped to `old_values +- clip_epsilon` (SB3's `clip_range_vf`,
    which clips the prediction rather than taking PPO2's max of clipped and unclipped losses).
    """
    if clip_epsilon is not None:
        values = old_values + jnp.clip(values - old_values, -clip_epsilon, clip_epsilon)
    return jnp.mean((value_targets - values) ** 2)


def compute_entropy_loss(entropy: jax.Array) -> jax.Array:
    """`-mean(entropy)`: minimizing it raises the entropy."""
    return -jnp.mean(entropy)


def compute_ppo_loss(
    log_probs: Mapping[str, jax.Array],
    old_log_probs: Mapping[str, jax.Array],
    entropies: Mapping[str, jax.Array],
    values: jax.Array,
    old_values: jax.Array,
    advantages: jax.Array,
    value_targets: jax.Array,
    *,
    clip_epsilon: float,
    value_clip_epsilon: float | None,
    entropy_coef: float,
    value_coef: float,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Multi-agent PPO loss with a shared critic (paper eq. 1 with r_h = r_e, beta = 1).

    `total = sum_agent [L_clip(agent's own ratio, A) + entropy_coef * L_ent(agent)] + value_coef * L_V`,
    every agent's surrogate using the same `advantages`. Each agent's term depends on its own
    log-probabilities only, so with separate actor networks each actor's gradient comes from its own
    ratio. Dicts are keyed by agent name; arrays are `[N]`.

    Returns the total loss and metrics: `loss/total`, `loss/value`, and per agent `loss/policy/<a>`,
    `entropy/<a>`, `approx_kl/<a>`, `clip_fraction/<a>`.
    """
    value_loss = compute_value_loss(values, old_values, value_targets, value_clip_epsilon)
    total = value_coef * value_loss
    metrics = {"loss/value": value_loss}
    for name in log_probs:
        policy_loss, stats = compute_policy_loss(
            log_probs[name], old_log_probs[name], advantages, clip_epsilon
        )
        entropy_loss = compute_entropy_loss(entropies[name])
        total = total + policy_loss + entropy_coef * entropy_loss
        metrics[f"loss/policy/{name}"] = policy_loss
        metrics[f"entropy/{name}"] = -entropy_loss
        metrics[f"approx_kl/{name}"] = stats["approx_kl"]
        metrics[f"clip_fraction/{name}"] = stats["clip_fraction"]
    metrics["loss/total"] = total
    return total, metrics
