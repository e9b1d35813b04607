"""Share of a QPG iteration spent in collision detection: the `qpg` preset's iteration (h = 64, pure-JAX physics,
the broad phase with capacity 25%) with pretrained/expert's networks, its worlds first spread over their episodes by
30 iterations, timed as it is and with the collision flags replaced by False (the rest of the program unchanged):

    python docs/results/collision_share.py [--envs 64 256] [--rounds 7]
"""

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import mjx_gap.env as env_module
from mjx_gap.algos.qpg.train import PRESETS, init_from_run, trainer_parts


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    real = env_module.batch_collisions
    print(f"device: {jax.devices()[0].platform}, jax {jax.__version__}")
    for n in a.envs:
        cfg = dataclasses.replace(PRESETS["qpg"], num_envs=n)
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, w_clear=300.0))
        programs = {}
        for name, fn in (("with", real), ("without", lambda pos, *args, **kw: jnp.zeros(pos.shape[0], bool))):
            env_module.batch_collisions = fn  # read when the iteration is traced
            parts = trainer_parts(cfg)
            programs[name] = jax.jit(parts["iteration"]).lower(jax.jit(parts["init"])(jax.random.PRNGKey(0)))
            programs[name] = programs[name].compile()
        env_module.batch_collisions = real
        ts = init_from_run(jax.jit(trainer_parts(cfg)["init"])(jax.random.PRNGKey(0)), "pretrained/expert")
        for _ in range(30):
            ts, m = programs["with"](ts)
        jax.block_until_ready(m)
        times = {k: [] for k in programs}
        for _ in range(a.rounds):
            for k, prog in programs.items():
                t0 = time.perf_counter()
                jax.block_until_ready(prog(ts)[1])
                times[k].append(time.perf_counter() - t0)
        w, wo = (float(np.median(times[k])) for k in ("with", "without"))
        print(
            f"{n} worlds: iteration {w * 1e3:.0f} ms with collision detection, {wo * 1e3:.0f} ms without: "
            f"{(w - wo) / w:.0%} of the iteration; train success in the batch {float(m['train_success']):.2f}"
        )


if __name__ == "__main__":
    main()
