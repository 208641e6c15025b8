"""Batched deterministic evaluation of gait policies: gait metrics, Table 1, Figs. 2-5 and alpha sweeps.

Paper Sec. II-D ("Evaluation") and Sec. III. Device part: `make_evaluator` builds one jit-able function
that rolls out `n_models x n_envs` envs at once (`vmap` over right-leg strengths as a model parameter, then
over reset keys; `lax.scan` over control steps of `GaitEnv.step_with_trace`, no auto-reset) and reduces the
physics-rate traces on the device (`reduce_traces`: `analyze_gait` per env, falls, speed, curves pooled over
envs), so only per-env metrics and per-condition curves reach the host. Host part: `evaluate` (timing,
numpy results), `write_results` (JSON, Table 1, figures, videos) and the CLI `main`.

Choices where the paper is silent:
- An env has fallen from the first physics-rate sample with the pelvis below `EnvConfig.min_pelvis_height`;
  a fallen env, or one whose physics turned non-finite, is invalid: its metrics are NaN and it is left out
  of every summary (the fall time is recorded). Leaving the reference (`max_joint_error`) is not a fall.
- Walking speed is the pelvis x displacement over the steady-state window [`steady_state_start`, end]
  divided by its duration (the same window as the gait cycles).
- Every strength level of a sweep uses the same reset keys (common random numbers), so differences between
  alphas come from alpha, not from different initial phases.
- Time in the trace: sample i is at (i + 1) * dt after the reset (`step_with_trace` records the end of each
  block of `record_every` substeps); the metrics' steady-state start counts from sample 0.

A policy is a checkpoint's `checkpoint.LoadedPolicy` (`load_checkpoint_policy`), a `constant_policy`
(`zero_policy`, `passive_policy`) or any jit-traceable, deterministic `policy(obs_dict) -> action
[action_size]` for one env. The rollout takes the policy's parameters as an argument, so one compiled
program serves every checkpoint with the same env and network layout.
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
    # `python -m mjx_gait.evaluate`: check the arguments before the slow imports below (jax, mujoco.mjx),
    # then run the imported module mjx_gait.evaluate, not this copy of it.
    from mjx_gait._cli import evaluate_main

    sys.exit(evaluate_main())

import argparse
import contextlib
import dataclasses
import functools
import json
import logging
import math
import re
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_gait import _cli, checkpoint, figures, paper, ppo
from mjx_gait import config as config_lib
from mjx_gait import metrics as metrics_lib
from mjx_gait import results as results_lib
from mjx_gait._cli import parse_sweep
from mjx_gait.env import EnvConfig, GaitEnv, Trace
from mjx_gait.paper import Condition

log = logging.getLogger(__name__)

DEFAULT_METRICS = metrics_lib.MetricsConfig()

Policy = Callable[[Mapping[str, jax.Array]], jax.Array]
"""`policy(obs_dict) -> action [action_size]` for one env; deterministic and jit-traceable."""


@dataclasses.dataclass(frozen=True)
class ConstantPolicy:
    """The same action [action_size] for every observation. Hashable by value, so equal constant policies
    share one compiled rollout (see `evaluate`)."""

    action: tuple[float, ...]

    def __call__(self, obs) -> jax.Array:
        del obs
        return jnp.asarray(self.action, jnp.float32)


def constant_policy(action) -> Policy:
    """A policy that ignores the observation and always returns `action` [action_size]."""
    return ConstantPolicy(tuple(float(a) for a in np.ravel(action)))


def zero_policy(env: GaitEnv) -> Policy:
    """Action 0 everywhere: every muscle at excitation 0.5, the exo at half its plantarflexion torque."""
    return constant_policy(np.zeros(env.action_size))


def passive_policy(env: GaitEnv) -> Policy:
    """No muscle excitation and no exo torque (action -1 for muscles, +1 for the exo: `GaitEnv._ctrl`)."""
    action = -np.ones(env.action_size)
    if "exo" in env.agent_actions:
        action[env.agent_actions["exo"]] = 1.0
    return constant_policy(action)


POLICIES: dict[str, Callable[[GaitEnv], Policy]] = {"zero": zero_policy, "passive": passive_policy}


# The PPO settings a deterministic policy is built from (`ppo.make_policy`: networks, normalizer, observation
# keys); every other one only shapes training, so checkpoints that differ there share a compiled rollout.
_POLICY_SHAPING = ("network", "normalize_observations", "obs_clip", "policy_obs_key", "value_obs_key")


def _constant_apply(action, obs) -> jax.Array:
    del obs
    return action


@dataclasses.dataclass(frozen=True)
class _CallableApply:
    policy: Policy

    def __call__(self, params, obs) -> jax.Array:
        del params
        return self.policy(obs)


@dataclasses.dataclass(frozen=True)
class _NetworkApply:
    """A checkpoint's deterministic policy, `apply((params, normalizer), obs)`, keyed by the PPO settings
    that shape it (`layout`, JSON), so checkpoints of one layout share one compiled rollout."""

    layout: str

    @classmethod
    def of(cls, ppo_config: ppo.PPOConfig) -> _NetworkApply:
        shaping = dataclasses.replace(ppo.PPOConfig(), **{k: getattr(ppo_config, k) for k in _POLICY_SHAPING})
        return cls(json.dumps(config_lib.to_dict(shaping), sort_keys=True))

    def bind(self, env: GaitEnv) -> Callable:
        config = config_lib.from_dict(ppo.PPOConfig, json.loads(self.layout))
        policy = ppo.make_policy(env, config)
        return lambda params, obs: policy(params[0], params[1], obs)


@dataclasses.dataclass(frozen=True)
class _ExoOff:
    """`apply` with the exo's command held at action +1 (ctrl 0: no torque; `GaitEnv._ctrl`)."""

    apply: Any
    exo: tuple[int, ...]  # the exo's indices in the flat action

    def bind(self, env: GaitEnv) -> _ExoOff:
        return _ExoOff(_bind(self.apply, env), self.exo)

    def __call__(self, params, obs) -> jax.Array:
        return jnp.asarray(self.apply(params, obs)).at[jnp.asarray(self.exo)].set(1.0)


