"""Would the distilled student fly if it saw the gate perfectly? (twentieth session)

    python docs/results/stage2/s20_cpu/oracle_student.py OUT.json [--inputs corners|corners_velocity|privileged]
        [--student gru|mlp] [--rounds 3] [--episodes 64] [--updates 600] [--batch 16] [--noise 0.02]
        [--eval-episodes 64] [--prev]

The visual student of ``train.distill`` (CNN over the masks, the 12 low-dimensional values, GRU 256, head) with its
CNN replaced by an oracle: the teacher's normalised gate corners in the body frame (12 values; ``--inputs
corners_velocity`` adds the body-frame velocity, which the visual inputs lack). The rest is the student's: the same
VisualActor GRU and head, the same low-dimensional values (rebuilt from the privileged observation exactly as
``GapEnv.observe`` builds them, checked at start; the previous action zeroed unless ``--prev``, as
``env.lowdim_prev_action=false``), DAgger rounds from SPEC's resets with the teacher acting with probability 0.5^r,
every step labelled by ``pretrained/expert_track``. Without masks the flights need no rendering and the fit is
cheap on the CPU, so the fit unrolls the GRU over whole episodes from the zero state (no windows, no stale
recurrent states). After each round the student flies alone (deterministic) and ``train.evaluate``'s metrics are
printed.

``--inputs privileged`` feeds all 29 of the teacher's normalised values, and ``--student mlp`` swaps the GRU and
head for a memoryless MLP of the teacher's kind (3 × 256; the teacher's are 512 wide) over those features alone
(twenty-first session): the student that needs nothing but the fit.

If this student flies after a few rounds, the imitation set-up (DAgger, the GRU, the inputs other than the masks)
is sound and what the visual student lacks is the CNN's reading of the masks, which needs the GPU's data; if it
does not, the set-up itself is short at this size.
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

from mjx_gap import math as qm
from mjx_gap.env import LOWDIM_GAIN, GapEnv, full_distribution, step_frozen
from mjx_gap.evaluation import evaluate
from mjx_gap.networks import MLP, VisualActor
from mjx_gap.policy import Policy, load_policy, make_policy

TEACHER = "pretrained/expert_track"
CORNERS, VELOCITY = slice(10, 22), slice(0, 3)  # in the 29 privileged values (GapEnv.observe's order)


def lowdim(priv, prev: bool):
    """The visual actor's 12 low-dimensional values from the privileged observation (29,)."""
    roll, pitch = qm.roll_pitch(priv[3:7])
    action = priv[25:29] if prev else jnp.zeros(4)
    return jnp.concatenate([jnp.stack([roll, pitch]), priv[7:10], priv[22:25], action]) * LOWDIM_GAIN


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--inputs", choices=("corners", "corners_velocity", "privileged"), default="corners")
    ap.add_argument(
        "--student",
        choices=("gru", "mlp"),
        default="gru",
        help="mlp: a memoryless MLP (3 x 256) of the features alone (the teacher: 3 x 512)",
    )
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--updates", type=int, default=600)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--eval-episodes", type=int, default=64)
    ap.add_argument("--prev", action="store_true", help="keep the previous action in the low-dim values")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    tcfg, t_actor, t_stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics="jax")
    env, n, steps = GapEnv(env_cfg), a.episodes, env_cfg.episode_steps
    # the rebuilt low-dim values are the visual environment's own
    vis = GapEnv(dataclasses.replace(env_cfg, visual=True, lowdim_prev_action=a.prev))
    s = vis.step(vis.reset(jax.random.PRNGKey(1)), jnp.array([0.3, 0.1, -0.2, 0.05]))
    np.testing.assert_allclose(lowdim(s.obs["privileged"], a.prev), s.obs["lowdim"], atol=1e-5)

    idx = dict(corners=np.r_[CORNERS], corners_velocity=np.r_[VELOCITY, CORNERS], privileged=np.arange(29))[a.inputs]
    features = lambda priv: t_stats.normalize(priv)[..., idx]  # noqa: E731
    key = jax.random.PRNGKey(a.seed)
    teacher = make_policy(tcfg, t_actor, t_stats)
    if a.student == "gru":
        net = VisualActor()
        params = net.init(jax.random.fold_in(key, 0), None, jnp.zeros(12), jnp.zeros(256), features=jnp.zeros(len(idx)))

        def student_step(p, priv, h):
            mu, _, h = net.apply(p, None, lowdim(priv, a.prev), h, features=features(priv))
            return jnp.tanh(mu), h
    else:
        net = MLP((256, 256, 256), 4)
        params = net.init(jax.random.fold_in(key, 0), jnp.zeros(len(idx)))

        def student_step(p, priv, h):
            return jnp.tanh(net.apply(p, features(priv))), h

    @jax.jit
    def fly(p, key, beta):
        """n episodes, the teacher acting with probability beta: records priv (n, T, 29), label, valid; success."""
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n))

        def body(c, k):
            s, h, ok = c
            priv = s.obs["privileged"]
            label, _ = jax.vmap(lambda o: teacher.step(o, jnp.zeros(0)))(s.obs)
            mine, h = jax.vmap(lambda x, hc: student_step(p, x, hc))(priv, h)
            k_mix, k_eps = jax.random.split(k)
            act = jnp.where(jax.random.uniform(k_mix, (n, 1)) < beta, label, mine)
            act = jnp.clip(act + a.noise * jax.random.normal(k_eps, (n, 4)), -1.0, 1.0)
            nxt = step_frozen(env, s, act)  # finished worlds (s.done) stay as they were
            ok = ok | (nxt.done & ~s.done & nxt.metrics["success"])
            return (nxt, h, ok), dict(priv=priv, label=label, valid=~s.done)

        init = (s0, jnp.zeros((n, 256)), jnp.zeros(n, bool))
        (_, _, ok), rec = jax.lax.scan(body, init, jax.random.split(k_run, steps))
        return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rec), ok

    def loss_fn(p, b):
        """Mean over valid steps of |tanh mu - label|^2, the GRU over whole episodes from the zero state."""

        def step(h, x):
            act, h = jax.vmap(lambda pr, hc: student_step(p, pr, hc))(x, h)
            return h, act

        _, act = jax.lax.scan(step, jnp.zeros((b["priv"].shape[0], 256)), jnp.swapaxes(b["priv"], 0, 1))
        err = jnp.sum((jnp.swapaxes(act, 0, 1) - b["label"]) ** 2, -1)
        v = b["valid"].astype(jnp.float32)
        return jnp.sum(err * v) / jnp.maximum(v.sum(), 1.0)

    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(a.lr))
    opt_state = opt.init(params)

    @jax.jit
    def update(p, o, b):
        loss, g = jax.value_and_grad(loss_fn)(p, b)
        upd, o = opt.update(g, o, p)
        return optax.apply_updates(p, upd), o, loss

    data, history, rng = None, [], np.random.default_rng(a.seed)
    policy = lambda p: Policy(lambda pp, obs, h: student_step(pp, obs["privileged"], h), p, 256)  # noqa: E731
    for r in range(a.rounds):
        t0 = time.time()
        rec, ok = fly(params, jax.random.fold_in(key, 1000 * (r + 1)), 0.5**r)
        data = rec if data is None else jax.tree.map(lambda x, y: jnp.concatenate([x, y]), data, rec)
        print(
            f"round {r}: {n} episodes (teacher p = {0.5**r:.3f}), success {float(ok.mean()):.3f}; "
            f"{int(data['valid'].sum())} labelled steps in all",
            flush=True,
        )
        losses = []
        for i in range(a.updates):
            pick = rng.integers(0, data["valid"].shape[0], a.batch)
            params, opt_state, loss = update(params, opt_state, {k: v[pick] for k, v in data.items()})
            losses.append(float(loss))
            if (i + 1) % max(1, a.updates // 4) == 0:
                print(
                    f"  update {i + 1}/{a.updates}: loss {np.mean(losses[-50:]):.4f} ({time.time() - t0:.0f} s)",
                    flush=True,
                )
        res = evaluate(env_cfg, policy(params), jax.random.fold_in(key, 7 + r), a.eval_episodes, batch=64)
        history.append(
            dict(
                round=r,
                loss=float(np.mean(losses[-50:])),
                flights_success=float(ok.mean()),
                **{k: res[k] for k in ("success", "collision", "floor", "missed", "stalled", "under_roll_deg")},
            )
        )
        print(
            f"round {r}: alone success {res['success']:.3f}, collision {res['collision']:.3f}, floor "
            f"{res['floor']:.3f}, flew around {res['missed']:.3f}, median under-roll {res['under_roll_deg']:.0f} "
            f"deg ({a.eval_episodes} episodes, {time.time() - t0:.0f} s)",
            flush=True,
        )
        with open(a.out, "w") as f:
            json.dump(dict(args=vars(a), history=history), f, indent=2)


if __name__ == "__main__":
    main()
