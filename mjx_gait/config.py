"""The configuration of one training stage (`RunConfig`: env + PPO + seed and transfer source), as JSON.

References: paper Method (stage 1 baseline at alpha 1 without exo; stage 2 fine-tuning to each weakness
level; joint human+exo training at alpha 0.5); Brax/Playground store the config next to each checkpoint.

The JSON form is `dataclasses.asdict` with tuples as lists; `from_dict` checks every value against its
field's annotation, rebuilds the frozen dataclasses and so re-runs every `__post_init__` check. Stored
configs of an older layout are brought to today's by `migrate` (in `run_config_from_dict`).

Light to import (the env and PPO modules, which load jax, are imported when first needed), so that the
CLIs read their defaults from `RunConfig` before the heavy imports.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mjx_gait.env import EnvConfig
    from mjx_gait.ppo import PPOConfig

STAGES = ("baseline", "weakness", "exo")
STUDY_WEAKNESS_ALPHAS = (0.75, 0.5, 0.25)
"""Stage-2 weakness levels of the study (paper: alpha in {0.75, 0.50, 0.25})."""
EXO_ALPHA = 0.5
"""The weakness level at which the human and the exo are trained jointly (paper: 50% strength)."""

# Fields that may differ between a checkpoint and the run resuming it: they do not change what is
# computed after the restore (`init_checkpoint` was only read at the start; the others are bookkeeping).
RESUMABLE_FIELDS = (
    "init_checkpoint",
    "checkpoint_every",
    "keep_checkpoints",
    "keep_every",
    "checkpoint_env_state",
    # Initialization only: a resumed run keeps the networks it trained.
    "ppo.network.log_std_init",
    "ppo.network.initial_mean",
    "ppo.network.agent_log_std_init",
)

DEFAULT_PRESET = "tiny"
"""The `ppo.PRESETS` entry of a `RunConfig` without `ppo` (and of the training CLI)."""
PRESET_EPISODE_LENGTHS = {"gpu": 1000, "paper": 1000, "tiny": 50, "walk": 1000}
"""`EnvConfig.episode_length` (control steps) that the training CLI and the notebooks use with each preset:
MyoAssist's 1000-step limit (`custom_max_episode_steps`), 50 for the tiny preset's CPU checks. Layouts
before issue 15 stored it as `ppo.episode_length` as well."""

_NETWORK_FIELDS = ("actor_hidden_sizes", "critic_hidden_sizes", "activation", "log_std_init", "squash_mean")
MOVED_FIELDS = {
    "ppo.episode_length": "env.episode_length",
    "env.model.timestep": "env.sim_dt",
    **{f"ppo.{name}": f"ppo.network.{name}" for name in _NETWORK_FIELDS},
}
"""Fields of the layout before issue 15 -> where their value is now (`migrate`)."""


def _env_classes() -> dict[str, type]:
    from mjx_gait.env import EnvConfig
    from mjx_gait.ppo import PPOConfig

    return {"EnvConfig": EnvConfig, "PPOConfig": PPOConfig}


def _default_env() -> EnvConfig:
    return _env_classes()["EnvConfig"]()


def _default_ppo() -> PPOConfig:
    from mjx_gait.ppo import PRESETS

    return PRESETS[DEFAULT_PRESET]


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """One training stage. Stored as JSON in the run directory and in every checkpoint."""

    stage: str = "baseline"
    """One of `STAGES`: baseline (alpha 1, no exo), weakness (no exo), exo (with the exo)."""
    env: EnvConfig = dataclasses.field(default_factory=_default_env)
    """The env, its time limit (`episode_length`) included: PPO takes it from here."""
    ppo: PPOConfig = dataclasses.field(default_factory=_default_ppo)
    seed: int = 0
    """Seed of network init, env resets and every later random draw; >= 0."""
    init_checkpoint: str | None = None
    """Checkpoint whose networks and normalizer start this stage (paper: the weakness stages start from
    the baseline, the exo stage from alpha 0.5; the CLI requires it there, `train_stage` does not)."""
    checkpoint_every: int = 10
    """Iterations between checkpoints (one is always written at the end)."""
    keep_checkpoints: int = 3
    """How many of the latest checkpoints are kept."""
    keep_every: int | None = None
    """Also keep every checkpoint whose iteration is a multiple of this (a multiple of `checkpoint_every`),
    so that a run's trajectory can be evaluated afterwards: a curve that rises does not say the gait got
    better, and the gait of one checkpoint can differ much from the next's."""
    checkpoint_env_state: bool = False
    """Full checkpoints, with the batched env state, for an exact resume on the same machine (a 4096-env
    GPU run's env state is about 240 MB). Default: compact ones (networks, optimizer, normalizer,
    counters, RNG, config), from which a resume restarts the envs from fresh resets."""

    def __post_init__(self):
        classes = _env_classes()
        _require(self.stage in STAGES, f"stage={self.stage!r}; allowed: {list(STAGES)}")
        _require(isinstance(self.env, classes["EnvConfig"]),
                 f"env must be an EnvConfig, got {type(self.env).__name__}")
        _require(isinstance(self.ppo, classes["PPOConfig"]),
                 f"ppo must be a PPOConfig, got {type(self.ppo).__name__}")
        for name, low in (("seed", 0), ("checkpoint_every", 1), ("keep_checkpoints", 1)):
            value = getattr(self, name)
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= low
            _require(ok, f"{name}={value!r}; must be an int >= {low}")
        every = self.keep_every
        _require(every is None or (isinstance(every, int) and not isinstance(every, bool) and every >= 1
                                   and every % self.checkpoint_every == 0),
                 f"keep_every={every!r}; must be None or a positive multiple of checkpoint_every "
                 f"({self.checkpoint_every}), the iterations at which checkpoints are written")
        _require(isinstance(self.checkpoint_env_state, bool),
                 f"checkpoint_env_state={self.checkpoint_env_state!r}; must be true or false")
        alpha = self.env.alpha_value
        if self.stage == "baseline":
            _require(
                alpha == 1.0 and not self.env.exo,
                f"stage 'baseline' trains the healthy model without exo (alpha 1.0, exo False), got "
                f"alpha={alpha!r}, exo={self.env.exo}; use stage 'weakness' or 'exo'",
            )
        else:
            _require(
                self.ppo.mirror_coef == 0,
                f"ppo mirror_coef={self.ppo.mirror_coef!r} in stage {self.stage!r}: the mirror-symmetry loss "
                "pulls the policy towards the left-right symmetry that weakness and the exo break, which is "
                "what this stage measures; it is allowed only in stage 'baseline' (set mirror_coef=0)",
            )
            _require(
                self.env.exo == (self.stage == "exo"),
                f"stage {self.stage!r} needs exo={self.stage == 'exo'}, got exo={self.env.exo}",
            )

    @property
    def num_iterations(self) -> int:
        return self.ppo.num_iterations


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def to_dict(config) -> dict[str, Any]:
    """A frozen config dataclass as a JSON-able dict (tuples become lists)."""
    return _jsonable(dataclasses.asdict(config))