def _bind(apply, env: GaitEnv):
    return apply.bind(env) if isinstance(apply, _NetworkApply | _ExoOff) else apply


def _apply_and_params(policy) -> tuple[Any, Any]:
    """(hashable apply, params pytree) of a policy: params are an argument of the compiled rollout."""
    if isinstance(policy, checkpoint.LoadedPolicy):
        return _NetworkApply.of(policy.ppo_config), (policy.params, policy.normalizer)
    if isinstance(policy, ConstantPolicy):
        return _constant_apply, jnp.asarray(policy.action, jnp.float32)
    return _CallableApply(policy), ()


def load_checkpoint_policy(path, env: GaitEnv | None = None) -> checkpoint.LoadedPolicy:
    """`checkpoint.load_policy`: the checkpoint's networks, normalizer and configs (pass it to `evaluate`)."""
    return checkpoint.load_policy(path, env)


@struct.dataclass
class EnvOutcome:
    """Per-env results of one rollout (leading batch axes on every field)."""

    metrics: metrics_lib.GaitMetrics  # NaN (valid False) where fell or diverged
    fell: jax.Array  # [] bool: pelvis below min_pelvis_height at some sample
    fall_time: jax.Array  # [] s after the reset of the first such sample; NaN if it never fell
    diverged: jax.Array  # [] bool: the physics turned non-finite (the env froze)
    speed: jax.Array  # [] m/s, pelvis x displacement over the steady-state window / its duration
    distance: jax.Array  # [] m, pelvis x at the end minus at the first sample


@struct.dataclass
class PooledCurves:
    """Curves of one condition pooled over the counted cycles of its valid envs (mean, population SD).

    cycle_angles_* [2, 3, Pc] rad; stance_force_* [2, Ps] N; exo_torque_* [Pc] N m (right cycle) or None;
    n_cycles [2] (cycles pooled per leg); exo_n [] (right cycles behind the exo curve)."""

    cycle_angles_mean: jax.Array
    cycle_angles_std: jax.Array
    stance_force_mean: jax.Array
    stance_force_std: jax.Array
    n_cycles: jax.Array
    exo_torque_mean: jax.Array | None = None
    exo_torque_std: jax.Array | None = None
    exo_n: jax.Array | None = None


@struct.dataclass
class DeviceSummary:
    """`make_evaluator`'s output: outcome [M, B], curves [M], qpos [M, T, nq] of env 0 or None."""

    outcome: EnvOutcome
    curves: PooledCurves
    qpos: jax.Array | None


def _mask_invalid(tree, valid: jax.Array):
    """NaN in every floating leaf where valid is False (valid broadcasts from the left)."""

    def mask(x):
        if not jnp.issubdtype(x.dtype, jnp.floating):
            return x
        v = valid.reshape(valid.shape + (1,) * (x.ndim - valid.ndim))
        return jnp.where(v, x, jnp.nan)

    return jax.tree.map(mask, tree)


_pool = functools.partial(results_lib.pool_mean_std, xp=jnp)


