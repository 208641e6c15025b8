"""How a policy loads the leg joints' limits: is the knee held straight by muscles or by its end stop?

    python -m benchmarks.limits --checkpoint results/baseline [--n-envs 4] [--seconds 8] [--out DIR]
    python -m benchmarks.limits --variant benchmarks/sweeps/coact.json:lowact [--out DIR]
    python -m benchmarks.limits --checkpoint results/baseline --shift -0.25   # less co-activation

`--checkpoint` rolls out a checkpoint's deterministic policy; `--variant FILE:NAME` the fresh networks a
sweep variant's train command would start from, sampled as in training (impl="jax", from fresh resets,
each env counted until its own episode ends, a curriculum checkpoint under the tolerance it last trained
with, the first `--skip` seconds left out; the rollout is `benchmarks.termination`'s). At every visited
state native MuJoCo recomputes the constraint forces (`mj_forward`), and for each of the 10 tracked leg
joints the table gives how often its limit is active, the mean torque the limit applies, the mean
muscle torque (`qfrc_actuator`), and the angle range; then each muscle's mean control. A joint whose
limit is active nearly always while muscles push into it is locked on its end stop. `--out DIR` writes
limits.json and limits.md there (limits_<variant>.* for a variant; a `_shift<value>` suffix with --shift).
`--shift D` adds D to the human actor's output bias before the tanh (every muscle's mean action at
once): does the checkpoint's balance survive less co-activation? The mean episode length tells.

Over the same states it measures how far the human actor is from left-right symmetry (`mjx_gait.symmetry`):
the mean of ||mu(s) - M_a mu(M_s s)||^2 (what `--ppo mirror_coef` penalizes) and, per muscle, the mean
|excitation(s) - excitation of its partner in the mirror image| (0 for a mirror-symmetric policy).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from benchmarks import _common


def shift_head(params: dict, delta: float, agent: str = "human") -> dict:
    """`params` with `delta` added to `agent`'s action-head bias (the pre-tanh mean of every action)."""
    import jax

    from mjx_gait import networks

    params = jax.tree.map(lambda x: x, params)  # a copy: the caller's tree stays as it was
    mlp = params[agent]["params"]["mlp"]
    last = networks.output_layer(mlp)
    mlp[last] = {**mlp[last], "bias": mlp[last]["bias"] + delta}
    return params


def limit_torques(m, d, dofs: Sequence[int], joints: Sequence[int]) -> np.ndarray:
    """Per joint, the generalized force its own limit rows apply at `d` (after `mj_forward`): sum over
    the active joint-limit rows of that joint of J[row, dof] * efc_force[row]. 0 where none is active."""
    import mujoco

    out = np.zeros(len(joints))
    if d.nefc == 0:
        return out
    jac = np.zeros((d.nefc, m.nv))
    if mujoco.mj_isSparse(m):
        mujoco.mju_sparse2dense(jac, d.efc_J, d.efc_J_rownnz, d.efc_J_rowadr, d.efc_J_colind)
    else:
        jac[:] = d.efc_J.reshape(d.nefc, m.nv)
    is_limit = d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT
    for k, (joint, dof) in enumerate(zip(joints, dofs, strict=True)):
        rows = np.flatnonzero(is_limit & (d.efc_id[: d.nefc] == joint))
        out[k] = float(np.sum(jac[rows, dof] * d.efc_force[rows]))
    return out


