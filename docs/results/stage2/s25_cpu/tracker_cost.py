"""Cost of the tracker's step (``mjx_gap.estimate.track``) beside the environment's step, per world. (twenty-fifth session)

    python docs/results/stage2/s25_cpu/tracker_cost.py [--worlds 64] [--repeats 5]

Prints a table: the compile of the batched tracker step, and milliseconds per world for the tracker's first step
(every world searches for its gate), a later step (no world searches), its parts (outline points, the coarse search,
one Gauss-Newton fit) and the pure-JAX environment step with the masks rendered.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from mjx_gap import estimate
from mjx_gap.env import EnvConfig, GapEnv


def per_world(fn, args, n, repeats):
    jax.block_until_ready(fn(*args))
    t = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(fn(*args))
    return (time.perf_counter() - t) / repeats / n * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    cfg = EnvConfig(physics="jax", visual=True)
    tc = estimate.TrackerConfig.from_env(cfg)
    env, n = GapEnv(cfg), a.worlds
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), n))
    mask, low, zeros = s.obs["mask"], s.obs["lowdim"], jnp.zeros((n, estimate.STATE_SIZE))
    t = time.perf_counter()
    track = jax.jit(jax.vmap(lambda x, m, lo: estimate.track(x, m, lo, tc))).lower(zeros, mask, low).compile()
    compile_s = time.perf_counter() - t
    later = track(zeros, mask, low)

    def parts(which):
        def f(uv, valid, lo):
            roll, pitch, _, goal_b, _ = estimate.split_lowdim(lo, tc)
            if which == "search":
                return estimate.search_pose(uv, valid, roll, pitch, goal_b, tc)
            return estimate.fit_pose(jnp.zeros(2), uv, valid, roll, pitch, goal_b, tc)[0]

        return jax.jit(jax.vmap(f))

    outline = jax.jit(jax.vmap(lambda m: estimate.outline_points(m, tc)))
    uv, valid = outline(mask)
    act = jnp.broadcast_to(jnp.asarray(cfg.params.hover_action), (n, 4))
    rows = [
        ("tracker step, first (all search)", per_world(track, (zeros, mask, low), n, a.repeats)),
        ("tracker step, later (none search)", per_world(track, (later, mask, low), n, a.repeats)),
        ("  outline points", per_world(outline, (mask,), n, a.repeats)),
        ("  coarse search (+ 8 Gauss-Newton steps)", per_world(parts("search"), (uv, valid, low), n, a.repeats)),
        ("  fit (4 Gauss-Newton steps)", per_world(parts("fit"), (uv, valid, low), n, a.repeats)),
        ("env.step, pure JAX, masks rendered", per_world(jax.jit(jax.vmap(env.step)), (s, act), n, a.repeats)),
    ]
    print(f"{jax.devices()[0].device_kind}, {n} worlds; compile of the batched tracker step {compile_s:.1f} s")
    print(f"| {'what':<42} | ms per world |\n|{'-' * 44}|{'-' * 14}|")
    for name, ms in rows:
        print(f"| {name:<42} | {ms:12.2f} |")


if __name__ == "__main__":
    main()