def reduce_traces(
    trace: Trace,
    diverged: jax.Array,
    *,
    dt: float,
    body_weight: float,
    min_pelvis_height: float,
    exo: bool,
    config: metrics_lib.MetricsConfig,
) -> tuple[EnvOutcome, PooledCurves]:
    """Per-env gait metrics, falls and speed, and curves pooled over envs, from physics-rate traces.

    trace: fields [B, N, ...] (N samples dt apart; `env.Trace` layout); diverged [B] bool."""
    batch, n = trace.contact.shape[:2]
    gait = metrics_lib.GaitTrace.create(
        contact=trace.contact,
        angles=trace.angles,
        dt=jnp.full(batch, dt),
        body_weight=jnp.full(batch, body_weight),
    )
    analysis = jax.vmap(functools.partial(metrics_lib.analyze_gait, config=config))(gait)
    z, x = trace.pelvis_pos[..., 2], trace.pelvis_pos[..., 0]
    below = z < min_pelvis_height
    fell = below.any(axis=-1)
    fall_time = jnp.where(fell, (jnp.argmax(below, axis=-1) + 1) * dt, jnp.nan)
    start = min(math.ceil(config.steady_state_start / dt - 1e-6), n - 1)
    window = (n - 1 - start) * dt
    speed = (x[:, -1] - x[:, start]) / window if window > 0 else jnp.full(batch, jnp.nan)
    valid = analysis.metrics.valid & ~fell & ~diverged
    gm = _mask_invalid(analysis.metrics.replace(valid=valid), valid)
    n_cycles = jnp.where(valid[:, None], gm.n_cycles, 0)
    c = analysis.curves
    ca_mean, ca_std = _pool(c.cycle_angles_mean, c.cycle_angles_std, n_cycles)
    sf_mean, sf_std = _pool(c.stance_force_mean, c.stance_force_std, n_cycles)
    curves = PooledCurves(
        cycle_angles_mean=ca_mean,
        cycle_angles_std=ca_std,
        stance_force_mean=sf_mean,
        stance_force_std=sf_std,
        n_cycles=n_cycles.sum(axis=0),
    )
    if exo:
        exo_avg = jax.vmap(functools.partial(metrics_lib.cycle_average, config=config, leg=1))(
            gait, trace.exo_torque
        )
        exo_n = jnp.where(valid, exo_avg.n, 0)
        e_mean, e_std = _pool(exo_avg.mean, exo_avg.std, exo_n)
        curves = curves.replace(exo_torque_mean=e_mean, exo_torque_std=e_std, exo_n=exo_n.sum())
    outcome = EnvOutcome(
        metrics=gm,
        fell=fell,
        fall_time=fall_time,
        diverged=diverged,
        speed=speed,
        distance=x[:, -1] - x[:, 0],
    )
    return outcome, curves


@contextlib.contextmanager
def _using_model(env: GaitEnv, sys_model):
    """Trace env functions against another mjx.Model (e.g. a traced strength), as brax's
    DomainRandomizationVmapWrapper does; the env's own model is restored afterwards."""
    original = env.sys
    env.sys = sys_model
    try:
        yield env
    finally:
        env.sys = original


def make_evaluator(
    env: GaitEnv,
    apply: Callable[[Any, Mapping[str, jax.Array]], jax.Array],
    n_steps: int,
    metrics_config: metrics_lib.MetricsConfig = DEFAULT_METRICS,
    record_frames: bool = False,
    batch_models: bool = True,
) -> Callable[..., DeviceSummary]:
    """`run(params, alphas [M], keys [B]) -> DeviceSummary` (jit it), or `run(params, keys)` when
    batch_models is False (the env's own model, M = 1). `apply(params, obs) -> action [action_size]` is
    the policy; its params are an argument, so one compiled program serves every checkpoint of a layout.
    Env (m, b) walks `n_steps` control steps from `env.reset(keys[b])` at right-leg strength alphas[m]
    (`env.with_strength`). record_frames adds env 0's qpos per control step."""
    cfg = env.config
    if cfg.n_substeps % cfg.record_every:
        raise ValueError(
            f"record_every={cfg.record_every} must divide the {cfg.n_substeps} substeps of a control step "
            "for evenly spaced samples"
        )
    dt = cfg.record_every * cfg.sim_dt

    def rollout(params, key):
        state = env.reset(key)

        def step(state, _):
            action = jnp.asarray(apply(params, state.obs))
            if action.shape != (env.action_size,):
                raise ValueError(
                    f"policy returned an action of shape {action.shape}, env needs ({env.action_size},)"
                )
            state, trace = env.step_with_trace(state, action)
            frame = state.pipeline_state.qpos if record_frames else None
            return state, (trace, state.metrics["nan"] > 0, frame)

        _, (trace, nan, frames) = jax.lax.scan(step, state, None, length=n_steps)
        trace = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), trace)  # [T, S, ...] -> [T * S, ...]
        return trace, nan.any(), frames

    def summarize(trace, diverged, frames):
        outcome, curves = reduce_traces(
            trace,
            diverged,
            dt=dt,
            body_weight=env.body_weight,
            min_pelvis_height=cfg.min_pelvis_height,
            exo=cfg.exo,
            config=metrics_config,
        )
        return DeviceSummary(outcome=outcome, curves=curves, qpos=None if frames is None else frames[0])

    if not batch_models:

        def run_own(params, keys):
            with env.sized_for(keys.shape[0]):
                rollouts = jax.vmap(rollout, in_axes=(None, 0))(params, keys)
                return jax.tree.map(lambda x: x[None], summarize(*rollouts))

        return run_own

    def run(params, alphas, keys):
        # impl="warp" shares one contact buffer among all M x B envs: size it for them, not warp_max_envs.
        with env.sized_for(alphas.shape[0] * keys.shape[0]):
            rollouts = vmap_strengths(env, lambda key: rollout(params, key), alphas, keys)
            return jax.vmap(summarize)(*rollouts)

    return run


