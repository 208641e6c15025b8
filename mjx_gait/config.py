"""The configuration of one training stage (`RunConfig`: env + PPO + seed and transfer source), as JSON.

References: paper Method (stage 1 baseline at alpha 1 without exo; stage 2 fine-tuning to each weakness
level; joint human+exo training at alpha 0.5); Brax/Playground store the config next to each checkpoint.

The JSON form is `dataclasses.asdict` with tuples as lists; `from_dict` rebuilds the frozen dataclasses
(nested ones from the type of the field's default) and so re-runs every `__post_init__` check.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from mjx_gait.env import EnvConfig
from mjx_gait.ppo import PRESETS, PPOConfig

STAGES = ("baseline", "weakness", "exo")
STUDY_WEAKNESS_ALPHAS = (0.75, 0.5, 0.25)
"""Stage-2 weakness levels of the study (paper: alpha in {0.75, 0.50, 0.25})."""
EXO_ALPHA = 0.5
"""The weakness level at which the human and the exo are trained jointly (paper: 50% strength)."""

# Fields that may differ between a checkpoint and the run resuming it: they do not change what is
# computed after the restore (`init_checkpoint` was only read at the start; the others are bookkeeping).
RESUMABLE_FIELDS = ("init_checkpoint", "checkpoint_every", "keep_checkpoints", "checkpoint_env_state")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """One training stage. Stored as JSON in the run directory and in every checkpoint."""

    stage: str = "baseline"
    """One of `STAGES`: baseline (alpha 1, no exo), weakness (no exo), exo (with the exo)."""
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    ppo: PPOConfig = dataclasses.field(default_factory=lambda: PRESETS["tiny"])
    seed: int = 0
    """Seed of network init, env resets and every later random draw; >= 0."""
    init_checkpoint: str | None = None
    """Checkpoint whose networks and normalizer start this stage (paper: the weakness stages start from
    the baseline, the exo stage from alpha 0.5; the CLI requires it there, `train_stage` does not)."""
    checkpoint_every: int = 10
    """Iterations between checkpoints (one is always written at the end)."""
    keep_checkpoints: int = 3
    """How many of the latest checkpoints are kept."""
    checkpoint_env_state: bool = False
    """Full checkpoints, with the batched env state, for an exact resume on the same machine (a 4096-env
    GPU run's env state is about 240 MB). Default: compact ones (networks, optimizer, normalizer,
    counters, RNG, config), from which a resume restarts the envs from fresh resets."""

    def __post_init__(self):
        _require(self.stage in STAGES, f"stage={self.stage!r}; allowed: {list(STAGES)}")
        _require(isinstance(self.env, EnvConfig), f"env must be an EnvConfig, got {type(self.env).__name__}")
        _require(isinstance(self.ppo, PPOConfig), f"ppo must be a PPOConfig, got {type(self.ppo).__name__}")
        for name, low in (("seed", 0), ("checkpoint_every", 1), ("keep_checkpoints", 1)):
            value = getattr(self, name)
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= low
            _require(ok, f"{name}={value!r}; must be an int >= {low}")
        _require(isinstance(self.checkpoint_env_state, bool),
                 f"checkpoint_env_state={self.checkpoint_env_state!r}; must be true or false")
        _require(
            self.env.episode_length == self.ppo.episode_length,
            f"env.episode_length={self.env.episode_length} and ppo.episode_length={self.ppo.episode_length} "
            f"differ; the trainer's time limit is ppo.episode_length, so set both to the same value",
        )
        alpha = self.env.alpha_value
        if self.stage == "baseline":
            _require(
                alpha == 1.0 and not self.env.exo,
                f"stage 'baseline' trains the healthy model without exo (alpha 1.0, exo False), got "
                f"alpha={alpha!r}, exo={self.env.exo}; use stage 'weakness' or 'exo'",
            )
        else:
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


def from_dict(cls, data: Mapping[str, Any]):
    """Rebuild `cls` (a config dataclass) from `to_dict`'s output; unknown keys are an error."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{cls.__name__} config must be a JSON object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; known: {sorted(fields)}")
    kwargs = {}
    for name, value in data.items():
        default = _field_default(fields[name])
        if dataclasses.is_dataclass(default) and isinstance(value, Mapping):
            kwargs[name] = from_dict(type(default), value)
        else:
            kwargs[name] = _as_tuples(value)
    return cls(**kwargs)


def _field_default(field: dataclasses.Field):
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def _as_tuples(value):
    # JSON has no tuples; every sequence in our configs is a tuple (alpha pairs, layer widths, weights).
    if isinstance(value, list):
        return tuple(_as_tuples(v) for v in value)
    if isinstance(value, Mapping):
        return {k: _as_tuples(v) for k, v in value.items()}
    return value


def run_config_from_dict(data: Mapping[str, Any]) -> RunConfig:
    return from_dict(RunConfig, data)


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
    """`"field: stored X, requested Y"` for every differing (dotted) field not in `ignore`."""
    a, b = flatten(_jsonable(stored)), flatten(_jsonable(requested))
    missing = object()
    out = []
    for name in sorted(set(a) | set(b)):
        if name in ignore:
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
    return config_differences(stored, to_dict(requested), ignore=ignore)
