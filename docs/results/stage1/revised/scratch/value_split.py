"""The QPG actor gradient of a stalled run split into its reward part and its terminal-value part, and what a step
along each does to the flight (CPU, pure-JAX physics, 128 worlds of the full distribution flown 100 steps by the
checkpoint's deterministic policy first):

    python docs/results/stage1/revised/scratch/value_split.py CKPT [CKPT ...]   # one JSON line a checkpoint

g_on: the gradient QPG follows (value gradient at full weight); g_off: the same h-step objective with the terminal
value's gradient stopped (its reward part); norm_value_part = |g_on - g_off|, cos_reward_value = cos(g_off, g_on -
g_off). G0: [discounted scaled return over 300 steps, traversed, mean gate-frame x of the centroid at the end] of
the checkpoint's policy; "<g>_<alpha>": the change of those three after the step alpha * g / |g|."""

import dataclasses
import json
import sys

import jax
import jax.numpy as jnp

from mjx_gap.algos.qpg.train import trainer_parts
from mjx_gap.env import GapEnv, VecEnv, full_distribution, step_frozen
from mjx_gap.policy import load_policy, make_policy
from mjx_gap.tools.gradcheck import _fly

E, WARM, T = 128, 100, 300


def run(ckpt):
    cfg, ap, stats, cp, tp = load_policy(ckpt)
    env_cfg = dataclasses.replace(full_distribution(cfg.env), physics="jax")
    cfg = dataclasses.replace(cfg, env=env_cfg, num_envs=E, critic_minibatches=1)
    env = GapEnv(env_cfg)
    pol = make_policy(cfg, ap, stats)
    kr, ka = jax.random.split(jax.random.PRNGKey(0))
    state = VecEnv(env, E).reset(kr)
    state = jax.jit(lambda s: _fly(env, pol, s, WARM))(state)
    out = {}
    grads = {}
    for name, vg in (("on", True), ("off", False)):
        c = dataclasses.replace(cfg, value_grad=vg)
        parts = trainer_parts(c)
        init = jax.jit(parts["init"])(kr)
        ts = init.replace(
            actor_params=ap,
            critic_params=cp,
            target_params=tp,
            obs_stats=stats,
            env_state=state,
            iteration=jnp.int32(10**6),
        )
        eps = jax.random.normal(ka, (c.horizon, E, 4))
        j, g = jax.jit(
            jax.value_and_grad(lambda p, parts=parts, ts=ts, eps=eps: -parts["rollout_loss"](p, ts, eps)[0])
        )(ap)
        grads[name] = g
        out[f"J_{name}"] = float(j)
    flat = lambda g: jnp.concatenate([x.ravel() for x in jax.tree.leaves(g)])
    gon, goff = flat(grads["on"]), flat(grads["off"])
    gv = gon - goff
    cos = lambda a, b: float(a @ b / (jnp.linalg.norm(a) * jnp.linalg.norm(b) + 1e-12))
    out.update(
        norm_on=float(jnp.linalg.norm(gon)),
        norm_off=float(jnp.linalg.norm(goff)),
        norm_value_part=float(jnp.linalg.norm(gv)),
        cos_reward_value=cos(goff, gv),
        cos_on_off=cos(gon, goff),
    )

    def mc(params):
        p = make_policy(cfg, params, stats)

        def body(carry, k):
            s, tot, x = carry
            a, _ = jax.vmap(p.step)(s.obs, jnp.zeros((E, 0)))
            n = step_frozen(env, s, a)
            tot = tot + jnp.where(~s.done, cfg.gamma**k * n.reward * cfg.reward_scale, 0.0)
            return (n, tot, x), None

        (s, tot, _), _ = jax.lax.scan(body, (state, jnp.zeros(E), 0.0), jnp.arange(T))
        xg = jax.vmap(lambda w: w.gate.to_gate_frame(w.quad.pos)[0])(s)
        return jnp.mean(tot), jnp.mean(s.metrics["traversed"].astype(jnp.float32)), jnp.mean(xg)

    mc = jax.jit(mc)
    g0 = [float(v) for v in mc(ap)]
    out["G0"] = g0
    for name in ("on", "off"):
        g = grads[name]
        nrm = float(jnp.linalg.norm(flat(g)))
        for a in (0.03, 0.1, 0.3, 1.0):
            p = jax.tree.map(lambda w, d, a=a, nrm=nrm: w + a * d / nrm, ap, g)
            out[f"{name}_{a}"] = [round(float(v) - b, 4) for v, b in zip(mc(p), g0)]
    return out


for ck in sys.argv[1:]:
    print(ck, json.dumps(run(ck)), flush=True)
