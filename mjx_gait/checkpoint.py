"""Checkpoints, run directories and the per-iteration CSV log of training runs (host code).

References: orbax-checkpoint `CheckpointManager` (atomic saves: each step is written to a temporary
folder and renamed when complete; the last few kept); Brax `brax/training/checkpoint.py` (config saved
next to the params); MuJoCo Playground's `--load_checkpoint_path` (a run directory or one step).

A run directory:

    RUN/
      run_config.json      RunConfig as JSON, written when the run starts
      progress.csv         one row per iteration: env steps, wall time, every metric
      checkpoints/<iteration>/
        params/            {"human": ..., ["exo": ...,] "critic": ...}
        opt_state/         Adam state over all params
        normalizer/        running mean/std of the policy and critic observations
        env_state/         only in a full checkpoint: the batched, wrapped env state (mjx.Data of
                           every env, episode counters)
        loop/              {"rng", "iteration", "env_steps"}
        config/            RunConfig as JSON (the one the state was trained with)
        metadata/          iteration, env_steps, num_iterations, finished, wall_time_s, versions,
                           env_state (bool), checksums (sha256 of every stored array item)

Compact checkpoints (the default) leave the env state out: a 4096-env GPU run's env state is about
240 MB, its networks, Adam state and normalizer well under 1 MB. Resuming from one restarts every env
from a fresh reset, so the run continues its counters, networks and curve but not the exact trajectory.
A full checkpoint (`RunConfig.checkpoint_env_state`) keeps the env state: a resumed run then continues
the exact trajectory, bit-identical to an uninterrupted one (on the same device and build).

Every restore recomputes the checksums of the items it reads and refuses a checkpoint whose bytes
changed since it was written.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import functools
import hashlib
import json
import logging
import math
import os
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from brax.envs.base import Env
from brax.training.acme import running_statistics
from brax.training.types import UInt64

from mjx_gait import config as config_lib
from mjx_gait import ppo

CHECKPOINTS = "checkpoints"
RUN_CONFIG = "run_config.json"
PROGRESS_CSV = "progress.csv"
LOG_COLUMNS = ("iteration", "env_steps", "wall_time_s", "steps_per_s")
"""The first CSV columns; the metrics of `update_fn` follow, sorted by name."""


class _QuietReadOnly(logging.Filter):
    # orbax warns on every read-only CheckpointManager, the right kind for reading another run: that it
    # turns off options of writing ("CheckpointManagerOptions.read_only=True, setting ...") and that the
    # directory "is read only".
    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not (message.startswith("CheckpointManagerOptions.read_only") or "is read only" in message)


def _quiet_read_only_warnings() -> None:
    """Drop orbax's read-only warnings from the absl logger (idempotent). Every CheckpointManager of this
    module is made after it (`_manager`), so importing the module leaves logging alone."""
    absl_logger = logging.getLogger("absl")
    if not any(isinstance(f, _QuietReadOnly) for f in absl_logger.filters):
        absl_logger.addFilter(_QuietReadOnly())


class CheckpointError(ValueError):
    """A checkpoint or run directory that cannot be used as asked; the message says why."""


def is_run_dir(path: str | os.PathLike) -> bool:
    path = Path(path)
    return (path / RUN_CONFIG).is_file() or (path / CHECKPOINTS).is_dir()


def _manager(directory: Path, keep: int | None = None, read_only: bool = False,
             keep_every: int | None = None) -> ocp.CheckpointManager:
    _quiet_read_only_warnings()
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep,
        keep_period=keep_every,
        create=not read_only,
        read_only=read_only,
        # Synchronous: the state is small next to an iteration, and a save is complete when save() returns.
        enable_async_checkpointing=False,
        # A save interrupted by a kill leaves a temporary folder; it is never a step, and is removed.
        cleanup_tmp_directories=not read_only,
    )
    return ocp.CheckpointManager(directory, options=options)


class Checkpointer:
    """Saves and restores `ppo.TrainState`s plus their config in `RUN/checkpoints/<iteration>`."""

    def __init__(self, run_dir: str | os.PathLike, keep: int = 3, keep_every: int | None = None):
        """Keeps the `keep` latest steps and, with `keep_every`, every step that is a multiple of it."""
        self.directory = Path(run_dir).absolute() / CHECKPOINTS
        self._manager = _manager(self.directory, keep=keep, keep_every=keep_every)

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        return sorted(self._manager.all_steps())

    def save(
        self,
        state: ppo.TrainState,
        config: Mapping[str, Any],
        metadata: Mapping[str, Any],
        *,
        env_state: bool = False,
    ) -> int:
        """Write `state` at step `state.iteration`, atomically; returns the step. With `env_state`, a
        full checkpoint (exact resume); else a compact one without the env state."""
        step = int(state.iteration)
        trees = _state_items(state, env_state=env_state)
        trees = jax.device_get(trees)
        items = {name: ocp.args.StandardSave(tree) for name, tree in trees.items()}
        items["config"] = ocp.args.JsonSave(dict(config))
        items["metadata"] = ocp.args.JsonSave(
            {
                **metadata,
                "iteration": step,
                "saved_at": _now(),
                "env_state": env_state,
                "learning_rate": np.asarray(state.learning_rate).tolist(),  # a float, or one per group
                "checksums": {name: checksum(tree) for name, tree in trees.items()},
            }
        )
        self._manager.save(step, args=ocp.args.Composite(**items), force=True)
        self._manager.wait_until_finished()
        return step

    def restore(self, template: ppo.TrainState, step: int | None = None) -> ppo.TrainState:
        """The state at `step` (default: the latest), restored into `template`'s structure and dtypes.

        From a compact checkpoint the returned state's `env_state` is None: the caller resets the envs.
        """
        step = self.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(f"no checkpoint in {self.directory}")
        where = str(self.directory / str(step))
        metadata = read_json_item(self.directory, step, "metadata")
        full = bool(metadata.get("env_state", True))  # checkpoints before compact ones were all full
        abstract = {name: _abstract(tree) for name, tree in _state_items(template, env_state=full).items()}
        try:
            restored = self._manager.restore(
                step, args=ocp.args.Composite(**{k: ocp.args.StandardRestore(v) for k, v in abstract.items()})
            )
        except Exception as exc:  # orbax raises many kinds; the user needs the path and the reason
            raise _unreadable(where, exc, metadata, "into this run's state") from exc
        verify_checksums(restored, metadata, where)
        env_state = _unpack(restored["env_state"], template.env_state) if full else None
        loop = restored["loop"]
        learning_rate = metadata.get("learning_rate")
        if learning_rate is None:  # saved before the KL-adapted rate was: the run's configured rate
            learning_rate = read_json_item(self.directory, step, "config").get("ppo", {}).get("learning_rate")
            if learning_rate is not None:
                learning_rate = np.full(jnp.shape(template.learning_rate), learning_rate).tolist()
        if learning_rate is None:
            raise CheckpointError(f"{where}: no learning rate in its metadata or its config's ppo section")
        return ppo.TrainState(
            params=restored["params"],
            opt_state=restored["opt_state"],
            normalizer=restored["normalizer"],
            env_state=env_state,
            rng=loop["rng"],
            iteration=loop["iteration"],
            env_steps=loop["env_steps"],
            learning_rate=_rate_like(learning_rate, template.learning_rate, where),
        )

    def read_json(self, item: str, step: int | None = None) -> dict:
        return read_json_item(self.directory, self.latest_step() if step is None else step, item)

    def close(self) -> None:
        self._manager.close()


def _state_items(state: ppo.TrainState, env_state: bool) -> dict[str, Any]:
    items = {
        "params": state.params,
        "opt_state": state.opt_state,
        "normalizer": state.normalizer,
        "loop": {"rng": state.rng, "iteration": state.iteration, "env_steps": state.env_steps},
    }
    if env_state:
        items["env_state"] = _pack(state.env_state)
    return items


def checksum(tree) -> str:
    """sha256 over every leaf's path, dtype, shape and bytes, in sorted path order.

    Computed from what was saved and from what was restored, so it is independent of how orbax lays
    out files and compresses them; a dict and the dataclass it was saved from hash the same (leaves are
    keyed by their last names along the path).
    """
    digest = hashlib.sha256()
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    for path, leaf in sorted(((_path_name(p), x) for p, x in leaves), key=lambda item: item[0]):
        array = np.ascontiguousarray(np.asarray(leaf))
        digest.update(f"{path}|{array.dtype.str}|{array.shape}|".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def _path_name(path) -> str:
    parts = []
    for key in path:
        for attr in ("key", "name", "idx"):
            if hasattr(key, attr):
                parts.append(str(getattr(key, attr)))
                break
        else:
            parts.append(str(key))
    return "/".join(parts)


def _rate_like(stored, template, where: str) -> jax.Array:
    """The stored learning rate(s) in the template's shape: one shared rate, or one per parameter group
    (`PPOConfig.kl_per_agent`)."""
    rate = jnp.asarray(stored, jnp.float32)
    if rate.shape != jnp.shape(template):
        raise CheckpointError(
            f"{where}: its learning rate {stored!r} has shape {rate.shape}, this run's "
            f"{jnp.shape(template)}: it was saved with another ppo.kl_per_agent or another set of actors"
        )
    return rate


def _unreadable(where: str, exc: Exception, metadata: Mapping, what: str = "") -> CheckpointError:
    """The error for a checkpoint orbax cannot read. One that carries checksums was written in this
    format, so a failure to read it means a damaged (truncated or changed) file, not another version."""
    detail = f"{type(exc).__name__}: {exc}"
    if "checksums" in metadata:
        return CheckpointError(f"checkpoint {where!r} is damaged (a stored file is truncated or changed; "
                               f"restore an intact copy): {detail}")
    return CheckpointError(f"could not restore {where!r}{' ' + what if what else ''} (damaged, or written by "
                           f"another version of mjx_gait, MuJoCo or brax?): {detail}")


def verify_checksums(restored: Mapping[str, Any], metadata: Mapping[str, Any], where: str) -> None:
    """Raise CheckpointError unless every restored item hashes to the checksum saved with it.

    Checkpoints written before checksums existed carry none and pass unchecked."""
    stored = metadata.get("checksums")
    if stored is None:
        return
    if not isinstance(stored, Mapping):
        raise CheckpointError(f"checkpoint {where!r} is damaged: its metadata holds no valid checksums")
    for name, tree in restored.items():
        if name in ("config", "metadata"):
            continue
        if name not in stored:
            raise CheckpointError(f"checkpoint {where!r} is damaged: no checksum for item {name!r}")
        if checksum(tree) != stored[name]:
            raise CheckpointError(
                f"checkpoint {where!r} is damaged: item {name!r} does not match the checksum written with "
                f"it (changed on disk since it was saved); restore an intact copy or train from an earlier "
                f"checkpoint"
            )


def _pack(tree) -> dict[str, Any]:
    """The non-empty leaves of `tree` as {"leaf_<index in flatten order>": array}.

    orbax cannot save zero-size arrays, and mjx.Data has some (e.g. `history` of a model without
    delays); `_unpack` rebuilds them, and the structure, from a template of the same tree.
    """
    return {f"leaf_{i:05d}": x for i, x in enumerate(jax.tree.leaves(tree)) if _size(x) > 0}


def _size(x) -> int:
    return math.prod(np.shape(x))  # np.shape reads `.shape`, so this works for ShapeDtypeStructs too


def _unpack(packed: Mapping[str, Any], template):
    leaves, treedef = jax.tree.flatten(template)
    out = []
    for i, leaf in enumerate(leaves):
        if _size(leaf) == 0:
            out.append(jnp.zeros(np.shape(leaf), jnp.result_type(leaf)))
        else:
            out.append(packed[f"leaf_{i:05d}"])
    return jax.tree.unflatten(treedef, out)


def _abstract(tree):
    # Strong (not weakly) typed, on the default device: what `strong_types` makes of a live state.
    sharding = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), jnp.result_type(x), sharding=sharding), tree
    )


def strong_types(tree):
    """`tree` with weakly typed leaves (e.g. jit outputs of Python scalars) made strongly typed.

    A restored checkpoint is strongly typed; passing every state through this before compiling makes a
    fresh and a resumed run compile the same `update_fn`, so they compute the same numbers.
    """

    def strong(x):
        if isinstance(x, float | int) or getattr(jax.typeof(x), "weak_type", False):
            return jnp.array(np.asarray(x))
        return x

    return jax.tree.map(strong, tree)


def read_json_item(checkpoints_dir: Path, step: int, item: str) -> dict:
    manager = _manager(checkpoints_dir, read_only=True)
    try:
        value = manager.restore(step, args=ocp.args.Composite(**{item: ocp.args.JsonRestore()}))[item]
    except Exception as exc:  # a garbled or missing JSON file: orbax raises JSONDecodeError, OSError, ...
        raise CheckpointError(
            f"checkpoint {str(checkpoints_dir / str(step))!r} is damaged: its {item!r} cannot be read "
            f"({type(exc).__name__}: {exc})"
        ) from exc
    finally:
        manager.close()
    if not isinstance(value, Mapping):
        raise CheckpointError(
            f"checkpoint {str(checkpoints_dir / str(step))!r} is damaged: its {item!r} is not a JSON object"
        )
    return dict(value)


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def resolve_checkpoint(path: str | os.PathLike) -> tuple[Path, int]:
    """`(checkpoints directory, step)` for a run directory (its latest checkpoint), its `checkpoints/`
    folder (the latest) or one step folder `checkpoints/<iteration>`."""
    path = Path(path).expanduser().absolute()
    if not path.exists():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    if not os.access(path, os.R_OK | os.X_OK):
        raise CheckpointError(f"checkpoint {str(path)!r} is not readable")
    if path.name.isdigit() and path.parent.name == CHECKPOINTS:
        directory, step = path.parent, int(path.name)
        if step not in _steps(directory):
            raise CheckpointError(f"checkpoint {str(path)!r} is incomplete (an interrupted save?)")
        return directory, step
    directory = path / CHECKPOINTS if (path / CHECKPOINTS).is_dir() else path
    steps = _steps(directory)
    if not steps:
        raise CheckpointError(
            f"no checkpoint in {str(path)!r}: give a run directory (holding {CHECKPOINTS}/), its "
            f"{CHECKPOINTS}/ folder or one step folder {CHECKPOINTS}/<iteration>"
        )
    return directory, steps[-1]


def _steps(directory: Path) -> list[int]:
    if not directory.is_dir():
        return []
    manager = _manager(directory, read_only=True)
    try:
        return sorted(manager.all_steps())
    finally:
        manager.close()


@dataclasses.dataclass(frozen=True)
class NetworksCheckpoint:
    """The networks of one checkpoint (for transfer and evaluation), with its config and metadata."""

    params: dict  # {agent name: actor params, ..., "critic": critic params}
    normalizer: running_statistics.RunningStatisticsState
    run_config: config_lib.RunConfig
    metadata: dict
    path: Path  # the step folder


def restore_networks(path: str | os.PathLike) -> NetworksCheckpoint:
    """Params, normalizer and config of the checkpoint at `path` (see `resolve_checkpoint`)."""
    directory, step = resolve_checkpoint(path)
    metadata = read_json_item(directory, step, "metadata")
    manager = _manager(directory, read_only=True)
    try:
        # Targets from the stored shapes, placed on this host's default device: without them orbax
        # places arrays as they were saved, and refuses a GPU run's checkpoint on a CPU ("topology").
        targets = {item: _abstract_from_stored(directory / str(step) / item)
                   for item in ("params", "normalizer")}
        restored = manager.restore(
            step,
            args=ocp.args.Composite(
                params=ocp.args.StandardRestore(targets["params"]),
                normalizer=ocp.args.StandardRestore(targets["normalizer"]),
                config=ocp.args.JsonRestore(),
                metadata=ocp.args.JsonRestore(),
            ),
        )
    except Exception as exc:  # orbax raises many kinds; the user needs the path and the reason
        raise _unreadable(str(directory / str(step)), exc, metadata) from exc
    finally:
        manager.close()
    for item in ("config", "metadata"):
        if not isinstance(restored[item], Mapping):
            raise CheckpointError(f"checkpoint {str(directory / str(step))!r} is damaged: its {item!r} is "
                                  f"not a JSON object")
    verify_checksums(
        {k: restored[k] for k in ("params", "normalizer")}, restored["metadata"], str(directory / str(step))
    )
    try:
        run_config = config_lib.run_config_from_dict(restored["config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(
            f"checkpoint {str(directory / str(step))!r} has an unusable config: {exc}"
        ) from exc
    return NetworksCheckpoint(
        params=dict(restored["params"]),
        normalizer=_normalizer_from_tree(restored["normalizer"]),
        run_config=run_config,
        metadata=dict(restored["metadata"]),
        path=directory / str(step),
    )


def _abstract_from_stored(item_dir: Path):
    """ShapeDtypeStructs on the default device for every array of one stored item."""
    tree = ocp.StandardCheckpointHandler().metadata(item_dir).tree
    sharding = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=sharding), tree)


def _normalizer_from_tree(tree: Mapping) -> running_statistics.RunningStatisticsState:
    # Restored without a template, brax's RunningStatisticsState comes back as a dict of its fields.
    count = tree["count"]
    if isinstance(count, Mapping):
        count = UInt64(hi=count["hi"], lo=count["lo"])
    return running_statistics.RunningStatisticsState(
        mean=dict(tree["mean"]),
        std=dict(tree["std"]),
        count=count,
        summed_variance=dict(tree["summed_variance"]),
        std_eps=tree["std_eps"],
    )


class LoadedPolicy(typing.NamedTuple):
    """What `load_policy` returns; unpack it or use the names."""

    policy_fn: Callable[[Mapping[str, jax.Array]], jax.Array]
    """`policy_fn(obs) -> action [..., action_size]`: every actor's mean (deterministic), jitted."""
    params: dict
    normalizer: running_statistics.RunningStatisticsState
    env_config: Any  # env.EnvConfig
    ppo_config: ppo.PPOConfig


