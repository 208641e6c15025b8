"""Host-side helpers of the notebooks in `notebooks/`: size settings, tables, plots, a live training plot,
study discovery and evaluation, media display.

The notebooks are thin clients of the package (MuJoCo Playground's habit): what they would otherwise define
in cells lives here. Device work only happens through the package's own functions (`evaluate.evaluate`).
Environment variables: `MJX_GAIT_NOTEBOOK_SIZE` picks the size (`tiny`, the default, for CI on a CPU;
`full` for a GPU); `MJX_GAIT_NOTEBOOK_TRAIN_STEPS` overrides 02's training budget (e.g. 2e7);
`MJX_GAIT_NOTEBOOK_OUTPUT` moves the outputs (default `runs/notebooks/` of the repository);
`MJX_GAIT_STUDY_DIR` names the study directory (`python -m mjx_gait.train --study`) that 03 evaluates.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mjx_gait import _cli, paper, ppo
from mjx_gait import evaluate as evaluate_lib
from mjx_gait import metrics as metrics_lib
from mjx_gait import model as model_lib
from mjx_gait import reference as reference_lib
from mjx_gait.figures import LEG_COLORS, LEG_STYLES
from mjx_gait.paper import Condition
from mjx_gait.study import markdown_table, repo_root

SIZE_VARIABLE = "MJX_GAIT_NOTEBOOK_SIZE"
TRAIN_STEPS_VARIABLE = "MJX_GAIT_NOTEBOOK_TRAIN_STEPS"
OUTPUT_VARIABLE = "MJX_GAIT_NOTEBOOK_OUTPUT"


@dataclasses.dataclass(frozen=True)
class NotebookSize:
    """What one value of `MJX_GAIT_NOTEBOOK_SIZE` runs in each notebook."""

    name: str
    env_batch: int
    """01: envs stepped with random actions, spread over the study's strengths."""
    env_steps: int
    """01: control steps of random actions (30 Hz)."""
    preset: str
    """02: the `ppo.PRESETS` entry trained."""
    train_steps: int | None
    """02: env steps of the training stage; None: the preset's `num_timesteps`."""
    train_envs: int | None
    """02: parallel envs; None: the preset's. The minibatch size follows, keeping the preset's number of
    minibatches (as the CLI's --num-envs)."""
    checkpoint_every: int
    """02: iterations between checkpoints."""
    eval_envs: int
    """03: envs per condition (each from a random phase of the reference)."""
    eval_seconds: float
    """03: simulated seconds per env."""
    steady_state_start: float
    """03: s; gait cycles before this are transient (`metrics.MetricsConfig`)."""
    conditions: tuple[Condition, ...]
    """03: the paper's conditions evaluated (Table 1, Figs. 2-5)."""
    sweep: tuple[float, ...]
    """03: right-leg strengths of the alpha sweep (batched in one evaluation call)."""

    def __post_init__(self):
        if self.preset not in ppo.PRESETS:
            raise ValueError(f"preset={self.preset!r}; allowed: {sorted(ppo.PRESETS)}")
        if not 0.0 <= self.steady_state_start < self.eval_seconds:
            raise ValueError(
                f"steady_state_start={self.steady_state_start} must be in [0, {self.eval_seconds}) "
                f"(eval_seconds)"
            )

    def ppo_config(self) -> ppo.PPOConfig:
        """The preset with this size's env-step budget and env count."""
        preset = ppo.PRESETS[self.preset]
        if self.train_envs is not None:
            preset = preset.with_num_envs(self.train_envs)
        if self.train_steps is not None:
            preset = dataclasses.replace(preset, num_timesteps=self.train_steps)
        return preset

    def metrics_config(self) -> metrics_lib.MetricsConfig:
        return metrics_lib.MetricsConfig(steady_state_start=self.steady_state_start)


