"""How fast the teacher flies where a student's horizon ends: the speed along the gate normal of
pretrained/expert_track's flights, by distance in front of the gate, on the distribution its critic was fitted to
(the run's own training configuration: curriculum starts near and past the gate included) and on SPEC's train suite.
Pure-JAX physics, CPU; prints a table:

    python docs/results/stage2/s30_teacher_speeds.py [--episodes 256] [--checkpoint pretrained/expert_track]
"""

import argparse
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.algos.qpg.train import step_frozen
from mjx_gap.env import GapEnv, full_distribution
from mjx_gap.policy import load_policy, make_policy

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--checkpoint", default="pretrained/expert_track")
ap.add_argument("--episodes", type=int, default=256)
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()

cfg, actor_params, stats, _, _ = load_policy(args.checkpoint)
policy = make_policy(cfg, actor_params, stats)
BINS = (-2.5, -2.0, -1.5, -1.0, -0.5, 0.0)


@functools.partial(jax.jit, static_argnums=0)
def flights(env_cfg, key):
    """(steps, episodes) distance along the gate normal (m, negative in front) and speed along it (m/s), and
    whether the world was still flying at that step."""
    env = GapEnv(env_cfg)
    s0 = jax.vmap(env.reset)(jax.random.split(key, args.episodes))
    act = jax.vmap(lambda o, c: policy.apply(policy.params, o, c))

    def body(carry, _):
        s, c = carry
        a, c = act(s.obs, c)
        nxt = step_frozen(env, s, a)
        x = jax.vmap(lambda g, p: g.to_gate_frame(p)[0])(s.gate, s.quad.pos)
        v = jnp.einsum("nij,ni->nj", jax.vmap(lambda g: g.rot())(s.gate), s.quad.vel)[:, 0]
        return (nxt, c), (x, v, ~s.done)

    init = (s0, jnp.zeros((args.episodes, policy.carry_dim)))
    _, out = jax.lax.scan(body, init, None, length=env_cfg.episode_steps)
    return out


train_env = dataclasses.replace(cfg.env, physics="jax")
for name, env_cfg in (
    ("the run's training configuration", train_env),
    ("SPEC's train suite", full_distribution(train_env)),
):
    x, v, live = (np.asarray(t) for t in flights(env_cfg, jax.random.PRNGKey(args.seed)))
    print(f"{name} ({args.episodes} episodes, {int(live.sum())} steps flown)")
    print(
        "| in front of the gate (m) | steps | speed towards it: p10 / median / p90 (m/s) | share below 0.5 m/s | share above 2 m/s |"
    )
    print("|---|---|---|---|---|")
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        sel = live & (x >= lo) & (x < hi)
        vs = v[sel]
        if vs.size == 0:
            print(f"| {abs(hi):g}-{abs(lo):g} | 0 | | | |")
            continue
        p10, p50, p90 = np.percentile(vs, (10, 50, 90))
        print(
            f"| {-hi:g}-{-lo:g} | {vs.size} | {p10:.2f} / {p50:.2f} / {p90:.2f} | {np.mean(vs < 0.5):.3f} | {np.mean(vs > 2):.3f} |"
        )
    print()