def load_policy(path: str | os.PathLike, env: Env | None = None) -> LoadedPolicy:
    """Restore the deterministic policy of a checkpoint (a run directory, or a step) in one call.

    `env` defaults to the gait env of the checkpoint's config; pass one to skip building it (it must
    have the checkpoint's observation and action layout).
    """
    return policy_from_networks(restore_networks(path), env)


def policy_from_networks(checkpoint: NetworksCheckpoint, env: Env | None = None) -> LoadedPolicy:
    """`load_policy` of networks already restored (`restore_networks`), e.g. to build the env only once
    for several checkpoints; `env` as in `load_policy`."""
    run_config = checkpoint.run_config
    if env is None:
        from mjx_gait.env import GaitEnv

        env = GaitEnv(run_config.env)
    expected = jax.eval_shape(ppo.make_networks(env, run_config.ppo).init, jax.random.PRNGKey(0))
    _check_same_shapes(expected, checkpoint.params, str(checkpoint.path))
    policy = ppo.make_policy(env, run_config.ppo)
    policy_fn = jax.jit(functools.partial(policy, checkpoint.params, checkpoint.normalizer))
    return LoadedPolicy(policy_fn, checkpoint.params, checkpoint.normalizer, run_config.env, run_config.ppo)


def _check_same_shapes(expected, got, where: str) -> None:
    want = {
        jax.tree_util.keystr(p): np.shape(x) for p, x in jax.tree_util.tree_flatten_with_path(expected)[0]
    }
    have = {jax.tree_util.keystr(p): np.shape(x) for p, x in jax.tree_util.tree_flatten_with_path(got)[0]}
    if want != have:
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        details = ", ".join(f"{k}: stored {have.get(k)}, env needs {want.get(k)}" for k in diff[:6])
        raise CheckpointError(f"checkpoint {where!r} does not fit the env: {details}")


