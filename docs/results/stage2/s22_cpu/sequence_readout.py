"""Does the student's memory read the gate where one mask cannot? (twenty-second session)

    python docs/results/stage2/s22_cpu/sequence_readout.py OUT.json [--episodes 384] [--steps 96] [--updates 3000]
        [--batch 2] [--lr 1e-3] [--memory 1] [--noise 0.1] [--fly-episodes 0] [--seed 0]
        [--chunk 1024] [--max-minutes 0] [--device-data] [--fly-physics jax]

``pretrained/expert_track`` flies SPEC's full distribution in the visual environment (pure-JAX physics, action
noise 0.1) and the first ``--steps`` steps of every episode are kept: the two-camera masks, the student's 12
low-dimensional values (previous action included) and the gate's 12 body-frame corners. The visual actor's own
parts (SPEC §10's ``MaskEncoder`` to 32 features, concatenated with the low-dimensional values, a 256-unit GRU)
and a linear readout are fitted to the corners (normalised as the teacher normalises them) over whole recorded
sequences from the zero state, ``--batch`` episodes a draw; only the steps before the crossing (every corner ahead)
count. On the 1/8 of the episodes held out the GRU runs from step 0, as a policy's would, and the error is split by
whether every corner is in some camera's view at that step (``render.corners_in_view``). ``--memory 0`` is the
control: the GRU state is zeroed before every step, so each step's estimate comes from that step's inputs alone.
The twenty-first session's ``mask_readout.py`` read single masks to 16-19 cm; most masks before the crossing leave
a corner out of view. ``--fly-episodes N`` then flies the teacher on the readout's estimates (``fly_on_readout``).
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

from mjx_gap.algos.qpg.train import Policy, evaluate, load_policy, make_policy
from mjx_gap.env import GapEnv, full_distribution, step_frozen
from mjx_gap.networks import MaskEncoder
from mjx_gap.render import corners_in_view

TEACHER = "pretrained/expert_track"
CORNERS = slice(10, 22)
FITTED = ("mask", "lowdim", "corners", "valid")  # what a draw of the fit reads


class SequenceReadout(nn.Module):
    """Masks (B, T, 84, W), lowdim (B, T, 12), GRU state h0 (B, 256) (zero if None) -> corner estimates (B, T, 12)
    and the state after the last step (B, 256)."""

    memory: bool = True

    @nn.compact
    def __call__(self, mask, lowdim, h0=None):
        f = MaskEncoder(32)(mask)  # (B, T, 32): the CNN once over all B·T masks
        x = jnp.concatenate([f, lowdim], -1)
        cell = nn.GRUCell(256)
        h0 = jnp.zeros(x.shape[:1] + (256,)) if h0 is None else h0
        scan = nn.scan(lambda c, h, xt: c(h if self.memory else jnp.zeros_like(h), xt),
                       variable_broadcast="params", split_rngs={"params": False}, in_axes=1, out_axes=1)  # fmt: skip
        h_last, h = scan(cell, h0, x)
        return nn.Dense(12)(h), h_last


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=384)
    ap.add_argument("--steps", type=int, default=96)
    ap.add_argument("--updates", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--memory", type=int, choices=(0, 1), default=1)
    ap.add_argument("--noise", type=float, default=0.1)
    ap.add_argument("--fly-episodes", type=int, default=0, help="then fly the teacher on the readout's corners")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-minutes", type=float, default=0.0, help="end the fit after this long (0: no limit)")
    ap.add_argument("--chunk", type=int, default=1024, help="episodes recorded at once")
    ap.add_argument("--fly-physics", choices=("jax", "mjx"), default="jax", help="physics of the flights")
    ap.add_argument("--device-data", action="store_true", help="keep the recorded flights on the accelerator")
    a = ap.parse_args()

    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics="jax", visual=True, lowdim_prev_action=True)
    env, m = GapEnv(env_cfg), min(a.episodes, a.chunk)  # m episodes recorded at once
    if a.episodes % m:
        raise SystemExit(f"--episodes {a.episodes} must be a multiple of --chunk {a.chunk}")
    teacher = make_policy(tcfg, actor, stats)
    scale = jnp.maximum(jnp.sqrt(stats.var[CORNERS]), 0.1)
    key = jax.random.PRNGKey(a.seed)

    @jax.jit
    def fly(key):
        """(m episodes, steps, ...): mask uint8, lowdim, corners (m), valid (before the crossing), in_view."""
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, m))

        def body(s, k):
            act, _ = jax.vmap(lambda o: teacher.step(o, jnp.zeros(0)))(s.obs)
            act = jnp.clip(act + a.noise * jax.random.normal(k, act.shape), -1.0, 1.0)
            corners = s.obs["privileged"][:, CORNERS]
            ahead = corners.reshape(m, 4, 3)[:, :, 0].min(-1) > 0.05
            seen = jax.vmap(lambda p, q, g: corners_in_view(p, q, g).all())(s.quad.pos, s.quad.quat, s.gate)
            rec = dict(mask=s.obs["mask"].astype(jnp.uint8), lowdim=s.obs["lowdim"], corners=corners,
                       valid=~s.done & ahead, in_view=seen)  # fmt: skip
            return step_frozen(env, s, act), rec

        _, rec = jax.lax.scan(body, s0, jax.random.split(k_run, a.steps))
        return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rec)

    t0 = time.time()
    chunks = [jax.device_get(fly(jax.random.fold_in(key, c))) for c in range(a.episodes // m)]
    rec = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
    del chunks
    n = a.episodes
    n_val = max(1, n // 8)
    val = {k: v[:n_val] for k, v in rec.items()}
    train = {k: v[n_val:] for k, v in rec.items()}
    cut = rec["valid"][:, -1].mean()  # episodes still before the crossing at the last kept step
    print(f"{int(train['valid'].sum())} training and {int(val['valid'].sum())} held-out steps before the crossing "
          f"in {n} episodes of {a.steps} steps ({cut:.2f} still before it at the last; "
          f"{time.time() - t0:.0f} s)", flush=True)  # fmt: skip

    net = SequenceReadout(bool(a.memory))
    params = net.init(jax.random.fold_in(key, 1), train["mask"][:1], train["lowdim"][:1])
    target = lambda c: (c - stats.mean[CORNERS]) / scale  # noqa: E731
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(a.lr))
    opt_state = opt.init(params)

    def loss_fn(p, b):
        err = jnp.mean((net.apply(p, b["mask"], b["lowdim"])[0] - target(b["corners"])) ** 2, -1)
        v = b["valid"].astype(jnp.float32)
        return jnp.sum(err * v) / jnp.maximum(v.sum(), 1.0)

    @jax.jit
    def update(p, o, b):
        loss, g = jax.value_and_grad(loss_fn)(p, b)
        upd, o = opt.update(g, o, p)
        return optax.apply_updates(p, upd), o, loss

    predict = jax.jit(lambda p, m, low: net.apply(p, m, low)[0] * scale + stats.mean[CORNERS])

    def held_out(p):
        pred = np.concatenate([np.asarray(predict(p, val["mask"][i : i + 8], val["lowdim"][i : i + 8]))
                               for i in range(0, n_val, 8)])  # fmt: skip
        v, c = val["valid"], val["corners"]
        d = (pred - c)[v].reshape(-1, 4, 3)
        err = np.linalg.norm(d, axis=-1).mean(-1)  # mean corner distance, m
        seen = val["in_view"][v]
        dist = c[v].reshape(-1, 4, 3)[:, :, 0].mean(1)
        per = {}
        for lo, hi in [(0, 0.5), (0.5, 1), (1, 1.5), (1.5, 2), (2, 100)]:
            sel = (dist >= lo) & (dist < hi)
            if sel.any():
                per[f"{lo}-{hi} m"] = (float(np.median(err[sel]) * 100), int(sel.sum()))
        med = lambda x: float(np.median(x) * 100) if x.size else float("nan")  # noqa: E731
        return dict(
            held_out_median_cm=med(err),
            in_view_fraction=float(seen.mean()),
            median_cm_in_view=med(err[seen]),
            median_cm_not_in_view=med(err[~seen]),
            rms_cm_xyz=(np.sqrt(np.mean(d**2, axis=(0, 1))) * 100).tolist(),
            median_cm_by_distance=per,
        )

    rng, history = np.random.default_rng(a.seed), []
    n_train = len(train["valid"])
    fitted = {k: jnp.asarray(train[k]) if a.device_data else train[k] for k in FITTED}
    t_fit = time.time()
    for i in range(a.updates):
        pick = rng.integers(0, n_train, a.batch)
        params, opt_state, loss = update(params, opt_state, {k: v[pick] for k, v in fitted.items()})
        out_of_time = a.max_minutes > 0 and time.time() - t_fit > 60 * a.max_minutes
        if (i + 1) % max(1, a.updates // 6) == 0 or out_of_time:
            r = held_out(params)
            history.append(dict(update=i + 1, train_loss=float(loss), **r))
            by_distance = ", ".join(f"{k}: {v[0]:.1f} cm ({v[1]})" for k, v in r["median_cm_by_distance"].items())
            print(f"update {i + 1}: train {float(loss):.4f}, held-out median corner error {r['held_out_median_cm']:.1f} "
                  f"cm; every corner in view at {r['in_view_fraction']:.2f} of the steps: {r['median_cm_in_view']:.1f} "
                  f"cm, else {r['median_cm_not_in_view']:.1f} cm; rms x/y/z "
                  f"{'/'.join(f'{x:.0f}' for x in r['rms_cm_xyz'])} cm; by distance ahead {by_distance} "
                  f"({time.time() - t0:.0f} s)", flush=True)  # fmt: skip
            with open(a.out, "w") as f:
                json.dump(dict(args=vars(a), history=history), f, indent=2)
        if out_of_time:
            print(f"fit stopped after {i + 1} updates (--max-minutes {a.max_minutes})", flush=True)
            break

    if a.fly_episodes:
        fly_cfg = dataclasses.replace(env_cfg, physics=a.fly_physics)
        flights = fly_on_readout(fly_cfg, teacher, net, params, stats, scale, a.fly_episodes, jax.random.PRNGKey(7))
        with open(a.out, "w") as f:
            json.dump(dict(args=vars(a), history=history, flights=flights), f, indent=2)


def fly_on_readout(env_cfg, teacher, net, params, stats, scale, episodes, key):
    """The teacher flown with the 12 corner values of its observation replaced by the readout's estimates (the GRU
    carried through the episode), deterministic, on ``episodes`` episodes of SPEC's distribution; beside it the
    teacher on the same episodes with the true corners, and with the estimates only until the drone has crossed
    (every corner behind it; an oracle switch, to tell the approach from the hover)."""

    def make(switch):
        def apply(p, obs, carry):
            est, h = net.apply(p, obs["mask"][None, None], obs["lowdim"][None, None], carry[None])
            est = est[0, 0] * scale + stats.mean[CORNERS]
            true = obs["privileged"][CORNERS]
            if switch:
                est = jnp.where(true.reshape(4, 3)[:, 0].max() < -0.05, true, est)
            act, _ = teacher.step(dict(obs, privileged=obs["privileged"].at[CORNERS].set(est)), jnp.zeros(0))
            return act, h[0]

        return Policy(apply, params, 256)

    out = {}
    for name, pol in (("teacher", teacher), ("readout", make(False)), ("readout_until_crossed", make(True))):
        t0 = time.time()
        r = evaluate(env_cfg, pol, key, episodes, batch=min(64, episodes))
        out[name] = {k: r[k] for k in ("success", "clean", "traversed", "collision", "floor", "out_of_bounds")}
        print(f"{name}: success {r['success']:.3f}, clean traversal {r['clean']:.3f}, collision "
              f"{r['collision']:.3f}, floor {r['floor']:.3f} ({episodes} episodes, {time.time() - t0:.0f} s)",
              flush=True)  # fmt: skip
    return out


if __name__ == "__main__":
    main()
