"""Where the pure-JAX broad phase's fixed cost on a GPU comes from: ``physics._narrow_phase`` against variants of
it, side by side on the benchmark's collision rows (``bench.env_step_runner``, alternating timed calls, medians).

    python docs/results/narrow_variants.py --sizes 4096 --near-fractions 0 0.05 0.2 --json narrow_variants.json

Variants (every one exact: the flags are checked equal to the current function's on each row's state):
- ``current``: the library's function (a switch over none, 1/32, 1/8, the capacity or every world; argsort gather);
- ``capacity``: the switch over none, the capacity or every world alone, as the MJX backend uses;
- ``nonzero``: the current sizes, the near worlds gathered by ``jnp.nonzero(size=...)`` instead of an argsort;
- ``capacity_nonzero``: both changes;
- ``no_switch``: always the capacity's gathered batch (nonzero), every world only when more are near (one cond);
- ``no_cond``: always the capacity's gathered batch (nonzero) and nothing else: no conditional at all, exact only while
  no more worlds than the capacity are near (so on these rows, at most 20% near against a capacity of 25%);
- ``broad_only``: the broad phase alone, no narrow phase (flags all False: a measurement of the bound, not checked)."""

import argparse
import json
import sys

import jax
import jax.numpy as jnp

from mjx_gap import bench, physics

CURRENT = physics._narrow_phase


def variant(sizes_mode: str, gather: str, switch: bool = True):
    def narrow(pos, quat, gates, near, capacity, backend, params, dt):
        e = pos.shape[0]
        collide = jax.vmap(lambda p, q, g: physics.collision_at_poses(p, q, g, backend, params, dt))
        k = int(min(max(capacity, 1), e))

        def gated(size):
            def run(_):
                if gather == "argsort":
                    idx = jnp.argsort(~near, stable=True)[:size]
                else:
                    idx = jnp.nonzero(near, size=size, fill_value=0)[0]
                sub = jax.tree.map(lambda x: x[idx], gates)
                hit = collide(pos[idx], quat[idx], sub) & near[idx]
                return jnp.zeros(e, bool).at[idx].max(hit)

            return run

        def every(_):
            return collide(pos, quat, gates) & near

        if k >= e:
            return every(None)
        if switch is None:
            return gated(k)(None)
        count = jnp.sum(near)
        if not switch:
            return jax.lax.cond(count > k, every, gated(k), None)
        small = (min(max(e // 32, 1), k), min(max(e // 8, 1), k)) if sizes_mode == "all" else ()
        sizes = sorted({*small, k})
        branches = [lambda _: jnp.zeros(e, bool)] + [gated(n) for n in sizes] + [every]
        index = jnp.searchsorted(jnp.array([0] + sizes), count, side="left")
        return jax.lax.switch(index, branches, None)

    return narrow


def with_narrow(run, narrow):
    """``run`` traced with ``physics._narrow_phase`` replaced by ``narrow`` (the library's function again after)."""

    def traced(s):
        physics._narrow_phase = narrow
        try:
            return run(s)
        finally:
            physics._narrow_phase = CURRENT

    return traced


VARIANTS = {
    "current": CURRENT,
    "capacity": variant("capacity", "argsort"),
    "nonzero": variant("all", "nonzero"),
    "capacity_nonzero": variant("capacity", "nonzero"),
    "no_switch": variant("capacity", "nonzero", switch=False),
    "no_cond": variant("capacity", "nonzero", switch=None),
    "broad_only": lambda pos, quat, gates, near, capacity, backend, params, dt: jnp.zeros_like(near),
}
UNCHECKED = {"broad_only"}  # variants whose flags are not the library's by design


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--near-fractions", type=float, nargs="+", default=[0.0, 0.05, 0.2])
    ap.add_argument("--steps", type=int, default=100, help="control steps per timed scan")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--capacity", type=float, default=0.25)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    dev = jax.devices()[0]
    print(f"device: {getattr(dev, 'device_kind', dev.platform)}, jax {jax.__version__}")
    rows = []
    for n in a.sizes:
        for near in a.near_fractions:
            runs, state = {}, None
            runs["no collision"], state = bench.env_step_runner(n, a.steps, "jax", near, None)
            flags = {}
            for name, fn in VARIANTS.items():
                runs[name] = jax.jit(with_narrow(bench.env_step_runner(n, a.steps, "jax", near, a.capacity)[0], fn))
                flags[name] = runs[name](state).metrics["collision"]
            for name, f in flags.items():
                if name not in UNCHECKED and not bool(jnp.all(f == flags["current"])):
                    sys.exit(f"variant {name} flags differ from the current function's at {n} worlds, {near:.0%} near")
            timed = bench.time_alternating(runs, state, a.rounds)
            base = timed["no collision"][0]
            for name, (dt, _) in timed.items():
                row = dict(worlds=n, near=near, variant=name, steps_per_s=n * a.steps / dt, cost=dt / base - 1)
                rows.append(row)
                print(f"{n:>6} {near:>5.0%} {name:<18} {row['steps_per_s']:>10.3g} steps/s  cost {row['cost']:+.0%}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(device=str(getattr(dev, "device_kind", dev.platform)), rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