def vmap_strengths(env: GaitEnv, fn: Callable[[jax.Array], Any], alphas: jax.Array, keys: jax.Array):
    """`fn(key)` traced against `env` at right-leg strength alphas[m], for every m and key: `[M, B, ...]`.

    Every env gets its own copy of the strength fields, not one per strength: MJX-Warp flattens nested
    vmaps into one world axis and picks a batched model field by world index modulo its batch size, so a
    model batched only over strengths gave env (m, b) the strength of world (m * B + b) mod M. One vmap
    over the M * B envs, not one over strengths of one over keys: the same computation (bit-identical
    rollouts), traced in about 60% of the nested pair's time and compiled in about 85% (the gait env's
    2 x 2-env rollout on a CPU: 16 s and 44 s against 26 s and 51 s)."""
    m, n = alphas.shape[0], keys.shape[0]
    strengths = jax.vmap(lambda a: {f: getattr(env.with_strength(a), f) for f in env.STRENGTH_FIELDS})(alphas)
    # Env (i, b) at row i * B + b: strength i's fields repeated B times, the keys M times over.
    fields = {f: jnp.repeat(x, n, axis=0) for f, x in strengths.items()}
    flat_keys = jnp.concatenate([keys] * m)

    def per_env(key, fields):
        with _using_model(env, env.sys.replace(**fields)):
            return fn(key)

    out = jax.vmap(per_env)(flat_keys, fields)
    return jax.tree.map(lambda x: x.reshape((m, n) + x.shape[1:]), out)


_COMPILED: dict[tuple, Any] = {}
_COMPILED_MAX = 4


def clear_compiled() -> None:
    """Forget the compiled rollouts that `evaluate` keeps for reuse."""
    _COMPILED.clear()


def _layout(tree) -> tuple:
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple((np.shape(x), str(np.asarray(x).dtype)) for x in leaves)


def _compile(env: GaitEnv, apply, n_steps, metrics_config, record_frames, args) -> tuple[Any, float, bool]:
    """(compiled evaluator, compile seconds, whether it came from the in-process cache).

    A GaitEnv is a pure function of its config, so compiled rollouts are kept per (env config, policy
    apply, settings, argument layout): other checkpoints of the same layout, other seeds, or the same
    config from another entry point skip tracing and compiling. (The persistent XLA cache cannot do this
    here: a second trace in one process numbers jax's private functions differently, which changes the
    cache key.)"""
    batch_models = len(args) == 3
    key = (env.config, apply, n_steps, metrics_config, record_frames, batch_models, _layout(args))
    try:
        hash(key)
    except TypeError:  # e.g. a policy object that is not hashable: compile without caching
        key = None
    if key is not None and key in _COMPILED:
        return _COMPILED[key], 0.0, True
    t0 = time.perf_counter()
    bound = _bind(apply, env)
    fn = make_evaluator(env, bound, n_steps, metrics_config, record_frames, batch_models=batch_models)
    compiled = jax.jit(fn).lower(*args).compile()
    seconds = time.perf_counter() - t0
    if key is not None:
        while len(_COMPILED) >= _COMPILED_MAX:
            _COMPILED.pop(next(iter(_COMPILED)))
        _COMPILED[key] = compiled
    return compiled, seconds, False


@dataclasses.dataclass(frozen=True)
class EvalTiming:
    """Wall-clock cost of one `evaluate` call; env_seconds_per_s excludes compilation (tracing, lowering and
    XLA compilation: compile_s, 0 when the compiled rollout was reused, compile_cached)."""

    compile_s: float
    compile_cached: bool
    run_s: float
    env_seconds: float
    env_seconds_per_s: float
    batch: int
    device: str


