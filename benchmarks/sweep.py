"""Training sweeps: K variants of a recipe for a fixed env-step or wall-time budget, one curve each.

    python -m benchmarks.sweep run --name levers --variants benchmarks/sweeps/levers.json \
        --root /tmp/sweep --max-minutes 20 [--concurrent] [--steps 5e7]
    python -m benchmarks.sweep collect --name levers --root /tmp/sweep [--device "NVIDIA H100"]
    python -m benchmarks.sweep plot benchmarks/results/sweeps/<folder>
    python -m benchmarks.sweep curve results/baseline      # one run: RUN/curve.png

`run` starts `python -m mjx_gait.train` once per variant (the variants file maps a name to its extra CLI
arguments, e.g. `["--preset", "walk", "--env", "observe_heading=true"]`) into `ROOT/<name>/`, resuming
where a run exists, so a sweep continues across GPU periods. `--concurrent` runs them side by side on one
GPU (each gets a share of its memory; the GPU time-slices between them, so they see the same conditions
and compile in parallel on the host's cores); otherwise one after another.
`collect` copies each variant's `progress.csv`, gzipped as `<variant>.csv.gz`, and run config (a batched
variant's: each member run's, as `<variant>--<member>`) into
`benchmarks/results/sweeps/<date>_<device>_<name>/` with `sweep.json` (device, variants, arguments) and
`overlay.png`: episode length, reward per step, each reward term, explained variance, approx-KL, clip
fraction, action std, fall and off-reference rates, a curriculum's tolerance and env steps/s against env
steps, one line per variant.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import gzip
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "sweeps"
PANELS = (
    ("episode/length", "episode length (control steps)"),
    ("rollout/reward", "reward per step"),
    ("env/reward/qpos", "r_qpos per step"),
    ("env/reward/qvel", "r_qvel per step"),
    ("env/reward/ee", "r_ee per step"),
    ("env/reward/delta_a", "r_delta_a per step"),
    ("value/explained_variance", "explained variance"),
    ("approx_kl/human", "approx KL (human)"),
    ("clip_fraction/human", "clip fraction (human)"),
    ("action_std/human", "action std (human)"),
    ("env/fell", "fall rate per step"),
    ("env/off_reference", "off-reference rate per step"),
    ("env/lag_off", "of which the pelvis lag (rate per step)"),
    ("env/forward_speed", "pelvis forward speed (m/s; target 1.25)"),
    ("env/joint_error", "leg-joint error (rad)"),
    ("env/pelvis_lag", "pelvis lag behind 1.25 m/s (m)"),
    ("env/knee_stop", "knees on their extension stop (share)"),
    ("schedule/max_joint_error", "termination tolerance (rad; curricula only)"),
    ("steps_per_s", "env steps/s"),
)


def load_variants(path: str | os.PathLike) -> dict[str, list[str]]:
    """The variants file: a JSON object {name: [CLI arguments]}; names become folder names."""
    path = Path(path)
    try:
        variants = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"sweep: cannot read variants file {str(path)!r}: {exc}") from None
    if not isinstance(variants, dict) or not variants:
        raise SystemExit(f"sweep: {str(path)!r} must hold a non-empty JSON object {{name: [arguments]}}")
    for name, argv in variants.items():
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
            raise SystemExit(f"sweep: variant name {name!r} may hold only letters, digits, '.', '_', '-'")
        if not (isinstance(argv, list) and all(isinstance(a, str) for a in argv)):
            raise SystemExit(f"sweep: variant {name!r} must map to a list of strings, got {argv!r}")
    return variants


def train_command(name: str, argv: list[str], root: Path, args) -> list[str]:
    command = [sys.executable, "-m", "mjx_gait.train", *argv, "--output-dir", str(root / name),
               "--no-progress", "--checkpoint-every", str(args.checkpoint_every), "--keep-checkpoints", "1"]
    if args.keep_every:
        command += ["--keep-every", str(args.keep_every)]
    if (root / name).exists():
        command.append("--resume")
    if args.steps is not None:
        command += ["--steps", str(int(float(args.steps)))]
    if args.max_minutes is not None:
        command += ["--max-minutes", str(args.max_minutes)]
    return command


def select_variants(variants: dict[str, list[str]], only: str | None, path) -> dict[str, list[str]]:
    """The variants named in `only` (comma-separated, in that order), or all of them."""
    if only is None:
        return variants
    names = [n.strip() for n in only.split(",") if n.strip()]
    unknown = [n for n in names if n not in variants]
    held = f"it holds {', '.join(variants)}"
    if not names:
        raise SystemExit(f"sweep: --only {only!r} names no variant; {held}")
    if unknown:
        raise SystemExit(f"sweep: --only {only!r} names what {str(path)!r} does not hold "
                         f"({', '.join(map(repr, unknown))}); {held}")
    return {n: variants[n] for n in dict.fromkeys(names)}


def run(args) -> int:
    if args.keep_every < 0 or (args.keep_every and args.keep_every % args.checkpoint_every):
        raise SystemExit(f"sweep: --keep-every {args.keep_every}: must be 0 or a positive multiple of "
                         f"--checkpoint-every ({args.checkpoint_every})")
    variants = select_variants(load_variants(args.variants), args.only, args.variants)
    root = Path(args.root)
    root.mkdir(parents=True, exist_ok=True)
    listed = root / "variants.json"
    # What collect and plot read: the variants run in this root so far, not only this call's.
    earlier = load_variants(listed) if listed.exists() else {}
    listed.write_text(json.dumps({**earlier, **variants}, indent=2) + "\n")
    codes = {}
    if args.concurrent:
        env = dict(os.environ)
        # Each process preallocates only its share of the GPU (JAX takes 75 % by default).
        share = max(0.9 / len(variants), 0.05)
        env.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{share:.2f}")
        procs = {}
        for name, argv in variants.items():
            log = (root / f"{name}.log").open("a")
            command = train_command(name, argv, root, args)
            print(f"[{name}] {' '.join(command)}", flush=True)
            procs[name] = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)
        try:
            for name, proc in procs.items():
                codes[name] = proc.wait()
        except KeyboardInterrupt:  # pass the stop on: every run writes its checkpoint
            for proc in procs.values():
                proc.send_signal(signal.SIGINT)
            codes = {name: proc.wait() for name, proc in procs.items()}
    else:
        started = time.monotonic()
        for name, argv in variants.items():
            if args.max_minutes is not None:
                # One budget for the whole sweep, split evenly over the variants still to run.
                left = args.max_minutes - (time.monotonic() - started) / 60
                index = list(variants).index(name)
                args_v = argparse.Namespace(**{**vars(args), "max_minutes": left / (len(variants) - index)})
            else:
                args_v = args
            command = train_command(name, argv, root, args_v)
            print(f"[{name}] {' '.join(command)}", flush=True)
            with (root / f"{name}.log").open("a") as log:
                codes[name] = subprocess.call(command, stdout=log, stderr=subprocess.STDOUT)
    for name, code in codes.items():
        print(f"[{name}] exit {code}", flush=True)
    # 0: finished; 3: stopped by the time budget with a checkpoint. Anything else is a failure.
    return 0 if all(code in (0, 3) for code in codes.values()) else 1


def device_name() -> str:
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=30)
        if out.returncode == 0 and out.stdout.strip():
            return out.stdout.strip().splitlines()[0]
    except (OSError, subprocess.TimeoutExpired):
        pass
    import platform

    return f"cpu {platform.processor() or platform.machine()} x{os.cpu_count()}"


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def collect(args) -> Path:
    root = Path(args.root)
    variants = load_variants(root / "variants.json")
    device = args.device or device_name()
    date = datetime.date.today().isoformat()
    out = Path(args.out) if args.out else RESULTS / f"{date}_{_slug(device)}_{args.name}"
    out.mkdir(parents=True, exist_ok=True)
    found = {}
    for name in variants:
        # A run, or a batched variant (`train --alphas ... --seeds N`): one curve per member run in it,
        # named <variant>--<member>.
        single = any((root / name / f).is_file() for f in ("run_config.json", "progress.csv"))
        runs = {name: root / name} if single else {
            f"{name}--{d.name}": d for d in sorted((root / name).glob("*/"))
            if (d / "run_config.json").is_file()}
        for curve, run_dir in runs.items():
            progress = run_dir / "progress.csv"
            if progress.is_file():
                write_curve(progress, out / f"{curve}.csv.gz")
                (out / f"{curve}.csv").unlink(missing_ok=True)  # an earlier collect's plain copy
                found[curve] = len(read_csv(progress))
            config = run_dir / "run_config.json"
            if config.is_file():
                shutil.copy(config, out / f"{curve}.run_config.json")
    (out / "sweep.json").write_text(json.dumps(
        {"name": args.name, "device": device, "collected_utc": datetime.datetime.now(datetime.UTC)
         .isoformat(timespec="seconds"), "variants": variants, "iterations": found,
         "note": args.note}, indent=2) + "\n")
    plot(out)
    print(f"collected {found} into {out}")
    return out


def write_curve(progress: Path, path: Path) -> None:
    """progress.csv gzipped: the curves are most of a sweep folder's bytes, and every GPU call carries the
    tree. mtime=0 keeps the bytes reproducible."""
    path.write_bytes(gzip.compress(progress.read_bytes(), mtime=0))


def curve_files(folder: Path) -> dict[str, Path]:
    """A sweep folder's curves by name: `<curve>.csv.gz`, or `<curve>.csv` in folders collected before."""
    files = {}
    for path in sorted([*folder.glob("*.csv.gz"), *folder.glob("*.csv")]):
        name = path.name.removesuffix(".gz").removesuffix(".csv")
        if name in files:
            raise SystemExit(
                f"sweep: {str(folder)!r} holds curve {name!r} twice ({files[name].name}, {path.name})"
            )
        files[name] = path
    # In the order of the plain file names, as before the gzip, so each line keeps its colour.
    return dict(sorted(files.items(), key=lambda item: f"{item[0]}.csv"))


