"""Where a checkpoint's gait would end under tighter termination rules: the start of a curriculum.

    python -m benchmarks.termination --checkpoint results/baseline [--n-envs 8] [--seconds 10]
        [--any 1.2,1.0,0.85,0.7] [--rms 0.6,0.5,0.45,0.4] [--impl jax] [--stochastic] [--out DIR]

The checkpoint's deterministic policy (or, `--stochastic`, its actions sampled as in training) is rolled
out from fresh resets under its own env rules (an env stops counting where its own episode ends). At
every control step it records the absolute error of the 10 tracked leg joints against the reference. For
each tolerance of the per-joint rule (`termination=any`) and of the RMS rule it then gives the control
step at which each env would have ended, and the joint that ended it. A tolerance under which almost
every episode still ends late is a safe start for `--env max_joint_error_start`; one that ends them all
within a second would undo the balance a policy has learned. `--out DIR` writes termination.json and
termination.md there (termination_stochastic.* with `--stochastic`).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks import _common

RULES = ("any", "rms")


def first_exceedance(errors: np.ndarray, alive: np.ndarray, tolerance: float, rule: str) -> np.ndarray:
    """Per env, the number of control steps it survives under `rule` at `tolerance`.

    `errors` [T, B, J] absolute joint errors after each control step, `alive` [T, B] whether that step
    still belongs to the env's own episode. The result is the index of the first alive step whose error
    exceeds the tolerance (the episode would end on it, so its length is that index + 1, the same count
    `alive.sum(0)` gives when the own rules end it), or `alive.sum(0)` where none does."""
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0 rad, got {tolerance!r}")
    errors, alive = np.asarray(errors, float), np.asarray(alive, bool)
    if errors.ndim != 3 or alive.shape != errors.shape[:2]:
        raise ValueError(f"need errors [T, B, J] and alive [T, B], got {errors.shape} and {alive.shape}")
    measure = errors.max(-1) if rule == "any" else np.sqrt(np.mean(errors**2, -1))
    over = (measure > tolerance) & alive
    return np.where(over.any(0), over.argmax(0) + 1, alive.sum(0))


def culprits(errors: np.ndarray, alive: np.ndarray, tolerance: float, names) -> list[str | None]:
    """Per env, the joint that ends it first under the per-joint rule (None where none does)."""
    ended = first_exceedance(errors, alive, tolerance, "any")
    over = (np.asarray(errors).max(-1) > tolerance) & np.asarray(alive, bool)
    return [names[int(np.argmax(errors[n - 1, b]))] if over[:, b].any() else None
            for b, n in enumerate(ended)]


def policy_rollout(env, policy, params, normalizer, n_envs: int, n_steps: int, seed: int, stochastic: bool,
                   record, schedule=None, compiler_options=None):
    """`n_steps` control steps of `n_envs` envs from fresh resets under the env's own rules (no reset
    after an episode ends), actions from `policy` (`ppo.make_policy`) deterministic or sampled as in
    training; a curriculum's `schedule` (checkpoint metadata) sets the tolerance where training left it.
    Returns (host `record(batched state)` after each step, stacked [T, ...], `alive` [T, B]: whether that
    step still belongs to the env's own episode, the step that ends it included). `compiler_options`:
    XLA's, for the rollout's program (e.g. a quicker compile for a test)."""
    import jax
    import jax.numpy as jnp

    from mjx_gait import ppo

    # `stochastic` is traced, not baked in: both modes are one program, compiled once (CPU: ~1 min).
    def step(carry, key, stochastic):
        state, alive = carry
        mean = policy(params, normalizer, state.obs)
        sampled = policy(params, normalizer, state.obs, key, deterministic=False)
        state = jax.vmap(env.step)(state, jnp.where(stochastic, sampled, mean))
        return (state, alive * (1.0 - state.done)), (record(state), alive)

    @functools.partial(jax.jit, compiler_options=compiler_options)
    def run(key, stochastic):
        key_reset, key_noise = jax.random.split(key)
        with env.sized_for(n_envs):
            state = jax.vmap(env.reset)(jax.random.split(key_reset, n_envs))
        state = ppo.with_schedule(state, schedule or {})
        _, out = jax.lax.scan(lambda c, k: step(c, k, stochastic), (state, jnp.ones(n_envs)),
                              jax.random.split(key_noise, n_steps))
        return out

    recorded, alive = jax.device_get(run(jax.random.PRNGKey(seed), jnp.asarray(bool(stochastic))))
    return jax.tree.map(np.asarray, recorded), np.asarray(alive) > 0.5


def checkpoint_policy(checkpoint_path, impl: str = "jax", **env_overrides):
    """What a checkpoint's rollouts start from: (restored networks, its env config at `impl` with
    `env_overrides` (EnvConfig fields), the env, `ppo.make_policy`'s policy, the curriculum schedule where
    training left it)."""
    from mjx_gait import checkpoint, ppo
    from mjx_gait import env as env_lib

    net = checkpoint.restore_networks(checkpoint_path)
    config = dataclasses.replace(net.run_config.env, impl=env_lib.resolve_impl(impl), **env_overrides)
    env = env_lib.GaitEnv(config)
    return net, config, env, ppo.make_policy(env, net.run_config.ppo), net.metadata.get("schedule") or {}


def rollout_errors(checkpoint_path, n_envs: int = 8, seconds: float = 10.0, seed: int = 0,
                   impl: str = "jax", stochastic: bool = False, compiler_options=None) -> dict:
    """The checkpoint's rollout, deterministic or (`stochastic`) with the actors' own action noise, as in
    training: absolute joint errors [T, B, J], `alive` [T, B], the env's own `joint_error` metric
    [T, B] (its rule's measure), joint names and the env config."""
    import jax
    import jax.numpy as jnp

    net, config, env, policy, schedule = checkpoint_policy(checkpoint_path, impl)
    n_steps = max(1, round(seconds / config.ctrl_dt))
    if schedule.get("max_joint_error") is not None:
        # Only the reported own rule: the env reads its tolerance from the state's info (set below).
        config = dataclasses.replace(config, max_joint_error=float(schedule["max_joint_error"]))

    def record(state):
        return jnp.abs(jax.vmap(env.joint_errors)(state.pipeline_state)), state.metrics["joint_error"]

    (errors, own), alive = policy_rollout(env, policy, net.params, net.normalizer, n_envs, n_steps, seed,
                                          stochastic, record, schedule, compiler_options)
    return {"errors": errors, "alive": alive, "joint_error": own,
            "names": tuple(env.reference.joint_names), "config": config}


def summarize(rollout: dict, any_tolerances, rms_tolerances) -> dict:
    errors, alive, names = rollout["errors"], rollout["alive"], rollout["names"]
    config = rollout["config"]
    own = alive.sum(0)
    joints = {}
    for j, name in enumerate(names):
        values = errors[:, :, j][alive]
        joints[name] = {"mean": float(values.mean()), "p95": float(np.percentile(values, 95)),
                        "max": float(values.max())}
    rows = []
    for rule, tolerances in (("any", any_tolerances), ("rms", rms_tolerances)):
        for tolerance in tolerances:
            lengths = first_exceedance(errors, alive, tolerance, rule)
            row = {"rule": rule, "tolerance": float(tolerance), "lengths": lengths.tolist(),
                   "mean_length": float(lengths.mean()), "ended_early": float(np.mean(lengths < own))}
            if rule == "any":
                row["joints"] = culprits(errors, alive, tolerance, names)
            rows.append(row)
    return {"own_rule": {"termination": config.termination, "max_joint_error": config.max_joint_error,
                         "max_pelvis_lag": config.max_pelvis_lag, "lengths": own.tolist()},
            "ctrl_dt": config.ctrl_dt, "joints": joints, "rules": rows}


def markdown(summary: dict, source: str) -> str:
    own = summary["own_rule"]
    dt = summary["ctrl_dt"]
    lines = [f"# Termination margins of {source}", "",
             f"Own rules: termination={own['termination']}, max_joint_error={own['max_joint_error']}, "
             f"max_pelvis_lag={own['max_pelvis_lag']}; episode lengths {own['lengths']} control steps.", "",
             "| joint | mean abs error (rad) | p95 | max |", "| --- | --- | --- | --- |"]
    lines += [f"| {n} | {v['mean']:.3f} | {v['p95']:.3f} | {v['max']:.3f} |"
              for n, v in summary["joints"].items()]
    lines += ["", "| rule | tolerance (rad) | mean episode (control steps) | (s) | ended earlier than own "
              "rules | joints that end them |", "| --- | --- | --- | --- | --- | --- |"]
    for row in summary["rules"]:
        joints = ""
        if row["rule"] == "any":
            named = [j for j in row["joints"] if j]
            joints = ", ".join(f"{j} x{named.count(j)}" for j in sorted(set(named)))
        lines.append(f"| {row['rule']} | {row['tolerance']:.2f} | {row['mean_length']:.1f} | "
                     f"{row['mean_length'] * dt:.2f} | {100 * row['ended_early']:.0f} % | {joints} |")
    return "\n".join(lines) + "\n"


def _floats(text: str, flag: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"{flag} {text!r}: expected comma-separated tolerances in rad, e.g. 1.0,0.85") \
            from None
    bad = [v for v in values if not v > 0]
    if bad:
        raise SystemExit(f"{flag} {text!r}: tolerances must be > 0 rad, got {bad}")
    return values


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.termination",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True, help="a run directory or one checkpoints/<iteration>")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--impl", default="jax", choices=("jax", "warp", "auto"))
    parser.add_argument("--stochastic", action="store_true",
                        help="sample the actions with the actors' own noise, as training does")
    parser.add_argument("--any", default="1.2,1.0,0.85,0.7,0.6", help="per-joint tolerances (rad)")
    parser.add_argument("--rms", default="0.6,0.55,0.5,0.45,0.4", help="RMS tolerances (rad)")
    parser.add_argument("--out", help="write termination.json and termination.md into this folder")
    args = parser.parse_args(argv)
    if args.n_envs < 1 or not args.seconds > 0:
        parser.error(f"--n-envs {args.n_envs} and --seconds {args.seconds}: need >= 1 env and > 0 s")
    any_tol, rms_tol = _floats(args.any, "--any"), _floats(args.rms, "--rms")
    if not Path(args.checkpoint).exists():
        parser.error(f"--checkpoint {args.checkpoint}: no such file or folder")
    started = time.perf_counter()
    rollout = rollout_errors(args.checkpoint, args.n_envs, args.seconds, args.seed, args.impl,
                             args.stochastic)
    summary = summarize(rollout, any_tol, rms_tol)
    summary.update(checkpoint=str(args.checkpoint), n_envs=args.n_envs, seconds=args.seconds, seed=args.seed,
                   impl=rollout["config"].impl, stochastic=args.stochastic,
                   wall_s=time.perf_counter() - started)
    text = markdown(summary, args.checkpoint + (" (stochastic actions)" if args.stochastic else ""))
    print(text)
    if args.out:
        stem = "termination_stochastic" if args.stochastic else "termination"
        _common.write_report(args.out, stem, summary, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