@dataclasses.dataclass(frozen=True)
class ConditionEvaluation:
    """One condition's evaluation on the host. per_env: every `GaitMetrics` field plus fell, fall_time,
    diverged, speed, distance and seed, each [B, ...] (NaN metrics where invalid). curves: `PooledCurves`
    as numpy. qpos: env 0's qpos [T, nq] at the control rate, or None."""

    result: results_lib.ConditionResult
    per_env: dict[str, np.ndarray]
    curves: PooledCurves
    qpos: np.ndarray | None = None
    source: str = ""

    @property
    def condition(self) -> Condition:
        return self.result.condition

    @property
    def n_fallen(self) -> int:
        return int(self.per_env["fell"].sum())

    @property
    def fall_rate(self) -> float:
        return float(self.per_env["fell"].mean())

    def summary(self) -> dict[str, Any]:
        """The `ConditionResult` as a dict plus falls, divergence and speed; JSON-ready (NaN -> None)."""
        fell = self.per_env["fell"].astype(bool)
        fall_time = self.per_env["fall_time"][fell]
        out = self.result.to_dict()
        out.update(
            source=self.source,
            fall_rate=self.fall_rate,
            n_fallen=self.n_fallen,
            n_diverged=int(self.per_env["diverged"].sum()),
            fall_time_mean=float(fall_time.mean()) if fell.any() else None,
            fall_time_min=float(fall_time.min()) if fell.any() else None,
            distance_mean=float(np.mean(self.per_env["distance"])),
            seeds=sorted({int(s) for s in self.per_env["seed"]}),
        )
        return _json_safe(out)


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """The result of `evaluate`: one `ConditionEvaluation` per strength level, timing and settings."""

    conditions: tuple[ConditionEvaluation, ...]
    timing: EvalTiming
    env_config: EnvConfig
    metrics_config: metrics_lib.MetricsConfig
    n_envs: int
    seconds: float
    seeds: tuple[int, ...]
    source: str = ""
    exo_off: bool = False
    mj_model: Any = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def results(self) -> list[results_lib.ConditionResult]:
        return [c.result for c in self.conditions]

    def settings(self) -> dict[str, Any]:
        return _json_safe(
            dict(
                source=self.source,
                n_envs=self.n_envs,
                seconds=self.seconds,
                seeds=list(self.seeds),
                conditions=[c.condition.label for c in self.conditions],
                exo_off=self.exo_off,
                env_config=dataclasses.asdict(self.env_config),
                metrics_config=dataclasses.asdict(self.metrics_config),
                timing=dataclasses.asdict(self.timing),
            )
        )


def _json_safe(value):
    """Numpy -> Python, NaN / inf -> None, anything else unknown -> str (strict JSON)."""
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, bool | int | str):
        return value
    return str(value)


def merge_conditions(evals: Sequence[ConditionEvaluation]) -> ConditionEvaluation:
    """Pool evaluations of one condition (e.g. checkpoints of several training seeds): per-env values are
    concatenated, curves pooled exactly over all cycles."""
    evals = list(evals)
    if len({e.condition for e in evals}) != 1:
        raise ValueError(f"cannot merge different conditions {sorted({e.condition.label for e in evals})}")
    if len(evals) == 1:
        return evals[0]
    per_env = {k: np.concatenate([e.per_env[k] for e in evals]) for k in evals[0].per_env}
    stack = lambda name: np.stack([np.asarray(getattr(e.curves, name), float) for e in evals])  # noqa: E731
    n = stack("n_cycles")
    ca = results_lib.pool_mean_std(stack("cycle_angles_mean"), stack("cycle_angles_std"), n)
    sf = results_lib.pool_mean_std(stack("stance_force_mean"), stack("stance_force_std"), n)
    curves = PooledCurves(ca[0], ca[1], sf[0], sf[1], n.sum(axis=0))
    if all(e.curves.exo_torque_mean is not None for e in evals):
        exo_n = stack("exo_n")
        ex = results_lib.pool_mean_std(stack("exo_torque_mean"), stack("exo_torque_std"), exo_n)
        curves = curves.replace(exo_torque_mean=ex[0], exo_torque_std=ex[1], exo_n=exo_n.sum())
    return ConditionEvaluation(
        result=results_lib.condition_result(evals[0].condition, per_env, curves),
        per_env=per_env,
        curves=curves,
        qpos=next((e.qpos for e in evals if e.qpos is not None), None),
        source=" + ".join(e.source for e in evals),
    )


def _check_alphas(alphas) -> np.ndarray:
    alphas = np.atleast_1d(np.asarray(alphas, float))
    if alphas.ndim != 1 or alphas.size == 0:
        raise ValueError(f"alphas must be a non-empty 1-D sequence, got shape {alphas.shape}")
    bad = alphas[~((alphas > 0.0) & (alphas <= 1.0))]
    if bad.size:
        raise ValueError(f"every alpha must be in (0, 1], got {bad.tolist()}")
    return alphas


