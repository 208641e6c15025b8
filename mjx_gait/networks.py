"""Actor and critic networks for multi-agent PPO: one Gaussian actor per agent, one centralized critic.

References: Brax `brax/training/agents/ppo/networks.py` (init/apply pairs, `brax.training.networks.MLP`);
SB3 `ActorCriticPolicy` / `DiagGaussianDistribution` and MyoAssist `rl_train/train/policies/rl_agent_exo.py`
(tanh MLPs, tanh-bounded action mean, state-independent log-std, clipped Gaussian actions).

Action distribution: a *clipped* Gaussian, as in SB3 PPO (which MyoAssist, the paper's framework, uses).
The raw sample `u ~ N(mean, exp(log_std))` is what PPO stores and scores (`gaussian_log_prob(u)`, and
the entropy is the analytic Gaussian entropy); the env receives `clip(u, -1, 1)`. Brax's tanh-squashed
Gaussian would need a sampled entropy estimate and a Jacobian term, and would change the behaviour of a
policy trained with SB3-style settings (log-std 0 at init, tanh-bounded mean), so we follow SB3.
"""

import dataclasses
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.networks import MLP
from flax import linen

Params = dict

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": linen.tanh,
    "relu": linen.relu,
    "elu": linen.elu,
    "swish": linen.swish,
    "gelu": linen.gelu,
}

# Reserved top-level key of the params dict for the shared critic; every other key is an agent name.
CRITIC = "critic"


def _default_actor_hidden_sizes() -> dict[str, tuple[int, ...]]:
    # MyoAssist's `net_arch` for the separated-network human-exo policy.
    return {"human": (64, 64), "exo": (32, 8)}


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Architecture and initialization of the actors and the critic (`PPOConfig.network`)."""

    actor_hidden_sizes: Mapping[str, tuple[int, ...]] = dataclasses.field(
        default_factory=_default_actor_hidden_sizes
    )
    """Hidden layer widths per agent name (MyoAssist: human (64, 64), exo (32, 8))."""
    critic_hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the critic (MyoAssist: (64, 64))."""
    activation: str = "tanh"
    """Hidden activation of every network: one of `ACTIVATIONS` (SB3/MyoAssist: tanh)."""
    log_std_init: float = 0.0
    """Initial log standard deviation of every actor (SB3/MyoAssist: 0)."""
    squash_mean: bool = True
    """tanh on the actor mean, as MyoAssist's actor heads."""
    initial_mean: Mapping[str, float] = dataclasses.field(default_factory=dict)
    """Initial action mean per agent, in (-1, 1) action units (the output layer's bias; through tanh when
    `squash_mean`); agents not named start at 0, as SB3/MyoAssist. The exo's action 0 is -50 N·m (its ctrl
    (a - 1) / 2 spans [-1, 0]), so a fresh exo actor at 0 imposes assistance; near 1 it starts near zero
    torque and learns to assist."""
    agent_log_std_init: Mapping[str, float] = dataclasses.field(default_factory=dict)
    """`log_std_init` per agent where it differs from the common one."""

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation={self.activation!r}; allowed: {sorted(ACTIVATIONS)}")
        sizes = self.actor_hidden_sizes
        if not isinstance(sizes, Mapping) or not sizes:
            raise ValueError(
                f"actor_hidden_sizes={sizes!r}; must map agent names to layer widths, e.g. "
                f"{_default_actor_hidden_sizes()}"
            )
        if CRITIC in sizes:
            raise ValueError(f"actor_hidden_sizes has an agent {CRITIC!r}: that name is the shared critic's")
        for agent, widths in sizes.items():
            _check_widths(f"actor_hidden_sizes[{agent!r}]", widths)
        _check_widths("critic_hidden_sizes", self.critic_hidden_sizes)
        ok = isinstance(self.log_std_init, int | float) and not isinstance(self.log_std_init, bool)
        if not (ok and np.isfinite(self.log_std_init)):
            raise ValueError(f"log_std_init={self.log_std_init!r}; must be a finite number")
        if not isinstance(self.squash_mean, bool):
            raise ValueError(f"squash_mean={self.squash_mean!r}; must be true or false")
        for name, table, ok, allowed in (
            ("initial_mean", self.initial_mean, lambda v: -1.0 < v < 1.0, "a number in (-1, 1)"),
            ("agent_log_std_init", self.agent_log_std_init, np.isfinite, "a finite number"),
        ):
            if not isinstance(table, Mapping):
                raise ValueError(f"{name}={table!r}; must map agent names to numbers, e.g. {{'exo': 0.9}}")
            for agent, value in table.items():
                number = isinstance(value, int | float) and not isinstance(value, bool)
                if agent not in sizes or not (number and ok(value)):
                    raise ValueError(
                        f"{name}[{agent!r}]={value!r}; must be {allowed} for an agent of "
                        f"actor_hidden_sizes ({sorted(sizes)})"
                    )



