"""scripts/device_bundle.sh: when the tracked tree leaves warp-lang no room beside the wheels, the wheels go
alone and warp-lang's archive is cut into parts that each fit one call with the tree. Bytes only (seconds)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "device_bundle.sh"
SPARE = 2 * 1024 * 1024  # the script's margin beside the tree


def _tree_bytes():
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    return sum((REPO / f).stat().st_size for f in files.decode().split("\0") if f and (REPO / f).is_file())


def _run(tmp_path, room):
    cache = tmp_path / "cache"
    (cache / "whl").mkdir(parents=True)
    (cache / "whl" / "pkg-1.0-py3-none-any.whl").write_bytes(b"w" * 500)
    (cache / "warp-1.18.0.tar.xz").write_bytes(os.urandom(2500))
    shared = tmp_path / "shared.sh"
    shared.write_text("#!/bin/sh\necho 'working tree too large to take along'\nexit 1\n")
    shared.chmod(0o755)
    out = tmp_path / "bundle"
    out.mkdir()
    env = {**os.environ, "MJX_GAIT_DEVICE_CACHE": str(cache), "SHARED_BUNDLE": str(shared),
           "BUNDLE_DIR": str(out), "CALL_LIMIT": str(_tree_bytes() + SPARE + room),
           "PYTHON": sys.executable}
    result = subprocess.run(["bash", str(SCRIPT)], cwd=REPO, env=env, capture_output=True, text=True,
                            timeout=60)
    return result, out, cache


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_warp_is_cut_into_parts_that_fit_a_call_and_add_up(tmp_path):
    result, out, cache = _run(tmp_path, room=1000)
    assert result.returncode == 0, result.stdout + result.stderr
    parts = [out / ".dw" / f"p{k}" / "part" for k in (1, 2, 3)]
    assert [p.stat().st_size for p in parts] == [1000, 1000, 500]
    assert not (out / ".dw" / "p4").exists()
    assert b"".join(p.read_bytes() for p in parts) == (cache / "warp-1.18.0.tar.xz").read_bytes()
    assert (out / ".whl" / "pkg-1.0-py3-none-any.whl").read_bytes() == b"w" * 500
    assert "in 3 parts" in result.stdout and "Call 4, carry [\".dw/p3\"]" in result.stdout


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_wheels_that_leave_no_room_are_refused_with_their_size(tmp_path):
    result, out, _ = _run(tmp_path, room=400)
    assert result.returncode == 1
    assert "the wheels (500 bytes)" in result.stdout and "exceed one call" in result.stdout
    assert not (out / ".dw").exists()
