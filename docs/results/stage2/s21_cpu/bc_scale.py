"""How long a fit does a student need to fly like the teacher when it sees exactly what the teacher sees?
(twenty-first session)

    python docs/results/stage2/s21_cpu/bc_scale.py OUT.json [--episodes 256] [--noise 0.1] [--updates 12000]
        [--batch 4096] [--lr 1e-3] [--eval-every 2000] [--eval-episodes 128]
        [--dagger-rounds 0] [--dagger-updates 4000] [--beta 0.5] [--width 256]

``pretrained/expert_track`` flies ``--episodes`` episodes of SPEC's full distribution (pure-JAX physics) with
Gaussian action noise ``--noise`` (DART), labelling every step with its own noiseless action. A fresh MLP of the
teacher's kind (3 × ``--width``, ELU, LayerNorm; 256 by default, the teacher's layers are 512 wide) over the teacher's normalised 29 values
is fitted to those labels by least squares (flat steps, ``--batch`` a draw, Adam with linear decay), and every
``--eval-every`` updates it flies alone. The fit loss at which it first flies is the precision a distilled student
needs at the least.

``--dagger-rounds R`` then adds R DAgger rounds: ``--episodes`` more flights in which the teacher acts at each step
with probability ``beta**r`` and the student otherwise (with the same action noise), all labelled by the teacher, and
``--dagger-updates`` more updates (lr halved, decaying linearly) on everything gathered; the student flies alone
after each round.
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

from mjx_gap.env import GapEnv, full_distribution, step_frozen
from mjx_gap.evaluation import evaluate
from mjx_gap.networks import MLP
from mjx_gap.policy import load_policy, make_policy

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
    ap.add_argument("--dagger-rounds", type=int, default=0)
    ap.add_argument("--dagger-updates", type=int, default=4000)
    ap.add_argument("--beta", type=float, default=0.5, help="teacher's probability to act in round r: beta**r")
    ap.add_argument("--width", type=int, default=256, help="the student's three hidden layers (the teacher's: 512)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics="jax")
    env, n, steps = GapEnv(env_cfg), a.episodes, env_cfg.episode_steps
    teacher = make_policy(tcfg, actor, stats)
    key = jax.random.PRNGKey(a.seed)

    net = MLP((a.width,) * 3, 4)
    params = net.init(jax.random.fold_in(key, 1), jnp.zeros(29))
    act_fn = lambda p, x: jnp.tanh(net.apply(p, stats.normalize(x)))  # noqa: E731

    @jax.jit
    def fly(key, p, beta):
        """n episodes; at each step the teacher acts with probability beta, else the student; every step is
        labelled by the teacher. Returns privileged (T, n, 29), label (T, n, 4), valid (T, n)."""
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n))

        def body(s, k):
            label, _ = jax.vmap(lambda o: teacher.step(o, jnp.zeros(0)))(s.obs)
            mine = act_fn(p, s.obs["privileged"])
            act = jnp.where(jax.random.uniform(jax.random.fold_in(k, 1), (n, 1)) < beta, label, mine)
            act = jnp.clip(act + a.noise * jax.random.normal(k, label.shape), -1.0, 1.0)
            nxt = step_frozen(env, s, act)  # finished worlds (s.done) stay as they were
            return nxt, (s.obs["privileged"], label, ~s.done)

        _, rec = jax.lax.scan(body, s0, jax.random.split(k_run, steps))
        return rec

    def flights(key, p, beta):
        priv, label, valid = jax.device_get(fly(key, p, beta))
        return priv[valid], label[valid]

    t0 = time.time()
    priv, label = flights(key, params, 1.0)
    print(f"{len(priv)} labelled steps from {n} episodes ({time.time() - t0:.0f} s)", flush=True)

    rng, history = np.random.default_rng(a.seed), []

    def fit(params, updates, lr, eval_every, tag):
        opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(optax.linear_schedule(lr, 0.0, updates)))
        opt_state = opt.init(params)

        @jax.jit
        def update(p, o, x, y):
            loss, g = jax.value_and_grad(lambda p: jnp.mean(jnp.sum((act_fn(p, x) - y) ** 2, -1)))(p)
            upd, o = opt.update(g, o, p)
            return optax.apply_updates(p, upd), o, loss

        losses = []
        for i in range(updates):
            pick = rng.integers(0, len(priv), a.batch)
            params, opt_state, loss = update(params, opt_state, priv[pick], label[pick])
            losses.append(float(loss))
            if (i + 1) % eval_every == 0 or i + 1 == updates:
                student = lambda o, p=params: act_fn(p, o)  # noqa: E731
                res = evaluate(env_cfg, student, jax.random.PRNGKey(7), a.eval_episodes, batch=128)
                keep = ("success", "collision", "floor", "missed", "under_roll_deg")
                history.append(
                    dict(
                        round=tag,
                        update=i + 1,
                        loss=float(np.mean(losses[-100:])),
                        labelled_steps=len(priv),
                        **{k: res[k] for k in keep},
                    )
                )
                print(
                    f"round {tag} update {i + 1}: loss {np.mean(losses[-100:]):.5f}, alone success "
                    f"{res['success']:.3f}, collision {res['collision']:.3f}, median under-roll "
                    f"{res['under_roll_deg']:+.0f} deg ({time.time() - t0:.0f} s)",
                    flush=True,
                )
                with open(a.out, "w") as f:
                    json.dump(dict(args=vars(a), history=history), f, indent=2)
        return params

    params = fit(params, a.updates, a.lr, a.eval_every, 0)
    for r in range(1, a.dagger_rounds + 1):
        p_new, l_new = flights(jax.random.fold_in(key, 1000 * r), params, a.beta**r)
        priv, label = np.concatenate([priv, p_new]), np.concatenate([label, l_new])
        print(
            f"round {r}: {len(p_new)} steps flown with the teacher at p = {a.beta**r:.3f}; {len(priv)} in all",
            flush=True,
        )
        params = fit(params, a.dagger_updates, a.lr / 2, a.dagger_updates, r)


if __name__ == "__main__":
    main()
