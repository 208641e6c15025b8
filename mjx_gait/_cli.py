"""Argument parsing and the checks that need no JAX, for `python -m mjx_gait.train` and `... .evaluate`.

Importing jax, brax and mujoco.mjx takes 5-20 s; this module imports none of them, so that a bad flag is
answered at once. `train.main` and `evaluate.main` come here too: one parser and one check per CLI. The
defaults of the run flags are read from `config.RunConfig` (a light import); a flag whose dataclass lives
in a heavy module (`--steady-state`) defaults to None, resolved after the import. `IMPLS` and `POLICIES`
repeat the library's (`env.IMPLS`, `evaluate.POLICIES`) and `PRESETS` are the keys of
`config.PRESET_EPISODE_LENGTHS` (`ppo.PRESETS`' names), which tests/test_cli_light.py compares.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mjx_gait import config
from mjx_gait.paper import Condition

STAGES = config.STAGES
IMPLS = ("jax", "warp")
PRESETS = tuple(sorted(config.PRESET_EPISODE_LENGTHS))
POLICIES = ("passive", "zero")
TRAINED = "trained"  # evaluate --study --condition trained: the conditions the folders hold
RUN_DEFAULTS = {
    f.name: f.default for f in dataclasses.fields(config.RunConfig) if f.default is not dataclasses.MISSING
}
"""`RunConfig`'s defaults: those of --stage, --seed, --checkpoint-every and --keep-checkpoints."""
CLI_DEFAULT_STEPS = {"tiny": 2048}
"""Env steps of a run without --steps, where not the preset's num_timesteps: the tiny preset's default
is a ~2 minute check on 2 CPU cores (~70 env steps/s after ~90 s of compilation)."""

EXIT_TIME_BUDGET = 3
"""Exit status of a training run stopped by --max-minutes before its end (a checkpoint was written)."""

FULL_CHECKPOINTS_WARP = (
    "--full-checkpoints with impl warp and --alphas/--seeds: the members' envs share one MJX-Warp contact "
    "buffer, which one member's checkpoint cannot hold; use compact checkpoints or --impl jax"
)

RESULT_FILES = ("results.json", "conditions.json", "per_env.npz", "table1.md", "table1.csv")
RESULT_PATTERNS = ("fig[0-9]_*.png", "alpha_sweep.png", "video_*.mp4", "video_*.gif")
"""What `evaluate.write_results` writes into a folder (figures and videos by pattern)."""


