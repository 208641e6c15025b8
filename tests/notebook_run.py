"""Running a notebook of `notebooks/` at the tiny size, for tests/test_notebook_*.py (one file per notebook,
so that xdist's `--dist loadfile` runs them on different workers, each in minutes on 2 CPU cores).

Each notebook is executed with nbclient in a `python3` kernel of this interpreter (a kernelspec for it is
installed into a temporary folder where the one found would start another Python), with
MJX_GAIT_NOTEBOOK_SIZE=tiny, MPLBACKEND=Agg, the repository's `.jax_cache` (shared with the other tests,
tests/conftest.py: 03_study repeats tests/test_evaluate.py's evaluation, so it finds it compiled), outputs
in a temporary folder, and an empty study folder (so 03 takes its zero-policy path whatever `runs/` holds).
A cell that raises fails the test. The executed notebook is never written back.
"""

import os
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = ("01_model_and_env", "02_train", "03_study")
KERNEL = "python3"
CELL_TIMEOUT_S = 900  # compiling mjx programs takes one to four minutes each on 2 shared CPU cores


def _runs_this_python(argv: list[str]) -> bool:
    # jupyter_client replaces a bare "python"/"python3"/"pythonX.Y" with sys.executable.
    bare = {"python", f"python{sys.version_info[0]}", "python{}.{}".format(*sys.version_info[:2])}
    return bool(argv) and (argv[0] in bare or os.path.abspath(argv[0]) == os.path.abspath(sys.executable))


@pytest.fixture(scope="module")
def kernel(tmp_path_factory):
    """The name of a kernelspec that starts this interpreter (installed for it where missing)."""
    pytest.importorskip("ipykernel")
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    with pytest.MonkeyPatch.context() as mp:
        try:
            usable = _runs_this_python(KernelSpecManager().get_kernel_spec(KERNEL).argv)
        except NoSuchKernel:
            usable = False
        if not usable:
            from ipykernel import kernelspec

            prefix = tmp_path_factory.mktemp("kernelspec")
            kernelspec.install(kernel_name=KERNEL, prefix=str(prefix))
            # JUPYTER_PATH comes first in the kernelspec search path.
            paths = [str(prefix / "share" / "jupyter"), os.environ.get("JUPYTER_PATH", "")]
            mp.setenv("JUPYTER_PATH", os.pathsep.join(p for p in paths if p))
        assert _runs_this_python(KernelSpecManager().get_kernel_spec(KERNEL).argv)
        yield KERNEL


def execute_at_tiny_size(name: str, kernel: str, tmp_path: Path, monkeypatch) -> tuple[str, list[dict]]:
    """Execute notebook `name`; (its printed text, the PNG outputs it displayed)."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("MJX_GAIT_NOTEBOOK_SIZE", "tiny")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv(
        "JAX_COMPILATION_CACHE_DIR", os.environ.get("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    )
    monkeypatch.setenv("MJX_GAIT_NOTEBOOK_OUTPUT", str(tmp_path / "out"))
    (tmp_path / "no_study").mkdir()
    monkeypatch.setenv("MJX_GAIT_STUDY_DIR", str(tmp_path / "no_study"))
    path = ROOT / "notebooks" / f"{name}.ipynb"
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        kernel_name=kernel,
        timeout=CELL_TIMEOUT_S,
        startup_timeout=120,
        resources={"metadata": {"path": str(path.parent)}},
    )
    started = time.perf_counter()
    client.execute()  # raises CellExecutionError, naming the cell, if any cell fails
    print(f"{name}: executed in {time.perf_counter() - started:.0f} s")

    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    return text, images
