"""benchmarks.force_sampling: the sampling, filter and stance arithmetic on synthetic forces."""

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from benchmarks import force_sampling as fs

FS = 1200.0  # physics rate; 4 substeps per evaluation sample, 40 per control step


def butterworth_spike_gain(fs: float, cutoff: float, order: int) -> float:
    """What a zero-phase Butterworth low-pass keeps of a 1-sample spike: the cascade's impulse response at
    lag 0, sum h[n]^2 = (1/pi) int_0^pi |H(w)|^2 dw (Parseval), with the bilinear design's
    |H|^2 = 1 / (1 + (tan(w/2) / tan(pi fc/fs))^(2N))."""
    w = np.linspace(0.0, np.pi, 400_001)
    a = math.tan(math.pi * cutoff / fs)
    return float(np.trapezoid(1.0 / (1.0 + (np.tan(w / 2) / a) ** (2 * order)), w) / np.pi)


def test_spike_gain_matches_the_analog_closed_form():
    # The analog limit: (2 fc/fs) (pi/2N) / sin(pi/2N), 0.03421 at 20 Hz, 1200 Hz, N = 4; the bilinear
    # warp at fc/fs = 1/60 moves it by 0.02 %.
    closed = 2 * 20 / FS * (math.pi / 8) / math.sin(math.pi / 8)
    assert closed == pytest.approx(0.034206, abs=1e-6)
    assert butterworth_spike_gain(FS, 20.0, 4) == pytest.approx(closed, rel=5e-4)


def test_lowpass_keeps_a_plateau_and_attenuates_a_one_sample_spike_by_the_computed_gain():
    x = np.full(4800, 800.0)
    np.testing.assert_allclose(fs.lowpass(x, FS, 20.0, 4), 800.0, atol=1e-9)
    x[2400] += 1600.0
    y = fs.lowpass(x, FS, 20.0, 4)
    gain = butterworth_spike_gain(FS, 20.0, 4)
    assert y.argmax() == 2400  # zero phase: the peak stays where the spike was
    assert y[2400] == pytest.approx(800.0 + 1600.0 * gain, rel=1e-6)  # 854.7 N of 2400
    # A lower cutoff keeps less, in proportion (the gain is about 2 fc / fs).
    y10 = fs.lowpass(x, FS, 10.0, 4)
    assert y10[2400] - 800.0 == pytest.approx(1600.0 * butterworth_spike_gain(FS, 10.0, 4), rel=1e-6)
    assert (y10[2400] - 800.0) / (y[2400] - 800.0) == pytest.approx(0.5, abs=0.01)


def test_sample_index_is_the_last_substep_of_each_block():
    np.testing.assert_array_equal(fs.sample_index(12, 4), [3, 7, 11])
    np.testing.assert_array_equal(fs.sample_index(120, 40), [39, 79, 119])


@pytest.mark.parametrize(
    ("spike", "expect_300", "expect_30", "expect_post"),
    [
        (201, 800.0, 800.0, 800.0),  # 201 % 4 = 1: between evaluation samples; inside the first 100 ms
        (203, 3000.0, 800.0, 800.0),  # 203 % 4 = 3: an evaluation sample, not a control-step end
        (239, 3000.0, 3000.0, 3000.0),  # 239 % 40 = 39: every sampling sees it; 115.8 ms after strike
    ],
)
def test_stance_peaks_of_each_sampling(spike, expect_300, expect_30, expect_post):
    force = np.zeros(1200)
    force[100:701] = 800.0  # a stance of 601 samples, windowed as the metrics window it
    force[spike] = 3000.0
    out = fs.stance_table(force, [99.05], [700.95], n_substeps=40, record_every=4, fs=FS, impact_s=0.1,
                          body_weight=1000.0)
    assert out["1200Hz"][0] == 3000.0
    assert out["300Hz"][0] == expect_300
    assert out["30Hz"][0] == expect_30
    assert out["post_impact_1200Hz"][0] == expect_post  # window [99.05 + 120, 700.95]
    post_at = spike if expect_post == 3000.0 else 220  # else the first plateau sample in the window
    assert out["post_impact_phase_1200Hz"][0] == pytest.approx((post_at - 99.05) / (700.95 - 99.05))
    assert out["stance_mean"][0] == pytest.approx((800.0 * 601 + 2200.0) / 601)
    assert out["phase_1200Hz"][0] == pytest.approx((spike - 99.05) / (700.95 - 99.05))
    assert out["time_above_2bw"][0] == pytest.approx(1 / FS)  # the spike alone is above 2000 N
    # The filter smears the spike over about 1/(2 fc): below the raw peak, above the plateau.
    assert 800.0 < out["lowpass"][0] < 3000.0
    assert out["time_above_lowpass_peak"][0] == pytest.approx(1 / FS)


