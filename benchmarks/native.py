"""Baseline: native MuJoCo (the C engine) stepping the same model, one process per CPU core.

This is what a user would otherwise run (e.g. SB3 with SubprocVecEnv, as MyoAssist does): each process
holds one `mujoco.MjData`, draws a uniform random excitation, holds it for n_substeps (40) with
`mujoco.mj_step(m, d, nstep=40)` (gymnasium's MujocoEnv frame-skip call), and resets to a reference pose
when the pelvis drops below the env's termination height. Processes start together (a barrier) and
report their own steps and seconds. `--method rollout` instead runs `mujoco.rollout` threads on
open-loop controls (no resets), as a cross-check of the C-threaded path.

  python -m benchmarks.native --processes 2 --steps 200
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
import os
import time
from collections.abc import Sequence

import mujoco
import numpy as np

from benchmarks import _common
from mjx_gait import model as model_lib

N_SUBSTEPS = 40
MIN_PELVIS_HEIGHT = 0.65  # EnvConfig.min_pelvis_height


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.native", description=__doc__.splitlines()[0])
    parser.add_argument("--processes", type=int, default=os.cpu_count(), help="worker processes (or threads)")
    parser.add_argument("--steps", type=int, default=1000, help="control steps per process (x40)")
    parser.add_argument("--max-seconds", type=float, default=10.0, help="stop each process after this long")
    parser.add_argument("--method", choices=("mp", "rollout"), default="mp")
    parser.add_argument("--num-starts", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=1, help="measure this many times, keep the fastest")
    parser.add_argument("--out", default=None, help="append JSON lines here ('-': none)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-sizes", default=None, help=argparse.SUPPRESS)  # accepted for symmetry
    parser.add_argument("--impl", default="jax", help=argparse.SUPPRESS)
    return parser


def _set_start(m: mujoco.MjModel, d: mujoco.MjData, starts: _common.StartStates, i: int) -> None:
    i %= starts.size
    mujoco.mj_resetData(m, d)
    d.qpos[:] = starts.qpos[i]
    d.qvel[:] = starts.qvel[i]
    d.act[:] = starts.act[i]
    d.time = float(starts.time[i])
    mujoco.mj_forward(m, d)


def _worker(
    rank: int,
    options: dict,
    starts: _common.StartStates,
    steps: int,
    max_seconds: float,
    seed: int,
    barrier,
    results,
) -> None:
    m = model_lib.build_model(exo=True, **options)
    d = mujoco.MjData(m)
    rng = np.random.default_rng([seed, rank])
    lo, hi = m.actuator_ctrlrange.T.copy()
    _set_start(m, d, starts, rank)
    mujoco.mj_step(m, d, nstep=N_SUBSTEPS)  # touch every code path once before the clock starts
    _set_start(m, d, starts, rank)
    barrier.wait()
    t0 = time.perf_counter()
    done = resets = 0
    while done < steps and time.perf_counter() - t0 < max_seconds:
        d.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(m, d, nstep=N_SUBSTEPS)
        done += 1
        if d.qpos[2] < MIN_PELVIS_HEIGHT or not np.isfinite(d.qpos).all():
            resets += 1
            _set_start(m, d, starts, rank + resets)
    elapsed = time.perf_counter() - t0
    results.put(
        {
            "rank": rank,
            "control_steps": done,
            "seconds": elapsed,
            "resets": resets,
            "warnings": int(sum(w.number for w in d.warning)),
        }
    )


def _run_processes(args, options: dict, starts: _common.StartStates) -> list[dict]:
    ctx = mp.get_context("spawn")  # the parent may hold JAX's threads; never fork them
    barrier, results = ctx.Barrier(args.processes), ctx.Queue()
    procs = [
        ctx.Process(
            target=_worker,
            args=(r, options, starts, args.steps, args.max_seconds, args.seed, barrier, results),
        )
        for r in range(args.processes)
    ]
    for p in procs:
        p.start()
    out = [results.get(timeout=300 + args.max_seconds) for _ in procs]
    for p in procs:
        p.join()
    return sorted(out, key=lambda r: r["rank"])


def _run_rollout(args, options: dict, starts: _common.StartStates) -> list[dict]:
    from mujoco import rollout

    m = model_lib.build_model(exo=True, **options)
    datas = [mujoco.MjData(m) for _ in range(args.processes)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros((args.processes, mujoco.mj_stateSize(m, spec)))
    for i, d in enumerate(datas):
        _set_start(m, d, starts, i)
        mujoco.mj_getState(m, d, state[i], spec)
    rng = np.random.default_rng(args.seed)
    lo, hi = m.actuator_ctrlrange.T
    chunk = 25  # control steps per rollout call: bounds the [B, T, nstate] output
    done, seconds = 0, 0.0
    with rollout.Rollout(nthread=args.processes) as pool:
        while done < args.steps and seconds < args.max_seconds:
            n = min(chunk, args.steps - done)
            ctrl = np.repeat(rng.uniform(lo, hi, (args.processes, n, m.nu)), N_SUBSTEPS, axis=1)
            t0 = time.perf_counter()
            states, _ = pool.rollout([m] * args.processes, datas, state, ctrl)
            seconds += time.perf_counter() - t0
            state = states[:, -1]
            done += n
    return [
        {"rank": i, "control_steps": done, "seconds": seconds, "resets": 0} for i in range(args.processes)
    ]


def run(
    args: argparse.Namespace, *, starts: _common.StartStates | None = None, options: dict | None = None
) -> dict:
    """Measure and emit one record; its `physics_steps_per_s` is the total over processes."""
    options = options or {}
    if starts is None:
        from mjx_gait import env as env_lib

        starts = _common.reset_states(env_lib.make_env(exo=True), args.num_starts, args.seed)
    t0 = time.perf_counter()
    rounds = []  # on a shared machine, repeat and keep the least disturbed round
    for _ in range(max(args.repeats, 1)):
        workers = (_run_rollout if args.method == "rollout" else _run_processes)(args, options, starts)
        rates = np.array([w["control_steps"] * N_SUBSTEPS / w["seconds"] for w in workers])
        rounds.append((rates.sum(), workers))
    wall = time.perf_counter() - t0
    _, workers = max(rounds, key=lambda r: r[0])
    control = np.array([w["control_steps"] for w in workers])
    steps = control * N_SUBSTEPS
    secs = np.array([w["seconds"] for w in workers])
    per_process = steps / secs
    timestep = options.get("timestep", model_lib.DEFAULT_TIMESTEP)
    opts = model_lib.ModelOptions(**{k: v for k, v in options.items() if k != "timestep"})
    record = {
        "benchmark": "native",
        "status": "ok",
        "method": args.method,
        "processes": args.processes,
        "batch_size": args.processes,
        "dtype": "float64",
        "n_substeps": N_SUBSTEPS,
        "timestep": timestep,
        "model_options": {k: v for k, v in dataclasses.asdict(opts).items() if k != "floor_size"},
        "compile_s": 0.0,
        "wall_s_including_startup": round(wall, 3),
        "control_steps_per_process": control.tolist(),
        "seconds_per_process": secs.round(4).tolist(),
        "repeats": len(rounds),
        "round_physics_steps_per_s": [round(float(r[0]), 1) for r in rounds],
        "resets": int(sum(w["resets"] for w in workers)),
        "mujoco_warnings": int(sum(w.get("warnings", 0) for w in workers)),
        # Processes run concurrently, so their rates add up.
        "physics_steps_per_s": float(per_process.sum()),
        "physics_steps_per_s_per_process": float(per_process.mean()),
        "physics_steps_per_s_per_core": float(per_process.sum() / min(args.processes, os.cpu_count() or 1)),
        "control_steps_per_s": float(per_process.sum() / N_SUBSTEPS),
    }
    return _common.emit(record, args.out)


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.processes < 1 or args.steps < 1:
        raise SystemExit("--processes and --steps must be >= 1")
    run(args)


if __name__ == "__main__":
    main()
