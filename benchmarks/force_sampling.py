"""Peak contact force against its sampling: is Table 1's peak an impact spike or a sustained load?

    python -m benchmarks.force_sampling --checkpoint results/study/control/weakness_1.00_seed0 \
        --n-envs 32 --seconds 20 --out results/study/force_sampling_cpu/control_weakness_1.00_seed0_32x20.json

The checkpoint's deterministic policy walks as in evaluation (`mjx_gait.evaluate`, `study`): fresh resets
from `jax.random.split(PRNGKey(seed), n_envs)`, the env at alpha 1 with the run's right-leg strength as a
batched model parameter (`evaluate.vmap_strengths`), no reset when an episode ends, impl="jax"; but the
trace is recorded at every physics substep (`EnvConfig.record_every=1`: 1200 Hz). Stance phases are the
metrics' own (`metrics.detect_gait_events` on the 1200 Hz trace: heel strike at or after 2 s, the 300 ms
and swing rules), the same windows for every sampling. Per leg and stance, the peak of the vertical contact
force (foot + toes) sampled at
- `1200Hz`: every substep;
- `300Hz`: every 4th substep (substep 4 i + 3: what evaluation records at record_every=4);
- `30Hz`: the last substep of each control step (what the policy observes);
- `lowpass`: the 1200 Hz force after a zero-phase Butterworth low-pass (`--cutoff` 20 Hz, `--order` 4,
  run forward and backward: `scipy.signal.sosfiltfilt`, so the order of |H|^2 is 2 x 4);
and the mean force over stance (1200 Hz); the peaks of `1200Hz` and `lowpass` after the first
`--impact-ms` (100 ms) of stance, when the heel-strike transient is over; the time the 1200 Hz force spends
above the stance's `lowpass` peak and above 2 body weights (BW). Means and population SDs are over all
stances of the valid envs (neither fallen nor diverged, as in evaluation). `evaluation_300hz` is
`metrics.analyze_gait` of the 300 Hz trace itself, pooled as Table 1 pools: the peak force evaluation
would report for these envs.

    python -m benchmarks.force_sampling --summary results/study/force_sampling_cpu

reads every JSON there, groups them by condition (alpha, and the exo from each checkpoint's
run_config.json), and writes summary.md: per condition the seed means (and a 95 % Student t interval over
seeds) of the evaluation's 300 Hz peak, the low-passed peak and the post-impact low-passed peak, each leg,
the left leg's share of each (per seed, then the mean, as the study's directions take it), and whether
the paper's "peak force shifts to the left leg with weakness" holds for each measure by the study's own
rule (`results.check_directions`).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

LEGS = ("left", "right")
SAMPLINGS = ("1200Hz", "300Hz", "30Hz", "lowpass")
POST = ("post_impact_1200Hz", "post_impact_lowpass")


def lowpass(x, fs: float, cutoff: float = 20.0, order: int = 4, axis: int = 0) -> np.ndarray:
    """Zero-phase Butterworth low-pass of x along `axis` (`sosfiltfilt`, scipy's default odd padding)."""
    from scipy import signal

    sos = signal.butter(order, cutoff, btype="low", fs=fs, output="sos")
    return signal.sosfiltfilt(sos, np.asarray(x, float), axis=axis)


def sample_index(n: int, stride: int) -> np.ndarray:
    """Indices of the last substep of each block of `stride` in a trace of n substeps."""
    return np.arange(stride - 1, n, stride)


def window_peaks(values, index, h0, to):
    """Per window [C]: max of `values` whose substep `index` is in [h0, to] (fractional substeps, as in
    `metrics._peak_in_stance`) and the index where it is; NaN, -1 where no sample falls inside."""
    values, index = np.asarray(values, float), np.asarray(index)
    inside = (index[None] >= np.asarray(h0)[:, None]) & (index[None] <= np.asarray(to)[:, None])
    masked = np.where(inside, values[None], -np.inf)
    arg = masked.argmax(axis=1)
    some = inside.any(axis=1)
    return np.where(some, masked.max(axis=1), np.nan), np.where(some, index[arg], -1)


def stance_table(force, h0, to, *, n_substeps: int, record_every: int, fs: float, cutoff: float = 20.0,
                 order: int = 4, impact_s: float = 0.1, body_weight: float = math.inf) -> dict:
    """Per-stance values of one leg's 1200 Hz force [T] over stances [h0, to] (substeps, [C]): the peak of
    each sampling, the 1200 Hz mean over stance, the peak phases (fraction of stance) of `1200Hz` and
    `lowpass`, their peaks and phases after the first `impact_s` of stance (`post_impact_*`), the time (s) the
    1200 Hz force spends above the stance's `lowpass` peak and above 2 body weights."""
    force = np.asarray(force, float)
    h0, to = np.asarray(h0, float), np.asarray(to, float)
    every = np.arange(force.shape[0])
    filtered = lowpass(force, fs, cutoff, order)
    signals = {
        "1200Hz": (force, every),
        "300Hz": (force[sample_index(len(force), record_every)], sample_index(len(force), record_every)),
        "30Hz": (force[sample_index(len(force), n_substeps)], sample_index(len(force), n_substeps)),
        "lowpass": (filtered, every),
    }
    out, where = {}, {}
    for name, (values, index) in signals.items():
        out[name], where[name] = window_peaks(values, index, h0, to)
    inside = (every[None] >= h0[:, None]) & (every[None] <= to[:, None])
    out["stance_mean"] = (inside * force).sum(1) / np.maximum(inside.sum(1), 1)
    for name in ("1200Hz", "lowpass"):
        out[f"phase_{name}"] = (where[name] - h0) / (to - h0)
        # What the foot carries once the heel-strike transient is over.
        out[f"post_impact_{name}"], at = window_peaks(signals[name][0], every, h0 + impact_s * fs, to)
        out[f"post_impact_phase_{name}"] = np.where(at >= 0, (at - h0) / (to - h0), np.nan)
    out["time_above_lowpass_peak"] = (inside & (force[None] > out["lowpass"][:, None])).sum(1) / fs
    out["time_above_2bw"] = (inside & (force[None] > 2.0 * body_weight)).sum(1) / fs
    return out


def _stats(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]  # a post-impact window can be empty
    return {"mean": float(x.mean()), "std": float(x.std())} if x.size else {"mean": math.nan, "std": math.nan}


def summarize(contact, heel_strike, toe_off, mask, valid, *, body_weight: float, sim_dt: float,
              n_substeps: int, record_every: int, cutoff: float, order: int, impact_s: float) -> dict:
    """Per leg, pooled over the stances of valid envs: contact [B, T, 2] (N, every substep), heel_strike,
    toe_off [B, 2, C] (s, `detect_gait_events` of that trace), mask [B, 2, C], valid [B]."""
    fs = 1.0 / sim_dt
    legs = {}
    for k, leg in enumerate(LEGS):
        rows = []
        for b in np.flatnonzero(valid):
            m = np.asarray(mask[b, k], bool)
            if m.any():
                rows.append(stance_table(contact[b, :, k], heel_strike[b, k][m] * fs, toe_off[b, k][m] * fs,
                                         n_substeps=n_substeps, record_every=record_every, fs=fs,
                                         cutoff=cutoff, order=order, impact_s=impact_s,
                                         body_weight=body_weight))
        cat = {key: np.concatenate([r[key] for r in rows]) if rows else np.zeros(0) for key in
               (*SAMPLINGS, *POST, "stance_mean", "phase_1200Hz", "phase_lowpass", "post_impact_phase_1200Hz",
                "post_impact_phase_lowpass", "time_above_lowpass_peak", "time_above_2bw")}
        peak = {s: {**_stats(cat[s]), "bw": _stats(cat[s] / body_weight)["mean"]} for s in SAMPLINGS}
        legs[leg] = {
            "n_stances": int(cat["1200Hz"].size),
            "peak_N": peak,
            "peak_over_1200Hz": {s: peak[s]["mean"] / peak["1200Hz"]["mean"] for s in SAMPLINGS},
            "post_impact_peak_N": {s.removeprefix("post_impact_"): {**_stats(cat[s]),
                                                                   "bw": _stats(cat[s] / body_weight)["mean"]}
                                   for s in POST},
            "stance_mean_N": _stats(cat["stance_mean"]),
            "stance_mean_bw": _stats(cat["stance_mean"] / body_weight)["mean"],
            "peak_phase_pct": {s: 100 * _stats(cat[f"phase_{s}"])["mean"] for s in ("1200Hz", "lowpass")},
            "post_impact_peak_phase_pct": {s: 100 * _stats(cat[f"post_impact_phase_{s}"])["mean"]
                                           for s in ("1200Hz", "lowpass")},
            "time_above_lowpass_peak_ms": 1000 * _stats(cat["time_above_lowpass_peak"])["mean"],
            "time_above_2bw_ms": 1000 * _stats(cat["time_above_2bw"])["mean"],
        }
    return legs


def rollout(checkpoint_path, n_envs: int, seconds: float, seed: int = 0) -> dict:
    """The evaluation rollout of a checkpoint with every substep recorded; host arrays and timings."""
    import jax
    import jax.numpy as jnp

    from mjx_gait import checkpoint, ppo
    from mjx_gait import env as env_lib
    from mjx_gait import evaluate as evaluate_lib

    net = checkpoint.restore_networks(checkpoint_path)
    alpha = net.run_config.env.alpha
    if not isinstance(alpha, int | float):
        raise SystemExit(f"--checkpoint {checkpoint_path}: a per-muscle alpha is not one of the conditions")
    config = dataclasses.replace(net.run_config.env, alpha=1.0, impl="jax", record_every=1)
    env = env_lib.GaitEnv(config)
    policy = ppo.make_policy(env, net.run_config.ppo)
    n_steps = max(1, round(seconds / config.ctrl_dt))
    keys = jax.random.split(jax.random.PRNGKey(seed), n_envs)

    def one(params, normalizer, key):
        def step(state, _):
            state, trace = env.step_with_trace(state, policy(params, normalizer, state.obs))
            return state, (trace.contact, trace.angles, trace.pelvis_pos[:, 2], state.metrics["nan"] > 0)

        _, (contact, angles, z, nan) = jax.lax.scan(step, env.reset(key), None, length=n_steps)
        flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731  [T, S, ...] -> [T * S, ...]
        return flat(contact), flat(angles), flat(z), nan.any()

    def run(params, normalizer, alphas, keys):
        with env.sized_for(keys.shape[0]):
            out = evaluate_lib.vmap_strengths(env, functools.partial(one, params, normalizer), alphas, keys)
        return jax.tree.map(lambda x: x[0], out)

    args = (net.params, net.normalizer, jnp.asarray([alpha], jnp.float32), keys)
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    contact, angles, z, diverged = jax.device_get(jax.block_until_ready(compiled(*args)))
    run_s = time.perf_counter() - t0
    return {"env": env, "alpha": float(alpha), "n_steps": n_steps, "contact": np.asarray(contact),
            "angles": np.asarray(angles), "pelvis_z": np.asarray(z), "diverged": np.asarray(diverged),
            "compile_s": compile_s, "run_s": run_s}


def analyze(out: dict, eval_record_every: int = 4, cutoff: float = 20.0, order: int = 4,
            impact_s: float = 0.1) -> dict:
    """`summarize` of a `rollout`, with the stance detection of `metrics` and evaluation's own 300 Hz
    numbers for the same envs."""
    import jax
    import jax.numpy as jnp

    from mjx_gait import metrics as metrics_lib
    from mjx_gait import results as results_lib

    env, contact, angles = out["env"], out["contact"], out["angles"]
    cfg = env.config
    batch = contact.shape[0]
    fell = (out["pelvis_z"] < cfg.min_pelvis_height).any(axis=1)
    valid = ~fell & ~out["diverged"]
    metrics_config = metrics_lib.MetricsConfig()

    def gait(every):
        pick = slice(every - 1, None, every)  # the last substep of each block, as `Trace` records
        return metrics_lib.GaitTrace.create(contact=contact[:, pick], angles=angles[:, pick],
                                            dt=jnp.full(batch, every * cfg.sim_dt),
                                            body_weight=jnp.full(batch, env.body_weight))

    events = jax.device_get(jax.jit(jax.vmap(functools.partial(metrics_lib.detect_gait_events,
                                                               config=metrics_config)))(gait(1)))
    mask = events.cycle_mask & valid[:, None, None]
    legs = summarize(contact, events.heel_strike, events.toe_off, mask, valid,
                     body_weight=env.body_weight, sim_dt=cfg.sim_dt, n_substeps=cfg.n_substeps,
                     record_every=eval_record_every, cutoff=cutoff, order=order, impact_s=impact_s)
    m = jax.device_get(jax.jit(jax.vmap(functools.partial(metrics_lib.compute_gait_metrics,
                                                          config=metrics_config)))(gait(eval_record_every)))
    ok = np.asarray(m.valid) & valid
    n = np.where(ok[:, None], m.n_cycles, 0)
    mean, std = results_lib.pool_mean_std(m.peak_force_mean, m.peak_force_std, n)
    return {
        "valid_envs": int(valid.sum()), "fell": int(fell.sum()), "diverged": int(out["diverged"].sum()),
        "legs": legs,
        "evaluation_300hz": {"peak_force_mean_N": [float(x) for x in mean],
                             "peak_force_std_N": [float(x) for x in std],
                             "n_cycles": [int(x) for x in n.sum(0)], "valid_envs": int(ok.sum())},
    }


def markdown(result: dict) -> str:
    lines = [f"{result['checkpoint']} (alpha {result['alpha']:g}): {result['valid_envs']}/{result['n_envs']} "
             f"envs x {result['seconds']:g} s, body weight {result['body_weight_N']:.0f} N; post-impact: "
             f"after the first {result['impact_ms']:g} ms of stance",
             "", "| leg | stances | " + " | ".join(f"peak {s} N (BW)" for s in SAMPLINGS)
             + " | post-impact 1200Hz / lowpass N (BW) at % stance | stance mean N (BW) "
             "| peak phase 1200Hz / lowpass % | above lowpass peak / 2 BW ms |",
             "|---" * (len(SAMPLINGS) + 6) + "|"]
    for leg, r in result["legs"].items():
        p, q, at = r["peak_N"], r["post_impact_peak_N"], r["post_impact_peak_phase_pct"]
        peaks = " | ".join(f"{p[s]['mean']:.0f}±{p[s]['std']:.0f} ({p[s]['bw']:.2f})" for s in SAMPLINGS)
        post = " / ".join(f"{q[s]['mean']:.0f} ({q[s]['bw']:.2f}) at {at[s]:.0f} %"
                          for s in ("1200Hz", "lowpass"))
        lines.append(f"| {leg} | {r['n_stances']} | {peaks} | {post} | {r['stance_mean_N']['mean']:.0f} "
                     f"({r['stance_mean_bw']:.2f}) | {r['peak_phase_pct']['1200Hz']:.0f} / "
                     f"{r['peak_phase_pct']['lowpass']:.0f} | {r['time_above_lowpass_peak_ms']:.1f} / "
                     f"{r['time_above_2bw_ms']:.1f} |")
    e = result["evaluation_300hz"]
    (ml, mr), (sl, sr) = e["peak_force_mean_N"], e["peak_force_std_N"]
    lines += ["", f"evaluation's own 300 Hz peak (analyze_gait): L {ml:.0f}±{sl:.0f} / R {mr:.0f}±{sr:.0f} N "
              "over {} / {} cycles".format(*e["n_cycles"])]
    if result.get("paper_peak_force_N"):
        lines.append("paper: L {:.0f} / R {:.0f} N".format(*result["paper_peak_force_N"]))
    return "\n".join(lines) + "\n"


# summary.md's measures: (label, where in a result's legs[leg]).
MEASURES = (
    ("300 Hz peak (Table 1)", ("peak_N", "300Hz")),
    ("low-passed peak", ("peak_N", "lowpass")),
    ("post-impact low-passed peak", ("post_impact_peak_N", "lowpass")),
)


def _condition(result: dict):
    from mjx_gait import checkpoint, paper

    # The checkpoint as given on the command line: from here, or from the checkout's root.
    where = [Path(result["checkpoint"]), Path(__file__).resolve().parents[1] / result["checkpoint"]]
    config = next((c for c in map(checkpoint.read_run_config, filter(Path.is_dir, where)) if c), None)
    if config is None:
        raise SystemExit(f"{result['checkpoint']}: no run config there, so its exo is unknown")
    return paper.Condition(result["alpha"], exo=bool(config["env"].get("exo", False)))


def _mean_ci(values) -> tuple[float, float | None]:
    from scipy import stats

    x = np.asarray(values, float)
    if x.size < 2:
        return float(x.mean()), None
    return float(x.mean()), float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))


