"""MJX physics throughput of the gait model (exo on, dt 1/1200): a vmapped `mjx.step`, and one control step.

Modes: "step" times one jitted `jax.vmap(mjx.step)`; "scan" times one jitted `lax.scan` of `n_substeps`
(40) of it with the control held, i.e. the physics of one 30 Hz control step. Envs start at reference
poses from `env.reset`; each call gets one of 4 pre-drawn uniform random excitations. `--variants` rebuilds
the model with other `ModelOptions` (solver iterations, cone, ...) to record their measured effect.

  python -m benchmarks.physics --batch-sizes 1,16 --steps 400
  python -m benchmarks.physics --modes scan --variants "default;iterations=1;cone=elliptic"
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from benchmarks import _common
from mjx_gait import env as env_lib
from mjx_gait import model as model_lib

MODES = ("step", "scan")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.physics", description=__doc__.splitlines()[0])
    _common.add_common_arguments(
        parser, steps=400, steps_help="physics steps timed per configuration (rounded up to whole calls)"
    )
    add_arguments(parser)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--modes", default="step,scan", help="comma-separated subset of: " + ",".join(MODES))
    parser.add_argument(
        "--variants",
        default="default",
        help="';'-separated ModelOptions overrides, each 'field=value,field=value' or 'default', "
        "e.g. 'default;iterations=1;ls_iterations=4;cone=elliptic;jacobian=sparse'",
    )
    parser.add_argument("--num-starts", type=int, default=8, help="distinct reset poses tiled over the batch")


def parse_variants(text: str) -> list[dict]:
    """'default;iterations=1,ls_iterations=4' -> [{}, {'iterations': 1, 'ls_iterations': 4}]."""
    fields = {f.name: f for f in dataclasses.fields(model_lib.ModelOptions)}
    defaults = model_lib.ModelOptions()
    variants = []
    for chunk in text.split(";"):
        chunk = chunk.strip()
        if not chunk or chunk == "default":
            variants.append({})
            continue
        variant = {}
        for item in chunk.split(","):
            name, _, value = item.partition("=")
            name = name.strip()
            allowed = sorted(fields)  # not the timestep: it is the env's sim_dt
            if name not in allowed:
                raise SystemExit(f"unknown or fixed model option {name!r}; allowed: {allowed}")
            kind, value = type(getattr(defaults, name)), value.strip()
            variant[name] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value)
        model_lib.ModelOptions(**variant)  # validates
        variants.append(variant)
    return variants


def make_physics_fn(sys, mode: str, n_substeps: int):
    """`fn(data [B], ctrl [B, nu]) -> data` for one physics step ("step") or one control step ("scan")."""
    step = jax.vmap(lambda d: mjx.step(sys, d))
    if mode == "step":
        return lambda d, ctrl: step(d.replace(ctrl=ctrl))

    def control_step(d, ctrl):
        d = d.replace(ctrl=ctrl)
        return jax.lax.scan(lambda d, _: (step(d), None), d, None, length=n_substeps)[0]

    return control_step


def run(
    args: argparse.Namespace,
    *,
    starts: _common.StartStates | None = None,
    native_steps_per_s: float | None = None,
) -> list[dict]:
    """Measure every (mode, batch size, variant); emits and returns one record each.

    At each (mode, batch size) every variant is compiled and warmed up first, then the variants are
    timed in round-robin blocks (`--repeats` rounds, fastest block reported), so a load change on a
    shared machine hits them alike.
    """
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not set(modes) <= set(MODES):
        raise SystemExit(f"--modes must be a subset of {MODES}, got {args.modes!r}")
    sizes = _common.batch_sizes(args.batch_sizes)
    budget = _common.Budget(args.max_seconds, args.max_call_seconds)
    envs = []
    for variant in parse_variants(args.variants):
        env = env_lib.make_env(exo=True, impl=args.impl, model=model_lib.ModelOptions(**variant))
        opts = dataclasses.asdict(env.config.model)
        base = {
            "benchmark": "physics",
            "impl": args.impl,
            "impl_effective": _common.impl_name(env.sys),
            "variant": variant or "default",
            "model_options": {k: v for k, v in opts.items() if k != "floor_size"},
            "timestep": env.config.sim_dt,
            "n_substeps": env.config.n_substeps,
        }
        envs.append((env, base))
    if starts is None:
        starts = _common.reset_states(envs[0][0], args.num_starts, args.seed)
    records = []
    for mode in modes:
        budget.new_series()
        for batch in sizes:
            stop = budget.reason_to_stop(batch)
            if stop:
                for _, base in envs:
                    skipped = {**base, "mode": mode, "batch_size": batch, "status": "skipped", "reason": stop}
                    records.append(_common.emit(skipped, args.out))
                break
            results, oom = _measure_variants(envs, starts, mode, batch, args)
            ok = [r for r in results if r["status"] == "ok"]
            if ok:
                budget.record(
                    batch,
                    sum(r["compile_s"] for r in ok),
                    sum(r["run_s"] for r in ok),
                    max(r["per_call_s"] for r in ok),
                )
            for record in results:
                if native_steps_per_s and record["status"] == "ok":
                    record["ratio_to_native"] = record["physics_steps_per_s"] / native_steps_per_s
                records.append(_common.emit(record, args.out))
            if oom:
                break
    return records


@dataclasses.dataclass
class _Run:
    """One variant's compiled physics function and its state between timed blocks."""

    record: dict
    call: object = None
    data: object = None
    blocks: list = dataclasses.field(default_factory=list)
    next_index: int = 0


