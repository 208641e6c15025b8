"""Native MuJoCo, MJX physics and the wrapped env in one run, each MJX line with `ratio_to_native`.

`ratio_to_native` = MJX physics steps/s / native total physics steps/s (all processes), measured on the
same machine in the same run. One reset of the env (one compile) gives the start poses of all three.

  python -m benchmarks.all --batch-sizes 1,16                 # CPU
  python -m benchmarks.all --processes 16 --max-seconds 300   # GPU host (see gpu_run.sh)
"""

from __future__ import annotations

import argparse
import datetime
import math
from collections.abc import Sequence

from benchmarks import _common, env_step, native, physics


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.all", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--batch-sizes", default=None, help="MJX batch sizes of physics and env (see physics)"
    )
    parser.add_argument("--physics-batch-sizes", default=None, help="override --batch-sizes for physics")
    parser.add_argument("--env-batch-sizes", default=None, help="override --batch-sizes for env_step")
    parser.add_argument("--impl", choices=("jax", "warp"), default="jax")
    parser.add_argument("--modes", default="step,scan", help="physics modes")
    parser.add_argument("--variants", default="default", help="physics ModelOptions variants (see physics)")
    parser.add_argument("--steps", type=int, default=400, help="physics steps timed per configuration")
    parser.add_argument("--env-steps", type=int, default=10, help="control steps timed per env configuration")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1, help="timed blocks; the fastest is reported")
    parser.add_argument("--processes", type=int, default=None, help="native processes (default: all cores)")
    parser.add_argument("--native-steps", type=int, default=1000, help="control steps per native process")
    parser.add_argument("--native-method", choices=("mp", "rollout"), default="mp")
    parser.add_argument(
        "--max-seconds", type=float, default=math.inf, help="time budget of physics and of env_step, each"
    )
    parser.add_argument("--physics-max-seconds", type=float, default=None)
    parser.add_argument("--env-max-seconds", type=float, default=None)
    parser.add_argument("--max-call-seconds", type=float, default=math.inf)
    parser.add_argument("--num-starts", type=int, default=8)
    parser.add_argument("--skip", default="", help="comma-separated stages to leave out: native,physics,env")
    parser.add_argument("--out", default=None, help="append JSON lines here ('-': none)")
    parser.add_argument("--seed", type=int, default=0)
    return parser


def _namespace(module, **values) -> argparse.Namespace:
    """The module's own defaults, overridden by `values`."""
    args = module.build_parser().parse_args([])
    for key, value in values.items():
        setattr(args, key, value)
    return args


def run(args: argparse.Namespace) -> None:
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    _common.RUN_CONTEXT["suite"] = "all@" + datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    common = dict(
        impl=args.impl,
        out=args.out,
        seed=args.seed,
        num_starts=args.num_starts,
        warmup=args.warmup,
        repeats=args.repeats,
        max_call_seconds=args.max_call_seconds,
    )
    env_args = _namespace(
        env_step,
        **common,
        batch_sizes=args.env_batch_sizes or args.batch_sizes,
        steps=args.env_steps,
        max_seconds=args.env_max_seconds or args.max_seconds,
    )
    start = env_step.make_start(env_args)
    starts = _common.StartStates.from_data(start[2].pipeline_state)

    native_rate = None
    if "native" not in skip:
        nargs = _namespace(
            native,
            out=args.out,
            seed=args.seed,
            steps=args.native_steps,
            method=args.native_method,
            repeats=args.repeats,
        )
        if args.processes:
            nargs.processes = args.processes
        native_rate = native.run(nargs, starts=starts)["physics_steps_per_s"]
    if "physics" not in skip:
        pargs = _namespace(
            physics,
            **common,
            batch_sizes=args.physics_batch_sizes or args.batch_sizes,
            steps=args.steps,
            modes=args.modes,
            variants=args.variants,
            max_seconds=args.physics_max_seconds or args.max_seconds,
        )
        physics.run(pargs, starts=starts, native_steps_per_s=native_rate)
    if "env" not in skip:
        env_step.run(env_args, start=start, native_steps_per_s=native_rate)


def main(argv: Sequence[str] | None = None) -> None:
    run(build_parser().parse_args(argv))


if __name__ == "__main__":
    main()