def positive_int(text: str) -> int:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value.is_integer() or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive integer")
    return int(value)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def device_count(text: str) -> int | str:
    """`--devices`: a positive integer, or "all" (every local device; resolved once jax is up)."""
    if text.strip().lower() == "all":
        return "all"
    try:
        return positive_int(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive integer or 'all'") from None


def alpha(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (0.0 < value <= 1.0):
        raise argparse.ArgumentTypeError(
            f"{text} is outside (0, 1]: alpha is the right leg's strength fraction"
        )
    return value


def alpha_list(text: str) -> list[float]:
    """`--alphas`: comma-separated strengths in (0, 1], each condition once (at two decimals, which name
    its run directories and evaluation labels)."""
    parts = [p.strip() for p in text.split(",")]
    if not any(parts):
        raise argparse.ArgumentTypeError(f"{text!r} lists no alpha: give e.g. 0.75,0.5,0.25")
    if "" in parts:
        raise argparse.ArgumentTypeError(f"{text!r} has an empty entry: give e.g. 0.75,0.5,0.25")
    values = [alpha(p) for p in parts]
    for i, value in enumerate(values):
        for j in range(i):
            if f"{values[j]:.2f}" == f"{value:.2f}":
                raise argparse.ArgumentTypeError(
                    f"{text!r} gives alpha {values[j]:.2f} twice ({parts[j]} and {parts[i]}); list each "
                    f"condition once, distinct at two decimals"
                )
    return values


def override(text: str) -> tuple[str, object]:
    name, sep, raw = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"{text!r} is not FIELD=VALUE")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw  # a bare string, e.g. critic_obs=state
    return name.strip(), value


def train_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mjx_gait.train",
        description=(
            "Train one stage of the weakness/exoskeleton study with multi-agent PPO, or the whole study "
            f"(--study). Without flags: a ~2 minute CPU check, the {config.DEFAULT_PRESET} preset for "
            f"{CLI_DEFAULT_STEPS[config.DEFAULT_PRESET]} env steps of the healthy baseline, into "
            "runs/baseline."
        ),
        epilog=(
            "Stages (paper Method): baseline = healthy model (alpha 1, no exo); weakness = fine-tune a "
            "baseline checkpoint to right-leg strength alpha; exo = train human + exo jointly (default "
            "alpha 0.5) from a weakness checkpoint, with a newly initialized exo actor. The run directory "
            "holds run_config.json, progress.csv and checkpoints/<iteration>/. XLA executables are cached "
            "in $JAX_COMPILATION_CACHE_DIR (default ~/.cache/mjx_gait/jax)."
        ),
    )
    stage = parser.add_argument_group("stage")
    stage.add_argument(
        "--stage",
        choices=STAGES,
        default=RUN_DEFAULTS["stage"],
        help="which stage to train (default: %(default)s)",
    )
    stage.add_argument(
        "--alpha",
        type=alpha,
        default=None,
        help=f"right-leg muscle strength in (0, 1] (default: 1.0 for baseline, {config.EXO_ALPHA} for "
        "weakness and exo)",
    )
    stage.add_argument(
        "--alphas",
        type=alpha_list,
        default=None,
        metavar="A,B,...",
        help="train these right-leg strengths together in one program (e.g. 0.75,0.5,0.25): one policy per "
        "condition and seed (see --seeds), all from --init-checkpoint, each member into "
        "<output-dir>/<stage>_<alpha>_seed<seed>, an ordinary run directory. --resume, --max-minutes and "
        "signals work as for one run. Not with --study, --devices N > 1, nor --full-checkpoints under impl "
        "warp",
    )
    stage.add_argument(
        "--exo",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with the right-ankle exoskeleton and its actor (default: only for --stage exo)",
    )
    stage.add_argument(
        "--init-checkpoint",
        metavar="PATH",
        default=None,
        help="start from this checkpoint's networks and normalizer (a run directory, its checkpoints/ or "
        "one checkpoints/<iteration>); required by --stage weakness and exo. Networks the run has and the "
        "checkpoint lacks (the exo actor) are newly initialized. With --alphas/--seeds, {seed} and {alpha} "
        "in PATH give each member its own source (e.g. runs/study/weakness_0.50_seed{seed})",
    )
    stage.add_argument(
        "--study",
        action="store_true",
        help="run the whole study: baseline -> weakness 0.75, 0.5, 0.25 (each from the baseline) -> exo at "
        "0.5 (from weakness 0.5), each into its own subfolder of --output-dir. Re-running the same command "
        "skips finished stages and resumes an interrupted one",
    )
    training = parser.add_argument_group("training")
    training.add_argument(
        "--preset",
        choices=PRESETS,
        default=config.DEFAULT_PRESET,
        help="PPO settings, a key of mjx_gait.ppo.PRESETS (default: %(default)s)",
    )
    training.add_argument(
        "--steps",
        type=positive_int,
        default=None,
        metavar="N",
        help="env steps of the stage, e.g. 4e8 (default: the preset's num_timesteps; "
        + ", ".join(f"{n} for {name}" for name, n in CLI_DEFAULT_STEPS.items())
        + ")",
    )
    training.add_argument(
        "--transfer-steps",
        type=positive_int,
        default=None,
        metavar="N",
        help="with --study: env steps of each weakness and exo stage (default: --steps)",
    )
    training.add_argument(
        "--num-envs",
        type=positive_int,
        default=None,
        metavar="N",
        help="parallel envs (default: the preset's); the minibatch size is scaled to keep the preset's "
        "number of minibatches",
    )
    training.add_argument(
        "--episode-length",
        type=positive_int,
        default=None,
        metavar="N",
        help="time limit in control steps at 30 Hz, the env's episode_length (default: the preset's: "
        + ", ".join(f"{name} {n}" for name, n in sorted(config.PRESET_EPISODE_LENGTHS.items()))
        + ")",
    )
    training.add_argument(
        "--seed",
        type=non_negative_int,
        default=RUN_DEFAULTS["seed"],
        help="random seed, >= 0 (default: %(default)s)",
    )
    training.add_argument(
        "--seeds",
        type=positive_int,
        default=None,
        metavar="N",
        help="train N seeds (--seed, --seed + 1, ...) of each condition together in one program, as "
        "--alphas does (default with --alphas: 1); without --alphas, of the stage's alpha",
    )
    training.add_argument(
        "--impl",
        choices=IMPLS + ("auto",),
        default="auto",
        help="MJX implementation; auto: warp on an NVIDIA GPU where warp-lang is installed, else jax "
        "(default: %(default)s)",
    )
    training.add_argument(
        "--devices",
        type=device_count,
        default=1,
        metavar="N",
        help="split the envs over N local devices (GPUs), or 'all', averaging the gradients; num_envs and "
        "the minibatch size stay global, so N must divide both. Checkpoints do not depend on N: a run may "
        "resume on another count (default: %(default)s)",
    )
    training.add_argument(
        "--ppo",
        type=override,
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="set any PPOConfig field, VALUE as JSON, dotted for nested ones (e.g. --ppo learning_rate=1e-4 "
        "--ppo network.critic_hidden_sizes=[128,128]; the networks are ppo.network, a NetworkConfig)",
    )
    training.add_argument(
        "--env",
        type=override,
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="set any EnvConfig field, dotted for nested ones (e.g. --env target_speed=1.0 "
        "--env reward.qpos=0.6)",
    )
    output = parser.add_argument_group("output")
    output.add_argument(
        "--output-dir",
        metavar="DIR",
        default=None,
        help="run directory (default: runs/<stage>[_<alpha>], or runs/study with --study); with --alphas or "
        "--seeds, the folder of the members' run directories (default: runs)",
    )
    output.add_argument(
        "--checkpoint-every",
        type=positive_int,
        default=RUN_DEFAULTS["checkpoint_every"],
        metavar="K",
        help="iterations between checkpoints; one is always written at the end (default: %(default)s)",
    )
    output.add_argument(
        "--keep-checkpoints",
        type=positive_int,
        default=RUN_DEFAULTS["keep_checkpoints"],
        metavar="N",
        help="how many of the latest checkpoints are kept (default: %(default)s)",
    )
    output.add_argument(
        "--keep-every",
        type=positive_int,
        default=None,
        metavar="N",
        help="also keep every checkpoint whose iteration is a multiple of N (a multiple of "
        "--checkpoint-every), to evaluate the run's trajectory afterwards",
    )
    output.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --output-dir from its last checkpoint (its config must match; --steps may "
        "change); starts it if there is none yet",
    )
    output.add_argument(
        "--overwrite", action="store_true", help="delete the run already in --output-dir and start again"
    )
    output.add_argument(
        "--full-checkpoints",
        action="store_true",
        help="write the batched env state into every checkpoint, so that --resume continues exactly "
        "(bit-identical on the same machine); a 4096-env run's checkpoint is then ~240 MB instead of <1 MB. "
        "Default: compact checkpoints, from which a resume restarts the envs from fresh resets",
    )
    output.add_argument(
        "--max-minutes",
        type=positive_float,
        default=None,
        metavar="M",
        help=f"stop before M minutes of wall time (the next iteration would not fit), with a checkpoint; "
        f"exit status {EXIT_TIME_BUDGET}. SIGINT/SIGTERM likewise stop after the current iteration with a "
        "checkpoint (exit status 130/143)",
    )
    output.add_argument("--no-progress", action="store_true", help="no progress bar (the CSV log is kept)")
    return parser