class ProgressLog:
    """`progress.csv`: one row per iteration. Reopening for a resume drops rows after `from_iteration`,
    the iterations that were lost with the killed run and will be trained again."""

    def __init__(self, path: str | os.PathLike, from_iteration: int = 0):
        self.path = Path(path)
        self._columns: list[str] | None = None
        kept: list[dict] = []
        if self.path.exists() and from_iteration > 0:
            with self.path.open(newline="") as f:
                reader = csv.DictReader(f)
                self._columns = list(reader.fieldnames or [])
                kept = [row for row in reader if _int(row.get("iteration")) <= from_iteration]
        if self._columns:
            self._rewrite(kept)
        elif self.path.exists():
            self.path.unlink()

    def _rewrite(self, rows: list[dict]) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, self._columns, restval="")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)

    def write(self, row: Mapping[str, Any]) -> None:
        new = self._columns is None
        if new:
            self._columns = [*LOG_COLUMNS, *sorted(k for k in row if k not in LOG_COLUMNS)]
        elif added := sorted(k for k in row if k not in self._columns):
            # A resumed run that logs a metric its earlier rows lack: widen the file (those rows read NaN).
            with self.path.open(newline="") as f:
                kept = list(csv.DictReader(f))
            self._columns += added
            self._rewrite(kept)
        with self.path.open("a", newline="") as f:
            writer = csv.DictWriter(f, self._columns, extrasaction="ignore", restval="")
            if new:
                writer.writeheader()
            writer.writerow({k: _cell(v) for k, v in row.items()})


