"""notebooks/03_study.ipynb runs end to end at the tiny size (tests/notebook_run.py); its unassisted
zero-policy evaluation is tests/test_evaluate.py's, found in the compilation cache where that ran first."""

from notebook_run import execute_at_tiny_size, kernel  # noqa: F401  (kernel: a fixture)


def test_notebook_executes_at_tiny_size(kernel, tmp_path, monkeypatch):  # noqa: F811
    text, images = execute_at_tiny_size("03_study", kernel, tmp_path, monkeypatch)
    assert images, "03_study displayed no figure"
    assert "NOTE: no study checkpoint" in text  # the fallback says so