def _check_widths(name: str, sizes) -> None:
    ok = isinstance(sizes, tuple | list) and all(
        isinstance(s, int | np.integer) and not isinstance(s, bool) and s > 0 for s in sizes
    )
    if not ok:
        raise ValueError(f"{name}={sizes!r}; must be a tuple of positive ints, e.g. (64, 64)")

_LOG_2PI_E = float(np.log(2.0 * np.pi * np.e))
_LOG_2PI = float(np.log(2.0 * np.pi))


class GaussianActor(linen.Module):
    """MLP action mean plus a state-independent learnable log-std (SB3 `DiagGaussianDistribution`).

    `__call__(obs[..., obs_dim]) -> (mean[..., action_size], log_std[action_size])`.
    """

    action_size: int
    hidden_sizes: Sequence[int]
    activation: str = "tanh"
    log_std_init: float = 0.0
    # MyoAssist ends the actor MLP with tanh so the mean lies in the action range [-1, 1].
    squash_mean: bool = True

    @linen.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        # SB3's orthogonal init: gain sqrt(2) for hidden layers, 0.01 for the action head.
        mean = MLP(
            layer_sizes=(*self.hidden_sizes, self.action_size),
            activation=ACTIVATIONS[self.activation],
            kernel_init=linen.initializers.orthogonal(np.sqrt(2.0)),
            output_kernel_init=linen.initializers.orthogonal(0.01),
            name="mlp",
        )(obs)
        if self.squash_mean:
            mean = jnp.tanh(mean)
        log_std = self.param("log_std", linen.initializers.constant(self.log_std_init), (self.action_size,))
        return mean, log_std


class Critic(linen.Module):
    """MLP state value: `__call__(obs[..., obs_dim]) -> value[...]`."""

    hidden_sizes: Sequence[int]
    activation: str = "tanh"

    @linen.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        value = MLP(
            layer_sizes=(*self.hidden_sizes, 1),
            activation=ACTIVATIONS[self.activation],
            kernel_init=linen.initializers.orthogonal(np.sqrt(2.0)),
            output_kernel_init=linen.initializers.orthogonal(1.0),
            name="mlp",
        )(obs)
        return value[..., 0]


@dataclasses.dataclass(frozen=True)
class Network:
    """An (init, apply) pair: `init(rng) -> params`, `apply(params, obs) -> output`."""

    init: Callable[[jax.Array], Params]
    apply: Callable[[Params, jax.Array], object]


@dataclasses.dataclass(frozen=True)
class PPONetworks:
    """One actor per agent and the shared critic.

    `actors[name].apply(params, obs[..., policy_obs_size]) -> (mean[..., a], log_std[a])`;
    `critic.apply(params, obs[..., value_obs_size]) -> value[...]`.
    """

    actors: Mapping[str, Network]
    critic: Network

    @property
    def agent_names(self) -> tuple[str, ...]:
        return tuple(self.actors)

    def init(self, rng: jax.Array) -> Params:
        """Fresh params `{agent: actor params, ..., "critic": critic params}`; one key per network."""
        keys = jax.random.split(rng, len(self.actors) + 1)
        params = {
            name: actor.init(key) for (name, actor), key in zip(self.actors.items(), keys[:-1], strict=True)
        }
        params[CRITIC] = self.critic.init(keys[-1])
        return params