def check_train_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The flag combinations that need no config: `parser.error` (exit 2) on the first bad one."""
    if args.resume and args.overwrite:
        parser.error("--resume and --overwrite exclude each other: continue the run, or replace it")
    if args.study:
        given = [
            flag
            for flag, value in (
                ("--stage", args.stage != RUN_DEFAULTS["stage"]),
                ("--alpha", args.alpha is not None),
                ("--exo/--no-exo", args.exo is not None),
                ("--init-checkpoint", args.init_checkpoint is not None),
                ("--alphas", args.alphas is not None),
                ("--seeds", args.seeds is not None),
            )
            if value
        ]
        if given:
            parser.error(f"--study runs every stage itself; it takes no {', '.join(given)}")
        return
    if args.transfer_steps is not None:
        parser.error("--transfer-steps only applies to --study; give the stage's length with --steps")
    if args.alphas is not None or args.seeds is not None:
        _check_batched_args(parser, args)
    if args.stage != "baseline" and args.init_checkpoint is None:
        source = "the baseline run" if args.stage == "weakness" else "the alpha-0.5 weakness run"
        parser.error(
            f"--stage {args.stage} needs --init-checkpoint PATH: it fine-tunes {source} (paper Method)"
        )
    if args.init_checkpoint is not None:
        for path in member_init_paths(parser, args):
            if not path.exists():
                parser.error(f"--init-checkpoint: checkpoint {str(path)!r} does not exist")


def member_init_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[Path]:
    """The --init-checkpoint of every member (`batched.member_grid` order): a path with `{seed}` and/or
    `{alpha}` (two decimals, as in run names: 0.50) gives each member of a batched run its own source."""
    spec = args.init_checkpoint
    if "{" not in spec:
        return [Path(spec).expanduser().absolute()]
    if args.alphas is None and args.seeds is None:
        parser.error(f"--init-checkpoint {spec}: {{seed}} and {{alpha}} name each member's source in a "
                     f"run with --alphas or --seeds")  # fmt: skip
    default_alpha = 1.0 if args.stage == "baseline" else config.EXO_ALPHA
    alphas = args.alphas or [default_alpha if args.alpha is None else args.alpha]
    seeds = range(args.seed, args.seed + (args.seeds or 1))
    try:
        return [fill_init_path(spec, a, s) for a in alphas for s in seeds]
    except (KeyError, IndexError, ValueError) as exc:
        parser.error(f"--init-checkpoint {spec}: only {{seed}} and {{alpha}} may be filled in ({exc!r})")


def fill_init_path(spec: str, alpha: float, seed: int) -> Path:
    """`spec` with `{seed}` and `{alpha}` (two decimals) filled in, absolute."""
    return Path(spec.format(seed=seed, alpha=f"{alpha:.2f}")).expanduser().absolute()


def check_steady_state(parser: argparse.ArgumentParser, start: float, seconds: float) -> None:
    """--steady-state, given or the metrics' default (checked after the import), against --seconds."""
    if not (math.isfinite(start) and 0 <= start < seconds):
        parser.error(f"--steady-state {start}: must be >= 0 and below --seconds {seconds}")


