"""MJX against native MuJoCo: float64 must match to round-off; float32 must stay close and finite."""

import json
import os
import subprocess
import sys

import pytest

from mjx_gait import build_model
from mjx_gait.validation import compare_to_native

_X64 = """
import json, jax
jax.config.update("jax_enable_x64", True)
from mjx_gait import build_model
from mjx_gait.validation import compare_to_native
out = {str(exo): compare_to_native(build_model(exo=exo), n_control=2, n_substeps=40) for exo in (False, True)}
print(json.dumps(out))
"""


def test_float64_matches_native_with_and_without_exo(quick_compile):
    # x64 must be switched on before JAX creates arrays, so this runs in its own interpreter. Compiled at
    # LLVM -O0 (tests/conftest.py; 73 -> 52 s): it checks MJX's arithmetic, not XLA's codegen, and leaves
    # native by the same 1e-15 rad and 1e-13 rad/s either way; the float32 test below keeps the default.
    flags = [os.environ.get("XLA_FLAGS", ""), *(f"--{k}={v}" for k, v in quick_compile.items())]
    env = {**os.environ, "XLA_FLAGS": " ".join(f for f in flags if f)}
    proc = subprocess.run([sys.executable, "-c", _X64], capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for exo, res in out.items():
        assert res["dtype"] == "float64", exo
        assert res["finite"], exo
        assert max(res["qpos_err"]) < 1e-9, (exo, res)
        assert max(res["qvel_err"]) < 1e-7, (exo, res)


def test_float32_stays_close_to_native():
    # Random co-contraction from standing, 40 substeps (one control step) at a time: measured
    # 3e-4 to 3.3e-3 rad after one control step and 8e-3 after two; with myo-sim's original
    # armature the same runs leave native by 2e-2 to 0.17 rad (the test below).
    res = compare_to_native(build_model(exo=True), n_control=2, n_substeps=40)
    assert res["dtype"] == "float32" and res["finite"]
    assert res["qpos_err"][0] < 5e-3, res
    assert max(res["qpos_err"]) < 1.5e-2, res


@pytest.mark.parametrize("exo", [True])
def test_float32_unstable_with_myosim_armature(exo):
    # The control for the test above: with the original 1e-5 kg armature float32 leaves native fast.
    res = compare_to_native(build_model(exo=exo, path_point_armature=1e-5, mtp_armature=1e-5),
                            n_control=2, n_substeps=40)
    assert max(res["qpos_err"]) > 3e-2 or not res["finite"], res


def test_native_model_of_another_layout_is_refused():
    # compare_to_native(m, native=...) compares solver settings of one model, not two models.
    with pytest.raises(ValueError, match=r"native model \(nq, nv, nu\) \(\d+, \d+, 26\) differs from"):
        compare_to_native(build_model(exo=True), native=build_model(exo=False))
