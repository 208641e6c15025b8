"""`python -m mjx_gait.train --alphas A,B,... --seeds N`: train several conditions and seeds of one stage
in one program (`batched.make_batched_ppo`), writing one ordinary run directory per member.

Host code, as `train.train_stage` (whose run-directory checks, transfer and stop handling it reuses):
the member of alpha A and seed S goes to `OUTPUT/<stage>_<A>_seed<S>` (e.g. `weakness_0.75_seed1`)
with the `run_config.json`, `progress.csv` and compact checkpoints of the single run of that alpha and
seed. `evaluate --checkpoint` reads each, and the single-run CLI can resume one alone (`--alpha A
--seed S --resume --output-dir OUTPUT/<member>`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np
from brax.envs.base import Env
from tqdm import tqdm

from mjx_gait import _cli, batched, checkpoint, ppo, train
from mjx_gait import config as config_lib
from mjx_gait.config import RunConfig
from mjx_gait.train import RunError, StageResult, TrainingDiverged


def member_name(run: RunConfig) -> str:
    """The run directory name of one member: `<stage>_<alpha>_seed<seed>`."""
    return f"{train._stage_name(run.stage, run.env.alpha_value)}_seed{run.seed}"


def member_configs(run: RunConfig, alphas: Sequence[float], seeds: Sequence[int]) -> list[RunConfig]:
    """One config per member of `batched.member_grid(alphas, seeds)`: `run` at that alpha and seed; an
    `init_checkpoint` with `{seed}`/`{alpha}` is filled in (and pinned to its latest step) per member."""
    try:
        grid = batched.member_grid(alphas, seeds)
    except ValueError as exc:
        raise RunError(str(exc)) from exc
    runs = []
    for a, s in grid:
        source = run.init_checkpoint
        if source is not None and "{" in source:
            # One source per member (e.g. weakness_0.50_seed{seed}), pinned to its latest step now.
            directory, step = checkpoint.resolve_checkpoint(_cli.fill_init_path(source, a, s))
            source = str(directory / str(step))
        runs.append(dataclasses.replace(run, env=dataclasses.replace(run.env, alpha=a), seed=s,
                                        init_checkpoint=source))  # fmt: skip
    return runs


def _common_step(dirs: Sequence[Path]) -> int | None:
    """The latest checkpoint step that every member has; None where no member has one yet."""
    steps = [set(checkpoint._steps(d / checkpoint.CHECKPOINTS)) for d in dirs]
    if not any(steps):
        return None
    common = set.intersection(*steps)
    if not common:
        latest = {d.name: max(s) if s else None for d, s in zip(dirs, steps, strict=True)}
        raise RunError(
            f"cannot resume: the members have no checkpoint in common (latest: {latest}); resume with the "
            f"--alphas, --seed and --seeds of the run that wrote them, or --overwrite to start them again"
        )
    return max(common)


def train_members(
    run: RunConfig,
    alphas: Sequence[float],
    seeds: Sequence[int],
    output_dir: str | os.PathLike,
    *,
    resume: bool = False,
    overwrite: bool = False,
    env: Env | None = None,
    progress: bool = True,
    on_iteration: Callable[[int, dict], None] | None = None,
    log: Callable[[str], None] = train._say,
    max_minutes: float | None = None,
) -> list[StageResult]:
    """Train `run` at every alpha x seed in one program into `output_dir/<member_name>`; one
    `StageResult` per member, in `batched.member_grid` order (its `state` without the env state).

    As `train.train_stage` for each member: checkpoints every `run.checkpoint_every` iterations and at the
    end, CSV rows, `resume` (from the latest step all members have, see `_common_step`; a member's later
    steps, left by a kill during a save, are deleted and trained again) or `overwrite`, SIGINT/SIGTERM and
    `max_minutes` stops with a checkpoint, and a transfer from `run.init_checkpoint` into every member.
    `env` (default `train.build_env(run.env)` at alpha 1) has `strength_randomization`; one device only.
    `on_iteration(iteration, metrics [M])` is called after each iteration has been checkpointed.
    """
    started = time.perf_counter()
    if max_minutes is not None and not max_minutes > 0:
        raise RunError(f"max_minutes={max_minutes!r}; must be > 0")
    flat = member_configs(run, alphas, seeds)
    if run.checkpoint_env_state and run.env.impl == "warp":
        raise RunError(_cli.FULL_CHECKPOINTS_WARP)
    output_dir = Path(output_dir).expanduser().absolute()
    dirs = [output_dir / member_name(r) for r in flat]
    total = run.num_iterations
    for d, r in zip(dirs, flat, strict=True):
        train.check_run_dir(d, r, resume=resume, overwrite=overwrite)
    step = _common_step(dirs) if resume else None
    if step is not None and step >= total:
        log(f"{output_dir}: already finished ({len(flat)} members at {step}/{total} iterations)")
        finished = dict(state=None, last_metrics={}, iterations_run=0, env_steps_run=0)
        return [StageResult(d, **finished, init_s=0.0, compile_s=0.0, train_s=0.0) for d in dirs]

    t0 = time.perf_counter()
    if env is None:
        log(
            f"building the model and env (alphas {list(alphas)} as a batched parameter, exo {run.env.exo}, "
            f"impl {run.env.impl})"
        )
        env = train.build_env(dataclasses.replace(run.env, alpha=1.0))
    init_fn, update_fn = batched.make_batched_ppo(
        env, run.ppo, [r.env.alpha_value for r in flat], episode_length=run.env.episode_length
    )
    keys = batched.member_keys([(r.env.alpha_value, r.seed) for r in flat])
    if step is None:
        params = normalizer = None
        sources = [r.init_checkpoint for r in flat]
        per_member = len(set(sources)) > 1
        if per_member:
            transfers = [train._transfer(r, env, log) for r in flat]
            params = batched.stack_members([t[0] for t in transfers])
            normalizer = batched.stack_members([t[1] for t in transfers])
        elif run.init_checkpoint is not None:
            params, normalizer = train._transfer(flat[0], env, log)
        try:
            state = init_fn(keys, params=params, normalizer=normalizer, per_member=per_member)
        except ValueError as exc:  # shapes: another observation or action size, or other hidden sizes
            raise RunError(f"--init-checkpoint {run.init_checkpoint}: {exc}") from exc
    for d, r in zip(dirs, flat, strict=True):
        train.prepare_run_dir(d, r, resume=resume, overwrite=overwrite)
        for later in [
            s for s in checkpoint._steps(d / checkpoint.CHECKPOINTS) if step is not None and s > step
        ]:
            log(f"{d}: deleting checkpoint {later}, which not every member reached; it is trained again")
            shutil.rmtree(d / checkpoint.CHECKPOINTS / str(later))
    checkpointers = [checkpoint.Checkpointer(d, keep=run.keep_checkpoints, keep_every=run.keep_every)
                     for d in dirs]
    last_saved: list[Path | None] = [None] * len(flat)
    try:
        wall_before = 0.0
        if step is not None:
            template = batched.member_shapes(jax.eval_shape(init_fn, keys))
            restored = [c.restore(template, step) for c in checkpointers]
            wall_before = float(checkpointers[0].read_json("metadata", step).get("wall_time_s", 0.0))
            state = batched.stack_members(restored)
            if restored[0].env_state is None:
                # Compact checkpoints: fresh resets from keys that differ per resume point, as train_stage's.
                fresh = init_fn(jax.vmap(jax.random.fold_in, (0, None))(keys, step))
                recorded = [c.read_json("metadata", step).get("schedule") or {} for c in checkpointers]
                if any(set(r) != set(recorded[0]) for r in recorded):
                    raise RunError(
                        f"cannot resume iteration {step}: the members' checkpoints record different "
                        f"curriculum values (metadata `schedule`): "
                        + "; ".join(f"{d.name}: {sorted(r)}" for d, r in zip(dirs, recorded, strict=True))
                        + ". Every member of one batched run must come from the same env options."
                    )
                values = {k: [r[k] for r in recorded] for k in recorded[0]}
                state = state.replace(env_state=ppo.with_schedule(fresh.env_state, values))
                how = "compact checkpoints: every env restarts from a fresh reset (not bit-identical)"
            else:
                how = "full checkpoints: exact continuation"
            log(f"{output_dir}: resuming {len(flat)} members at iteration {step}/{total} ({how})")
        state = jax.block_until_ready(jax.device_put(checkpoint.strong_types(state), jax.devices()[0]))
        init_s = time.perf_counter() - t0

        t0 = time.perf_counter()
        log(
            f"compiling the training iteration ({len(alphas)} conditions x {len(seeds)} seeds x "
            f"{run.ppo.num_envs} envs x {run.ppo.unroll_length} steps)"
        )
        update = update_fn.lower(state).compile()
        compile_s = time.perf_counter() - t0
        log(f"{output_dir}: init {init_s:.1f} s, compiled the batched update_fn in {compile_s:.1f} s")

        iteration = first = int(np.asarray(state.iteration).flat[0])
        steps_per_iteration = run.ppo.env_steps_per_iteration
        logs = [checkpoint.ProgressLog(d / checkpoint.PROGRESS_CSV, from_iteration=iteration) for d in dirs]
        config_dicts = [config_lib.to_dict(r) for r in flat]
        bar = tqdm(
            total=total * steps_per_iteration * len(flat),
            initial=iteration * steps_per_iteration * len(flat),
            unit="step",
            unit_scale=True,
            dynamic_ncols=True,
            desc=f"{run.stage} x{len(flat)}",
            disable=not progress,
        )
        rows: list[dict] = [{} for _ in flat]

        def save(state, finished: bool) -> None:
            schedule = ppo.schedule_values(env, state.env_state, members=len(flat))
            host = jax.device_get(state if run.checkpoint_env_state else state.replace(env_state=None))
            metadata = {
                "num_iterations": total,
                "finished": finished,
                "versions": checkpoint.versions(),
                "wall_time_s": wall_before + time.perf_counter() - started,
            }
            for i, c in enumerate(checkpointers):
                one = batched.member(host, i)
                c.save(
                    one,
                    config_dicts[i],
                    {**metadata, "env_steps": int(one.env_steps),
                     "schedule": {k: v[i] for k, v in schedule.items()}},
                    env_state=run.checkpoint_env_state,
                )
                last_saved[i] = c.directory / str(int(one.iteration))

        def record(state, iteration: int, metrics: dict, elapsed: float) -> None:
            wall = wall_before + time.perf_counter() - started
            for i, progress_log in enumerate(logs):
                rows[i] = {k: float(v[i]) for k, v in metrics.items()}
                progress_log.write(
                    {
                        "iteration": iteration,
                        "env_steps": iteration * steps_per_iteration,
                        "wall_time_s": wall,
                        "steps_per_s": steps_per_iteration / elapsed,
                        **rows[i],
                    }
                )
            lengths = metrics["episode/length"][np.isfinite(metrics["episode/length"])]
            bar.set_postfix(
                reward=f"{np.mean(metrics['rollout/reward']):.4f}",
                ep_len=f"{np.mean(lengths):.1f}" if lengths.size else "-",
                refresh=False,
            )

        state, iteration, _, train_s, stopped = train.run_iterations(
            update,
            state,
            iteration=iteration,
            total=total,
            checkpoint_every=run.checkpoint_every,
            started=started,
            max_minutes=max_minutes,
            bar=bar,
            bar_steps=steps_per_iteration * len(flat),
            host_metrics=lambda m: {k: np.asarray(v, np.float64) for k, v in m.items()},
            check=lambda s, m, i: _check_finite(s, m, i, dirs, last_saved),
            record=record,
            save=save,
            on_iteration=on_iteration,
        )
    finally:
        for c in checkpointers:
            c.close()
    done = iteration - first
    members = state.replace(env_state=None)  # impl="warp" env state is not split by member
    results = [
        StageResult(
            d,
            state=batched.member(members, i),
            last_metrics=rows[i],
            iterations_run=done,
            env_steps_run=done * steps_per_iteration,
            init_s=init_s,
            compile_s=compile_s,
            train_s=train_s,
            stopped=stopped,
            checkpoint_path=last_saved[i],
        )
        for i, d in enumerate(dirs)
    ]
    rate = len(flat) * done * steps_per_iteration / train_s if train_s > 0 else math.nan
    rewards = ", ".join(
        f"{d.name} {r.get('rollout/reward', math.nan):.4f}" for d, r in zip(dirs, rows, strict=True)
    )
    log(
        f"{output_dir}: {done} iterations of {len(flat)} members in {train_s:.1f} s, {rate:.1f} env steps/s "
        f"in all; last rollout reward/step: {rewards}"
    )
    if stopped:
        log(
            f"stopped ({stopped}) at iteration {iteration}/{total}; checkpoints in {output_dir}/*/"
            f"{checkpoint.CHECKPOINTS}; continue with the same command plus --resume"
        )
    return results


def _check_finite(
    state: ppo.TrainState, metrics, iteration: int, dirs: Sequence[Path], last_saved: Sequence[Path | None]
) -> None:
    """`train._check_finite` for every member: stop before checkpointing an iteration where any member's
    losses or parameters are not finite (members share one program, so all stop)."""
    params = jax.device_get(state.params)
    bad = []
    for i, d in enumerate(dirs):
        losses = sorted(
            k
            for k, v in metrics.items()
            if (k.startswith("loss") or k == "grad_norm") and not math.isfinite(v[i])
        )
        params_ok = all(np.isfinite(x[i]).all() for x in jax.tree.leaves(params))
        if losses or not params_ok:
            bad.append(f"{d.name} ({', '.join(losses) if losses else 'the parameters'})")
    if bad:
        kept = (
            "the last good checkpoints are " + ", ".join(map(str, last_saved))
            if last_saved[0]
            else "no checkpoint was written"
        )
        raise TrainingDiverged(
            f"training diverged at iteration {iteration}: not finite in {'; '.join(bad)}; stopped without "
            f"saving it ({kept}); lower --ppo learning_rate or check the reference and env settings"
        )


def config_from_args(args) -> tuple[RunConfig, list[float], list[int]]:
    """The batched run's base config, its alphas and its seeds, from the parsed CLI arguments."""
    default_alpha, _ = train.STAGE_DEFAULTS[args.stage]
    alphas = args.alphas or [default_alpha if args.alpha is None else args.alpha]
    seeds = list(range(args.seed, args.seed + (args.seeds or 1)))
    exo = train.STAGE_DEFAULTS[args.stage][1] if args.exo is None else args.exo
    steps = args.steps if args.steps is not None else train.CLI_DEFAULT_STEPS.get(args.preset)
    run = train._make_run_config(
        args, train._ppo_config(args, steps), args.stage, alphas[0], exo, args.init_checkpoint
    )
    return run, alphas, seeds


def run_from_args(args) -> list[StageResult]:
    """The CLI's batched run (`--alphas` and/or `--seeds`), after `_cli.check_train_args`."""
    run, alphas, seeds = config_from_args(args)
    if run.init_checkpoint is not None and "{" not in run.init_checkpoint:
        # Pin the step now: the source run may go on and write newer checkpoints (a per-member
        # `{seed}`/`{alpha}` source is pinned per member, `member_configs`).
        directory, step = checkpoint.resolve_checkpoint(run.init_checkpoint)
        run = dataclasses.replace(run, init_checkpoint=str(directory / str(step)))
    output_dir = Path(args.output_dir or "runs")
    _cli.enable_compilation_cache()
    return train_members(
        run,
        alphas,
        seeds,
        output_dir,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        max_minutes=args.max_minutes,
    )
