"""Tests of mjx_gait.figures and mjx_gait.paper: paper constants and figure files."""

import csv

import numpy as np
import pytest
from test_results import fake_result

from mjx_gait import figures, paper
from mjx_gait.paper import Condition

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_conditions_and_paper_constants():
    c = Condition(0.5, exo=True)
    assert c.label == "alpha=0.50+exo" and Condition.parse(c.label) == c
    assert Condition(np.float32(0.75)) == Condition(0.75)
    assert c.paper_label == "50% strength + Exo (alpha=0.5)" and c.short_label == "50%+Exo"
    assert set(paper.TABLE1) == set(paper.CONDITIONS) and len(paper.CONDITIONS) == 5
    # Spot checks against the printed Table 1 (hip, knee, ankle order).
    assert paper.TABLE1[Condition(0.25)].si_pct == (7.1, 29.6, -47.1)
    assert paper.TABLE1[c].peak_force_sd == (117.0, 132.8)
    assert [paper.WALKING_SPEED[Condition(a)] for a in (1.0, 0.75, 0.5, 0.25)] == [1.07, 1.05, 0.99, 0.85]
    with pytest.raises(ValueError):
        Condition.parse("alpha=half")


def _is_png(path):
    return path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


def test_figures_write_pngs(tmp_path):
    sweep = [fake_result(Condition(a), rom_si=(0.0, 0.1, -0.5 * (1 - a))) for a in (1.0, 0.75, 0.5, 0.25)]
    with_exo = fake_result(Condition(0.5, True), exo=True)
    outputs = {
        "fig2.png": lambda p: figures.plot_joint_angles(sweep, p),
        "fig3.png": lambda p: figures.plot_stance_force(sweep, p),
        "fig4.png": lambda p: figures.plot_exo_comparison(sweep[2], with_exo, p),
        "fig5.png": lambda p: figures.plot_exo_torque(with_exo, p),
        "sweep.png": lambda p: figures.plot_alpha_sweep([*sweep, with_exo], p),
    }
    for name, plot in outputs.items():
        fig = plot(tmp_path / name)
        assert _is_png(tmp_path / name), name
        assert fig.axes, name
    assert len(figures.plot_joint_angles(sweep).axes) == 12  # 4 alphas x (hip, knee, ankle)
    with pytest.raises(ValueError, match="no exo torque"):
        figures.plot_exo_torque(sweep[0])


def test_figures_are_palette_pngs_that_look_like_the_full_colour_render(tmp_path):
    """Figures are written with at most 256 colours (`figures.save_png`): the same picture, pixel for pixel
    within a few levels of 255, in a fraction of the bytes of matplotlib's RGBA file."""
    import io

    from PIL import Image

    sweep = [fake_result(Condition(a), rom_si=(0.0, 0.1, -0.5 * (1 - a))) for a in (1.0, 0.75, 0.5, 0.25)]
    fig = figures.plot_joint_angles(sweep, tmp_path / "fig2.png")
    full = io.BytesIO()
    fig.savefig(full, format="png", dpi=150)
    reference = np.asarray(Image.open(io.BytesIO(full.getvalue())).convert("RGB"), dtype=float)
    written = Image.open(tmp_path / "fig2.png")
    assert written.mode == "P" and len(written.getcolors(256)) <= 256
    pixels = np.asarray(written.convert("RGB"), dtype=float)
    assert pixels.shape == reference.shape  # same size: the dpi went through
    error = np.abs(pixels - reference)
    assert error.mean() < 0.5 and np.percentile(error, 99.9) < 20
    assert (tmp_path / "fig2.png").stat().st_size < 0.6 * len(full.getvalue())


def test_learning_curves_from_rows_and_csv(tmp_path):
    rows = [{"env_steps": 1000 * i, "reward": 0.1 * i, "episode_length": 10 * i} for i in range(5)]
    path = tmp_path / "log.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    fig = figures.plot_learning_curves({"rows": rows, "csv": path}, tmp_path / "learning.png")
    assert _is_png(tmp_path / "learning.png")
    line = fig.axes[0].lines[1]  # the CSV run, reward panel
    np.testing.assert_allclose(line.get_ydata(), [0.0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(line.get_xdata(), [0, 1000, 2000, 3000, 4000])