SIZES: dict[str, NotebookSize] = {
    # CI on 2 CPU cores: compilation dominates (one to four minutes per program), so every program is as
    # small as it can be. 03's unassisted evaluation repeats tests/test_evaluate.py's call (zero policy,
    # alpha 1 and 0.5, 2 envs, 1 s, steady state from 0), so with a shared JAX_COMPILATION_CACHE_DIR it
    # compiles once for both; alpha 0.5 + exo is the one other program, and covers Figs. 4-5.
    "tiny": NotebookSize(
        name="tiny",
        env_batch=4,
        env_steps=30,
        preset="tiny",
        train_steps=320,  # 5 iterations of 4 envs x 16 steps
        train_envs=4,
        checkpoint_every=2,
        eval_envs=2,
        eval_seconds=1.0,
        steady_state_start=0.0,
        conditions=(Condition(1.0), Condition(0.5), Condition(0.5, exo=True)),
        sweep=(1.0, 0.5),
    ),
    # One GPU: the gpu preset (4096 envs) for the paper's 4e8 env steps (about 9 h on an H100 at ~12k env
    # steps/s, benchmarks/results); the evaluation CLI's defaults (32 envs x 10 s) and a 0.05 alpha grid.
    "full": NotebookSize(
        name="full",
        env_batch=256,
        env_steps=150,
        preset="gpu",
        train_steps=None,
        train_envs=None,
        checkpoint_every=10,
        eval_envs=32,
        eval_seconds=10.0,
        steady_state_start=metrics_lib.MetricsConfig().steady_state_start,
        conditions=paper.CONDITIONS,
        # Issue 13's 1.0 to 0.2 by 0.05: --sweep excludes STOP (np.arange), so it stops at 0.15.
        sweep=tuple(float(a) for a in evaluate_lib.parse_sweep("1.0:0.15:-0.05")),
    ),
}


def notebook_size(name: str | None = None) -> NotebookSize:
    """The size named by `name`, else by `$MJX_GAIT_NOTEBOOK_SIZE`, else `tiny`; with
    `$MJX_GAIT_NOTEBOOK_TRAIN_STEPS` (e.g. 2e7) as the training budget of 02 where that is set."""
    name = (name or os.environ.get(SIZE_VARIABLE) or "tiny").strip().lower()
    if name not in SIZES:
        raise ValueError(f"{SIZE_VARIABLE}={name!r}; allowed: {sorted(SIZES)}")
    size = SIZES[name]
    steps = os.environ.get(TRAIN_STEPS_VARIABLE, "").strip()
    if steps:
        try:
            value = float(steps)
        except ValueError:
            value = math.nan
        if not (value.is_integer() and value >= 1):
            raise ValueError(f"{TRAIN_STEPS_VARIABLE}={steps!r}; must be a positive whole number, e.g. 2e7")
        size = dataclasses.replace(size, train_steps=int(value))
    return size


def enable_compilation_cache() -> str:
    """`_cli.enable_compilation_cache` (the CLIs' on-disk XLA cache, so notebooks, CLIs and re-runs share
    compiled programs); returns the cache folder."""
    return _cli.enable_compilation_cache()


def output_dir(notebook: str) -> Path:
    """`$MJX_GAIT_NOTEBOOK_OUTPUT/<notebook>`, default `<repo>/runs/notebooks/<notebook>` (created)."""
    base = os.environ.get(OUTPUT_VARIABLE)
    path = Path(base) if base else repo_root() / "runs" / "notebooks"
    path = path.expanduser().absolute() / notebook
    path.mkdir(parents=True, exist_ok=True)
    return path


def model_facts(models: Mapping[str, mujoco.MjModel]) -> str:
    """Markdown table of `model.describe` facts, one column per model."""
    facts = {label: model_lib.describe(m) for label, m in models.items()}
    rows = [
        (name, *(fmt(f) for f in facts.values()))
        for name, fmt in (
            ("nq / nv / nu", lambda f: f"{f['nq']} / {f['nv']} / {f['nu']}"),
            ("joint equalities", lambda f: f["neq"]),
            ("mass [kg]", lambda f: f"{f['mass_kg']:.3f}"),
            ("timestep [s]", lambda f: f"1/{1 / f['timestep']:.0f}"),
            ("exo actuator", lambda f: model_lib.EXO_ACTUATOR if f["exo"] else "–"),
            ("contact geoms", lambda f: len(f["contact_geoms"])),
            ("sum F_max left / right [kN]", _fmax_sums),
        )
    ]
    return markdown_table(["", *facts], rows)


