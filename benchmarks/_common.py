"""Shared host-side helpers of the benchmarks: flags, device/version facts, timing, JSON lines.

Timing follows `mujoco.mjx._src.test_util.benchmark`: compile ahead of time (`jit(...).lower(...).compile()`,
reported as `compile_s`), run once more (`first_call_s`), warm up, then time `steps` chained calls with one
`jax.block_until_ready` at the end, so asynchronous dispatch overlaps as it does in training.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import importlib.metadata
import json
import math
import os
import platform as platform_lib
import re
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

RESULTS_DIR = Path(__file__).resolve().parent / "results"
# Fields added to every record of this process (benchmarks.all tags its lines with one suite id).
RUN_CONTEXT: dict = {}
DEFAULT_BATCH_SIZES = {"cpu": (1, 16), "gpu": (1, 256, 1024, 4096, 8192, 16384, 32768)}


def add_common_arguments(parser: argparse.ArgumentParser, *, steps: int, steps_help: str) -> None:
    """The flags every benchmark shares."""
    parser.add_argument(
        "--batch-sizes",
        default=None,
        help="comma-separated batch sizes, ascending (default: CPU {}, GPU {})".format(
            *(",".join(map(str, DEFAULT_BATCH_SIZES[p])) for p in ("cpu", "gpu"))
        ),
    )
    parser.add_argument(
        "--impl",
        choices=("jax", "warp"),
        default="jax",
        help="MJX implementation (warp falls back to jax without warp-lang)",
    )
    parser.add_argument("--steps", type=int, default=steps, help=steps_help)
    parser.add_argument("--warmup", type=int, default=2, help="untimed calls after the first one")
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="timed blocks of --steps; the fastest is reported (use 3 on a shared CPU)",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="append JSON lines here ('-': none); default benchmarks/results/<device>_<date>.jsonl",
    )
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=math.inf,
        help="time budget of this benchmark: stop growing batch sizes when the next one is "
        "predicted to overrun it",
    )
    parser.add_argument(
        "--max-call-seconds",
        type=float,
        default=math.inf,
        help="stop growing batch sizes once one timed call takes longer than this",
    )
    parser.add_argument("--seed", type=int, default=0)


def batch_sizes(text: str | None) -> list[int]:
    """`--batch-sizes` parsed, or the platform's default list."""
    if text is None:
        return list(DEFAULT_BATCH_SIZES["gpu" if platform() == "gpu" else "cpu"])
    sizes = [int(s) for s in text.split(",") if s.strip()]
    if not sizes or min(sizes) < 1:
        raise SystemExit(f"--batch-sizes needs positive integers, got {text!r}")
    return sizes


def platform() -> str:
    import jax

    return jax.devices()[0].platform


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform_lib.processor() or platform_lib.machine()


@functools.cache
def environment() -> dict:
    """Device and version facts recorded with every result."""
    import jax
    import jaxlib
    import mujoco

    import mjx_gait

    device = jax.devices()[0]
    facts = {
        "platform": device.platform,
        "device_kind": device.device_kind,
        "device_count": jax.device_count(),
        "host_cpu": _cpu_model(),
        "host_cpu_count": os.cpu_count(),
        "versions": {
            "python": sys.version.split()[0],
            "jax": jax.__version__,
            "jaxlib": jaxlib.__version__,
            "mujoco": mujoco.__version__,
            "mujoco_mjx": _version("mujoco-mjx"),
            "brax": _version("brax"),
            "warp_lang": _version("warp-lang"),
            "numpy": np.__version__,
            "mjx_gait": mjx_gait.__version__,
        },
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        # XLA:CPU's intra-op pool size when set (`import mjx_gait` sets 1 on jaxlib 0.10.0-0.11.0).
        "pjrt_nproc": os.environ.get("PJRT_NPROC"),
        "cpu_async_dispatch": jax.config.read("jax_cpu_enable_async_dispatch"),
        # A warm persistent cache makes compile_s meaningless; record whether one was configured.
        "compilation_cache_dir": jax.config.jax_compilation_cache_dir,
    }
    try:
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            facts["device_memory_gib"] = round(stats["bytes_limit"] / 2**30, 1)
    except Exception:  # memory_stats is not implemented on every backend
        pass
    return facts