def _measure_variants(envs, starts, mode: str, batch: int, args) -> tuple[list[dict], bool]:
    runs, oom = [], False
    for env, base in envs:
        run = _Run({**base, "mode": mode, "batch_size": batch})
        runs.append(run)
        if oom:
            run.record.update(status="skipped", reason="an earlier variant ran out of memory")
            continue
        try:
            _prepare(run, env, starts, mode, batch, args)
        except Exception as exc:  # OOM or a backend failure: record it, try no larger batch
            run.record.update(_common.failure(exc))
            oom = run.record["status"] == "oom"
    for _ in range(max(args.repeats, 1)):
        for run in runs:
            if run.call is None:
                continue
            t0 = time.perf_counter()
            try:
                run.data, seconds = _common.time_block(
                    run.call, run.data, start=run.next_index, steps=run.record["timed_calls"]
                )
            except Exception as exc:  # e.g. out of memory at run time rather than compile time
                run.record.update(_common.failure(exc))
                run.call = run.data = None
                oom = oom or run.record["status"] == "oom"
                continue
            run.next_index += run.record["timed_calls"]
            run.blocks.append(seconds)
            run.record["run_s"] += time.perf_counter() - t0
    for run in runs:
        if run.call is not None:
            _finish(run, batch)
    return [r.record for r in runs], oom


def _prepare(run: _Run, env, starts, mode: str, batch: int, args) -> None:
    """Compile, run once and warm up one variant."""
    n_sub = env.config.n_substeps
    per_call = 1 if mode == "step" else n_sub
    calls = max(1, math.ceil(args.steps / per_call))
    data = _common.batched_data(env, starts, batch)
    key = jax.random.key(args.seed + batch)
    ctrls = _common.random_controls(env.mj_model, key, 4, batch, data.ctrl.dtype)
    fn = jax.jit(make_physics_fn(env.sys, mode, n_sub), donate_argnums=0)
    compiled, compile_s = _common.compile_aot(fn, data, ctrls[0])
    call = lambda d, i: compiled(d, ctrls[i % len(ctrls)])  # noqa: E731
    t0 = time.perf_counter()
    data, timing = _common.run_timed(call, data, warmup=args.warmup, steps=0)
    run.call, run.data, run.next_index = call, data, 1 + args.warmup
    run.record.update(
        status="ok",
        dtype=str(data.qpos.dtype),
        steps_per_call=per_call,
        compile_s=round(compile_s, 3),
        run_s=time.perf_counter() - t0,
        first_call_s=timing["first_call_s"],
        warmup_calls=args.warmup,
        timed_calls=calls,
        sim_dt=env.config.sim_dt,
    )


def _finish(run: _Run, batch: int) -> None:
    r, data = run.record, run.data
    timed = min(run.blocks)
    rate = batch * r["steps_per_call"] * r["timed_calls"] / timed
    finite = np.asarray(jnp.isfinite(data.qpos).all(axis=-1) & jnp.isfinite(data.qvel).all(axis=-1))
    r.update(
        run_s=round(r["run_s"], 3),
        repeats=len(run.blocks),
        block_s=[round(b, 6) for b in run.blocks],
        timed_s=round(timed, 6),
        per_call_s=timed / r["timed_calls"],
        physics_steps_per_s=rate,
        physics_steps_per_s_per_env=rate / batch,
        realtime_factor_per_env=rate / batch * r.pop("sim_dt"),
        nonfinite_envs=int((~finite).sum()),
        # A variant that blows up (NaN) runs different arithmetic: its rate says nothing.
        valid=bool(finite.all()),
        final_mean_pelvis_height=float(np.nanmean(np.asarray(data.qpos[:, 2]))),
    )
    run.data = None  # free the device buffers before the next batch size


def main(argv: Sequence[str] | None = None) -> None:
    run(_common.finish(build_parser(), argv))


if __name__ == "__main__":
    main()
