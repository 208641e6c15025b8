"""Which resets a checkpoint's policy falls from: the start phase of every fall, and whether the env's own
rules (the joint tolerance, the pelvis lag) had ended that episode first.

    python -m benchmarks.startup --checkpoint results/study/weakness/weakness_0.25_seed1 --n-envs 128 \
        --seconds 3 [--seed 1] [--out results/study/startup_cpu/weakness_0.25_seed1.json]

The deterministic policy is rolled out from fresh resets (`GaitEnv.reset`: on the reference at a uniform
random phase, activations 0) under its own rules, as `benchmarks.termination` does, but the physics goes on
after an episode's own end, as in evaluation, so a fall after that end still counts. Phase 0 is right heel
strike. Prints (and with `--out` writes) one JSON object: falls by eighth of the start phase, and per fall
its start phase, when it fell and when its own rules had ended it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from benchmarks import termination

BINS = 8


def summarize(start_phase, fell, alive, ctrl_dt: float, lag_off=None) -> dict:
    """From [B] start phases, [T, B] fell flags and [T, B] own-episode masks: falls per eighth of the start
    phase (and envs per eighth), and for each env that fell its start phase, the time of its first fall and
    the time its own episode ended (the whole rollout where it had not). With [T, B] `lag_off` flags (the
    env's metric), each faller also says which rule ended its own episode: "lag", "joint" or "fall"."""
    start_phase, fell, alive = np.asarray(start_phase, float), np.asarray(fell, bool), np.asarray(alive, bool)
    if fell.shape != alive.shape or fell.ndim != 2 or start_phase.shape != fell.shape[1:]:
        raise ValueError(f"need start_phase [B], fell and alive [T, B]; got {start_phase.shape}, "
                         f"{fell.shape}, {alive.shape}")
    fallen = fell.any(0)
    bins = np.minimum((start_phase % 1.0 * BINS).astype(int), BINS - 1)
    own_end = alive.sum(0)
    if lag_off is not None:
        lag_off = np.asarray(lag_off, bool)

    def faller(b):
        out = {"start_phase": round(float(start_phase[b]), 4),
               "fell_s": round(float((fell[:, b].argmax() + 1) * ctrl_dt), 3),
               "own_episode_ended_s": round(float(own_end[b] * ctrl_dt), 3)}
        if lag_off is not None and (own_end[b] < fell.shape[0] or fell[-1, b]):
            last = own_end[b] - 1  # the step that ended the own episode
            out["ended_by"] = "fall" if fell[last, b] else "lag" if lag_off[last, b] else "joint"
        return out

    return {
        "envs": int(fell.shape[1]), "falls": int(fallen.sum()),
        "falls_by_start_eighth": [int((fallen & (bins == b)).sum()) for b in range(BINS)],
        "envs_by_start_eighth": [int((bins == b).sum()) for b in range(BINS)],
        "ended_by_own_rules_without_falling": int(((own_end < fell.shape[0]) & ~fallen).sum()),
        "fallers": [faller(b) for b in np.flatnonzero(fallen)],
    }


def run(checkpoint_path, n_envs: int, seconds: float, seed: int = 0, impl: str = "jax") -> dict:
    import jax

    net, config, env, policy, schedule = termination.checkpoint_policy(checkpoint_path, impl)
    n_steps = max(1, round(seconds / config.ctrl_dt))

    def record(state):
        return state.metrics["fell"], state.metrics["lag_off"], jax.vmap(env.phase)(state.pipeline_state)

    (fell, lag_off, phase), alive = termination.policy_rollout(env, policy, net.params, net.normalizer,
                                                               n_envs, n_steps, seed, False, record, schedule)
    # The phase after the first control step, less that step (the reference period at the target speed).
    period = float(env._period / env._rho)
    out = summarize((phase[0] - config.ctrl_dt / period) % 1.0, fell > 0.5, alive, config.ctrl_dt,
                    lag_off > 0.5)
    return {"checkpoint": str(checkpoint_path), "seconds": seconds, "seed": seed, **out}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.startup", description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True, help="a run directory")
    parser.add_argument("--n-envs", type=int, default=128)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--impl", choices=("jax", "warp"), default="jax")
    parser.add_argument("--out", help="write the JSON here too")
    args = parser.parse_args(argv)
    if args.n_envs < 1 or not args.seconds > 0:
        parser.error(f"--n-envs {args.n_envs} and --seconds {args.seconds}: need >= 1 env and > 0 s")
    if not Path(args.checkpoint).is_dir():
        parser.error(f"--checkpoint {args.checkpoint}: no such run directory")
    out = run(args.checkpoint, args.n_envs, args.seconds, args.seed, args.impl)
    text = json.dumps(out, indent=1)
    print(text)
    sys.stdout.flush()
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return out


if __name__ == "__main__":
    main()
