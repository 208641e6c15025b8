"""Several weakness conditions and seeds trained in one program: PPO train states vmapped over members
(condition x seed), right-leg strength alpha a batched model parameter (paper stage 2; issue 13).

References: PureJaxRL `purejaxrl/ppo.py` (`jax.vmap(make_train(config))(seeds)`); brax
`DomainRandomizationVmapWrapper` (per-env systems), which `GaitEnv.strength_randomization` feeds.

`make_batched_ppo(env, config, alphas) -> (init_fn, update_fn)` is `ppo.make_ppo` vmapped over M members:
every leaf of the `TrainState` has a leading member axis `[M]`, and member m's envs step at right-leg
strength `alphas[m]` (traced, so one compiled iteration serves every alpha). Member m computes what
`ppo.make_ppo` on an env built at `alphas[m]`, initialized from the same key, computes: the same
parameters up to float rounding (tests/test_batched.py). `member_grid(alphas, seeds)` lays out C
conditions x S seeds condition-major (member c * S + s), keyed as a single run of that seed
(`jax.random.PRNGKey(seed)`), so members that share a seed share their env resets and noise.

Every env gets its own copy of the strength fields (`env.strength_randomization`), not one per member:
MJX-Warp flattens nested vmaps into one world axis and picks a batched model field by world index modulo
its batch size, so a model batched only over members would give envs other members' strengths.
The env contract is `GaitEnv`'s: a traceable `strength_randomization(alphas [num_envs])`.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env

from mjx_gait import ppo


def _check_strengths(alphas) -> list[float]:
    values = [float(a) for a in np.ravel(np.asarray(alphas, dtype=np.float64))]
    if not values:
        raise ValueError("alphas is empty: give at least one right-leg strength in (0, 1]")
    for a in values:
        if not 0.0 < a <= 1.0:
            raise ValueError(f"alpha {a!r} is outside (0, 1]: alpha is the right leg's strength fraction")
    return values


def member_grid(alphas: Sequence[float], seeds: Sequence[int]) -> list[tuple[float, int]]:
    """`(alpha, seed)` of each member, condition-major: member `c * len(seeds) + s` is
    `(alphas[c], seeds[s])`. ValueError naming the value unless every alpha is in (0, 1] and the
    conditions are distinct at two decimals (which name run directories and evaluation labels), and the
    seeds are distinct ints >= 0."""
    values = _check_strengths(alphas)
    names = [f"{a:.2f}" for a in values]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise ValueError(
                f"alphas {values[names.index(name)]!r} and {values[i]!r} are the same condition at two "
                f"decimals (alpha {name}): give each condition once"
            )
    seeds = list(seeds)
    ok = all(isinstance(s, int | np.integer) and not isinstance(s, bool) and s >= 0 for s in seeds)
    if not seeds or not ok or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds={seeds!r}: need at least one seed, each an int >= 0 and given once")
    return [(a, int(s)) for a in values for s in seeds]


def member_keys(grid: Sequence[tuple[float, int]]) -> jax.Array:
    """`[M, 2]` raw keys: `jax.random.PRNGKey(seed)` of each member, what a single run starts from."""
    return jnp.stack([jax.random.PRNGKey(seed) for _, seed in grid])


def _sized_for_members(env: Env, num_members: int) -> Env:
    """`env`, or where it has `sized_for` (GaitEnv, impl="warp") a shallow copy that sizes the contact
    buffer for `num_members` times the batch it is reset with: all members' envs share that one buffer,
    and the wrappers only see one member's batch."""
    sized_for = getattr(type(env), "sized_for", None)
    if sized_for is None or num_members == 1:
        return env
    member_env = copy.copy(env)  # the wrappers also swap its `sys` while tracing
    member_env.sized_for = lambda num_envs: sized_for(member_env, num_envs * num_members)
    return member_env


def make_batched_ppo(
    env: Env, config: ppo.PPOConfig, alphas: Sequence[float], episode_length: int | None = None
) -> tuple[Callable[..., ppo.TrainState], Callable[[ppo.TrainState], tuple[ppo.TrainState, ppo.Metrics]]]:
    """`ppo.make_ppo`'s pair for M = len(alphas) members, member m at right-leg strength `alphas[m]`
    (repeats allowed: one entry per member, see `member_grid`); both jitted.

    `init_fn(keys [M, 2], params=None, normalizer=None) -> TrainState [M, ...]`: member m is
    `ppo.make_ppo(env at alphas[m], config)`'s `init_fn(keys[m], params, normalizer)`; the given
    networks and normalizer (a transfer source, e.g. the baseline) start every member; with
    `per_member=True` they are stacked `[M, ...]`, member m starting from entry m (`stack_members`).
    `update_fn(state [M, ...]) -> (state, metrics [M])`: one iteration of every member.
    Each member has `config.num_envs` envs, M * num_envs in all. `episode_length`: as `ppo.make_ppo`'s
    (for an env without a config that states it).
    """
    alphas = jnp.asarray(_check_strengths(alphas), jnp.float32)
    member_env = _sized_for_members(env, alphas.shape[0])

    def member_fns(alpha):
        # Built while tracing, for the traced alpha.
        randomize = env.strength_randomization(jnp.full(config.num_envs, alpha))
        return ppo.make_ppo(member_env, config, randomization_fn=randomize, episode_length=episode_length)

    def init_fn(keys: jax.Array, params: Mapping | None = None, normalizer=None, per_member: bool = False):
        if keys.shape[0] != alphas.shape[0]:
            raise ValueError(f"keys for {keys.shape[0]} members, alphas for {alphas.shape[0]}")
        if per_member:  # params and normalizer carry a leading member axis: one source per member
            return jax.vmap(lambda a, k, p, n: member_fns(a)[0](k, params=p, normalizer=n))(
                alphas, keys, params, normalizer
            )
        return jax.vmap(lambda a, k: member_fns(a)[0](k, params=params, normalizer=normalizer))(alphas, keys)

    def update_fn(state: ppo.TrainState) -> tuple[ppo.TrainState, ppo.Metrics]:
        return jax.vmap(lambda a, s: member_fns(a)[1](s))(alphas, state)

    return jax.jit(init_fn, static_argnames="per_member"), jax.jit(update_fn)


def member(tree, m: int):
    """Member m of a `[M, ...]` tree (a TrainState without impl="warp" env state, metrics)."""
    return jax.tree.map(lambda x: x[m], tree)


def stack_members(trees: Sequence):
    """Equal trees, one per member -> one tree with a leading member axis (`member`'s inverse)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def member_shapes(batched_shapes):
    """One member's `jax.ShapeDtypeStruct`s from those of a `[M, ...]` tree (`jax.eval_shape`)."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), batched_shapes)