def test_a_window_without_samples_is_nan():
    peak, where = fs.window_peaks(np.arange(10.0), np.arange(3, 40, 4), [4.0], [6.5])
    assert np.isnan(peak[0]) and where[0] == -1


def test_analyze_uses_the_metrics_stances_and_reproduces_the_evaluation_peak():
    # Two legs, 5 s at 1200 Hz, body weight 800 N: stance 0.6 s at 1 BW every 1.0 s (left from 0.25 s,
    # right from 0.75 s) with a 1-sample spike of +9600 N 0.3 s into each stance, at a substep that is
    # neither an evaluation sample (index % 4 = 0) nor a control-step end (index % 40 = 20).
    bw, a = 800.0, 9600.0
    contact = np.zeros((1, 6000, 2))
    for leg, first in enumerate((300, 900)):
        for s0 in range(first, 6000, 1200):  # the right leg's last stance runs past the end
            contact[0, s0:s0 + 720, leg] = bw
            if s0 + 360 < 6000:
                contact[0, s0 + 360, leg] += a
    env = SimpleNamespace(config=SimpleNamespace(min_pelvis_height=0.65, sim_dt=1 / FS, n_substeps=40),
                          body_weight=bw)
    out = {"env": env, "contact": contact, "angles": np.zeros((1, 6000, 2, 3)),
           "pelvis_z": np.ones((1, 6000)), "diverged": np.zeros(1, bool)}
    result = fs.analyze(out, 4, 20.0, 4, 0.1)
    assert result["valid_envs"] == 1 and result["fell"] == 0
    gain = butterworth_spike_gain(FS, 20.0, 4)
    for leg in ("left", "right"):
        r = result["legs"][leg]
        # Heel strikes at or after 2 s with a next one inside the trace: 2.25 and 3.25 s (left), 2.75 and
        # 3.75 s (right).
        assert r["n_stances"] == 2
        assert r["peak_N"]["1200Hz"]["mean"] == bw + a
        assert r["peak_N"]["1200Hz"]["bw"] == pytest.approx(13.0)
        assert r["peak_N"]["300Hz"]["mean"] == bw and r["peak_N"]["30Hz"]["mean"] == bw
        assert r["peak_over_1200Hz"]["300Hz"] == pytest.approx(1 / 13)
        # 300 ms from either edge the plateau's steps have rung out: the spike's gain alone.
        assert r["peak_N"]["lowpass"]["mean"] == pytest.approx(bw + a * gain, rel=2e-3)
        assert r["stance_mean_N"]["mean"] == pytest.approx(bw + a / 720)
        assert r["peak_phase_pct"]["1200Hz"] == pytest.approx(100 * (360 + 0.95) / (719 + 1.9))
    e = result["evaluation_300hz"]
    assert e["n_cycles"] == [2, 2] and e["peak_force_mean_N"] == pytest.approx([bw, bw])


