"""Does the student's memory read the gate where one mask cannot? (twenty-second session)

    python docs/results/stage2/s22_cpu/sequence_readout.py OUT.json [--episodes 384] [--steps 96] [--updates 3000]
        [--batch 2] [--lr 1e-3] [--memory 1] [--noise 0.1] [--fly-episodes 0] [--seed 0]
        [--chunk 1024] [--max-minutes 0] [--device-data] [--fly-physics jax]
        [--fit-after-crossing] [--lr-decay] [--save DIR] [--fly-suites spec|train|real ...] [--fly-batch 64] [--load DIR] [--read-state]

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

Thirty-fifth session: ``--fit-after-crossing`` fits the steps after the crossing too (the corners behind the drone,
out of view: the GRU must carry them from memory and the low-dimensional values), so that the teacher can fly the
whole episode on the reading without the oracle switch; the held-out errors are still those before the crossing,
with the error after it beside them. ``--lr-decay`` decays the rate linearly to zero over ``--updates``. ``--save
DIR`` writes the fitted readout (``readout.msgpack``, flax serialisation, and ``readout.json``); ``--load DIR``
starts from one (``--updates 0``: no fit, only the held-out report and the flights). Until then the teacher flown
on the reading still read its true velocity and attitude (the 17 privileged values other than the corners; the
student's 12 values hold its roll, pitch, acceleration, goal and previous action, not its velocity nor its yaw):
``--read-state`` reads those too, the body-frame velocity (3) and the attitude with its yaw measured from the gate's
(4; the teacher flies as well with that yaw, twenty-third session), so that the teacher's flight reads nothing the
student does not have. Their targets are normalised by the training steps' own mean and spread. ``--fly-suites``
flies on train.evaluate's suites (``train``, ``real``) instead of the teacher's own distribution (``spec``, the
default, the same episodes as the first GPU runs).
"""

from __future__ import annotations

import argparse
import dataclasses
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
from mjx_gap.env import GapEnv, full_distribution, step_frozen
from mjx_gap.evaluation import evaluate
from mjx_gap.networks import MaskEncoder
from mjx_gap.policy import Policy, load_policy, make_policy
from mjx_gap.render import corners_in_view

TEACHER = "pretrained/expert_track"
CORNERS = slice(10, 22)
FITTED = ("mask", "lowdim", "corners", "state", "valid")  # what a draw of the fit reads (valid: the steps fitted)


