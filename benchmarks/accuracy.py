"""float32 MJX against native MuJoCo (float64) on the gait model, per implementation.

One record per impl: the max |qpos| (rad or m) and |qvel| differences after each control step of random
excitations from a standing pose (`mjx_gait.validation.compare_to_native`), and the seconds it took
(compile included). A speed figure counts only where its impl keeps physics close to native.

  python -m benchmarks.accuracy --impls jax,warp --control-steps 3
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
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="append JSON lines here ('-': none)")
    return parser


def main(argv: Sequence[str] | None = None) -> list[dict]:
    args = build_parser().parse_args(argv)
    impls = [i.strip() for i in args.impls.split(",") if i.strip()]
    bad = sorted(set(impls) - {"jax", "warp"})
    if bad or args.control_steps < 1:
        raise SystemExit(f"--impls must name jax and/or warp (got {bad}); --control-steps >= 1")
    m = model_lib.build_model(exo=True)
    records = []
    for impl in impls:
        base = {"benchmark": "accuracy", "impl": impl, "control_steps": args.control_steps, "n_substeps": 40}
        start = time.perf_counter()
        try:
            result = validation.compare_to_native(m, n_control=args.control_steps, impl=impl, seed=args.seed)
            record = {**base, "status": "ok", **result, "seconds": time.perf_counter() - start}
        except Exception as exc:  # noqa: BLE001 - one impl failing must not lose the other's line
            record = {**base, **_common.failure(exc)}
        records.append(_common.emit(record, args.out))
    return records


if __name__ == "__main__":
    main()