def evaluate(
    policy: Policy | checkpoint.LoadedPolicy,
    env_config: EnvConfig | GaitEnv,
    n_envs: int,
    seconds: float,
    *,
    alphas=None,
    seed: int | Sequence[int] = 0,
    metrics_config: metrics_lib.MetricsConfig = DEFAULT_METRICS,
    condition: Condition | None = None,
    record_frames: bool = False,
    source: str = "",
    exo_off: bool = False,
) -> Evaluation:
    """Deterministic rollouts of `n_envs` envs per seed (and per alpha) in one jit(vmap) call on the device.

    Args:
      policy: a checkpoint's `checkpoint.LoadedPolicy` (its params and normalizer are arguments of the
        compiled rollout, which every checkpoint of the same layout reuses), a `constant_policy`, or any
        jit-traceable `policy(obs_dict) -> action [action_size]`.
      env_config: the env (its config, or a built `GaitEnv`: pass one to build it once for many calls).
      n_envs: envs per seed and alpha; each starts at a random phase of the reference gait.
      seconds: simulated time per env (rounded to control steps).
      alphas: right-leg strengths [M] evaluated in the same call (batched model parameter); None evaluates
        the env's own model as `condition` (default: the config's alpha and exo).
      seed: one seed or several; envs of all seeds are pooled (B = n_envs * len(seeds)).
      metrics_config: gait-event and steady-state settings.
      record_frames: keep env 0's qpos at the control rate (for `render.render_video`).
      exo_off: hold the exo's command at 0 N·m whatever the policy asks (the exo's mass stays): an
        exo run's human actor alone. Needs an env with the exo.
    Returns:
      An `Evaluation` with one `ConditionEvaluation` per alpha (metrics, falls, speed, pooled curves) and
      its timing (compile time apart from env-seconds simulated per wall-clock second).
    """
    env = env_config if isinstance(env_config, GaitEnv) else GaitEnv(env_config)
    cfg = env.config
    if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")
    try:
        ok = not isinstance(seconds, bool) and math.isfinite(float(seconds)) and float(seconds) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"seconds must be a positive number, got {seconds!r}")
    n_steps = max(1, round(seconds / cfg.ctrl_dt))
    seeds = (int(seed),) if np.ndim(seed) == 0 else tuple(int(s) for s in seed)
    if not seeds:
        raise ValueError("need at least one seed")
    keys = jnp.concatenate([jax.random.split(jax.random.PRNGKey(s), n_envs) for s in seeds])
    apply, params = _apply_and_params(policy)
    if exo_off:
        if not cfg.exo:
            raise ValueError("exo_off needs an env with the exo (exo=True); this one has exo=False")
        apply = _ExoOff(apply, tuple(int(i) for i in np.atleast_1d(env.agent_actions["exo"])))
    if alphas is None:
        if condition is None:
            if not isinstance(cfg.alpha, float | int):
                raise ValueError("a per-muscle alpha needs an explicit `condition` label")
            condition = Condition(float(cfg.alpha), cfg.exo)
        conditions = [condition]
        args = (params, keys)
    else:
        alpha_values = _check_alphas(alphas)
        conditions = [Condition(a, cfg.exo) for a in alpha_values]
        args = (params, jnp.asarray(alpha_values, jnp.float32), keys)

    compiled, compile_s, cached = _compile(env, apply, n_steps, metrics_config, record_frames, args)
    t0 = time.perf_counter()
    summary = jax.block_until_ready(compiled(*args))
    run_s = time.perf_counter() - t0
    summary = jax.device_get(summary)
    env_seconds = len(conditions) * len(keys) * n_steps * cfg.ctrl_dt
    timing = EvalTiming(
        compile_s=compile_s,
        compile_cached=cached,
        run_s=run_s,
        env_seconds=env_seconds,
        env_seconds_per_s=env_seconds / max(run_s, 1e-9),
        batch=len(conditions) * len(keys),
        device=f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
    )
    seed_of_env = np.repeat(np.asarray(seeds), n_envs)
    results = []
    for m, cond in enumerate(conditions):
        out = jax.tree.map(lambda x, m=m: np.asarray(x[m]), summary.outcome)
        per_env = {f.name: getattr(out.metrics, f.name) for f in dataclasses.fields(out.metrics)}
        per_env.update(
            fell=out.fell,
            fall_time=out.fall_time,
            diverged=out.diverged,
            speed=out.speed,
            distance=out.distance,
            seed=seed_of_env,
        )
        curves = jax.tree.map(lambda x, m=m: np.asarray(x[m]), summary.curves)
        qpos = None if summary.qpos is None else np.asarray(summary.qpos[m])
        result = results_lib.condition_result(cond, per_env, curves)
        results.append(ConditionEvaluation(result, per_env, curves, qpos, source))
    return Evaluation(
        conditions=tuple(results),
        timing=timing,
        env_config=cfg,
        metrics_config=metrics_config,
        n_envs=int(n_envs),
        seconds=n_steps * cfg.ctrl_dt,
        seeds=seeds,
        source=source,
        exo_off=exo_off,
        mj_model=env.mj_model,
    )


def _file_label(condition: Condition) -> str:
    return re.sub(r"[^0-9A-Za-z.]+", "_", condition.label)


def _figure_set(conditions: Sequence[ConditionEvaluation]) -> list[ConditionEvaluation]:
    """Unassisted conditions for Figs. 2-3, strongest first: the paper's alphas where any is present (a
    sweep has many), else all of them."""
    plain = sorted((c for c in conditions if not c.condition.exo), key=lambda c: -c.condition.alpha)
    in_paper = [c for c in plain if c.condition in paper.TABLE1]
    return in_paper or plain