def device_slug() -> str:
    """File-name form of the device: `cpu-amd-epyc`, `gpu-nvidia-h100-80gb-hbm3`."""
    env = environment()
    name = env["host_cpu"] if env["platform"] == "cpu" else env["device_kind"]
    return re.sub(r"[^a-z0-9]+", "-", f"{env['platform']} {name}".lower()).strip("-")


def default_out_path() -> Path:
    return RESULTS_DIR / f"{device_slug()}_{datetime.date.today().isoformat()}.jsonl"


def emit(record: dict, out: str | None) -> dict:
    """Print `record` (with device and versions) as one JSON line and append it to `out`."""
    full = {
        "time_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        **RUN_CONTEXT,
        **record,
        **environment(),
    }
    line = json.dumps(full, default=_json_default)
    print(line, flush=True)
    if out != "-":
        path = Path(out) if out else default_out_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a") as f:
            f.write(line + "\n")
    return full


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def failure(exc: BaseException) -> dict:
    """A result's status fields for an exception: out-of-memory is recorded as such."""
    text = f"{type(exc).__name__}: {exc}"
    oom = "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()
    return {"status": "oom" if oom else "error", "error": text[:800]}


class Budget:
    """Wall-clock budget of one benchmark run; predicts whether the next (bigger) configuration fits."""

    def __init__(self, max_seconds: float = math.inf, max_call_seconds: float = math.inf):
        self.start = time.monotonic()
        self.max_seconds = max_seconds
        self.max_call_seconds = max_call_seconds
        self._last: tuple[int, float, float, float] | None = None  # batch, compile_s, run_s, per_call_s

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self.start

    def new_series(self) -> None:
        """A new compiled function follows: predict from its own batch sizes only."""
        self._last = None

    def record(self, batch: int, compile_s: float, run_s: float, per_call_s: float) -> None:
        self._last = (batch, compile_s, run_s, per_call_s)

    def reason_to_stop(self, next_batch: int) -> str | None:
        """Why `next_batch` should not be run, or None. Run time is assumed linear in batch (pessimistic)."""
        if self.elapsed >= self.max_seconds:
            return f"time budget of {self.max_seconds:.0f} s spent"
        if self._last is None:
            return None
        batch, compile_s, run_s, per_call_s = self._last
        if per_call_s > self.max_call_seconds:
            return f"one call took {per_call_s:.2f} s at batch {batch} (> --max-call-seconds)"
        predicted = compile_s + run_s * max(next_batch / batch, 1.0)
        if self.elapsed + predicted > self.max_seconds:
            return (
                f"batch {next_batch} predicted to take {predicted:.0f} s, "
                f"{self.max_seconds - self.elapsed:.0f} s of budget left"
            )
        return None


def impl_name(sys) -> str:
    """The implementation an `mjx.Model` really runs ("jax" or "warp")."""
    impl = getattr(sys, "impl", "jax")
    return str(getattr(impl, "value", impl)).lower()


