"""`python -m mjx_gait.train`: train one stage of the study, or the whole study, with checkpoints and logs.

References: paper Method (stage 1: healthy baseline; stage 2: fine-tune to alpha 0.75/0.5/0.25; joint
human+exo training at alpha 0.5 from the alpha-0.5 policy); Brax `brax/training/agents/ppo/train.py`
(host loop: compiled iteration, then log and checkpoint); MuJoCo Playground `learning/train_jax_ppo.py`
(one CLI for every stage, `--load_checkpoint_path` for transfer).

Host code only: the device work is `ppo.make_ppo`'s jitted `update_fn` (or, over several devices,
`distributed.make_data_parallel_ppo`'s), compiled once per stage.
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
    # `python -m mjx_gait.train`: check the arguments before the slow imports below (jax, brax), then run
    # the imported module mjx_gait.train, not this copy of it.
    from mjx_gait._cli import train_main

    sys.exit(train_main())

import argparse
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import jax
import numpy as np
from brax.envs.base import Env
from tqdm import tqdm

from mjx_gait import _cli, checkpoint, distributed, networks, ppo, reference
from mjx_gait import config as config_lib
from mjx_gait.config import EXO_ALPHA, STUDY_WEAKNESS_ALPHAS, RunConfig
from mjx_gait.env import EnvConfig, GaitEnv, resolve_impl

STAGE_DEFAULTS: dict[str, tuple[float, bool]] = {
    "baseline": (1.0, False),
    "weakness": (EXO_ALPHA, False),
    "exo": (EXO_ALPHA, True),
}
"""(alpha, exo) of each stage when --alpha / --exo are not given."""
CLI_DEFAULT_STEPS = _cli.CLI_DEFAULT_STEPS
STUDY_FILE = "study.json"

# Fields that decide what a transferred network computes: they must be equal in the source checkpoint.
TRANSFER_PPO_FIELDS = (
    "network.activation",
    "network.squash_mean",
    "policy_obs_key",
    "value_obs_key",
    "normalize_observations",
    "obs_clip",
    "network.critic_hidden_sizes",
)


class RunError(ValueError):
    """A run that cannot start as asked (output directory, resume, transfer); the message says why."""


class TrainingDiverged(RuntimeError):
    """The loss or the parameters went non-finite; the last good checkpoint is kept."""


EXIT_TIME_BUDGET = _cli.EXIT_TIME_BUDGET


def build_env(env_config: EnvConfig) -> Env:
    """The env a run trains on. Tests replace this function with a cheap env of the same contract."""
    return GaitEnv(env_config)


def _say(message: str) -> None:
    print(message, flush=True)


@dataclasses.dataclass(frozen=True)
class StageResult:
    """What `train_stage` did."""

    run_dir: Path
    state: ppo.TrainState | None
    """The final state; None where the stage had already finished."""
    last_metrics: dict
    iterations_run: int
    env_steps_run: int
    init_s: float
    """Building and compiling the env reset and network init, or restoring the checkpoint."""
    compile_s: float
    """Compiling `update_fn` (once per stage)."""
    train_s: float
    """The iterations run now, without compilation."""
    stopped: str | None = None
    """Why the run ended before its last iteration: "SIGINT", "SIGTERM" or "time budget"; None if it
    reached the end (or had already)."""
    checkpoint_path: Path | None = None
    """The last checkpoint written."""

    @property
    def env_steps_per_s(self) -> float:
        return self.env_steps_run / self.train_s if self.train_s > 0 else math.nan


def prepare_run_dir(run_dir: Path, run: RunConfig, *, resume: bool, overwrite: bool) -> bool:
    """Check that `run` may write into `run_dir`, write its config there; True if it resumes a run.

    A directory that holds another run is refused unless `resume` (same config, see
    `config.resume_differences`) or `overwrite` (deleted first). A non-empty directory that holds no
    run is always refused, so a typo can never delete unrelated files. A resumed run's
    `run_config.json` is left as it is (the checkpoints carry their own config).
    """
    occupied = check_run_dir(run_dir, run, resume=resume, overwrite=overwrite)
    if occupied and overwrite:
        shutil.rmtree(run_dir)
        occupied = False
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        if not occupied or not (run_dir / checkpoint.RUN_CONFIG).is_file():
            checkpoint.write_run_config(run_dir, run)
    except OSError as exc:
        raise RunError(f"cannot write to output directory {str(run_dir)!r}: {exc.strerror or exc}") from exc
    return occupied


def check_run_dir(run_dir: Path, run: RunConfig, *, resume: bool, overwrite: bool) -> bool:
    """Raise RunError unless `run` may write into `run_dir` (see `prepare_run_dir`); writes nothing.
    True if `run_dir` holds a run already."""
    if resume and overwrite:
        raise RunError("--resume and --overwrite exclude each other: continue the run, or replace it")
    if run_dir.exists() and not run_dir.is_dir():
        raise RunError(f"output directory {str(run_dir)!r} is a file")
    occupied = run_dir.is_dir() and any(run_dir.iterdir())
    if occupied and not checkpoint.is_run_dir(run_dir):
        raise RunError(
            f"output directory {str(run_dir)!r} is not empty and holds no mjx_gait run; refusing to write "
            f"there: choose a new or empty directory"
        )
    if occupied and not overwrite:
        stored = checkpoint.read_run_config(run_dir)
        if not resume:
            raise RunError(
                f"output directory {str(run_dir)!r} already holds a run ({_describe(run_dir, stored)}); pass "
                f"--resume to continue it, --overwrite to replace it, or choose another --output-dir"
            )
        if stored is not None:
            differences = config_lib.resume_differences(stored, run)
            if differences:
                raise RunError(
                    f"cannot resume {str(run_dir)!r}: it holds a run with another config; differing fields: "
                    + "; ".join(differences)
                )
    return occupied


def _describe(run_dir: Path, stored: Mapping | None) -> str:
    stage = (stored or {}).get("stage", "?")
    metadata = checkpoint.latest_metadata(run_dir)
    if metadata is None:
        return f"stage {stage}, no checkpoint yet"
    return f"stage {stage}, iteration {metadata.get('iteration')}/{metadata.get('num_iterations')}"


def _advance_bar(bar, steps: int, last: bool) -> None:
    if last:  # close() draws the final line; update() would draw it too
        bar.n += steps
    else:
        bar.update(steps)


def _stop_reason(requests, max_minutes: float | None, started: float, slowest_s: float) -> str | None:
    """The signal received, "time budget" when the next iteration (and its save) might not end inside
    `max_minutes` from `started`, else None."""
    if requests.received is not None:
        return requests.received
    if max_minutes is not None and max_minutes * 60.0 - (time.perf_counter() - started) < 1.5 * slowest_s:
        return "time budget"
    return None


class _StopRequests:
    """SIGINT/SIGTERM handlers that only record the signal: the loop finishes its iteration, writes a
    checkpoint and returns. (A KeyboardInterrupt raised inside MJX-Warp's FFI callback crashes the
    process in `free()` and loses everything since the last checkpoint.) A second signal of the same
    kind falls back to the previous handler, so a stuck run can still be killed."""

    SIGNALS = ("SIGINT", "SIGTERM")

    def __init__(self):
        self.received: str | None = None
        self._previous: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for name in self.SIGNALS:
                signum = getattr(signal, name)
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.received is not None:  # second signal: restore and re-deliver
            previous = self._previous.get(signum, signal.SIG_DFL)
            signal.signal(signum, previous)
            signal.raise_signal(signum)
            return
        self.received = signal.Signals(signum).name
        print(f"\n{self.received}: stopping after this iteration and writing a checkpoint (send it again "
              f"to stop now, without one)", file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        return False


def train_stage(
    run: RunConfig,
    run_dir: str | os.PathLike,
    *,
    resume: bool = False,
    overwrite: bool = False,
    env: Env | None = None,
    progress: bool = True,
    on_iteration: Callable[[int, dict], None] | None = None,
    log: Callable[[str], None] = _say,
    max_minutes: float | None = None,
    devices: int | str = 1,
) -> StageResult:
    """Train `run` into `run_dir`: checkpoints every `run.checkpoint_every` iterations and at the end,
    one CSV row per iteration, a tqdm bar. With `resume`, continue from the latest checkpoint there (a
    full checkpoint continues exactly; a compact one restarts the envs from fresh resets), or start if
    there is none yet.

    SIGINT and SIGTERM, and `max_minutes` of wall time (the next iteration would not end inside it),
    end the run after the current iteration with a checkpoint; `StageResult.stopped` says why.
    `env` defaults to `build_env(run.env)`. `on_iteration(iteration, metrics)` is called after each
    iteration has been logged and checkpointed (tests use it to simulate a kill).

    `devices` (a positive int, or "all" local devices) splits the envs over that many devices
    (`distributed.make_data_parallel_ppo`). Checkpoints are the same as one device's, so a run may
    resume on another count.
    """
    run_dir = Path(run_dir).expanduser().absolute()
    started = time.perf_counter()
    if max_minutes is not None and not max_minutes > 0:
        raise RunError(f"max_minutes={max_minutes!r}; must be > 0")
    n_devices = _device_count(devices, run.ppo)
    total = run.num_iterations
    check_run_dir(run_dir, run, resume=resume, overwrite=overwrite)
    resuming = resume and checkpoint.is_run_dir(run_dir)
    metadata = checkpoint.latest_metadata(run_dir) if resuming else None
    if metadata is not None and metadata.get("iteration", 0) >= total:
        log(f"{run_dir}: already finished ({metadata['iteration']}/{total} iterations)")
        return StageResult(
            run_dir,
            state=None,
            last_metrics={},
            iterations_run=0,
            env_steps_run=0,
            init_s=0.0,
            compile_s=0.0,
            train_s=0.0,
        )

    t0 = time.perf_counter()
    if env is None:
        log(f"building the model and env (alpha {run.env.alpha_value}, exo {run.env.exo}, "
            f"impl {run.env.impl})")
        env = build_env(run.env)
    # The time limit is the env config's; passed on for an env without a config (tests' toy env).
    episode_length = run.env.episode_length
    if n_devices > 1:
        mesh = distributed.make_mesh(n_devices)
        init_fn, update_fn = distributed.make_data_parallel_ppo(
            env, run.ppo, n_devices, episode_length=episode_length
        )
        log(f"data parallel: {run.ppo.num_envs // n_devices} envs on each of {n_devices} "
            f"{jax.default_backend()} devices")
    else:
        init_fn, update_fn = ppo.make_ppo(env, run.ppo, episode_length=episode_length)
    if metadata is None:
        # Inputs (transfer source included) are checked before anything is written.
        state = _initial_state(run, env, init_fn, log)
    prepare_run_dir(run_dir, run, resume=resume, overwrite=overwrite)
    checkpointer = checkpoint.Checkpointer(run_dir, keep=run.keep_checkpoints, keep_every=run.keep_every)
    try:
        if metadata is not None:
            key = jax.random.PRNGKey(run.seed)
            state = checkpointer.restore(jax.eval_shape(init_fn, key))
            if state.env_state is None:
                # A compact checkpoint: fresh resets, drawn from a key that differs per resume point.
                fresh = init_fn(jax.random.fold_in(key, int(state.iteration)))
                state = state.replace(env_state=ppo.with_schedule(fresh.env_state, metadata.get("schedule")))
                how = "compact checkpoint: every env restarts from a fresh reset (not bit-identical)"
            else:
                how = "full checkpoint: exact continuation"
            log(f"{run_dir}: resuming at iteration {int(state.iteration)}/{total} ({how})")
        wall_before = 0.0 if metadata is None else float(metadata.get("wall_time_s", 0.0))
        # Strongly typed and committed to the device (or the mesh), as a restored state is: a fresh and a
        # resumed run then lower to the same program (and a resume finds it in the compilation cache).
        state = checkpoint.strong_types(state)
        if n_devices > 1:
            state = distributed.shard_state(state, mesh)
        else:
            state = jax.device_put(state, jax.devices()[0])
        state = jax.block_until_ready(state)
        init_s = time.perf_counter() - t0

        t0 = time.perf_counter()
        cache = jax.config.jax_compilation_cache_dir
        log(f"compiling the training iteration ({run.ppo.num_envs} envs x {run.ppo.unroll_length} steps)"
            + (f"; compilation cache {cache}" if cache else "; no compilation cache"))
        update = update_fn.lower(state).compile()
        compile_s = time.perf_counter() - t0
        log(f"{run_dir}: init {init_s:.1f} s, compiled update_fn in {compile_s:.1f} s")

        iteration = int(state.iteration)
        first = iteration
        steps_per_iteration = run.ppo.env_steps_per_iteration
        progress_log = checkpoint.ProgressLog(run_dir / checkpoint.PROGRESS_CSV, from_iteration=iteration)
        config_dict = config_lib.to_dict(run)
        bar = tqdm(
            total=total * steps_per_iteration,
            initial=int(state.env_steps),
            unit="step",
            unit_scale=True,
            dynamic_ncols=True,
            desc=run.stage,
            disable=not progress,
        )
        last_saved: Path | None = None

        def save(state, finished: bool) -> None:
            nonlocal last_saved
            checkpointer.save(
                state,
                config_dict,
                {
                    "env_steps": int(state.env_steps),
                    "num_iterations": total,
                    "finished": finished,
                    "wall_time_s": wall_before + time.perf_counter() - started,
                    "versions": checkpoint.versions(),
                    "schedule": ppo.schedule_values(env, state.env_state),
                },
                env_state=run.checkpoint_env_state,
            )
            last_saved = checkpointer.directory / str(int(state.iteration))

        def record(state, iteration: int, metrics: dict, elapsed: float) -> None:
            progress_log.write(
                {
                    "iteration": iteration,
                    "env_steps": int(state.env_steps),
                    "wall_time_s": wall_before + time.perf_counter() - started,
                    "steps_per_s": steps_per_iteration / elapsed,
                    **metrics,
                }
            )
            bar.set_postfix(
                reward=f"{metrics['rollout/reward']:.4f}",
                ep_return=f"{metrics['episode/return']:.3f}",
                ep_len=f"{metrics['episode/length']:.1f}",
                refresh=False,
            )

        state, iteration, metrics, train_s, stopped = run_iterations(
            update,
            state,
            iteration=iteration,
            total=total,
            checkpoint_every=run.checkpoint_every,
            started=started,
            max_minutes=max_minutes,
            bar=bar,
            bar_steps=steps_per_iteration,
            host_metrics=lambda m: {k: float(v) for k, v in m.items()},
            check=lambda s, m, i: _check_finite(s, m, i, last_saved),
            record=record,
            save=save,
            on_iteration=on_iteration,
        )
    finally:
        checkpointer.close()
    result = StageResult(
        run_dir,
        state=state,
        last_metrics=metrics,
        iterations_run=iteration - first,
        env_steps_run=(iteration - first) * steps_per_iteration,
        init_s=init_s,
        compile_s=compile_s,
        train_s=train_s,
        stopped=stopped,
        checkpoint_path=last_saved,
    )
    log(
        f"{run_dir}: {result.iterations_run} iterations ({result.env_steps_run} env steps) "
        f"in {train_s:.1f} s, {result.env_steps_per_s:.1f} env steps/s; last rollout reward/step "
        f"{metrics.get('rollout/reward', math.nan):.4f}, "
        f"episode length {metrics.get('episode/length', math.nan):.1f}"
    )
    if stopped:
        where = last_saved or checkpointer.directory
        log(f"stopped ({stopped}) at iteration {iteration}/{total}; checkpoint {where}; continue with the "
            f"same command plus --resume")
    return result


def run_iterations(
    update: Callable,
    state,
    *,
    iteration: int,
    total: int,
    checkpoint_every: int,
    started: float,
    max_minutes: float | None,
    bar,
    bar_steps: int,
    host_metrics: Callable[[dict], dict],
    check: Callable[[object, dict, int], None],
    record: Callable[[object, int, dict, float], None],
    save: Callable[[object, bool], None],
    on_iteration: Callable[[int, dict], None] | None,
):
    """The iteration loop of single (`train_stage`) and batched (`train_batched`) training: from
    `iteration` to `total`, `update` once per iteration, `check(new_state, metrics, iteration)` before
    the state is kept (it raises to stop without saving), `record` (CSV rows, bar postfix), `save(state,
    finished)` every `checkpoint_every` iterations, at the end and at a stop (SIGINT/SIGTERM or the
    `max_minutes` budget from `started`). Closes `bar`. Returns (state, iteration, last host metrics,
    seconds in `update`, the stop reason or None)."""
    metrics: dict = {}
    train_s, stopped, slowest = 0.0, None, 0.0  # slowest: an iteration plus its save, for the budget
    first = True
    with _StopRequests() as requests:
        try:
            while iteration < total:
                if requests.received is not None:  # e.g. during compilation
                    stopped = requests.received
                    break
                t0 = time.perf_counter()
                new_state, metrics = update(state)
                metrics = host_metrics(jax.device_get(metrics))
                check(new_state, metrics, iteration + 1)
                state = new_state
                elapsed = time.perf_counter() - t0
                train_s += elapsed
                iteration += 1
                record(state, iteration, metrics, elapsed)
                _advance_bar(bar, bar_steps, last=iteration >= total)
                stopped = _stop_reason(requests, max_minutes, started, max(slowest, elapsed))
                save_s = 0.0
                if iteration % checkpoint_every == 0 or iteration == total or stopped:
                    t_save = time.perf_counter()
                    save(state, iteration == total)
                    save_s = time.perf_counter() - t_save
                # The first iteration compiles (100 s under warp): counting it would end a run minutes
                # early. Its own check above still used it, as nothing else was known then.
                slowest = max(slowest, save_s if first else elapsed + save_s)
                first = False
                if on_iteration is not None:
                    on_iteration(iteration, metrics)
                if stopped:
                    break
        finally:
            bar.close()
    return state, iteration, metrics, train_s, stopped


def _device_count(devices: int | str, config: ppo.PPOConfig) -> int:
    """How many devices `devices` (a positive int or "all") means here; RunError unless they are
    available and each gets an equal share of the envs and of every minibatch."""
    available = jax.local_device_count()
    if devices == "all":
        n_devices, named = available, f"all ({available})"
    elif isinstance(devices, int | np.integer) and not isinstance(devices, bool) and devices > 0:
        n_devices, named = int(devices), str(devices)
    else:
        raise RunError(f"--devices {devices!r}: must be a positive integer or 'all'")
    # Checked before the device count, so the message names the config whatever the machine.
    for name, flag in (("num_envs", "--num-envs"), ("minibatch_size", "--ppo minibatch_size")):
        value = getattr(config, name)
        if value % n_devices:
            raise RunError(
                f"--devices {named}: ppo.{name}={value} is not divisible by {n_devices}; each device needs "
                f"an equal share: choose {flag} a multiple of {n_devices}, or another --devices"
            )
    if n_devices > available:
        raise RunError(
            f"--devices {named}: only {available} {jax.default_backend()} device(s) available here "
            f"({', '.join(str(d) for d in jax.local_devices())})"
        )
    return n_devices


def _check_finite(state: ppo.TrainState, metrics: Mapping[str, float], iteration: int,
                  last_saved: Path | None) -> None:
    """Refuse to continue (or checkpoint) from an iteration whose losses or parameters are not finite."""
    bad = sorted(k for k, v in metrics.items()
                 if (k.startswith("loss") or k == "grad_norm") and not math.isfinite(v))
    params = jax.tree.leaves(jax.device_get(state.params))
    params_ok = all(bool(np.isfinite(np.asarray(x)).all()) for x in params)
    if bad or not params_ok:
        what = ", ".join(bad) if bad else "the parameters"
        kept = f"the last good checkpoint is {last_saved}" if last_saved else "no checkpoint was written"
        raise TrainingDiverged(
            f"training diverged at iteration {iteration}: {what} not finite; stopped without saving it "
            f"({kept}); lower --ppo learning_rate or check the reference and env settings"
        )


def _initial_state(run: RunConfig, env: Env, init_fn: Callable, log: Callable[[str], None]) -> ppo.TrainState:
    """Fresh networks, or those of `run.init_checkpoint` (a fresh exo actor where the source has none)."""
    key = jax.random.PRNGKey(run.seed)
    if run.init_checkpoint is None:
        return init_fn(key)
    params, normalizer = _transfer(run, env, log)
    try:
        return init_fn(key, params=params, normalizer=normalizer)
    except ValueError as exc:  # shapes: another observation or action size, or other hidden sizes
        raise RunError(f"--init-checkpoint {run.init_checkpoint}: {exc}") from exc


def _transfer(run: RunConfig, env: Env, log: Callable[[str], None]):
    """Params (the networks the checkpoint and this run share) and normalizer of `run.init_checkpoint`."""
    source = checkpoint.restore_networks(run.init_checkpoint)
    names = set(ppo.agent_layout(env)) | {networks.CRITIC}
    shared = sorted(set(source.params) & names)
    actors = run.ppo.network.actor_hidden_sizes
    checked = [
        *(f"ppo.{f}" for f in TRANSFER_PPO_FIELDS),
        *(f"ppo.network.actor_hidden_sizes.{a}" for a in shared if a in actors),
    ]
    requested, source_config = config_lib.to_dict(run), config_lib.to_dict(source.run_config)
    fields = {name: _get_dotted(requested, name) for name in checked}
    stored = {name: _get_dotted(source_config, name) for name in checked}
    differences = config_lib.config_differences(stored, fields)
    if differences:
        raise RunError(
            f"--init-checkpoint {run.init_checkpoint}: its networks were built differently; differing "
            f"fields: " + "; ".join(d.replace("requested", "this run") for d in differences)
        )
    if source.metadata.get("finished") is False:
        log(f"note: {source.path} is not the end of its run (iteration {source.metadata.get('iteration')})")
    fresh = sorted(names - set(source.params))
    unused = sorted(set(source.params) - names)
    normalizer, released = ppo.release_constant_features(source.normalizer)
    params = {name: source.params[name] for name in shared}
    widened = ""
    if hasattr(env, "observation_layout"):
        # Another critic_obs or observe_heading: inputs mapped by name, new ones with zero weights.
        obs_keys = {name: run.ppo.policy_obs_key for name in shared if name != networks.CRITIC}
        obs_keys[networks.CRITIC] = run.ppo.value_obs_key
        try:
            params, normalizer, added = ppo.widen_inputs(
                params, normalizer, env.observation_layout(source.run_config.env), env.observation_layout(),
                obs_keys)
        except ValueError as exc:
            raise RunError(f"--init-checkpoint {run.init_checkpoint}: {exc}") from exc
        widened = "".join(f"; new {key} inputs with zero weights (the networks compute what they did): "
                          f"{', '.join(names)}" for key, names in sorted(added.items()))
    log(
        f"transfer from {source.path}: {', '.join(shared)} and the observation normalizer copied"
        + (f"; newly initialized: {', '.join(fresh)}" if fresh else "")
        + (f"; not used here: {', '.join(unused)}" if unused else "")
        + "; features constant in the source passed through unscaled: "
        + ", ".join(f"{key} {n}" for key, n in sorted(released.items()))
        + widened
    )
    return params, normalizer


def _get_dotted(tree: Mapping, name: str):
    for part in name.split("."):
        if not isinstance(tree, Mapping) or part not in tree:
            return None
        tree = tree[part]
    return config_lib._as_tuples(tree)


def study_plan(output_dir: Path, make_run: Callable[..., RunConfig]) -> list[tuple[str, RunConfig]]:
    """The paper's five runs in order, as (subfolder, config); each stage starts from its source's
    final checkpoint. `make_run(stage, alpha, exo, init_checkpoint)` builds one config."""
    baseline = output_dir / "baseline"
    plan = [("baseline", make_run("baseline", 1.0, False, None))]
    for alpha in STUDY_WEAKNESS_ALPHAS:
        plan.append((_stage_name("weakness", alpha), make_run("weakness", alpha, False, str(baseline))))
    source = output_dir / _stage_name("weakness", EXO_ALPHA)
    plan.append((_stage_name("exo", EXO_ALPHA), make_run("exo", EXO_ALPHA, True, str(source))))
    return plan


def _stage_name(stage: str, alpha) -> str:
    if stage == "baseline":
        return "baseline"
    return f"{stage}_{alpha:.2f}" if isinstance(alpha, float | int) else f"{stage}_custom"


def run_study(
    output_dir: str | os.PathLike,
    plan: Sequence[tuple[str, RunConfig]],
    *,
    overwrite: bool = False,
    progress: bool = True,
    env_factory: Callable[[EnvConfig], Env] | None = None,
    log: Callable[[str], None] = _say,
    max_minutes: float | None = None,
    devices: int | str = 1,
) -> list[StageResult]:
    """Run every stage of `plan` into its subfolder, in order. Finished stages are skipped and an
    interrupted one resumes, so re-running the same command continues the study. A stage stopped by a
    signal or the time budget (`max_minutes` for the whole study) ends the study there. `devices`: as
    `train_stage`'s, for every stage."""
    output_dir = Path(output_dir).expanduser().absolute()
    names = {name for name, _ in plan} | {STUDY_FILE}
    if output_dir.exists() and not output_dir.is_dir():
        raise RunError(f"output directory {str(output_dir)!r} is a file")
    if output_dir.is_dir() and any(output_dir.iterdir()):
        foreign = sorted(p.name for p in output_dir.iterdir() if p.name not in names)
        if foreign:
            raise RunError(
                f"output directory {str(output_dir)!r} holds {foreign[:5]}, which are not stages of a study; "
                f"choose a new or empty directory"
            )
        if overwrite:
            shutil.rmtree(output_dir)
    for name, run in plan:
        _device_count(devices, run.ppo)  # before anything is written
        stage_dir = output_dir / name
        stored = checkpoint.read_run_config(stage_dir) if checkpoint.is_run_dir(stage_dir) else None
        differences = [] if stored is None else config_lib.resume_differences(stored, run)
        if differences:
            raise RunError(
                f"{str(output_dir)!r} holds a study with another config; stage {name} differs in: "
                + "; ".join(differences)
                + " (use --overwrite to replace it, or another --output-dir)"
            )
    output_dir.mkdir(parents=True, exist_ok=True)
    study = {name: config_lib.to_dict(run) for name, run in plan}
    (output_dir / STUDY_FILE).write_text(json.dumps({"stages": study}, indent=2) + "\n")
    results = []
    started = time.perf_counter()
    for name, run in plan:
        log(f"study stage {name}: {run.stage}, alpha {run.env.alpha_value}, exo {run.env.exo}")
        env = None if env_factory is None else env_factory(run.env)
        left = None if max_minutes is None else max_minutes - (time.perf_counter() - started) / 60.0
        if left is not None and left <= 0:
            results.append(dataclasses.replace(results[-1], stopped="time budget"))
            break
        results.append(
            train_stage(run, output_dir / name, resume=True, env=env, progress=progress, log=log,
                        max_minutes=left, devices=devices)
        )
        if results[-1].stopped:
            break
    return results


