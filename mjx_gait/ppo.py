"""Multi-agent PPO (one actor per agent, one centralized critic) as pure, jit- and vmap-able functions.

References: Brax `brax/training/agents/ppo/train.py` (TrainingState, env wrappers, running statistics);
PureJaxRL `purejaxrl/ppo.py` (`make_train`, the whole iteration as nested `lax.scan`s); JaxMARL MAPPO
(centralized critic); SB3 `stable_baselines3/ppo/ppo.py`, which MyoAssist (the paper's framework) runs.

`make_ppo(env, config) -> (init_fn, update_fn)`; `update_fn` is one jit-compiled training iteration:
rollout (`lax.scan` over env steps), GAE, then epochs x minibatches (nested `lax.scan`).

Choices, and where they differ from SB3 / MyoAssist:
- Each agent has its own clipped surrogate on its own log-prob ratio, all with the same advantages from
  the shared critic (the brief's reading of paper eq. 1 with r_h = r_e, beta = 1). MyoAssist builds the
  agents into one SB3 policy whose ratio is over the joint (concatenated) action.
- One optimizer (Adam, eps 1e-5 as SB3's `ActorCriticPolicy`) over all networks, with one global-norm
  gradient clip over all of them: this is SB3's `clip_grad_norm_(policy.parameters())` and keeps a
  freshly added exo actor on the same step-size budget as the rest. Adam's state is rebuilt at init,
  also when networks are transferred.
- Truncated episodes are bootstrapped with V(pre-reset observation) (SB3's `terminal_observation`);
  `wrappers.FinalObservationWrapper` keeps that observation, which brax's `AutoResetWrapper` overwrites.
- Observations are normalized with brax's running statistics (mean/std per obs key, clipped to
  +-`obs_clip`). A rollout is collected and then trained on with the statistics from before it, so the
  first PPO ratio is exactly 1; the statistics are updated from the rollout's raw observations after.
  SB3 needs `VecNormalize` for this; MyoAssist does not normalize.
- No `target_kl` early stopping (data-dependent loop lengths do not fit one compiled scan); approx-KL is
  logged per agent instead.
- The rollout buffer is shuffled per epoch over all `num_envs * unroll_length` samples, as SB3.
"""

import dataclasses
import math
from collections.abc import Callable, Mapping

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.envs.base import Env, State
from brax.training.acme import running_statistics
from brax.training.types import UInt64

from mjx_gait import losses, networks
from mjx_gait.wrappers import wrap_for_training