def _jsonable(value):
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def from_dict(cls, data: Mapping[str, Any], _path: str = ""):
    """Rebuild `cls` (a config dataclass) from `to_dict`'s output; unknown keys are an error.

    Each value is checked against its field's annotation first (nested dataclasses, tuples, `X | None`),
    so a wrong type is named with its field instead of failing later in a comparison. Integral numbers
    (3e2) are accepted for int fields, ints for float fields, true/false only for bool fields."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{cls.__name__} config must be a JSON object, got {_kind(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f" in {_path.rstrip('.')}" if _path else ""
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}{where}; known: {sorted(fields)}")
    hints = _type_hints(cls)
    kwargs = {name: _coerce(value, hints.get(name, Any), f"{_path}{name}") for name, value in data.items()}
    return cls(**kwargs)


@functools.cache
def _type_hints(cls) -> dict[str, Any]:
    # RunConfig's env and ppo annotations name classes that this module imports only when needed.
    return typing.get_type_hints(cls, localns=_env_classes() if cls is RunConfig else None)


class _Mismatch(ValueError):
    def __init__(self, path: str, value, hint):
        self.path = path
        super().__init__(f"{path}={value!r}: expected {_describe(hint)}, got {_kind(value)}")


def _coerce(value, hint, path: str):
    """`value` as the annotation `hint` wants it (tuples for lists); `_Mismatch` naming `path` if not."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return _as_tuples(value)
    if hint is type(None):
        if value is None:
            return None
        raise _Mismatch(path, value, hint)
    if origin in (types.UnionType, typing.Union):
        errors = []
        for option in args:
            try:
                return _coerce(value, option, path)
            except _Mismatch as err:
                errors.append(err)
        # A value that reached inside one option (a list for a tuple) is reported from there.
        raise next((e for e in errors if e.path != path), _Mismatch(path, value, hint))
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise _Mismatch(path, value, hint)
        return from_dict(hint, value, f"{path}.")
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise _Mismatch(path, value, hint)
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise _Mismatch(path, value, hint)
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return value  # an int as given, so that messages repeat what the user wrote
        raise _Mismatch(path, value, hint)
    if hint is str:
        if isinstance(value, str):
            return value
        raise _Mismatch(path, value, hint)
    if origin is tuple:
        if isinstance(value, Mapping) and len(args) == 2 and args[1] is Ellipsis:
            value = list(value.items())  # {"soleus_r": 0.5} for ((muscle, scale), ...)
        if not isinstance(value, list | tuple):
            raise _Mismatch(path, value, hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise _Mismatch(path, value, hint)
        return tuple(_coerce(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (Mapping, dict, collections.abc.Mapping):
        if not isinstance(value, Mapping):
            raise _Mismatch(path, value, hint)
        key_hint, value_hint = args or (Any, Any)
        return {
            _coerce(k, key_hint, f"{path}.{k}"): _coerce(v, value_hint, f"{path}.{k}")
            for k, v in value.items()
        }
    return _as_tuples(value)


def _describe(hint) -> str:
    """An annotation in JSON's words: number, integer, [number, ...], RewardConfig object, ..."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_describe(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"[{_describe(args[0])}, ...]"
        return "[" + ", ".join(_describe(a) for a in args) + "]"
    if origin in (Mapping, dict, collections.abc.Mapping):
        key_hint, value_hint = args or (Any, Any)
        return f"{{{_describe(key_hint)}: {_describe(value_hint)}}}"
    if dataclasses.is_dataclass(hint):
        return f"{hint.__name__} object"
    names = {bool: "true or false", int: "integer", float: "number", str: "string", type(None): "null"}
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _kind(value) -> str:
    """The JSON type of a value, as `_describe` names types."""
    if isinstance(value, bool):
        return "true/false"
    for kind, name in ((type(None), "null"), (int, "integer"), (float, "number"), (str, "string")):
        if isinstance(value, kind):
            return name
    if isinstance(value, list | tuple):
        return "list"
    return "object" if isinstance(value, Mapping) else type(value).__name__


def _as_tuples(value):
    # JSON has no tuples; every sequence in our configs is a tuple (alpha pairs, layer widths, weights).
    if isinstance(value, list):
        return tuple(_as_tuples(v) for v in value)
    if isinstance(value, Mapping):
        return {k: _as_tuples(v) for k, v in value.items()}
    return value


def run_config_from_dict(data: Mapping[str, Any]) -> RunConfig:
    """A stored run config (any layout `migrate` reads) as a `RunConfig`."""
    return from_dict(RunConfig, migrate(data))


def migrate(data: Mapping[str, Any]) -> dict[str, Any]:
    """A stored run config (JSON dict) in today's layout; a copy, `data` is left as it is.

    Before issue 15 `ppo.episode_length` repeated `env.episode_length` (RunConfig required them equal),
    `ppo` held the network fields now in `ppo.network`, and `env.model.timestep` was stored but
    replaced by `env.sim_dt` when the env was built. So: the first is dropped (an unequal pair, which no
    run can have written, is refused), the network fields move, the timestep is dropped. A config
    already in today's layout comes back unchanged."""
    if not isinstance(data, Mapping):
        return data  # from_dict names the wrong type
    out = _jsonable(data)
    env, ppo = out.get("env"), out.get("ppo")
    if isinstance(ppo, dict) and "episode_length" in ppo:
        length = ppo.pop("episode_length")
        if isinstance(env, dict):
            stored = env.setdefault("episode_length", length)
            if stored != length:
                raise ValueError(
                    f"stored config has env.episode_length={stored!r} and ppo.episode_length={length!r}; "
                    f"they must be equal (the time limit is now env.episode_length only)"
                )
    if isinstance(ppo, dict):
        moved = {name: ppo.pop(name) for name in _NETWORK_FIELDS if name in ppo}
        if moved:
            network = ppo.setdefault("network", {})
            if not isinstance(network, dict) or set(moved) & set(network):
                raise ValueError(
                    f"stored config has network fields {sorted(moved)} in ppo and also ppo.network="
                    f"{network!r}; give them in ppo.network only"
                )
            network.update(moved)
    model = env.get("model") if isinstance(env, dict) else None
    if isinstance(model, dict):
        model.pop("timestep", None)
    return out


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dict -> {"ppo.learning_rate": ..., "env.reward.qpos": ...}."""
    out = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def config_differences(
    stored: Mapping[str, Any], requested: Mapping[str, Any], ignore: tuple[str, ...] = ()
) -> list[str]:
    """`"field: stored X, requested Y"` for every differing (dotted) field not in `ignore` (nor inside a
    mapping named there)."""
    a, b = flatten(_jsonable(stored)), flatten(_jsonable(requested))
    missing = object()
    out = []
    for name in sorted(set(a) | set(b)):
        if any(name == i or name.startswith(i + ".") for i in ignore):  # a field, or all of a mapping
            continue
        x, y = a.get(name, missing), b.get(name, missing)
        if not _same(x, y):
            show = lambda v: "(absent)" if v is missing else repr(v)  # noqa: E731
            out.append(f"{name}: stored {show(x)}, requested {show(y)}")
    return out


def _same(x, y) -> bool:
    if isinstance(x, float) and isinstance(y, float):
        return x == y or (math.isnan(x) and math.isnan(y))
    if isinstance(x, int | float) and isinstance(y, int | float) and not isinstance(x, bool):
        return float(x) == float(y) and not isinstance(y, bool)
    return x == y


def resume_differences(stored: Mapping[str, Any], requested: RunConfig) -> list[str]:
    """Fields in which `requested` may not resume a run stored with config `stored`.

    The env-step budget (`ppo.num_timesteps`) may change, to extend or shorten a run, unless the learning
    rate is annealed over it (then the schedule, and so every update, would change).
    """
    ignore = RESUMABLE_FIELDS
    if not requested.ppo.anneal_learning_rate:
        ignore = (*ignore, "ppo.num_timesteps")
    try:
        # A run saved before a field existed ran with that field's default (new fields default to the
        # old behaviour), so it is read with today's defaults filled in, in today's layout.
        stored = to_dict(run_config_from_dict(stored))
    except (ValueError, TypeError):
        try:  # unreadable or from a newer version: compare as stored, every difference named
            stored = migrate(stored)
        except (ValueError, TypeError):
            pass
    return config_differences(stored, to_dict(requested), ignore=ignore)