def write_results(
    evaluations: Evaluation | Sequence[Evaluation],
    out_dir,
    *,
    sweep: bool = False,
    video: bool = False,
    dpi: int = 150,
) -> dict[str, Path]:
    """Write an evaluation folder; returns {name: path} of what was written.

    results.json (settings, timing and every condition's metrics: mean and SD over envs and seeds, falls,
    speed; strict JSON, NaN as null), conditions.json (`results.load_results` format), per_env.npz, Table 1
    (table1.md, table1.csv with the paper's values), fig2_joint_angles.png and fig3_stance_force.png (the
    unassisted conditions), fig4_exo_comparison.png (alpha 0.5 with and without exo, if both present),
    fig5_exo_torque*.png (each exo condition), alpha_sweep.png (if sweep) and videos (if video and frames
    were recorded; skipped with a log message where no renderer works). Conditions evaluated more than once
    (several checkpoints) are pooled with `merge_conditions`."""
    evaluations = [evaluations] if isinstance(evaluations, Evaluation) else list(evaluations)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    groups: dict[Condition, list[ConditionEvaluation]] = {}
    models: dict[Condition, Any] = {}
    for ev in evaluations:
        for c in ev.conditions:
            groups.setdefault(c.condition, []).append(c)
            models.setdefault(c.condition, ev.mj_model)
    order = sorted(groups, key=lambda c: (c.exo, -c.alpha))
    merged = [merge_conditions(groups[c]) for c in order]
    results = [c.result for c in merged]
    written: dict[str, Path] = {}

    doc = {"evaluations": [ev.settings() for ev in evaluations], "conditions": [c.summary() for c in merged]}
    written["results.json"] = out / "results.json"
    written["results.json"].write_text(json.dumps(doc, indent=1, allow_nan=False))
    written["conditions.json"] = results_lib.save_results(results, out / "conditions.json")
    arrays = {f"{c.condition.label}/{k}": np.asarray(v) for c in merged for k, v in c.per_env.items()}
    written["per_env.npz"] = out / "per_env.npz"
    np.savez_compressed(written["per_env.npz"], **arrays)
    written["table1.md"], written["table1.csv"] = results_lib.write_table1(results, out)

    with warnings.catch_warnings():
        # Conditions with no valid env plot as empty (all-NaN) curves.
        warnings.simplefilter("ignore", RuntimeWarning)
        fig_set = _figure_set(merged)
        if fig_set:
            figures.plot_joint_angles([c.result for c in fig_set], out / "fig2_joint_angles.png", dpi)
            figures.plot_stance_force([c.result for c in fig_set], out / "fig3_stance_force.png", dpi)
            written["fig2"] = out / "fig2_joint_angles.png"
            written["fig3"] = out / "fig3_stance_force.png"
        by_cond = {c.condition: c for c in merged}
        without, with_exo = by_cond.get(Condition(0.5)), by_cond.get(Condition(0.5, exo=True))
        if without is not None and with_exo is not None:
            written["fig4"] = out / "fig4_exo_comparison.png"
            figures.plot_exo_comparison(without.result, with_exo.result, written["fig4"], dpi)
        exo_conds = [c for c in merged if c.condition.exo and c.result.exo_torque_mean is not None]
        for c in exo_conds:
            suffix = "" if len(exo_conds) == 1 else f"_{_file_label(c.condition)}"
            name = f"fig5_exo_torque{suffix}.png"
            written[f"fig5:{c.condition.label}"] = out / name
            figures.plot_exo_torque(c.result, out / name, dpi)
        if sweep:
            written["alpha_sweep"] = out / "alpha_sweep.png"
            figures.plot_alpha_sweep(results, written["alpha_sweep"], dpi)

    if video:
        from mjx_gait import render

        fps = 1.0 / evaluations[0].env_config.ctrl_dt
        for c in fig_set + [c for c in merged if c.condition.exo]:
            if c.qpos is None or models.get(c.condition) is None:
                log.warning("no video for %s: no frames (evaluate(..., record_frames=True))", c.condition)
                continue
            name = f"video_{_file_label(c.condition)}.mp4"
            path = render.render_video(models[c.condition], c.qpos, out / name, fps=fps)
            if path is not None:
                written[f"video:{c.condition.label}"] = path
    return written


