"""Tests of mjx_gait.distributed: 1 device vs 4 forced CPU devices (one process, and two processes of 2).

Each multi-device run is a subprocess, since the device count is fixed when JAX starts; the 1-device
reference runs in this process meanwhile. With one minibatch per epoch both see the same global batch,
so the curves must agree to float summation order.
"""

import dataclasses
import functools
import json
import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from toy_env import ToyReachEnv

from mjx_gait import checkpoint, distributed, ppo

# 8 envs x 16 steps = 128 samples, all in one minibatch: 2 envs (32 samples) per device on 4 devices.
CONFIG = dataclasses.replace(ppo.PRESETS["tiny"], minibatch_size=128)
ITERATIONS = 4
SEED = 0
# XLA's backend optimizations off: a third of the compile time, and these runs are tiny.
XLA_FLAGS = "--xla_backend_optimization_level=0"

_SCRIPT = textwrap.dedent(
    """
    import dataclasses, json, sys, tempfile
    tests_dir, iterations, seed, process_id, num_processes, port = sys.argv[1:7]
    sys.path.insert(0, tests_dir)
    import jax
    if int(num_processes) > 1:
        jax.config.update("jax_num_cpu_devices", 4 // int(num_processes))
        jax.distributed.initialize(f"localhost:{port}", int(num_processes), int(process_id))
    from jax.experimental import multihost_utils
    from toy_env import ToyReachEnv
    from mjx_gait import checkpoint, distributed, ppo

    config = dataclasses.replace(ppo.PRESETS["tiny"], minibatch_size=128)
    init_fn, update_fn = distributed.make_data_parallel_ppo(ToyReachEnv(exo=True), config, episode_length=50)
    # As train.py does: strong types, so that a fresh and a restored state compile the same update.
    state = distributed.shard_state(
        checkpoint.strong_types(init_fn(jax.random.PRNGKey(int(seed)))), distributed.make_mesh()
    )
    layout = {
        "local_env_rows": sorted({s.data.shape[0] for s in state.env_state.obs["state"].addressable_shards}),
        "params_replicated": all(x.sharding.is_fully_replicated for x in jax.tree.leaves(state.params)),
    }
    # Transfer init with networks committed to one device, as checkpoint.restore_networks gives them.
    on_one_device = jax.device_put(jax.device_get((state.params, state.normalizer)), jax.local_devices()[0])
    transferred = init_fn(jax.random.PRNGKey(int(seed) + 1), *on_one_device)
    layout["transfer_keeps_params"] = all(
        bool((jax.device_get(a) == jax.device_get(b)).all())
        for a, b in zip(jax.tree.leaves(transferred.params), jax.tree.leaves(state.params), strict=True)
    )
    # Gathered to host numpy on every process (the way to read env_state across hosts) and put back.
    gathered = multihost_utils.process_allgather(state, tiled=True)
    resharded = distributed.shard_state(gathered, distributed.make_mesh())
    again = multihost_utils.process_allgather(resharded, tiled=True)
    layout["gather_round_trip"] = all(
        (a == b).all() for a, b in zip(jax.tree.leaves(gathered), jax.tree.leaves(again), strict=True)
    )
    update = update_fn.lower(state).compile()  # as train.py does
    history, resumed = [], None
    for i in range(int(iterations)):
        if i == int(iterations) // 2 and int(num_processes) == 1:
            # Checkpoint round trip: save, restore onto one device, shard again, and continue from it.
            with tempfile.TemporaryDirectory() as run_dir:
                checkpointer = checkpoint.Checkpointer(run_dir)
                checkpointer.save(state, {}, {}, env_state=True)  # exact: a full checkpoint
                restored = checkpointer.restore(jax.eval_shape(init_fn, jax.random.PRNGKey(int(seed))))
                checkpointer.close()
            resumed = distributed.shard_state(restored, distributed.make_mesh())
        state, metrics = update(state)
        if resumed is not None:
            resumed, _ = update(resumed)
        history.append({k: float(v) for k, v in jax.device_get(metrics).items()})
    same_after_resume = None
    if resumed is not None:
        leaves = zip(jax.tree.leaves(state), jax.tree.leaves(resumed), strict=True)
        same_after_resume = all(bool((jax.device_get(a) == jax.device_get(b)).all()) for a, b in leaves)
    print(json.dumps({
        "devices": jax.device_count(),
        "processes": jax.process_count(),
        **layout,
        "history": history,
        "params": [x.tolist() for x in jax.tree.leaves(jax.device_get(state.params))],
        "normalizer_count": int(state.normalizer.count),
        "env_steps": int(state.env_steps),
        "same_after_resume": same_after_resume,
    }))
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _launch(num_processes: int, out_dir: Path) -> list[tuple[subprocess.Popen, Path, Path]]:
    """The script on 4 CPU devices: one process with 4, or `num_processes` of `4 / num_processes` each."""
    flags = XLA_FLAGS if num_processes > 1 else f"{XLA_FLAGS} --xla_force_host_platform_device_count=4"
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    tests_dir = os.path.dirname(os.path.abspath(__file__))
    args = [tests_dir, str(ITERATIONS), str(SEED)]
    port = str(_free_port())
    launched = []
    for i in range(num_processes):
        stdout, stderr = Path(out_dir) / f"stdout_{i}", Path(out_dir) / f"stderr_{i}"
        with stdout.open("w") as out, stderr.open("w") as err:
            command = [sys.executable, "-c", _SCRIPT, *args, str(i), str(num_processes), port]
            launched.append((subprocess.Popen(command, env=env, stdout=out, stderr=err), stdout, stderr))
    return launched


def _reports(launched: list[tuple[subprocess.Popen, Path, Path]], timeout_s: float = 300.0) -> list[dict]:
    """Each process's JSON report; if one fails, the others (which would wait for it) are killed."""
    deadline = time.monotonic() + timeout_s
    while any(p.poll() is None for p, _, _ in launched):
        failed = any(p.poll() not in (None, 0) for p, _, _ in launched)
        if failed or time.monotonic() > deadline:
            for p, _, _ in launched:
                if p.poll() is None:
                    p.kill()
                    p.wait()
            break
        time.sleep(0.2)
    reports = []
    for i, (process, stdout, stderr) in enumerate(launched):
        assert process.returncode == 0, f"process {i}: rc {process.returncode}\n{stderr.read_text()[-3000:]}"
        reports.append(json.loads(stdout.read_text().strip().splitlines()[-1]))
    return reports


@functools.cache
def _single_device_run() -> dict:
    """The reference: `n_devices=1`, i.e. `ppo.make_ppo`'s pair, in this process."""
    init_fn, update_fn = distributed.make_data_parallel_ppo(
        ToyReachEnv(exo=True), CONFIG, n_devices=1, episode_length=50
    )
    state = checkpoint.strong_types(init_fn(jax.random.PRNGKey(SEED)))
    history = []
    for _ in range(ITERATIONS):
        state, metrics = update_fn(state)
        history.append({k: float(v) for k, v in jax.device_get(metrics).items()})
    params = [np.asarray(x) for x in jax.tree.leaves(jax.device_get(state.params))]
    return {"history": history, "params": params, "env_steps": int(state.env_steps)}


def _compare(report: dict, reference: dict) -> tuple[float, dict[str, float]]:
    """Max |param difference| and, per metric, the max |difference| over iterations (after asserting)."""
    param_diff = max(
        float(np.max(np.abs(np.asarray(got) - want)))
        for got, want in zip(report["params"], reference["params"], strict=True)
    )
    assert param_diff < 1e-5, param_diff
    assert len(report["history"]) == len(reference["history"]) == ITERATIONS
    metric_diff = {}
    for got, want in zip(report["history"], reference["history"], strict=True):
        assert got.keys() == want.keys()
        for key in want:
            # Gradient norms are compared too: Adam and the clip would hide a sum over devices.
            np.testing.assert_allclose(got[key], want[key], rtol=1e-4, atol=1e-5, err_msg=key)
            metric_diff[key] = max(metric_diff.get(key, 0.0), abs(got[key] - want[key]))
    assert report["env_steps"] == reference["env_steps"] == ITERATIONS * CONFIG.batch_size
    assert report["normalizer_count"] == ITERATIONS * CONFIG.batch_size
    return param_diff, metric_diff


@pytest.mark.parametrize("num_processes", [1, 2], ids=["1x4-devices", "2-processes-x2"])
def test_four_devices_give_the_one_device_training_curve(num_processes, tmp_path):
    launched = _launch(num_processes, tmp_path)
    try:
        reference = _single_device_run()
    finally:
        reports = _reports(launched)
    for report in reports:
        assert (report["devices"], report["processes"]) == (4, num_processes)
        # Each device steps its own 8 / 4 = 2 envs; the networks are on every device.
        assert report["local_env_rows"] == [2] and report["params_replicated"]
        assert report["transfer_keeps_params"] and report["gather_round_trip"]
        param_diff, metric_diff = _compare(report, reference)
        worst = max(metric_diff, key=metric_diff.get)
        print(
            f"{num_processes} process(es): max |param diff| {param_diff:.2e}, worst metric {worst} "
            f"{metric_diff[worst]:.2e}; per metric {json.dumps(metric_diff)}"
        )
    # Two processes saw the same replicated results.
    assert all(r["history"] == reports[0]["history"] for r in reports)
    if num_processes == 1:
        assert reports[0]["same_after_resume"] is True


@pytest.mark.parametrize(
    "overrides, n_devices, fragment",
    [
        ({}, 3, r"num_envs=8 is not divisible by n_devices=3"),
        # 8 envs x 3 steps = 24 samples in minibatches of 6: 8 / 4 envs fine, but not 6 / 4 samples.
        ({"unroll_length": 3, "minibatch_size": 6}, 4, r"minibatch_size=6 is not divisible by n_devices=4"),
        ({}, 0, r"n_devices=0; must be a positive int"),
        ({}, 2.0, r"n_devices=2.0; must be a positive int"),
    ],
)
def test_bad_device_counts_raise_naming_the_values(overrides, n_devices, fragment):
    config = dataclasses.replace(CONFIG, **overrides)
    with pytest.raises(ValueError, match=fragment):
        distributed.make_data_parallel_ppo(ToyReachEnv(), config, n_devices=n_devices)


def test_more_devices_than_available_raises():
    available = jax.device_count()
    config = dataclasses.replace(CONFIG, num_envs=16 * available, minibatch_size=256 * available)
    backend = jax.default_backend()
    with pytest.raises(
        ValueError, match=rf"n_devices={2 * available} but only {available} {backend} devices"
    ):
        distributed.make_data_parallel_ppo(ToyReachEnv(), config, n_devices=2 * available)


def test_randomization_over_several_devices_is_refused():
    with pytest.raises(ValueError, match=r"randomization_fn with n_devices=2 is not supported"):
        distributed.make_data_parallel_ppo(
            ToyReachEnv(), CONFIG, n_devices=2, randomization_fn=lambda sys: sys
        )
