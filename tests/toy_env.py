"""A tiny brax Env that follows mjx_gait's env contract, for fast PPO tests.

A point p in R^4 starts uniform in [-1, 1]^4. The "human" moves p[0:3] by `0.2 * action`; with
`exo=True` an "exo" agent moves p[3] the same way, without it p[3] decays passively (`*= 0.9`), so, as
in the gait env, both variants share one observation size and differ in action size (3 vs 4). The
reward is `1 - mean(p^2)`: driving p to 0 earns close to 1 per step, a random policy drifts away.
The episode terminates when any |p_i| > 1.5; brax's EpisodeWrapper truncates it at the time limit.
"""

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

_DIM = 4
_NUM_HUMAN = 3
_STEP = 0.2
_BOUND = 1.5
_PASSIVE_DECAY = 0.9


class ToyReachEnv(Env):
    """Drive a point to the origin; the human owns action dims 0..2, the exo (optional) dim 3."""

    def __init__(self, exo: bool = True):
        self._exo = exo

    @property
    def action_size(self) -> int:
        return _NUM_HUMAN + int(self._exo)

    @property
    def agent_actions(self) -> dict[str, np.ndarray]:
        layout = {"human": np.arange(_NUM_HUMAN)}
        if self._exo:
            layout["exo"] = np.array([_NUM_HUMAN])
        return layout

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        # state: 5 p + 3 (4), offset and scaled so that normalization has work to do;
        # critic: p and p^2 (8), a different, "privileged" observation.
        return {"state": (_DIM,), "critic": (2 * _DIM,)}

    @property
    def backend(self) -> str:
        return "toy"

    def _obs(self, p: jax.Array) -> dict[str, jax.Array]:
        return {"state": 5.0 * p + 3.0, "critic": jnp.concatenate([p, p**2])}

    def _reward_terms(self, p: jax.Array) -> dict[str, jax.Array]:
        return {"alive": jnp.ones_like(p[0]), "dist": -jnp.mean(p**2)}

    def _state(self, p: jax.Array, state: State | None = None) -> State:
        terms = self._reward_terms(p)
        fields = dict(
            pipeline_state=p,
            obs=self._obs(p),
            reward=sum(terms.values()) if state is not None else jnp.zeros(()),
            done=jnp.any(jnp.abs(p) > _BOUND).astype(jnp.float32),
            metrics={f"reward/{k}": v for k, v in terms.items()},
        )
        return State(**fields) if state is None else state.replace(**fields)

    def reset(self, rng: jax.Array) -> State:
        return self._state(jax.random.uniform(rng, (_DIM,), minval=-1.0, maxval=1.0))

    def step(self, state: State, action: jax.Array) -> State:
        p = state.pipeline_state
        moved = p[:_NUM_HUMAN] + _STEP * jnp.clip(action[:_NUM_HUMAN], -1.0, 1.0)
        last = (
            p[_NUM_HUMAN] + _STEP * jnp.clip(action[-1], -1.0, 1.0) if self._exo else _PASSIVE_DECAY * p[-1]
        )
        return self._state(jnp.concatenate([moved, last[None]]), state)


class ToyStrengthEnv(ToyReachEnv):
    """ToyReachEnv with a right-leg strength: alpha scales how far action dim 0 moves p[0].

    As `GaitEnv`, step reads its model from `self.sys` (here the per-dim step sizes), `with_strength(alpha)`
    returns that model at another strength and `strength_randomization(alphas)` gives one per env, both
    traceable: the contract of `mjx_gait.batched`.
    """

    def __init__(self, exo: bool = True, alpha: float = 1.0):
        super().__init__(exo)
        self.sys = self.with_strength(alpha)

    def with_strength(self, alpha) -> dict[str, jax.Array]:
        gain = jnp.full(self.action_size, _STEP, jnp.float32)
        return {"gain": gain.at[0].multiply(jnp.asarray(alpha, jnp.float32))}

    def step(self, state: State, action: jax.Array) -> State:
        p = state.pipeline_state
        moved = p[: self.action_size] + self.sys["gain"] * jnp.clip(action, -1.0, 1.0)
        last = [] if self._exo else [_PASSIVE_DECAY * p[-1:]]
        return self._state(jnp.concatenate([moved, *last]), state)

    def strength_randomization(self, alphas):
        """A brax `randomization_fn` giving env i strength alphas[i] (traceable), as `GaitEnv`'s."""

        def randomize(sys):
            del sys
            return jax.vmap(self.with_strength)(jnp.asarray(alphas, jnp.float32)), {"gain": 0}

        return randomize


class CurriculumToyEnv(ToyReachEnv):
    """ToyReachEnv with an adaptive curriculum's contract (`GaitEnv.adapt_schedule`): its info value
    `stage` starts at 0 and after each rollout grows by the rollout's env steps (all devices) / 1000 plus
    its termination rate. The step metrics copy what each step saw."""

    schedule_start = {"stage": 0.0}

    def reset(self, rng: jax.Array) -> State:
        state = super().reset(rng)
        return state.replace(info={**state.info, "stage": jnp.zeros(())},
                             metrics={**state.metrics, "stage": jnp.zeros(())})

    def step(self, state: State, action: jax.Array) -> State:
        out = super().step(state, action)
        return out.replace(metrics={**out.metrics, "stage": state.info["stage"]})

    def adapt_schedule(self, info, termination_rate, env_steps):
        return {"stage": jnp.mean(info["stage"]) + env_steps / 1000.0 + termination_rate}
