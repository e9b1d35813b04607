"""How precisely can the student's CNN read the gate from one mask? (twenty-first session)

    python docs/results/stage2/s21_cpu/mask_readout.py OUT.json [--episodes 96] [--every 6] [--updates 3000]
        [--batch 64] [--lr 1e-3] [--features 32]

``pretrained/expert_track`` flies SPEC's full distribution in the visual environment (pure-JAX physics, action
noise 0.1 for variety); every ``--every``-th step's two-camera mask is kept with the gate's 12 body-frame corner
coordinates. The visual actor's encoder (``MaskEncoder``, SPEC §10's CNN, projected to ``--features`` values) and
a linear readout are fitted by least squares to the corners normalised as the teacher normalises them, on 7/8 of
the episodes; the other 1/8 gives the held-out error in centimetres per distance to the gate's centre. Only steps
before the crossing count (every corner ahead of the drone): after it the gate is behind the cameras. Set beside
``teacher_tolerance.py``: a per-episode corner error of 0.05 of the normaliser's std (2-4.5 cm) already halves
the teacher's success.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_gap.algos.qpg.train import load_policy, make_policy
from mjx_gap.env import GapEnv, full_distribution, step_batch
from mjx_gap.networks import MaskEncoder

TEACHER = "pretrained/expert_track"
CORNERS = slice(10, 22)


class Readout(nn.Module):
    features: int = 32

    @nn.compact
    def __call__(self, mask):
        return nn.Dense(12)(MaskEncoder(self.features)(mask))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=96)
    ap.add_argument("--every", type=int, default=6)
    ap.add_argument("--updates", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--features", type=int, default=32)
    ap.add_argument("--noise", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics="jax", visual=True)
    env, n, steps = GapEnv(env_cfg), a.episodes, env_cfg.episode_steps
    teacher = make_policy(tcfg, actor, stats)
    scale = jnp.maximum(jnp.sqrt(stats.var[CORNERS]), 0.1)
    key = jax.random.PRNGKey(a.seed)

    @jax.jit
    def fly(key):
        """masks (T/every, n, 84, W) uint8, corners (T/every, n, 12) in metres, valid (T/every, n)."""
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n))

        def body(c, k):
            s, fin = c
            act, _ = jax.vmap(lambda o: teacher.step(o, jnp.zeros(0)))(s.obs)
            act = jnp.clip(act + a.noise * jax.random.normal(k, act.shape), -1.0, 1.0)
            nxt = step_batch(env, s, act, active=~fin)
            corners = s.obs["privileged"][:, CORNERS]
            ahead = corners.reshape(n, 4, 3)[:, :, 0].min(-1) > 0.05  # the gate in front: before the crossing
            rec = dict(mask=s.obs["mask"].astype(jnp.uint8), corners=corners, valid=~fin & ahead)
            keep = lambda x, y: jnp.where(fin.reshape(fin.shape + (1,) * (x.ndim - 1)), x, y)  # noqa: E731
            return (jax.tree.map(keep, s, nxt), fin | nxt.done), rec

        def chunk(c, ks):
            c, rec = jax.lax.scan(body, c, ks)
            return c, jax.tree.map(lambda x: x[0], rec)  # the first step of every chunk of `every`

        ks = jax.random.split(k_run, (steps // a.every) * a.every).reshape(steps // a.every, a.every, 2)
        _, rec = jax.lax.scan(chunk, (s0, jnp.zeros(n, bool)), ks)
        return rec

    t0 = time.time()
    rec = jax.device_get(fly(key))
    n_val = max(1, n // 8)
    split = lambda x, val: x[:, :n_val] if val else x[:, n_val:]  # noqa: E731
    data = {}
    for val in (False, True):
        v = split(rec["valid"], val).reshape(-1)
        data[val] = {k: split(rec[k], val).reshape((-1,) + rec[k].shape[2:])[v] for k in ("mask", "corners")}
    print(f"{len(data[False]['mask'])} training and {len(data[True]['mask'])} held-out masks "
          f"({time.time() - t0:.0f} s)", flush=True)  # fmt: skip

    net = Readout(a.features)
    params = net.init(jax.random.fold_in(key, 1), jnp.zeros((1,) + data[False]["mask"].shape[1:], jnp.uint8))
    target = lambda c: (c - stats.mean[CORNERS]) / scale  # noqa: E731
    opt = optax.adam(a.lr)
    opt_state = opt.init(params)

    @jax.jit
    def update(p, o, m, c):
        loss, g = jax.value_and_grad(lambda p: jnp.mean((net.apply(p, m) - target(c)) ** 2))(p)
        upd, o = opt.update(g, o, p)
        return optax.apply_updates(p, upd), o, loss

    predict = jax.jit(lambda p, m: net.apply(p, m) * scale + stats.mean[CORNERS])

    def held_out(p):
        m, c = data[True]["mask"], data[True]["corners"]
        pred = np.concatenate([np.asarray(predict(p, m[i : i + 256])) for i in range(0, len(m), 256)])
        d = (pred - c).reshape(-1, 4, 3)  # per corner, m
        err = np.linalg.norm(d, axis=-1).mean(-1)  # mean corner distance, m
        base = np.linalg.norm((data[False]["corners"].mean(0) - c).reshape(-1, 4, 3), axis=-1).mean(-1)
        dist = c.reshape(-1, 4, 3)[:, :, 0].mean(1)  # how far ahead the gate's centre is
        per = {}
        for lo, hi in [(0, 0.5), (0.5, 1), (1, 1.5), (1.5, 2), (2, 2.5), (2.5, 100)]:
            sel = (dist >= lo) & (dist < hi)
            if sel.any():
                per[f"{lo}-{hi} m"] = (float(np.median(err[sel]) * 100), int(sel.sum()))
        return dict(
            held_out_mse=float(np.mean(((pred - c) / np.asarray(scale)) ** 2)),
            held_out_median_cm=float(np.median(err) * 100),
            mean_predictor_median_cm=float(np.median(base) * 100),
            rms_cm_xyz=(np.sqrt(np.mean(d**2, axis=(0, 1))) * 100).tolist(),
            centre_median_cm=float(np.median(np.linalg.norm(d.mean(1), axis=-1)) * 100),
            median_cm_by_distance=per,
        )

    rng, history = np.random.default_rng(a.seed), []
    for i in range(a.updates):
        pick = rng.integers(0, len(data[False]["mask"]), a.batch)
        params, opt_state, loss = update(params, opt_state, data[False]["mask"][pick], data[False]["corners"][pick])
        if (i + 1) % max(1, a.updates // 6) == 0:
            r = held_out(params)
            history.append(dict(update=i + 1, train_loss=float(loss), **r))
            by_distance = ", ".join(f"{k}: {v[0]:.1f} cm ({v[1]})" for k, v in r["median_cm_by_distance"].items())
            xyz = "/".join(f"{v:.0f}" for v in r["rms_cm_xyz"])
            print(f"update {i + 1}: train {float(loss):.4f}, held-out mse {r['held_out_mse']:.4f} (normalised), "
                  f"median corner error {r['held_out_median_cm']:.1f} cm (the mean's "
                  f"{r['mean_predictor_median_cm']:.1f}; centre {r['centre_median_cm']:.1f} cm; rms x/y/z {xyz} cm); "
                  f"by distance ahead {by_distance} ({time.time() - t0:.0f} s)", flush=True)  # fmt: skip
            with open(a.out, "w") as f:
                json.dump(dict(args=vars(a), history=history), f, indent=2)


if __name__ == "__main__":
    main()
