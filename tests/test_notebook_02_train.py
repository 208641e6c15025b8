"""notebooks/02_train.ipynb runs end to end at the tiny size (tests/notebook_run.py)."""

import re

from notebook_run import execute_at_tiny_size, kernel  # noqa: F401  (kernel: a fixture)


def test_notebook_executes_at_tiny_size(kernel, tmp_path, monkeypatch):  # noqa: F811
    text, images = execute_at_tiny_size("02_train", kernel, tmp_path, monkeypatch)
    assert images, "02_train displayed no figure"
    # The reloaded checkpoint acts as the trained state did.
    difference = re.search(r"max \|trained - reloaded\| = (\S+)", text)
    assert difference is not None and float(difference.group(1)) < 1e-5
