"""Fraction of the worlds within the collision broad phase's reach at each step, flown by pretrained/expert
(256 desynchronised worlds of the full distribution with resets, pure-JAX physics, 1,000 steps):
    python docs/results/near_fraction.py"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.env import GapEnv, VecEnv, full_distribution
from mjx_gap.physics import _maybe_near
from mjx_gap.policy import load_policy, make_policy

cfg, ap, stats, cp, tp = load_policy("pretrained/expert")
env_cfg = dataclasses.replace(full_distribution(cfg.env), physics="jax")
env = GapEnv(env_cfg)
E = 256
venv = VecEnv(env, E)
pol = make_policy(cfg, ap, stats)
s = venv.reset(jax.random.PRNGKey(0), desync=True)


def body(s, _):
    a, _ = jax.vmap(pol.step)(s.obs, jnp.zeros((E, 0)))
    x_sim, x_full, pos, quat = jax.vmap(env.advance)(s, a)
    near = _maybe_near(pos, s.gate, env_cfg.params, env_cfg.dt)
    nxt, _ = venv.step(s, a)
    return nxt, near.mean()


_, fr = jax.jit(lambda s: jax.lax.scan(body, s, None, length=1000))(s)
fr = np.asarray(fr)
print(f"near fraction per step: mean {fr.mean():.4f}, steps 500-1000 mean {fr[500:].mean():.4f}, max {fr.max():.3f}")
