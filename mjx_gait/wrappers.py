"""Batching, episodes and auto-reset for brax envs, safe for MJX-Warp's shared buffers.

Reference: brax `brax/envs/wrappers/training.py` (`wrap`: Vmap -> Episode -> AutoReset). The PPO learner
depends on this module, not on a particular env. Two differences from brax: an impl="warp" `mjx.Data`
keeps its contact buffers (one for all envs, not one per env) through auto-reset and per-env maps, and a
batched reset enters the env's `sized_for(num_envs)` where it has one (`env.GaitEnv`), so those buffers
are sized for the batch. `FinalObservationWrapper` keeps the observation an episode ended on.
"""

from __future__ import annotations

import contextlib
import numbers
from collections.abc import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers import training as brax_training
from mujoco import mjx


def _shared_leaf(path) -> bool:
    """Whether an MJX-Warp Data leaf is one buffer for all envs (the contact arrays), not one per env."""
    from mujoco.mjx._src.types import tree_path_to_attr_str
    from mujoco.mjx.warp import types as mjxw_types

    return not mjxw_types._BATCH_DIM["Data"].get(tree_path_to_attr_str(path), True)


def _map_data_aware(fn, *trees):
    """`jax.tree.map(fn, *trees)`, except that leaves of an MJX-Warp `mjx.Data` shared by all envs (its
    contact buffers) pass through from the last tree unchanged."""

    def visit(*nodes):
        if not isinstance(nodes[-1], mjx.Data):
            return fn(*nodes)
        warp = nodes[-1].impl == mjx.Impl.WARP
        return jax.tree_util.tree_map_with_path(
            lambda path, *x: x[-1] if warp and _shared_leaf(path) else fn(*x), *nodes
        )

    return jax.tree.map(visit, *trees, is_leaf=lambda x: isinstance(x, mjx.Data))


def where_done(done: jax.Array, x, y):
    """Per env of a batch `[B, ...]`: x where done, else y (brax's auto-reset rule: leaves without the
    batch axis keep y). MJX-Warp's shared contact buffers keep y, as `mjx.Data.where` does in a vmap."""

    def pick(a, b):
        if done.ndim and (b.ndim == 0 or b.shape[0] != done.shape[0]):
            return b
        return jnp.where(jnp.reshape(done, done.shape + (1,) * (b.ndim - done.ndim)), a, b)

    return _map_data_aware(pick, x, y)


def map_per_env(fn, tree):
    """`jax.tree.map(fn, tree)` over the per-env leaves of a batched tree (e.g. to tile or index envs);
    MJX-Warp's shared contact buffers are left as they are."""
    return _map_data_aware(fn, tree)


def _sized_reset(wrapper, rng: jax.Array, reset):
    # An env with `sized_for` (GaitEnv: impl="warp" buffers) is told the batch size while its reset traces.
    sized_for = getattr(wrapper.env.unwrapped, "sized_for", None)
    num_envs = getattr(wrapper, "batch_size", None) or rng.shape[0]  # VmapWrapper(batch_size) splits one key
    with sized_for(num_envs) if sized_for else contextlib.nullcontext():
        return reset(rng)


class VmapWrapper(brax_training.VmapWrapper):
    """brax's VmapWrapper; an env's `sized_for(num_envs)` (GaitEnv, impl="warp") is entered while a batch
    is reset, so the shared contact buffer is sized for it."""

    def reset(self, rng: jax.Array) -> State:
        return _sized_reset(self, rng, super().reset)


class DomainRandomizationVmapWrapper(brax_training.DomainRandomizationVmapWrapper):
    """brax's DomainRandomizationVmapWrapper; impl="warp" buffers sized as in `VmapWrapper`."""

    def reset(self, rng: jax.Array) -> State:
        return _sized_reset(self, rng, super().reset)


class AutoResetWrapper(brax_training.AutoResetWrapper):
    """brax's AutoResetWrapper, merging with `where_done` so that it also serves impl="warp"."""

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:
            steps = state.info["steps"]
            state.info.update(steps=jnp.where(state.done, jnp.zeros_like(steps), steps))
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
        pipeline_state = where_done(state.done, state.info["first_pipeline_state"], state.pipeline_state)
        obs = where_done(state.done, state.info["first_obs"], state.obs)
        return state.replace(pipeline_state=pipeline_state, obs=obs)


class FinalObservationWrapper(Wrapper):
    """Keeps each step's observation in `info["final_obs"]` before AutoResetWrapper replaces it.

    Sits between EpisodeWrapper and AutoResetWrapper, so where `done` it holds the observation the
    episode ended on: the state a truncated episode's return is bootstrapped from.
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return state.replace(info={**state.info, "final_obs": state.obs})

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        return state.replace(info={**state.info, "final_obs": state.obs})


def episode_length_of(env: Env, episode_length: int | None = None) -> int:
    """The time limit to wrap `env` with: its own `config.episode_length` (a GaitEnv's EnvConfig), or
    `episode_length` for an env without one. Both, with different values, is an error: the env config
    is the one source, so the env cannot be stepped with a limit its config does not state."""
    own = getattr(getattr(env.unwrapped, "config", None), "episode_length", None)
    if own is None:
        if episode_length is None:
            raise ValueError(
                f"{type(env.unwrapped).__name__} has no config.episode_length: pass episode_length"
            )
        own = episode_length
    elif episode_length is not None and episode_length != own:
        raise ValueError(
            f"episode_length={episode_length!r}, but the env's config.episode_length is {own}: the time "
            f"limit is the env config's, so build the env with episode_length={episode_length!r} instead"
        )
    if isinstance(own, bool) or not isinstance(own, numbers.Integral) or own < 1:
        raise ValueError(f"episode_length={own!r}; must be an int >= 1")
    return int(own)


def wrap_for_training(
    env: Env,
    episode_length: int | None = None,
    action_repeat: int = 1,
    randomization_fn: Callable | None = None,
    *,
    alphas=None,
) -> Wrapper:
    """Vmap (or per-env model randomization) -> Episode -> FinalObservation -> AutoReset (warp-safe).

    The time limit is `episode_length_of(env, episode_length)`; `alphas` [num_envs] gives env i the
    right-leg strength alphas[i] (a GaitEnv's `strength_randomization`), instead of a brax
    `randomization_fn`."""
    episode_length = episode_length_of(env, episode_length)
    if alphas is not None:
        if randomization_fn is not None:
            raise ValueError("pass alphas or randomization_fn, not both")
        randomization_fn = env.strength_randomization(alphas)
    if randomization_fn is None:
        wrapped = VmapWrapper(env)
    else:
        wrapped = DomainRandomizationVmapWrapper(env, randomization_fn)
    wrapped = brax_training.EpisodeWrapper(wrapped, episode_length, action_repeat)
    return AutoResetWrapper(FinalObservationWrapper(wrapped))


__all__ = [
    "AutoResetWrapper",
    "DomainRandomizationVmapWrapper",
    "FinalObservationWrapper",
    "VmapWrapper",
    "episode_length_of",
    "map_per_env",
    "where_done",
    "wrap_for_training",
]