def _sources(args, parser) -> list[tuple[Any, EnvConfig, Condition | None, str]]:
    """(loaded checkpoint or built-in policy name, env config, condition or None, source label) per
    evaluation; checkpoints are only read here (no env is built)."""
    labels = [Condition.parse(c) for c in args.condition] if args.condition else None  # checked by _cli
    if args.policy:
        labels = labels or [Condition(1.0)]
        source = f"policy={args.policy}"
        return [(args.policy, EnvConfig(exo=c.exo, alpha=c.alpha), c, source) for c in labels]
    out = []
    for i, path in enumerate(args.checkpoint):
        try:
            networks = checkpoint.restore_networks(path)
        except Exception as err:  # noqa: BLE001 - any loader failure is a bad checkpoint argument
            parser.error(f"--checkpoint {path}: cannot load it ({type(err).__name__}: {err})")
        env_config = networks.run_config.env
        label = labels[i] if labels else None
        if label is not None and label.exo != env_config.exo:
            parser.error(f"--condition {label.label}: {path} was trained with exo={env_config.exo}")
        if args.exo_off and not env_config.exo:
            parser.error(f"--exo-off: {path} was trained without the exo; there is no exo to switch off")
        out.append((networks, env_config, label, f"{path} (exo off)" if args.exo_off else str(path)))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point (`python -m mjx_gait.evaluate --help`). Bad arguments exit with status 2."""
    return _cli.evaluate_main(argv)


def run_parsed(parser: argparse.ArgumentParser, args: argparse.Namespace, alphas) -> int:
    """Evaluate arguments that `_cli.check_evaluate_args` has passed (alphas: its --sweep values)."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    metrics_config = DEFAULT_METRICS
    if args.steady_state is None:
        _cli.check_steady_state(parser, metrics_config.steady_state_start, args.seconds)
    else:
        metrics_config = dataclasses.replace(metrics_config, steady_state_start=args.steady_state)
    if args.min_swing is not None:
        metrics_config = dataclasses.replace(metrics_config, min_swing_time=args.min_swing)
    if args.study is not None:
        return _run_study(args, alphas, metrics_config)
    sources = _sources(args, parser)
    _cli.enable_compilation_cache()

    evaluations, envs = [], {}
    for policy, env_config, label, source in sources:
        if args.impl:
            env_config = dataclasses.replace(env_config, impl=args.impl)
        env = envs.get(env_config) or envs.setdefault(env_config, GaitEnv(env_config))
        if isinstance(policy, str):
            policy = POLICIES[policy](env)
        else:
            try:
                policy = checkpoint.policy_from_networks(policy, env)
            except checkpoint.CheckpointError as err:
                parser.error(f"--checkpoint {source}: {err}")
        run_alphas, condition = alphas, label
        if alphas is None and label is not None and label.alpha != env_config.alpha:
            run_alphas = [label.alpha]  # evaluate the checkpoint at the label's strength
        try:
            ev = evaluate(
                policy,
                env,
                args.n_envs,
                args.seconds,
                alphas=run_alphas,
                seed=args.seed,
                metrics_config=metrics_config,
                condition=condition,
                record_frames=args.video,
                source=source,
                exo_off=args.exo_off,
            )
        except ValueError as err:
            parser.error(f"{source}: {err}")
        t = ev.timing
        for c in ev.conditions:
            print(
                f"{source} {c.condition.label}: {c.result.n_valid}/{c.result.n_envs} valid, "
                f"fall rate {c.fall_rate:.2f}, speed {c.result.speed}"
            )
        print(json.dumps({"source": source, **dataclasses.asdict(t)}))
        evaluations.append(ev)
    if args.overwrite:
        _cli.remove_results(args.output_dir)  # now, not before: a failed evaluation keeps the old results
    written = write_results(evaluations, args.output_dir, sweep=alphas is not None, video=args.video)
    print(f"wrote {len(written)} files to {args.output_dir}")
    return 0


def _run_study(args: argparse.Namespace, alphas, metrics_config) -> int:
    from mjx_gait import study

    seed_runs = study.merged_seed_runs(args.study)
    if args.condition == [_cli.TRAINED]:
        conditions = sorted(seed_runs, key=lambda c: (-c.alpha, c.exo))
        if not conditions:
            folders = " ".join(map(str, args.study))
            raise SystemExit(f"--condition {_cli.TRAINED}: no run with a checkpoint in --study {folders}")
    elif args.condition:
        conditions = [Condition.parse(c) for c in args.condition]
    else:
        conditions = list(paper.CONDITIONS)
    sweep = [] if alphas is None else [float(a) for a in alphas]
    runs = {cond: paths[0] for cond, paths in seed_runs.items()}
    print(study.study_note(", ".join(str(d) for d in args.study), runs, conditions, sweep))
    _cli.enable_compilation_cache()
    evaluated = study.evaluate_study(
        runs, conditions, sweep, args.n_envs, args.seconds, metrics_config=metrics_config, seed=args.seed,
        record_frames=args.video, impl=args.impl, seed_runs=seed_runs,
    )  # fmt: skip
    if args.overwrite:
        _cli.remove_results(args.output_dir)
    written = study.write_study(evaluated, args.output_dir, video=args.video)
    print(study.sources_table(evaluated))
    print(f"wrote {len(written)} files to {args.output_dir}")
    return 0


__all__ = [
    "POLICIES",
    "ConditionEvaluation",
    "ConstantPolicy",
    "DeviceSummary",
    "EnvOutcome",
    "EvalTiming",
    "Evaluation",
    "Policy",
    "PooledCurves",
    "clear_compiled",
    "constant_policy",
    "evaluate",
    "load_checkpoint_policy",
    "main",
    "make_evaluator",
    "merge_conditions",
    "parse_sweep",
    "passive_policy",
    "reduce_traces",
    "write_results",
    "zero_policy",
]