def _check_batched_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """--alphas / --seeds: the flags that a batched run (one program, every member) cannot take."""
    given = "--alphas" if args.alphas is not None else "--seeds"
    if args.alphas is not None and args.alpha is not None:
        parser.error("--alpha and --alphas exclude each other: --alphas lists every condition to train")
    if args.alphas is not None and args.stage == "baseline" and args.alphas != [1.0]:
        parser.error(
            f"--alphas {','.join(f'{a:g}' for a in args.alphas)}: --stage baseline trains alpha 1 only; "
            f"weakness conditions need --stage weakness (or exo) and --init-checkpoint"
        )
    if args.devices != 1:
        parser.error(
            f"{given} trains every member on one device; got --devices {args.devices}: leave it at 1 "
            f"(spreading members over devices is not supported yet)"
        )
    if args.full_checkpoints and args.impl == "warp":
        parser.error(FULL_CHECKPOINTS_WARP)


def parse_sweep(spec: str) -> np.ndarray:
    """ "START:STOP:STEP" -> alphas as `np.arange` (STOP excluded), e.g. "1.0:0.2:-0.05" -> 1.0 ... 0.25.
    A positive STEP with START > STOP is read as descending. Raises ValueError naming the spec."""
    parts = spec.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--sweep {spec!r}: expected START:STOP:STEP, e.g. 1.0:0.2:-0.05") from None
    if not all(math.isfinite(v) for v in (start, stop, step)) or step == 0:
        raise ValueError(f"--sweep {spec!r}: START, STOP and STEP must be finite and STEP non-zero")
    if (stop - start) * step < 0:
        step = -step
    count = math.ceil((stop - start) / step - 1e-9)
    if count < 1:
        raise ValueError(f"--sweep {spec!r} is empty")
    alphas = np.round(start + step * np.arange(count), 6)
    if not np.all((alphas > 0) & (alphas <= 1)):
        raise ValueError(f"--sweep {spec!r}: every alpha must be in (0, 1], got {alphas.tolist()}")
    return alphas


