"""float32 MJX against native MuJoCo (float64) on the gait model, per implementation.

One record per impl (and per MJX solver iteration count of `--iterations`): the max |qpos| (rad or m)
and |qvel| differences after each control step of random excitations from a standing pose
(`mjx_gait.validation.compare_to_native`), and the seconds it took (compile included). Native MuJoCo runs
the model's default solver settings throughout, so fewer MJX iterations show what they cost against the
physics the project trusts. A speed figure counts only where its settings keep physics close to native.

  python -m benchmarks.accuracy --impls jax,warp --control-steps 3 --iterations 2,3,4
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

from benchmarks import _common
from mjx_gait import model as model_lib
from mjx_gait import validation


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.accuracy", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--impls", default="jax", help="comma-separated: jax, warp")
    parser.add_argument("--control-steps", type=int, default=3, help="control steps of 40 substeps each")
    parser.add_argument(
        "--iterations",
        default=None,
        help="comma-separated solver iteration counts of the MJX model (default: the model's, "
        f"{model_lib.ModelOptions().iterations}); native MuJoCo keeps the default",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="append JSON lines here ('-': none)")
    return parser


def main(argv: Sequence[str] | None = None) -> list[dict]:
    args = build_parser().parse_args(argv)
    impls = [i.strip() for i in args.impls.split(",") if i.strip()]
    bad = sorted(set(impls) - {"jax", "warp"})
    if bad or args.control_steps < 1:
        raise SystemExit(f"--impls must name jax and/or warp (got {bad}); --control-steps >= 1")
    default = model_lib.ModelOptions().iterations
    try:
        counts = [int(i) for i in args.iterations.split(",")] if args.iterations else [default]
    except ValueError:
        counts = [0]
    if any(k < 1 for k in counts):
        raise SystemExit(f"--iterations must be comma-separated integers >= 1, got {args.iterations!r}")
    native = model_lib.build_model(exo=True)
    records = []
    for iterations in counts:
        m = native if iterations == default else model_lib.build_model(exo=True, iterations=iterations)
        for impl in impls:
            base = {"benchmark": "accuracy", "impl": impl, "control_steps": args.control_steps,
                    "n_substeps": 40, "iterations": iterations, "native_iterations": default}  # fmt: skip
            start = time.perf_counter()
            try:
                result = validation.compare_to_native(
                    m, n_control=args.control_steps, impl=impl, seed=args.seed, native=native
                )
                record = {**base, "status": "ok", **result, "seconds": time.perf_counter() - start}
            except Exception as exc:  # noqa: BLE001 - one impl failing must not lose the other's line
                record = {**base, **_common.failure(exc)}
            records.append(_common.emit(record, args.out))
    return records


if __name__ == "__main__":
    main()
