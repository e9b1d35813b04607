"""How long a fit does a student need to fly like the teacher when it sees exactly what the teacher sees?
(twenty-first session)

    python docs/results/stage2/s21_cpu/bc_scale.py OUT.json [--episodes 256] [--noise 0.1] [--updates 12000]
        [--batch 4096] [--lr 1e-3] [--eval-every 2000] [--eval-episodes 128]

``pretrained/expert_track`` flies ``--episodes`` episodes of SPEC's full distribution (pure-JAX physics) with
Gaussian action noise ``--noise`` (DART), labelling every step with its own noiseless action. A fresh MLP of the
teacher's kind (3 × 256, ELU, LayerNorm; the teacher's layers are 512 wide) over the teacher's normalised 29 values
is fitted to those labels by least squares (flat steps, ``--batch`` a draw, Adam with linear decay), and every
``--eval-every`` updates it flies alone. The fit loss at which it first flies is the precision a distilled student
needs at the least.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_gap.algos.qpg.train import evaluate, load_policy, make_policy
from mjx_gap.env import GapEnv, full_distribution, step_batch
from mjx_gap.networks import MLP

TEACHER = "pretrained/expert_track"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--noise", type=float, default=0.1)
    ap.add_argument("--updates", type=int, default=12000)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--eval-every", type=int, default=2000)
    ap.add_argument("--eval-episodes", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics="jax")
    env, n, steps = GapEnv(env_cfg), a.episodes, env_cfg.episode_steps
    teacher = make_policy(tcfg, actor, stats)
    key = jax.random.PRNGKey(a.seed)

    @jax.jit
    def fly(key):
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n))

        def body(c, k):
            s, fin = c
            label, _ = jax.vmap(lambda o: teacher.step(o, jnp.zeros(0)))(s.obs)
            act = jnp.clip(label + a.noise * jax.random.normal(k, label.shape), -1.0, 1.0)
            nxt = step_batch(env, s, act, active=~fin)
            keep = lambda x, y: jnp.where(fin.reshape(fin.shape + (1,) * (x.ndim - 1)), x, y)  # noqa: E731
            return (jax.tree.map(keep, s, nxt), fin | nxt.done), (s.obs["privileged"], label, ~fin)

        _, rec = jax.lax.scan(body, (s0, jnp.zeros(n, bool)), jax.random.split(k_run, steps))
        return rec

    t0 = time.time()
    priv, label, valid = jax.device_get(fly(key))
    priv, label = priv[valid], label[valid]
    print(f"{len(priv)} labelled steps from {n} episodes ({time.time() - t0:.0f} s)", flush=True)

    net = MLP((256, 256, 256), 4)
    params = net.init(jax.random.fold_in(key, 1), jnp.zeros(29))
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(optax.linear_schedule(a.lr, 0.0, a.updates)))
    opt_state = opt.init(params)
    act_fn = lambda p, x: jnp.tanh(net.apply(p, stats.normalize(x)))  # noqa: E731

    @jax.jit
    def update(p, o, x, y):
        loss, g = jax.value_and_grad(lambda p: jnp.mean(jnp.sum((act_fn(p, x) - y) ** 2, -1)))(p)
        upd, o = opt.update(g, o, p)
        return optax.apply_updates(p, upd), o, loss

    rng, history, losses = np.random.default_rng(a.seed), [], []
    for i in range(a.updates):
        pick = rng.integers(0, len(priv), a.batch)
        params, opt_state, loss = update(params, opt_state, priv[pick], label[pick])
        losses.append(float(loss))
        if (i + 1) % a.eval_every == 0 or i + 1 == a.updates:
            student = lambda o, p=params: act_fn(p, o)  # noqa: E731
            res = evaluate(env_cfg, student, jax.random.PRNGKey(7), a.eval_episodes, batch=128)
            keep = ("success", "collision", "floor", "missed", "under_roll_deg")
            history.append(dict(update=i + 1, loss=float(np.mean(losses[-100:])), **{k: res[k] for k in keep}))
            print(f"update {i + 1}: loss {np.mean(losses[-100:]):.5f}, alone success {res['success']:.3f}, "
                  f"collision {res['collision']:.3f}, median under-roll {res['under_roll_deg']:+.0f} deg "
                  f"({time.time() - t0:.0f} s)", flush=True)  # fmt: skip
            with open(a.out, "w") as f:
                json.dump(dict(args=vars(a), labelled_steps=len(priv), history=history), f, indent=2)


if __name__ == "__main__":
    main()