class SequenceReadout(nn.Module):
    """Masks (B, T, 84, W), lowdim (B, T, 12), GRU state h0 (B, 256) (zero if None) -> corner estimates (B, T, 12)
    and the state after the last step (B, 256)."""

    memory: bool = True
    outputs: int = 12

    @nn.compact
    def __call__(self, mask, lowdim, h0=None):
        f = MaskEncoder(32)(mask)  # (B, T, 32): the CNN once over all B·T masks
        x = jnp.concatenate([f, lowdim], -1)
        cell = nn.GRUCell(256)
        h0 = jnp.zeros(x.shape[:1] + (256,)) if h0 is None else h0
        scan = nn.scan(
            lambda c, h, xt: c(h if self.memory else jnp.zeros_like(h), xt),
            variable_broadcast="params",
            split_rngs={"params": False},
            in_axes=1,
            out_axes=1,
        )
        h_last, h = scan(cell, h0, x)
        return nn.Dense(self.outputs)(h), h_last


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
    ap.add_argument("--fit-after-crossing", action="store_true", help="fit the steps after the crossing too")
    ap.add_argument("--lr-decay", action="store_true", help="decay the learning rate linearly to 0 over --updates")
    ap.add_argument("--fly-batch", type=int, default=64, help="episodes flown at once")
    ap.add_argument("--read-state", action="store_true", help="read the velocity and the gate-relative attitude too")
    ap.add_argument("--load", default=None, metavar="DIR", help="start from the readout written here (--save)")
    ap.add_argument("--save", default=None, metavar="DIR", help="write the fitted readout here")
    ap.add_argument(
        "--fly-suites",
        nargs="+",
        default=["spec"],
        choices=("spec", "train", "real"),
        help="where the teacher flies on the reading (spec: the teacher's own full distribution)",
    )
    a = ap.parse_args()
    if a.load and not os.path.exists(os.path.join(a.load, "readout.msgpack")):
        raise SystemExit(f"--load {a.load}: no readout.msgpack there")
    if a.load:
        with open(os.path.join(a.load, "readout.json")) as f:
            saved = json.load(f)
            if bool(saved["memory"]) != bool(a.memory) or saved.get("outputs", 12) != (19 if a.read_state else 12):
                raise SystemExit(f"--load {a.load}: written with another --memory or --read-state")
    if a.save and os.path.exists(os.path.join(a.save, "readout.msgpack")):
        raise SystemExit(f"--save {a.save}: a readout is already there (not overwritten)")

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
        """(m episodes, steps, ...): mask uint8, lowdim, corners (m), alive, ahead (every corner ahead: before the
        crossing), in_view."""
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, m))

        def body(s, k):
            act, _ = jax.vmap(lambda o: teacher.step(o, jnp.zeros(0)))(s.obs)
            act = jnp.clip(act + a.noise * jax.random.normal(k, act.shape), -1.0, 1.0)
            corners = s.obs["privileged"][:, CORNERS]
            # the attitude with its yaw measured from the gate's (w >= 0), and the body-frame velocity
            turn = qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), -qm.yaw(s.gate.quat))
            q_rel = qm.quat_mul(turn, s.quad.quat)
            q_rel = q_rel * jnp.where(q_rel[:, :1] < 0, -1.0, 1.0)
            state = jnp.concatenate([s.obs["privileged"][:, :3], q_rel], -1)
            ahead = corners.reshape(m, 4, 3)[:, :, 0].min(-1) > 0.05
            seen = jax.vmap(lambda p, q, g: corners_in_view(p, q, g).all())(s.quad.pos, s.quad.quat, s.gate)
            rec = dict(
                mask=s.obs["mask"].astype(jnp.uint8),
                lowdim=s.obs["lowdim"],
                corners=corners,
                state=state,
                alive=~s.done,
                ahead=ahead,
                in_view=seen,
            )
            return step_frozen(env, s, act), rec

        _, rec = jax.lax.scan(body, s0, jax.random.split(k_run, a.steps))
        return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rec)

    t0 = time.time()
    chunks = [jax.device_get(fly(jax.random.fold_in(key, c))) for c in range(a.episodes // m)]
    rec = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
    del chunks
    before = rec["alive"] & rec["ahead"]  # the steps before the crossing, where the errors are reported
    rec["valid"] = rec["alive"] if a.fit_after_crossing else before
    rec["before"], rec["after"] = before, rec["alive"] & ~rec["ahead"]
    n = a.episodes
    n_val = max(1, n // 8)
    val = {k: v[:n_val] for k, v in rec.items()}
    train = {k: v[n_val:] for k, v in rec.items()}
    cut = rec["before"][:, -1].mean()  # episodes still before the crossing at the last kept step
    print(
        f"{int(train['valid'].sum())} training and {int(val['before'].sum())} held-out steps "
        f"{'(all steps alive; held out: before the crossing)' if a.fit_after_crossing else 'before the crossing'} "
        f"in {n} episodes of {a.steps} steps ({cut:.2f} still before it at the last; "
        f"{time.time() - t0:.0f} s)",
        flush=True,
    )

    out_dim = 19 if a.read_state else 12
    net = SequenceReadout(bool(a.memory), out_dim)
    # normalised targets: the corners as the teacher normalises them, the state by the training steps' own spread
    st = train["state"][train["valid"]]
    mean = np.concatenate([np.asarray(stats.mean[CORNERS]), st.mean(0) if a.read_state else []]).astype(np.float32)
    spread = np.concatenate([np.asarray(scale), np.maximum(st.std(0), 0.05) if a.read_state else []])
    mean, spread = jnp.asarray(mean), jnp.asarray(spread, jnp.float32)
    goal_of = lambda b: jnp.concatenate([b["corners"], b["state"]], -1) if a.read_state else b["corners"]  # noqa: E731
    params = net.init(jax.random.fold_in(key, 1), train["mask"][:1], train["lowdim"][:1])
    if a.load:
        with open(os.path.join(a.load, "readout.msgpack"), "rb") as f:
            params = flax.serialization.from_bytes(params, f.read())
        print(f"readout read from {a.load}", flush=True)
    target = lambda y: (y - mean) / spread  # noqa: E731
    lr = optax.linear_schedule(a.lr, 0.0, a.updates) if a.lr_decay else a.lr
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(lr))
    opt_state = opt.init(params)

    def loss_fn(p, b):
        err = jnp.mean((net.apply(p, b["mask"], b["lowdim"])[0] - target(goal_of(b))) ** 2, -1)
        v = b["valid"].astype(jnp.float32)
        return jnp.sum(err * v) / jnp.maximum(v.sum(), 1.0)

    @jax.jit
    def update(p, o, b):
        loss, g = jax.value_and_grad(loss_fn)(p, b)
        upd, o = opt.update(g, o, p)
        return optax.apply_updates(p, upd), o, loss

    predict = jax.jit(lambda p, m, low: net.apply(p, m, low)[0] * spread + mean)

    def held_out(p):
        full = np.concatenate(
            [np.asarray(predict(p, val["mask"][i : i + 8], val["lowdim"][i : i + 8])) for i in range(0, n_val, 8)]
        )
        pred = full[..., :12]
        v, c = val["before"], val["corners"]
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
        after = np.linalg.norm((pred - c)[val["after"]].reshape(-1, 4, 3), axis=-1).mean(-1)
        state_err = {}
        if a.read_state:  # velocity error [cm/s] and attitude error [deg], before and after the crossing
            for part in ("before", "after"):
                sel = val[part]
                dv = np.linalg.norm(full[..., 12:15][sel] - val["state"][..., :3][sel], axis=-1)
                qe = full[..., 15:19][sel]
                qe = qe / np.maximum(np.linalg.norm(qe, axis=-1, keepdims=True), 1e-9)
                cos = np.clip(np.abs(np.sum(qe * val["state"][..., 3:][sel], -1)), 0.0, 1.0)
                state_err[f"velocity_median_cm_s_{part}"] = med(dv)
                state_err[f"attitude_median_deg_{part}"] = med(2 * np.degrees(np.arccos(cos))) / 100  # med is in cm
        return dict(
            **state_err,
            held_out_median_cm=med(err),
            held_out_median_cm_after_crossing=med(after),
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

    def state_line(r):
        if not a.read_state:
            return ""
        return (
            f"; velocity {r['velocity_median_cm_s_before']:.1f} / {r['velocity_median_cm_s_after']:.1f} cm/s, "
            f"attitude {r['attitude_median_deg_before']:.2f} / {r['attitude_median_deg_after']:.2f} deg "
            "(before / after the crossing)"
        )

    if a.updates == 0:  # a loaded readout, reported as it is
        r = held_out(params)
        history.append(dict(update=0, train_loss=float("nan"), **r))
        print(
            f"held-out median corner error {r['held_out_median_cm']:.1f} cm before the crossing, "
            f"{r['held_out_median_cm_after_crossing']:.1f} cm after it{state_line(r)}",
            flush=True,
        )
        with open(a.out, "w") as f:
            json.dump(dict(args=vars(a), history=history), f, indent=2)
    for i in range(a.updates):
        pick = rng.integers(0, n_train, a.batch)
        params, opt_state, loss = update(params, opt_state, {k: v[pick] for k, v in fitted.items()})
        out_of_time = a.max_minutes > 0 and time.time() - t_fit > 60 * a.max_minutes
        if (i + 1) % max(1, a.updates // 6) == 0 or out_of_time:
            r = held_out(params)
            history.append(dict(update=i + 1, train_loss=float(loss), **r))
            by_distance = ", ".join(f"{k}: {v[0]:.1f} cm ({v[1]})" for k, v in r["median_cm_by_distance"].items())
            print(
                f"update {i + 1}: train {float(loss):.4f}, held-out median corner error {r['held_out_median_cm']:.1f} "
                f"cm; every corner in view at {r['in_view_fraction']:.2f} of the steps: {r['median_cm_in_view']:.1f} "
                f"cm, else {r['median_cm_not_in_view']:.1f} cm; rms x/y/z "
                f"{'/'.join(f'{x:.0f}' for x in r['rms_cm_xyz'])} cm; by distance ahead {by_distance}; after the "
                f"crossing {r['held_out_median_cm_after_crossing']:.1f} cm{state_line(r)} "
                f"({time.time() - t0:.0f} s)",
                flush=True,
            )
            with open(a.out, "w") as f:
                json.dump(dict(args=vars(a), history=history), f, indent=2)
        if out_of_time:
            print(f"fit stopped after {i + 1} updates (--max-minutes {a.max_minutes})", flush=True)
            break

    if a.save:
        os.makedirs(a.save, exist_ok=True)
        with open(os.path.join(a.save, "readout.json"), "w") as f:
            json.dump(
                dict(
                    args=vars(a),
                    teacher=TEACHER,
                    memory=bool(a.memory),
                    outputs=out_dim,
                    mean=np.asarray(mean).tolist(),
                    scale=np.asarray(spread).tolist(),
                    history=history,
                ),
                f,
                indent=2,
            )
        with open(os.path.join(a.save, "readout.msgpack.part"), "wb") as f:
            f.write(flax.serialization.to_bytes(params))
        os.replace(os.path.join(a.save, "readout.msgpack.part"), os.path.join(a.save, "readout.msgpack"))
        print(f"readout written to {a.save}", flush=True)
    if a.fly_episodes:
        from mjx_gap.train.evaluate import suite_configs

        flights = {}
        for suite in a.fly_suites:
            base = dataclasses.replace(env_cfg, physics=a.fly_physics)
            fly_cfg = base if suite == "spec" else suite_configs(base, suite)[0][1]
            if len(a.fly_suites) > 1:
                print(f"suite {suite}:", flush=True)
            r = fly_on_readout(
                fly_cfg, teacher, net, params, mean, spread, a.fly_episodes, jax.random.PRNGKey(7), a.fly_batch
            )
            flights.update(r) if a.fly_suites == ["spec"] else flights.update({suite: r})
            with open(a.out, "w") as f:
                json.dump(dict(args=vars(a), history=history, flights=flights), f, indent=2)


def fly_on_readout(env_cfg, teacher, net, params, mean, spread, episodes, key, batch=64):
    """The teacher flown with the 12 corner values of its observation replaced by the readout's estimates (and, for a
    readout of 19 values, its velocity and attitude too: privileged values 0-6), the GRU carried through the episode,
    deterministic, on ``episodes`` episodes of ``env_cfg``; beside it the teacher on the same episodes with the true
    values, and with the estimates only until the drone has crossed (every corner behind it; an oracle switch, to tell
    the approach from the hover); for a readout of 19 values also with its corners alone (the true velocity and
    attitude)."""

    def make(switch, state=net.outputs == 19):
        def apply(p, obs, carry):
            est, h = net.apply(p, obs["mask"][None, None], obs["lowdim"][None, None], carry[None])
            est = est[0, 0] * spread + mean
            true = obs["privileged"]
            read = true.at[CORNERS].set(est[:12])
            if state:
                read = read.at[:3].set(est[12:15]).at[3:7].set(qm.normalize(est[15:19]))
            if switch:
                read = jnp.where(true[CORNERS].reshape(4, 3)[:, 0].max() < -0.05, true, read)
            act, _ = teacher.step(dict(obs, privileged=read), jnp.zeros(0))
            return act, h[0]

        return Policy(apply, params, 256)

    out = {}
    flown = [("teacher", teacher), ("readout", make(False)), ("readout_until_crossed", make(True))]
    if net.outputs == 19:  # the same readout's corners alone, the true velocity and attitude beside them
        flown.append(("readout_corners_only", make(False, state=False)))
    for name, pol in flown:
        t0 = time.time()
        r = evaluate(env_cfg, pol, key, episodes, batch=min(batch, episodes))
        out[name] = {k: r[k] for k in ("success", "clean", "traversed", "collision", "floor", "out_of_bounds")}
        print(
            f"{name}: success {r['success']:.3f}, clean traversal {r['clean']:.3f}, collision "
            f"{r['collision']:.3f}, floor {r['floor']:.3f} ({episodes} episodes, {time.time() - t0:.0f} s)",
            flush=True,
        )
    return out


if __name__ == "__main__":
    main()