def joint_loads(m, states: dict, joint_names: Sequence[str]) -> dict:
    """Limit and muscle torques of `joint_names` over host states {qpos, qvel, act, ctrl} `[N, ...]`."""
    import mujoco

    d = mujoco.MjData(m)
    joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in joint_names]
    if min(joints) < 0:
        missing = [n for n, j in zip(joint_names, joints, strict=True) if j < 0]
        raise ValueError(f"joints not in the model: {missing}")
    dofs = [int(m.jnt_dofadr[j]) for j in joints]
    qadr = [int(m.jnt_qposadr[j]) for j in joints]
    n = len(states["qpos"])
    limit, muscle, angle = np.zeros((n, len(joints))), np.zeros((n, len(joints))), np.zeros((n, len(joints)))
    for i in range(n):
        for key in ("qpos", "qvel", "act", "ctrl"):
            getattr(d, key)[:] = states[key][i]
        mujoco.mj_forward(m, d)
        limit[i] = limit_torques(m, d, dofs, joints)
        muscle[i] = d.qfrc_actuator[dofs]
        angle[i] = d.qpos[qadr]
    out = {}
    for k, name in enumerate(joint_names):
        active = limit[:, k] != 0
        out[name] = {
            "range": [float(x) for x in m.jnt_range[joints[k]]],
            "limit_active": float(active.mean()) if n else math.nan,
            "limit_torque_mean": float(limit[:, k].mean()) if n else math.nan,
            "muscle_torque_mean": float(muscle[:, k].mean()) if n else math.nan,
            "angle_min": float(angle[:, k].min()) if n else math.nan,
            "angle_max": float(angle[:, k].max()) if n else math.nan,
        }
    return out


def tracking_shortfall(errors: np.ndarray, joint_weights, scale: float, names: Sequence[str]) -> dict:
    """What each angle of eq. 4a costs over errors `[N, J]` (q - q_ref, rad): `kernel_mean`, the mean of
    sum_i w_i exp(-scale e_i^2) with w normalized (eq. 4a per unit dt), and `angles` {name: {rms, share}},
    share being w_i (1 - mean exp(-scale e_i^2)) over its sum: the part of the kernel's shortfall from 1
    that the angle accounts for (0 everywhere when nothing falls short)."""
    w = np.asarray(joint_weights, float) / np.sum(joint_weights)
    loss = w * (1.0 - np.exp(-scale * np.square(errors)).mean(axis=0))
    total = loss.sum()
    return {"kernel_mean": float(1.0 - total),
            "angles": {n: {"rms": float(np.sqrt(np.mean(np.square(errors[:, i])))),
                           "share": float(loss[i] / total) if total > 0 else 0.0}
                       for i, n in enumerate(names)}}


def mirror_residuals(env, ppo_config, params, normalizer, obs: dict) -> dict:
    """The human actor's distance from its mirror image over observations `obs` ({key: [N, ...]}):
    `loss`, the mean of ||mu(s) - M_a mu(M_s s)||^2 (raw action means, as `ppo`'s mirror loss), and
    `excitation_difference` {muscle: mean |excitation - mirrored excitation|} (excitation = (clip(a) + 1)
    / 2)."""
    import jax.numpy as jnp

    from mjx_gait import model as model_lib
    from mjx_gait import ppo as ppo_lib

    maps = env.mirror_maps()
    actor = ppo_lib.make_networks(env, ppo_config).actors["human"]
    normalize = ppo_lib._make_normalize(ppo_config)
    key = ppo_config.policy_obs_key
    obs = {k: jnp.asarray(v) for k, v in obs.items()}
    mean, _ = actor.apply(params["human"], normalize(normalizer, obs)[key])
    mirrored_obs = normalize(normalizer, {**obs, key: maps["obs"](obs[key])})[key]
    mirrored = maps["actions"]["human"](actor.apply(params["human"], mirrored_obs)[0])
    excitation = lambda a: (np.clip(np.asarray(a), -1.0, 1.0) + 1.0) / 2.0  # noqa: E731
    difference = np.abs(excitation(mean) - excitation(mirrored)).mean(axis=0)
    return {"loss": float(jnp.mean(jnp.sum((mean - mirrored) ** 2, axis=-1))),
            "excitation_difference": dict(zip(model_lib.MUSCLES, map(float, difference), strict=True))}