def _int(value) -> int:
    try:
        return int(float(value))
    except (TypeError, ValueError):
        return -1


def _cell(value):
    value = np.asarray(value)
    if value.shape != ():
        return json.dumps(value.tolist())
    value = value.item()
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    return value


def read_progress(path: str | os.PathLike) -> list[dict[str, float]]:
    """`progress.csv` (a run directory or the file) as a list of rows of floats."""
    path = Path(path)
    if path.is_dir():
        path = path / PROGRESS_CSV
    with path.open(newline="") as f:
        return [
            {k: float(v) if v not in ("", None) else math.nan for k, v in row.items()}
            for row in csv.DictReader(f)
        ]


def write_run_config(run_dir: Path, run_config: config_lib.RunConfig) -> None:
    tmp = run_dir / (RUN_CONFIG + ".tmp")
    tmp.write_text(json.dumps(config_lib.to_dict(run_config), indent=2) + "\n")
    os.replace(tmp, run_dir / RUN_CONFIG)


def read_run_config(run_dir: Path) -> dict | None:
    """The stored config of a run: its latest checkpoint's, else `run_config.json`, else None."""
    checkpoints = run_dir / CHECKPOINTS
    steps = _steps(checkpoints)
    if steps:
        return read_json_item(checkpoints, steps[-1], "config")
    if (run_dir / RUN_CONFIG).is_file():
        try:
            return json.loads((run_dir / RUN_CONFIG).read_text())
        except json.JSONDecodeError as exc:
            raise CheckpointError(f"{str(run_dir / RUN_CONFIG)!r} is not valid JSON: {exc}") from exc
    return None


def latest_metadata(run_dir: Path) -> dict | None:
    steps = _steps(run_dir / CHECKPOINTS)
    return read_json_item(run_dir / CHECKPOINTS, steps[-1], "metadata") if steps else None


def versions() -> dict[str, str]:
    import brax
    import mujoco

    import mjx_gait

    return {
        "mjx_gait": mjx_gait.__version__,
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "brax": brax.__version__,
        "orbax": ocp.__version__,
        "backend": jax.default_backend(),
    }
