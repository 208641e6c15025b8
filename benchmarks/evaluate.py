"""Evaluation throughput: env-seconds simulated per wall-clock second of `mjx_gait.evaluate`'s rollouts.

By default the study's size (issue 13): the four right-leg strengths of one policy (alpha 1, 0.75, 0.5,
0.25, a batched model parameter: one compiled call) and alpha 0.5 with the exoskeleton (a second model,
a second call), each at 32 envs x 3 seeds x 20 s, with the checkpoint's deterministic policy. Where the
checkpoint does not fit an env (the exo condition of a human-only checkpoint), that call runs the zero
policy instead; the record names the policy, and evaluation does not reset fallen envs, so every env is
simulated for the whole time either way. One JSON line per call, then their total, into
benchmarks/results/ (`--out`).

  python -m benchmarks.evaluate --n-envs 2 --seeds 1 --seconds 1            # CPU smoke size
  python -m benchmarks.evaluate --impl warp                                 # GPU, the study's size
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path

from benchmarks import _common

ALPHAS = (1.0, 0.75, 0.5, 0.25)
EXO_ALPHA = 0.5
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "results" / "baseline"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.evaluate",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                        help="a run directory or checkpoint (default: the committed results/baseline)")
    parser.add_argument("--n-envs", type=int, default=32, help="envs per seed and condition")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per condition (envs are pooled)")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per env")
    parser.add_argument("--impl", choices=("jax", "warp"), default="jax")
    parser.add_argument("--no-exo", action="store_true", help="leave out the exo condition")
    parser.add_argument("--out", default=None, help="append JSON lines here ('-': none)")
    return parser


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    for name in ("n_envs", "seeds"):
        value = getattr(args, name)
        if value < 1:
            parser.error(f"--{name.replace('_', '-')} must be a positive integer, got {value}")
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        parser.error(f"--seconds must be a positive number of simulated seconds, got {args.seconds}")
    if not Path(args.checkpoint).exists():
        parser.error(f"--checkpoint {args.checkpoint!r} does not exist")


def _row(what: str, policy: str, ev, args) -> dict:
    t = ev.timing
    n_steps = round(ev.seconds / ev.env_config.ctrl_dt)
    return {
        "benchmark": "evaluate",
        "status": "ok",
        "what": what,
        "policy": policy,
        "impl": ev.env_config.impl,
        "n_envs": args.n_envs,
        "seeds": args.seeds,
        "seconds": ev.seconds,
        "conditions": len(ev.conditions),
        "batch_size": t.batch,
        "compile_s": round(t.compile_s, 3),
        "compile_cached": t.compile_cached,
        "run_s": round(t.run_s, 3),
        "env_seconds": t.env_seconds,
        "env_seconds_per_s": t.env_seconds_per_s,
        "control_steps_per_s": t.batch * n_steps / max(t.run_s, 1e-9),
        "fall_rate": [round(float(c.fall_rate), 4) for c in ev.conditions],
    }


def run(args: argparse.Namespace) -> list[dict]:
    from mjx_gait import checkpoint
    from mjx_gait import evaluate as ev_lib
    from mjx_gait.env import GaitEnv

    seeds = list(range(args.seeds))
    net = checkpoint.restore_networks(args.checkpoint)
    human_cfg = dataclasses.replace(net.run_config.env, impl=args.impl, alpha=1.0, exo=False)

    def policy_for(env):
        try:
            return checkpoint.policy_from_networks(net, env), "checkpoint"
        except checkpoint.CheckpointError:  # e.g. an exo env for a human-only checkpoint
            return ev_lib.zero_policy(env), "zero (the checkpoint does not fit this env)"

    rows = []
    env = GaitEnv(human_cfg)
    policy, name = policy_for(env)
    ev = ev_lib.evaluate(policy, env, args.n_envs, args.seconds, alphas=list(ALPHAS), seed=seeds)
    rows.append(_common.emit(_row("alphas " + ",".join(f"{a:g}" for a in ALPHAS), name, ev, args), args.out))
    if not args.no_exo:
        exo_env = GaitEnv(dataclasses.replace(human_cfg, alpha=EXO_ALPHA, exo=True))
        policy, name = policy_for(exo_env)
        ev = ev_lib.evaluate(policy, exo_env, args.n_envs, args.seconds, seed=seeds)
        rows.append(_common.emit(_row(f"alpha {EXO_ALPHA:g} + exo", name, ev, args), args.out))
    run_s = sum(r["run_s"] for r in rows)
    env_seconds = sum(r["env_seconds"] for r in rows)
    rows.append(_common.emit({
        "benchmark": "evaluate",
        "status": "ok",
        "what": "total",
        "impl": args.impl,
        "n_envs": args.n_envs,
        "seeds": args.seeds,
        "seconds": rows[0]["seconds"],
        "conditions": sum(r["conditions"] for r in rows),
        "compile_s": round(sum(r["compile_s"] for r in rows), 3),
        "run_s": round(run_s, 3),
        "env_seconds": env_seconds,
        "env_seconds_per_s": env_seconds / max(run_s, 1e-9),
    }, args.out))
    return rows


def main(argv: Sequence[str] | None = None) -> list[dict]:
    parser = build_parser()
    args = parser.parse_args(argv)
    _check(parser, args)
    t0 = time.perf_counter()
    rows = run(args)
    print(f"evaluation benchmark: {time.perf_counter() - t0:.0f} s wall in all")
    return rows


if __name__ == "__main__":
    main()