def _source(args):
    """(env, policy, params, normalizer, schedule, stochastic, PPO config) for --checkpoint or --variant."""
    import jax
    import jax.numpy as jnp
    from brax.training.acme import running_statistics

    from mjx_gait import _cli, checkpoint, train
    from mjx_gait import env as env_lib
    from mjx_gait import ppo as ppo_lib

    if args.checkpoint is not None:
        net = checkpoint.restore_networks(args.checkpoint)
        env = env_lib.GaitEnv(dataclasses.replace(net.run_config.env, impl="jax"))
        policy = ppo_lib.make_policy(env, net.run_config.ppo)
        params = shift_head(net.params, args.shift) if args.shift else net.params
        return env, policy, params, net.normalizer, net.metadata.get("schedule"), False, net.run_config.ppo
    path, _, name = args.variant.rpartition(":")
    variants = json.loads(Path(path).read_text())
    if name not in variants:
        raise SystemExit(f"--variant: {path} has no variant {name!r}; it has {', '.join(variants)}")
    argv = list(variants[name])
    if "--init-checkpoint" in argv:
        raise SystemExit(f"--variant {name!r} starts from a checkpoint: pass that checkpoint instead")
    targs = _cli.train_parser().parse_args([*argv, "--output-dir", "unused"])
    run = train._make_run_config(targs, train._ppo_config(targs, steps=None), "baseline", 1.0, False, None)
    env = env_lib.GaitEnv(dataclasses.replace(run.env, impl="jax"))
    params = ppo_lib.make_networks(env, run.ppo).init(jax.random.PRNGKey(args.seed))
    obs = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs
    normalizer = running_statistics.init_state({k: jnp.zeros(v.shape) for k, v in obs.items()})
    return env, ppo_lib.make_policy(env, run.ppo), params, normalizer, None, True, run.ppo


def markdown(result: dict) -> str:
    lines = [
        f"# Joint-limit loads of {result['source']}",
        "",
        f"{result['policy']}; {result['n_states']} states of {result['n_envs']} envs (impl=jax, the first "
        f"{result['skip_s']:g} s of each episode left out, each env until its own episode ends; "
        f"{_shift_text(result)}mean episode {result['episode_length_mean']:.1f} control steps). Torques in "
        "N·m, positive toward the joint's positive angle (knee: extension; hip: flexion, adduction, internal "
        "rotation; ankle: dorsiflexion).",
        "",
        "| joint | range (rad) | limit active | limit torque | muscle torque | angle (rad) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, j in result["joints"].items():
        lines.append(
            f"| {name} | [{j['range'][0]:+.2f}, {j['range'][1]:+.2f}] | {100 * j['limit_active']:.0f} % | "
            f"{j['limit_torque_mean']:+.1f} | {j['muscle_torque_mean']:+.1f} | "
            f"[{j['angle_min']:+.2f}, {j['angle_max']:+.2f}] |"
        )
    tracking = result.get("tracking")
    if tracking is not None:
        lines += ["", f"Eq. 4a's kernel over these states: {tracking['kernel_mean']:.3f} of 1. Share: what "
                  "each angle accounts for of the shortfall, under the run's w_i and scale.", "",
                  "| angle | RMS error (rad) | share |", "| --- | --- | --- |"]
        lines += [f"| {k} | {a['rms']:.3f} | {100 * a['share']:.0f} % |"
                  for k, a in tracking["angles"].items()]
    mirror = result.get("mirror")
    if mirror is None:
        lines += ["", "| muscle | mean control |", "| --- | --- |"]
        lines += [f"| {k} | {v:.2f} |" for k, v in result["muscle_ctrl_mean"].items()]
        return "\n".join(lines) + "\n"
    lines += ["", f"Mirror residual of the human actor (`--ppo mirror_coef`'s loss): {mirror['loss']:.3f}.",
              "",
              "| muscle | mean control | mean \\|excitation - mirror image's\\| |", "| --- | --- | --- |"]
    lines += [f"| {k} | {v:.2f} | {mirror['excitation_difference'][k]:.3f} |"
              for k, v in result["muscle_ctrl_mean"].items()]
    return "\n".join(lines) + "\n"


def _shift_text(result: dict) -> str:
    shift = result.get("shift", 0.0)
    return f"human action-head bias shifted by {shift:+g}, " if shift else ""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.limits", description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", help="run directory or checkpoint (its deterministic policy)")
    source.add_argument("--variant", help="FILE:NAME of a sweep file (the fresh networks, sampled)")
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=8.0, help="simulated seconds per env")
    parser.add_argument("--skip", type=float, default=2.0, help="seconds of each episode left out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--shift", type=float, default=0.0,
                        help="with --checkpoint: added to the human actor's output bias (pre-tanh)")
    parser.add_argument("--out", default=None, help="folder for limits.json and limits.md")
    return parser


