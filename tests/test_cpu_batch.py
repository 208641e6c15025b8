"""CPU runs of 64 envs finish, in a child process pinned to 2 cores, and fail rather than hang if they wedge.

One PPO iteration (64-env reset, an 8-step rollout, the update) is the run: it compiles and steps the
batched env as a bare env step would, and a separate env-step run would cost another cold compile.

jaxlib 0.10.0-0.11.0 deadlocked such runs (every XLA:CPU pool thread blocked inside a batched LAPACK
call, see `mjx_gait/__init__.py`): on 2 cores from 16-32 envs on, for good, with no CPU time used.
A wedged XLA runtime cannot be interrupted from Python, so each run is a child process, limited to 2
CPUs (CI's machine, where the pool has 2 threads) whatever this machine has; a watchdog ends it when
it has used no CPU time for `IDLE_S` seconds (compiling or stepping always uses some) and fails with
the child's Python stacks.
"""

import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

import pytest

NUM_ENVS = 64
IDLE_S = 45
LIMIT_S = 900

_PRELUDE = """
import faulthandler, json, os, signal, sys
faulthandler.register(signal.SIGUSR1, all_threads=True)
os.sched_setaffinity(0, [int(c) for c in sys.argv[1].split(",")])  # before JAX sizes its pool
import mjx_gait
import jax
import numpy as np
"""

_TRAIN_SCRIPT = """
import dataclasses
from mjx_gait import ppo

n = int(sys.argv[2])
config = dataclasses.replace(ppo.PRESETS["tiny"], num_envs=n, unroll_length=8, minibatch_size=4 * n,
                             num_epochs=1)
init_fn, update_fn = ppo.make_ppo(mjx_gait.make_env(exo=True, episode_length=20), config)
state, metrics = update_fn(init_fn(jax.random.key(0)))
print(json.dumps({
    "iteration": int(state.iteration),
    "env_steps": int(state.env_steps),
    "grad_norm": float(metrics["grad_norm"]),
}))
"""


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def _run_watched(script: str, *args: str) -> dict:
    """Run `script` in a child on 2 CPUs; its last stdout line parsed as JSON."""
    cpus = ",".join(str(c) for c in sorted(os.sched_getaffinity(0))[:2])
    # The pool size is what is under test. No persistent compilation cache: without the fix, freshly
    # compiled runs wedged here every time (3 of 3), runs from a warm cache only 1 time in 3.
    unset = {"PJRT_NPROC", "NPROC", "JAX_COMPILATION_CACHE_DIR"}
    env = {k: v for k, v in os.environ.items() if k not in unset}
    # Files, not pipes: a child blocked on a full pipe would also use no CPU time.
    with tempfile.TemporaryFile("w+") as out_file, tempfile.TemporaryFile("w+") as err_file:
        child = subprocess.Popen(
            [sys.executable, "-c", textwrap.dedent(_PRELUDE) + textwrap.dedent(script), cpus, *args],
            stdout=out_file,
            stderr=err_file,
            text=True,
            env=env,
        )
        start = last_busy = time.monotonic()
        cpu = 0.0
        try:
            while child.poll() is None:
                time.sleep(1.0)
                now, used = time.monotonic(), _cpu_seconds(child.pid)
                if used > cpu:
                    cpu, last_busy = used, now
                idle = now - last_busy > IDLE_S
                if idle or now - start > LIMIT_S:
                    child.send_signal(signal.SIGUSR1)  # faulthandler: the child's Python stacks to stderr
                    time.sleep(2.0)
                    child.kill()
                    child.wait()
                    why = (
                        f"used no CPU time for {IDLE_S} s: wedged, as jaxlib 0.10's batched LAPACK kernels "
                        "wedged XLA:CPU's thread pool (see mjx_gait/__init__.py)"
                        if idle
                        else f"ran past {LIMIT_S} s"
                    )
                    pytest.fail(
                        f"{NUM_ENVS}-env CPU run {why}; stopped after {now - start:.0f} s and {cpu:.0f} s "
                        f"of CPU. Child stderr:\n{_tail(err_file)}"
                    )
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        assert child.returncode == 0, _tail(err_file)
        out_file.seek(0)
        return json.loads(out_file.read().strip().splitlines()[-1])


def _tail(file, chars: int = 6000) -> str:
    file.seek(0)
    return file.read()[-chars:]


def test_64_env_training_iteration_on_2_cores():
    report = _run_watched(_TRAIN_SCRIPT, str(NUM_ENVS))
    assert report["iteration"] == 1
    assert report["env_steps"] == NUM_ENVS * 8
    assert 0.0 < report["grad_norm"] < float("inf")
