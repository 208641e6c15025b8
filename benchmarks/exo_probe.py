"""Does the paper's reward pay for assistance? A checkpoint of the exo stage rolled out with its human actor
(deterministic) and the exo's command replaced by a fixed plantarflexion torque, against the exo
actor's own command: constant, or (`--profile pushoff`) a raised-cosine burst over late stance whose
peak is the given torque (`env.pushoff_torque`, the profile of `EnvConfig.assist_peak`).
`termination.policy_rollout` compiles once per torque (about a minute each on 2 CPU cores). Prints one
JSON line per torque: mean reward per control step over the steps still in the env's own episode, the
episode return over the rollout, falls, and the env's measured exo torque.

    python -m benchmarks.exo_probe --checkpoint results/study/exo_kl/exo_0.50_seed0 --torques 0,-10,-20,-30
    python -m benchmarks.exo_probe --checkpoint results/study/exo_kl/exo_0.50_seed0 --profile pushoff \
        --torques=-10,-20,-40
    python -m benchmarks.exo_probe --checkpoint results/study/exo_kl/exo_0.50_seed0 --grace 33

`--grace S` holds the joint and lag rules for S s after each reset (`EnvConfig.termination_grace`; 33 s
of a 33.3 s episode: only a fall ends one), to ask whether those rules, not the reward, rule out a torque.
`--stochastic` samples the actions as training does, where the deterministic probe may flatter a torque.
A checkpoint without an exo (stage 2's) is probed with the exo added and its human actor unchanged, as
stage 3 starts from it: does assistance pay before the human has adapted to it?
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np

from benchmarks import termination

PROFILES = ("constant", "pushoff")


def parse_torques(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"--torques {text!r}: give comma-separated N·m, e.g. 0,-10,-20") from None
    bad = [v for v in values if not -100.0 <= v <= 0.0]
    if bad:
        raise SystemExit(f"--torques {bad}: the exo gives plantarflexion only, from 0 to -100 N·m")
    return values


def phase_of(state_obs):
    """The gait phase in [0, 1) from the observation's cos, sin of 2 pi phase (`obs["state"][63:65]`)."""
    import jax.numpy as jnp

    return (jnp.arctan2(state_obs[..., 64], state_obs[..., 63]) / (2 * jnp.pi)) % 1.0


def with_exo(human_policy, env):
    """A human-only checkpoint's `policy` (26 muscle actions) as a policy of the exo env `env`: the
    muscles where `env.agent_actions` puts them, the exo at action 1 (0 N·m) for `probe` to replace."""
    import jax.numpy as jnp

    from mjx_gait import ppo

    layout = ppo.agent_layout(env)

    def policy(params, normalizer, obs, key=None, deterministic=True):
        muscles = human_policy(params, normalizer, obs, key, deterministic)
        exo = jnp.ones((*muscles.shape[:-1], layout["exo"].size), muscles.dtype)
        return ppo.merge_actions({"human": muscles, "exo": exo}, layout, env.action_size)

    return policy


def probe(checkpoint_path, torques, n_envs: int = 8, seconds: float = 5.0, seed: int = 0,
          impl: str = "jax", compiler_options=None, profile: str = "constant",
          grace: float | None = None, stochastic: bool = False) -> list[dict]:
    """One row per torque (None: the exo actor's own command, skipped for a checkpoint without an exo, whose
    human actor then walks with the exo added); `profile` "constant" holds it, "pushoff" makes it the peak
    of `env.pushoff_torque`; `grace` (s) replaces the run's termination grace;
    `stochastic` samples the human's actions (and the exo's own) as in training."""
    if profile not in PROFILES:
        raise SystemExit(f"--profile {profile!r}: choose one of {', '.join(PROFILES)}")
    import jax.numpy as jnp

    from mjx_gait.env import GaitEnv, pushoff_torque

    overrides = {} if grace is None else {"termination_grace": grace}
    net, config, env, policy, schedule = termination.checkpoint_policy(checkpoint_path, impl, **overrides)
    human_only = not config.exo
    if human_only:  # the human actor as stage 3 starts from it: the exo's mass and motor added
        config = dataclasses.replace(config, exo=True)
        env = GaitEnv(config)
        policy = with_exo(policy, env)
        torques = [t for t in torques if t is not None]  # no exo actor, no command of its own
    exo_index = int(env.agent_actions["exo"][0])
    n_steps = max(1, round(seconds / config.ctrl_dt))

    # params = (network params, torque N·m or NaN for the actor's own); ctrl = (action - 1) / 2 of 100 N·m.
    def fixed(params, normalizer, obs, key=None, deterministic=True):
        action = policy(params[0], normalizer, obs, key, deterministic)
        torque = params[1]
        if profile == "pushoff":
            torque = pushoff_torque(phase_of(obs["state"]), torque)
        exo = 1.0 + 2.0 * torque / 100.0
        return jnp.where(jnp.isnan(params[1]), action, action.at[..., exo_index].set(exo))

    def record(state):
        return state.reward, state.metrics["exo_torque"], state.metrics["fell"]

    rows = []
    for torque in torques:
        (reward, exo, fell), alive = termination.policy_rollout(
            env, fixed, (net.params, jnp.float32(np.nan if torque is None else torque)), net.normalizer,
            n_envs, n_steps, seed, stochastic, record, schedule, compiler_options)
        steps = alive.sum()
        rows.append({
            "checkpoint": str(checkpoint_path), "profile": "own" if torque is None else profile,
            "torque": torque, "n_envs": n_envs, "seconds": seconds, "grace": config.termination_grace,
            "stochastic": stochastic,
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
    parser.add_argument("--torques", default="0,-10,-20,-30",
                        help="exo torques, N·m (0 to -100): held, or the push-off burst's peak")
    parser.add_argument("--profile", choices=PROFILES, default="constant")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--impl", choices=("jax", "warp"), default="jax")
    parser.add_argument("--grace", type=float, default=None,
                        help="termination grace, s after each reset (default: the run's own)")
    parser.add_argument("--stochastic", action="store_true",
                        help="sample the actors' actions as in training (default: their means)")
    args = parser.parse_args(argv)
    if args.n_envs < 1 or args.seconds <= 0:
        parser.error(f"--n-envs {args.n_envs} and --seconds {args.seconds}: both must be positive")
    rows = probe(args.checkpoint, [None, *parse_torques(args.torques)], args.n_envs, args.seconds, args.seed,
                 args.impl, profile=args.profile, grace=args.grace, stochastic=args.stochastic)
    for row in rows:
        print(json.dumps(row))
    sys.stdout.flush()
    return rows


if __name__ == "__main__":
    main()