def evaluate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m mjx_gait.evaluate",
        description="Evaluate gait policies (batched, deterministic); write the metrics, Table 1 and the "
        "figures: Figs. 2-3 (the conditions without exo), Fig. 4 (only where alpha 0.5 is evaluated with and "
        "without exo), Fig. 5 (each exo condition) and, with --sweep, the alpha sweep.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", nargs="+", metavar="PATH", help="checkpoints (mjx_gait.checkpoint)")
    src.add_argument("--policy", choices=POLICIES, help="a built-in policy instead of a checkpoint")
    src.add_argument(
        "--study",
        type=Path,
        nargs="+",
        metavar="DIR",
        help="study folders (python -m mjx_gait.train --study, or the member runs of train "
        "--alphas/--seeds): the runs directly in them, per condition (every seed), each condition from "
        "the first DIR that holds it (e.g. results/study/weakness results/study/exo_kl results); the zero "
        "policy where none does; --condition picks the conditions (default the paper's five), --sweep "
        "runs the alpha-1 run at those strengths into the sweep folder of --output-dir",
    )
    p.add_argument(
        "--condition",
        nargs="+",
        metavar="LABEL",
        help="condition labels such as alpha=0.50 or alpha=0.50+exo: one per checkpoint (default: its stored "
        "config), or the conditions to run --policy on (default alpha=1.00); with --study, `trained` takes "
        "the conditions its folders hold",
    )
    p.add_argument("--output-dir", required=True, type=Path, metavar="DIR", help="folder for the results")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the results already in --output-dir (the files an evaluation writes; others are kept)",
    )
    p.add_argument("--n-envs", type=int, default=32, help="envs per seed and condition (default 32)")
    p.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per env (default 10)")
    p.add_argument(
        "--steady-state",
        type=float,
        default=None,
        help="s; gait cycles before this are transient (default: metrics.MetricsConfig's steady_state_start)",
    )
    p.add_argument(
        "--min-swing",
        type=float,
        default=None,
        metavar="S",
        help="s; a re-contact sooner than this after a toe-off is a drop-out within stance, not a heel "
        "strike (default: metrics.MetricsConfig's min_swing_time, 0.1; 0 for the paper's 300 ms rule alone)",
    )
    p.add_argument("--seed", type=int, nargs="+", default=[0], help="one or more seeds (envs are pooled)")
    p.add_argument(
        "--sweep",
        metavar="START:STOP:STEP",
        help="evaluate every source at these right-leg strengths in one call, STOP excluded as in range: "
        "1.0:0.2:-0.05 gives 1.0 ... 0.25, 1.0:0.15:-0.05 ends at 0.2",
    )
    p.add_argument("--video", action="store_true", help="render env 0 of each condition (EGL or OSMesa)")
    p.add_argument("--impl", choices=IMPLS, help="MJX implementation (default: the stored config's)")
    p.add_argument(
        "--exo-off",
        action="store_true",
        help="with --checkpoint of exo runs: the exo stays on the leg (its mass) but unpowered, its command "
        "held at 0 N·m, so the human actor walks alone; the results' source says so",
    )
    return p