def main(argv: Sequence[str] | None = None, compiler_options: dict | None = None) -> dict:
    """The CLI; `compiler_options`: XLA's for the rollout's program (e.g. a quicker compile for a test)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.n_envs < 1:
        parser.error(f"--n-envs must be a positive integer, got {args.n_envs}")
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        parser.error(f"--seconds must be a positive number, got {args.seconds}")
    if not (math.isfinite(args.skip) and 0 <= args.skip < args.seconds):
        parser.error(f"--skip must be in [0, --seconds={args.seconds:g}) s, got {args.skip}")
    if args.checkpoint is not None and not Path(args.checkpoint).exists():
        parser.error(f"--checkpoint {args.checkpoint!r} does not exist")
    if args.variant is not None and not Path(args.variant.rpartition(":")[0]).is_file():
        parser.error(f"--variant must be FILE:NAME of an existing sweep file, got {args.variant!r}")
    if not math.isfinite(args.shift):
        parser.error(f"--shift must be a finite number, got {args.shift}")
    if args.shift and args.checkpoint is None:
        parser.error(f"--shift {args.shift:g} needs --checkpoint: a variant sets its start with "
                     "network.initial_mean")

    import jax
    import mujoco

    from benchmarks import termination
    from mjx_gait import model as model_lib

    env, policy, params, normalizer, schedule, stochastic, ppo_config = _source(args)
    cfg = env.config
    n_steps = max(1, round(args.seconds / cfg.ctrl_dt))

    def record(state):
        d = state.pipeline_state
        q, q_ref = jax.vmap(env.tracked_angles)(d)  # record sees the batch
        return {"qpos": d.qpos, "qvel": d.qvel, "act": d.act, "ctrl": d.ctrl, "done": state.done,
                "obs": state.obs, "q_err": q - q_ref}

    out, alive = termination.policy_rollout(env, policy, params, normalizer, args.n_envs, n_steps, args.seed,
                                            stochastic, record, schedule, compiler_options)
    step_time = (np.arange(n_steps) + 1) * cfg.ctrl_dt
    keep = alive & (step_time >= args.skip)[:, None]  # [T, B]
    states = {k: out[k][keep] for k in ("qpos", "qvel", "act", "ctrl")}
    # The observation each visited state gives the policy, as the policy saw it at that step.
    seen = {k: v[keep] for k, v in out["obs"].items()}
    joints = joint_loads(env.mj_model, states, env.reference.joint_names)
    muscles = list(model_lib.MUSCLES)
    ids = [mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, name) for name in muscles]
    ctrl = states["ctrl"][:, ids]
    result = {
        "source": args.checkpoint or args.variant,
        "policy": "fresh networks, sampled as in training" if stochastic else "deterministic policy",
        "n_envs": args.n_envs,
        "seconds": n_steps * cfg.ctrl_dt,
        "skip_s": args.skip,
        "n_states": int(keep.sum()),
        "episode_ended": float(out["done"].any(0).mean()),
        "episode_length_mean": float(alive.sum(0).mean()),
        "shift": args.shift,
        "joints": joints,
        "muscle_ctrl_mean": {m: float(ctrl[:, i].mean()) if len(ctrl) else math.nan
                             for i, m in enumerate(muscles)},
        "mirror": mirror_residuals(env, ppo_config, params, normalizer, seen) if len(ctrl) else None,
        "tracking": tracking_shortfall(
            out["q_err"][keep], cfg.reward.qpos_joint_weights, cfg.reward.qpos_scale,
            [*env.reference.joint_names, "pelvis_list", "pelvis_tilt"]) if len(ctrl) else None,
    }
    text = markdown(result)
    print(text)
    if args.out:
        stem = "limits" if args.checkpoint else "limits_" + args.variant.rpartition(":")[2]
        stem += f"_shift{args.shift:+g}" if args.shift else ""
        _common.write_report(args.out, stem, result, text)
    return result


if __name__ == "__main__":
    main()
