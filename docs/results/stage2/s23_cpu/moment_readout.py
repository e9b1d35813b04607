"""Do a mask's image moments carry the gate's pose as precisely as the teacher needs? (twenty-third session)

    python docs/results/stage2/s23_cpu/moment_readout.py OUT.json [--episodes 512] [--steps 128] [--updates 20000]
        [--batch 512] [--width 256] [--history 1] [--deltas] [--after] [--velocity] [--dagger-rounds 0]
        [--dagger-updates 10000] [--fly-episodes 128] [--suites train real] [--eval-physics jax|mjx]

``angle_tolerance.py`` found that the teacher needs the gate's centre to about a centimetre (or its bearing to a
quarter of a degree) and its roll only to about 5°. The CNN readouts (``s21_cpu/mask_readout.py``,
``s22_cpu/sequence_readout.py``) reach 10-20 cm. This asks whether the masks hold that precision in a form a
small network reads at once: ``render.mask_moments`` (per camera view: pixel fraction, centroid, central second
moments, bounding box, which borders the outline touches; 14 values), with the 12 low-dimensional values, into an
MLP (3 x ``--width``, ELU, inputs standardised) fitted to the 12 body-frame corners (``--velocity``: and the
body-frame velocity, which the student's inputs do not hold). Data: the first ``--steps`` steps of
``pretrained/expert_track``'s flights (SPEC's full distribution, pure-JAX physics, action noise 0.1), steps before
the crossing only (``--after``: all steps), 7/8 of the episodes to fit and 1/8 held out; ``--history k`` stacks
the inputs of the k latest steps (``--deltas``: the latest and the k - 1 differences between consecutive ones, the
same information in a form whose small changes, such as the goal's from step to step, survive the
standardisation). ``--dagger-rounds`` then flies the teacher on the readout's estimates (noise 0.1) from fresh
resets, labels those steps with the true values, adds them to the fit and fits on (``--dagger-updates``).

``--fly-episodes`` finally flies the teacher, deterministic, with its corners (and velocity) replaced by the MLP's
estimate at every step (``readout``), also with its attitude's yaw measured from the estimated gate's
(``readout_relative_yaw``: then it reads nothing the student does not have; the student knows no absolute yaw), and
with the true values after the crossing (``readout_until_crossed``), over the ``--suites`` of ``train.evaluate``
with ``--eval-physics``. The readout is written beside OUT (``.msgpack``: params and input standardisation);
``--load`` flies such a readout again without fitting (pass the same ``--history``, ``--deltas``, ``--width`` and
``--velocity``).

The twenty-third session's logs come from a first version whose own copy of the moments placed pixel j at
-1 + 2j / (W - 1) rather than at the pixel centre (-1 + (2j + 1) / W): a pure scaling by (W - 1) / W that the
standardisation removes, so reruns agree up to float rounding. Its final flights drew 64 episodes at a time, as
``--eval-batch 64`` (the default) does; ``moment_dagger_vel_d8`` drew them 256 at a time."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import time

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_gap import math as qm
from mjx_gap.env import LOWDIM_GAIN, GapEnv, full_distribution, step_frozen
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import Policy, load_policy, make_policy
from mjx_gap.render import MOMENTS_PER_CAMERA, corners_in_view, mask_moments
from mjx_gap.train.evaluate import suite_configs

TEACHER = "pretrained/expert_track"
CORNERS = slice(10, 22)


class MomentReadout(nn.Module):
    out: int = 12
    width: int = 256

    @nn.compact
    def __call__(self, x):
        for _ in range(3):
            x = nn.elu(nn.Dense(self.width)(x))
        return nn.Dense(self.out)(x)


def relative_quat(quat, corners_b):
    """The attitude with its yaw measured from the gate's, the gate's normal taken from corners_b (4, 3)."""
    c0, c1, c2, c3 = corners_b
    normal_b = jnp.cross(c0 + c1 - c2 - c3, c0 - c1 - c2 + c3)
    n_w = qm.quat_to_rot(quat) @ normal_b
    return qm.quat_mul(qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), -jnp.arctan2(n_w[1], n_w[0])), quat)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=512)
    ap.add_argument("--steps", type=int, default=128)
    ap.add_argument("--updates", type=int, default=20000)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--noise", type=float, default=0.1)
    ap.add_argument("--fly-episodes", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--history", type=int, default=1, help="inputs of this many latest steps (oldest first)")
    ap.add_argument("--after", action="store_true", help="fit the steps after the crossing, too")
    ap.add_argument(
        "--deltas",
        action="store_true",
        help="with --history: feed the latest inputs and the differences of consecutive ones (same information)",
    )
    ap.add_argument("--velocity", action="store_true", help="read the body-frame velocity, too (and fly on it)")
    ap.add_argument("--width", type=int, default=256, help="units in each of the MLP's three hidden layers")
    ap.add_argument(
        "--dagger-rounds",
        type=int,
        default=0,
        help="then this many rounds of --episodes flights on the readout's estimates, added to the fit",
    )
    ap.add_argument("--dagger-updates", type=int, default=10000, help="updates after each DAgger round")
    ap.add_argument("--eval-physics", choices=("jax", "mjx"), default="jax", help="physics of the final flights")
    ap.add_argument("--suites", nargs="+", default=["train"], help="train.evaluate suites of the final flights")
    ap.add_argument("--eval-seed", type=int, default=7, help="seed of the final flights (train.evaluate's: 0)")
    ap.add_argument("--load", default=None, help="fly a readout written by an earlier run (its .msgpack); no fit")
    ap.add_argument("--eval-batch", type=int, default=64, help="episodes flown at once in the final flights")
    ap.add_argument(
        "--variants",
        nargs="+",
        default=["teacher", "readout", "readout_relative_yaw", "readout_until_crossed"],
        help="which policies the final flights fly",
    )
    a = ap.parse_args()

    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics="jax", visual=True)
    env, n = GapEnv(env_cfg), a.episodes
    teacher = make_policy(tcfg, actor, stats)
    idx = np.r_[0:3, 10:22] if a.velocity else np.r_[10:22]  # the privileged values read: [velocity,] corners
    scale = jnp.maximum(jnp.sqrt(stats.var[idx]), 0.1)
    key = jax.random.PRNGKey(a.seed)

    def inputs(obs):
        return jnp.concatenate([mask_moments(obs["mask"], env_cfg.rig), obs["lowdim"] / LOWDIM_GAIN])

    width = MOMENTS_PER_CAMERA * env_cfg.rig.n + 12

    def stacked(hist, x):
        """hist (history - 1, width) of earlier inputs (None at step 0: the current repeated) -> (new hist, the
        stacked input (history * width,))."""
        if hist is None:
            hist = jnp.broadcast_to(x, (a.history - 1, width))
        full = jnp.concatenate([hist, x[None]])
        if a.deltas:  # the latest inputs, then the differences of consecutive ones (newest first)
            return full[1:], jnp.concatenate([x, (full[1:] - full[:-1])[::-1].reshape(-1)])
        return full[1:], full.reshape(-1)

    net = MomentReadout(len(idx), a.width)
    params = net.init(jax.random.fold_in(key, 1), jnp.zeros((1, a.history * width)))

    def estimated(p, norm, priv, xs, rel=True):
        """The privileged observation with the values ``idx`` read from the stacked inputs xs (history * width,)
        by the readout p (inputs standardised by norm = (mean, std)); rel: the attitude's yaw measured from the
        estimated gate's."""
        est = net.apply(p, (xs - norm[0]) / norm[1]) * scale + stats.mean[idx]
        new = priv.at[idx].set(est)
        return new.at[3:7].set(relative_quat(priv[3:7], est[-12:].reshape(4, 3))) if rel else new

    @functools.partial(jax.jit, static_argnames="on_readout")
    def fly(key, p, norm, on_readout):
        """Flights of the teacher (action noise a.noise) on its true inputs, or on_readout on the readout's
        estimates (a DAgger round of the readout: its own states, labelled with the true values)."""
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n))
        h0 = jax.vmap(lambda o: stacked(None, inputs(o))[0])(s0.obs)

        def body(carry, k):
            s, hist = carry
            hist, x = jax.vmap(stacked)(hist, jax.vmap(inputs)(s.obs))
            priv = s.obs["privileged"]
            seen = jax.vmap(lambda q, xs: estimated(p, norm, q, xs))(priv, x) if on_readout else priv
            act, _ = jax.vmap(lambda o, q: teacher.step(dict(o, privileged=q), jnp.zeros(0)))(s.obs, seen)
            act = jnp.clip(act + a.noise * jax.random.normal(k, act.shape), -1.0, 1.0)
            corners = priv[:, CORNERS]
            ahead = corners.reshape(n, 4, 3)[:, :, 0].min(-1) > 0.05  # the gate in front: before the crossing
            in_view = jax.vmap(lambda pos, q, g: corners_in_view(pos, q, g).all())(s.quad.pos, s.quad.quat, s.gate)
            fit = ~s.done if a.after else ~s.done & ahead
            rec = dict(x=x, target=priv[:, idx], corners=corners, valid=fit, ahead=ahead, in_view=in_view)
            return (step_frozen(env, s, act), hist), rec

        _, rec = jax.lax.scan(body, (s0, h0), jax.random.split(k_run, a.steps))
        return rec

    def collect(key, p, norm, on_readout):
        rec = jax.device_get(fly(key, p, norm, on_readout))
        n_val, out = max(1, n // 8), {}
        for val in (False, True):
            part = {k: (v[:, :n_val] if val else v[:, n_val:]) for k, v in rec.items()}
            keep = part["valid"].reshape(-1)
            out[val] = {k: v.reshape((-1,) + v.shape[2:])[keep] for k, v in part.items() if k != "valid"}
        return out

    t0, w0 = time.time(), a.history * width
    rng, history, out = np.random.default_rng(a.seed), [], {}

    def save():
        with open(a.out, "w") as f:
            json.dump(dict(args=vars(a), history=history, **out), f, indent=2)

    if a.load:  # a readout written by an earlier run with the same --history, --width, --velocity
        with open(a.load, "rb") as f:
            blob = flax.serialization.from_bytes(
                dict(params=params, mu=np.zeros(w0, np.float32), sd=np.ones(w0, np.float32)), f.read()
            )
        params, mu, sd = blob["params"], blob["mu"], blob["sd"]
        norm = (jnp.asarray(mu), jnp.asarray(sd))
        print(f"readout loaded from {a.load}", flush=True)
    else:
        data = collect(key, params, (jnp.zeros(w0), jnp.ones(w0)), False)
        print(
            f"{len(data[False]['x'])} training and {len(data[True]['x'])} held-out steps "
            f"({'all' if a.after else 'before the crossing'}; {time.time() - t0:.0f} s)",
            flush=True,
        )
        mu, sd = data[False]["x"].mean(0), data[False]["x"].std(0) + 1e-3
        norm = (jnp.asarray(mu), jnp.asarray(sd))
        target = lambda c: (c - stats.mean[idx]) / scale  # noqa: E731
        predict = jax.jit(lambda p, x: net.apply(p, (x - mu) / sd) * scale + stats.mean[idx])

        def held_out(p, part):
            ahead = part["ahead"]  # errors before the crossing (and after it, when fitted, apart)
            c = part["corners"][ahead].reshape(-1, 4, 3)
            full = np.asarray(predict(p, part["x"]))
            pred_all = full[:, -12:].reshape(-1, 4, 3)
            v_err = np.linalg.norm(full[:, :3] - part["target"][:, :3], axis=-1) if a.velocity else np.zeros(1)
            pred = pred_all[ahead]
            err = np.linalg.norm(pred - c, axis=-1).mean(-1)
            cen, cen_hat = c.mean(1), pred.mean(1)
            cos = np.sum(cen * cen_hat, -1) / (np.linalg.norm(cen, axis=-1) * np.linalg.norm(cen_hat, axis=-1))
            bearing = np.degrees(np.arccos(np.clip(cos, -1, 1)))
            dist, seen = cen[:, 0], part["in_view"][ahead]
            behind = np.linalg.norm(pred_all[~ahead] - part["corners"][~ahead].reshape(-1, 4, 3), axis=-1).mean(-1)
            per = {}
            for lo, hi in [(0, 0.5), (0.5, 1), (1, 1.5), (1.5, 2), (2, 100)]:
                sel = (dist >= lo) & (dist < hi)
                if sel.any():
                    per[f"{lo}-{hi} m"] = (
                        float(np.median(np.linalg.norm(cen_hat - cen, axis=-1)[sel]) * 100),
                        int(sel.sum()),
                    )
            return dict(
                corner_median_cm=float(np.median(err) * 100),
                centre_median_cm=float(np.median(np.linalg.norm(cen_hat - cen, axis=-1)) * 100),
                bearing_median_deg=float(np.median(bearing)),
                corner_median_cm_in_view=float(np.median(err[seen]) * 100) if seen.any() else float("nan"),
                corner_median_cm_not_in_view=float(np.median(err[~seen]) * 100) if (~seen).any() else float("nan"),
                centre_median_cm_by_distance=per,
                corner_median_cm_after_crossing=float(np.median(behind) * 100) if behind.size else float("nan"),
                velocity_median_cm_s=float(np.median(v_err) * 100),
            )

        def report(tag, r):
            per = ", ".join(f"{k}: {v[0]:.1f} cm ({v[1]})" for k, v in r["centre_median_cm_by_distance"].items())
            print(
                f"{tag}: held-out median corner error {r['corner_median_cm']:.1f} cm (every corner in view "
                f"{r['corner_median_cm_in_view']:.1f}, else {r['corner_median_cm_not_in_view']:.1f}), centre "
                f"{r['centre_median_cm']:.1f} cm, bearing {r['bearing_median_deg']:.2f} deg; centre by distance {per}; "
                f"after the crossing {r['corner_median_cm_after_crossing']:.1f} cm; velocity "
                f"{r['velocity_median_cm_s']:.1f} cm/s ({time.time() - t0:.0f} s)",
                flush=True,
            )

        def fit(p, updates, rnd, val):
            opt = optax.adam(optax.cosine_decay_schedule(a.lr, updates))
            o = opt.init(p)

            @jax.jit
            def update(p, o, x, c):
                loss, g = jax.value_and_grad(lambda p: jnp.mean((net.apply(p, (x - mu) / sd) - target(c)) ** 2))(p)
                upd, o = opt.update(g, o, p)
                return optax.apply_updates(p, upd), o, loss

            for i in range(updates):
                pick = rng.integers(0, len(data[False]["x"]), a.batch)
                p, o, loss = update(p, o, data[False]["x"][pick], data[False]["target"][pick])
                if (i + 1) % max(1, updates // 4) == 0:
                    r = held_out(p, val)
                    history.append(dict(round=rnd, update=i + 1, train_loss=float(loss), **r))
                    report(f"round {rnd} update {i + 1}: train {float(loss):.5f}", r)
                    save()
            return p

        params = fit(params, a.updates, 0, data[True])
        for rnd in range(1, a.dagger_rounds + 1):
            new = collect(jax.random.fold_in(key, 100 + rnd), params, norm, True)
            r = held_out(params, new[True])
            history.append(dict(round=rnd, update=0, own_flights=True, **r))
            report(f"round {rnd}: before the fit, on {len(new[True]['x'])} held-out steps of its own flights", r)
            data[False] = {k: np.concatenate([data[False][k], new[False][k]]) for k in data[False]}
            params = fit(params, a.dagger_updates, rnd, new[True])

        with open(os.path.splitext(a.out)[0] + ".msgpack", "wb") as f:  # the readout, to fly again
            f.write(flax.serialization.to_bytes(dict(params=params, mu=np.asarray(mu), sd=np.asarray(sd))))
    variants = dict(
        teacher=(False, False),
        readout=(False, False),
        readout_relative_yaw=(True, False),
        readout_until_crossed=(True, True),
    )
    for suite, suite_cfg in [
        c
        for name in (a.suites if a.fly_episodes else [])
        for c in suite_configs(dataclasses.replace(env_cfg, physics=a.eval_physics), name)
    ]:
        out.setdefault("flights", {})[suite] = {}
        for name in a.variants:
            rel, switch = variants[name]

            def apply(p, obs, carry, rel=rel, switch=switch):
                priv = obs["privileged"]
                x = inputs(obs)
                prev = carry[1:].reshape(a.history - 1, width)
                hist, xs = stacked(jnp.where(carry[0] == 0, jnp.broadcast_to(x, prev.shape), prev), x)
                new = estimated(p, norm, priv, xs, rel)
                if switch:
                    new = jnp.where(priv[CORNERS].reshape(4, 3)[:, 0].max() < -0.05, priv, new)
                act = teacher.step(dict(obs, privileged=new), jnp.zeros(0))[0]
                return act, jnp.concatenate([carry[:1] + 1, hist.reshape(-1)])

            pol = teacher if name == "teacher" else Policy(apply, params, 1 + (a.history - 1) * width)
            t1 = time.time()
            r = evaluate(
                suite_cfg, pol, jax.random.PRNGKey(a.eval_seed), a.fly_episodes, batch=min(a.eval_batch, a.fly_episodes)
            )
            out["flights"][suite][name] = {
                k: r[k]
                for k in ("success", "clean", "traversed", "collision", "floor", "out_of_bounds", "success_by_roll_deg")
            }
            print(
                f"{suite} ({a.eval_physics}) {name}: success {r['success']:.3f}, clean {r['clean']:.3f}, collision "
                f"{r['collision']:.3f}, floor {r['floor']:.3f} ({a.fly_episodes} episodes, {time.time() - t1:.0f} s)",
                flush=True,
            )
            save()


if __name__ == "__main__":
    main()
