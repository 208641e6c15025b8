"""Issue 12's evaluation of every kept checkpoint of a run: which point of its trajectory walks best.

    python -m benchmarks.trajectory RUN [--steps 100,200] [--n-envs 16] [--seconds 10] [--impl jax]
        [--out DIR]

A training curve can rise while the gait gets worse, and one checkpoint's gait can differ much from the
next's (results/NOTES.md, 2026-12-21), so a run keeps milestones (`--keep-every`) and this evaluates each
of them (all of RUN/checkpoints/, or `--steps`) with `mjx_gait.evaluate` (deterministic, alpha 1; one
compiled rollout serves every checkpoint) and scores it against issue 12's bar
(`results.baseline_criteria`). The best is the one that meets the most criteria, ties broken by the
smaller summed shortfall. `--out` writes trajectory.json and trajectory.md there.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from benchmarks import _common


def score(rows: list[dict]) -> tuple[int, float]:
    """(criteria met, summed shortfall) of `results.baseline_criteria` rows."""
    return sum(r["met"] for r in rows), float(sum(r["shortfall"] for r in rows))


def best(entries: list[dict]) -> dict:
    """The entry that meets the most criteria; among those, the smallest summed shortfall, then the
    earliest."""
    return min(entries, key=lambda e: (-e["met"], e["shortfall"], e["iteration"]))


def measure(run_dir, steps=None, n_envs: int = 16, seconds: float = 10.0, impl: str | None = None,
            seed: int = 0) -> dict:
    from mjx_gait import checkpoint, evaluate, results
    from mjx_gait.env import GaitEnv

    run_dir = Path(run_dir)
    kept = checkpoint._steps(run_dir / checkpoint.CHECKPOINTS)
    if not kept:
        raise ValueError(f"{run_dir}: no checkpoints in {run_dir / checkpoint.CHECKPOINTS}")
    missing = sorted(set(steps or ()) - set(kept))
    if missing:
        raise ValueError(f"--steps {','.join(map(str, missing))}: not kept in {run_dir}; kept: {kept}")
    entries, env = [], None
    for step in steps or kept:
        networks = checkpoint.restore_networks(run_dir / checkpoint.CHECKPOINTS / str(step))
        config = networks.run_config.env
        if impl:
            config = dataclasses.replace(config, impl=impl)
        if env is None:
            env = GaitEnv(config)
        elif config != env.config:
            raise ValueError(f"{run_dir}: checkpoint {step} has another env config than the first one")
        policy = checkpoint.policy_from_networks(networks, env)
        ev = evaluate.evaluate(policy, env, n_envs, seconds, seed=seed, source=f"{run_dir}@{step}")
        condition = ev.conditions[0]
        rows = results.baseline_criteria(condition.result, condition.fall_rate)
        met, shortfall = score(rows)
        entries.append(dict(iteration=step, env_steps=networks.metadata.get("env_steps"), met=met,
                            shortfall=shortfall, criteria=rows, compile_s=ev.timing.compile_s,
                            run_s=ev.timing.run_s))
    return dict(run=str(run_dir), n_envs=n_envs, seconds=seconds, impl=env.config.impl, seed=seed,
                entries=entries, best=best(entries)["iteration"])


def markdown(result: dict) -> str:
    from mjx_gait import results

    names = [c[0].replace("|", "\\|") for c in results.BASELINE_CRITERIA]  # a literal | in a table
    lines = [f"# Issue 12's criteria along {result['run']}", "",
             f"{result['n_envs']} envs x {result['seconds']:g} s per checkpoint, deterministic, impl="
             f"{result['impl']}, seed {result['seed']}; a value in *italics* misses its target. Best: "
             f"checkpoint {result['best']} (most criteria met, then the smallest summed shortfall).", "",
             "| iteration | env steps | met | shortfall | " + " | ".join(names) + " |",
             "| --- " * (4 + len(names)) + "|"]
    for e in result["entries"]:
        cells = []
        for row in e["criteria"]:
            text = f"{100 * row['value']:.1f} %" if row["criterion"] == "fall rate" else (
                f"{row['value']:.3f}" if row["criterion"].startswith("r ") else f"{row['value']:.2f}")
            cells.append(text if row["met"] else f"*{text}*")
        steps = e["env_steps"]
        lines.append(f"| {e['iteration']} | {'-' if steps is None else f'{steps / 1e6:.1f}M'} | {e['met']}/"
                     f"{len(names)} | {e['shortfall']:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _steps_arg(text: str) -> list[int]:
    try:
        steps = [int(s) for s in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected iterations like 100,200") from None
    if any(s < 0 for s in steps):
        raise argparse.ArgumentTypeError(f"{text!r}: iterations are >= 0")
    return steps


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.trajectory",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("run", help="a run directory (RUN/checkpoints/<iteration>/ ...)")
    parser.add_argument("--steps", type=_steps_arg, default=None, help="only these iterations, e.g. 100,200")
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--impl", choices=("jax", "warp"), default=None,
                        help="MJX implementation (default: the stored config's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="write trajectory.json and trajectory.md into this folder")
    args = parser.parse_args(argv)
    from mjx_gait import evaluate

    start = evaluate.DEFAULT_METRICS.steady_state_start
    if args.n_envs < 1 or not args.seconds > start:
        parser.error(f"--n-envs {args.n_envs} and --seconds {args.seconds}: need >= 1 env and more than the "
                     f"{start:g} s that the gait metrics leave out as the start")
    if not Path(args.run).is_dir():
        parser.error(f"{args.run}: no such folder")
    started = time.perf_counter()
    try:
        result = measure(args.run, args.steps, args.n_envs, args.seconds, args.impl, args.seed)
    except ValueError as err:
        parser.error(str(err))
    result["wall_s"] = time.perf_counter() - started
    text = markdown(result)
    print(text)
    if args.out:
        _common.write_report(args.out, "trajectory", evaluate._json_safe(result), text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
