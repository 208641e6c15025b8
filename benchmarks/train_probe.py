"""A time-boxed PPO run on the gait env that prints the learning curve (GPU probes of issue 6).

  python -m benchmarks.train_probe --preset gpu --minutes 5 --out curve.jsonl
"""

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from mjx_gait import make_env
from mjx_gait.config import PRESET_EPISODE_LENGTHS
from mjx_gait.ppo import PRESETS, make_ppo


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    p.add_argument("--minutes", type=float, default=2.0)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--learning-rate", type=float, default=None)
    p.add_argument("--exo", action="store_true")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    cfg = PRESETS[args.preset]
    over = {k: v for k, v in (("num_envs", args.num_envs), ("learning_rate", args.learning_rate)) if v}
    cfg = dataclasses.replace(cfg, **over)
    env = make_env(exo=args.exo, episode_length=PRESET_EPISODE_LENGTHS[args.preset])
    init_fn, update_fn = make_ppo(env, cfg)
    t0 = time.time()
    state = jax.jit(init_fn)(jax.random.PRNGKey(0))
    update = jax.jit(update_fn)
    state, metrics = update(state)
    jax.block_until_ready(metrics)
    compile_s = time.time() - t0
    print(json.dumps({"compile_s": compile_s, "device": jax.devices()[0].device_kind}), flush=True)
    start, rows = time.time(), []
    while time.time() - start < args.minutes * 60:
        t = time.time()
        state, metrics = update(state)
        m = {k: float(np.asarray(v)) for k, v in jax.device_get(metrics).items()}
        dt = time.time() - t
        row = {"iteration": int(state.iteration), "env_steps": int(state.env_steps),
               "wall_s": round(time.time() - start, 2), "steps_per_s": cfg.env_steps_per_iteration / dt,
               **{k: m[k] for k in m if k.startswith(("episode/", "rollout/", "env/reward", "loss/value"))}}
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