build_parser = _cli.train_parser


def _apply_overrides(base: dict, overrides: Sequence[tuple[str, object]], flag: str) -> dict:
    """`base` with each (dotted name, value) of `flag` (--ppo, --env) set; RunError for a field it lacks."""
    out = json.loads(json.dumps(base))
    section = flag.lstrip("-")  # the RunConfig field that `flag` sets
    for name, value in overrides:
        tree, parts = out, name.split(".")
        for i, part in enumerate(parts):
            if not isinstance(tree, dict) or part not in tree:
                moved = config_lib.MOVED_FIELDS.get(f"{section}.{name}")
                if moved is not None:
                    where, _, field = moved.partition(".")
                    raise RunError(
                        f"{flag} {name}: that field is now {moved}; set it with --{where} {field}=VALUE"
                    )
                where = ".".join(parts[:i]) or "the config"
                known = sorted(tree) if isinstance(tree, dict) else []
                raise RunError(f"{flag} {name}: no field {part!r} in {where}; fields: {known}")
            if i == len(parts) - 1:
                tree[part] = value
            else:
                tree = tree[part]
    return out


def _ppo_config(args, steps: int | None) -> ppo.PPOConfig:
    preset = ppo.PRESETS[args.preset]
    if args.num_envs is not None:
        preset = preset.with_num_envs(args.num_envs)
    if steps is not None:
        preset = dataclasses.replace(preset, num_timesteps=steps)
    base = config_lib.to_dict(preset)
    try:
        return config_lib.from_dict(ppo.PPOConfig, _apply_overrides(base, args.ppo, "--ppo"))
    except (TypeError, ValueError) as exc:
        raise RunError(f"invalid PPO config: {exc}") from exc


