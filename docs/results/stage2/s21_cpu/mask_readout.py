"""How precisely can the student's CNN read the gate from one mask? (twenty-first session)

    python docs/results/stage2/s21_cpu/mask_readout.py OUT.json [--episodes 96] [--every 6] [--updates 3000]
        [--batch 64] [--lr 1e-3] [--features 32] [--encoder spec|keypoints]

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

from mjx_gap import math as qm
from mjx_gap.env import GapEnv, full_distribution, step_frozen
from mjx_gap.networks import MaskEncoder
from mjx_gap.policy import load_policy, make_policy
from mjx_gap.render import WIDTH, corners_in_view

TEACHER = "pretrained/expert_track"
KEPT = ("mask", "corners", "roll", "in_view")
CORNERS = slice(10, 22)


class Readout(nn.Module):
    features: int = 32

    @nn.compact
    def __call__(self, mask):
        return nn.Dense(12)(MaskEncoder(self.features)(mask))


class KeypointReadout(nn.Module):
    """The same three convolutions per 150-wide camera view, then a spatial soft-argmax per channel (expected
    column and row under a softmax over the map, learned temperature) instead of flattening: 2 x 64 image
    coordinates per camera, then Dense(256) + ELU + Dense(12)."""

    @nn.compact
    def __call__(self, mask):
        x = mask.astype(jnp.float32)[..., None]
        views = jnp.stack(jnp.split(x, x.shape[-2] // WIDTH, axis=-2), axis=-4)  # (..., cams, 84, 150, 1)
        conv = [nn.Conv(f, (k, k), strides=(s, s), padding="VALID") for f, k, s in ((32, 8, 4), (64, 4, 2), (64, 3, 1))]
        for c in conv[:-1]:
            views = nn.elu(c(views))
        views = conv[-1](views)  # (..., cams, h, w, 64) logits
        h, w = views.shape[-3:-1]
        temp = self.param("log_temperature", nn.initializers.zeros, ())
        logits = (views * jnp.exp(temp)).reshape(views.shape[:-3] + (h * w, views.shape[-1]))
        p = jax.nn.softmax(logits, axis=-2)
        ys, xs = jnp.meshgrid(jnp.linspace(-1, 1, h), jnp.linspace(-1, 1, w), indexing="ij")
        kx, ky = jnp.einsum("...nc,n->...c", p, xs.reshape(-1)), jnp.einsum("...nc,n->...c", p, ys.reshape(-1))
        z = jnp.concatenate([kx, ky], -1).reshape(mask.shape[:-2] + (-1,))
        return nn.Dense(12)(nn.elu(nn.Dense(256)(z)))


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
    ap.add_argument("--encoder", choices=("spec", "keypoints"), default="spec", help="keypoints: KeypointReadout")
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

        def body(s, k):
            act, _ = jax.vmap(lambda o: teacher.step(o, jnp.zeros(0)))(s.obs)
            act = jnp.clip(act + a.noise * jax.random.normal(k, act.shape), -1.0, 1.0)
            nxt = step_frozen(env, s, act)  # finished worlds (s.done) stay as they were
            corners = s.obs["privileged"][:, CORNERS]
            ahead = corners.reshape(n, 4, 3)[:, :, 0].min(-1) > 0.05  # the gate in front: before the crossing
            roll = jnp.degrees(jax.vmap(lambda q: qm.roll_pitch(q)[0])(s.gate.quat))
            rec = dict(
                mask=s.obs["mask"].astype(jnp.uint8),
                corners=corners,
                roll=roll,
                valid=~s.done & ahead,
                in_view=jax.vmap(lambda p, q, g: corners_in_view(p, q, g).all())(s.quad.pos, s.quad.quat, s.gate),
            )
            return nxt, rec

        def chunk(c, ks):
            c, rec = jax.lax.scan(body, c, ks)
            return c, jax.tree.map(lambda x: x[0], rec)  # the first step of every chunk of `every`

        ks = jax.random.split(k_run, (steps // a.every) * a.every).reshape(steps // a.every, a.every, 2)
        _, rec = jax.lax.scan(chunk, s0, ks)
        return rec

    t0 = time.time()
    rec = jax.device_get(fly(key))
    n_val = max(1, n // 8)
    split = lambda x, val: x[:, :n_val] if val else x[:, n_val:]  # noqa: E731
    data = {}
    for val in (False, True):
        v = split(rec["valid"], val).reshape(-1)
        data[val] = {k: split(rec[k], val).reshape((-1,) + rec[k].shape[2:])[v] for k in KEPT}
    print(
        f"{len(data[False]['mask'])} training and {len(data[True]['mask'])} held-out masks ({time.time() - t0:.0f} s)",
        flush=True,
    )

    net = Readout(a.features) if a.encoder == "spec" else KeypointReadout()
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
        # the gate is symmetric under a half turn about its axis: the same mask with the corners' order rotated
        # by two (gate roll +90 and -90 deg look alike); the error to the nearer of the two orders
        turned = np.linalg.norm((pred.reshape(-1, 4, 3) - c.reshape(-1, 4, 3)[:, [2, 3, 0, 1]]), axis=-1).mean(-1)
        seen = data[True]["in_view"]
        by_roll, roll = {}, np.abs(data[True]["roll"])
        for lo, hi in [(0, 30), (30, 60), (60, 75), (75, 85), (85, 90.01)]:
            sel = (roll >= lo) & (roll < hi)
            if sel.any():
                by_roll[f"{lo}-{min(hi, 90):g} deg"] = (float(np.median(err[sel]) * 100), int(sel.sum()))
        return dict(
            held_out_mse=float(np.mean(((pred - c) / np.asarray(scale)) ** 2)),
            held_out_median_cm=float(np.median(err) * 100),
            mean_predictor_median_cm=float(np.median(base) * 100),
            rms_cm_xyz=(np.sqrt(np.mean(d**2, axis=(0, 1))) * 100).tolist(),
            centre_median_cm=float(np.median(np.linalg.norm(d.mean(1), axis=-1)) * 100),
            median_cm_by_distance=per,
            median_cm_by_gate_roll=by_roll,
            median_cm_either_half_turn=float(np.median(np.minimum(err, turned)) * 100),
            in_view_fraction=float(seen.mean()),
            median_cm_in_view=float(np.median(err[seen]) * 100) if seen.any() else float("nan"),
            median_cm_not_in_view=float(np.median(err[~seen]) * 100) if (~seen).any() else float("nan"),
        )

    rng, history = np.random.default_rng(a.seed), []
    for i in range(a.updates):
        pick = rng.integers(0, len(data[False]["mask"]), a.batch)
        params, opt_state, loss = update(params, opt_state, data[False]["mask"][pick], data[False]["corners"][pick])
        if (i + 1) % max(1, a.updates // 6) == 0:
            r = held_out(params)
            history.append(dict(update=i + 1, train_loss=float(loss), **r))
            by_distance = ", ".join(f"{k}: {v[0]:.1f} cm ({v[1]})" for k, v in r["median_cm_by_distance"].items())
            by_roll = ", ".join(f"{k}: {v[0]:.1f} cm ({v[1]})" for k, v in r["median_cm_by_gate_roll"].items())
            xyz = "/".join(f"{v:.0f}" for v in r["rms_cm_xyz"])
            print(
                f"update {i + 1}: train {float(loss):.4f}, held-out mse {r['held_out_mse']:.4f} (normalised), "
                f"median corner error {r['held_out_median_cm']:.1f} cm (the mean's "
                f"{r['mean_predictor_median_cm']:.1f}; centre {r['centre_median_cm']:.1f} cm; rms x/y/z {xyz} cm); "
                f"by distance ahead {by_distance}; by |gate roll| {by_roll}; either half turn "
                f"{r['median_cm_either_half_turn']:.1f} cm; every corner in view {r['in_view_fraction']:.2f} "
                f"of masks: {r['median_cm_in_view']:.1f} cm, else {r['median_cm_not_in_view']:.1f} cm "
                f"({time.time() - t0:.0f} s)",
                flush=True,
            )
            with open(a.out, "w") as f:
                json.dump(dict(args=vars(a), history=history), f, indent=2)


if __name__ == "__main__":
    main()
