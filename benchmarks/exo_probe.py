"""Does the paper's reward pay for assistance? A checkpoint of the exo stage rolled out with its human actor
(deterministic) and the exo's command replaced by a constant plantarflexion torque, against the exo
actor's own command. `termination.policy_rollout` compiles once per torque (about a minute each on 2 CPU
cores; the torque is an argument, so with a persistent compilation cache the later ones are cache hits).
Prints one JSON line per torque:
mean reward per control step over the steps still in the env's own episode, the episode return over the
rollout, falls, and the env's measured exo torque.

    python -m benchmarks.exo_probe --checkpoint results/study/exo_kl/exo_0.50_seed0 --torques 0,-10,-20,-30
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np

from benchmarks import termination


def parse_torques(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"--torques {text!r}: give comma-separated N·m, e.g. 0,-10,-20") from None
    bad = [v for v in values if not -100.0 <= v <= 0.0]
    if bad:
        raise SystemExit(f"--torques {bad}: the exo gives plantarflexion only, from 0 to -100 N·m")
    return values


def probe(checkpoint_path, torques, n_envs: int = 8, seconds: float = 5.0, seed: int = 0,
          impl: str = "jax", compiler_options=None) -> list[dict]:
    """One row per torque (None: the exo actor's own command)."""
    import jax.numpy as jnp

    from mjx_gait import checkpoint, ppo
    from mjx_gait import env as env_lib

    net = checkpoint.restore_networks(checkpoint_path)
    config = dataclasses.replace(net.run_config.env, impl=env_lib.resolve_impl(impl))
    if not config.exo:
        raise SystemExit(f"--checkpoint {checkpoint_path}: its env has no exo (an exo stage's run is needed)")
    env = env_lib.GaitEnv(config)
    exo_index = int(env.agent_actions["exo"][0])
    policy = ppo.make_policy(env, net.run_config.ppo)
    schedule = net.metadata.get("schedule") or {}
    n_steps = max(1, round(seconds / config.ctrl_dt))

    # params = (network params, exo action or NaN for the actor's own); ctrl = (action - 1) / 2 of 100 N·m.
    def fixed(params, normalizer, obs, key=None, deterministic=True):
        action = policy(params[0], normalizer, obs, key, deterministic)
        return jnp.where(jnp.isnan(params[1]), action, action.at[..., exo_index].set(params[1]))

    def record(state):
        return state.reward, state.metrics["exo_torque"], state.metrics["fell"]

    rows = []
    for torque in torques:
        action = np.nan if torque is None else 1.0 + 2.0 * torque / 100.0
        (reward, exo, fell), alive = termination.policy_rollout(
            env, fixed, (net.params, jnp.float32(action)), net.normalizer, n_envs, n_steps, seed, False,
            record, schedule, compiler_options)
        steps = alive.sum()
        rows.append({
            "checkpoint": str(checkpoint_path), "torque": torque, "n_envs": n_envs, "seconds": seconds,
            "reward_per_step": float((reward * alive).sum() / steps),
            "return": float((reward * alive).sum(axis=0).mean()),
            "falls": int((fell * alive).sum()), "ended": int((~alive[-1]).sum()),
            "exo_torque_mean": float((exo * alive).sum() / steps),
        })
    return rows


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.exo_probe",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True, help="an exo stage's run directory")
    parser.add_argument("--torques", default="0,-10,-20,-30", help="constant exo torques, N·m (0 to -100)")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--impl", choices=("jax", "warp"), default="jax")
    args = parser.parse_args(argv)
    if args.n_envs < 1 or args.seconds <= 0:
        parser.error(f"--n-envs {args.n_envs} and --seconds {args.seconds}: both must be positive")
    rows = probe(args.checkpoint, [None, *parse_torques(args.torques)], args.n_envs, args.seconds, args.seed,
                 args.impl)
    for row in rows:
        print(json.dumps(row))
    sys.stdout.flush()
    return rows


if __name__ == "__main__":
    main()
