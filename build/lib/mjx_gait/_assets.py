"""Locate files in the project's assets/ folder (shipped as the mjx_gait.assets package)."""

from importlib import resources
from pathlib import Path

_SOURCE_TREE = Path(__file__).resolve().parents[1] / "assets"


def asset_path(name: str) -> Path:
    """Return the path of `name` in assets/, from a source checkout or an installed wheel."""
    candidate = _SOURCE_TREE / name
    if candidate.exists():
        return candidate
    installed = Path(str(resources.files("mjx_gait.assets").joinpath(name)))
    if installed.exists():
        return installed
    raise FileNotFoundError(f"asset {name!r} not found in {_SOURCE_TREE} or the installed mjx_gait.assets")