Metrics = dict[str, jax.Array]


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters. Defaults are the paper's (SB3 defaults where the paper is silent).

    The time limit is not one of them: it is the env's (`EnvConfig.episode_length`, see `make_ppo`)."""

    num_timesteps: int = 400_000_000
    """Env steps of a whole run (paper: 4e8); sets `num_iterations` and the learning-rate decay horizon."""
    num_envs: int = 32
    """Parallel environments (paper: 32). Under data parallelism, the global count over all devices."""
    unroll_length: int = 2048
    """Env steps per env per rollout (SB3 `n_steps`; paper: 2048)."""
    minibatch_size: int = 16384
    """Samples per gradient step (SB3 `batch_size`; paper: 16384, i.e. 4 minibatches of 2048 x 32)."""
    num_epochs: int = 20
    """Passes over each rollout (SB3 `n_epochs`; paper: 20)."""
    action_repeat: int = 1
    """Env steps per policy step (brax EpisodeWrapper)."""
    gamma: float = 0.99
    """Discount, 0 < gamma <= 1 (paper: 0.99)."""
    gae_lambda: float = 0.95
    """GAE lambda, 0 <= lambda <= 1 (paper: 0.95)."""
    learning_rate: float = 5e-5
    """Adam step size (paper: 5e-5)."""
    anneal_learning_rate: bool = False
    """Decay the learning rate linearly to 0 over `num_iterations` (SB3 default: constant)."""
    desired_kl: float | None = None
    """Adapt the learning rate after every minibatch to hold the approx-KL of the agent that moved most
    near this (RSL-RL's rule: /1.5 above 2x, x1.5 below 0.5x); it carries across iterations and
    checkpoints. None: `learning_rate` fixed (or annealed)."""
    kl_per_agent: bool = False
    """With `desired_kl`: one adapted learning rate per actor, each held to its own approx-KL, and the
    critic's set by the largest KL as with one rate. With one shared rate a small actor moves only as
    fast as the largest actor's KL allows: in stage 3 the 26-D human held the rate at its 0.01 while the
    1-D exo's KL stayed near 0.0002 (results/NOTES.md, 2026-12-24)."""
    min_learning_rate: float = 1e-5
    """Lower bound of the KL-adapted learning rate (RSL-RL: 1e-5)."""
    max_learning_rate: float = 1e-2
    """Upper bound of the KL-adapted learning rate (RSL-RL: 1e-2)."""
    adam_eps: float = 1e-5
    """Adam epsilon (SB3 `ActorCriticPolicy` uses 1e-5)."""
    max_grad_norm: float | None = 0.5
    """Global-norm gradient clip over all networks; None disables it (SB3 default 0.5)."""
    clip_epsilon: float = 0.15
    """PPO ratio clip range (paper: 0.15)."""
    value_clip_epsilon: float | None = None
    """Clip range of the value prediction around its rollout value, SB3 `clip_range_vf`; None disables it."""
    entropy_coef: float = 0.0
    """Entropy bonus weight per agent (SB3 `ent_coef` default 0)."""
    value_coef: float = 0.5
    """Value loss weight (SB3 `vf_coef` default 0.5)."""
    mirror_coef: float = 0.0
    """Weight of the mirror-symmetry loss (Yu, Turk & Liu 2018): `mean ||mu(s) - M_a mu(M_s s)||^2` of
    each actor the env mirrors (`env.mirror_maps()`; in `GaitEnv` the human, not the one-sided exo), mu
    the action mean. 0 (the paper's PPO): off. For a healthy model only (`config.RunConfig` refuses it
    under weakness, whose asymmetry is what the study measures)."""
    normalize_advantages: bool = True
    """Normalize advantages per minibatch (SB3 default), once for all agents."""
    reward_scaling: float = 1.0
    """Multiplier on rewards before GAE."""
    normalize_observations: bool = True
    """Running mean/std normalization of the policy and critic observations."""
    obs_clip: float | None = 10.0
    """Normalized observations are clipped to +-obs_clip (SB3 VecNormalize default 10); None: no clip."""
    policy_obs_key: str = "state"
    """Key of `state.obs` that every actor reads (the paper's shared 65-D observation)."""
    value_obs_key: str = "critic"
    """Key of `state.obs` that the centralized critic reads."""
    network: networks.NetworkConfig = dataclasses.field(default_factory=networks.NetworkConfig)
    """Layer widths, activation and initialization of the actors and the critic."""

    def __post_init__(self):
        for name in (
            "num_timesteps",
            "num_envs",
            "unroll_length",
            "minibatch_size",
            "num_epochs",
            "action_repeat",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
                raise ValueError(f"{name}={value!r}; must be a positive int")
        _require(0.0 < self.gamma <= 1.0, f"gamma={self.gamma!r}; must satisfy 0 < gamma <= 1")
        _require(
            0.0 <= self.gae_lambda <= 1.0,
            f"gae_lambda={self.gae_lambda!r}; must satisfy 0 <= gae_lambda <= 1",
        )
        for name in ("learning_rate", "adam_eps", "clip_epsilon", "reward_scaling"):
            value = getattr(self, name)
            _require(value > 0, f"{name}={value!r}; must be > 0")
        for name in ("max_grad_norm", "value_clip_epsilon", "obs_clip", "desired_kl"):
            value = getattr(self, name)
            _require(value is None or value > 0, f"{name}={value!r}; must be > 0 or None")
        for name in ("entropy_coef", "value_coef", "mirror_coef"):
            value = getattr(self, name)
            _require(value >= 0, f"{name}={value!r}; must be >= 0")
        if self.desired_kl is not None:
            _require(
                0 < self.min_learning_rate <= self.learning_rate <= self.max_learning_rate,
                f"min_learning_rate={self.min_learning_rate!r}, learning_rate={self.learning_rate!r}, "
                f"max_learning_rate={self.max_learning_rate!r}; with desired_kl they must satisfy "
                "0 < min_learning_rate <= learning_rate <= max_learning_rate",
            )
            _require(
                not self.anneal_learning_rate,
                "anneal_learning_rate=True and desired_kl set: choose one learning-rate rule",
            )
        _require(isinstance(self.kl_per_agent, bool),
                 f"kl_per_agent={self.kl_per_agent!r}; must be true or false")
        _require(
            not self.kl_per_agent or self.desired_kl is not None,
            "kl_per_agent=True needs desired_kl: it adapts each actor's rate to that KL",
        )
        _require(
            self.batch_size % self.minibatch_size == 0,
            f"minibatch_size={self.minibatch_size} must divide num_envs * unroll_length = "
            f"{self.num_envs} * {self.unroll_length} = {self.batch_size}",
        )
        for name in ("policy_obs_key", "value_obs_key"):
            value = getattr(self, name)
            _require(isinstance(value, str) and value != "", f"{name}={value!r}; must be a non-empty str")
        _require(
            isinstance(self.network, networks.NetworkConfig),
            f"network must be a networks.NetworkConfig, got {type(self.network).__name__}",
        )

    @property
    def batch_size(self) -> int:
        """Samples per rollout: num_envs * unroll_length."""
        return self.num_envs * self.unroll_length

    @property
    def num_minibatches(self) -> int:
        return self.batch_size // self.minibatch_size

    def with_num_envs(self, num_envs: int) -> "PPOConfig":
        """This config at `num_envs`, keeping the number of minibatches (as Brax's `num_minibatches`), not
        the minibatch size: the Adam steps per iteration stay those of the recipe."""
        samples = num_envs * self.unroll_length
        return dataclasses.replace(
            self, num_envs=num_envs, minibatch_size=max(samples // self.num_minibatches, 1)
        )

    @property
    def env_steps_per_iteration(self) -> int:
        return self.batch_size * self.action_repeat

    @property
    def num_iterations(self) -> int:
        """`update_fn` calls in a run of `num_timesteps`."""
        return math.ceil(self.num_timesteps / self.env_steps_per_iteration)


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


PRESETS: dict[str, PPOConfig] = {
    # The paper's settings: SB3 PPO with 32 CPU envs (MyoAssist).
    "paper": PPOConfig(),
    # Thousands of GPU envs: 4096 x 32 = 131072 samples per rollout (2x the paper's 65536) at 32x the env
    # throughput, so a short unroll keeps the iteration frequent; GAE with gamma 0.99 over 32 steps leans on
    # the critic for the tail, as Brax/Playground (unroll 20) and RSL-RL (24) do. Big minibatches give
    # low-variance gradients, which tolerate a larger step (3e-4, Brax/RSL-RL's usual) and need fewer
    # epochs (5) before the ratio leaves the clip range; 4 minibatches x 5 epochs = 20 steps/iteration.
    "gpu": PPOConfig(num_envs=4096, unroll_length=32, minibatch_size=32768, num_epochs=5, learning_rate=3e-4),
    # The walking-baseline recipe (issue 9 runs, impl="warp", 4096 envs, H200/H100): per iteration
    # 16 minibatches x 4 epochs = 64 Adam steps on 65536 samples (the gpu preset: 20 on 131072); at equal
    # env steps, 4096 envs x 32 with these settings reached episode length 49.6 after 16M steps against
    # 34 for `gpu` after 13.5M, and unroll 16 beat 32 (35.9 vs ~30 after 6.2M): more, smaller iterations
    # buy progress. Initial action std 0.37 (excitations 0.5 +- 0.18 instead of +- 0.5); rewards x10 put
    # returns (~0.03 per step unscaled) on the critic's scale; clip 1.0 on the global gradient norm.
    "walk": PPOConfig(
        num_timesteps=100_000_000,
        num_envs=4096,
        unroll_length=16,
        minibatch_size=4096,
        num_epochs=4,
        learning_rate=3e-4,
        reward_scaling=10.0,
        max_grad_norm=1.0,
        # The exo actor starts near zero torque (mean action 0.95, std 0.14: -4 N·m on average) where
        # SB3's init (mean 0, std 0.37) would impose -50 N·m; an alpha-1 run has no exo actor.
        network=networks.NetworkConfig(
            log_std_init=-1.0, initial_mean={"exo": 0.95}, agent_log_std_init={"exo": -2.0}
        ),
    ),
    # Seconds on a CPU: for tests and CI.
    "tiny": PPOConfig(
        num_timesteps=20_000,
        num_envs=8,
        unroll_length=16,
        minibatch_size=32,
        num_epochs=2,
        learning_rate=3e-3,
        network=networks.NetworkConfig(actor_hidden_sizes={"human": (16, 16), "exo": (16, 16)},
                                       critic_hidden_sizes=(16, 16)),
    ),
}


@flax.struct.dataclass
class Transition:
    """One rollout step; in a rollout every leaf is time-major `[T, B, ...]`."""

    observation: dict[str, jax.Array]  # raw obs, {policy_obs_key, value_obs_key}
    raw_action: dict[str, jax.Array]  # per agent, the unclipped Gaussian sample [a_i]
    log_prob: dict[str, jax.Array]  # per agent, log pi_i(raw_action_i | obs)
    value: jax.Array  # V(obs)
    reward: jax.Array
    termination: jax.Array  # 1.0: episode ended, no bootstrap
    truncation: jax.Array  # 1.0: time limit, bootstrap with truncation_value
    truncation_value: jax.Array  # V(pre-reset obs reached by this step)
    done: jax.Array  # termination or truncation
    episode_return: jax.Array  # brax EpisodeWrapper's running sum of reward; complete where done
    episode_length: jax.Array
    metrics: dict[str, jax.Array]  # the env's state.metrics


@flax.struct.dataclass
class PPOBatch:
    """Training samples, flattened to `[N, ...]`."""

    observation: dict[str, jax.Array]
    raw_action: dict[str, jax.Array]
    log_prob: dict[str, jax.Array]
    value: jax.Array
    advantage: jax.Array
    value_target: jax.Array


@flax.struct.dataclass
class TrainState:
    """Everything that flows from one training iteration to the next."""

    params: dict  # {agent name: actor params, ..., "critic": critic params}
    opt_state: optax.OptState  # one Adam state over all of `params`
    normalizer: running_statistics.RunningStatisticsState  # mean/std for {policy_obs_key, value_obs_key}
    env_state: State  # batched, wrapped env state [num_envs, ...]
    rng: jax.Array
    iteration: jax.Array  # int32, completed update_fn calls
    env_steps: UInt64  # env steps taken so far (all devices)
    learning_rate: jax.Array  # float32, the step size the next iteration starts from; with kl_per_agent
    # one per parameter group, in `rate_groups` order (the actors, then the critic)


def agent_layout(env: Env) -> dict[str, np.ndarray]:
    """`env.agent_actions` checked to partition `range(env.action_size)`; `{"human": all}` if absent."""
    action_size = int(env.action_size)
    layout = getattr(env, "agent_actions", None)
    if layout is None:
        layout = {"human": np.arange(action_size)}
    layout = {name: np.asarray(idx, dtype=np.int32).reshape(-1) for name, idx in layout.items()}
    owners = np.zeros(action_size, dtype=np.int32)
    for name, idx in layout.items():
        if idx.size == 0 or idx.min() < 0 or idx.max() >= action_size:
            raise ValueError(f"agent_actions[{name!r}]={idx.tolist()}: need indices in [0, {action_size})")
        np.add.at(owners, idx, 1)
    if np.any(owners != 1):
        raise ValueError(
            f"agent_actions must give every action index to exactly one agent; indices owned by 0 agents: "
            f"{np.flatnonzero(owners == 0).tolist()}, by several: {np.flatnonzero(owners > 1).tolist()}"
        )
    return layout


def merge_actions(
    actions: Mapping[str, jax.Array], layout: Mapping[str, np.ndarray], action_size: int
) -> jax.Array:
    """Per-agent actions `{name: [..., a_i]}` -> flat `[..., action_size]` via the constant index arrays."""
    first = next(iter(actions.values()))
    flat = jnp.zeros((*first.shape[:-1], action_size), first.dtype)
    for name, idx in layout.items():
        flat = flat.at[..., idx].set(actions[name])
    return flat


def _observation_sizes(env: Env, config: PPOConfig) -> dict[str, int]:
    sizes = env.observation_size
    if not isinstance(sizes, Mapping):
        raise ValueError(
            f"env.observation_size={sizes!r}; need a dict with keys "
            f"{config.policy_obs_key!r} and {config.value_obs_key!r}"
        )
    out = {}
    for key in dict.fromkeys((config.policy_obs_key, config.value_obs_key)):
        if key not in sizes:
            raise ValueError(f"observation key {key!r} not in env.observation_size (keys: {sorted(sizes)})")
        shape = tuple(sizes[key])
        if len(shape) != 1:
            raise ValueError(f"observation {key!r} has shape {shape}; need a flat vector")
        out[key] = shape[0]
    return out


def schedule_values(env: Env, env_state: State, members: int | None = None) -> dict:
    """A curriculum's values now (the info keys of `env.schedule_start`), as a checkpoint's metadata
    records them: floats from an env state `[num_envs]`, or with `members`, lists of one float per
    member from a vmapped one `[members, num_envs]`. Every env of a member holds the same value."""
    out = {}
    for name in getattr(env, "schedule_start", {}):
        value = np.asarray(env_state.info[name], np.float64)
        out[name] = float(value.mean()) if members is None else value.reshape(members, -1).mean(1).tolist()
    return out


def with_schedule(env_state: State, values: Mapping | None) -> State:
    """`env_state` with curriculum values set in every env: by PPO around each rollout, and from a
    compact checkpoint's record (`schedule_values`) on resume, since fresh resets would otherwise restart
    an adaptive curriculum. A value is a scalar, or one per member of a vmapped state."""
    if not values:
        return env_state
    info = dict(env_state.info)
    for name, value in values.items():
        if name not in info:
            raise ValueError(
                f"cannot set curriculum value {name!r} that this env does not hold (its info keys: "
                f"{sorted(info)}); it came from a checkpoint's metadata `schedule` or the env's schedule hook"
            )
        value = jnp.asarray(value, info[name].dtype)
        value = value.reshape(value.shape + (1,) * (info[name].ndim - value.ndim))
        info[name] = jnp.broadcast_to(value, info[name].shape)
    return env_state.replace(info=info)


def make_networks(env: Env, config: PPOConfig) -> networks.PPONetworks:
    """One actor per agent of `env.agent_actions`, sized from the env and the config."""
    layout = agent_layout(env)
    obs_sizes = _observation_sizes(env, config)
    net = config.network
    return networks.make_ppo_networks(
        policy_obs_size=obs_sizes[config.policy_obs_key],
        value_obs_size=obs_sizes[config.value_obs_key],
        agent_action_sizes={name: idx.size for name, idx in layout.items()},
        actor_hidden_sizes=net.actor_hidden_sizes,
        critic_hidden_sizes=net.critic_hidden_sizes,
        activation=net.activation,
        log_std_init={name: net.agent_log_std_init.get(name, net.log_std_init) for name in layout},
        squash_mean=net.squash_mean,
        initial_mean={name: m for name, m in net.initial_mean.items() if name in layout},
    )


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Global-norm clip then Adam's scaling; the (possibly annealed) learning rate is applied by update_fn."""
    clip = (
        optax.identity() if config.max_grad_norm is None else optax.clip_by_global_norm(config.max_grad_norm)
    )
    return optax.chain(clip, optax.scale_by_adam(eps=config.adam_eps))


def _make_normalize(config: PPOConfig) -> Callable:
    keys = tuple(dict.fromkeys((config.policy_obs_key, config.value_obs_key)))

    def normalize(normalizer: running_statistics.RunningStatisticsState, obs: Mapping[str, jax.Array]):
        obs = {key: obs[key] for key in keys}
        if not config.normalize_observations:
            return obs
        return running_statistics.normalize(obs, normalizer, max_abs_value=config.obs_clip)

    return normalize


def make_loss_fn(
    ppo_networks: networks.PPONetworks, config: PPOConfig, mirror_maps: Mapping | None = None
) -> Callable:
    """`loss_fn(params, batch: PPOBatch, normalizer, axis_name=None) -> (loss, metrics)`.

    Observations are normalized with `normalizer`, which must be the one the rollout used. With
    `config.mirror_coef > 0`, `mirror_maps` (`GaitEnv.mirror_maps()`: `{"obs": M_s, "actions": {agent:
    M_a}}`) gives the mirror-symmetry loss's maps; the raw observation is mirrored, then normalized.
    """
    normalize = _make_normalize(config)
    key = config.policy_obs_key
    mirror = mirror_maps if config.mirror_coef > 0 else None
    if mirror is not None:
        unknown = set(mirror["actions"]) - set(ppo_networks.actors)
        _require(not unknown, f"mirror_maps name actors {sorted(unknown)} that the networks lack")

    def loss_fn(params, batch: PPOBatch, normalizer, axis_name: str | None = None):
        obs = normalize(normalizer, batch.observation)
        if mirror is not None:
            mirrored = {**batch.observation, key: mirror["obs"](batch.observation[key])}
            mirrored_obs = normalize(normalizer, mirrored)[key]
        log_probs, entropies, stds, mirror_losses = {}, {}, {}, {}
        for name, actor in ppo_networks.actors.items():
            mean, log_std = actor.apply(params[name], obs[key])
            if mirror is not None and name in mirror["actions"]:
                mirror_mean, _ = actor.apply(params[name], mirrored_obs)
                residual = mean - mirror["actions"][name](mirror_mean)
                mirror_losses[f"loss/mirror/{name}"] = jnp.mean(jnp.sum(residual**2, axis=-1))
            log_probs[name] = networks.gaussian_log_prob(batch.raw_action[name], mean, log_std)
            entropies[name] = jnp.broadcast_to(networks.gaussian_entropy(log_std), log_probs[name].shape)
            stds[f"action_std/{name}"] = jnp.mean(jnp.exp(log_std))
        values = ppo_networks.critic.apply(params[networks.CRITIC], obs[config.value_obs_key])
        advantages = batch.advantage
        if config.normalize_advantages:
            advantages = losses.normalize_advantages(advantages, axis_name)
        loss, metrics = losses.compute_ppo_loss(
            log_probs,
            batch.log_prob,
            entropies,
            values,
            batch.value,
            advantages,
            batch.value_target,
            clip_epsilon=config.clip_epsilon,
            value_clip_epsilon=config.value_clip_epsilon,
            entropy_coef=config.entropy_coef,
            value_coef=config.value_coef,
        )
        if mirror_losses:
            loss = loss + config.mirror_coef * sum(mirror_losses.values())
            metrics["loss/total"] = loss
        return loss, {**metrics, **stds, **mirror_losses}

    return loss_fn


def make_policy(env: Env, config: PPOConfig) -> Callable:
    """`policy(params, normalizer, obs, rng=None, deterministic=True) -> flat action [..., action_size]`.

    Deterministic: each actor's mean; otherwise a Gaussian sample (needs `rng`). Clipped to [-1, 1].
    `obs` is the env's observation dict, batched or not.
    """
    ppo_networks = make_networks(env, config)
    layout = agent_layout(env)
    action_size = int(env.action_size)
    normalize = _make_normalize(config)

    def policy(params, normalizer, obs, rng: jax.Array | None = None, deterministic: bool = True):
        if not deterministic and rng is None:
            raise ValueError("a stochastic policy (deterministic=False) needs an rng")
        policy_obs = normalize(normalizer, obs)[config.policy_obs_key]
        actions = {}
        for i, (name, actor) in enumerate(ppo_networks.actors.items()):
            mean, log_std = actor.apply(params[name], policy_obs)
            raw = (
                mean if deterministic else networks.gaussian_sample(jax.random.fold_in(rng, i), mean, log_std)
            )
            actions[name] = networks.postprocess_action(raw)
        return merge_actions(actions, layout, action_size)

    return policy


def _override_params(fresh: dict, given: Mapping | None) -> dict:
    """`fresh` with the sub-trees named in `given` replaced, after checking they have the same shapes."""
    if not given:
        return fresh
    params = dict(fresh)
    for name, tree in given.items():
        if name not in fresh:
            raise ValueError(f"init params for unknown network {name!r}; networks: {sorted(fresh)}")
        expected = jax.tree_util.tree_flatten_with_path(fresh[name])
        got = jax.tree_util.tree_flatten_with_path(tree)
        if jax.tree.structure(tree) != jax.tree.structure(fresh[name]):
            raise ValueError(
                f"init params for {name!r} have layers {[jax.tree_util.keystr(p) for p, _ in got[0]]}, "
                f"expected {[jax.tree_util.keystr(p) for p, _ in expected[0]]}"
            )
        for (path, want), (_, have) in zip(expected[0], got[0], strict=True):
            if jnp.shape(want) != jnp.shape(have):
                raise ValueError(
                    f"init params for {name!r}{jax.tree_util.keystr(path)} have shape {jnp.shape(have)}, "
                    f"expected {jnp.shape(want)} (observation or action size, or hidden sizes, changed?)"
                )
        params[name] = jax.tree.map(lambda want, have: jnp.asarray(have, want.dtype), fresh[name], tree)
    return params


def _count(normalizer) -> jax.Array:
    count = normalizer.count
    return (jnp.float32(count.hi) * jnp.float32(2.0**32) + jnp.float32(count.lo)
            if isinstance(count, UInt64) else jnp.float32(count))


def widen_inputs(params: Mapping, normalizer, source_layout: Mapping, layout: Mapping, obs_keys: Mapping):
    """Networks and normalizer of a source whose observations lack segments that this run's have.

    `source_layout` and `layout` map each obs key to its named segments `((name, size), ...)` in order
    (`GaitEnv.observation_layout`); `obs_keys` maps each network in `params` to the obs key it reads. Each
    source segment moves to where this run's layout puts it; a new segment gets zero first-layer weights
    and normalizer mean 0, std 1, so the widened networks compute what the source's computed, and training
    then learns to use it. Returns (params, normalizer, {obs key: new segment names}). A source segment
    this run lacks, or one of another size, is a ValueError: inputs can be added, not dropped.
    """
    index, added = {}, {}
    for key, target in layout.items():
        source = tuple(source_layout.get(key, target))
        if source == tuple(target):
            continue
        offsets, size = {}, 0
        for name, n in target:
            offsets[name], size = (size, n), size + n
        rows = []
        for name, n in source:
            if name not in offsets:
                raise ValueError(f"obs {key!r}: the source observes {name!r} ({n}), which this run's "
                                 f"observation lacks (it has {', '.join(offsets)}); inputs can be added, "
                                 "not dropped")
            if offsets[name][1] != n:
                raise ValueError(f"obs {key!r}: segment {name!r} has {n} features in the source, "
                                 f"{offsets[name][1]} here")
            rows.extend(range(offsets[name][0], offsets[name][0] + n))
        index[key] = (np.asarray(rows), size)
        added[key] = [name for name, _ in target if name not in dict(source)]
    if not index:
        return params, normalizer, {}
    params = dict(params)
    for name, key in obs_keys.items():
        if name not in params or key not in index:
            continue
        rows, size = index[key]
        tree = params[name]
        first = dict(tree["params"]["mlp"]["hidden_0"])
        if first["kernel"].shape[0] != len(rows):
            raise ValueError(f"{name!r} reads {first['kernel'].shape[0]} inputs, the source layout of obs "
                             f"{key!r} has {len(rows)}")
        first["kernel"] = jnp.zeros((size, first["kernel"].shape[1]), first["kernel"].dtype).at[rows].set(
            first["kernel"])
        mlp = {**tree["params"]["mlp"], "hidden_0": first}
        params[name] = {**tree, "params": {**tree["params"], "mlp": mlp}}
    fills = {"mean": 0.0, "std": 1.0, "summed_variance": _count(normalizer)}  # variance = summed / count
    widened = {}
    for field, fill in fills.items():
        values = dict(getattr(normalizer, field))
        for key, (rows, size) in index.items():
            old = jnp.asarray(values[key])
            values[key] = jnp.full((size,), fill, old.dtype).at[rows].set(old)
        widened[field] = values
    return params, normalizer.replace(**widened), added


def release_constant_features(normalizer, min_std: float = 1e-3):
    """A transferred normalizer with every feature that never varied (std < min_std) set to mean 0 and
    std 1, and the number of such features per obs key.

    brax floors a constant feature's std at 1e-6, so after a transfer a new value of it (stage 1's
    strength scales are all 1; stage 2's right-leg ones are alpha) would normalize to +-obs_clip. Passed
    through unscaled instead, it stays in range; further updates move it slowly (the count is large).
    """
    count = _count(normalizer)
    mean, std, summed, released = {}, {}, {}, {}
    for key in normalizer.mean:
        flat = jnp.asarray(normalizer.std[key]) < min_std
        released[key] = int(flat.sum())
        mean[key] = jnp.where(flat, 0.0, normalizer.mean[key])
        std[key] = jnp.where(flat, 1.0, normalizer.std[key])
        summed[key] = jnp.where(flat, count, normalizer.summed_variance[key])  # variance = summed / count
    return normalizer.replace(mean=mean, std=std, summed_variance=summed), released


def _check_normalizer(given, fresh) -> None:
    if not isinstance(given, running_statistics.RunningStatisticsState):
        raise ValueError(f"normalizer must be a RunningStatisticsState, got {type(given).__name__}")
    if set(given.mean) != set(fresh.mean):
        raise ValueError(
            f"normalizer has statistics for obs keys {sorted(given.mean)}, the env/config use "
            f"{sorted(fresh.mean)}"
        )
    for key in fresh.mean:
        if jnp.shape(given.mean[key]) != jnp.shape(fresh.mean[key]):
            raise ValueError(
                f"normalizer statistics for obs {key!r} have shape {jnp.shape(given.mean[key])}, but the "
                f"env's observation has shape {jnp.shape(fresh.mean[key])}; pass normalizer=None to start "
                f"fresh statistics (the transferred networks' inputs must then match too)"
            )


def _as_raw_key(rng: jax.Array) -> jax.Array:
    # brax's EpisodeWrapper reads the batch shape from `rng.shape[:-1]`, which needs raw uint32 keys.
    if jnp.issubdtype(rng.dtype, jax.dtypes.prng_key):
        return jax.random.key_data(rng)
    return rng


def _as_varying(tree, axis_name: str):
    """Mark replicated (device-invariant) leaves as device-varying; a no-op under pmap."""

    def cast(x):
        if axis_name in getattr(jax.typeof(x), "vma", frozenset()):
            return x
        return jax.lax.pcast(x, axis_name, to="varying")

    return jax.tree.map(cast, tree)


def _global_mean(x: jax.Array, axis_name: str | None) -> jax.Array:
    mean = jnp.mean(x)
    return mean if axis_name is None else jax.lax.pmean(mean, axis_name)


def _global_sum(x: jax.Array, axis_name: str | None) -> jax.Array:
    total = jnp.sum(x)
    return total if axis_name is None else jax.lax.psum(total, axis_name)


def make_ppo(
    env: Env,
    config: PPOConfig,
    randomization_fn: Callable | None = None,
    *,
    episode_length: int | None = None,
) -> tuple[Callable[..., TrainState], Callable[..., tuple[TrainState, Metrics]]]:
    """Build `init_fn` and `update_fn` for a single-instance brax `env` (wrapped here for training).

    The time limit is the env's own `config.episode_length` (a `GaitEnv`'s `EnvConfig`); an env without
    one (a toy env) needs `episode_length`, and a different value for an env with one is a ValueError.

    `init_fn(rng, params=None, normalizer=None) -> TrainState`: fresh networks, with any sub-tree named in
    `params` (e.g. `{"human": ..., "critic": ...}`) replaced by the given one, and the given normalizer
    state if any; shapes are checked. The optimizer state is always fresh.

    `update_fn(state, axis_name=None) -> (state, metrics)`: one iteration, jit-compiled. With
    `axis_name` (under `shard_map`/`pmap`, envs split over devices, everything else replicated),
    gradients, advantage normalization, normalizer statistics and metrics are averaged over devices.
    An env with `training_schedule(env_steps) -> {info key: value}` (a curriculum, `GaitEnv`) has those
    info entries set before each rollout from the env steps taken so far, logged as `schedule/<key>`.
    One with `adapt_schedule(info, termination_rate, env_steps) -> {info key: value}` (an adaptive
    curriculum) has them set after each rollout from that rollout's termination rate (averaged over
    devices) and env steps; `schedule/<key>` then logs the value the rollout ran with.
    Both functions are `jax.vmap`-able over seeds; to vmap a transfer init, close over the given trees
    (`jax.vmap(lambda k: init_fn(k, params=p, normalizer=n))(keys)`), since vmap maps keyword arguments.
    """
    layout = agent_layout(env)
    action_size = int(env.action_size)
    ppo_networks = make_networks(env, config)
    groups = rate_groups(ppo_networks)
    obs_sizes = _observation_sizes(env, config)
    train_env = wrap_for_training(env, episode_length, config.action_repeat, randomization_fn)
    optimizer = make_optimizer(config)
    mirror_maps = None
    if config.mirror_coef > 0:
        if not hasattr(env, "mirror_maps"):
            raise ValueError(f"mirror_coef={config.mirror_coef!r} needs an env with mirror_maps() "
                             f"({type(env).__name__} has none); use mirror_coef=0")
        mirror_maps = env.mirror_maps()
        size = obs_sizes[config.policy_obs_key]
        _require(mirror_maps["obs"].size == size,
                 f"mirror_coef={config.mirror_coef!r}: the env's mirror map is of a "
                 f"{mirror_maps['obs'].size}-D observation, policy_obs_key={config.policy_obs_key!r} is "
                 f"{size}-D; the map covers 'state'")
    loss_fn = make_loss_fn(ppo_networks, config, mirror_maps)
    normalize = _make_normalize(config)
    policy_key, value_key = config.policy_obs_key, config.value_obs_key
    schedule = getattr(env, "training_schedule", None)
    adapt = getattr(env, "adapt_schedule", None)

    def apply_schedule(env_state: State, env_steps: UInt64) -> tuple[State, Metrics]:
        # A curriculum (`GaitEnv.training_schedule`): info entries set from the run's env-step count.
        if schedule is None:
            return env_state, {}
        values = schedule(env_steps.hi.astype(jnp.float32) * 2.0**32 + env_steps.lo.astype(jnp.float32))
        return with_schedule(env_state, values), {f"schedule/{name}": v for name, v in values.items()}

    def adapt_after_rollout(env_state: State, used: Mapping, data: Transition, steps: int, axis_name):
        # An adaptive curriculum (`GaitEnv.adapt_schedule`): the next rollout's values from this one's.
        if adapt is None:
            return env_state, {}
        values = adapt(env_state.info, _global_mean(data.termination, axis_name), steps)
        logged = {f"schedule/{name}": _global_mean(used[name], axis_name) for name in values}
        return with_schedule(env_state, values), logged

    def init_fn(rng: jax.Array, params: Mapping | None = None, normalizer=None) -> TrainState:
        key_params, key_env, key_state = jax.random.split(_as_raw_key(rng), 3)
        params = _override_params(ppo_networks.init(key_params), params)
        fresh_normalizer = running_statistics.init_state({k: jnp.zeros((n,)) for k, n in obs_sizes.items()})
        if normalizer is not None:
            _check_normalizer(normalizer, fresh_normalizer)
        return TrainState(
            params=params,
            opt_state=optimizer.init(params),
            normalizer=fresh_normalizer if normalizer is None else normalizer,
            env_state=train_env.reset(jax.random.split(key_env, config.num_envs)),
            rng=key_state,
            iteration=jnp.zeros((), jnp.int32),
            env_steps=UInt64(hi=0, lo=0),
            learning_rate=jnp.full(
                (len(groups),) if config.kl_per_agent else (), config.learning_rate, jnp.float32
            ),
        )

    def rollout(params, normalizer, env_state: State, rng: jax.Array, env_ids: jax.Array):
        def step(env_state: State, key: jax.Array):
            obs = normalize(normalizer, env_state.obs)
            # Noise drawn per env from (key, global env id): the same samples however envs are sharded.
            env_keys = jax.vmap(jax.random.fold_in, (None, 0))(key, env_ids)
            raw_action, log_prob = {}, {}
            for i, (name, actor) in enumerate(ppo_networks.actors.items()):
                mean, log_std = actor.apply(params[name], obs[policy_key])
                agent_keys = jax.vmap(jax.random.fold_in, (0, None))(env_keys, i)
                noise = jax.vmap(lambda k, m: jax.random.normal(k, m.shape, m.dtype))(agent_keys, mean)
                raw_action[name] = mean + jnp.exp(log_std) * noise
                log_prob[name] = networks.gaussian_log_prob(raw_action[name], mean, log_std)
            action = merge_actions(
                {name: networks.postprocess_action(a) for name, a in raw_action.items()}, layout, action_size
            )
            next_state = train_env.step(env_state, action)
            truncation = next_state.info["truncation"]
            final_obs = normalize(normalizer, next_state.info["final_obs"])
            transition = Transition(
                observation={key_: env_state.obs[key_] for key_ in obs_sizes},
                raw_action=raw_action,
                log_prob=log_prob,
                value=ppo_networks.critic.apply(params[networks.CRITIC], obs[value_key]),
                reward=next_state.reward,
                termination=next_state.done * (1.0 - truncation),
                truncation=truncation,
                truncation_value=ppo_networks.critic.apply(params[networks.CRITIC], final_obs[value_key]),
                done=next_state.done,
                episode_return=next_state.info["episode_metrics"]["sum_reward"],
                episode_length=next_state.info["episode_metrics"]["length"],
                metrics=next_state.metrics,
            )
            return next_state, transition

        return jax.lax.scan(step, env_state, jax.random.split(rng, config.unroll_length))

    def sgd(params, opt_state, batch: PPOBatch, normalizer, learning_rate, rng, axis_name):
        num_samples = batch.value.shape[0]
        if num_samples % config.num_minibatches:
            raise ValueError(
                f"{num_samples} samples per device do not split into {config.num_minibatches} minibatches"
            )

        def minibatch_step(carry, minibatch: PPOBatch):
            params, opt_state, learning_rate = carry
            if axis_name is None:
                grads, metrics = jax.grad(loss_fn, has_aux=True)(params, minibatch, normalizer)
            else:
                # Under shard_map, the gradient wrt replicated params would already be the *sum* over
                # devices (the transpose of the implicit replicated-to-varying cast); casting first
                # gives each device its local gradient, as under pmap, and pmean averages them.
                grads, metrics = jax.grad(loss_fn, has_aux=True)(
                    _as_varying(params, axis_name), minibatch, normalizer, axis_name
                )
                grads, metrics = jax.lax.pmean((grads, metrics), axis_name)
            metrics["grad_norm"] = optax.tree.norm(grads)
            if config.desired_kl is not None:
                # The KL of this minibatch under the params before the step, as RSL-RL's PPO measures it;
                # pmean'd above, so every device takes the same rate.
                kls = jnp.stack([metrics[f"approx_kl/{name}"] for name in ppo_networks.actors])
                learning_rate = adapt_learning_rate(
                    learning_rate,
                    jnp.append(kls, kls.max()) if config.kl_per_agent else kls.max(),
                    config.desired_kl,
                    config.min_learning_rate,
                    config.max_learning_rate,
                )
            updates, opt_state = optimizer.update(grads, opt_state, params)
            rates = group_rates(learning_rate, groups)
            updates = {name: jax.tree.map(lambda u, r=rates[name]: -r * u, tree)
                       for name, tree in updates.items()}
            params = optax.apply_updates(params, updates)
            return (params, opt_state, learning_rate), metrics

        def epoch(carry, key):
            permutation = jax.random.permutation(key, num_samples)
            minibatches = jax.tree.map(
                lambda x: x[permutation].reshape(config.num_minibatches, -1, *x.shape[1:]), batch
            )
            return jax.lax.scan(minibatch_step, carry, minibatches)

        (params, opt_state, learning_rate), metrics = jax.lax.scan(
            epoch, (params, opt_state, learning_rate), jax.random.split(rng, config.num_epochs)
        )
        return params, opt_state, learning_rate, jax.tree.map(jnp.mean, metrics)

    def update_fn(state: TrainState, axis_name: str | None = None) -> tuple[TrainState, Metrics]:
        rng, key_rollout, key_sgd = jax.random.split(state.rng, 3)
        num_local_envs = state.env_state.done.shape[0]
        offset = 0 if axis_name is None else jax.lax.axis_index(axis_name) * num_local_envs
        env_ids = offset + jnp.arange(num_local_envs)
        env_state, schedule_metrics = apply_schedule(state.env_state, state.env_steps)
        used_info = env_state.info
        env_state, data = rollout(state.params, state.normalizer, env_state, key_rollout, env_ids)
        num_devices = 1 if axis_name is None else jax.lax.axis_size(axis_name)
        steps = num_devices * num_local_envs * config.unroll_length * config.action_repeat
        env_state, adapted_metrics = adapt_after_rollout(env_state, used_info, data, steps, axis_name)
        schedule_metrics = {**schedule_metrics, **adapted_metrics}

        last_obs = normalize(state.normalizer, env_state.obs)
        bootstrap_value = ppo_networks.critic.apply(state.params[networks.CRITIC], last_obs[value_key])
        advantages, value_targets = losses.compute_gae(
            config.reward_scaling * data.reward,
            data.value,
            bootstrap_value,
            data.termination,
            data.truncation,
            gamma=config.gamma,
            gae_lambda=config.gae_lambda,
            truncation_values=data.truncation_value,
        )
        batch = jax.tree.map(
            lambda x: x.reshape(-1, *x.shape[2:]),
            PPOBatch(
                observation=data.observation,
                raw_action=data.raw_action,
                log_prob=data.log_prob,
                value=data.value,
                advantage=advantages,
                value_target=value_targets,
            ),
        )
        if config.desired_kl is not None:
            learning_rate = state.learning_rate
        elif config.anneal_learning_rate:
            learning_rate = config.learning_rate * jnp.maximum(
                1.0 - state.iteration / config.num_iterations, 0.0
            )
        else:
            learning_rate = jnp.asarray(config.learning_rate, jnp.float32)
        params, opt_state, learning_rate, sgd_metrics = sgd(
            state.params, state.opt_state, batch, state.normalizer, learning_rate, key_sgd, axis_name
        )
        normalizer = state.normalizer
        if config.normalize_observations:
            normalizer = running_statistics.update(normalizer, data.observation, pmap_axis_name=axis_name)

        new_state = TrainState(
            params=params,
            opt_state=opt_state,
            normalizer=normalizer,
            env_state=env_state,
            rng=rng,
            iteration=state.iteration + 1,
            env_steps=state.env_steps + steps,
            learning_rate=jnp.asarray(learning_rate, jnp.float32),
        )
        metrics = {**_rollout_metrics(data, value_targets, axis_name), **sgd_metrics, **schedule_metrics}
        rates = group_rates(learning_rate, groups)
        metrics["learning_rate"] = rates[networks.CRITIC]
        if config.kl_per_agent:
            metrics.update({f"learning_rate/{name}": rates[name] for name in ppo_networks.actors})
        return new_state, metrics

    return jax.jit(init_fn), jax.jit(update_fn, static_argnames=("axis_name",))


def rate_groups(ppo_networks) -> tuple[str, ...]:
    """The parameter groups that `kl_per_agent` gives a rate each: the actors, then the critic."""
    return (*ppo_networks.actors, networks.CRITIC)


def group_rates(learning_rate: jax.Array, groups: tuple[str, ...]) -> dict[str, jax.Array]:
    """{parameter group: its step size}: the one shared rate, or one per group (`kl_per_agent`)."""
    if learning_rate.ndim == 0:
        return dict.fromkeys(groups, learning_rate)
    return {name: learning_rate[i] for i, name in enumerate(groups)}


def adapt_learning_rate(learning_rate, kl, desired_kl: float, lower: float, upper: float) -> jax.Array:
    """RSL-RL's KL rule: the step size /1.5 where `kl` > 2 `desired_kl`, x1.5 where `kl` < `desired_kl`/2,
    kept within [lower, upper]."""
    learning_rate = jnp.where(kl > 2.0 * desired_kl, learning_rate / 1.5, learning_rate)
    learning_rate = jnp.where(kl < 0.5 * desired_kl, learning_rate * 1.5, learning_rate)
    return jnp.clip(learning_rate, lower, upper).astype(jnp.float32)


def _rollout_metrics(data: Transition, value_targets: jax.Array, axis_name: str | None) -> Metrics:
    """Episode statistics of the episodes that ended in the rollout (NaN if none did), per-step means."""
    num_episodes = _global_sum(data.done, axis_name)

    def mean_of_ended(x: jax.Array) -> jax.Array:
        total = _global_sum(data.done * x, axis_name)
        return jnp.where(num_episodes > 0, total / jnp.maximum(num_episodes, 1.0), jnp.nan)

    residual = value_targets - data.value
    target_var = _global_mean(value_targets**2, axis_name) - _global_mean(value_targets, axis_name) ** 2
    residual_var = _global_mean(residual**2, axis_name) - _global_mean(residual, axis_name) ** 2
    metrics = {
        "episode/return": mean_of_ended(data.episode_return),
        "episode/length": mean_of_ended(data.episode_length),
        "episode/count": num_episodes,
        "rollout/reward": _global_mean(data.reward, axis_name),
        "rollout/termination_rate": _global_mean(data.termination, axis_name),
        "rollout/truncation_rate": _global_mean(data.truncation, axis_name),
        "value/explained_variance": 1.0 - residual_var / jnp.maximum(target_var, 1e-8),
    }
    metrics.update({f"env/{k}": _global_mean(v, axis_name) for k, v in data.metrics.items()})
    return metrics


def make_train(
    env: Env,
    config: PPOConfig,
    num_iterations: int | None = None,
    randomization_fn: Callable | None = None,
    *,
    episode_length: int | None = None,
) -> Callable[[jax.Array], tuple[TrainState, Metrics]]:
    """PureJaxRL-style `train(rng) -> (final state, metrics stacked over iterations)` as one `lax.scan`.

    `jax.jit(jax.vmap(make_train(env, config)))(seeds)` trains several seeds at once.
    `num_iterations` defaults to `config.num_iterations`; `episode_length` as in `make_ppo`.
    """
    init_fn, update_fn = make_ppo(env, config, randomization_fn, episode_length=episode_length)
    length = config.num_iterations if num_iterations is None else num_iterations

    def train(rng: jax.Array) -> tuple[TrainState, Metrics]:
        return jax.lax.scan(lambda state, _: update_fn(state), init_fn(rng), length=length)

    return train
