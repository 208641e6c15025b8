"""End-to-end PPO throughput: env steps/s of `mjx_gait.ppo`'s jitted `update_fn` (rollout + GAE + SGD).

One call is one training iteration: `num_envs x unroll_length` control steps, then `num_epochs x
num_minibatches` gradient steps. `init_fn` (env reset, network init) and the compilation of `update_fn`
are timed apart. Skips with a clear record if `mjx_gait.ppo` is not importable or its API differs.

  python -m benchmarks.train --preset tiny --steps 2          # CPU
  python -m benchmarks.train --preset gpu --steps 3           # GPU; also --preset paper
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Sequence

import jax

from benchmarks import _common
from mjx_gait import config as config_lib
from mjx_gait import env as env_lib

# PPOConfig fields that --num-envs etc. may override, if the config still has them.
_OVERRIDES = ("num_envs", "unroll_length", "minibatch_size", "num_epochs")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.train", description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny", help="a key of mjx_gait.ppo.PRESETS (tiny, paper, gpu)")
    parser.add_argument("--impl", choices=("jax", "warp"), default="jax")
    parser.add_argument("--steps", type=int, default=2, help="training iterations timed")
    parser.add_argument("--warmup", type=int, default=1, help="untimed iterations after the first")
    for name in _OVERRIDES:
        parser.add_argument(
            "--" + name.replace("_", "-"), type=int, default=None, help=f"override the preset's {name}"
        )
    parser.add_argument("--out", default=None, help="append JSON lines here ('-': none)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-sizes", default=None, help=argparse.SUPPRESS)  # num_envs is the batch
    return parser


def run(args: argparse.Namespace) -> dict:
    base = {"benchmark": "train", "preset": args.preset, "impl": args.impl}
    try:
        from mjx_gait import ppo
    except Exception as exc:  # the trainer is still being written
        reason = f"mjx_gait.ppo is not importable yet ({type(exc).__name__}: {exc})"
        print(f"benchmarks.train: skipped: {reason}", flush=True)
        return _common.emit({**base, "status": "skipped", "reason": reason}, args.out)
    try:
        config = _config(ppo, args)
    except Exception as exc:
        return _common.emit({**base, **_common.failure(exc)}, args.out)
    base.update(_describe(config))
    try:
        return _common.emit({**base, **_measure(ppo, config, args)}, args.out)
    except Exception as exc:
        return _common.emit({**base, **_common.failure(exc)}, args.out)


def _config(ppo, args):
    presets = getattr(ppo, "PRESETS", {})
    if args.preset not in presets:
        raise ValueError(f"unknown preset {args.preset!r}; mjx_gait.ppo.PRESETS has {sorted(presets)}")
    config = presets[args.preset]
    fields = {f.name for f in dataclasses.fields(config)}
    overrides = {n: getattr(args, n) for n in _OVERRIDES if getattr(args, n) is not None}
    missing = sorted(set(overrides) - fields)
    if missing:
        raise ValueError(f"PPOConfig has no field(s) {missing}")
    return dataclasses.replace(config, **overrides)


def _describe(config) -> dict:
    get = lambda name, default=None: getattr(config, name, default)  # noqa: E731
    num_envs, unroll = get("num_envs"), get("unroll_length")
    minibatches = get("num_minibatches")
    return {
        "batch_size": num_envs,
        "num_envs": num_envs,
        "unroll_length": unroll,
        "action_repeat": get("action_repeat", 1),
        "minibatch_size": get("minibatch_size"),
        "num_epochs": get("num_epochs"),
        "sgd_steps_per_iteration": (minibatches or 0) * (get("num_epochs") or 0) or None,
        "env_steps_per_iteration": num_envs * unroll * get("action_repeat", 1),
    }


def _measure(ppo, config, args) -> dict:
    # The time limit the training CLI uses with this preset.
    length = config_lib.PRESET_EPISODE_LENGTHS[args.preset]
    env = env_lib.make_env(exo=True, impl=args.impl, episode_length=length)
    init_fn, update_fn = ppo.make_ppo(env, config)[:2]
    t0 = time.perf_counter()
    state = jax.block_until_ready(init_fn(jax.random.key(args.seed)))
    init_s = time.perf_counter() - t0
    if hasattr(update_fn, "lower"):
        update, compile_s = _common.compile_aot(update_fn, state)
    else:  # not a jitted function any more: the first call compiles
        update, compile_s = update_fn, None
    t0 = time.perf_counter()
    state, timing = _common.run_timed(lambda s, _: update(s)[0], state, warmup=args.warmup, steps=args.steps)
    run_s = time.perf_counter() - t0
    per_iter = config.num_envs * config.unroll_length * getattr(config, "action_repeat", 1)
    rate = per_iter * timing["timed_calls"] / timing["timed_s"]
    return {
        "status": "ok",
        "impl_effective": _common.impl_name(env.sys),
        "dtype": _dtype(state),
        "init_s": round(init_s, 3),
        "compile_s": None if compile_s is None else round(compile_s, 3),
        "run_s": round(run_s, 3),
        **timing,
        "iterations_per_s": 1.0 / timing["per_call_s"],
        "env_steps_per_s": rate,
        "control_steps_per_s": rate,
        "physics_steps_per_s": rate * env.config.n_substeps,
    }


def _dtype(state) -> str | None:
    try:
        return str(state.env_state.pipeline_state.qpos.dtype)
    except AttributeError:
        return None


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.steps < 1 or args.warmup < 0:
        raise SystemExit("--steps must be >= 1 and --warmup >= 0")
    run(args)


if __name__ == "__main__":
    main()
