"""benchmarks.exo_probe's arguments (the probe itself is a CPU minute per torque: results/NOTES.md)."""

from pathlib import Path

import pytest

from benchmarks import exo_probe

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_torques_parse_and_bad_ones_are_named():
    assert exo_probe.parse_torques("0,-10,-25.5") == [0.0, -10.0, -25.5]
    with pytest.raises(SystemExit, match=r"--torques \[10.0\]: the exo gives plantarflexion only"):
        exo_probe.parse_torques("0,10")
    with pytest.raises(SystemExit, match="--torques '0,x': give comma-separated"):
        exo_probe.parse_torques("0,x")


@pytest.mark.skipif(not (RESULTS / "baseline").is_dir(), reason="no committed baseline")
def test_a_run_without_an_exo_is_refused_by_name():
    with pytest.raises(SystemExit, match="its env has no exo"):
        exo_probe.probe(RESULTS / "baseline", [0.0])