def read_csv(path: Path) -> list[dict[str, float]]:
    opener = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rt", newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for row in rows:
        parsed = {}
        for key, value in row.items():
            try:
                parsed[key] = float(value)
            except (TypeError, ValueError):
                parsed[key] = math.nan
        out.append(parsed)
    return out


def summary(rows: list[dict[str, float]], window: int = 10) -> dict[str, float]:
    """Means over the last `window` iterations (the curves are noisy) and the env steps reached."""
    tail = rows[-window:]

    def mean(key):
        values = [r[key] for r in tail if key in r and math.isfinite(r[key])]
        return sum(values) / len(values) if values else math.nan

    return {"env_steps": rows[-1]["env_steps"] if rows else 0.0, "iterations": len(rows),
            **{key: mean(key) for key, _ in PANELS}}


def plot(folder: str | os.PathLike) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_gait import figures

    folder = Path(folder)
    curves = {name: read_csv(p) for name, p in curve_files(folder).items()}
    if not curves:
        raise SystemExit(f"sweep: no variant curves (*.csv.gz, *.csv) in {str(folder)!r}")
    meta = json.loads((folder / "sweep.json").read_text()) if (folder / "sweep.json").is_file() else {}
    cols = 4
    rows_n = math.ceil(len(PANELS) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 3.0 * rows_n), squeeze=False)
    for ax, (key, label) in zip(axes.flat, PANELS, strict=False):
        for name, rows in curves.items():
            xs = [r["env_steps"] / 1e6 for r in rows if math.isfinite(r.get(key, math.nan))]
            ys = [r[key] for r in rows if math.isfinite(r.get(key, math.nan))]
            ax.plot(xs, ys, label=name, lw=1.2)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("env steps (M)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(PANELS):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"sweep {meta.get('name', folder.name)} on {meta.get('device', '?')}", fontsize=10)
    fig.tight_layout()
    path = folder / "overlay.png"
    # 100 dpi (was 110): the 7-point ticks and legend still read, in 12 % fewer bytes that GPU calls carry.
    figures.save_png(fig, path, dpi=100)
    plt.close(fig)
    table = folder / "summary.md"
    # Episode length alone cannot rank a stricter termination rule. The joint error is the one the run's
    # rule ends episodes on (max over the leg joints for termination=any, their RMS otherwise); "-" where
    # a curve does not record a column (older runs, or no curriculum).
    lines = ["| variant | iterations | env steps | episode length | reward/step | explained var. | "
             "forward speed | knee stop | joint error, the rule's (rad) | tolerance (rad) | approx KL | "
             "action std | steps/s |", "|" + " --- |" * 13]

    def cell(value, spec):
        return "-" if math.isnan(value) else format(value, spec)

    for name, rows in curves.items():
        s = summary(rows)
        cells = [name, str(s["iterations"]), f"{s['env_steps'] / 1e6:.1f}M"] + [
            cell(s[key], spec) for key, spec in (
                ("episode/length", ".1f"), ("rollout/reward", ".4f"), ("value/explained_variance", ".2f"),
                ("env/forward_speed", ".2f"), ("env/knee_stop", ".3f"), ("env/joint_error", ".3f"),
                ("schedule/max_joint_error", ".3f"), ("approx_kl/human", ".4f"), ("action_std/human", ".3f"),
                ("steps_per_s", ",.0f"))]
        lines.append("| " + " | ".join(cells) + " |")
    table.write_text("Means over each variant's last 10 iterations.\n\n" + "\n".join(lines) + "\n")
    print(table.read_text())
    return path


def curve(run_dir: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Episode length and reward per step (with its terms) of one run against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_gait import figures

    run_dir = Path(run_dir)
    rows = read_csv(run_dir / "progress.csv")
    x = [r["env_steps"] / 1e6 for r in rows]
    fig, (ax_len, ax_rew) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax_len.plot(x, [r["episode/length"] for r in rows], lw=1.2)
    ax_len.set_ylabel("episode length (control steps, 30 Hz)")
    ax_rew.plot(x, [r["rollout/reward"] for r in rows], lw=1.4, label="total")
    for term in ("qpos", "qvel", "ee", "delta_a"):
        key = f"env/reward/{term}"
        if key in rows[0]:
            ax_rew.plot(x, [r[key] for r in rows], lw=0.9, label=f"r_{term} (unweighted)")
    ax_rew.set_ylabel("reward per control step")
    ax_rew.legend(fontsize=7)
    for ax in (ax_len, ax_rew):
        ax.set_xlabel("env steps (M)")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{run_dir.name}: {len(rows)} iterations, {x[-1]:.1f}M env steps", fontsize=10)
    fig.tight_layout()
    path = Path(out) if out else run_dir / "curve.png"
    figures.save_png(fig, path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.sweep", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="train every variant")
    p_run.add_argument("--variants", required=True, help="JSON file {name: [train CLI arguments]}")
    p_run.add_argument("--root", required=True, help="folder of the variants' run directories")
    p_run.add_argument("--name", default="sweep")
    p_run.add_argument("--steps", default=None, help="env steps per variant (default: the preset's)")
    p_run.add_argument("--max-minutes", type=float, default=None,
                       help="wall-time budget: per variant with --concurrent, for the whole sweep otherwise")
    p_run.add_argument("--concurrent", action="store_true", help="all variants at once on one device")
    p_run.add_argument("--only", default=None,
                       help="comma-separated variant names: run only these (a short GPU window)")
    p_run.add_argument("--checkpoint-every", type=int, default=20)
    p_run.add_argument("--keep-every", type=int, default=100,
                       help="also keep every checkpoint at a multiple of this many iterations, for "
                       "`benchmarks.trajectory` (0: only the latest)")
    p_col = sub.add_parser("collect", help="copy the curves into benchmarks/results/sweeps and plot them")
    p_col.add_argument("--root", required=True)
    p_col.add_argument("--name", default="sweep")
    p_col.add_argument("--device", default=None, help="device name to record (default: nvidia-smi's)")
    p_col.add_argument("--out", default=None)
    p_col.add_argument("--note", default="")
    p_plot = sub.add_parser("plot", help="overlay the curves of a collected sweep folder")
    p_plot.add_argument("folder")
    p_curve = sub.add_parser("curve", help="plot one run's episode length and reward against env steps")
    p_curve.add_argument("run_dir")
    p_curve.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.command == "curve":
        print(curve(args.run_dir, args.out))
        return 0
    if args.command == "run":
        return run(args)
    if args.command == "collect":
        collect(args)
        return 0
    plot(args.folder)
    return 0


if __name__ == "__main__":
    sys.exit(main())
