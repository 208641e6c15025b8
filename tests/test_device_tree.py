"""scripts/device_tree.sh: `trim` removes only committed, unchanged files under results/ and
benchmarks/results/ outside the kept folders; `restore` brings every one back byte for byte."""

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "device_tree.sh"
pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="bash script")


def _git(repo, *args):
    return subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True, text=True).stdout


def _repo(tmp_path):
    repo = tmp_path / "repo"
    files = {"mjx_gait/env.py": "code", "results/study/weakness/w/ckpt": "keep me",
             "results/study/control/c/ckpt": "keep me too", "results/study/eval_cpu/table1.md": "table",
             "results/NOTES.md": "notes", "benchmarks/results/h100.jsonl": "{}", "benchmarks/train.py": "b"}
    for name, text in files.items():
        (repo / name).parent.mkdir(parents=True, exist_ok=True)
        (repo / name).write_text(text)
    _git(repo.parent, "init", "-q", str(repo))
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    return repo, files


def _run(repo, *args):
    return subprocess.run(["bash", str(SCRIPT), *args], cwd=repo, capture_output=True, text=True, timeout=60)


def test_trim_keeps_code_and_the_kept_folders_and_restore_brings_the_rest_back(tmp_path):
    repo, files = _repo(tmp_path)
    (repo / "results/new.txt").write_text("new!")  # untracked: never removed
    result = _run(repo, "trim")
    assert result.returncode == 0, result.stdout + result.stderr
    assert (repo / "results/new.txt").read_text() == "new!"
    present = {name for name in files if (repo / name).exists()}
    assert present == {"mjx_gait/env.py", "benchmarks/train.py", "results/study/weakness/w/ckpt",
                       "results/study/control/c/ckpt"}
    # What a call carries: code (4 + 1), the kept folders (7 + 11) and the untracked file (4).
    assert "now 27 bytes" in result.stdout
    assert "already trimmed" in _run(repo, "trim").stdout  # a second trim would lose the list
    result = _run(repo, "restore")
    assert result.returncode == 0, result.stdout + result.stderr
    assert all((repo / name).read_text() == text for name, text in files.items())
    assert _git(repo, "status", "--porcelain") == "?? results/new.txt\n"


def test_trim_with_other_kept_folders(tmp_path):
    repo, files = _repo(tmp_path)
    assert _run(repo, "trim", "results/study/eval_cpu/").returncode == 0
    assert (repo / "results/study/eval_cpu/table1.md").exists()
    assert not (repo / "results/study/weakness/w/ckpt").exists()
    _run(repo, "restore")
    assert (repo / "results/study/weakness/w/ckpt").read_text() == "keep me"


def test_trim_refuses_uncommitted_changes_and_touches_nothing(tmp_path):
    repo, files = _repo(tmp_path)
    (repo / "results/NOTES.md").write_text("notes, edited")
    result = _run(repo, "trim")
    assert result.returncode == 1 and "results/NOTES.md" in result.stdout
    assert (repo / "results/NOTES.md").read_text() == "notes, edited"
    assert all((repo / name).exists() for name in files)


def test_restore_leaves_out_what_a_later_commit_removed(tmp_path):
    repo, files = _repo(tmp_path)
    assert _run(repo, "trim").returncode == 0
    _git(repo, "rm", "-q", "--cached", "results/NOTES.md")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "drop the notes")
    result = _run(repo, "restore")
    assert result.returncode == 0, result.stdout + result.stderr
    assert not (repo / "results/NOTES.md").exists()
    assert (repo / "results/study/eval_cpu/table1.md").read_text() == "table"
    assert "nothing to restore" in _run(repo, "restore").stdout
