"""How much of a checkpoint's return its critic's inputs can explain, and how much the termination inputs add.

    python -m benchmarks.value_inputs --checkpoint results/curriculum/anyadapt [--n-envs 32] [--seconds 13.3]
        [--seed 0] [--out DIR]

The checkpoint's actions, sampled as in training, are rolled out from fresh resets under its own rules
(`benchmarks.termination.policy_rollout`: a curriculum's tolerance where training left it, an env stops at
the end of its own episode), with the critic's input widened to `critic_obs="termination"` (the pelvis lag,
the rule's joint error and the tolerance appended; `ppo.widen_inputs`). Each state of an episode that ends
inside the window gets its exact discounted return (the run's gamma and reward_scaling, the scale the
critic learns). Reported: the explained variance of the checkpoint's own critic over those states, and the
held-out explained variance of ridge regressions on the critic's own inputs (normalized as the checkpoint
normalizes them), alone and with the termination inputs added, fitted on 3 of every 4 envs and scored on
the 4th. A large gain from the lag says the return hinges on an input the critic does not have. `--out`
writes value_inputs.json and value_inputs.md there.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks import _common

TERMINATION_INPUTS = ("pelvis lag", "rule error", "tolerance")


def discounted_returns(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    """G[t, b] = sum_k gamma^k rewards[t + k, b], up to and including the step where dones is 1 (that
    step's reward counts, nothing after it); rewards and dones [T, B], reward t is the one of step t."""
    returns = np.zeros(rewards.shape, np.float64)
    following = np.zeros(rewards.shape[1:], np.float64)
    for t in range(rewards.shape[0] - 1, -1, -1):
        following = rewards[t] + gamma * following * (1.0 - dones[t])
        returns[t] = following
    return returns


def explained_variance(target: np.ndarray, prediction: np.ndarray) -> float:
    """1 - Var(target - prediction) / Var(target), as PPO logs it for its critic."""
    return float(1.0 - np.var(target - prediction) / np.var(target))


def ridge_explained_variance(features: np.ndarray, target: np.ndarray, test: np.ndarray,
                             penalty: float = 1.0) -> float:
    """Held-out explained variance of a ridge regression (with an intercept) fitted where `test` is False."""
    design = np.concatenate([features, np.ones((len(features), 1))], axis=1)
    fit = design[~test]
    weights = np.linalg.solve(fit.T @ fit + penalty * np.eye(design.shape[1]), fit.T @ target[~test])
    return explained_variance(target[test], design[test] @ weights)


def measure(checkpoint_path, n_envs: int = 32, seconds: float = 13.3, seed: int = 0) -> dict:
    import jax

    from benchmarks import termination
    from mjx_gait import checkpoint, ppo
    from mjx_gait import env as env_lib

    net = checkpoint.restore_networks(checkpoint_path)
    source_config = dataclasses.replace(net.run_config.env, impl="jax")
    env = env_lib.GaitEnv(dataclasses.replace(source_config, critic_obs="termination"))
    own = env.observation_layout(source_config)["critic"]
    wide = env.observation_layout()["critic"]
    if tuple(wide[: len(own)]) != tuple(own):
        raise SystemExit(f"--checkpoint: its critic reads {own}, not a prefix of {wide}")
    n_own = sum(n for _, n in own)
    run_ppo = net.run_config.ppo
    keys = {"human": run_ppo.policy_obs_key, "critic": run_ppo.value_obs_key}
    params, normalizer, _ = ppo.widen_inputs(net.params, net.normalizer,
                                             env.observation_layout(source_config), env.observation_layout(),
                                             keys)
    n_steps = max(1, round(seconds / source_config.ctrl_dt))

    def record(state):
        return {"critic": state.obs["critic"], "reward": state.reward, "done": state.done}

    policy = ppo.make_policy(env, run_ppo)
    out, alive = termination.policy_rollout(env, policy, params, normalizer, n_envs, n_steps, seed, True,
                                            record, net.metadata.get("schedule"))
    returns = discounted_returns(out["reward"] * run_ppo.reward_scaling, out["done"], run_ppo.gamma)
    # State t is the observation before action t: recorded after step t - 1 (the reset's is not kept).
    obs, returns, keep = out["critic"][:-1], returns[1:], alive[1:].copy()
    ended = out["done"].any(axis=0)
    keep &= ended[None, :]  # exact returns only: the episode ended inside the window
    env_ids = np.broadcast_to(np.arange(n_envs), keep.shape)[keep]
    inputs, target = obs[keep], returns[keep]
    # Normalized as the widened normalizer does: the source's own for its inputs, so the widened critic
    # gives the checkpoint's values (ppo.widen_inputs).
    mean, std = np.asarray(normalizer.mean["critic"]), np.asarray(normalizer.std["critic"])
    normalized = (inputs - mean) / std
    if run_ppo.obs_clip is not None:
        normalized = np.clip(normalized, -run_ppo.obs_clip, run_ppo.obs_clip)
    critic = ppo.make_networks(env, run_ppo).critic
    value = np.asarray(jax.jit(critic.apply)(params["critic"], normalized))
    scaled, extra = normalized[:, :n_own], inputs[:, -3:]
    test = env_ids % 4 == 0
    if test.all() or not test.any():
        raise SystemExit(f"only {int(ended.sum())} of {n_envs} episodes ended inside {seconds} s: too few "
                         "to fit on some envs and score on others; give more --seconds or --n-envs")
    sets = {
        "critic inputs": scaled,
        "+ pelvis lag": np.concatenate([scaled, extra[:, :1]], axis=1),
        "+ pelvis lag, rule error, tolerance": np.concatenate([scaled, extra], axis=1),
    }
    return {
        "checkpoint": str(checkpoint_path),
        "critic_obs": source_config.critic_obs,
        "n_envs": n_envs,
        "seconds": n_steps * source_config.ctrl_dt,
        "seed": seed,
        "episodes_ended": int(ended.sum()),
        "states": int(keep.sum()),
        "held_out_states": int(test.sum()),
        "gamma": run_ppo.gamma,
        "reward_scaling": run_ppo.reward_scaling,
        "critic_explained_variance": explained_variance(target, value),
        "ridge_held_out_explained_variance": {name: ridge_explained_variance(f, target, test)
                                              for name, f in sets.items()},
        # None for an input that did not vary (a fixed tolerance).
        "corr_return": {name: float(np.corrcoef(target, extra[:, i])[0, 1]) if np.ptp(extra[:, i]) > 0
                        else None for i, name in enumerate(TERMINATION_INPUTS)},
    }


def markdown(result: dict) -> str:
    lines = [
        f"# How much of the return the critic's inputs explain: {result['checkpoint']}",
        "",
        f"{result['n_envs']} envs x {result['seconds']:.1f} s, actions sampled, own rules; "
        f"{result['episodes_ended']} episodes ended in the window, {result['states']} states with exact "
        f"returns (gamma {result['gamma']}, reward scaling {result['reward_scaling']:g}).",
        "",
        "| predictor | explained variance |",
        "| --- | --- |",
        f"| the checkpoint's critic ({result['critic_obs']} inputs) | "
        f"{result['critic_explained_variance']:.3f} |",
    ]
    lines += [f"| ridge on {name} (held-out envs) | {ev:.3f} |"
              for name, ev in result["ridge_held_out_explained_variance"].items()]
    lines += ["", "Correlation of the return with: " + ", ".join(
        f"{name} {r:+.2f}" if r is not None else f"{name} - (constant)"
        for name, r in result["corr_return"].items()) + "."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.value_inputs",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True, help="a run directory or one checkpoints/<iteration>")
    parser.add_argument("--n-envs", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=13.3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="write value_inputs.json and value_inputs.md into this folder")
    args = parser.parse_args(argv)
    if args.n_envs < 4 or not args.seconds > 0:
        parser.error(f"--n-envs {args.n_envs} and --seconds {args.seconds}: need >= 4 envs (one in four is "
                     "held out) and > 0 s")
    if not Path(args.checkpoint).exists():
        parser.error(f"--checkpoint {args.checkpoint}: no such file or folder")
    started = time.perf_counter()
    result = measure(args.checkpoint, args.n_envs, args.seconds, args.seed)
    result["wall_s"] = time.perf_counter() - started
    text = markdown(result)
    print(text)
    if args.out:
        _common.write_report(args.out, "value_inputs", result, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