def compile_aot(jitted, *args) -> tuple[Callable, float]:
    """`jitted.lower(*args).compile()` and the seconds it took (tracing + lowering + XLA compile)."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def time_block(call: Callable, carry, *, start: int, steps: int) -> tuple[object, float]:
    """`steps` chained calls `carry = call(carry, i)`, i = start, ...; one block_until_ready; seconds."""
    import jax

    t0 = time.perf_counter()
    for i in range(start, start + steps):
        carry = call(carry, i)
    carry = jax.block_until_ready(carry)
    return carry, time.perf_counter() - t0


def run_timed(call: Callable, carry, *, warmup: int, steps: int, repeats: int = 1) -> tuple[object, dict]:
    """Run `carry = call(carry, i)` once, `warmup` more times, then `repeats` timed blocks of `steps` calls.

    Returns the final carry and {first_call_s, timed_calls, timed_s, per_call_s, ...}, where `timed_s`
    is the fastest block (`block_s` lists all): on a shared machine the minimum is the least disturbed.
    With `steps=0` it only runs the first call and the warm-up.
    """
    carry, first = time_block(call, carry, start=0, steps=1)
    carry, _ = time_block(call, carry, start=1, steps=warmup)
    blocks = []
    for r in range(max(repeats, 1) if steps else 0):
        carry, seconds = time_block(call, carry, start=1 + warmup + r * steps, steps=steps)
        blocks.append(seconds)
    timed = min(blocks) if blocks else 0.0
    return carry, {
        "first_call_s": round(first, 4),
        "warmup_calls": warmup,
        "timed_calls": steps,
        "repeats": len(blocks),
        "block_s": [round(b, 6) for b in blocks],
        "timed_s": round(timed, 6),
        "per_call_s": timed / max(steps, 1),
    }


@dataclasses.dataclass(frozen=True)
class StartStates:
    """Host copies of reference-pose states `[P, ...]` (from `env.reset`) that benchmarks start from."""

    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    time: np.ndarray

    @property
    def size(self) -> int:
        return self.qpos.shape[0]

    @classmethod
    def from_data(cls, data) -> StartStates:
        """From a batched `mjx.Data` (e.g. `State.pipeline_state` of a vmapped reset)."""
        import jax

        host = jax.device_get({"qpos": data.qpos, "qvel": data.qvel, "act": data.act, "time": data.time})
        return cls(**{k: np.asarray(v) for k, v in host.items()})


def reset_states(env, size: int, seed: int) -> StartStates:
    """`size` reference-pose states from the env's own reset (random gait phases)."""
    import jax

    keys = jax.random.split(jax.random.key(seed), size)
    return StartStates.from_data(jax.jit(jax.vmap(env.reset))(keys).pipeline_state)


def batched_data(env, starts: StartStates, batch: int):
    """A fresh `mjx.Data` of `env` with leading axis `batch`, env i at start state i mod P.

    Derived quantities are left at make_data's zeros: the first `mjx.step` recomputes them, so the
    same start states serve every solver variant (whose constraint arrays may differ in size).
    """
    import jax
    import jax.numpy as jnp

    idx = np.arange(batch) % starts.size
    with env.sized_for(batch):  # impl="warp": one contact buffer shared by the batch
        d = jax.jit(jax.vmap(lambda _: env.make_data()))(jnp.arange(batch))
    return d.replace(
        qpos=jnp.asarray(starts.qpos[idx], d.qpos.dtype),
        qvel=jnp.asarray(starts.qvel[idx], d.qvel.dtype),
        act=jnp.asarray(starts.act[idx], d.act.dtype),
        time=jnp.asarray(starts.time[idx], d.time.dtype),
    )


def random_controls(mj_model, key, num: int, batch: int, dtype) -> list:
    """`num` device arrays `[batch, nu]`, uniform in each ctrlrange (muscles [0, 1], exo [-1, 0])."""
    import jax

    lo, hi = (np.asarray(x) for x in np.asarray(mj_model.actuator_ctrlrange).T)
    keys = jax.random.split(key, num)
    return [jax.random.uniform(k, (batch, mj_model.nu), dtype, lo, hi) for k in keys]


def tile_batch(tree, batch: int):
    """Repeat a batched pytree `[P, ...]` to `[batch, ...]` (row i = row i mod P). Not for impl="warp"
    states, whose shared contact buffer is sized for P envs: reset those at `batch` instead."""
    from mjx_gait import env as env_lib

    leaves = []
    env_lib.map_per_env(leaves.append, tree)
    size = leaves[0].shape[0]
    if any(np.ndim(x) == 0 or x.shape[0] != size for x in leaves):
        raise ValueError("every per-env leaf needs the same leading batch axis")
    idx = np.arange(batch) % size
    return env_lib.map_per_env(lambda x: x[idx], tree)


def finish(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace:
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0:
        parser.error("--steps must be >= 1 and --warmup >= 0")
    return args


def write_report(folder, stem: str, result, text: str) -> None:
    """A diagnostic's report: `<stem>.json` (the result) and `<stem>.md` (its table) in `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    (folder / f"{stem}.md").write_text(text)