def _make_run_config(args, ppo_config, stage, alpha, exo, init_checkpoint) -> RunConfig:
    episode_length = args.episode_length
    if episode_length is None:
        episode_length = config_lib.PRESET_EPISODE_LENGTHS[args.preset]
    try:
        env_config = EnvConfig(
            exo=exo, alpha=alpha, impl=resolve_impl(args.impl), episode_length=episode_length
        )
        env_dict = _apply_overrides(config_lib.to_dict(env_config), args.env, "--env")
        env_config = config_lib.from_dict(EnvConfig, env_dict)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, RunError):
            raise
        raise RunError(f"invalid env config: {exc}") from exc
    if args.episode_length is not None and env_config.episode_length != args.episode_length:
        raise RunError(
            f"--episode-length {args.episode_length} and --env episode_length={env_config.episode_length} "
            f"differ; give one of them"
        )
    if env_config.reference is not None:
        try:  # a bad file fails here, not after the model compiles
            reference.load_reference(env_config.reference)
        except (OSError, ValueError) as exc:
            raise RunError(f"--env reference={env_config.reference}: {exc}") from exc
    try:
        return RunConfig(
            stage=stage,
            env=env_config,
            ppo=ppo_config,
            seed=args.seed,
            init_checkpoint=init_checkpoint,
            checkpoint_every=args.checkpoint_every,
            keep_checkpoints=args.keep_checkpoints,
            keep_every=args.keep_every,
            checkpoint_env_state=args.full_checkpoints,
        )
    except ValueError as exc:
        raise RunError(str(exc)) from exc


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m mjx_gait.train` (`--help`); bad arguments exit with status 2."""
    return _cli.train_main(argv)


def run_parsed(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """Run arguments that `_cli.check_train_args` has passed; errors go to `parser.error` (exit 2)."""
    try:
        results = _run(args)
    except (RunError, checkpoint.CheckpointError) as exc:
        parser.error(str(exc))
    except TrainingDiverged as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted; continue with the same command plus --resume", file=sys.stderr)
        return 130
    stopped = results[-1].stopped if results else None
    if stopped == "time budget":
        return EXIT_TIME_BUDGET
    if stopped is not None:
        return 128 + getattr(signal, stopped)
    return 0


def _study_from_args(args) -> tuple[Path, list[tuple[str, RunConfig]]]:
    """--study's output folder and plan (`study_plan`) from the parsed arguments."""
    steps = args.steps if args.steps is not None else CLI_DEFAULT_STEPS.get(args.preset)
    main_ppo = _ppo_config(args, steps)
    transfer_ppo = main_ppo if args.transfer_steps is None else _ppo_config(args, args.transfer_steps)
    if transfer_ppo.mirror_coef > 0:
        # The mirror loss is for the healthy baseline only (`RunConfig`); the transfers drop it.
        _say(f"--ppo mirror_coef={transfer_ppo.mirror_coef:g} applies to the baseline stage only")
        transfer_ppo = dataclasses.replace(transfer_ppo, mirror_coef=0.0)
    output_dir = Path(args.output_dir or "runs/study")

    def make_run(stage, alpha, exo, init_checkpoint):
        ppo_config = main_ppo if stage == "baseline" else transfer_ppo
        return _make_run_config(args, ppo_config, stage, alpha, exo, init_checkpoint)

    plan = study_plan(output_dir.expanduser().absolute(), make_run)
    return output_dir, plan


def _run(args) -> list[StageResult]:
    progress = not args.no_progress
    if args.study:
        output_dir, plan = _study_from_args(args)
        _cli.enable_compilation_cache()
        return run_study(output_dir, plan, overwrite=args.overwrite, progress=progress,
                         max_minutes=args.max_minutes, devices=args.devices)
    if args.alphas is not None or args.seeds is not None:
        from mjx_gait import train_batched  # imports this module

        return train_batched.run_from_args(args)
    default_alpha, default_exo = STAGE_DEFAULTS[args.stage]
    alpha = default_alpha if args.alpha is None else args.alpha
    exo = default_exo if args.exo is None else args.exo
    steps = args.steps if args.steps is not None else CLI_DEFAULT_STEPS.get(args.preset)
    run = _make_run_config(args, _ppo_config(args, steps), args.stage, alpha, exo, args.init_checkpoint)
    if run.init_checkpoint is not None:
        # Pin the step now: the source run may go on and write newer checkpoints.
        directory, step = checkpoint.resolve_checkpoint(run.init_checkpoint)
        run = dataclasses.replace(run, init_checkpoint=str(directory / str(step)))
    output_dir = Path(args.output_dir or Path("runs") / _stage_name(args.stage, run.env.alpha_value))
    if args.resume and _is_empty(output_dir):
        _say(f"{output_dir}: --resume found no run there; starting a new run")
    _cli.enable_compilation_cache()
    return [
        train_stage(run, output_dir, resume=args.resume, overwrite=args.overwrite, progress=progress,
                    max_minutes=args.max_minutes, devices=args.devices)
    ]


def _is_empty(directory: Path) -> bool:
    """No such folder, or an empty one (a folder with other files is refused by `prepare_run_dir`)."""
    return not directory.exists() or (directory.is_dir() and not any(directory.iterdir()))
