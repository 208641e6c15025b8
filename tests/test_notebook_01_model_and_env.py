"""notebooks/01_model_and_env.ipynb runs end to end at the tiny size (tests/notebook_run.py)."""

from notebook_run import execute_at_tiny_size, kernel  # noqa: F401  (kernel: a fixture)


def test_notebook_executes_at_tiny_size(kernel, tmp_path, monkeypatch):  # noqa: F811
    text, images = execute_at_tiny_size("01_model_and_env", kernel, tmp_path, monkeypatch)
    assert images, "01_model_and_env displayed no figure"