def _fmax_sums(facts: Mapping) -> str:
    left, right = sum(facts["fmax_left_N"].values()), sum(facts["fmax_right_N"].values())
    return f"{left / 1e3:.1f} / {right / 1e3:.1f}"


def strength_table(models: Mapping[str, mujoco.MjModel]) -> str:
    """Markdown table of F_max per muscle: the left leg once, the right leg for every model, and the
    right/left ratio of each (the weakness alpha)."""
    facts = {label: model_lib.describe(m) for label, m in models.items()}
    first = next(iter(facts.values()))
    header = ["muscle", "left [N]"] + [f"right [N] ({label})" for label in facts] + ["right / left"]
    rows = []
    for base in model_lib.MUSCLE_BASES:
        left = first["fmax_left_N"][f"{base}_l"]
        rights = [f["fmax_right_N"][f"{base}_r"] for f in facts.values()]
        rows.append(
            [
                base,
                f"{left:.1f}",
                *(f"{r:.1f}" for r in rights),
                " / ".join(f"{r / left:.2f}" for r in rights),
            ]
        )
    return markdown_table(header, rows)


def _figure(nrows: int, ncols: int, panel=(3.4, 2.5), **kw) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(panel[0] * ncols, panel[1] * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=False, **kw)


def plot_reference_gait(ref: reference_lib.ReferenceGait, n: int = 201) -> Figure:
    """The reference's joint angles (deg) over the gait phase, right solid and left dashed, and the pelvis
    roll / pitch / yaw and forward velocity."""
    phase = np.linspace(0.0, 1.0, n)
    q = np.degrees(np.asarray(ref.qpos(phase)))
    joints = _joint_panels(ref)
    fig, axes = _figure(math.ceil((len(joints) + 1) / 3), 3)
    for ax, (joint, names) in zip(axes.flat, joints.items(), strict=False):
        for leg, name in names.items():
            style, color = LEG_STYLES.get(leg, "-"), LEG_COLORS.get(leg, "k")
            ax.plot(100 * phase, q[:, ref.index(name)], style, color=color, label=leg)
        ax.set_title(joint.replace("_", " "), fontsize=9)
        ax.set_ylabel("angle [deg]")
    ax = axes.flat[len(joints)]
    euler = np.degrees(np.asarray(ref.pelvis_euler(phase)))
    for i, label in enumerate(("roll", "pitch", "yaw")):
        ax.plot(100 * phase, euler[:, i], label=label)
    twin = ax.twinx()
    twin.plot(100 * phase, np.asarray(ref.pelvis_forward_velocity(phase)), "k:")
    twin.set_ylabel("forward speed (dotted) [m/s]")
    ax.set_title("pelvis", fontsize=9)
    ax.set_ylabel("angle [deg]")
    ax.legend(fontsize=6, loc="upper left")
    for unused in axes.flat[len(joints) + 1 :]:
        unused.set_visible(False)
    axes.flat[0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("gait phase [% from right heel strike]")
    fig.suptitle(
        f"reference gait: stride {float(ref.period):.3f} s, {float(ref.stride_length):.3f} m, "
        f"{float(ref.speed):.3f} m/s",
        fontsize=10,
    )
    return fig


def _joint_panels(ref: reference_lib.ReferenceGait) -> dict[str, dict[str, str]]:
    """{joint: {"right": name, "left": name}} for joints "<joint>_r" / "_l", {name: {"": name}} for others."""
    panels: dict[str, dict[str, str]] = {}
    for name in ref.joint_names:
        joint, side = (name[:-2], name[-1]) if name.endswith(("_r", "_l")) else (name, "")
        panels.setdefault(joint, {})[{"r": "right", "l": "left"}.get(side, "")] = name
    return panels


def plot_feet_paths(model: mujoco.MjModel, ref: reference_lib.ReferenceGait, n: int = 201) -> Figure:
    """Sagittal (x, z) paths of the heel and toe body origins over one stride: in the world (the floor
    at z = 0) and relative to the pelvis, the frame of the end-effector reward."""
    phase = np.linspace(0.0, 1.0, n)
    bodies = reference_lib.END_EFFECTOR_BODIES
    fig, axes = _figure(1, 2, panel=(4.6, 3.0))
    for ax, frame in zip(axes[0], ("world", "pelvis"), strict=True):
        ee = reference_lib.end_effector_positions(model, ref, phase, frame=frame)
        for k, body in enumerate(bodies):
            leg = "right" if body.endswith("_r") else "left"
            style = "-" if body.startswith("calcn") else ":"
            ax.plot(ee[:, k, 0], ee[:, k, 2], style, color=LEG_COLORS[leg], label=body)
            ax.plot(ee[0, k, 0], ee[0, k, 2], "o", color=LEG_COLORS[leg], ms=3)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (forward) [m]")
        ax.set_ylabel("z [m]")
        ax.set_title(f"{frame} frame (dot: phase 0)", fontsize=9)
    axes[0, 0].axhline(0.0, color="0.6", lw=0.5)
    axes[0, 0].legend(fontsize=7)
    return fig


def plot_reward_terms(
    history: Sequence[Mapping[str, np.ndarray]], dt: float, labels=None, dones=None
) -> Figure:
    """Every `reward/<term>` (unweighted) and the total `reward` over control steps, one line per env
    (the median and 10-90 % band over more than 8 envs).

    history: `State.metrics` of each step (values [B]); labels: one legend label per env; dones: `State.done`
    of each step ([B]), marked on the total where an episode ended (up to 8 envs; the env restarts)."""
    keys = sorted(k for k in history[0] if k.startswith("reward/")) + ["reward"]
    t = dt * (np.arange(len(history)) + 1)
    fig, axes = _figure(1, len(keys), panel=(2.8, 2.4), sharex=True)
    for ax, key in zip(axes[0], keys, strict=True):
        values = np.stack([np.asarray(h[key]) for h in history])  # [T, B]
        if values.shape[1] <= 8:
            for b in range(values.shape[1]):
                ax.plot(t, values[:, b], lw=1.0, label=None if labels is None else labels[b])
        else:  # many envs: median and the 10-90 % band
            low, mid, high = np.percentile(values, [10, 50, 90], axis=1)
            ax.fill_between(t, low, high, alpha=0.3, lw=0)
            ax.plot(t, mid, lw=1.2, label=f"median of {values.shape[1]} envs")
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("time [s]")
    if dones is not None and np.shape(dones[0])[0] <= 8:
        ended = np.stack([np.asarray(d) for d in dones]) > 0  # [T, B]
        total = np.stack([np.asarray(h["reward"]) for h in history])
        steps, envs = np.nonzero(ended)
        axes[0, -1].plot(t[steps], total[steps, envs], "kx", ms=4, label="episode ended")
    axes[0, 0].set_ylabel("per control step")
    if labels is not None or dones is not None or np.shape(history[0][keys[0]])[0] > 8:
        axes[0, -1].legend(fontsize=6)
    return fig


def show(fig: Figure, dpi: int = 100) -> None:
    """Display a matplotlib Figure as a PNG in the notebook (works with any matplotlib backend)."""
    from IPython.display import display

    display(_png(fig, dpi))


def _png(fig: Figure, dpi: int = 100):
    from IPython.display import Image

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return Image(data=buffer.getvalue(), format="png")


class LivePlot:
    """`on_iteration` callback of `train.train_stage` that redraws the learning curves in one notebook
    output after every `every` iterations (IPython display update)."""

    def __init__(
        self,
        y_keys: Sequence[str] = ("rollout/reward", "episode/length"),
        steps_per_iteration: int | None = None,
        every: int = 1,
    ):
        self.y_keys = tuple(y_keys)
        self.steps_per_iteration = steps_per_iteration
        self.every = every
        self.rows: list[dict[str, float]] = []
        self._handle = None

    def __call__(self, iteration: int, metrics: Mapping[str, float]) -> None:
        row = {"iteration": float(iteration), **{k: float(v) for k, v in metrics.items()}}
        if self.steps_per_iteration is not None:
            row["env_steps"] = float(iteration * self.steps_per_iteration)
        self.rows.append(row)
        if len(self.rows) % self.every == 0:
            self.draw()

    def draw(self) -> None:
        from IPython.display import display

        from mjx_gait import figures

        if not self.rows:
            return
        x_key = "env_steps" if self.steps_per_iteration is not None else "iteration"
        fig = figures.plot_learning_curves(self.rows, x_key=x_key, y_keys=self.y_keys)
        last = self.rows[-1]
        fig.suptitle(
            f"iteration {last['iteration']:.0f}: "
            + ", ".join(f"{k} {last.get(k, math.nan):.4g}" for k in self.y_keys),
            fontsize=9,
        )
        image = _png(fig)
        if self._handle is None:
            self._handle = display(image, display_id=True)
        else:
            self._handle.update(image)


def render_frames(m: mujoco.MjModel, qpos: np.ndarray, **kwargs) -> np.ndarray | None:
    """RGB frames [F, H, W, 3] of qpos [F, nq] rendered by `render.render_video` (a headless child
    process), or None, with a printed note, where no GL backend works (e.g. CI)."""
    from mjx_gait import render

    with tempfile.TemporaryDirectory(prefix="mjx_gait_nb_") as tmp:
        path = render.render_video(m, np.asarray(qpos), Path(tmp) / "frames.gif", **kwargs)
        if path is None:
            print("Rendering skipped: no headless OpenGL (EGL or OSMesa) works here (see the warning above).")
            return None
        return _read_frames(path)


def _read_frames(path: Path) -> np.ndarray:
    if path.suffix == ".gif":
        from PIL import Image, ImageSequence

        with Image.open(path) as image:
            return np.stack([np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(image)])
    import imageio.v2 as imageio

    return np.stack(imageio.mimread(path))


def show_image(pixels: np.ndarray) -> None:
    """Display an RGB array [H, W, 3] (or frames [F, H, W, 3], side by side) as a PNG."""
    from IPython.display import Image, display
    from PIL import Image as PILImage

    pixels = np.asarray(pixels, np.uint8)
    if pixels.ndim == 4:
        pixels = np.concatenate(list(pixels), axis=1)
    buffer = io.BytesIO()
    PILImage.fromarray(pixels).save(buffer, format="png")
    display(Image(data=buffer.getvalue(), format="png"))


def show_media(path: str | os.PathLike | None) -> None:
    """Display a written video (.mp4 embedded, .gif as an image) or image; a note for None (skipped)."""
    from IPython.display import Image, Video, display

    if path is None:
        print("Nothing to show: rendering was skipped (no headless OpenGL here; see the warning above).")
        return
    path = Path(path)
    if path.suffix == ".mp4":
        display(Video(str(path), embed=True, html_attributes="controls loop autoplay muted"))
    else:
        display(Image(filename=str(path)))


__all__ = [
    "SIZES",
    "LivePlot",
    "NotebookSize",
    "enable_compilation_cache",
    "markdown_table",
    "model_facts",
    "notebook_size",
    "output_dir",
    "plot_feet_paths",
    "plot_reference_gait",
    "plot_reward_terms",
    "render_frames",
    "repo_root",
    "show",
    "show_image",
    "show_media",
    "strength_table",
]
