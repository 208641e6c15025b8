"""scripts/device_bundle.sh: when the tracked tree leaves warp-lang no room beside the wheels, the wheels go
in groups of their own (a wheel larger than a call in parts) and warp-lang's archive is cut into parts,
each fitting one call with the tree. Bytes only (seconds)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "device_bundle.sh"
SPARE = 5 * 1024 * 1024  # the script's margin beside the tree


def _tree_bytes():
    """What a call carries: the tracked files that exist and the untracked ones git does not ignore."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    files += subprocess.run(["git", "ls-files", "-z", "--others", "--exclude-standard"], cwd=REPO,
                            capture_output=True, check=True).stdout
    return sum((REPO / f).stat().st_size for f in files.decode().split("\0") if f and (REPO / f).is_file())


def _run(tmp_path, room, wheels=(500,)):
    cache = tmp_path / "cache"
    (cache / "whl").mkdir(parents=True)
    for k, size in enumerate(wheels):
        (cache / "whl" / f"pkg{k}-1.0-py3-none-any.whl").write_bytes(b"w" * size)
    (cache / "warp-1.18.0.tar.xz").write_bytes(os.urandom(2500))
    shared = tmp_path / "shared.sh"
    shared.write_text("#!/bin/sh\necho 'working tree too large to take along'\nexit 1\n")
    shared.chmod(0o755)
    out = tmp_path / "bundle"
    out.mkdir(exist_ok=True)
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
    assert (out / ".whl" / "g1" / "pkg0-1.0-py3-none-any.whl").read_bytes() == b"w" * 500
    assert "in 3 parts" in result.stdout and "Call 4, carry [\".dw/p3\"]" in result.stdout
    assert "pip install" in result.stdout.split("Call 2")[0]  # the one wheel call installs


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_wheels_that_outgrow_a_call_go_in_groups_and_the_last_installs_them_all(tmp_path):
    result, out, _ = _run(tmp_path, room=1000, wheels=(600, 500, 300))
    assert result.returncode == 0, result.stdout + result.stderr
    groups = {g.name: sorted(f.name for f in g.iterdir()) for g in (out / ".whl").iterdir()}
    # First fit, largest first: 600 + 300 in one call, 500 in the next.
    assert groups == {"g1": ["pkg0-1.0-py3-none-any.whl", "pkg2-1.0-py3-none-any.whl"],
                      "g2": ["pkg1-1.0-py3-none-any.whl"]}
    calls = result.stdout.split("Call ")[1:]
    assert calls[0].startswith("1, carry [\".whl/g1\"]") and "pip install" not in calls[0]
    assert calls[1].startswith("2, carry [\".whl/g2\"]") and "--target /tmp/site /tmp/whl/*.whl" in calls[1]
    assert calls[2].startswith("3, carry [\".dw/p1\"]") and len(calls) == 5  # warp's 2500 bytes in 3 parts


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_a_wheel_larger_than_a_call_is_cut_into_parts_and_put_together_before_the_install(tmp_path):
    # A 2300-byte wheel beside room for 1000 (mujoco's 26.7 MB once the tree passes 38 MB): 3 parts.
    cache = tmp_path / "cache"
    result, out, _ = _run(tmp_path, room=1000, wheels=(2300, 400))
    assert result.returncode == 0, result.stdout + result.stderr
    wheel = (cache / "whl" / "pkg0-1.0-py3-none-any.whl").read_bytes()
    parts = [out / ".whl" / f"b1p{k}" / "part" for k in (1, 2, 3)]
    assert [p.stat().st_size for p in parts] == [1000, 1000, 300] and not (out / ".whl" / "b1p4").exists()
    assert b"".join(p.read_bytes() for p in parts) == wheel
    assert sorted(f.name for f in (out / ".whl" / "g1").iterdir()) == ["pkg1-1.0-py3-none-any.whl"]
    calls = result.stdout.split("Call ")[1:]
    assert [c.split(",")[0] for c in calls] == [str(k) for k in range(1, 8)]  # 3 parts, 1 group, warp 3
    assert calls[0].startswith('1, carry [".whl/b1p1"]') and "cp .whl/b1p1/part /tmp/wb/1.1" in calls[0]
    assert calls[2].startswith('3, carry [".whl/b1p3"]') and "pip install" not in calls[2]
    # The last wheel call joins the parts in order, then installs every wheel.
    assert calls[3].startswith('4, carry [".whl/g1"]')
    joined = "cat /tmp/wb/1.1 /tmp/wb/1.2 /tmp/wb/1.3 > /tmp/whl/pkg0-1.0-py3-none-any.whl && python3 -m pip"
    assert joined in calls[3]
    # The printed commands, run here against stand-ins of the machine's folders, rebuild the wheel.
    device = tmp_path / "device"
    script = "\n".join(line.strip() for c in calls[:4] for line in c.splitlines()[1:2])
    script = script.replace("/tmp/", f"{device}/").replace("python3 -m pip install", "true")
    subprocess.run(["bash", "-c", script], cwd=out, check=True, timeout=60)
    assert (device / "whl" / "pkg0-1.0-py3-none-any.whl").read_bytes() == wheel
    assert (device / "whl" / "pkg1-1.0-py3-none-any.whl").is_file()


@pytest.mark.skipif(sys.platform == "win32", reason="bash script")
def test_a_tree_that_leaves_no_room_is_refused_and_the_last_split_kept(tmp_path):
    out = tmp_path / "bundle"
    (out / ".dw" / "p1").mkdir(parents=True)
    (out / ".dw" / "p1" / "part").write_bytes(b"earlier")
    result, out, _ = _run(tmp_path, room=0)
    assert result.returncode == 1
    assert "leaves no room in a call of" in result.stdout
    assert (out / ".dw" / "p1" / "part").read_bytes() == b"earlier"  # refused before anything is removed
