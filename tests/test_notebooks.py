"""The notebooks are committed clean; each runs end to end at the tiny size in its own test file
(tests/test_notebook_01_model_and_env.py, ..._02_train.py, ..._03_study.py; how: tests/notebook_run.py).
"""

import pytest
from notebook_run import KERNEL, NOTEBOOKS, ROOT

nbformat = pytest.importorskip("nbformat")


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_is_committed_without_outputs(name):
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, f"{name} has no code cells"
    assert all(c.outputs == [] and c.execution_count is None for c in code), (
        f"{name} is committed with outputs"
    )
    assert nb.metadata.kernelspec.name == KERNEL


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "notebooks").glob("*.ipynb")))
def test_every_notebook_has_its_execution_test(name):
    assert name in NOTEBOOKS and (ROOT / "tests" / f"test_notebook_{name}.py").is_file()
