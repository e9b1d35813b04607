"""Which way the warm-started critic pulls a policy's speed: along a policy's own flights on SPEC's train suite, the
derivative of the critic's value V(s) (the checkpoint's critic and normaliser: for a distilled student, the
teacher's) with respect to the velocity along the gate normal, by distance in front of the gate. A negative slope
means the critic values the same state more when it moves towards the gate more slowly: QPG's terminal value then
pulls a horizon that ends there towards braking. Pure-JAX physics, CPU; prints a table:

    python docs/results/stage2/s30_critic_slope.py CHECKPOINT [--episodes 64]

(CHECKPOINT: pretrained/expert_track, or a visual run directory such as runs/s29/student, rebuilt by
``s29_student.py unpack docs/results/stage2/s28_h200/dist runs/s29/student``.)
"""

import argparse
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.algos.qpg.train import step_frozen
from mjx_gap.env import GapEnv, full_distribution
from mjx_gap.policy import load_policy, make_policy, networks

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("checkpoint")
ap.add_argument("--episodes", type=int, default=64)
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()

cfg, actor_params, stats, cp, _ = load_policy(args.checkpoint)
policy = make_policy(cfg, actor_params, stats)
_, critic = networks(cfg)
env_cfg = full_distribution(dataclasses.replace(cfg.env, physics="jax"))
env = GapEnv(env_cfg)
BINS = (-2.5, -2.0, -1.5, -1.0, -0.5, 0.0)


def value_and_slope(s):
    """V(s) and dV/dv_n, v_n the velocity along the gate normal (towards and through the gate)."""
    normal = s.gate.rot()[:, 0]

    def v_of(dv):
        q = s.quad.replace(vel=s.quad.vel + dv * normal)
        obs = env.observe(s.replace(quad=q), jax.random.PRNGKey(0))["privileged"]
        return critic.apply(cp, stats.normalize(obs))

    return jax.value_and_grad(v_of)(0.0)


@functools.partial(jax.jit, static_argnums=0)
def flights(n, key):
    s0 = jax.vmap(env.reset)(jax.random.split(key, n))
    act = jax.vmap(lambda o, c: policy.apply(policy.params, o, c))

    def body(carry, _):
        s, c = carry
        a, c = act(s.obs, c)
        v, dv = jax.vmap(value_and_slope)(s)
        x = jax.vmap(lambda g, p: g.to_gate_frame(p)[0])(s.gate, s.quad.pos)
        vn = jnp.einsum("nij,ni->nj", jax.vmap(lambda g: g.rot())(s.gate), s.quad.vel)[:, 0]
        return (step_frozen(env, s, a), c), (x, vn, v, dv, ~s.done)

    _, out = jax.lax.scan(body, (s0, jnp.zeros((n, policy.carry_dim))), None, length=env_cfg.episode_steps)
    return out


x, vn, v, dv, live = (np.asarray(t) for t in flights(args.episodes, jax.random.PRNGKey(args.seed)))
print(f"{args.checkpoint} on SPEC's train suite ({args.episodes} episodes, {int(live.sum())} steps flown, pure JAX)")
print(
    "| in front of the gate (m) | steps | speed towards it, median (m/s) | V, median | dV/dv_n: p10 / median / p90 (per m/s) | share with dV/dv_n < 0 |"
)
print("|---|---|---|---|---|---|")
for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
    sel = live & (x >= lo) & (x < hi)
    if not sel.any():
        print(f"| {abs(hi):g}-{abs(lo):g} | 0 | | | | |")
        continue
    p10, p50, p90 = np.percentile(dv[sel], (10, 50, 90))
    print(
        f"| {abs(hi):g}-{abs(lo):g} | {int(sel.sum())} | {np.median(vn[sel]):.2f} | {np.median(v[sel]):.0f} | "
        f"{p10:.1f} / {p50:.1f} / {p90:.1f} | {np.mean(dv[sel] < 0):.3f} |"
    )