def _sampled(tmp_path, name, alpha, exo, peaks):
    """A force_sampling JSON with the given {measure: (left, right)} peaks and its run's config."""
    run = tmp_path / "runs" / name
    run.mkdir(parents=True)
    (run / "run_config.json").write_text(json.dumps({"env": {"alpha": alpha, "exo": exo}}))
    legs = {leg: {"peak_N": {"300Hz": {"mean": peaks["raw"][k]}, "lowpass": {"mean": peaks["low"][k]}},
                  "post_impact_peak_N": {"lowpass": {"mean": peaks["post"][k]}}}
            for k, leg in enumerate(fs.LEGS)}
    out = tmp_path / "sampled" / f"{name}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"checkpoint": str(run), "alpha": alpha, "n_envs": 32, "legs": legs}))


def test_summary_groups_by_condition_and_checks_the_left_shift_by_the_study_rule(tmp_path):
    # raw: the left share falls at 0.5 (breaks the rule); post: it rises 0.5 -> 0.6 -> 0.75 (holds).
    _sampled(tmp_path, "a1_s0", 1.0, False, {"raw": (600, 400), "low": (500, 500), "post": (500, 500)})
    _sampled(tmp_path, "a1_s1", 1.0, False, {"raw": (600, 400), "low": (500, 500), "post": (500, 500)})
    _sampled(tmp_path, "a075", 0.75, False, {"raw": (700, 300), "low": (500, 500), "post": (600, 400)})
    _sampled(tmp_path, "a05", 0.5, False, {"raw": (500, 500), "low": (500, 500), "post": (750, 250)})
    _sampled(tmp_path, "exo", 0.5, True, {"raw": (500, 500), "low": (500, 500), "post": (900, 100)})
    text = fs.summarize_dir(tmp_path / "sampled").read_text()
    lines = text.splitlines()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in lines if line.startswith("| alpha")}
    assert set(rows) == {"alpha=1.00", "alpha=0.75", "alpha=0.50", "alpha=0.50+exo"}
    assert "| alpha=1.00 | 2 | 600 ± 0 / 400 ± 0 | 0.600 |" in rows["alpha=1.00"]
    assert rows["alpha=0.50"].endswith("| 750 / 250 | 0.750 |")  # one seed: no interval
    assert rows["alpha=0.50+exo"].endswith("| 900 / 100 | 0.900 |")  # the exo row stays out of the rule
    verdicts = dict(line.strip("| ").split(" | ") for line in lines[-3:])
    assert verdicts == {"300 Hz peak (Table 1)": "does not hold", "low-passed peak": "does not hold",
                        "post-impact low-passed peak": "holds"}


COMMITTED = Path(__file__).resolve().parents[1] / "results" / "study" / "force_sampling_cpu"


@pytest.mark.skipif(not (COMMITTED / "summary.md").is_file(), reason="no committed force_sampling runs")
def test_committed_runs_reproduce_the_study_evaluation_and_their_summary(tmp_path):
    # Each run's own 300 Hz pass (its trace recorded every substep, then every 4th taken) against the
    # study's evaluation of the same checkpoint, envs and resets (seeds.json): an independent path to
    # Table 1's peak force.
    seeds = json.loads((COMMITTED.parents[0] / "eval_cpu" / "seeds.json").read_text())
    by_source = {e["source"]: e["peak_force_mean"] for entries in seeds.values() for e in entries}
    runs = sorted(COMMITTED.glob("*_32x20.json"))
    assert len(runs) == 15  # 5 conditions x 3 seeds
    for path in runs:
        result = json.loads(path.read_text())
        assert result["n_envs"] == 32 and result["seconds"] == pytest.approx(20.0)
        ours = result["evaluation_300hz"]["peak_force_mean_N"]
        assert ours == pytest.approx(by_source[result["checkpoint"]], rel=1e-4), path.name
        for leg in fs.LEGS:  # the 300 Hz peaks over the same stances, read off the 1200 Hz trace
            assert result["legs"][leg]["peak_N"]["300Hz"]["mean"] <= result["legs"][leg]["peak_N"]["1200Hz"][
                "mean"]
    for path in runs:
        (tmp_path / path.name).write_bytes(path.read_bytes())
    assert fs.summarize_dir(tmp_path).read_text() == (COMMITTED / "summary.md").read_text()