def summarize_dir(folder) -> Path:
    """summary.md of every force_sampling JSON in `folder` (module docstring)."""
    from mjx_gait import results as results_lib

    folder = Path(folder)
    groups: dict = {}
    for path in sorted(folder.glob("*.json")):
        result = json.loads(path.read_text())
        if "legs" in result:
            groups.setdefault(_condition(result), []).append(result)
    if not groups:
        raise SystemExit(f"--summary {folder}: no force_sampling JSON there")
    order = sorted(groups, key=lambda c: (c.exo, -c.alpha))
    fmt = lambda m, h: f"{m:.0f}" + ("" if h is None else f" ± {h:.0f}")  # noqa: E731
    n_envs = ", ".join(sorted({str(r["n_envs"]) for g in groups.values() for r in g}))
    header = " | ".join(f"{label} L / R [N] | left share" for label, _ in MEASURES)
    lines = ["# Peak contact force by sampling and filter, per condition (mean over seeds ± 95 % CI)", "",
             f"From `python -m benchmarks.force_sampling` ({n_envs} envs per run). Left share: the mean over "
             "seeds of L / (L + R).", "", f"| condition | seeds | {header} |",
             "|---|---|" + "---|---|" * len(MEASURES)]
    shares: dict = {label: {} for label, _ in MEASURES}
    for cond in order:
        cells = []
        for label, (kind, name) in MEASURES:
            lr = [_mean_ci([r["legs"][leg][kind][name]["mean"] for r in groups[cond]]) for leg in LEGS]
            # As the study's directions: each seed's share, then their mean.
            share = float(np.mean([r["legs"]["left"][kind][name]["mean"] / sum(
                r["legs"][leg][kind][name]["mean"] for leg in LEGS) for r in groups[cond]]))
            shares[label][cond] = {"left_force_share": share}
            cells.append(f"{fmt(*lr[0])} / {fmt(*lr[1])} | {share:.3f}")
        lines.append(f"| {cond.label} | {len(groups[cond])} | " + " | ".join(cells) + " |")
    paper_share = {c: v["left_force_share"] for c, v in results_lib.paper_direction_values().items()}
    by_order = sorted(paper_share, key=lambda c: (c.exo, -c.alpha))
    lines += ["", "Paper's left share: " + ", ".join(f"{c.label} {paper_share[c]:.3f}" for c in by_order), "",
              f"| measure | {results_lib.WEAKNESS_DIRECTIONS[3][0]} |", "|---|---|"]
    word = {True: "holds", False: "does not hold", None: "not measured"}
    nan = {key: math.nan for _, key, _ in results_lib.WEAKNESS_DIRECTIONS}
    for label, values in shares.items():
        checked = results_lib.check_directions({c: {**nan, **v} for c, v in values.items()})
        lines.append(f"| {label} | {word[checked[3]['holds']]} |")
    out = folder / "summary.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.force_sampling",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", help="a run directory or checkpoint")
    parser.add_argument("--summary", metavar="DIR", help="instead: summary.md of the JSON results in DIR")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=6.0, help="simulated seconds per env")
    parser.add_argument("--seed", type=int, default=0, help="reset keys, as evaluate's --seed")
    parser.add_argument("--cutoff", type=float, default=20.0, help="low-pass cutoff, Hz")
    parser.add_argument("--order", type=int, default=4, help="Butterworth order (each pass)")
    parser.add_argument("--impact-ms", type=float, default=100.0,
                        help="ms after heel strike left out of the post-impact peaks")
    parser.add_argument("--out", help="write the JSON here")
    args = parser.parse_args(argv)
    if args.summary:
        path = summarize_dir(args.summary)
        print(path.read_text())
        return {"summary": str(path)}
    if not args.checkpoint:
        parser.error("give --checkpoint DIR (or --summary DIR)")
    if args.n_envs < 1 or not (math.isfinite(args.seconds) and args.seconds > 2.0):
        parser.error(f"--n-envs {args.n_envs} and --seconds {args.seconds}: need >= 1 env and > 2 s "
                     "(stances count from 2 s)")
    if not (0 < args.cutoff < 600 and args.order >= 1 and 0 <= args.impact_ms < 1000):
        parser.error(f"--cutoff {args.cutoff} must be in (0, 600) Hz, --order {args.order} >= 1 and "
                     f"--impact-ms {args.impact_ms} in [0, 1000)")
    if not Path(args.checkpoint).exists():
        parser.error(f"--checkpoint {args.checkpoint}: no such run directory or checkpoint")

    from benchmarks import _common
    from mjx_gait import metrics as metrics_lib
    from mjx_gait import paper

    out = rollout(args.checkpoint, args.n_envs, args.seconds, args.seed)
    env = out["env"]
    row = paper.TABLE1.get(paper.Condition(out["alpha"]))
    result = {
        "checkpoint": str(args.checkpoint), "alpha": out["alpha"], "n_envs": args.n_envs,
        "seconds": out["n_steps"] * env.config.ctrl_dt, "seed": args.seed,
        "body_weight_N": env.body_weight, "mass_kg": float(env.mj_model.body_mass.sum()),
        "sim_hz": 1.0 / env.config.sim_dt, "eval_record_every": 4, "control_hz": 1.0 / env.config.ctrl_dt,
        "filter": {"type": "butterworth low-pass, zero-phase (sosfiltfilt)", "order": args.order,
                   "cutoff_hz": args.cutoff},
        "steady_state_start_s": metrics_lib.MetricsConfig().steady_state_start, "impact_ms": args.impact_ms,
        **analyze(out, 4, args.cutoff, args.order, args.impact_ms / 1000),
        "paper_peak_force_N": list(row.peak_force_mean) if row else None,
        "timing": {"compile_s": out["compile_s"], "run_s": out["run_s"]},
        "environment": _common.environment(),
    }
    print(markdown(result))
    sys.stdout.flush()
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
