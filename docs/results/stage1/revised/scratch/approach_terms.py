"""Which reward terms a step along the reward part of QPG's gradient (the terminal value's gradient stopped) changes,
from the states a stalled run's policy reaches in 100 steps (128 worlds of the full distribution, CPU, pure-JAX):

    python docs/results/stage1/revised/scratch/approach_terms.py CKPT [CKPT ...]   # one JSON line a checkpoint

G0_terms: each weighted term's share of the discounted, scaled 300-step return of the checkpoint's deterministic
policy; reward_part_step_<alpha>: the change of each share after the step alpha * g / |g|."""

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
TERMS = ("r_prog", "r_align", "r_margin", "r_hover", "r_action", "r_center", "r_clear")


def run(ckpt):
    cfg, ap, stats, cp, tp = load_policy(ckpt)
    env_cfg = dataclasses.replace(full_distribution(cfg.env), physics="jax")
    cfg = dataclasses.replace(cfg, env=env_cfg, num_envs=E, critic_minibatches=1, value_grad=False)
    w = {t: getattr(env_cfg, "w_" + t[2:]) for t in TERMS}
    env = GapEnv(env_cfg)
    pol = make_policy(cfg, ap, stats)
    kr, ka = jax.random.split(jax.random.PRNGKey(0))
    state = jax.jit(lambda s: _fly(env, pol, s, WARM))(VecEnv(env, E).reset(kr))
    parts = trainer_parts(cfg)
    ts = jax.jit(parts["init"])(kr).replace(
        actor_params=ap,
        critic_params=cp,
        target_params=tp,
        obs_stats=stats,
        env_state=state,
        iteration=jnp.int32(10**6),
    )
    eps = jax.random.normal(ka, (cfg.horizon, E, 4))
    g = jax.jit(jax.grad(lambda p: -parts["rollout_loss"](p, ts, eps)[0]))(ap)
    nrm = float(jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(g))))

    def mc(params):
        p = make_policy(cfg, params, stats)

        def body(carry, k):
            s, tot = carry
            a, _ = jax.vmap(p.step)(s.obs, jnp.zeros((E, 0)))
            n = step_frozen(env, s, a)
            live = ~s.done
            tot = {
                t: tot[t] + jnp.where(live, cfg.gamma**k * w[t] * n.metrics[t] * cfg.reward_scale, 0.0) for t in TERMS
            }
            return (n, tot), None

        (s, tot), _ = jax.lax.scan(body, (state, {t: jnp.zeros(E) for t in TERMS}), jnp.arange(T))
        return {t: jnp.mean(v) for t, v in tot.items()}

    mc = jax.jit(mc)
    base = {t: float(v) for t, v in mc(ap).items()}
    out = {"G0_terms": {t: round(v, 3) for t, v in base.items()}}
    for a in (0.1, 0.3):
        p = jax.tree.map(lambda x, d, a=a: x + a * d / nrm, ap, g)
        out[f"reward_part_step_{a}"] = {t: round(float(v) - base[t], 3) for t, v in mc(p).items()}
    return out


for ck in sys.argv[1:]:
    print(ck, json.dumps(run(ck)), flush=True)
