"""Control-step throughput of the full training env: `wrap_for_training(make_env(exo=True))` under `jit`.

One call is one batched control step: 40 physics substeps with the NaN guard, observation, reward,
termination, brax's episode bookkeeping and auto-reset. Actions are uniform in [-1, 1], so envs fall and
reset as early in training. Physics steps/s = control steps/s x n_substeps.

  python -m benchmarks.env_step --batch-sizes 1,16 --steps 10
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from benchmarks import _common
from mjx_gait import env as env_lib


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.env_step", description=__doc__.splitlines()[0]
    )
    _common.add_common_arguments(parser, steps=10, steps_help="control steps timed per configuration")
    add_arguments(parser)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--episode-length",
        type=int,
        default=None,
        help="control steps before truncation (default: EnvConfig's episode_length)",
    )
    parser.add_argument(
        "--num-starts",
        type=int,
        default=8,
        help="envs reset once (one compiled reset), tiled over every batch size",
    )
    parser.add_argument(
        "--compare-guard",
        action="store_true",
        help="also time the NaN guard before 2026-12-16 (the whole mjx.Data selected at every substep) "
        "at every batch size, and record the ratio",
    )


class WholeDataGuardEnv(env_lib.GaitEnv):
    """The gait env with the NaN guard it had before 2026-12-16: every substep selects the whole
    mjx.Data of an env that turned non-finite (the baseline of `--compare-guard`)."""

    def _advance(self, data, action, record: bool):
        data = data.replace(ctrl=self._ctrl(action).astype(data.ctrl.dtype))

        def substep(carry, _):
            d, bad = carry
            nd = mjx.step(self.sys, d)
            ok = jnp.isfinite(nd.qpos).all() & jnp.isfinite(nd.qvel).all() & jnp.isfinite(nd.act).all()
            nd = nd.where(~ok, d)
            return (nd, bad | ~ok), (self._sample(nd) if record else None)

        return self._substeps(substep, data, record)


def make_start(args: argparse.Namespace, env_class=env_lib.GaitEnv):
    """The env, its training wrapper and a wrapped reset state `[num_starts, ...]`."""
    length = {} if args.episode_length is None else {"episode_length": args.episode_length}
    env = env_lib.make_env(exo=True, impl=args.impl, **length)
    if env_class is not type(env):
        env = env_class(env.config)
    wrapped = env_lib.wrap_for_training(env)
    # Raw uint32 keys: brax's EpisodeWrapper sizes its counters from rng.shape[:-1].
    keys = jax.random.key_data(jax.random.split(jax.random.key(args.seed), args.num_starts))
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(wrapped.reset)(keys))
    return env, wrapped, state, time.perf_counter() - t0


def run(args: argparse.Namespace, *, start=None, native_steps_per_s: float | None = None) -> list[dict]:
    """Measure every batch size; emits and returns one record each. `start` is `make_start`'s result."""
    sizes = _common.batch_sizes(args.batch_sizes)
    budget = _common.Budget(args.max_seconds, args.max_call_seconds)
    env, wrapped, start_state, reset_s = start or make_start(args)
    base = {
        "benchmark": "env_step",
        "impl": args.impl,
        "impl_effective": _common.impl_name(env.sys),
        "n_substeps": env.config.n_substeps,
        "timestep": env.config.sim_dt,
        "episode_length": env.config.episode_length,
        "reset_compile_and_run_s": round(reset_s, 3),
    }
    step = jax.jit(wrapped.step, donate_argnums=0)
    guards = [("carried_fields", env, step, start_state)]
    if getattr(args, "compare_guard", False):
        old_env, old_wrapped, old_state, _ = make_start(args, WholeDataGuardEnv)
        guards.append(("whole_data", old_env, jax.jit(old_wrapped.step, donate_argnums=0), old_state))
    records = []
    for batch, (guard, env, step, start_state) in ((b, g) for b in sizes for g in guards):
        record = {**base, "batch_size": batch, "nan_guard": guard}
        stop = budget.reason_to_stop(batch)
        if stop:
            records.append(_common.emit({**record, "status": "skipped", "reason": stop}, args.out))
            break
        try:
            record.update(_measure(env, step, start_state, batch, args))
        except Exception as exc:
            record.update(_common.failure(exc))
            records.append(_common.emit(record, args.out))
            if record["status"] == "oom":
                break
            continue
        budget.record(batch, record["compile_s"], record["run_s"], record["per_call_s"])
        if native_steps_per_s:
            record["ratio_to_native"] = record["physics_steps_per_s"] / native_steps_per_s
        if guard == "whole_data" and records and records[-1].get("status") == "ok":
            speedup = records[-1]["control_steps_per_s"] / record["control_steps_per_s"]
            record["carried_fields_speedup"] = speedup
        records.append(_common.emit(record, args.out))
    return records


def _measure(env, step, start_state, batch: int, args) -> dict:
    if env.impl == "warp":  # its shared contact buffer must be sized for `batch`: reset at that size
        wrapped = env_lib.wrap_for_training(env)
        keys = jax.random.key_data(jax.random.split(jax.random.key(args.seed), batch))
        state = jax.jit(wrapped.reset)(keys)
    else:
        state = _common.tile_batch(start_state, batch)
    keys = jax.random.split(jax.random.key(args.seed + batch), 4)
    actions = [jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0) for k in keys]
    compiled, compile_s = _common.compile_aot(step, state, actions[0])
    t0 = time.perf_counter()
    state, timing = _common.run_timed(
        lambda s, i: compiled(s, actions[i % len(actions)]),
        state,
        warmup=args.warmup,
        steps=args.steps,
        repeats=args.repeats,
    )
    run_s = time.perf_counter() - t0
    rate = batch * timing["timed_calls"] / timing["timed_s"]
    return {
        "status": "ok",
        "dtype": str(state.pipeline_state.qpos.dtype),
        "compile_s": round(compile_s, 3),
        "run_s": round(run_s, 3),
        **timing,
        "control_steps_per_s": rate,
        "physics_steps_per_s": rate * env.config.n_substeps,
        "control_steps_per_s_per_env": rate / batch,
        # Below the calls made, the envs have been reset on the way (random actions make them fall).
        "mean_episode_steps_at_end": float(np.asarray(state.info["steps"]).mean()),
        "calls_made": 1 + args.warmup + args.steps,
        "nan_fraction": float(np.asarray(state.metrics["nan"]).mean()),
    }


def main(argv: Sequence[str] | None = None) -> None:
    run(_common.finish(build_parser(), argv))


if __name__ == "__main__":
    main()