def check_evaluate_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> np.ndarray | None:
    """Every check of the evaluate flags that loads nothing; returns the --sweep alphas (or None)."""
    if args.n_envs < 1:
        parser.error(f"--n-envs {args.n_envs}: must be a positive integer")
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        parser.error(f"--seconds {args.seconds}: must be a positive number")
    if args.steady_state is not None:
        check_steady_state(parser, args.steady_state, args.seconds)
    if args.min_swing is not None and not (math.isfinite(args.min_swing) and 0 <= args.min_swing < 0.3):
        parser.error(f"--min-swing {args.min_swing}: must be >= 0 and below 0.3 s (a swing lasts ~0.4 s)")
    alphas = None
    if args.sweep is not None:
        try:
            alphas = parse_sweep(args.sweep)
        except ValueError as err:
            parser.error(str(err))
    if args.condition == [TRAINED]:
        if not args.study:
            parser.error(f"--condition {TRAINED}: only with --study (the conditions its folders hold)")
    elif args.condition:
        try:
            labels = [Condition.parse(c) for c in args.condition]
        except ValueError as err:
            parser.error(f"--condition: {err}")
        if args.checkpoint and len(labels) != len(args.checkpoint):
            parser.error(f"--condition: got {len(labels)} labels for {len(args.checkpoint)} checkpoints")
    if args.exo_off and not args.checkpoint:
        given = "--study" if args.study else "--policy"
        parser.error(f"--exo-off: only with --checkpoint (runs trained with the exo), not with {given}")
    for path in args.checkpoint or ():
        if not Path(path).exists():
            parser.error(f"--checkpoint {path}: no such file or directory")
    for folder in args.study or ():
        if not folder.is_dir():
            parser.error(f"--study {folder}: no such directory")
    out = args.output_dir
    if out.exists() and not out.is_dir():
        parser.error(f"output directory {str(out)!r} is a file")
    found = existing_results(out)
    if found and not args.overwrite:
        parser.error(
            f"output directory {str(out)!r} already holds evaluation results ({', '.join(found[:4])}"
            f"{', ...' if len(found) > 4 else ''}); pass --overwrite to replace them, or choose another "
            f"--output-dir"
        )
    return alphas


def existing_results(directory: Path) -> list[str]:
    """Names of the files in `directory` that an evaluation writes (`RESULT_FILES`, `RESULT_PATTERNS`)."""
    if not directory.is_dir():
        return []
    names = {name for name in RESULT_FILES if (directory / name).is_file()}
    for pattern in RESULT_PATTERNS:
        names.update(p.name for p in directory.glob(pattern) if p.is_file())
    return sorted(names)


def remove_results(directory: Path) -> None:
    """Delete an earlier evaluation's files (only those), so that none of them mixes with the new ones."""
    for name in existing_results(directory):
        (directory / name).unlink()


def enable_compilation_cache() -> str:
    """Keep compiled XLA programs in $JAX_COMPILATION_CACHE_DIR (default ~/.cache/mjx_gait/jax), unless a
    cache is set already: mjx.step compiles in about a minute on CPU, so the next run starts at once.
    Returns the cache folder. The one set-up for the CLIs and notebooks."""
    import jax

    if jax.config.jax_compilation_cache_dir is None:
        path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.expanduser("~/.cache/mjx_gait/jax")
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return jax.config.jax_compilation_cache_dir


def train_main(argv: Sequence[str] | None = None) -> int:
    """`python -m mjx_gait.train`: the arguments are checked before jax is imported."""
    parser = train_parser()
    args = parser.parse_args(argv)
    check_train_args(parser, args)
    from mjx_gait import train

    return train.run_parsed(parser, args)


def evaluate_main(argv: Sequence[str] | None = None) -> int:
    """`python -m mjx_gait.evaluate`: the arguments are checked before jax is imported."""
    parser = evaluate_parser()
    args = parser.parse_args(argv)
    alphas = check_evaluate_args(parser, args)
    from mjx_gait import evaluate

    return evaluate.run_parsed(parser, args, alphas)