def output_layer(mlp: Mapping) -> str:
    """The name of an `MLP`'s last Dense in its params ('hidden_<n>' with the largest n)."""
    return max(mlp, key=lambda name: int(name.rsplit("_", 1)[1]))


def _make_network(module: linen.Module, obs_size: int, head_bias: float = 0.0) -> Network:
    dummy_obs = jnp.zeros((1, obs_size))

    def init(rng):
        params = module.init(rng, dummy_obs)
        if head_bias:  # the last Dense of the MLP: same tree as at bias 0, so checkpoints and transfers match
            mlp = params["params"]["mlp"]
            last = output_layer(mlp)
            mlp[last]["bias"] = jnp.full_like(mlp[last]["bias"], head_bias)
        return params

    return Network(init=init, apply=module.apply)


def _head_bias(mean: float, squash_mean: bool) -> float:
    """The output bias that puts the initial action mean at `mean` (the head's kernel starts near 0)."""
    return float(np.arctanh(mean)) if squash_mean else float(mean)


def make_ppo_networks(
    policy_obs_size: int,
    value_obs_size: int,
    agent_action_sizes: Mapping[str, int],
    actor_hidden_sizes: Mapping[str, Sequence[int]],
    critic_hidden_sizes: Sequence[int],
    activation: str = "tanh",
    log_std_init: float | Mapping[str, float] = 0.0,
    squash_mean: bool = True,
    initial_mean: Mapping[str, float] | None = None,
) -> PPONetworks:
    """Build one `GaussianActor` per agent (all reading the same policy observation) and one critic.

    `log_std_init` may be one value or one per agent; `initial_mean[agent]` (default 0) sets the action
    head's initial bias so that agent's mean action starts there (`NetworkConfig.initial_mean`)."""
    initial_mean = dict(initial_mean or {})
    per_agent = isinstance(log_std_init, Mapping)
    log_stds = dict(log_std_init) if per_agent else {}
    unknown = sorted((set(initial_mean) | set(log_stds)) - set(agent_action_sizes))
    if unknown:
        raise ValueError(
            f"initial mean or log-std for agent(s) {unknown}, not among {sorted(agent_action_sizes)}"
        )
    if CRITIC in agent_action_sizes:
        raise ValueError(f"agent name {CRITIC!r} is reserved for the shared critic; rename that agent")
    missing = [name for name in agent_action_sizes if name not in actor_hidden_sizes]
    if missing:
        raise ValueError(
            f"no actor_hidden_sizes for agent(s) {missing}; given for {sorted(actor_hidden_sizes)}"
        )
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation={activation!r}; allowed: {sorted(ACTIVATIONS)}")
    actors = {
        name: _make_network(
            GaussianActor(
                action_size=int(size),
                hidden_sizes=tuple(actor_hidden_sizes[name]),
                activation=activation,
                log_std_init=float(log_stds.get(name, 0.0) if per_agent else log_std_init),
                squash_mean=squash_mean,
            ),
            policy_obs_size,
            head_bias=_head_bias(initial_mean.get(name, 0.0), squash_mean),
        )
        for name, size in agent_action_sizes.items()
    }
    critic = _make_network(
        Critic(hidden_sizes=tuple(critic_hidden_sizes), activation=activation), value_obs_size
    )
    return PPONetworks(actors=actors, critic=critic)


def gaussian_sample(rng: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Raw (unclipped) sample `u = mean + exp(log_std) * eps`, shape of `mean`."""
    return mean + jnp.exp(log_std) * jax.random.normal(rng, mean.shape, mean.dtype)


def gaussian_log_prob(raw_action: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Diagonal Gaussian log-density of the raw action, summed over the last axis: `[...]`."""
    z = (raw_action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * _LOG_2PI, axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Diagonal Gaussian entropy summed over the last axis (state-independent std: a scalar)."""
    return jnp.sum(log_std + 0.5 * _LOG_2PI_E, axis=-1)


def postprocess_action(raw_action: jax.Array) -> jax.Array:
    """The action the env receives: the raw Gaussian sample clipped to [-1, 1] (SB3 behaviour)."""
    return jnp.clip(raw_action, -1.0, 1.0)
